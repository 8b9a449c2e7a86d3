"""The reference recordings: real files, the expected topics and values, byte-identical reruns
on this CPU's SIMD kernels and without its AVX-512 ones, and a simulate -> ingest round trip."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from rosbags.highlevel import AnyReader

from sdmtool.cli import main
from sdmtool.dataset import ingest, load_dataset
from sdmtool.errors import RecordingError
from sdmtool.sim import manipulation as arm
from sdmtool.sim import navigation as nav
from sdmtool.sim.camera import Camera
from sdmtool.sim.pa10 import tool_pose
from sdmtool.sim.recordings import (
    MANIPULATION_FILES,
    NAVIGATION_FILES,
    simulate_manipulation,
    simulate_navigation,
)

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "datasets" / "recordings"
VERSIONS = ROOT / "datasets" / "recordings.versions.json"
LOCK = ROOT / "constraints.txt"
NAV_NAMES = [name for name, _, _ in NAVIGATION_FILES.values()]
ARM_NAMES = [name for name, _ in MANIPULATION_FILES.values()]
# Set by .ci/run: installed encoders that differ from the recorded ones fail the test, not skip it.
STRICT_ENV = "SDMTOOL_STRICT_RECORDINGS"
# The environment variables that pick SIMD kernels in numpy, OpenBLAS and OpenCV.
SIMD_KNOBS = ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", "OPENCV_CPU_DISABLE")
REGENERATE = (
    "import sys; from pathlib import Path; "
    "from sdmtool.sim.recordings import simulate_manipulation, simulate_navigation, simulate_traversals; "
    "out = Path(sys.argv[1]); simulate_navigation(out / 'navigation', 0); "
    "simulate_navigation(out / 'navigation_paper', 0, testbed='paper'); "
    "simulate_traversals(out / 'conditions', 0, condition='other'); "
    "simulate_manipulation(out / 'manipulation', 0); simulate_manipulation(out / 'panda', 0, arm='panda')"
)


def numpy_avx512_targets() -> list[str]:
    """numpy's dispatched AVX-512 targets that this CPU runs (numpy 2.4: X86_V4, AVX512_ICL, AVX512_SPR).

    Only these are named in NPY_DISABLE_CPU_FEATURES: numpy refuses to disable its baseline, and
    an AVX2-only CPU (e.g. AMD Zen 1) has none to switch off.
    """
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [f for f in __cpu_dispatch__ if f.startswith(("AVX512", "X86_V4")) and __cpu_features__.get(f)]


def without_avx512_env() -> dict[str, str]:
    """Variables that make this machine compute the way an AVX2-only CPU does; none without AVX-512."""
    targets = numpy_avx512_targets()
    if not targets:
        return {}
    return {"NPY_DISABLE_CPU_FEATURES": " ".join(targets),
            "OPENBLAS_CORETYPE": "Haswell",  # OpenBLAS's AVX2 kernels, the ones Zen runs too
            "OPENCV_CPU_DISABLE": "AVX512F,AVX512-SKX,AVX512-CLX,AVX512-ICL"}


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory) -> dict[str, Path]:
    """Both domains (and the Panda) written with the shipped seed (0) by two subprocesses running side by side:
    "default" with this CPU's own kernels, "no_avx512" with the AVX-512 ones switched off (the
    variables must be set before numpy is imported, hence the subprocesses). On a CPU without
    AVX-512 there is nothing to switch off and one run stands for both."""
    root = tmp_path_factory.mktemp("recordings")
    base = {k: v for k, v in os.environ.items() if k not in SIMD_KNOBS}
    switch_off = without_avx512_env()
    envs = {"default": base, "no_avx512": base | switch_off} if switch_off else {"default": base}
    procs = {}
    for name, env in envs.items():
        log = (root / f"{name}.log").open("w")
        procs[name] = (subprocess.Popen([sys.executable, "-c", REGENERATE, str(root / name)], env=env,
                                        stdout=log, stderr=subprocess.STDOUT), log)
    for name, (proc, log) in procs.items():
        proc.wait(timeout=600)
        log.close()
        assert proc.returncode == 0, f"regenerating ({name}) failed:\n{(root / f'{name}.log').read_text()[-3000:]}"
    return {name: root / (name if name in envs else "default") for name in ("default", "no_avx512")}


@pytest.fixture(scope="module")
def generated(regenerated) -> Path:
    """Both domains as this CPU writes them by default."""
    return regenerated["default"]


def read_all(path: Path) -> dict[str, list]:
    """topic -> [(msgtype, log_time, message)] through rosbags' AnyReader."""
    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((conn.msgtype, t, reader.deserialize(raw, conn.msgtype)))
    return out


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _encoder_versions_differ() -> dict[str, tuple[str, str]]:
    """Packages whose installed version differs from the one the shipped files were written with."""
    from importlib.metadata import PackageNotFoundError, version

    differ = {}
    for name, wanted in json.loads(VERSIONS.read_text()).items():
        try:
            have = version(name)
        except PackageNotFoundError:
            have = "not installed"
        if have != wanted:
            differ[name] = (wanted, have)
    return differ


def _require_recorded_versions(differ: dict[str, tuple[str, str]]) -> None:
    """Skip when the encoders differ from the recorded ones (other, equally valid bytes), or fail
    under STRICT_ENV=1, so that CI cannot pass without comparing."""
    if not differ:
        return
    message = (f"installed encoders differ from datasets/recordings.versions.json (wanted, have): "
               f"{differ}; `make venv` installs the recorded ones from constraints.txt")
    if os.environ.get(STRICT_ENV) == "1":
        pytest.fail(f"{message} ({STRICT_ENV}=1: a mismatch fails)")
    pytest.skip(message)


def test_recordings_do_not_depend_on_the_cpus_simd_kernels(regenerated):
    if not without_avx512_env():
        pytest.skip("no AVX-512 kernels on this CPU to switch off: the comparison with the shipped "
                    "files (test_shipped_recordings_regenerate_byte_identically) stands for this one")
    default, no_avx512 = _files(regenerated["default"]), _files(regenerated["no_avx512"])
    assert default and sorted(default) == sorted(no_avx512)
    differing = [name for name in default if default[name] != no_avx512[name]]
    assert not differing, (
        f"files differ between this CPU's default SIMD kernels and {without_avx512_env()}: {differing}; "
        "a numpy transcendental (np.sin, np.exp, x ** 3, ...) reaches them: use sdmtool.sim.scalar_math")


def test_shipped_recordings_regenerate_byte_identically(regenerated):
    # Other encoder versions (OpenCV's JPEG, zstd, lz4, rosbags) may write other, equally valid
    # bytes: then only same-seed determinism (tested below) can be asked for. On a CPU without
    # AVX-512 both runs coincide, so this comparison is what proves them there.
    _require_recorded_versions(_encoder_versions_differ())
    shipped = _files(SHIPPED)
    assert shipped, f"no recordings under {SHIPPED}; run sdmtool simulate (see datasets/README.md)"
    for run, root in regenerated.items():
        fresh = _files(root)
        assert sorted(fresh) == sorted(shipped), run
        # Recordings must match byte for byte. Pictures are compared by their pixels, except the
        # matplotlib plot, whose text rendering belongs to the installed matplotlib and fonts.
        recordings = [name for name in fresh if not name.endswith(".png")]
        differing = [name for name in recordings if fresh[name] != shipped[name]]
        assert not differing, (
            f"regenerated files ({run}) differ from the shipped ones: {differing}, with the encoder "
            "versions they were written with: the simulator's output changed; regenerate the shipped "
            "files (datasets/README.md)")
        for name in ("navigation/contact_learn.png", "navigation/contact_robust5.png", "navigation_paper/contact_learn.png",
                     "conditions/arena_learn.png", "conditions/arena_other.png"):
            decode = lambda data: cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)  # noqa: E731
            assert np.array_equal(decode(fresh[name]), decode(shipped[name])), (run, name)


def test_a_version_mismatch_skips_or_fails_under_ci(monkeypatch):
    differ = {"numpy": ("2.4.6", "2.5.0")}
    outcomes = {}
    for strict in (None, "1"):
        if strict:
            monkeypatch.setenv(STRICT_ENV, strict)
        else:
            monkeypatch.delenv(STRICT_ENV, raising=False)
        with pytest.raises(BaseException, match="numpy") as caught:  # skip and fail are BaseExceptions
            _require_recorded_versions(differ)
        outcomes[strict] = caught.type
    assert outcomes == {None: pytest.skip.Exception, "1": pytest.fail.Exception}
    _require_recorded_versions({})  # matching versions: nothing to say
    ci = (ROOT / ".ci" / "run").read_text()
    assert f"export {STRICT_ENV}=1" in ci  # CI compares or fails, it never skips


def test_the_lock_pins_the_recorded_versions():
    # One source of truth: `make lock` writes both, `make venv` installs from the lock.
    pins = {}
    for line in LOCK.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, sep, pinned = line.partition("==")
            assert sep, f"{LOCK.name}: expected name==version, got {line!r}"
            pins[_canonical(name)] = pinned.strip()
    recorded = json.loads(VERSIONS.read_text())
    assert {name: pins.get(_canonical(name)) for name in recorded} == recorded


def test_shipped_recordings_stay_under_20_mb():
    assert sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file()) < 20_000_000


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    small = Camera(width=48, height=40)
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        simulate_navigation(tmp_path / name / "nav", seed, camera=small, views=4)
        simulate_manipulation(tmp_path / name / "arm", seed)
    a, b, c = (_files(tmp_path / n) for n in "abc")
    assert a == b  # every file, the pictures included
    assert a.keys() == c.keys() and all(a[k] != c[k] for k in a if not k.endswith("metadata.yaml"))


def test_navigation_learning_run_contents(generated):
    topics = read_all(generated / "navigation" / "lizard_learn")
    assert {t: v[0][0] for t, v in topics.items()} == {
        "/camera/image_raw": "sensor_msgs/msg/Image",
        "/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
        "/cmd_vel": "geometry_msgs/msg/Twist",
        "/ground_truth/pose": "geometry_msgs/msg/PoseStamped",
    }
    raw, jpeg = topics["/camera/image_raw"], topics["/camera/image_raw/compressed"]
    assert len(raw) == len(jpeg) == nav.N_VIEWS
    first = raw[0][2]
    assert (first.width, first.height, first.encoding, first.step) == (240, 192, "rgb8", 720)
    times = [t for _, t, _ in raw]
    assert times == sorted(times) and times[0] == nav.EPOCH_NS
    gaps = np.diff(times) / 1e6
    assert np.all(np.abs(gaps - 500) < 40)  # 2 Hz with a few ms of jitter
    for _, t, msg in raw + jpeg + topics["/ground_truth/pose"]:
        assert stamp_ns(msg) == t  # header stamps equal log times
    # the JPEG twin shows the same picture
    img = first.data.reshape(192, 240, 3).astype(float)
    dec = cv2.cvtColor(cv2.imdecode(jpeg[0][2].data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.abs(dec.astype(float) - img).mean() < 3.0
    # ground truth starts at the route start, heading east, and ends at the route end
    poses = topics["/ground_truth/pose"]
    p0 = poses[0][2].pose
    assert (p0.position.x, p0.position.y) == pytest.approx((0.35, 0.40), abs=1e-9)
    assert poses[0][2].header.frame_id == "world"
    x_end, y_end = nav.LEARN_ROUTE.xy[-1]
    last = poses[-1][2].pose.position
    assert (last.x, last.y) == pytest.approx((x_end, y_end), abs=0.01)
    assert len(poses) == int((times[-1] - times[0]) / nav.POSE_PERIOD_NS) + 2
    cmds = topics["/cmd_vel"]
    assert cmds[-1][2].linear.x == 0.0  # the run ends with a stop command
    turning = [c.angular.z for _, _, c in cmds[:-1] if c.angular.z > 0]
    assert turning and max(turning) == pytest.approx(nav.SPEED / 0.5, rel=0.01)  # 0.5 m arc


@pytest.mark.parametrize("name", [n for n in NAV_NAMES if n != "lizard_learn"])
def test_navigation_test_runs_contents(generated, name):
    topics = read_all(generated / "navigation" / name)
    assert sorted(topics) == ["/camera/image_raw/compressed", "/cmd_vel", "/ground_truth/pose"]
    jpeg = topics["/camera/image_raw/compressed"]
    assert len(jpeg) == nav.N_VIEWS
    assert all(m.format == "jpeg" and stamp_ns(m) == t for _, t, m in jpeg)
    dec = cv2.imdecode(jpeg[0][2].data, cv2.IMREAD_COLOR)
    assert dec.shape == (192, 240, 3)


def test_runs_differ_from_learning_as_specified(generated):
    def first_pose(name):
        return read_all(generated / "navigation" / name)["/ground_truth/pose"][0][2].pose.position

    learn = first_pose("lizard_learn")
    robust1 = first_pose("lizard_robust1.bag")  # 3 cm to the left of the eastbound route, 1 cm on
    assert (robust1.x - learn.x, robust1.y - learn.y) == pytest.approx((0.01, 0.03), abs=1e-6)
    # A paper-like repeat starts where the learning run did, but for its drift (at most 1 mm).
    for k in range(1, nav.N_REPEATS + 1):
        repeat = first_pose(f"lizard_repeat{k}.bag")
        assert 0 < np.hypot(repeat.x - learn.x, repeat.y - learn.y) <= nav.REPEAT_DRIFT_M + 1e-9
    other = first_pose("lizard_other.mcap")
    assert (other.x, other.y) == pytest.approx((2.60, 1.90), abs=1e-9)


def test_manipulation_contents(generated):
    runs = {r.name: r for r in arm.simulate_arm_runs(0)}
    expected_counts = {"learn": 256, "noisy": 256, "starts_near": 8, "starts_far": 8}
    for run_name, (file_name, _) in MANIPULATION_FILES.items():
        topics = read_all(generated / "manipulation" / file_name)
        assert {t: v[0][0] for t, v in topics.items()} == {
            "/joint_states": "sensor_msgs/msg/JointState", "/tool_pose": "geometry_msgs/msg/PoseStamped"}
        joints = topics["/joint_states"]
        assert len(joints) == len(topics["/tool_pose"]) == expected_counts[run_name]
        assert list(joints[0][2].name) == ["j1", "j2", "j3", "j4", "j5", "j6"]
        positions = np.array([m.position for _, _, m in joints])
        np.testing.assert_allclose(np.degrees(positions), runs[run_name].joints_deg, atol=1e-9)
        tool = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                         for _, _, m in topics["/tool_pose"]])
        np.testing.assert_allclose(tool, tool_pose(runs[run_name].joints_deg)[0], atol=1e-12)
        assert all(stamp_ns(m) == t for _, t, m in joints)
    learn = runs["learn"]
    dt = np.diff(learn.times_ns) / 1e9
    assert dt.min() >= 0.1 and dt.max() <= 1 / 6 + 1e-9 and dt.std() > 0.01  # 6-10 Hz, jittered
    assert learn.joints_deg.min() < -90 and learn.joints_deg.max() > 190  # Fig. 4's sweep
    noise = runs["noisy"].joints_deg - arm.trajectory_deg(
        (runs["noisy"].times_ns - runs["noisy"].times_ns[0]) / (runs["noisy"].times_ns[-1] - runs["noisy"].times_ns[0]))
    assert noise.std() == pytest.approx(arm.ENCODER_NOISE_DEG, rel=0.15)
    near = runs["starts_near"].joints_deg
    far = runs["starts_far"].joints_deg
    dist = lambda q: np.min(np.max(np.abs(learn.joints_deg - q), axis=1))  # noqa: E731
    assert all(dist(q) < 12 for q in near) and all(dist(q) > arm.FAR_MIN_DEG for q in far)


def test_pictures_are_written(generated):
    for rel in ("navigation/contact_learn.png", "navigation/contact_robust5.png",
                "manipulation/trajectory.png"):
        img = cv2.imread(str(generated / rel))
        assert img is not None and img.shape[0] > 300 and img.shape[1] > 800


def test_existing_files_are_refused_and_left_alone(generated, tmp_path):
    out = tmp_path / "m"
    simulate_manipulation(out, 0)
    before = _files(out)
    with pytest.raises(RecordingError, match="refusing to overwrite"):
        simulate_manipulation(out, 1)
    assert _files(out) == before
    simulate_manipulation(out, 1, overwrite=True)
    after = _files(out)
    assert after.keys() == before.keys() and after["pa10_noisy.bag"] != before["pa10_noisy.bag"]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary leftovers


def test_ingest_round_trip_navigation(generated, tmp_path):
    folder = generated / "navigation"
    paths = [folder / n for n in NAV_NAMES]
    ds = ingest(paths, kind="navigation", out=tmp_path / "nav", image_topic="/camera/image_raw/compressed")
    loaded = load_dataset(tmp_path / "nav")
    assert loaded.kind == "navigation" and len(loaded.sequences) == len(paths) == 14
    for seq in loaded.sequences:
        assert seq.fields["image"].shape == (nav.N_VIEWS, 64, 80)
        assert seq.fields["image"].dtype == np.uint8
    learn = ds.sequences[0]
    assert learn.fields["log_time_ns"][0] == nav.EPOCH_NS
    motions = set(bytes(learn.fields["motion"].astype(np.uint8)).decode())
    assert {"F", "L"} <= motions  # the straights and the left arc
    # the raw rgb8 topic of the learning run gives nearly the same frames as its JPEG twin
    raw = ingest([folder / "lizard_learn"], kind="navigation", image_topic="/camera/image_raw")
    diff = np.abs(raw.sequences[0].fields["image"].astype(int) - learn.fields["image"].astype(int))
    assert diff.mean() < 4


def test_ingest_round_trip_manipulation(generated, tmp_path):
    folder = generated / "manipulation"
    ds = ingest([folder / n for n in ARM_NAMES], kind="manipulation", out=tmp_path / "arm")
    runs = arm.simulate_arm_runs(0)
    assert [len(s) for s in ds.sequences] == [len(r.times_ns) for r in runs]
    for seq, run in zip(ds.sequences, runs, strict=True):
        np.testing.assert_allclose(seq.fields["joints"], run.joints_deg, atol=1e-9)
        np.testing.assert_allclose(seq.fields["pose"][:, :3], tool_pose(run.joints_deg)[0], atol=1e-9)
        np.testing.assert_array_equal(seq.fields["log_time_ns"], run.times_ns)


def test_cli_simulate_happy_and_error_paths(tmp_path):
    runner = CliRunner()
    out = tmp_path / "arm"
    result = runner.invoke(main, ["simulate", "manipulation", "--out", str(out), "--seed", "3"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == sorted([*ARM_NAMES, "trajectory.png"])
    assert str(out / "pa10_learn") in result.output
    again = runner.invoke(main, ["simulate", "manipulation", "--out", str(out)])
    assert again.exit_code == 1
    assert "refusing to overwrite" in again.output and "Traceback" not in again.output
    forced = runner.invoke(main, ["simulate", "manipulation", "--out", str(out), "--force"])
    assert forced.exit_code == 0, forced.output
    assert runner.invoke(main, ["simulate", "kitchen", "--out", str(out)]).exit_code == 2
    assert runner.invoke(main, ["simulate", "navigation", "--out", str(out), "--seed", "-1"]).exit_code == 2


def test_checksum_list_matches_the_shipped_recordings():
    # make reproduce trusts datasets/recordings.sha256 to decide whether to regenerate.
    import hashlib

    listed = {}
    for line in (SHIPPED.parent / "recordings.sha256").read_text().splitlines():
        digest, name = line.split(maxsplit=1)
        listed[name.removeprefix("./")] = digest
    recordings = {p.relative_to(SHIPPED).as_posix(): p for p in SHIPPED.rglob("*") if p.suffix in {".bag", ".mcap", ".yaml"}}
    assert sorted(listed) == sorted(recordings)
    for name, path in recordings.items():
        assert hashlib.sha256(path.read_bytes()).hexdigest() == listed[name], name
