"""A study recipe's `report.group_by`: each value of the named case key gets its own Table IV rows,
findings and agreement, in the numbers' order (recipes/manipulation_spread.toml groups by the
copies' spread), and a key that names no value of the case is refused in one line.

Breaks these tests were seen to catch: the report labelling rows by the recipe alone (the two
spreads' rows pooled into one agreement); the groups sorted as text (spread 10 before spread 5).
"""

from __future__ import annotations

import re

import pandas as pd
from click.testing import CliRunner
from fixtures_datasets import write_recipe_file
from recipe_texts import ONE_AND_FIVE_COPIES, arm_text

from sdmtool.cli import main
from sdmtool.recipe.load import load_recipe

STUDY = arm_text("study", "seed = 1", tail='[report]\ngroup_by = "memory.spread"\nplots = false\n'
                 "[sweep]\n\"memory.spread\" = [5, 10]\n" + ONE_AND_FIVE_COPIES)


def test_each_spread_gets_its_own_rows_findings_and_agreement_in_the_numbers_order(tmp_path, data_dir):
    recipe = write_recipe_file(tmp_path, STUDY.format(arm=data_dir / "arm"))
    runner = CliRunner()
    ran = runner.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results"), "--quiet", "-j", "1"])
    assert ran.exit_code == 0, ran.output
    out = tmp_path / "report"
    done = runner.invoke(main, ["report", str(tmp_path / "results" / "study"), "--out", str(out), "--format", "md,csv"])
    assert done.exit_code == 0, done.output
    table = pd.read_csv(out / "table4.csv")
    # One row per spread and copies; in bitwise mode the loop's closest distance is the spread itself,
    # so each group's row holds its own cases' figures, not a pool of both.
    assert list(zip(table["recipe"], table["copies"], table["dist_closest"], strict=True)) == [
        ("study, spread 5", 1, 5.0), ("study, spread 5", 5, 5.0), ("study, spread 10", 1, 10.0), ("study, spread 10", 5, 10.0)]
    findings = (out / "findings.md").read_text()
    assert re.findall(r"^## (study, spread \d+)", findings, flags=re.M) == ["study, spread 5", "study, spread 10"] * 2
    cells = pd.read_csv(out / "agreement.csv")
    closest = cells[cells["metric"] == "dist_closest"]
    assert sorted(zip(closest["recipe"], closest["copies"], closest["ours"], strict=True)) == [
        ("study, spread 10", 1, 10.0), ("study, spread 10", 5, 10.0), ("study, spread 5", 1, 5.0), ("study, spread 5", 5, 5.0)]


def test_grouping_changes_no_result_hash(tmp_path, data_dir):
    grouped = load_recipe(write_recipe_file(tmp_path, STUDY.format(arm=data_dir / "arm"), "grouped.toml"))
    plain = load_recipe(write_recipe_file(tmp_path, STUDY.replace('group_by = "memory.spread"\n', "").format(arm=data_dir / "arm"), "plain.toml"))
    assert [c.report.group_by for c in grouped.cases] == ["memory.spread"] * 4
    assert [c.digest() for c in grouped.cases] == [c.digest() for c in plain.cases]


def test_a_group_key_that_names_no_value_of_the_case_is_one_line_exit_2(tmp_path, data_dir):
    for key, expected in [("memory.sprad", "report.group_by: 'memory.sprad' names no single value of the case"),
                          ("memory", "report.group_by: 'memory' names no single value of the case")]:
        text = STUDY.replace('"memory.spread"\nplots', f'"{key}"\nplots').format(arm=data_dir / "arm")
        recipe = write_recipe_file(tmp_path, text)
        done = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results")])
        assert done.exit_code == 2, done.output
        assert expected in done.output, done.output
        assert "Traceback" not in done.output
        assert not (tmp_path / "results").exists()
