"""Rerun the manipulation domain's one calibrated figure: the unit at which the learnt PA10
trajectory's sum-code is the paper's 22,384 bits (`units.py` says why and what it sets).

    python -m sdmtool.calibration.unit        # or: make calibrate

It prints the width in whole degrees and millimetres, the bound no PA10 trajectory can pass in
those units, the interval of units that give 22,384 bits and the one taken, and checks the
committed `UNIT`. Needs datasets/pa10 (the ingest line of `make reproduce`).
"""

from __future__ import annotations

from sdmtool.encoding.units import PAPER_SUM_CODE_BITS, UNIT, fit_unit, max_bits_in_degrees


def learnt_records(dataset_path: str = "datasets/pa10", learn: str = "pa10_learn") -> dict:
    """The learnt run's item records (as the manipulation protocol makes them)."""
    from sdmtool.dataset import load_dataset
    from sdmtool.recipe.case_layout import run_records

    dataset = load_dataset(dataset_path)
    k = [s.label for s in dataset.sequences].index(learn)
    return run_records(dataset.sequences[k], k, dataset.kind)


def sum_code_width(records: dict, unit: float) -> int:
    """The sum-code width of the manipulation item with the learnt ranges of `records` at `unit`:
    the real path (the manipulation preset, the learnt ranges, the sum-code codec)."""
    from sdmtool.encoding.codec import make_codec
    from sdmtool.encoding.layout import manipulation_layout, trajectory_ranges

    joints = len([name for name in records if name[:1] == "j" and name[1:].isdigit()])
    layout = trajectory_ranges(manipulation_layout(joints, pose="x" in records), records, unit)
    return make_codec(layout, "sum-code").width


def main() -> None:
    records = learnt_records()
    cache: dict[float, int] = {}

    def width_at(unit: float) -> int:
        if unit not in cache:
            cache[unit] = sum_code_width(records, unit)
        return cache[unit]

    u_low, u_high, unit = fit_unit(width_at)
    print(f"in whole degrees and millimetres the learnt PA10 trajectory gives {width_at(1.0):,} sum-code bits; "
          f"no PA10 trajectory can give more than {max_bits_in_degrees():,}")
    print(f"the paper's {PAPER_SUM_CODE_BITS:,} bits: every unit in [{u_low:.6f}, {u_high:.6f}] deg (mm) gives it; taken: {unit:g}")
    print(f"shipped UNIT = {UNIT:g}: {width_at(UNIT):,} bits" + ("" if width_at(UNIT) == PAPER_SUM_CODE_BITS else " (rerun gave another unit: update UNIT)"))


if __name__ == "__main__":
    main()
