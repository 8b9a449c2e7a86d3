"""How a report names and orders its row groups: one per recipe, or, for a study recipe whose
`report.group_by` names a case key, one per value of that key ("manipulation_spread, spread 5")."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import pandas as pd

from sdmtool.recipe.model import dotted_value
from sdmtool.results.order import natural_key


def report_label(case: dict[str, Any]) -> str:
    """The group a result's rows belong to: its recipe's name, plus the `report.group_by` value."""
    key = (case.get("report") or {}).get("group_by")
    if not key:
        return case["recipe"]
    value = dotted_value(case, key)
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return f"{case['recipe']}, {key.rsplit('.', 1)[-1]} {value}"


def in_natural_order(labels: Iterable[str]) -> list[str]:
    return sorted(set(labels), key=natural_key)


def by_label(frame: pd.DataFrame) -> Iterator[tuple[str, pd.DataFrame]]:
    """(label, rows) per value of the frame's "recipe" column (the report label), in natural order."""
    for label in in_natural_order(frame["recipe"]):
        yield label, frame[frame["recipe"] == label]
