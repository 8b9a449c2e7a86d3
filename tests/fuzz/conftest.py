"""Fixtures of the fuzz suite and the table it prints at the end.

`make test` runs a small, fixed (derandomised) sample; `make fuzz` sets SDMTOOL_FUZZ_SCALE for a
long run with a fixed seed, and SDMTOOL_FUZZ_REPORT to keep the figures as JSON.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from fuzzing import SCALE, Tally, Worker  # noqa: E402

_TALLY = Tally()


@pytest.fixture(scope="session")
def tally() -> Tally:
    return _TALLY


@pytest.fixture(scope="session")
def worker():
    w = Worker()
    yield w
    w.close()


def pytest_terminal_summary(terminalreporter) -> None:  # noqa: ANN001
    if not _TALLY.tried:
        return
    terminalreporter.write_sep("=", "fuzzed inputs")
    terminalreporter.write_line(_TALLY.table())
    if path := os.environ.get("SDMTOOL_FUZZ_REPORT"):
        Path(path).write_text(json.dumps({"scale": SCALE, "kinds": _TALLY.as_dict()}, indent=2) + "\n")
