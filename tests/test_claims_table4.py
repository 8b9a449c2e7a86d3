"""Claim: a closed loop that did not reach the end of its trajectory shows in Table IV's "Did not
reach the end" column and counts as one more error in the "most prediction errors" finding,
through the real path: the manipulation protocol's metrics, the runner's result files, and
`build_report` (results_table -> findings -> table4 and findings files).

Break this was seen to catch (issue 25): Table IV reading the wrong key for "did not reach the
end" (report/tables.py `results_table`), which made the stalled loop vanish from the table and from
the finding.
"""

from __future__ import annotations

import concurrent.futures as cf
import io

import pandas as pd
from fixtures_datasets import write_recipe_file
from recipe_texts import arm_text, variant
from test_claims import ScriptedMemory

from sdmtool.experiments.setup import CaseMemory
from sdmtool.recipe.load import load_recipe
from sdmtool.report import build_report
from sdmtool.report.findings import ERRORS
from sdmtool.runs import runner

# One variant per encoding, the memory and loop of test_claims.py's scripted runs.
BY_ENCODING = (variant("bitwise", encoding='name = "nbc"') + variant("arithmetic", encoding='name = "arithmetic"')
               + variant("sum-code", encoding='name = "sum-code"'))
RECIPE = arm_text("stall", "copies = 1\nradius = 1", "queries = 5\nmax_steps = 12", None, BY_ENCODING)

# Predicted indices per encoding (40 learnt items, last index 39): only the arithmetic loop never
# moves past 5, so it stops at max_steps short of the end; none steps back.
SCRIPTS = {"nbc": [1, 2, 3, 39], "arithmetic": [3, 4, 5], "sum-code": [2, 4, 39]}


def test_a_stalled_loop_shows_in_table4_and_counts_in_the_errors_finding(tmp_path, data_dir, monkeypatch):
    monkeypatch.setattr(CaseMemory, "for_run",
                        lambda self, test: (ScriptedMemory(self.codec, SCRIPTS[self.case.encoding.name]), 1.0, None))
    planned = runner.plan(load_recipe(write_recipe_file(tmp_path, RECIPE.format(arm=data_dir / "arm"))), tmp_path / "results")
    # Threads, not worker processes: the scripted memory reaches every case.
    summary = runner.run_planned(planned, executor_factory=lambda _workers: cf.ThreadPoolExecutor(1), progress=False)
    assert summary.ok, summary.failed
    out = tmp_path / "reports"
    build_report([tmp_path / "results"], out, ["md", "csv"], plots=False)

    table = pd.read_csv(io.StringIO((out / "table4.csv").read_text()))
    by_mode = table.set_index("mode")
    assert list(by_mode.loc[["arithmetic", "bitwise", "sum-code"], "errors"]) == [0, 0, 0]
    assert list(by_mode.loc[["arithmetic", "bitwise", "sum-code"], "did_not_finish"]) == [1, 0, 0]
    lines = (out / "table4.md").read_text().splitlines()
    header = next(line for line in lines if line.startswith("| Recipe |")).split(" | ")
    row = next(line for line in lines if "| manipulation | arithmetic |" in line).split(" | ")
    assert row[header.index("Did not reach the end")] == "1"

    found = pd.read_csv(io.StringIO((out / "findings.csv").read_text()))
    errors = found[(found["finding"] == ERRORS) & (found["copies"].astype(str) == "1")]
    # With no step back anywhere, only the stall tells the modes apart (dropped, it would be a tie).
    assert list(errors["ours"]) == ["arithmetic"]
