"""Writing one report table in each asked format (`<stem>.md`, `.csv`, `.tex`), atomically, and
the plain markdown table both the localisation and the trajectory tables use."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd


def markdown_table(shown: pd.DataFrame) -> str:
    """A GitHub markdown table of the frame's (already formatted) cells."""
    header = "| " + " | ".join(shown.columns) + " |\n| " + " | ".join("---" for _ in shown.columns) + " |\n"
    return header + "".join("| " + " | ".join(str(v) for v in row) + " |\n" for row in shown.astype(str).values.tolist())


def write_table_files(table: pd.DataFrame, stem: str, render: Callable[[pd.DataFrame, str], str], out_dir: Path,
                      formats: list[str]) -> list[Path]:
    """`<stem>.<fmt>` for each format, `render(table, fmt)` written atomically."""
    from sdmtool.atomic import atomic_write_bytes

    written = []
    for fmt in formats:
        path = out_dir / f"{stem}.{fmt}"
        atomic_write_bytes(path, render(table, fmt).encode())
        written.append(path)
    return written
