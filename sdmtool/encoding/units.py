"""The manipulation item's unit: the one figure the manipulation domain fits to the paper.

What the paper states (section V-B, VI-B): the item is 12 values as 8-byte doubles (six joint
angles in degrees, the tool's x, y, z and roll, pitch, yaw) plus `seq_id` and `i`; its sum-code
"uses as many bits as for the range for the particular values in our input vector, in our case
22384 in total", and eq. 1 gives a value y in [a, b] y - a ones, one bit per whole unit. So the
sum-code width is the sum over the item's values of (max - min) over the learnt trajectory,
counted in the values' unit. What it leaves open is that unit. In whole degrees and millimetres
(the unit of the tool position is not stated either: millimetres is our choice) the learnt PA10
trajectory gives 4,244 bits, and no PA10 trajectory within the +-255 deg joint limits can give
22,384 (`max_bits_in_degrees` bounds it at 12,298). So the values are counted in a finer
unit u, the same for every value: u degrees of an angle, u millimetres of a position. `fit_unit`
finds the u at which the learnt PA10 trajectory's sum-code is the paper's 22,384 bits, through the
real codec (`unit_fit.py`); `UNIT` is that figure, committed, and `python -m
sdmtool.calibration.unit` (or `make calibrate`) reruns the fit.

That fitted cell is the sum-code rows' vector bits (`FITTED_CELLS`); it is not one of Table IV's
six agreement columns, so every distance, increase and error in the manipulation rows stays a
prediction. Arithmetic distances are taken in the same unit (`codes.FloatNumbers`), so the
arithmetic and sum-code distances of one trajectory can be compared as the paper's can.
"""

from __future__ import annotations

import math
from collections.abc import Callable

PAPER_SUM_CODE_BITS = 22_384  # section VI-B: the manipulation item's sum-code width
# The fitted unit: degrees of a joint or tool angle, millimetres of a tool position, per unit
# (one sum-code bit). Rerun: python -m sdmtool.calibration.unit
UNIT = 0.18
# Which Table IV cells the fit sets, as (domain, mode, copies, column): the report's agreement
# section reports them as fitted. The vector bits are not among the six agreement columns.
FITTED_CELLS: tuple[tuple[str, str, int, str], ...] = (
    ("manipulation", "sum-code", 1, "vector_bits"),
    ("manipulation", "sum-code", 5, "vector_bits"),
)
MM_PER_M = 1000.0
PA10_JOINT_LIMIT_DEG = 255.0  # paper footnote 1


def fit_unit(width_at: Callable[[float], int], target: int = PAPER_SUM_CODE_BITS,
             low: float = 1e-3, high: float = 10.0, steps: int = 60) -> tuple[float, float, float]:
    """(u_low, u_high, u): the interval of units at which `width_at(u)` (a sum-code width, which
    never grows with u) equals `target`, found by bisection, and the unit taken from it: the
    shortest decimal inside the interval. Raises ValueError when no unit gives `target` exactly
    (the width jumps over it)."""
    if not width_at(low) >= target >= width_at(high):
        raise ValueError(f"the width {target} is not between {width_at(low)} (unit {low}) and {width_at(high)} (unit {high})")
    # The smallest unit with width <= target, and the largest with width >= target.
    lo_a, hi_a = low, high
    hi_b, lo_b = high, low
    for _ in range(steps):
        mid = math.sqrt(lo_a * hi_a)
        lo_a, hi_a = (mid, hi_a) if width_at(mid) > target else (lo_a, mid)
        mid = math.sqrt(lo_b * hi_b)
        lo_b, hi_b = (mid, hi_b) if width_at(mid) >= target else (lo_b, mid)
    u_low, u_high = hi_a, lo_b
    if u_low > u_high or width_at(u_low) != target:
        raise ValueError(f"no unit gives exactly {target} bits: the width jumps from {width_at(lo_a)} to {width_at(hi_a)} at {hi_a:.6g}")
    return u_low, u_high, shortest_decimal(u_low, u_high)


def shortest_decimal(low: float, high: float) -> float:
    """The number with the fewest significant digits in [low, high] (the midpoint's rounding)."""
    mid = (low + high) / 2
    for digits in range(1, 17):
        value = float(f"{mid:.{digits}g}")
        if low <= value <= high:
            return value
    return mid


def max_bits_in_degrees(joints: int = 6, reach_mm: float = 1317.0) -> int:
    """An upper bound of the PA10 item's sum-code width counted in whole degrees and millimetres:
    each joint over its whole +-255 deg range, each tool coordinate over the arm's whole reach
    (both sides of the base), each tool angle over 360 deg, i over 256 items."""
    return int(joints * 2 * PA10_JOINT_LIMIT_DEG + 3 * 2 * reach_mm + 3 * 360 + 255 + 1)
