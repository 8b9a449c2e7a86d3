"""The footprint guard: hand-computed estimates, estimates that bound what a case really allocates,
cgroup limits read, and a recipe too big for the memory refused before anything runs."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import pytest
from click.testing import CliRunner
from recipe_texts import nav_text
from test_runner import write_recipe

from sdmtool.cli import main
from sdmtool.errors import RecipeError, UsageError
from sdmtool.recipe.load import load_recipe
from sdmtool.runs import footprint, runner

GiB = 2**30

THEORY = """
name = "th"
[protocol]
name = "theory-activation"
dimensions = [256]
n_locations = 1000
queries = 30
"""

NAV_UNIFORM = nav_text("navu", 'placement = "uniform"\nn_locations = 1000\nradius = 100', "queries = 10")


def planned_cases(tmp_path: Path, data_dir: Path, text: str, name: str = "r.toml") -> list[runner.PlannedCase]:
    return runner.plan(load_recipe(write_recipe(tmp_path, data_dir, text, name)), tmp_path / "out")


def test_theory_estimate_by_hand(tmp_path, data_dir):
    (p,) = planned_cases(tmp_path, data_dir, THEORY)
    f = runner.estimate(p)
    # 256-bit addresses: 4 words (32 B), 32 B of packed contents, an 8-byte write count.
    assert f.parts["hard locations"] == 1000 * (32 + 32 + 8)
    # 30 rows of int64 distances, their concatenation, the radius test, and the cues.
    assert f.parts["scan buffers"] == 2 * 8 * 30 * 1000 + 30 * 1000 + 30 * 256
    assert f.parts["process"] == footprint.PROCESS_BYTES
    assert f.lower.startswith("protocol.n_locations (now 1000)")


def test_navigation_estimate_by_hand(tmp_path, data_dir):
    (p,) = planned_cases(tmp_path, data_dir, NAV_UNIFORM)
    f = runner.estimate(p)
    # 20 x 16 image (2560 address bits = 40 words) + 13 bytes: items of 2664 bits (333 packed bytes).
    row = 40 * 8 + 333 + 8
    # Two test runs: the previous run's memory is still held while the next one is drawn.
    assert f.parts["hard locations"] == row * 2000
    # Two 64-row batches of int64 distances at once, plus the activation bookkeeping.
    assert f.parts["scan buffers"] == 1000 * (8 * 128 + 40)
    # A chunk of test frames' int64 distances to every location and their float64 copy: the
    # runs are shorter than a chunk, so 12 rows; no [truth], so no scoring matrices.
    assert f.parts["frame distances"] == 2 * 8 * 1000 * 12 and "scoring" not in f.parts
    # 12 frames learnt + 2 x 12 replayed, 2664 bytes each (0/1 per bit), four times over.
    assert f.parts["encoded runs"] == 4 * 36 * 2664
    assert f.parts["dataset"] == 3 * (12 * 16 * 20 + 2 * 12 * 8 + 12)
    assert f.lower == "memory.n_locations (now 1000)" and f.hard_locations == 1000


def test_reallocation_is_bounded_by_items_times_copies_capped_by_n_locations(tmp_path, data_dir):
    text = NAV_UNIFORM.replace('placement = "uniform"\nn_locations = 1000', "copies = 5")
    (p,) = planned_cases(tmp_path, data_dir, text)
    assert runner.estimate(p).hard_locations == 12 * 5
    (capped,) = planned_cases(tmp_path, data_dir, text.replace("copies = 5", "copies = 1000\nn_locations = 5000"), "c.toml")
    f = runner.estimate(capped)
    assert f.hard_locations == 5000 and f.lower == "memory.copies (now 1000) or cap memory.n_locations"
    # Grown by 1.5x and copied while growing (2.5 x 5000 rows), the previous run's memory (1.5 x 5000).
    assert f.parts["hard locations"] == (40 * 8 + 333 + 8) * (12500 + 7500)


HEAVY = """
name = "heavy"
[memory]
placement = "uniform"
[[variant]]
name = "arm"
dataset = {{ path = "{arm}", learn = "learn", test = ["noisy"] }}
layout = {{ preset = "manipulation" }}
encoding = {{ name = "nbc" }}
memory = {{ radius = 10, n_locations = 300000 }}
protocol = {{ name = "manipulation-closed-loop", max_steps = 5 }}
[[variant]]
name = "nav"
dataset = {{ path = "{nav}", learn = "learn", test = ["t1", "t2"] }}
layout = {{ preset = "navigation", image_size = [20, 16] }}
encoding = {{ name = "arithmetic" }}
memory = {{ radius = "dynamic", learn_radius = "read", n_locations = 20000 }}
protocol = {{ name = "navigation-replay", queries = 10 }}
"""


def test_the_estimate_bounds_what_a_case_allocates(tmp_path, data_dir):
    # Cases whose memory dominates: uniform bits (scan batches) and uniform numbers written with the
    # dynamic reading radius (learn_radius "read": every location activated, each write blended in
    # float64). numpy reports its arrays to
    # tracemalloc, so the peak below is what the case's arrays really took.
    for p in planned_cases(tmp_path, data_dir, HEAVY):
        working = runner.estimate(p).total - footprint.PROCESS_BYTES
        tracemalloc.start()
        try:
            runner.execute_case(p.payload())
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak <= working <= 2 * peak, (p.case.name, peak, working)


def test_cgroup_limits_v1_and_v2(tmp_path):
    v2 = tmp_path / "v2"
    (v2 / "jobs" / "mine").mkdir(parents=True)
    (v2 / "cgroup.controllers").write_text("memory")
    (v2 / "jobs" / "memory.max").write_text(str(8 * GiB))
    (v2 / "jobs" / "memory.current").write_text(str(3 * GiB))
    (v2 / "jobs" / "memory.stat").write_text(f"anon 1\ninactive_file {1 * GiB}\n")
    (v2 / "jobs" / "mine" / "memory.max").write_text("max")
    proc = tmp_path / "cgroup2"
    proc.write_text("0::/jobs/mine\n")
    # A parent's limit applies; its reclaimable page cache counts as free: 8 - (3 - 1) GiB.
    assert footprint._cgroup_available(v2, proc) == 6 * GiB
    v1 = tmp_path / "v1"
    (v1 / "memory").mkdir(parents=True)
    (v1 / "memory" / "memory.limit_in_bytes").write_text(str(4 * GiB))
    (v1 / "memory" / "memory.usage_in_bytes").write_text(str(1 * GiB))
    (v1 / "memory" / "memory.stat").write_text("total_inactive_file 0\n")
    proc1 = tmp_path / "cgroup1"
    proc1.write_text("4:memory:/docker/abc\n3:cpu:/\n")  # the container's own view: its root is its cgroup
    assert footprint._cgroup_available(v1, proc1) == 3 * GiB
    (v1 / "memory" / "memory.limit_in_bytes").write_text("9223372036854771712")  # no limit
    assert footprint._cgroup_available(v1, proc1) is None


def test_available_memory_reads_this_machine():
    found = footprint.available_memory()
    assert found is not None and found.bytes > 0 and found.source in {"MemAvailable", "cgroup memory limit"}


def _sizes(*gib: float) -> list[footprint.Footprint]:
    return [footprint.Footprint(f"c{k}", {"hard locations": int(g * GiB)}, "memory.n_locations (now 9)") for k, g in enumerate(gib)]


def test_jobs_default_to_what_fits_and_too_many_is_refused():
    room = footprint.Available(10 * GiB, "MemAvailable")
    assert footprint.fitting_jobs(_sizes(4, 4, 4, 1), room, cpus=8) == 2  # 4 + 4 fit, 4 + 4 + 4 do not
    assert footprint.fitting_jobs(_sizes(1, 1, 1, 1), room, cpus=3) == 3  # no more than the CPUs
    assert footprint.fitting_jobs(_sizes(1), room, cpus=8) == 1  # no more than the cases
    assert footprint.fitting_jobs(_sizes(4, 4), room, cpus=8, jobs=2) == 2
    with pytest.raises(UsageError, match=r"--jobs 3: the 3 largest cases at once need about 12.0 GiB but 10.0 GiB \(MemAvailable\) is available; lower --jobs to 2"):
        footprint.fitting_jobs(_sizes(4, 4, 4), room, cpus=8, jobs=3)
    with pytest.raises(RecipeError, match=r"^case c1 needs about 11.0 GiB \(hard locations 11.0 GiB\) but 10.0 GiB \(MemAvailable\) is available; lower memory.n_locations \(now 9\)$"):
        footprint.fitting_jobs(_sizes(4, 11), room, cpus=8)
    with pytest.raises(RecipeError, match=r"2 cases do not fit in memory\n  case c0 needs .*\n  case c1 needs"):
        footprint.fitting_jobs(_sizes(12, 11), room, cpus=8)
    assert footprint.fitting_jobs(_sizes(99), None, cpus=2) == 1  # nothing known: nothing refused


def test_workers_are_checked_against_their_limits():
    sizes = _sizes(3, 3)
    footprint.check_workers(sizes, [footprint.WorkerMemory("w1", 2, 7 * GiB, "its memory limit")])
    with pytest.raises(RecipeError, match=r"case c0 needs about 3.00 GiB .* but worker w2 may use 2.00 GiB \(its memory limit\); lower memory.n_locations"):
        footprint.check_workers(sizes, [footprint.WorkerMemory("w2", 1, 2 * GiB, "its memory limit")])
    with pytest.raises(RecipeError, match=r"worker w3 runs 2 cases at once and the 2 largest need about 6.00 GiB, but it may use 5.00 GiB"):
        footprint.check_workers(sizes, [footprint.WorkerMemory("w3", 2, 5 * GiB, "its memory limit")])


HUGE = NAV_UNIFORM.replace("n_locations = 1000", "n_locations = 1000000000")


def test_a_recipe_too_big_for_the_memory_is_exit_2_in_dry_run_and_run(tmp_path, data_dir):
    recipe = write_recipe(tmp_path, data_dir, HUGE, "huge.toml")
    cli = CliRunner()
    for args in (["--dry-run"], ["-q"]):
        result = cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), *args])
        assert result.exit_code == 2, result.output
        error = [line for line in result.output.splitlines() if line.startswith("error:")]
        assert len(error) == 1 and "Traceback" not in result.output
        assert error[0].startswith("error: case navu needs about ")
        assert "TiB (hard locations " in error[0] and " is available; lower memory.n_locations (now 1000000000)" in error[0]
    assert not (tmp_path / "r").exists()  # nothing ran, nothing was written


def test_dry_run_prints_the_footprint_and_what_fits(tmp_path, data_dir, monkeypatch):
    recipe = write_recipe(tmp_path, data_dir, NAV_UNIFORM, "navu.toml")
    monkeypatch.setattr(footprint, "available_memory", lambda: footprint.Available(3 * GiB, "MemAvailable"))
    monkeypatch.setattr("os.cpu_count", lambda: 16)
    result = CliRunner().invoke(main, ["run", str(recipe), "--dry-run"])
    assert result.exit_code == 0, result.output
    assert "footprint_mb" in result.output and "memory: 3.00 GiB (MemAvailable) available; 1 case(s) at once fit (the default --jobs)" in result.output
    too_many = CliRunner().invoke(main, ["run", str(recipe), "--dry-run", "-j", "1"])
    assert too_many.exit_code == 0 and "1 case(s) at once fit" in too_many.output


def test_run_refuses_jobs_beyond_what_fits(tmp_path, data_dir, monkeypatch):
    recipe = write_recipe(tmp_path, data_dir, NAV_UNIFORM.replace("[protocol]", '[sweep]\n"memory.seed" = [1, 2, 3]\n[protocol]'), "three.toml")
    (one, *_) = planned_cases(tmp_path, data_dir, NAV_UNIFORM, "one.toml")
    size = runner.estimate(one).total
    monkeypatch.setattr(footprint, "available_memory", lambda: footprint.Available(int(2.5 * size), "cgroup memory limit"))
    result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-j", "3", "-q"])
    assert result.exit_code == 2 and "lower --jobs to 2 (or leave it out: it defaults to what fits)" in result.output
    assert not (tmp_path / "r").exists()
