"""Run the sdmtool command line with one function made to pause at a known point, so that a test
can send a real signal to a real process exactly there.

    python pause_driver.py MODULE:NAME before|after N MARKER -- sdmtool arguments...

On the N-th call of MODULE.NAME (before or after the call itself) the driver writes its pid to
MARKER and sleeps; the test waits for MARKER, then signals the process.
"""

from __future__ import annotations

import faulthandler
import functools
import importlib
import os
import signal
import sys
import time
from pathlib import Path


def pause_at(target: str, when: str, nth: int, marker: Path) -> None:
    module_name, _, name = target.partition(":")
    module = importlib.import_module(module_name)
    original = getattr(module, name)
    calls = [0]

    def pause() -> None:
        marker.write_text(str(os.getpid()))
        # Short sleeps, not one long one: a signal that lands after the marker is written but
        # before the sleep's system call starts only sets Python's flag (no EINTR), and one
        # time.sleep(120) would run to its end before the handler raises. Each short sleep's
        # return runs a pending handler.
        for _ in range(1200):
            time.sleep(0.1)

    @functools.wraps(original)
    def paused(*args, **kwargs):
        calls[0] += 1
        if calls[0] == nth and when == "before":
            pause()
        result = original(*args, **kwargs)
        if calls[0] == nth and when == "after":
            pause()
        return result

    setattr(module, name, paused)


if __name__ == "__main__":
    target, when, nth, marker, separator, *arguments = sys.argv[1:]
    assert separator == "--" and when in {"before", "after"}
    # The dispositions of a command started in the foreground, whatever this one inherited: a shell
    # starts background jobs (`make test &`, `nohup ... &`) with SIGINT ignored, which a child keeps.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # a test that times out asks for the stacks
    pause_at(target, when, int(nth), Path(marker))
    from sdmtool.cli import main

    main(arguments, prog_name="sdmtool")
