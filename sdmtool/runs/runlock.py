"""Case claims: two `sdmtool run` on the same --out never compute the same case.

A run claims a case just before it computes it by taking an exclusive `flock` on a lock file
beside the result (`.<case>.lock`), and writes its pid, host and start time into it. The kernel
drops a flock when its process dies, however it dies (kill -9 included), so a lock file whose flock
can be taken was left by a run that is gone: it is stale, and the new run takes it over and says
whose it was. On release the file is removed while still locked; a claimer checks, once it holds
the flock, that the file it locked is still the one at the path (else it locked a removed file and
tries again). Linux maps flock onto NFS byte-range locks, so runs on several hosts sharing --out
exclude each other too.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from sdmtool.atomic import signals_held
from sdmtool.errors import ResultsError


@dataclass(frozen=True)
class Holder:
    """Who holds (or held) a lock: as written in the lock file; empty fields if it was unreadable."""

    pid: int | None
    host: str
    since: str

    def __str__(self) -> str:
        if self.pid is None:
            return "another run"
        return f"run pid {self.pid} on {self.host} (claimed at {self.since})"

    def who(self) -> str:
        return "another run" if self.pid is None else f"run pid {self.pid} on {self.host}"


@dataclass
class Claim:
    """A lock this process holds; `stale` names the run that left the lock file, if one did."""

    path: Path
    fd: int
    stale: Holder | None = None

    def release(self) -> None:
        if self.fd < 0:
            return
        with signals_held():
            with contextlib.suppress(OSError):
                self.path.unlink()  # removed while still locked: no one can lock it in between
            os.close(self.fd)
            self.fd = -1


def lock_path(result: Path) -> Path:
    return result.with_name(f".{result.stem}.lock")


def _me() -> bytes:
    since = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": since}).encode()


def _read(fd: int) -> Holder | None:
    try:
        raw = os.pread(fd, 4096, 0)
    except OSError:
        return None
    if not raw:
        return None
    try:
        info = json.loads(raw)
        return Holder(int(info["pid"]), str(info["host"]), str(info["since"]))
    except (ValueError, KeyError, TypeError):
        return Holder(None, "", "")


def try_claim(result: Path) -> Claim | Holder:
    """Claim the case whose result goes to `result`: a Claim, or the Holder of a live claim."""
    path = lock_path(result)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read(fd) or Holder(None, "", "")
                os.close(fd)
                return holder
            except BaseException:
                os.close(fd)
                raise
            try:
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the holder removed it between our open and our flock: try again
                os.close(fd)
                continue
            claim = Claim(path, fd, stale=_read(fd))
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, _me(), 0)
            except BaseException:
                claim.release()
                raise
            return claim
    except OSError as exc:
        raise ResultsError(f"{path.parent}: cannot write there ({exc.strerror or exc}); a run claims its cases with lock files beside the results") from None
