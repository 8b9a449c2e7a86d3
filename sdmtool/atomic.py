"""Writers that never leave half a file: write beside the target under a temporary name, flush it to
disk, rename. A failure at any step (disk full, a read-only folder, an interrupt) removes the
temporary file and leaves the previous file at the target as it was.

`signals_held` keeps Ctrl-C and SIGTERM from landing in the middle of a swap or a clean-up (they are
delivered when it ends), so an interrupt is always followed by a finished clean-up.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import BinaryIO

from sdmtool.errors import ResultsError

_HELD = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Run the block without interruption by SIGINT or SIGTERM; one that arrives meanwhile is
    delivered (to the handler in place before) when the block ends. Outside the main thread,
    where Python runs no signal handlers, it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    previous = {s: signal.signal(s, lambda signum, _frame: arrived.append(signum)) for s in _HELD}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        for signum in dict.fromkeys(arrived):
            signal.raise_signal(signum)


def _temporary(path: Path) -> tuple[int, str]:
    """A new temporary file beside `path` (same filesystem, so the rename is atomic), honouring the
    umask (mkstemp alone makes it 0600)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
    except BaseException:
        os.close(fd)
        Path(tmp).unlink(missing_ok=True)
        raise
    return fd, tmp


@contextlib.contextmanager
def _staged(path: Path) -> Iterator[tuple[BinaryIO, str]]:
    """A temporary file for `path`, flushed to disk when the block ends; removed on any error."""
    fd, tmp = _temporary(path)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f, tmp
            f.flush()
            os.fsync(f.fileno())  # a full disk may only say so here, before the rename
    except BaseException:
        with signals_held():
            Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_open(path: Path) -> Iterator[BinaryIO]:
    """A binary file that becomes `path` only when the block finishes; on any error it is removed.

    Creating the folder or the temporary file, writing, flushing or renaming may raise OSError;
    the caller names the path in its own error type.
    """
    with _staged(path) as (f, tmp):
        yield f
    with signals_held():
        try:
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def write_together(files: Sequence[tuple[Path, bytes]]) -> None:
    """Write several files so that none changes unless all were written in full: each goes to a
    temporary name first, and the renames (which need no space) come last, in the order given."""
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in files:
            with _staged(path) as (f, tmp):
                f.write(data)
            staged.append((tmp, path))
        with signals_held():
            while staged:
                tmp, path = staged[0]
                os.replace(tmp, path)
                staged.pop(0)
    except BaseException:
        with signals_held():
            for tmp, _ in staged:
                Path(tmp).unlink(missing_ok=True)
        raise


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _owner(name: str, marker: str) -> int | None:
    """The pid in a staging name `.<target>.<marker>-<pid>[-suffix]`, or None if it has none."""
    digits = name.split(marker, 1)[1].split("-", 1)[0]
    return int(digits) if digits.isdigit() else None


def clear_stale(path: Path) -> None:
    """Remove what a writer killed outright (`kill -9`, a power cut) left beside `path`: its staging
    folder `.<name>.tmp-<pid>` and the previous copy `.<name>.old-<pid>` it had moved aside, once the
    process <pid> is gone. A previous copy whose target is missing (killed between the two renames
    of a swap) is put back instead, so nothing that was finished is lost."""
    parent = path.parent
    if not parent.is_dir():
        return
    with signals_held():
        for marker in (".old-", ".tmp-"):
            for stale in sorted(parent.glob(f".{glob.escape(path.name)}{marker}*")):
                pid = _owner(stale.name, f".{path.name}{marker}")
                if pid is None or pid == os.getpid() or _alive(pid):
                    continue
                inner = stale / f"{path.name}.old"  # where the recording writer keeps the previous copy
                previous = stale if marker == ".old-" else inner
                if previous.exists() and not path.exists():
                    previous.rename(path)
                if stale.is_dir():
                    shutil.rmtree(stale, ignore_errors=True)
                else:
                    stale.unlink(missing_ok=True)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically; a failed write (a full disk, a read-only folder) is a
    ResultsError naming the file, and the previous file at `path` stays as it was."""
    try:
        with atomic_open(path) as f:
            f.write(data)
    except OSError as exc:
        raise ResultsError(cannot_write(path, exc)) from None


def cannot_write(path: Path, exc: OSError) -> str:
    return f"{path}: cannot write there ({exc.strerror or exc}); the previous file, if any, is unchanged"
