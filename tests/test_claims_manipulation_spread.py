"""The claim of `reports/manipulation_spread/` (recipes/manipulation_spread.toml, docs/memory.md,
"Agreement with the paper"): over the copies' spreads 1 to 20 units, the one placement choice the
paper leaves open, no spread brings 27 of Table IV's 36 manipulation cells within 2x of the
paper's; the most is 23, at spread 8, and the shipped spread 5 gives Table IV's 15. Run as the
recipe is, on the shipped PA10 recordings.

Breaks it was seen to catch: the spread ignored by the placement (every group the same).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from click.testing import CliRunner

from sdmtool.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_no_copy_spread_brings_27_of_the_36_manipulation_cells_within_2x(pa10, tmp_path):
    recipe = tmp_path / "manipulation_spread.toml"
    recipe.write_text((ROOT / "recipes/manipulation_spread.toml").read_text().replace('"../datasets/pa10"', f'"{pa10}"'))
    runner = CliRunner()
    ran = runner.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results"), "--quiet", "-j", "1"])
    assert ran.exit_code == 0, ran.output
    done = runner.invoke(main, ["report", str(tmp_path / "results" / "manipulation_spread"), "--out", str(tmp_path / "report"), "--format", "csv"])
    assert done.exit_code == 0, done.output
    cells = pd.read_csv(tmp_path / "report" / "agreement.csv")
    within = {label.rsplit(" ", 1)[-1]: int((g["factor"] <= 2).sum()) for label, g in cells.groupby("recipe")}
    assert all(len(g) == 36 for _, g in cells.groupby("recipe"))
    assert within == {"1": 10, "3": 13, "5": 15, "8": 23, "10": 21, "12": 22, "15": 19, "20": 19}
    assert max(within.values()) < 27
