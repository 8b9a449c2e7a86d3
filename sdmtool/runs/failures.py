"""A failed case in the tool's own words: one line saying what happened, to which case, and what
to change. The Python exception (its class and traceback) goes into the result file instead.
"""

from __future__ import annotations

import traceback
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from sdmtool.errors import SdmtoolError
from sdmtool.runs.footprint import format_bytes

TRACEBACK_ATTRIBUTE = "sdmtool_traceback"  # set where the case ran, so it survives pickling
_MAX_DETAIL = 200


def _first_line(text: str) -> str:
    line = next((part.strip() for part in text.splitlines() if part.strip()), "")
    return line if len(line) <= _MAX_DETAIL else line[: _MAX_DETAIL - 3] + "..."


def case_message(exc: BaseException, case: str, result: Path) -> str:
    """One line for the user; never a Python class path."""
    if isinstance(exc, SdmtoolError):
        return f"case {case}: {_first_line(str(exc))}"
    if isinstance(exc, MemoryError):
        # numpy's _ArrayMemoryError knows how much it asked for
        asked = getattr(exc, "_total_size", None)
        need = f" (an array of {format_bytes(float(asked))} did not fit)" if asked else ""
        return (f"case {case}: ran out of memory{need}; lower memory.n_locations or memory.copies, "
                "or run fewer cases at once (--jobs)")
    if isinstance(exc, BrokenProcessPool):
        return (f"case {case}: its worker process died before the case finished (killed, perhaps by the "
                "system for want of memory); lower --jobs or the case's memory (memory.n_locations, "
                "memory.copies) and run again")
    if type(exc).__name__ == "KilledWorker":  # Dask's: the case took down its workers again and again
        return (f"case {case}: it stopped every Dask worker that ran it (out of memory or a crash; see the "
                "workers' logs); give the workers more memory (dask worker --memory-limit) or lower the "
                "case's memory (memory.n_locations, memory.copies)")
    if isinstance(exc, OSError):
        where = f" {exc.filename}" if exc.filename else ""
        return (f"case {case}: cannot read or write{where} ({exc.strerror or _first_line(str(exc))}); "
                "check the file and the free disk space")
    detail = _first_line(str(exc))
    return (f"case {case}: stopped by an unexpected error inside sdmtool{f' ({detail})' if detail else ''}; "
            f"the details are in {result}; please report it")


def exception_record(exc: BaseException) -> dict[str, str]:
    """The exception as the result file keeps it: class path, message and traceback text."""
    kind = type(exc)
    text = getattr(exc, TRACEBACK_ATTRIBUTE, None) or "".join(traceback.format_exception(exc))
    return {"type": f"{kind.__module__}.{kind.__qualname__}", "message": str(exc), "traceback": text}


def keep_traceback(exc: BaseException) -> BaseException:
    """Attach the traceback text to the exception, so it reaches the client from any worker."""
    try:
        setattr(exc, TRACEBACK_ATTRIBUTE, "".join(traceback.format_exception(exc)))
    except AttributeError:  # an exception type that refuses attributes keeps what pickling keeps
        pass
    return exc
