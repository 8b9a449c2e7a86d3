"""Make writes under one folder fail the way a full disk or a read-only folder does, at the writer
itself, so it works as root too (root writes into a chmod'ed read-only folder regardless).

`failing_writes(monkeypatch, folder, errno.ENOSPC, after_bytes=N)`: files opened for writing under
`folder` accept N bytes, then every write raises OSError(ENOSPC), as a disk that fills up does.
`failing_writes(monkeypatch, folder, errno.EROFS)`: creating a file or folder under `folder` raises.
Reads, and files elsewhere, are untouched.
"""

from __future__ import annotations

import builtins
import errno
import io
import os
from pathlib import Path

_WRITE_MODES = ("w", "a", "x", "+")


def _path_of(file) -> Path | None:  # noqa: ANN001 - a path, a str, or a file descriptor
    if isinstance(file, int):
        try:
            return Path(os.readlink(f"/proc/self/fd/{file}"))
        except OSError:
            return None
    if isinstance(file, (str, os.PathLike)):
        return Path(os.path.abspath(file))
    return None


class _FillingFile:
    """A file that takes `budget` more bytes, then fails every write with `error`."""

    def __init__(self, inner, budget: list[int], error: int) -> None:  # noqa: ANN001
        self._inner, self._budget, self._error = inner, budget, error

    def write(self, data) -> int:  # noqa: ANN001
        size = len(memoryview(data).cast("B")) if not isinstance(data, str) else len(data)
        if size > self._budget[0]:
            raise OSError(self._error, os.strerror(self._error))
        self._budget[0] -= size
        return self._inner.write(data)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._inner.close()

    def __iter__(self):
        return iter(self._inner)

    def __getattr__(self, name: str):
        return getattr(self._inner, name)


def failing_writes(monkeypatch, folder: Path, error: int, *, after_bytes: int = 0) -> None:  # noqa: ANN001
    folder = Path(os.path.abspath(folder))
    budget = [after_bytes]
    creating_fails = error != errno.ENOSPC  # a full disk still lets one create (empty) files
    real_open, real_os_open, real_mkdir = io.open, os.open, os.mkdir

    def under(path: Path | None) -> bool:
        return path is not None and (path == folder or folder in path.parents)

    def fake_open(file, mode="r", *args, **kwargs):  # noqa: ANN001
        writing = any(m in mode for m in _WRITE_MODES)
        path = _path_of(file)
        if writing and creating_fails and under(path):
            raise OSError(error, os.strerror(error), str(path))
        handle = real_open(file, mode, *args, **kwargs)
        return _FillingFile(handle, budget, error) if writing and under(path) else handle

    def fake_os_open(path, flags, *args, **kwargs):  # noqa: ANN001
        if flags & os.O_CREAT and creating_fails and under(_path_of(path)):
            raise OSError(error, os.strerror(error), str(path))
        return real_os_open(path, flags, *args, **kwargs)

    def fake_mkdir(path, *args, **kwargs):  # noqa: ANN001
        if creating_fails and under(_path_of(path)):
            raise OSError(error, os.strerror(error), str(path))
        return real_mkdir(path, *args, **kwargs)

    monkeypatch.setattr(io, "open", fake_open)
    monkeypatch.setattr(builtins, "open", fake_open)
    monkeypatch.setattr(os, "open", fake_os_open)
    monkeypatch.setattr(os, "mkdir", fake_mkdir)
