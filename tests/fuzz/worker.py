"""The fuzz worker: reads one JSON request per line, runs it, answers one JSON line.

    {"cli": [arguments]}                 the sdmtool command line, through click's CliRunner
    {"call": "module:function", "args"}  a library call; its exception's class and message come back

The address space is capped (SDMTOOL_FUZZ_MEMORY_GB, default 8) so that unbounded allocation
shows up as MemoryError rather than as a machine out of memory.
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import resource
import sys
import traceback


def _cap_memory() -> None:
    limit = int(float(os.environ.get("SDMTOOL_FUZZ_MEMORY_GB", "8")) * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def _cli(arguments: list[str]) -> dict:
    from click.testing import CliRunner

    from sdmtool.cli import main

    result = CliRunner().invoke(main, arguments)
    escaped = None
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        escaped = "".join(traceback.format_exception(*result.exc_info))
    return {"exit": result.exit_code, "stdout": result.stdout, "stderr": result.stderr, "exception": escaped}


def _call(target: str, args: list) -> dict:
    module, _, name = target.partition(":")
    try:
        function = functools.reduce(getattr, name.split("."), importlib.import_module(module))
        function(*args)
    except Exception as exc:  # noqa: BLE001 - the rules judge which exception it was
        kind = type(exc)
        return {"error_type": f"{kind.__module__}.{kind.__qualname__}", "message": str(exc),
                "exception": "".join(traceback.format_exception(exc))}
    return {}


def main() -> None:
    _cap_memory()
    # Answers go out on a copy of stdout; whatever else writes to file descriptor 1 goes nowhere.
    answers = os.fdopen(os.dup(1), "w")
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    for line in sys.stdin:
        request = json.loads(line)
        answer = _cli(request["cli"]) if "cli" in request else _call(request["call"], request.get("args", []))
        answers.write(json.dumps(answer) + "\n")
        answers.flush()


if __name__ == "__main__":
    main()
