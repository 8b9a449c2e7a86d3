"""What a run leaves: result files (`files.py`: one JSON record and its arrays per case) and the
warnings read from them (`memory_warnings.py`), which the run summary and the reports share."""
