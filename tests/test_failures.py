"""A failed case is one line in the tool's words (what, which case, what to change); the Python
exception, class and traceback, is kept in the result file."""

from __future__ import annotations

import json
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
from click.testing import CliRunner
from test_runner import RECIPE, write_recipe

from sdmtool.cli import main
from sdmtool.errors import RecipeError
from sdmtool.runs.failures import case_message, exception_record, keep_traceback

RESULT = Path("results/r/c.json")


def test_an_out_of_memory_case_says_what_to_lower_not_numpys_class(tmp_path, data_dir, monkeypatch):
    from sdmtool.experiments import manipulation

    def greedy(case, dataset):
        return np.zeros(2**50, dtype=np.uint8)  # 1 PiB: numpy's _ArrayMemoryError

    monkeypatch.setattr(manipulation, "run_manipulation", greedy)
    result = CliRunner().invoke(main, ["run", str(write_recipe(tmp_path, data_dir)), "--out", str(tmp_path / "r"), "-j", "1", "-q"])
    assert result.exit_code == 1
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert sorted(errors) == [
        f"error: case {name}: ran out of memory (an array of 1024 TiB did not fit); lower memory.n_locations or memory.copies, "
        "or run fewer cases at once (--jobs)" for name in ("arm_encoding=arithmetic", "arm_encoding=nbc")
    ]
    assert "numpy" not in result.output and "_ArrayMemoryError" not in result.output
    record = json.loads((tmp_path / "r" / "mini" / "arm_encoding=nbc.json").read_text())
    assert record["exception"]["type"] == "numpy._core._exceptions._ArrayMemoryError"
    assert "in greedy" in record["exception"]["traceback"]


def test_a_case_failing_in_a_pool_worker_keeps_the_workers_traceback(tmp_path, data_dir):
    # j1 declared within [-1, 1]: the dataset's joints lie outside, which only encoding finds.
    fields = ", ".join(['{{ name = "j1", dtype = "float64", range = [-1, 1], role = "address" }}']
                       + [f'{{{{ name = "j{k}", dtype = "float64", role = "address" }}}}' for k in range(2, 7)]
                       + ['{{ name = "i", dtype = "int32" }}'])
    text = RECIPE.replace('layout = {{ preset = "manipulation" }}', f"layout = {{{{ fields = [{fields}] }}}}")
    result = CliRunner().invoke(main, ["run", str(write_recipe(tmp_path, data_dir, text)), "--out", str(tmp_path / "r"), "-j", "2", "-q"])
    assert result.exit_code == 1, result.output
    assert "error: case arm_encoding=nbc: field 'j1' must lie in [-1.0, 1.0]" in result.output
    record = json.loads((tmp_path / "r" / "mini" / "arm_encoding=nbc.json").read_text())
    assert record["exception"]["type"] == "sdmtool.errors.EncodingError"
    assert "Traceback" in record["exception"]["traceback"] and "in encode" in record["exception"]["traceback"]


def test_messages_per_kind_of_failure():
    assert case_message(RecipeError("first line\n  second"), "c", RESULT) == "case c: first line"
    assert case_message(BrokenProcessPool("A process in the process pool was terminated abruptly"), "c", RESULT).startswith(
        "case c: its worker process died before the case finished (killed, perhaps by the system for want of memory); lower --jobs")

    class KilledWorker(Exception):
        pass

    assert "it stopped every Dask worker that ran it" in case_message(KilledWorker("attempted to run task 3 times"), "c", RESULT)
    disk = case_message(FileNotFoundError(2, "No such file or directory", "/data/x.npz"), "c", RESULT)
    assert disk == "case c: cannot read or write /data/x.npz (No such file or directory); check the file and the free disk space"
    other = case_message(KeyError("image"), "c", RESULT)
    assert other == f"case c: stopped by an unexpected error inside sdmtool ('image'); the details are in {RESULT}; please report it"
    long = case_message(ValueError("x" * 500), "c", RESULT)
    assert len(long) < 400 and "\n" not in long


def test_the_exception_record_keeps_class_message_and_traceback():
    try:
        {}["missing"]
    except KeyError as exc:
        keep_traceback(exc)
        record = exception_record(exc)
    assert record["type"] == "builtins.KeyError" and record["message"] == "'missing'"
    assert record["traceback"].startswith("Traceback") and "test_the_exception_record_keeps" in record["traceback"]
