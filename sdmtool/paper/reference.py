"""The paper's reference (Jockel, Mendes et al. 2009), shipped inside the package: its modes, the
activation designs' default k, and its Table IV.

Units (from the reference notes): bitwise and sum-code distances are bits (Hamming); arithmetic
distances are sums of absolute differences; navigation errors are the mean over six test runs.
"""

from __future__ import annotations

from importlib.resources import files
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

# The paper's names for the three modes of Table IV, keyed by our encoding names.
PAPER_MODE = {"nbc": "bitwise", "sum-code": "sum-code", "arithmetic": "arithmetic"}
# Jaeckel's own examples (D = 1000 address bits, about 0.1 % of the locations fire):
# selected coordinates k = 10 (2^-10), hyperplane k = 3 on addresses with 100 ones (0.1^3);
# Karlsson's masks as Jaeckel's selected coordinates.
DEFAULT_K = {"selected-coordinates": 10, "hyperplane": 3, "karlsson": 10}

KEY = ["domain", "mode", "copies"]
METRICS = ["dist_closest", "dist_second", "inc_second_pct", "dist_mean_all", "inc_mean_pct", "errors"]


def paper_table4() -> pd.DataFrame:
    """One row per (domain, mode, copies) with the printed figures; `access_radius` is 10, 15 or 'dyn'."""
    import pandas as pd  # here, not at the top: the memory layer imports this module's constants

    with files("sdmtool.paper").joinpath("table4.csv").open() as f:
        table = pd.read_csv(f, dtype={"access_radius": str})
    return table.set_index(KEY).sort_index()
