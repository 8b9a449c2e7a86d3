"""Long routes (research size): a serpentine through a hall of aisles, as long as asked.

`sdmtool simulate navigation --frames N` (docs/simulation.md) drives a learning traversal of N
views and a test traversal of the same route through a hall built for that length:

- **the hall**: white paper (the route drawn on it as a black line, as in the Lizard testbed)
  bounded by 0.45 m walls of random panels, and divided into aisles LANE_WIDTH wide by rows of
  partition panels (0.40 to 0.50 m high, 0.5 to 1.3 m long, each its own pattern, colours and
  contrast, drawn like the arena's walls). Each row of partitions touches one end wall and leaves
  the other end open, alternately, so the aisles form one serpentine corridor;
- **the route**: along each aisle's centre line (LANE_LENGTH straight), then a half circle around
  the open end of the row into the next aisle, and so on: one continuous path (x, y, heading
  every centimetre) of (N - 1) view spacings, with as many aisles as it needs;
- **the views**: the Lizard camera every VIEW_SPACING (4.6 cm) at 2 Hz, with true poses.

Places along the route do not repeat: every aisle is lined by its own panels. Rendering culls
the partitions to those that can be seen (`Hall.view`): in front of the camera (its horizontal
field of view, widened by each panel's size) and in the rows at most `VISIBLE_ROWS` from the
camera's. Why that is exact: a row further away is hidden behind a nearer one (a ray that clears
a 0.40 m row 0.4 m away from a camera 0.10 m high is above 1.0 m at the next row, and no row is
taller than 0.50 m) except through the open row ends, where it is at most VISIBLE_ROWS rows away.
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
PARTITION_HEIGHT = (0.40, 0.50)
PANEL_LENGTH = (0.5, 1.3)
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


def serpentine(n_lanes: int) -> Route:
    """The route through `n_lanes` aisles: east along aisle 0, a left half circle, west along
    aisle 1, a right half circle, ...; sampled every ROUTE_STEP, heading kept continuous."""
    r, a = _turn_radius(), _lane_start_x()
    pieces_xy, pieces_th, pieces_s = [], [], []
    s0 = 0.0
    for j in range(n_lanes):
        y = (j + 0.5) * LANE_WIDTH
        east = j % 2 == 0
        n = int(round(LANE_LENGTH / ROUTE_STEP))
        t = np.arange(n) * (LANE_LENGTH / n)  # the end point belongs to the next piece
        x = a + t if east else a + LANE_LENGTH - t
        pieces_xy.append(np.stack([x, np.full(n, y)], axis=1))
        pieces_th.append(np.full(n, 0.0 if east else np.pi))
        pieces_s.append(s0 + t)
        s0 += LANE_LENGTH
        if j == n_lanes - 1:
            # the route's last point: the aisle's end
            pieces_xy.append(np.array([[a + LANE_LENGTH if east else a, y]]))
            pieces_th.append(np.array([0.0 if east else np.pi]))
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


def make_hall(seed: int, length: float) -> Hall:
    """The hall for a route of at least `length` metres, from the seed's stream `[seed, 45]`."""
    rng = np.random.default_rng([seed, 45])
    n_lanes = lanes_for(length)
    size_x, size_y = hall_size(n_lanes)
    route = serpentine(n_lanes)
    panels = []
    for wall, wall_len in enumerate((size_x, size_y, size_x, size_y)):
        for start, _ in _panels_along(rng, 0.0, wall_len):
            panels.append(WallPanel(wall, start, _texture(rng)))
    boxes, centres, radii, rows = [], [], [], []
    a = _lane_start_x()
    for row in range(1, n_lanes):
        # Odd rows are open at the east end (the route turns left around them), even rows at the west.
        x0, x1 = (0.0, a + LANE_LENGTH) if row % 2 == 1 else (a, size_x)
        for p0, p1 in _panels_along(rng, x0, x1):
            half = ((p1 - p0) / 2, PARTITION_HALF_THICKNESS)
            height = float(rng.uniform(*PARTITION_HEIGHT))
            boxes.append(Box(((p0 + p1) / 2, row * LANE_WIDTH), half, height, 0.0, _texture(rng)))
            centres.append(((p0 + p1) / 2, row * LANE_WIDTH))
            # camera._contact_shadow darkens the paper within 1.5 x (half diagonal + 0.15 m) of a box
            radii.append(1.5 * (float(np.hypot(*half)) + 0.15))
            rows.append(row)
    room = Texture("blocks", np.array([[0.42, 0.42, 0.44], [0.55, 0.54, 0.50], [0.30, 0.31, 0.33],
                                       [0.75, 0.78, 0.80], [0.48, 0.45, 0.40]]),
                   scale=0.45, grid=rng.integers(0, 5, size=(6, 40)))
    ceiling = Texture("checker", np.array([[0.70, 0.70, 0.68], [0.85, 0.85, 0.83]]), scale=0.6)
    floor = _hall_floor(rng, (size_x, size_y), route)
    arena = Arena(floor, tuple(panels), tuple(boxes), (), room, ceiling,
                  size=(size_x, size_y), texel=HALL_TEXEL)
    return Hall(arena, route, np.array(centres).reshape(-1, 2), np.array(radii), np.array(rows))
