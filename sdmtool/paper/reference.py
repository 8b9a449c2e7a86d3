"""The paper's Table IV (Jockel, Mendes et al. 2009), shipped inside the package.

Units (from the reference notes): bitwise and sum-code distances are bits (Hamming); arithmetic
distances are sums of absolute differences; navigation errors are the mean over six test runs.
"""

from __future__ import annotations

from importlib.resources import files

import pandas as pd

KEY = ["domain", "mode", "copies"]
METRICS = ["dist_closest", "dist_second", "inc_second_pct", "dist_mean_all", "inc_mean_pct", "errors"]


def paper_table4() -> pd.DataFrame:
    """One row per (domain, mode, copies) with the printed figures; `access_radius` is 10, 15 or 'dyn'."""
    with files("sdmtool.report").joinpath("data/table4.csv").open() as f:
        table = pd.read_csv(f, dtype={"access_radius": str})
    return table.set_index(KEY).sort_index()
