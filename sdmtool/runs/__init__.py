"""Running a recipe's cases: planning and executors (`runner.py`), the claims that let several
processes share a results folder (`runlock.py`), the memory guards (`footprint.py`), failed cases
(`failures.py`) and the run summary (`summary.py`)."""
