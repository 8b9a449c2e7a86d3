import os
import sys
from pathlib import Path

import pytest

# Idle OpenMP threads (numba's threaded kernels) sleep instead of spinning: with two test workers
# on two cores (make test), one worker's spinning threads took the core the other needed, and the
# threaded kernel tests ran twice as slow. Set before numba first loads OpenMP; subprocesses inherit it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# Test helpers (fixtures_*.py) import as plain modules; benchmarks/ as a package from the root
# (tests/test_memory_kernels.py checks the benchmark's radius), however pytest is started.
sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(1, str(Path(__file__).parents[1]))

from fixtures_datasets import manipulation_dataset, navigation_dataset, saved  # noqa: E402

# The modules that take longest (seconds of one worker, `pytest --durations=0` summed per module,
# two workers on two shared cores), run first: `make test` hands whole modules to its workers in
# collection order, and alphabetically the longest came last, so one worker finished them while the
# other sat idle. test_sim_recordings.py leads: its fixture runs two regenerating subprocesses, so it
# keeps both cores busy while the other worker starts on the next; the 3,000-view route's one test
# (about 100 s) comes next, so the other worker spends that time on the rest. Order only, no result
# depends on it; a module not listed keeps its place after these.
LONGEST_FIRST = (
    "test_sim_recordings.py", "test_recipe_new_long_route.py", "test_readme.py", "test_sharded_memory.py", "test_memory.py",
    "test_shard_guard.py", "test_panda_end_to_end.py", "test_report_folder.py", "test_benchmarks.py",
    "test_interrupts.py", "test_cluster.py", "test_autonomous.py", "test_claims_manipulation_spread.py",
    "test_runlock.py", "test_drive.py", "test_runner.py", "test_recipe_new_conditions.py",
    "test_manipulation_loop.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each module's order kept


@pytest.fixture(scope="session", autouse=True)
def kernel_choice_cache(tmp_path_factory) -> Path:
    """The kernel choice measured at first use goes to a temporary folder, never the user's
    cache (subprocesses inherit it)."""
    folder = tmp_path_factory.mktemp("kernel-choice")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SDMTOOL_CACHE_DIR", str(folder))
        yield folder


@pytest.fixture(scope="module", params=("vector", "scalar", "avx2"))
def kernel_path(request) -> str:
    """Runs every test of a module once per kernel path (``sdmtool.memory.kernels.select``), so
    a machine without a vector popcount still proves the vector path against numpy."""
    from sdmtool.memory import kernels

    before = kernels.PATH
    kernels.select(request.param)
    yield request.param
    kernels.select(before)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """A small navigation dataset ("nav") and manipulation dataset ("arm"), saved once per module."""
    root = tmp_path_factory.mktemp("data")
    saved(navigation_dataset(), root / "nav")
    saved(manipulation_dataset(), root / "arm")
    return root


@pytest.fixture(scope="module")
def pa10(tmp_path_factory) -> Path:
    """The shipped PA10 recordings ingested as `make reproduce` ingests them (datasets/pa10)."""
    from sdmtool.dataset import ingest

    recordings = Path(__file__).resolve().parents[1] / "datasets" / "recordings" / "manipulation"
    out = tmp_path_factory.mktemp("pa10") / "pa10"
    ingest([recordings / n for n in ("pa10_learn", "pa10_noisy.bag", "pa10_starts_near.mcap", "pa10_starts_far.bag")],
           kind="manipulation", out=out)
    return out


@pytest.fixture
def joint_legends(monkeypatch) -> list[list[str]]:
    """The legend labels of every Fig. 4 joint plot the report draws while the test runs."""
    from sdmtool.report import plots

    legends: list[list[str]] = []
    draw = plots.plot_joints

    def plot_joints(ax, *args, **kwargs):
        draw(ax, *args, **kwargs)
        legends.append([line.get_label() for line in ax.get_lines() if not line.get_label().startswith("_")])

    monkeypatch.setattr(plots, "plot_joints", plot_joints)
    return legends


@pytest.fixture
def sigint_raises():
    """SIGINT raises KeyboardInterrupt during the test, as in a suite started in the foreground: a
    shell starts background jobs (`make test &`, `nohup ... &`) with SIGINT ignored."""
    import signal

    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)
