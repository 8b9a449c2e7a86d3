"""Long routes (research size): a serpentine through a hall of aisles, as long as asked.

`sdmtool simulate navigation --frames N` (docs/simulation.md) drives a learning traversal of N
views and a test traversal of the same route through a hall built for that length:

- **the hall**: white paper (the route drawn on it as a black line, as in the Lizard testbed)
  bounded by 0.45 m walls of random panels, and divided into aisles LANE_WIDTH wide by rows of
  partition panels (PARTITION_HEIGHT: 0.28 to 0.50 m high, 0.5 to 1.3 m long, each its own
  pattern, colours and contrast, drawn like the arena's walls). Each row of partitions touches one
  end wall and leaves the other end open, alternately, so the aisles form one serpentine corridor;
- **landmarks**: along both sides of every aisle, boxes standing against the partitions (or the
  walls) every 0.5 to 1.6 m, each of its own width, depth, height and pattern: the cabinets,
  posts and bins a real corridor has;
- **the route**: along each aisle, wandering about its centre line (a sum of three sines, at most
  WANDER_MAX to either side, tapered to the centre line at both ends), then a half circle around
  the open end of the row into the next aisle, and so on: one continuous path (x, y, heading
  every centimetre) of (N - 1) view spacings, with as many aisles as it needs;
- **the views**: the Lizard camera every VIEW_SPACING (4.6 cm) at 2 Hz, with true poses.

Places along the route do not repeat, and their shape does not depend on the textures: the
partitions' skyline, the landmarks and the line's bends are geometry, which another season
(`conditions.season_arena`) keeps. (A first hall had straight aisles, partitions all 0.40 to
0.50 m high and no landmarks: there, under another season, every view of an aisle had the same
shape and only the textures told places apart, so no method, SeqSLAM included, could localise.)

Rendering culls the partitions and landmarks to those that can be seen (`Hall.view`): in front
of the camera (its horizontal field of view, widened by each box's size) and in the rows at most
`VISIBLE_ROWS` from the camera's. Why that is exact: a row further away is hidden behind a nearer
one (the camera is at most 0.4 + WANDER_MAX = 0.52 m from the nearer row; a ray that clears a
0.28 m row 0.52 m away from a camera 0.10 m high is 0.557 m high at the next row, 1.32 m away,
and no partition or landmark is taller than 0.50 m) except through the open row ends, where it is
at most VISIBLE_ROWS rows away.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sdmtool.sim import scalar_math as libm
from sdmtool.sim.arena import (
    Arena,
    Box,
    Texture,
    WallPanel,
    line_coverage,
    random_texture,
    smooth_field,
)
from sdmtool.sim.navigation import VIEW_SPACING, Route

LANE_LENGTH = 6.0  # m of straight aisle
LANE_WIDTH = 0.8  # m between partition rows (the half circles' diameter)
END_CLEARANCE = 0.4  # m from the half circles' outermost point to the end wall
PARTITION_HALF_THICKNESS = 0.02
PARTITION_HEIGHT = (0.28, 0.50)
PANEL_LENGTH = (0.5, 1.3)
# The route's wander in an aisle: three sines of periods WANDER_PERIOD whose amplitudes add up to
# at most WANDER_MAX (drawn per aisle from WANDER_TOTAL). The shortest period keeps the line's
# curvature under the half circles' (|d''| <= 0.12 (2 pi / 1.5)^2 + the taper's share, about 2.3
# against 2.5 per metre).
WANDER_MAX = 0.12
WANDER_TOTAL = (0.04, WANDER_MAX)
WANDER_PERIOD = (1.5, 4.0)
# Landmarks against each side of an aisle: gaps between them, and their size (along the aisle,
# out into it, up). Kept LANDMARK_END_MARGIN inside the straight, off the half circles.
LANDMARK_GAP = (0.5, 1.6)
LANDMARK_WIDTH = (0.06, 0.30)
LANDMARK_DEPTH = (0.04, 0.12)
LANDMARK_HEIGHT = (0.10, 0.45)
LANDMARK_END_MARGIN = 0.15
HALL_TEXEL = 0.006  # m per floor texel: a 10,000-view hall's floor is about 60 MB as float16
ROUTE_STEP = 0.01  # m between the route's samples (linear interpolation between them)
VISIBLE_ROWS = 3
_KINDS = ("stripes", "checker", "blocks", "hstripes", "stripes", "checker", "blocks", "hstripes", "plain")


def _turn_radius() -> float:
    return LANE_WIDTH / 2


def _lane_start_x() -> float:
    return _turn_radius() + END_CLEARANCE


def hall_size(n_lanes: int) -> tuple[float, float]:
    """The hall's (x, y) extent in metres for `n_lanes` aisles."""
    return (2 * _lane_start_x() + LANE_LENGTH, n_lanes * LANE_WIDTH)


def route_length(frames: int) -> float:
    """The route a learning traversal of `frames` views covers, in metres."""
    return (frames - 1) * VIEW_SPACING


def lanes_for(length: float) -> int:
    """The fewest aisles whose serpentine is at least `length` metres long."""
    per_turn = np.pi * _turn_radius()
    return max(1, int(np.ceil((length + per_turn) / (LANE_LENGTH + per_turn) - 1e-9)))


@dataclass(frozen=True)
class Wander:
    """An aisle's lateral offset from its centre line, d(t) = taper(t) * sum_k a_k sin(2 pi t / p_k
    + phi_k) over the straight's t in [0, LANE_LENGTH]; taper(t) = sin^2(pi t / LANE_LENGTH) brings
    the offset and its slope to 0 at both ends, where the half circles join."""

    amplitudes: tuple[float, ...]
    periods: tuple[float, ...]
    phases: tuple[float, ...]

    def offset_and_slope(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """d(t) (m, + = towards +y) and its derivative dd/dt."""
        w = np.pi / LANE_LENGTH
        sin_wt = libm.sin(w * t)
        taper, taper_slope = sin_wt * sin_wt, w * libm.sin(2 * w * t)
        total, slope = np.zeros_like(t), np.zeros_like(t)
        for a, p, phi in zip(self.amplitudes, self.periods, self.phases, strict=True):
            arg = 2 * np.pi * t / p + phi
            total = total + a * libm.sin(arg)
            slope = slope + a * (2 * np.pi / p) * libm.cos(arg)
        return taper * total, taper_slope * total + taper * slope


def draw_wander(rng: np.random.Generator) -> Wander:
    """One aisle's wander: a total amplitude in WANDER_TOTAL split over three sines."""
    share = rng.dirichlet(np.ones(3))
    total = float(rng.uniform(*WANDER_TOTAL))
    periods = rng.uniform(*WANDER_PERIOD, size=3)
    phases = rng.uniform(0.0, 2 * np.pi, size=3)
    return Wander(tuple(float(v) for v in total * share), tuple(float(v) for v in periods),
                  tuple(float(v) for v in phases))


def serpentine(n_lanes: int, wander: list[Wander] | None = None) -> Route:
    """The route through `n_lanes` aisles: east along aisle 0, a left half circle, west along
    aisle 1, a right half circle, ...; sampled every ROUTE_STEP, heading kept continuous. With
    `wander` (one per aisle) each straight wanders about its centre line; without, it follows it."""
    if wander is not None and len(wander) != n_lanes:
        raise ValueError(f"wander needs one entry per aisle ({n_lanes}), got {len(wander)}")
    r, a = _turn_radius(), _lane_start_x()
    pieces_xy, pieces_th, pieces_s = [], [], []
    s0 = 0.0
    for j in range(n_lanes):
        y = (j + 0.5) * LANE_WIDTH
        east = j % 2 == 0
        n = int(round(LANE_LENGTH / ROUTE_STEP))
        t = np.arange(n + 1) * (LANE_LENGTH / n)  # t[n] is the straight's end, where the next piece starts
        if wander is None:
            d, slope = np.zeros_like(t), np.zeros_like(t)
        else:
            d, slope = wander[j].offset_and_slope(t)
        x = a + t if east else a + LANE_LENGTH - t
        # heading: atan(slope) east; pi - atan(slope) west (continuous through pi, not wrapped)
        turn = libm.arctan2(slope, np.ones_like(slope))
        heading = turn if east else np.pi - turn
        ds = np.hypot(np.diff(t), np.diff(d))
        s_here = s0 + np.concatenate([[0.0], np.cumsum(ds)])
        pieces_xy.append(np.stack([x[:n], y + d[:n]], axis=1))
        pieces_th.append(heading[:n])
        pieces_s.append(s_here[:n])
        s0 = float(s_here[n])
        if j == n_lanes - 1:
            # the route's last point: the aisle's end
            pieces_xy.append(np.array([[x[n], y + d[n]]]))
            pieces_th.append(heading[n:])
            pieces_s.append(np.array([s0]))
            break
        # Half circle around the open end of the row between aisles j and j + 1.
        m = int(round(np.pi * r / ROUTE_STEP))
        u = np.arange(m) * (np.pi / m)  # angle turned so far
        cy = (j + 1) * LANE_WIDTH
        if east:  # a left turn around (a + L, cy): from south of the centre, through its east
            cx, phi, heading = a + LANE_LENGTH, -np.pi / 2 + u, u
        else:  # a right turn around (a, cy): from south of the centre, through its west
            cx, phi, heading = a, -np.pi / 2 - u, np.pi - u
        pieces_xy.append(np.stack([cx + r * libm.cos(phi), cy + r * libm.sin(phi)], axis=1))
        pieces_th.append(heading)
        pieces_s.append(s0 + u * r)
        s0 += np.pi * r
    return Route(np.concatenate(pieces_s), np.concatenate(pieces_xy), np.concatenate(pieces_th))


@dataclass(frozen=True)
class Hall:
    """The hall: its arena (all partitions as boxes), and what culling needs of each box."""

    arena: Arena
    route: Route
    centres: np.ndarray  # (n, 2) box centres
    radii: np.ndarray  # (n,) how far from each box's centre it or its contact shadow reaches
    rows: np.ndarray  # (n,) the row each box stands in (0 = the south wall's line)
    camera_offset: float = 0.05  # the camera sits this far ahead of the robot centre
    half_fov: float = np.radians(30.0)

    def view(self, x: float, y: float, yaw: float) -> Arena:
        """The arena with only the partitions that can be seen from robot pose (x, y, yaw)."""
        cx = x + self.camera_offset * float(libm.cos(yaw))
        cy = y + self.camera_offset * float(libm.sin(yaw))
        near_rows = np.abs(self.rows - cy / LANE_WIDTH) <= VISIBLE_ROWS + 0.5
        dx, dy = self.centres[:, 0] - cx, self.centres[:, 1] - cy
        dist = np.hypot(dx, dy)
        bearing = (libm.arctan2(dy, dx) - yaw + np.pi) % (2 * np.pi) - np.pi
        # asin(r / d) <= (pi / 2) (r / d): a wider cone than needed, never a narrower one.
        reach = self.half_fov + 0.05 + (np.pi / 2) * np.minimum(1.0, self.radii / np.maximum(dist, 1e-9))
        keep = near_rows & ((dist <= self.radii + 0.1) | (np.abs(bearing) <= reach))
        boxes = tuple(self.arena.boxes[k] for k in np.flatnonzero(keep))
        return replace(self.arena, boxes=boxes)


def _panels_along(rng: np.random.Generator, start: float, end: float) -> list[tuple[float, float]]:
    """Cut [start, end] into panels of PANEL_LENGTH (the last one takes what is left, or joins the
    one before when that would be under half the shortest)."""
    cuts = [start]
    while end - cuts[-1] > PANEL_LENGTH[1]:
        cuts.append(cuts[-1] + float(rng.uniform(*PANEL_LENGTH)))
    if end - cuts[-1] < PANEL_LENGTH[0] / 2 and len(cuts) > 1:
        cuts.pop()
    cuts.append(end)
    return list(zip(cuts[:-1], cuts[1:], strict=True))


def _texture(rng: np.random.Generator) -> Texture:
    kind = str(_KINDS[int(rng.integers(len(_KINDS)))])
    return random_texture(rng, kind, float(rng.choice([0.15, 0.4, 0.8])))


def _hall_floor(rng: np.random.Generator, size: tuple[float, float], route: Route) -> np.ndarray:
    """White paper with faint unevenness and the route drawn as a black line, float16 (ny, nx, 3)."""
    nx, ny = int(np.ceil(size[0] / HALL_TEXEL)), int(np.ceil(size[1] / HALL_TEXEL))
    grey = 0.93 + 0.015 * smooth_field(rng, ny, nx, int(round(0.15 / HALL_TEXEL)))
    pts = np.stack(route.at(np.arange(0.0, route.length, HALL_TEXEL / 2))[:2], axis=1)
    coverage = line_coverage([pts], ny, nx, HALL_TEXEL)
    floor = np.empty((ny, nx, 3), dtype=np.float16)
    tint = np.array([1.0, 0.995, 0.97], dtype=np.float32)  # slightly warm paper
    for start in range(0, ny, 512):
        rows = slice(start, min(ny, start + 512))
        g = grey[rows] * (1 - coverage[rows]) + 0.08 * coverage[rows]
        floor[rows] = np.clip(g[:, :, None] * tint, 0.0, 1.0)
    return floor


def _landmarks(rng: np.random.Generator, n_lanes: int) -> list[tuple[Box, int]]:
    """The boxes standing along both sides of every aisle, each with the row (or wall) it stands
    against: the south side of aisle j is row j (row 0: the south wall), its north side row j + 1."""
    a = _lane_start_x()
    out = []
    for j in range(n_lanes):
        for row, outward in ((j, 1.0), (j + 1, -1.0)):  # outward: from the row into the aisle
            face = row * LANE_WIDTH + outward * (0.0 if row in (0, n_lanes) else PARTITION_HALF_THICKNESS)
            x = a + LANDMARK_END_MARGIN + float(rng.uniform(0.0, LANDMARK_GAP[1]))
            while True:
                width = float(rng.uniform(*LANDMARK_WIDTH))
                if x + width > a + LANE_LENGTH - LANDMARK_END_MARGIN:
                    break
                depth, height = float(rng.uniform(*LANDMARK_DEPTH)), float(rng.uniform(*LANDMARK_HEIGHT))
                centre = (x + width / 2, face + outward * depth / 2)
                out.append((Box(centre, (width / 2, depth / 2), height, 0.0, _texture(rng)), row))
                x += width + float(rng.uniform(*LANDMARK_GAP))
    return out


def make_hall(seed: int, length: float) -> Hall:
    """The hall for a route of at least `length` metres, from the seed's stream `[seed, 45]`."""
    rng = np.random.default_rng([seed, 45])
    n_lanes = lanes_for(length)
    size_x, size_y = hall_size(n_lanes)
    route = serpentine(n_lanes, [draw_wander(rng) for _ in range(n_lanes)])
    panels = []
    for wall, wall_len in enumerate((size_x, size_y, size_x, size_y)):
        for start, _ in _panels_along(rng, 0.0, wall_len):
            panels.append(WallPanel(wall, start, _texture(rng)))
    placed: list[tuple[Box, int]] = []  # every box with the row (or wall) it stands in
    a = _lane_start_x()
    for row in range(1, n_lanes):
        # Odd rows are open at the east end (the route turns left around them), even rows at the west.
        x0, x1 = (0.0, a + LANE_LENGTH) if row % 2 == 1 else (a, size_x)
        for p0, p1 in _panels_along(rng, x0, x1):
            half = ((p1 - p0) / 2, PARTITION_HALF_THICKNESS)
            height = float(rng.uniform(*PARTITION_HEIGHT))
            placed.append((Box(((p0 + p1) / 2, row * LANE_WIDTH), half, height, 0.0, _texture(rng)), row))
    placed += _landmarks(rng, n_lanes)
    boxes = [box for box, _ in placed]
    centres = [box.centre for box in boxes]
    # camera._contact_shadow darkens the paper within 1.5 x (half diagonal + 0.15 m) of a box
    radii = [1.5 * (float(np.hypot(*box.half)) + 0.15) for box in boxes]
    rows = [row for _, row in placed]
    room = Texture("blocks", np.array([[0.42, 0.42, 0.44], [0.55, 0.54, 0.50], [0.30, 0.31, 0.33],
                                       [0.75, 0.78, 0.80], [0.48, 0.45, 0.40]]),
                   scale=0.45, grid=rng.integers(0, 5, size=(6, 40)))
    ceiling = Texture("checker", np.array([[0.70, 0.70, 0.68], [0.85, 0.85, 0.83]]), scale=0.6)
    floor = _hall_floor(rng, (size_x, size_y), route)
    arena = Arena(floor, tuple(panels), tuple(boxes), (), room, ceiling,
                  size=(size_x, size_y), texel=HALL_TEXEL)
    return Hall(arena, route, np.array(centres).reshape(-1, 2), np.array(radii), np.array(rows))
