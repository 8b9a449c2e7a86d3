"""The fuzz suite's machinery: a worker process that runs one input at a time under a time limit,
the rules every outcome must keep, and the tally that `make fuzz` prints.

Inputs run in a separate, long-lived worker process (`worker.py`): an input that hangs is stopped
at its time limit (the worker is killed and a fresh one started) and counted as breaking a rule;
the worker's address space is capped, so an input that makes sdmtool allocate without bound fails
there with MemoryError (breaking the rules, as it should) instead of taking the machine's memory.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from hypothesis import HealthCheck, Phase, settings

WORKER = Path(__file__).with_name("worker.py")
SCALE = float(os.environ.get("SDMTOOL_FUZZ_SCALE", "1"))
LONG = "SDMTOOL_FUZZ_SCALE" in os.environ


def examples(quick: int) -> settings:
    """Hypothesis settings for `quick` inputs under `make test`, SCALE times more under `make fuzz`.

    No shrinking: a broken input is recorded (and the test fails once all inputs are tried), so the
    tally counts every input that broke a rule, not just the first.
    """
    return settings(
        max_examples=max(1, int(quick * SCALE)),
        deadline=None,
        derandomize=not LONG,  # `make test` tries the same inputs every time; `make fuzz` passes a seed
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
TIME_LIMIT_S = 30.0  # per input; the slowest shipped recording ingests in well under a second


@dataclass
class Outcome:
    """What one input did: the CLI's exit code and output, or a library call's exception."""

    exit: int | None = None
    stdout: str = ""
    stderr: str = ""
    exception: str | None = None  # an exception that escaped (CLI) or was raised (call): its traceback
    error_type: str | None = None  # the raised exception's class (calls)
    message: str = ""
    hung: bool = False


class Worker:
    """One worker process, restarted after an input that hung or killed it."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None

    def _start(self) -> subprocess.Popen:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(WORKER.parent.parent), str(WORKER.parent)])}
        return subprocess.Popen([sys.executable, str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True, env=env, bufsize=1)

    def ask(self, request: dict, limit_s: float = TIME_LIMIT_S) -> Outcome:
        if self.proc is None or self.proc.poll() is not None:
            self.proc = self._start()
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], limit_s)
        line = self.proc.stdout.readline() if ready else ""
        if not line:  # hung past the limit, or died (e.g. killed for memory)
            died = self.proc.poll() is not None
            self.close()
            return Outcome(hung=not died, exception=None if not died else "the worker process died")
        return Outcome(**json.loads(line))

    def close(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None


def arrays_of(path: str) -> None:
    """Runs in the worker: read a result file and its arrays as a report does."""
    from sdmtool.results.files import CaseResult, read_result

    CaseResult(read_result(Path(path)), Path(path)).arrays()


# ----------------------------------------------------------------------------------- rules


def one_line_error(out: Outcome) -> str | None:
    """The CLI's error: exactly one `error:` line, the last thing it printed on stderr."""
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    if len(errors) != 1 or lines[-1] != errors[0]:
        return f"expected one 'error:' line at the end of stderr, got {out.stderr[-500:]!r}"
    return None


def cli_rule(out: Outcome, exits: set[int], *, one_line: bool = True) -> str | None:
    """Exit in `exits`, never a hang, never a traceback; a failure says so in one line."""
    if out.hung:
        return "hung past the time limit"
    if out.exception is not None:
        return f"uncaught exception:\n{out.exception[-1500:]}"
    if "Traceback" in out.stderr or "Traceback" in out.stdout:
        return f"a traceback in the output: {out.stderr[-800:]!r}"
    if out.exit not in exits:
        return f"exit {out.exit}, expected one of {sorted(exits)}: {out.stderr[-500:]!r}"
    if out.exit != 0 and one_line:
        return one_line_error(out)
    return None


def refused_rule(out: Outcome, error_type: str) -> str | None:
    """A damaged file must be refused by `error_type`, with a one-line message."""
    if out.hung:
        return "hung past the time limit"
    if out.error_type is None:
        return "accepted a damaged file"
    if out.error_type != error_type:
        return f"raised {out.error_type} instead of {error_type}:\n{(out.exception or '')[-1500:]}"
    if "\n" in out.message.strip() or not out.message.strip():
        return f"the message is not one line: {out.message!r}"
    return None


# ----------------------------------------------------------------------------------- tally


@dataclass
class Tally:
    """Inputs tried and rules broken, per kind; the first few broken inputs are kept for the report."""

    tried: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    accepted: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    broken: dict[str, list[str]] = field(default_factory=lambda: defaultdict(list))
    seconds: dict[str, float] = field(default_factory=lambda: defaultdict(float))

    def record(self, kind: str, what: str, problem: str | None, started: float, accepted: bool = False) -> None:
        """One input of `kind`: the rule it broke (None: none), and whether sdmtool took it as valid."""
        self.tried[kind] += 1
        self.accepted[kind] += int(accepted)
        self.seconds[kind] += time.perf_counter() - started
        if problem is not None:
            self.broken[kind].append(f"{what}: {problem}")

    def check(self, prefix: str) -> None:
        broken = {k: v for k, v in self.broken.items() if k.startswith(prefix) and v}
        assert not broken, "\n".join(f"{k}: {len(v)} input(s) broke a rule; first: {v[0]}" for k, v in broken.items())

    def table(self) -> str:
        rows = [f"{'kind':<30} {'inputs':>8} {'accepted':>9} {'refused':>8} {'broke a rule':>13} {'seconds':>9}"]
        for kind in sorted(self.tried):
            n, ok = self.tried[kind], self.accepted[kind]
            rows.append(f"{kind:<30} {n:>8} {ok:>9} {n - ok:>8} {len(self.broken.get(kind, [])):>13} {self.seconds[kind]:>9.1f}")
        n, ok = sum(self.tried.values()), sum(self.accepted.values())
        rows.append(f"{'all':<30} {n:>8} {ok:>9} {n - ok:>8} {sum(len(v) for v in self.broken.values()):>13} {sum(self.seconds.values()):>9.1f}")
        return "\n".join(rows)

    def as_dict(self) -> dict:
        return {k: {"inputs": self.tried[k], "accepted": self.accepted[k], "broke_a_rule": len(self.broken.get(k, [])),
                    "seconds": round(self.seconds[k], 1),
                    "first_broken": self.broken.get(k, [])[:20]} for k in sorted(self.tried)}
