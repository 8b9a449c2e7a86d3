"""Claims the README and reports make about themselves: a rerun of `sdmtool report` leaves every
byte of every output file as it was, and, in bitwise mode, the closed loop's distance to the
closest hard location is exactly the copies' spread (it is not in sum-code or arithmetic mode:
reports/table4.md has sum-code 5.60 / 7.37 and arithmetic 3.54 / 3.57 with spread 5).

Breaks each test was seen to catch: a tie among modes named in set order (report/findings.py,
`top_mode`: differs with the string hashing of the process); copies placed with bits flipped by a
draw with replacement (memory/placement.py); the manipulation distances taken over the test
readings instead of the closed-loop predictions (experiments/manipulation.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from fixtures_datasets import write_recipe_file
from recipe_texts import (
    ONE_AND_FIVE_COPIES,
    START_NEAR,
    THEORY_VARIANT,
    arm_text,
    arm_variant,
    nav_variant,
    variants_text,
)

from sdmtool.recipe.load import load_recipe
from sdmtool.runs import runner

RESULTS = variants_text(
    "mini",
    nav_variant("nav-nbc", "nbc", 'copies = 1, radius = "dynamic", calibration_frames = 3'),
    *(arm_variant(f"arm-{mode}", mode, "copies = 1, radius = 10, spread = 5") for mode in ("nbc", "arithmetic")),
    arm_variant("arm-sum-code", "sum-code", "copies = 1, radius = 10, spread = 5", START_NEAR),
    THEORY_VARIANT,
)


def every_byte(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def report(results: Path, out: Path, hash_seed: str) -> None:
    """`sdmtool report` in a process of its own, with its own string hashing (set order)."""
    env = {**os.environ, "PYTHONHASHSEED": hash_seed}
    done = subprocess.run([sys.executable, "-c", "from sdmtool.cli import main; main(prog_name=\"sdmtool\")", "report", str(results), "--out", str(out), "--format", "md,csv,tex", "--no-plots"],
                          capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr


def test_reporting_the_same_results_twice_gives_the_same_bytes_in_every_file(tmp_path, data_dir):
    # Tables, findings and agreement in every format, each report in a process of its own (the
    # figures' bytes on a rerun: tests/test_runner.py::test_report_tables_and_figures). The three
    # manipulation loops make no errors here: the errors finding is a three-way tie, named in order.
    recipe = write_recipe_file(tmp_path, RESULTS.format(nav=data_dir / "nav", arm=data_dir / "arm"))
    summary = runner.run_planned(runner.plan(load_recipe(recipe), tmp_path / "results"), progress=False)
    assert summary.ok, summary.failed
    reports = tmp_path / "reports"
    report(tmp_path / "results", reports, "1")
    before = every_byte(reports)
    # Beside the tables, the folder's marker (which recipes' report it holds, report/folder.py).
    assert {Path(name).suffix for name in before if not name.startswith(".")} == {".md", ".csv", ".tex"}
    assert ".sdmtool-report.json" in before
    assert {"table4.md", "findings.md", "agreement.md", "table1_transitions.md", "manipulation_noisy_readings.md"} <= set(before)
    report(tmp_path / "results", reports, "2")
    after = every_byte(reports)
    assert sorted(after) == sorted(before)
    assert [name for name in before if after[name] != before[name]] == []
    assert "| most prediction errors (a loop that did not reach the end counts one more) | manipulation | 1 | bitwise | tie: arithmetic, bitwise, sum-code |" in after["findings.md"].decode()


ARM = arm_text("spread", "spread = {spread}", tail=ONE_AND_FIVE_COPIES)


@pytest.mark.parametrize("spread", [3, 5])
def test_bitwise_closed_loop_predictions_lie_exactly_the_spread_from_their_closest_location(tmp_path, data_dir, spread):
    # The bitwise loop recalls a learnt item exactly; presented as the next address it is the
    # address of the next datum, whose copies were each placed `spread` bits away.
    text = ARM.format(arm=data_dir / "arm", spread=spread)
    planned = runner.plan(load_recipe(write_recipe_file(tmp_path, text)), tmp_path / "r")
    for p in planned:
        metrics, _ = runner.execute_case(p.payload())
        assert metrics["errors"] == 0 and metrics["did_not_finish"] == 0, p.case.name
        assert metrics["dist_closest"] == spread, p.case.name
