"""The order results are listed in, the same in the run summary and the report: numbers inside a
name compared by value, so a sweep's "spread=5" comes before "spread=10"."""

from __future__ import annotations

import re


def natural_key(label: str) -> tuple:
    """Sort key that orders the numbers in a label by value: spread 5 before spread 10."""
    return tuple((0, float(part), "") if re.fullmatch(r"\d+(\.\d+)?", part) else (1, 0.0, part)
                 for part in re.split(r"(\d+(?:\.\d+)?)", label))
