"""Result files carry their own checksums: a changed byte (even one that leaves valid JSON), a file
from an older sdmtool, or arrays from another case are refused in one line by `report`, and
`run` says so and computes the case again."""

from __future__ import annotations

import json

from click.testing import CliRunner
from outputs import finished_run

from sdmtool.cli import main
from sdmtool.results.files import RESULT_SCHEMA, encode_result, read_result


def report_error(folder, tmp_path) -> str:
    result = CliRunner().invoke(main, ["report", str(folder), "--out", str(tmp_path / "rep"), "--no-plots"])
    assert result.exit_code == 1 and "Traceback" not in result.output and not (tmp_path / "rep").exists()
    (line,) = [line for line in result.output.splitlines() if line.startswith("error:")]
    return line


def test_a_changed_figure_that_leaves_valid_json_is_refused_then_recomputed(tmp_path, data_dir):
    recipe, out = finished_run(tmp_path, data_dir)
    folder = out / "mini"
    path = folder / "nav_encoding=nbc.json"
    text = path.read_text()
    changed = text.replace('"errors": ', '"errors": 1', 1)  # still JSON, a different figure
    assert changed != text and json.loads(changed)
    path.write_text(changed)
    assert report_error(folder, tmp_path) == f"error: {path}: damaged result file (its checksum does not match its content); rerun its recipe"
    again = CliRunner().invoke(main, ["run", str(recipe), "--out", str(out), "-q", "-j", "1"])
    assert again.exit_code == 0 and "1 ran, 3 already done" in again.output
    assert f"note: {path}: damaged result file" in again.output and "computing case nav_encoding=nbc again" in again.output
    assert read_result(path)["status"] == "ok"


def test_reformatted_json_with_the_same_content_is_refused(tmp_path, data_dir):
    _, out = finished_run(tmp_path, data_dir)
    folder = out / "mini"
    path = folder / "arm_encoding=nbc.json"
    path.write_text(json.dumps(json.loads(path.read_text())))  # same record, another layout of the bytes
    assert "damaged result file" in report_error(folder, tmp_path)


def test_a_result_from_an_older_sdmtool_is_refused_then_recomputed(tmp_path, data_dir):
    recipe, out = finished_run(tmp_path, data_dir)
    folder = out / "mini"
    path = folder / "arm_encoding=arithmetic.json"
    record = json.loads(path.read_text())
    for key in ("checksum", "arrays_sha256"):
        record.pop(key)
    path.write_text(json.dumps({**record, "schema": 1}, indent=2, sort_keys=True))
    assert report_error(folder, tmp_path) == (f"error: {path}: result schema 1, expected {RESULT_SCHEMA} "
                                             "(written by another sdmtool version); rerun its recipe")
    again = CliRunner().invoke(main, ["run", str(recipe), "--out", str(out), "-q", "-j", "1"])
    assert "1 ran, 3 already done" in again.output


def test_arrays_of_another_case_are_refused_then_recomputed(tmp_path, data_dir):
    recipe, out = finished_run(tmp_path, data_dir)
    folder = out / "mini"
    mine, other = folder / "nav_encoding=nbc.npz", folder / "nav_encoding=arithmetic.npz"
    mine.write_bytes(other.read_bytes())
    result = CliRunner().invoke(main, ["report", str(folder), "--out", str(tmp_path / "rep")])  # the plots read the arrays
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert f"error: {mine}: damaged or foreign arrays file (its hash does not match nav_encoding=nbc.json); rerun its recipe" in result.output
    again = CliRunner().invoke(main, ["run", str(recipe), "--out", str(out), "-q", "-j", "1"])
    assert "1 ran, 3 already done" in again.output


def test_encoded_results_read_back_as_written():
    record = {"case": {"name": "c", "recipe": "r"}, "status": "ok", "metrics": {"x": float("nan"), "n": 3, "big": 1e300}}
    data = encode_result(record, "ab" * 32)
    assert data == encode_result(record, "ab" * 32)  # one canonical form
    parsed = json.loads(data)
    assert parsed["schema"] == RESULT_SCHEMA and parsed["arrays_sha256"] == "ab" * 32 and len(parsed["checksum"]) == 64
