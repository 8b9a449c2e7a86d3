"""Learning and test traversals written as a pair of recordings, frame by frame.

`sdmtool simulate navigation --conditions same|other [--frames N] [--camera WxH]` (docs/simulation.md):

- without `--frames`, the shipped arena and its learnt route (55 views): `arena_learn.mcap` and
  `arena_same.mcap` (a repeat run's drift and noise) or `arena_other.mcap` (another season,
  another light, another speed: `conditions.py`);
- with `--frames N`, a serpentine hall built for a route of N views (`long_route.py`):
  `hallN_learn.mcap` and `hallN_same.mcap` or `hallN_other.mcap`.

The learning traversal has N views (55 in the arena); the test traversal under the same conditions
too, under other conditions as many as its speed grabs on the learnt stretch (about N / 1.3).

Each recording is plain MCAP with the shipped runs' topics and the true poses; the views are
rendered while the file is written (`traversal_messages`), so a 10,000-view route never holds its
images. A contact sheet of up to `SHEET_VIEWS` views of each traversal comes beside them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sdmtool.sim import conditions, navigation, pictures
from sdmtool.sim.camera import Camera
from sdmtool.sim.long_route import make_hall, route_length
from sdmtool.sim.traversal import Traversal, constant_world, traversal_messages
from sdmtool.sources.write import write_recording

SHEET_VIEWS = 22  # thumbnails on a traversal's contact sheet (evenly spread over it)
SHEET_SCALE = 0.3
MIN_FRAMES = 10


@dataclass(frozen=True)
class Pair:
    """A learning and a test traversal, and the file stem their recordings share."""

    stem: str
    condition: str
    learn: Traversal
    test: Traversal

    def names(self) -> list[str]:
        """The file names the pair writes: the two recordings, then their contact sheets."""
        return [f"{self.stem}_learn.mcap", f"{self.stem}_{self.condition}.mcap",
                f"{self.stem}_learn.png", f"{self.stem}_{self.condition}.png"]


def make_pair(seed: int, condition: str, frames: int | None = None) -> Pair:
    """The pair for `condition` ("same" or "other") in the arena (`frames` None) or in a hall
    built for a route of `frames` views. Random streams: `[seed, 43, 0]` learning, `[seed, 43, 1]` test."""
    if condition not in conditions.CONDITIONS:
        raise ValueError(f"condition must be one of {', '.join(conditions.CONDITIONS)}, got {condition!r}")
    if frames is not None and frames < MIN_FRAMES:
        raise ValueError(f"frames must be at least {MIN_FRAMES}, got {frames}")
    start = navigation.EPOCH_NS
    if frames is None:
        arena = navigation.arena_for(seed, "arena")
        route, stem = navigation.LEARN_ROUTE, "arena"
        learn_world = constant_world(arena)
        other_world = constant_world(conditions.season_arena(arena, seed)) if condition == "other" else learn_world
        size = arena.size
    else:
        hall = make_hall(seed, route_length(frames))
        route, stem = hall.route, f"hall{frames}"
        learn_world = hall.view
        if condition == "other":
            other_world = replace(hall, arena=conditions.season_arena(hall.arena, seed)).view
        else:
            other_world = learn_world
        size = hall.arena.size
    views = frames or navigation.N_VIEWS
    learn = Traversal(conditions.learn_spec(f"{stem}_learn"), route, learn_world, start, (seed, 43, 0), frames=views)
    test_start = start + navigation.RUN_GAP_NS
    if condition == "other":
        spec = conditions.other_spec(f"{stem}_other")
        test = Traversal(spec, route, other_world, test_start, (seed, 43, 1), light=conditions.other_light(size, seed),
                         tint=conditions.OTHER_TINT, frames=_views_within(route_length(views), spec))
    else:
        test = Traversal(conditions.same_spec(f"{stem}_same"), route, learn_world, test_start, (seed, 43, 1),
                         frames=views)
    return Pair(stem, condition, learn, test)


def _views_within(length: float, spec: navigation.RunSpec) -> int:
    """The views a traversal at `spec`'s speed and start grabs on the first `length` metres of the
    route (the learnt stretch: a hall's route runs on to the end of its last aisle)."""
    step = navigation.SPEED * spec.speed_factor * navigation.FRAME_PERIOD_S
    # 5 mm short of the end: a frame's jitter (a few ms, well under 1 mm) keeps it on the stretch.
    return int(np.floor((length - spec.start_m - 0.005) / step)) + 1


def write_pair(pair: Pair, out: Path, camera: Camera | None = None, *, overwrite: bool = False,
               progress: bool = True) -> list[Path]:
    """Render and write both traversals of `pair` into `out` (each file atomically), then their
    contact sheets; returns the paths in `Pair.names` order. `progress`: a bar per traversal
    (views rendered, their rate, the time left) on stderr when it is a terminal."""
    camera = camera or Camera()
    names = pair.names()
    recordings, sheets = [], []
    for traversal, name, sheet in ((pair.learn, names[0], names[2]), (pair.test, names[1], names[3])):
        n = traversal.n_frames
        wanted = set(np.linspace(0, n - 1, min(SHEET_VIEWS, n)).round().astype(int).tolist())
        kept: dict[int, np.ndarray] = {}
        bar = tqdm(total=n, desc=f"simulate {name}", unit="frame", disable=None if progress else True, leave=False)

        def keep(k: int, image: np.ndarray, kept=kept, wanted=wanted, bar=bar) -> None:
            bar.update(1)
            if k in wanted:
                kept[k] = image

        msgs = traversal_messages(traversal, camera, keep=keep)
        recordings.append(write_recording(out / name, msgs, fmt="mcap", overwrite=overwrite, presorted=True))
        bar.close()
        images = np.stack([kept[k] for k in sorted(kept)])
        sheets.append(pictures.contact_sheet(images, out / sheet, scale=SHEET_SCALE,
                                             title=f"{traversal.spec.name}: {n} views, {len(images)} shown"))
    return recordings + sheets
