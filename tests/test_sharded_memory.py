"""The sharded memory (sdmtool.memory.sharded) gives the single-process SDM's answers bit for bit:
on a real Dask LocalCluster (two worker processes, shards as actors), in this process, and with
memory-mapped shards; saves and loads by shard with checksums; a lost worker is an error, never
a wrong answer."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from sdmtool.errors import MemoryFileError
from sdmtool.memory import SDM
from sdmtool.memory import sharded as sharded_module
from sdmtool.memory.sdm import EmptyMemoryError, MemoryParameterError
from sdmtool.memory.sharded import ShardedSDM, ShardLostError, shard_file

WIDTH = 150
N_ITEMS = 40
MODES = ["bits", "counters", "uint8", "float64"]  # bitwise, sum-code, arithmetic (two dtypes)


def _setup(mode: str, placement: str, copies: int, learn_radius: float | None,
           k: int | None = None) -> tuple[dict, np.ndarray, np.ndarray]:
    """Parameters, items and noisy cues for one case: radii that activate a few locations, and
    (learn_radius None = "read") share some of them at write time."""
    rng = np.random.default_rng(7)
    options: dict = {}
    if mode == "float64":
        items = rng.random((N_ITEMS, WIDTH))
        cues = np.clip(items + rng.normal(0, 0.02, items.shape), 0, 1)
        radius = 21.0  # about 2 sd below the mean L1 distance of random addresses (25)
        options = {"number_dtype": "float64", "value_range": (0.0, 1.0), "alpha": 0.5}
    elif mode == "uint8":
        items = rng.integers(0, 256, (N_ITEMS, WIDTH)).astype(np.uint8)
        cues = np.clip(items.astype(int) + rng.integers(-3, 4, items.shape), 0, 255).astype(np.uint8)
        radius = 85 * WIDTH / 2 * 0.95
        options = {"number_dtype": "uint8", "alpha": 0.5}
    else:
        items = rng.integers(0, 2, (N_ITEMS, WIDTH)).astype(np.uint8)
        cues = items.copy()
        cues[:, :8] ^= 1
        radius = 30
    parameters = dict(storage="numbers" if mode in ("uint8", "float64") else mode,
                      item_width=WIDTH, address_selection=np.arange(0, WIDTH, 2), radius=radius,
                      learn_radius=learn_radius, copies=copies, placement=placement,
                      n_locations=400 if placement == "uniform" else None, seed=3, k=k,
                      **options)
    return parameters, items, cues


def assert_same_recalls(expected: list, got: list) -> None:
    assert len(expected) == len(got)
    for a, b in zip(expected, got, strict=True):
        for name in ("data", "closest", "indices", "distances"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), name
        for name in ("closest_index", "closest_distance", "n_activated", "fallback"):
            x, y = getattr(a, name), getattr(b, name)
            assert type(x) is type(y) and x == y, (name, x, y)


def assert_same_memory(single: SDM, sharded: ShardedSDM, cues: np.ndarray) -> None:
    assert sharded.n_locations_ == single.n_locations_
    assert np.array_equal(sharded.addresses_, single.addresses_)
    assert np.array_equal(sharded.contents_, single.contents_)
    assert np.array_equal(sharded.writes_, single.writes_)
    assert np.array_equal(sharded.distances_many(cues), single.distances_many(cues))
    assert_same_recalls(single.read_many(cues), sharded.read_many(cues))


@pytest.fixture(scope="module")
def client():
    distributed = pytest.importorskip("distributed")
    from sdmtool.cluster import scheduler as cluster

    with cluster.local_cluster(2) as lc, distributed.Client(lc) as c:
        yield c


CASES = [(mode, placement, copies, learn_radius)
         for mode in MODES for placement in ("uniform", "reallocation")
         for copies in (1, 5) for learn_radius in (0, None)]


@pytest.mark.parametrize("mode,placement,copies,learn_radius", CASES)
def test_shards_on_a_dask_cluster_give_the_single_process_answers(client, mode, placement,
                                                                   copies, learn_radius):
    parameters, items, cues = _setup(mode, placement, copies, learn_radius)
    single = SDM(**parameters)
    single.write_many(items)
    if learn_radius is None and placement == "reallocation":
        assert 0 < single.n_locations_ < N_ITEMS * copies  # the case shares locations
    if copies > 1 or learn_radius == 0:
        assert any(r.n_activated > 1 for r in single.read_many(cues))  # reads sum several rows
    for shards in (1, 3):  # one worker holding them all; both, one of them two shards
        sharded = ShardedSDM(shards=shards, client=client, **parameters)
        sharded.write_many(items)
        assert_same_memory(single, sharded, cues)


@pytest.mark.parametrize("mode", MODES)
def test_one_at_a_time_and_k_reads_match(mode):
    parameters, items, cues = _setup(mode, "reallocation", 5, None, k=7)
    single, sharded = SDM(**parameters), ShardedSDM(shards=3, **parameters)
    for item in items[:20]:
        assert np.array_equal(sharded.write(item), single.write(item))
    assert_same_recalls([single.read(c) for c in cues], [sharded.read(c) for c in cues])
    assert_same_recalls(single.read_many(cues), sharded.read_many(cues))
    for cue in cues[:5]:
        for a, b in zip(single.activate(cue), sharded.activate(cue), strict=True):
            assert np.array_equal(a, b)


def test_a_fallback_read_matches():
    # A radius so small that nothing activated holds data: the nearest that does answers.
    parameters, items, cues = _setup("counters", "uniform", 1, 0)
    parameters["radius"] = 0
    single, sharded = SDM(**parameters), ShardedSDM(shards=4, **parameters)
    single.write_many(items[:5])
    sharded.write_many(items[:5])
    expected = single.read_many(cues)
    assert any(r.fallback for r in expected)
    assert_same_recalls(expected, sharded.read_many(cues))



def _scanning(monkeypatch) -> None:
    """Every write scans, as before the append path (the reference it must equal)."""
    monkeypatch.setattr(SDM, "_appends", lambda self: False)


@pytest.mark.parametrize("storage", ["bits", "counters"])
@pytest.mark.parametrize("copies,spread,cap", [(1, None, None), (5, None, None), (5, 0, None),
                                               (5, None, 130), (1, 0, 55)])
def test_appends_without_a_scan_equal_the_scanning_writes(monkeypatch, storage, copies, spread, cap):
    # Learning radius 0 with reallocation: the locations at distance 0 are those with the very
    # address (an index, no scan), and the missing copies are new. Repeated items (and spread 0,
    # copies on their datum's address) find their own locations again; at the cap the nearest.
    rng = np.random.default_rng(11)
    items = rng.integers(0, 2, (60, WIDTH)).astype(np.uint8)
    items[10:20] = items[:10]
    parameters = dict(storage=storage, item_width=WIDTH, address_selection=np.arange(0, WIDTH, 3),
                      radius=30, learn_radius=0, copies=copies, placement="reallocation",
                      n_locations=cap, seed=2, spread=spread)
    fast = SDM(**parameters)
    fast.write_many(items[:40])
    for item in items[40:]:
        fast.write(item)
    monkeypatch.setattr(sharded_module, "SEND_EVERY", 7)  # several batches of queued appends
    shards = []
    for count in (1, 3):
        memory = ShardedSDM(shards=count, **parameters)
        memory.write_many(items[:25])
        for item in items[25:33]:
            memory.write(item)
        memory.write_many(items[33:])
        shards.append(memory)
    with monkeypatch.context() as m:
        _scanning(m)
        scanned = SDM(**parameters)
        scanned.write_many(items)
    if spread == 0 or copies == 1:
        assert scanned.n_locations_ < 60 * copies  # repeats found their locations again
    for memory in (fast, *shards):
        assert memory.n_locations_ == scanned.n_locations_
        assert np.array_equal(memory.addresses_, scanned.addresses_)
        assert np.array_equal(memory.contents_, scanned.contents_)
        assert np.array_equal(memory.writes_, scanned.writes_)
        assert_same_recalls(scanned.read_many(items), memory.read_many(items))



@pytest.mark.parametrize("width,spread,count", [(150, 3, 5), (64, 64, 2), (41_064, 411, 1), (70, 0, 3)])
def test_neighbours_drawn_on_packed_words_are_the_unpacked_ones_packed(width, spread, count):
    # The append path draws reallocated addresses on the packed address: the same draws and bits.
    from sdmtool.memory import placement

    memory = SDM(storage="bits", item_width=width, radius=1, placement="reallocation")
    address = np.random.default_rng(1).integers(0, 2, width).astype(np.uint8)
    unpacked = placement.bits_neighbours(np.random.default_rng(9), address, count, spread)
    packed = placement.bits_neighbour_words(np.random.default_rng(9), memory._pack_words(address[None])[0],
                                            width, count, spread)
    assert np.array_equal(packed, memory._pack_words(unpacked))

def test_reserved_room_changes_no_answer(tmp_path):
    parameters, items, cues = _setup("bits", "reallocation", 5, 0)
    single, reserved = SDM(**parameters), SDM(**parameters)
    reserved.reserve(N_ITEMS * 5)
    sharded = ShardedSDM(shards=2, folder=tmp_path, **parameters)
    sharded.reserve(N_ITEMS * 5)
    for memory in (single, reserved, sharded):
        memory.write_many(items)
    assert reserved._addresses.shape[0] == N_ITEMS * 5  # no growth happened
    assert_same_memory(single, sharded, cues)
    assert_same_recalls(single.read_many(cues), reserved.read_many(cues))

def test_shards_are_balanced_and_deterministic():
    parameters, items, _ = _setup("bits", "reallocation", 5, 0)
    a, b = ShardedSDM(shards=4, **parameters), ShardedSDM(shards=4, **parameters)
    a.write_many(items)
    b.write_many(items)
    assert a.shard_sizes_ == b.shard_sizes_ == [50, 50, 50, 50]
    uniform = ShardedSDM(shards=3, **_setup("bits", "uniform", 1, 0)[0])
    assert uniform.shard_sizes_ == [133, 133, 134]


def test_empty_and_bad_parameters_are_clear():
    parameters, items, cues = _setup("bits", "uniform", 1, 0)
    with pytest.raises(EmptyMemoryError, match="holds no data yet"):
        ShardedSDM(shards=2, **parameters).read(cues[0])
    with pytest.raises(MemoryParameterError, match="shards must be an integer >= 1"):
        ShardedSDM(shards=0, **parameters)
    with pytest.raises(MemoryParameterError, match="activation 'hamming' only"):
        ShardedSDM(shards=2, **{**parameters, "activation": "hyperplane"})
    with pytest.raises(MemoryParameterError, match="radius"):
        ShardedSDM(shards=2, **{**parameters, "radius": -1})


@pytest.mark.parametrize("mode", ["counters", "float64"])
def test_memory_mapped_shards_give_the_same_answers(tmp_path, mode):
    parameters, items, cues = _setup(mode, "reallocation", 5, None)
    single = SDM(**parameters)
    single.write_many(items)
    mapped = ShardedSDM(shards=2, folder=tmp_path / "maps", **parameters)
    mapped.write_many(items)
    assert_same_memory(single, mapped, cues)
    mapped.flush()
    on_disk = np.load(tmp_path / "maps" / "shard-1" / "data.npy", mmap_mode="r")
    assert on_disk.shape[0] >= mapped.shard_sizes_[1]
    assert np.isin(mapped._handles[1].shard.index_, np.arange(1, single.n_locations_, 2)).all()


def test_memory_mapped_uniform_memory(tmp_path):
    parameters, items, cues = _setup("bits", "uniform", 5, 0)
    single = SDM(**parameters)
    single.write_many(items)
    mapped = ShardedSDM(shards=1, folder=tmp_path, **parameters)
    mapped.write_many(items)
    assert isinstance(mapped._handles[0].shard._maps["addresses"], np.memmap)
    assert_same_memory(single, mapped, cues)


@pytest.mark.parametrize("mode", MODES)
def test_save_and_load_by_shard(tmp_path, mode):
    parameters, items, cues = _setup(mode, "reallocation", 5, None)
    single, sharded = SDM(**parameters), ShardedSDM(shards=3, **parameters)
    single.write_many(items[:20])
    sharded.write_many(items[:20])
    sharded.save(tmp_path / "mem")
    assert sorted(p.name for p in (tmp_path / "mem").iterdir()) == [
        "memory.sdm", "shard-0.sdm", "shard-1.sdm", "shard-2.sdm"]
    loaded = ShardedSDM.load(tmp_path / "mem", storage=tmp_path / "maps")
    # Learning goes on as it would have: the placement stream was saved too.
    single.write_many(items[20:])
    loaded.write_many(items[20:])
    assert_same_memory(single, loaded, cues)


def test_a_corrupt_or_mismatched_shard_file_is_refused(tmp_path):
    parameters, items, _ = _setup("counters", "uniform", 1, 0)
    sharded = ShardedSDM(shards=2, **parameters)
    sharded.write_many(items)
    sharded.save(tmp_path)
    blob = bytearray(shard_file(tmp_path, 1).read_bytes())
    blob[200] ^= 1
    shard_file(tmp_path, 1).write_bytes(bytes(blob))
    with pytest.raises(MemoryFileError, match="shard-1.sdm: checksum mismatch"):
        ShardedSDM.load(tmp_path)
    other = ShardedSDM(shards=2, **{**parameters, "n_locations": 10})
    other.write_many(items)
    other.save(tmp_path / "other")
    os.replace(shard_file(tmp_path / "other", 1), shard_file(tmp_path, 1))
    with pytest.raises(MemoryFileError, match=r"its shards hold \[200, 5\] locations, its "
                                              r"placement says \[200, 200\]"):
        ShardedSDM.load(tmp_path)


SHARDED_RECIPE = """
name = "shards"
[memory]
seed = 3
shards = {shards}
[protocol]
queries = 10
seed = 3
[[variant]]
name = "nav"
encoding = {{{{ name = "nbc" }}}}
dataset = {{{{ path = "{{nav}}", learn = "learn", test = ["t1", "t2"] }}}}
layout = {{{{ preset = "navigation", image_size = [20, 16] }}}}
memory = {{{{ copies = 5, radius = "dynamic", learn_radius = "read" }}}}
protocol = {{{{ name = "navigation-replay" }}}}
[[variant]]
name = "arm"
encoding = {{{{ name = "arithmetic" }}}}
dataset = {{{{ path = "{{arm}}", learn = "learn", test = ["noisy"] }}}}
layout = {{{{ preset = "manipulation" }}}}
memory = {{{{ copies = 2, radius = 10 }}}}
protocol = {{{{ name = "manipulation-closed-loop", starts = ["start-near"] }}}}
"""


def _runs_by_shards(client, tmp_path, recipe_text) -> tuple[dict[int, dict], dict[int, int]]:
    """The recipe `recipe_text(shards)` run by the CLI with 1 shard in this process, then with 3
    under --scheduler (the cases on the workers, their memories' shards actors there, one worker
    holding two of a memory's shards): per shard count, the cases' outcomes and how many shards
    the cluster had been given by then."""
    from click.testing import CliRunner
    from test_cluster import outcomes

    from sdmtool.cli import main
    from sdmtool.recipe.load import load_recipe
    from sdmtool.runs import runner

    found, placed = {}, {0: _shards_placed(client)}
    # The 1-shard reference runs inline (-j 1): a process pool would give the same outcomes
    # (tests/test_runner.py::test_process_pool_matches_inline) at two interpreters' start-up.
    for shards, extra in ((1, ["-j", "1"]), (3, ["--scheduler", client.scheduler.address])):
        recipe = tmp_path / f"shards{shards}.toml"
        recipe.write_text(recipe_text(shards))
        out = tmp_path / f"r{shards}"
        result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(out), *extra])
        assert result.exit_code == 0, result.output
        found[shards] = outcomes(runner.plan(load_recipe(recipe), out))
        placed[shards] = _shards_placed(client)
    return found, placed


def test_a_sharded_recipe_runs_on_the_cluster_with_the_unsharded_results(client, tmp_path, data_dir):
    found, _ = _runs_by_shards(client, tmp_path, lambda shards: SHARDED_RECIPE.format(shards=shards).format(
        nav=data_dir / "nav", arm=data_dir / "arm"))
    assert found[3] == found[1] and len(found[1]) == 2


def _shards_placed(client) -> int:
    """How many memory shards (Shard actors) the cluster's scheduler has been given since this was
    first asked (a scheduler plugin keeps their keys: the scheduler's own log is cut at 1,000)."""
    def count(dask_scheduler) -> int:
        from distributed.diagnostics.plugin import SchedulerPlugin

        class ShardKeys(SchedulerPlugin):
            name = "shard-keys"

            def __init__(self) -> None:
                self.keys: set[str] = set()

            def transition(self, key, start, finish, *args, **kwargs) -> None:
                # Only keys on their way to run: an earlier test's actor being let go (memory ->
                # released -> forgotten) after the plugin came is no shard placed now.
                if str(key).startswith("Shard-") and finish not in ("released", "forgotten"):
                    self.keys.add(str(key))

        if ShardKeys.name not in dask_scheduler.plugins:
            dask_scheduler.add_plugin(ShardKeys())
        return len(dask_scheduler.plugins[ShardKeys.name].keys)
    return client.run_on_scheduler(count)


DRIVES_RECIPE = """
name = "shards-drives"
[memory]
seed = 3
shards = {shards}
[protocol]
seed = 3
[[variant]]
name = "drive"
dataset = {{ path = "{lizard}" }}
layout = {{ preset = "navigation" }}
encoding = {{ name = "nbc" }}
memory = {{ copies = 5, radius = "dynamic", learn_radius = "read" }}
protocol = {{ name = "navigation-closed-loop", max_steps = 6, start_sets = [{{ name = "route" }}] }}
[[variant]]
name = "autonomous"
dataset = {{ path = "{lizard}" }}
layout = {{ preset = "navigation" }}
encoding = {{ name = "nbc" }}
memory = {{ copies = 1, radius = "dynamic", calibration_frames = 5 }}
protocol = {{ name = "navigation-autonomous", predict = "closest", max_steps = 6, start_sets = [{{ name = "route", drives = 2 }}] }}
"""


def test_the_drive_and_autonomous_runs_sharded_on_the_cluster_give_the_unsharded_results(client, tmp_path):
    # The two protocols that read one view at a time, as the robot grabs it, on the shipped route.
    from test_drive import LEARN_RECORDING

    from sdmtool.dataset import ingest
    from sdmtool.sim import navigation as nav

    lizard = tmp_path / "lizard"
    ingest([LEARN_RECORDING], kind="navigation", image_topic=nav.COMPRESSED_TOPIC, out=lizard)
    found, placed = _runs_by_shards(client, tmp_path, lambda shards: DRIVES_RECIPE.format(shards=shards, lizard=lizard))
    assert found[3] == found[1] and len(found[1]) == 2
    assert all(status == "ok" for _, status, _, _ in found[1].values())
    # ... and only the cluster runs' memories were split, as actors on the workers: three memories
    # a run (the drive's exact-address probe and its learnt memory, the autonomous runs' memory).
    assert placed[1] == placed[0] and placed[3] - placed[1] == 3 * 3


def test_a_theory_recipe_with_shards_is_refused_in_one_line(tmp_path):
    # The theory checks build their own random memories: shards there would be silently ignored.
    from click.testing import CliRunner

    from sdmtool.cli import main

    recipe = tmp_path / "theory.toml"
    recipe.write_text('name = "t"\n[memory]\nshards = 2\n[protocol]\nname = "theory-activation"\n')
    result = CliRunner().invoke(main, ["run", str(recipe), "--dry-run"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert 'memory.shards: protocol "theory-activation" builds its own memories' in result.output
    assert "1 problem in the recipe" in result.output and result.output.strip().endswith("expected 1")
    recipe.write_text('name = "t"\n[memory]\nshards = 1\n[protocol]\nname = "theory-activation"\n')
    assert CliRunner().invoke(main, ["run", str(recipe), "--dry-run"]).exit_code == 0


def test_a_worker_lost_mid_read_is_an_error_not_an_answer(client, monkeypatch):
    # Last in the file: it kills one of the module cluster's workers (its nanny restarts it).
    parameters, items, cues = _setup("counters", "uniform", 5, 0)
    sharded = ShardedSDM(shards=2, client=client, **parameters)
    sharded.write_many(items)
    victim = client.run(os.getpid)[sharded._handles[1].where]
    reduce = ShardedSDM._reduce
    blocks = []

    def reduce_then_kill(self, replies, m):  # the worker dies after the read's first block
        blocks.append(m)
        if len(blocks) == 1:
            os.kill(victim, signal.SIGKILL)
        return reduce(self, replies, m)

    monkeypatch.setattr(ShardedSDM, "_reduce", reduce_then_kill)
    with pytest.raises(ShardLostError, match=r"memory shard 1 on tcp://.* was lost while "
                                             r"reading .*load the memory again"):
        sharded.read_many(np.repeat(cues, 4, axis=0))  # 160 cues: three blocks
    assert len(blocks) == 1  # no answer was assembled from the shard that was left
