"""The simulated Franka Panda: kinematics against known poses and franka_description's URDF chain,
its joint limits, and the demonstration's recordings (joint states only)."""

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.highlevel import AnyReader

from sdmtool.cli import main
from sdmtool.sim import panda, panda_demo
from sdmtool.sim.recordings import PANDA_FILES, simulate_manipulation

# franka_description's panda_arm URDF: each joint's origin (xyz, rpy) in its parent, rotation about z.
URDF = [((0, 0, 0.333), (0, 0, 0)), ((0, 0, 0), (-np.pi / 2, 0, 0)), ((0, -0.316, 0), (np.pi / 2, 0, 0)),
        ((0.0825, 0, 0), (np.pi / 2, 0, 0)), ((-0.0825, 0.384, 0), (-np.pi / 2, 0, 0)),
        ((0, 0, 0), (np.pi / 2, 0, 0)), ((0.088, 0, 0), (np.pi / 2, 0, 0))]


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def urdf_flange(q_rad: np.ndarray) -> np.ndarray:
    """The flange transform by the URDF's joint origins (another formulation than the DH table)."""
    t = np.eye(4)
    for (xyz, rpy), q in zip(URDF, q_rad, strict=True):
        origin, turn = np.eye(4), np.eye(4)
        origin[:3, :3], origin[:3, 3] = _rpy(*rpy), xyz
        turn[:2, :2] = [[np.cos(q), -np.sin(q)], [np.sin(q), np.cos(q)]]
        t = t @ origin @ turn
    flange = np.eye(4)
    flange[2, 3] = 0.107
    return t @ flange


@pytest.mark.parametrize(("joints", "position"), [
    ((0, 0, 0, 0, 0, 0, 0), (0.088, 0, 0.333 + 0.316 + 0.384 - 0.107)),  # upright, the flange pointing down
    ((90, 0, 0, 0, 0, 0, 0), (0, 0.088, 0.926)),  # the base joint turns the arm about the vertical
    ((0, 0, 0, 0, 0, 0, 90), (0.088, 0, 0.926)),  # the last joint turns the flange in place
])
def test_known_poses(joints, position):
    t = panda.forward(np.array([joints], float))[0]
    np.testing.assert_allclose(t[:3, 3], position, atol=1e-12)
    np.testing.assert_allclose(t[:3, 2], (0, 0, -1), atol=1e-12)  # flange z axis down


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7))
def test_dh_table_agrees_with_the_urdf_chain(fractions):
    q = panda.Q_MIN_RAD + (np.asarray(fractions) + 1) / 2 * (panda.Q_MAX_RAD - panda.Q_MIN_RAD)
    np.testing.assert_allclose(panda.forward(np.degrees(q)[None])[0], urdf_flange(q), atol=1e-12)


def test_limits_are_franka_s():
    assert panda.Q_MAX_DEG[3] == pytest.approx(-4.0, abs=0.01) and panda.Q_MIN_DEG[5] == pytest.approx(-1.0, abs=0.01)
    panda.check_limits(np.zeros((1, 7)) + [0, 0, 0, -90, 0, 90, 0])
    with pytest.raises(ValueError, match="panda_joint4 is 0 deg at sample 0; expected within \\[-176.00, -4.00\\]"):
        panda.check_limits(np.zeros((1, 7)))


def test_demonstration_runs():
    runs = {r.name: r for r in panda_demo.simulate_panda_runs(0)}
    learn, noisy = runs["learn"], runs["noisy"]
    assert learn.joints_deg.shape == noisy.joints_deg.shape == (320, 7)
    dt = np.diff(learn.times_ns)
    assert dt.min() >= 47_000_000 and dt.max() <= 53_000_000  # 20 Hz with up to 3 ms of jitter
    assert np.abs(np.diff(learn.joints_deg, axis=0)).max(axis=1).min() > 0.05  # never stopping
    np.testing.assert_allclose(learn.joints_deg[0], panda_demo.WAYPOINTS_DEG[0], atol=1e-9)  # from the ready pose
    # the repeat follows the same motion: each noisy reading within a few degrees of the demonstration
    nearest = np.abs(learn.joints_deg[:, None] - noisy.joints_deg[None]).sum(axis=2).min(axis=0)
    assert np.median(nearest) < 2.0
    far = runs["starts_far"].joints_deg
    assert np.abs(learn.joints_deg[:, None] - far[None]).max(axis=2).min() > 40
    for run in runs.values():
        panda.check_limits(run.joints_deg)


def test_recordings_hold_joint_states_only(tmp_path):
    written = simulate_manipulation(tmp_path, 0, arm="panda")
    assert sorted(p.name for p in written) == sorted([*(f for f, _ in PANDA_FILES.values()), "panda_trajectory.png"])
    runs = {r.name: r for r in panda_demo.simulate_panda_runs(0)}
    for run_name, (file_name, _) in PANDA_FILES.items():
        with AnyReader([tmp_path / file_name]) as reader:
            assert [(c.topic, c.msgtype) for c in reader.connections] == [("/joint_states", "sensor_msgs/msg/JointState")]
            msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
        assert list(msgs[0].name) == [*panda.JOINT_NAMES, *panda.FINGER_NAMES]
        positions = np.array([m.position for m in msgs])
        np.testing.assert_allclose(np.degrees(positions[:, :7]), runs[run_name].joints_deg, atol=1e-9)
        assert positions[:, 7:].min() >= 0.025 - 1e-12 and positions[:, 7:].max() <= 0.04 + 1e-12  # metres
    t = runs["learn"].times_ns - runs["learn"].times_ns[0]
    fingers = panda_demo.fingers_m(t / t[-1])
    assert fingers[0] == fingers[-1] == 0.04 and fingers.min() == pytest.approx(0.025)  # open, closed on the cube, open


def test_same_seed_same_bytes(tmp_path):
    for name in ("a", "b", "c"):
        simulate_manipulation(tmp_path / name, 0 if name != "c" else 1, arm="panda")
    files = {n: {p.relative_to(tmp_path / n): p.read_bytes() for p in sorted((tmp_path / n).rglob("*")) if p.is_file()} for n in "abc"}
    assert files["a"] == files["b"]
    assert files["a"][next(k for k in files["a"] if k.name == "panda_noisy.bag")] != files["c"][next(k for k in files["c"] if k.name == "panda_noisy.bag")]


def test_simulate_cli(tmp_path):
    result = CliRunner().invoke(main, ["simulate", "manipulation", "--arm", "panda", "--out", str(tmp_path / "p")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "p" / "panda_noisy.bag").is_file()
    result = CliRunner().invoke(main, ["simulate", "navigation", "--arm", "panda", "--out", str(tmp_path / "n")])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert result.stderr.strip() == "error: --arm applies to the manipulation domain; got domain 'navigation'"
    assert not (tmp_path / "n").exists()
