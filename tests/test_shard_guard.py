"""The footprint guard per worker (issue 23): a case that fits the cluster but no single worker
runs sharded, with the single-process results; one that fits nowhere is refused before anything
starts, in one line naming the recipe key to change. The shipped example
recipes/examples/sharded-needed.toml runs end to end on two local workers limited to 1.5 GiB each.

Breaks these tests were seen to catch (each made once, then undone): the per-worker share without
the case's own parts (the unit tests' shard counts and figures move); the executor not passing the
chosen shards on to the case (the note is printed, but the memory runs whole on one worker, whose
nanny stops it at its limit: the run fails).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from sdmtool.cli import main
from sdmtool.errors import RecipeError
from sdmtool.runs import footprint

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "recipes" / "examples" / "sharded-needed.toml"
NAV = ROOT / "datasets" / "recordings" / "navigation"
GiB, MiB = 2**30, 2**20


def _sharded_size(gib_rest: float, gib_memory: float) -> footprint.Footprint:
    """A shardable case: `gib_rest` that stays with the case, `gib_memory` of hard locations
    (their scan buffers folded into the split)."""
    return footprint.Footprint("big", {"hard locations": int(gib_memory * GiB), "process": int(gib_rest * GiB)},
                               "memory.n_locations (now 9)", 9, 1, (0, int(gib_memory * GiB)))


def test_a_case_too_big_for_one_worker_gets_the_fewest_shards_that_fit():
    workers = [footprint.WorkerMemory(f"w{k}", 1, 4 * GiB, "its memory limit") for k in range(4)]
    assert footprint.check_workers([_sharded_size(1, 2)], workers) == {}  # fits one worker: left alone
    assert footprint.check_workers([_sharded_size(1, 5)], workers) == {"big": 2}  # 1 + 2.5 + 0.25 GiB
    assert footprint.check_workers([_sharded_size(1, 7)], workers) == {"big": 3}  # 1 + 2.33 + 0.25 GiB
    small = footprint.Footprint("small", {"process": GiB}, "x")
    assert footprint.check_workers([_sharded_size(1, 7), small], workers) == {"big": 3}


def test_a_case_that_fits_nowhere_names_the_key_to_change():
    workers = [footprint.WorkerMemory(f"w{k}", 1, 4 * GiB, "its memory limit") for k in range(2)]
    with pytest.raises(RecipeError, match=r"^case big needs about 11.0 GiB \(.*\), and split over all 2 workers "
                                          r"\(memory.shards = 2\) about 6.25 GiB on each, but worker w0 may use 4.00 GiB "
                                          r"\(its memory limit\); lower memory.n_locations \(now 9\), or add workers"):
        footprint.check_workers([_sharded_size(1, 10)], workers)
    chosen = footprint.Footprint("big", {"hard locations": 9 * GiB, "process": GiB}, "memory.n_locations (now 9)", 9, 2, (0, 9 * GiB))
    four = workers + [footprint.WorkerMemory(f"w{k}", 1, 4 * GiB, "its memory limit") for k in (2, 3)]
    with pytest.raises(RecipeError, match=r"^case big split over memory.shards = 2 needs about 5.75 GiB on one worker "
                                          r"but worker w0 may use 4.00 GiB .*; raise memory.shards to 4$"):
        footprint.check_workers([chosen], four)
    unshardable = footprint.Footprint("theory", {"hard locations": 9 * GiB}, "protocol.n_locations (now 9)")
    with pytest.raises(RecipeError, match=r"^case theory needs about 9.00 GiB .* lower protocol.n_locations \(now 9\), or start workers"):
        footprint.check_workers([unshardable], four)


@pytest.fixture(scope="module")
def lizard(tmp_path_factory) -> Path:
    """The example recipe beside a dataset ingested from the shipped Lizard recordings (learn, repeat1)."""
    root = tmp_path_factory.mktemp("lizard")
    (root / "recipes" / "examples").mkdir(parents=True)
    shutil.copy(EXAMPLE, root / "recipes" / "examples" / EXAMPLE.name)
    done = CliRunner().invoke(main, ["ingest", str(NAV / "lizard_learn"), str(NAV / "lizard_repeat1.bag"), "--kind", "navigation",
                                     "--image-topic", "/camera/image_raw/compressed", "--out", str(root / "datasets" / "lizard")])
    assert done.exit_code == 0, done.output
    return root


def _outcome(out: Path) -> tuple:
    record = json.loads((out / "sharded-needed" / "sharded-needed.json").read_text())
    record["metrics"].pop("seconds")
    return record["hash"], record["status"], record["metrics"]


def test_the_example_fits_the_cluster_not_one_worker_and_runs_sharded(lizard, monkeypatch):
    monkeypatch.chdir(lizard)
    recipe = f"recipes/examples/{EXAMPLE.name}"
    cli = CliRunner()
    dry = cli.invoke(main, ["run", recipe, "--dry-run", "--scheduler", "local:2:1.5GiB"])
    assert dry.exit_code == 0, dry.output
    assert "(sharded where noted)" in dry.output and "note: case sharded-needed fits no single worker: its memory runs split over 2 shards" in dry.output
    sharded = cli.invoke(main, ["run", recipe, "-q", "--out", "sharded", "--scheduler", "local:2:1.5GiB"])
    assert sharded.exit_code == 0, sharded.output
    assert "split over 2 shards" in sharded.output and "1 ran, 0 already done, 0 failed" in sharded.output
    single = cli.invoke(main, ["run", recipe, "-q", "--out", "single", "-j", "1"])
    assert single.exit_code == 0, single.output
    assert _outcome(lizard / "sharded") == _outcome(lizard / "single")
    # The radius does its job (no fallbacks, no crowding); a uniform memory's summed read may still
    # blend a few views into an index never learnt, and says so (issue 36's warning).
    warnings = [line for line in sharded.output.splitlines() if line.startswith("warning:")]
    assert all("decoded an index the learning run does not have" in w for w in warnings), warnings


def test_the_example_on_workers_too_small_even_together_is_refused_before_anything_starts(lizard, monkeypatch):
    monkeypatch.chdir(lizard)
    result = CliRunner().invoke(main, ["run", f"recipes/examples/{EXAMPLE.name}", "-q", "--out", "refused", "--scheduler", "local:2:800MiB"])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    assert lines[0].startswith("error: case sharded-needed needs about ")
    assert "split over all 2 workers (memory.shards = 2)" in lines[0] and "lower memory.n_locations (now 110000)" in lines[0]
    assert not (lizard / "refused").exists() or not any((lizard / "refused").rglob("*.json"))  # nothing half-written


def test_a_local_memory_limit_is_parsed_and_a_bad_one_is_one_line():
    from sdmtool.cluster import scheduler as cluster

    assert cluster.parse_scheduler("local:2:600MiB") == cluster.Scheduler(local_workers=2, memory_limit=600 * MiB)
    assert cluster.parse_scheduler("local:3:1.5GB").memory_limit == 1_500_000_000
    result = CliRunner().invoke(main, ["run", "nosuch.toml", "--scheduler", "local:2:12parsecs"])
    assert result.exit_code == 2 and result.output.strip() == (
        "error: --scheduler local:2:12parsecs: the memory limit per worker must be a size of at least 64MiB "
        "(local:N:SIZE, e.g. local:2:4GiB)")


class _HeldTask:
    """A Dask task that finishes when the test says so."""

    def __init__(self, payload):
        self.payload, self.callbacks = payload, []

    def add_done_callback(self, callback):
        self.callbacks.append(callback)

    def result(self):
        return True, self.payload["case"]["name"]

    def finish(self):
        for callback in self.callbacks:
            callback(self)


class _HoldingClient:
    def __init__(self):
        self.tasks = []

    def submit(self, captured, fn, payload, pure=True):
        self.tasks.append(_HeldTask(payload))
        return self.tasks[-1]


def _payload(name: str, shards: int = 1) -> dict:
    return {"case": {"name": name, "memory": {"shards": shards}}}


def test_sharded_cases_run_one_at_a_time_beside_unsharded_ones():
    # Each sharded case puts a shard on every worker: two at once could fill the workers' memory.
    from sdmtool.cluster import scheduler as cluster

    client = _HoldingClient()
    executor = cluster.DaskExecutor(client, {}, shards={"big-b": 2})
    a = executor.submit(len, _payload("big-a", 3))  # sharded by its recipe
    b = executor.submit(len, _payload("big-b"))  # sharded by the guard's choice
    c = executor.submit(len, _payload("small"))
    assert [t.payload["case"]["name"] for t in client.tasks] == ["big-a", "small"]
    client.tasks[0].finish()
    assert a.result() == "big-a" and [t.payload["case"]["name"] for t in client.tasks] == ["big-a", "small", "big-b"]
    assert client.tasks[2].payload["case"]["memory"]["shards"] == 2  # the chosen shards travel with it
    client.tasks[2].finish()
    client.tasks[1].finish()
    assert b.result() == "big-b" and c.result() == "small"
