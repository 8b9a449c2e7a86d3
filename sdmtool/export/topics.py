"""Topic names from run labels: labels may hold any character, topics keep to a safe few."""

from __future__ import annotations

import re

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


def topic_names(prefix: str, labels: list[str]) -> list[str]:
    """`prefix/label` per label, unsafe characters as `_`; a name taken already gets `_2`, `_3`, ..."""
    names: list[str] = []
    for label in labels:
        base = f"{prefix}/{_UNSAFE.sub('_', label) or '_'}"
        name, k = base, 1
        while name in names:
            k += 1
            name = f"{base}_{k}"
        names.append(name)
    return names
