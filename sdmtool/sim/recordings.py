"""Write the reference recordings of both domains (what `sdmtool simulate` runs).

Navigation (`simulate_navigation`), in OUT:
    lizard_learn/          rosbag2, MCAP storage: learning run, raw rgb8 + JPEG twin, cmd, pose
    lizard_repeat1..6.bag  ROS 1 bags: the six paper-like test runs, JPEG images, cmd, pose
    lizard_robust1..6.bag  ROS 1 bags: the six harder (robustness) test runs, as above
    lizard_other.mcap      plain MCAP (mcap-ros2-support): a different path, JPEG, cmd, pose
    contact_learn.png, contact_robust5.png
Navigation traversal pairs (`simulate_traversals`, `route_pairs.py`), in OUT, plain MCAP:
    arena_learn.mcap + arena_same.mcap | arena_other.mcap     the arena's route, same or other conditions
    hallN_learn.mcap + hallN_same.mcap | hallN_other.mcap     a serpentine route of N views (--frames N)
    and a contact sheet (.png) of each
Manipulation (`simulate_manipulation`), in OUT:
    pa10_learn/            rosbag2, MCAP storage: the 256-sample grasp trajectory
    pa10_noisy.bag         ROS 1 bag: the same motion with encoder noise
    pa10_starts_near.mcap  plain MCAP: start positions a few degrees off the trajectory
    pa10_starts_far.bag    ROS 1 bag: start positions far from it
    trajectory.png
Manipulation with `arm="panda"` (`simulate_manipulation(..., arm="panda")`), in OUT, joint states only:
    panda_learn/           rosbag2, MCAP storage: the pick-and-place demonstration, 320 samples at 20 Hz
    panda_noisy.bag        ROS 1 bag: the same motion repeated with encoder noise
    panda_starts_near.bag  ROS 1 bag: start positions a few degrees off the demonstration
    panda_starts_far/      rosbag2, MCAP storage: start positions far from it
    panda_trajectory.png

The shipped sets are computed before the first file is written (a traversal pair is rendered as
it is written, one file after the other); each file is written atomically, and an
existing file is refused unless `overwrite=True`. The same seed gives byte-identical files.
"""

from __future__ import annotations

import os
from pathlib import Path

from tqdm import tqdm

from sdmtool.errors import RecordingError
from sdmtool.sim import manipulation, navigation, panda, panda_demo, pictures, route_pairs
from sdmtool.sim.camera import Camera
from sdmtool.sources.write import write_recording

NAVIGATION_FILES: dict[str, tuple[str, str, bool]] = {
    # run name -> (file name, format, carries raw rgb8 images)
    "learn": ("lizard_learn", "rosbag2", True),
    **{f"robust{k}": (f"lizard_robust{k}.bag", "rosbag1", False) for k in range(1, 7)},
    "other": ("lizard_other.mcap", "mcap", False),
    **{f"repeat{k}": (f"lizard_repeat{k}.bag", "rosbag1", False) for k in range(1, navigation.N_REPEATS + 1)},
}
NAVIGATION_PICTURES = ("contact_learn.png", "contact_robust5.png")

MANIPULATION_FILES: dict[str, tuple[str, str]] = {
    "learn": ("pa10_learn", "rosbag2"),
    "noisy": ("pa10_noisy.bag", "rosbag1"),
    "starts_near": ("pa10_starts_near.mcap", "mcap"),
    "starts_far": ("pa10_starts_far.bag", "rosbag1"),
}
MANIPULATION_PICTURES = ("trajectory.png",)

PANDA_FILES: dict[str, tuple[str, str]] = {
    "learn": ("panda_learn", "rosbag2"),
    "noisy": ("panda_noisy.bag", "rosbag1"),
    "starts_near": ("panda_starts_near.bag", "rosbag1"),
    "starts_far": ("panda_starts_far", "rosbag2"),
}
PANDA_PICTURES = ("panda_trajectory.png",)
ARMS = ("pa10", "panda")


def _refuse_existing(out: Path, names: list[str], overwrite: bool) -> None:
    if overwrite:
        return
    existing = [name for name in names if (out / name).exists()]
    if existing:
        raise RecordingError(f"{out} already holds {', '.join(existing)}; "
                             "refusing to overwrite (use --force)")


def _prepare_out(out: Path) -> None:
    """Create the output folder before any rendering, or say why it cannot be written."""
    if out.exists() and not out.is_dir():
        raise RecordingError(f"{out}: cannot write there (it is a file, not a folder); expected a folder for the recordings")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecordingError(f"{out}: cannot write there ({err.strerror or err}); expected a folder for the recordings") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise RecordingError(f"{out}: cannot write there (the folder is not writable)")


def _check_seed(seed: int) -> None:
    if not isinstance(seed, int) or seed < 0:
        raise RecordingError(f"seed must be a non-negative integer, got {seed!r}")


def simulate_navigation(out: Path | str, seed: int = 0, *, overwrite: bool = False,
                        camera: Camera | None = None, views: int = navigation.N_VIEWS,
                        testbed: str = "arena", progress: bool = True) -> list[Path]:
    """Render the Lizard runs and write them (and two contact sheets) into `out`.

    `camera` and `views` change the image size and run length (for quick previews and tests);
    the shipped recordings use the defaults. `testbed`: "arena" (every run) or "paper" (the
    learning run and the six repeat runs in the paper's testbed, docs/simulation.md).
    """
    _check_seed(seed)
    if testbed not in navigation.TESTBEDS:
        raise RecordingError(f"testbed must be one of {', '.join(navigation.TESTBEDS)}, got {testbed!r}")
    out = Path(out)
    specs = navigation.testbed_runs(testbed)
    pictures_made = NAVIGATION_PICTURES if testbed == "arena" else NAVIGATION_PICTURES[:1]
    names = [NAVIGATION_FILES[spec.name][0] for spec in specs] + list(pictures_made)
    _prepare_out(out)
    _refuse_existing(out, names, overwrite)
    arena = navigation.arena_for(seed, testbed)
    # Rendering takes most of the time (about 45 s): a bar over the runs, on a terminal only.
    runs = [navigation.simulate_run(spec, navigation.run_index(spec), arena, seed, camera, views)
            for spec in tqdm(specs, desc="simulate", unit="run", disable=None if progress else True, leave=False)]
    written = []
    for run in runs:
        name, fmt, raw = NAVIGATION_FILES[run.spec.name]
        msgs = navigation.run_messages(run, raw=raw, compressed=True)
        written.append(write_recording(out / name, msgs, fmt=fmt, overwrite=overwrite))
    by_name = {run.spec.name: run for run in runs}
    written.append(pictures.contact_sheet(by_name["learn"].images, out / NAVIGATION_PICTURES[0],
                                          title=f"learning run, {views} views (seed {seed})"))
    if "robust5" in by_name:
        written.append(pictures.contact_sheet(by_name["robust5"].images, out / NAVIGATION_PICTURES[1],
                                              title=f"robustness run 5: offsets, noise, occluder (seed {seed})"))
    return written


def simulate_traversals(out: Path | str, seed: int = 0, *, overwrite: bool = False, condition: str = "same",
                        frames: int | None = None, camera: Camera | None = None, progress: bool = True) -> list[Path]:
    """A learning and a test traversal (`route_pairs.py`): in the arena under the same or other
    conditions, or, with `frames`, along a hall's serpentine route of that many views."""
    _check_seed(seed)
    try:
        pair = route_pairs.make_pair(seed, condition, frames)
    except ValueError as err:
        raise RecordingError(str(err)) from None
    out = Path(out)
    _prepare_out(out)
    _refuse_existing(out, pair.names(), overwrite)
    return route_pairs.write_pair(pair, out, camera, overwrite=overwrite, progress=progress)


def simulate_manipulation(out: Path | str, seed: int = 0, *, overwrite: bool = False, arm: str = "pa10",
                          progress: bool = True) -> list[Path]:
    """Simulate the runs of `arm` ("pa10": TASER's PA10-6C with its tool pose; "panda": a Franka
    Panda demonstration, joint states only) and write them and a joint-angle plot into `out`
    (well under a second: no progress bar, `progress` is accepted for the CLI's sake)."""
    _check_seed(seed)
    if arm not in ARMS:
        raise RecordingError(f"arm {arm!r} is not simulated; expected one of {', '.join(ARMS)}")
    out = Path(out)
    files, pictures_ = (MANIPULATION_FILES, MANIPULATION_PICTURES) if arm == "pa10" else (PANDA_FILES, PANDA_PICTURES)
    names = [f for f, _ in files.values()] + list(pictures_)
    _prepare_out(out)
    _refuse_existing(out, names, overwrite)
    if arm == "pa10":
        runs, to_messages = manipulation.simulate_arm_runs(seed), manipulation.arm_messages
    else:
        runs, to_messages = panda_demo.simulate_panda_runs(seed), panda_demo.panda_messages
    written = []
    for run in runs:
        name, fmt = files[run.name]
        written.append(write_recording(out / name, to_messages(run), fmt=fmt, overwrite=overwrite))
    learn = next(run for run in runs if run.name == "learn")
    if arm == "pa10":
        written.append(pictures.joint_plot(learn.joints_deg, out / pictures_[0],
                                           title=f"PA10-6C grasp trajectory, 256 samples (seed {seed})"))
    else:
        written.append(pictures.joint_plot(
            learn.joints_deg, out / pictures_[0], labels=panda.JOINT_NAMES, positions=panda.joint_positions, ylim=(-150, 150),
            title=f"Franka Panda pick-and-place demonstration, {len(learn.joints_deg)} samples at 20 Hz (seed {seed})"))
    return written


SIMULATORS = {"navigation": simulate_navigation, "manipulation": simulate_manipulation}
