"""Scene geometry of the simulated Lizard testbed (paper Fig. 5).

A large white sheet of paper (the floor, with black path lines drawn on it) bounded by an
artificial scenario: walls made of panels with varied texture and contrast (stripes, checks,
posters of coloured blocks, plain low-contrast card), plus boxes and cylinders standing on the
paper. Outside the walls is a dim lab room, seen above the walls' tops.

Everything is in metres in a world frame with x east, y north, z up; the paper covers
[0, ARENA_X] x [0, ARENA_Y]. The geometry is fixed; the seed only picks the colours and patterns
of the textures, so every run of one recording set sees the same world.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from sdmtool.sim import scalar_math as libm

ARENA_X = 3.0  # paper sheet size (m)
ARENA_Y = 2.2
WALL_HEIGHT = 0.45
ROOM_MARGIN = 2.5  # lab room walls this far outside the arena
ROOM_HEIGHT = 2.6
FLOOR_TEXEL = 0.003  # floor texture resolution (m per texel)
LINE_WIDTH = 0.018  # black path lines on the paper (m)


@dataclass(frozen=True)
class Texture:
    """A procedural pattern over surface coordinates (u along the surface, v up), in metres.

    kind: "plain" | "stripes" | "hstripes" | "checker" | "blocks".
    """

    kind: str
    colours: np.ndarray  # (k, 3) float in [0, 1]
    scale: float = 0.05  # stripe period / check size / block size (m)
    grid: np.ndarray | None = None  # (rows, cols) colour indices for "blocks"

    def sample(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Colours (n, 3) at surface coordinates u, v (n,)."""
        c = self.colours
        if self.kind == "plain":
            return np.broadcast_to(c[0], (u.size, 3))
        if self.kind == "stripes":
            idx = (np.floor(u / self.scale).astype(np.int64)) % len(c)
        elif self.kind == "hstripes":
            idx = (np.floor(v / self.scale).astype(np.int64)) % len(c)
        elif self.kind == "checker":
            idx = (np.floor(u / self.scale).astype(np.int64)
                   + np.floor(v / self.scale).astype(np.int64)) % len(c)
        elif self.kind == "blocks":
            assert self.grid is not None
            rows, cols = self.grid.shape
            r = np.floor(v / self.scale).astype(np.int64) % rows
            q = np.floor(u / self.scale).astype(np.int64) % cols
            idx = self.grid[r, q]
        else:  # pragma: no cover - kinds are fixed by make_arena
            raise ValueError(f"unknown texture kind {self.kind!r}")
        return c[idx]


@dataclass(frozen=True)
class WallPanel:
    """One textured stretch of an arena wall: wall index (0 south, 1 east, 2 north, 3 west)."""

    wall: int
    start: float  # along-wall coordinate where the panel starts (m)
    texture: Texture


@dataclass(frozen=True)
class Box:
    """An upright box standing on the floor: centre (x, y), half sizes, yaw (rad)."""

    centre: tuple[float, float]
    half: tuple[float, float]
    height: float
    yaw: float
    texture: Texture


@dataclass(frozen=True)
class Cylinder:
    """An upright cylinder standing on the floor."""

    centre: tuple[float, float]
    radius: float
    height: float
    texture: Texture


@dataclass(frozen=True)
class Arena:
    """The whole scene: floor texture image, wall panels, objects and the room around."""

    floor: np.ndarray  # (ny, nx, 3) float texture of the paper, FLOOR_TEXEL per texel
    panels: tuple[WallPanel, ...]
    boxes: tuple[Box, ...]
    cylinders: tuple[Cylinder, ...]
    room: Texture
    ceiling: Texture
    extra_boxes: tuple[Box, ...] = field(default=())
    # The sheet's size (m) and the floor image's texel (m): the testbed's by default; a larger
    # hall (`long_route.py`) uses a coarser texel so its floor image stays a few tens of MB.
    size: tuple[float, float] = (ARENA_X, ARENA_Y)
    texel: float = FLOOR_TEXEL

    def with_boxes(self, *boxes: Box) -> Arena:
        """The same arena with extra objects (an occluder placed for one run)."""
        return replace(self, extra_boxes=self.extra_boxes + tuple(boxes))

    @property
    def all_boxes(self) -> tuple[Box, ...]:
        return self.boxes + self.extra_boxes


def wall_length(wall: int) -> float:
    """Length of arena wall `wall` (0 south, 1 east, 2 north, 3 west)."""
    return ARENA_X if wall in (0, 2) else ARENA_Y


def random_texture(rng: np.random.Generator, kind: str, contrast: float) -> Texture:
    """A texture whose colours differ by about `contrast` (0 = flat, 1 = black on white)."""
    base = rng.uniform(0.25, 0.75, size=3)
    if kind == "plain":
        return Texture("plain", base[None, :])
    if kind == "blocks":
        k = 5
        colours = np.clip(base + contrast * rng.uniform(-0.6, 0.6, size=(k, 3)), 0.03, 0.97)
        grid = rng.integers(0, k, size=(6, 9))
        return Texture("blocks", colours, scale=float(rng.uniform(0.04, 0.08)), grid=grid)
    second = np.clip(base + contrast * rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 0.8, 3), 0.03, 0.97)
    colours = np.stack([base, second])
    scale = float(rng.uniform(0.025, 0.09))
    return Texture(kind, colours, scale=scale)


def _path_points(route: np.ndarray, spacing: float = 0.005) -> np.ndarray:
    """Densify a polyline so the floor lines can be drawn point by point."""
    pts = [route[:1]]
    for a, b in zip(route[:-1], route[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        pts.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.concatenate(pts)


def smooth_field(rng: np.random.Generator, ny: int, nx: int, cell: int) -> np.ndarray:
    """A smooth random field (ny, nx) float32 of unit spread: bilinear between coarse samples
    `cell` texels apart, in row blocks (the season's paper, the hall's floor). The arena's own
    floor computes the same field in float64 at once, as its shipped recordings were made."""
    coarse = rng.normal(0.0, 1.0, size=(ny // cell + 2, nx // cell + 2))
    yy = np.linspace(0, coarse.shape[0] - 1.001, ny)
    xx = np.linspace(0, coarse.shape[1] - 1.001, nx)
    y0, x0 = yy.astype(int), xx.astype(int)
    fx = (xx - x0)[None, :]
    out = np.empty((ny, nx), dtype=np.float32)
    for start in range(0, ny, 512):  # in row blocks: a hall's floor has millions of texels
        rows = slice(start, min(ny, start + 512))
        fy = (yy[rows] - y0[rows])[:, None]
        a, b = coarse[y0[rows]], coarse[y0[rows] + 1]
        out[rows] = ((a[:, x0] * (1 - fx) + a[:, x0 + 1] * fx) * (1 - fy)
                     + (b[:, x0] * (1 - fx) + b[:, x0 + 1] * fx) * fy)
    return out


def line_coverage(lines: list[np.ndarray], ny: int, nx: int, texel: float) -> np.ndarray:
    """(ny, nx) float32 share of each floor texel covered by the black lines of LINE_WIDTH through
    the points of `lines` ((n, 2) x, y in metres, dense enough to leave no gap): a disk stamped at
    every point, its edges softened so the lines show no texel steps close to the camera."""
    ink = np.zeros((ny, nx), dtype=np.float32)
    radius = int(np.ceil(LINE_WIDTH / 2 / texel))
    offsets = [(dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)
               if (dy * dy + dx * dx) * texel**2 <= (LINE_WIDTH / 2) ** 2]
    for pts in lines:
        iy = np.round(pts[:, 1] / texel).astype(int)
        ix = np.round(pts[:, 0] / texel).astype(int)
        for dy, dx in offsets:
            ok = (iy + dy >= 0) & (iy + dy < ny) & (ix + dx >= 0) & (ix + dx < nx)
            ink[iy[ok] + dy, ix[ok] + dx] = 1.0
    return cv2.GaussianBlur(ink, (0, 0), sigmaX=0.9)


def _floor_texture(rng: np.random.Generator, lines: list[np.ndarray], unevenness: float = 0.015) -> np.ndarray:
    """White paper with faint large-scale unevenness (standard deviation `unevenness` of the
    [0, 1] reflectance) and the black path lines drawn on it."""
    nx, ny = int(ARENA_X / FLOOR_TEXEL), int(ARENA_Y / FLOOR_TEXEL)
    coarse = rng.normal(0.0, 1.0, size=(ny // 50 + 2, nx // 50 + 2))
    yy = np.linspace(0, coarse.shape[0] - 1.001, ny)
    xx = np.linspace(0, coarse.shape[1] - 1.001, nx)
    y0, x0 = yy.astype(int), xx.astype(int)
    fy, fx = (yy - y0)[:, None], (xx - x0)[None, :]
    smooth = (coarse[y0][:, x0] * (1 - fy) * (1 - fx) + coarse[y0 + 1][:, x0] * fy * (1 - fx)
              + coarse[y0][:, x0 + 1] * (1 - fy) * fx + coarse[y0 + 1][:, x0 + 1] * fy * fx)
    grey = 0.93 + unevenness * smooth
    coverage = line_coverage([_path_points(line) for line in lines], ny, nx, FLOOR_TEXEL)
    grey = grey * (1 - coverage) + 0.08 * coverage
    tint = np.array([1.0, 0.995, 0.97])  # slightly warm paper
    return np.clip(grey[:, :, None] * tint, 0.0, 1.0).astype(np.float32)


def make_arena(seed: int, lines: list[np.ndarray], *, objects: bool = True, unevenness: float = 0.015) -> Arena:
    """The testbed for `seed`: fixed geometry, seeded textures, the given path lines on the floor.

    `objects = False` leaves the sheet empty (the boxes and cylinders are still drawn from the
    stream, so the walls and the floor keep their textures); `unevenness`: the paper's own shading.
    """
    rng = np.random.default_rng([seed, 5])  # a stream of its own: the arena never shifts with runs
    # Sixteen panels, four per wall: every pattern kind several times, one plain card among them,
    # and low, medium and high contrast mixed.
    kinds = rng.permutation(["stripes", "checker", "blocks", "hstripes"] * 4)
    kinds[int(rng.integers(16))] = "plain"
    panels = []
    for wall in range(4):
        length = wall_length(wall)
        edges = np.sort(rng.uniform(0.15, length - 0.15, size=3))
        for k, start in enumerate(np.concatenate([[0.0], edges])):
            contrast = float(rng.choice([0.15, 0.4, 0.8]))
            texture = random_texture(rng, str(kinds[4 * wall + k]), contrast)
            panels.append(WallPanel(wall, float(start), texture))

    def tex(kind: str, contrast: float) -> Texture:
        return random_texture(rng, kind, contrast)

    boxes = (
        Box((0.35, 1.80), (0.15, 0.10), 0.35, np.radians(20), tex("stripes", 0.8)),
        Box((0.40, 1.05), (0.11, 0.11), 0.30, np.radians(45), tex("checker", 0.6)),
        Box((1.95, 0.12), (0.20, 0.07), 0.22, 0.0, tex("plain", 0.0)),
        Box((2.65, 1.05), (0.10, 0.15), 0.28, np.radians(-15), tex("blocks", 0.7)),
    )
    cylinders = (
        Cylinder((2.65, 0.40), 0.12, 0.40, tex("hstripes", 0.8)),
        Cylinder((2.78, 1.60), 0.08, 0.50, tex("blocks", 0.5)),
        Cylinder((1.30, 0.95), 0.08, 0.45, tex("stripes", 0.4)),
    )
    room = Texture("blocks", np.array([[0.42, 0.42, 0.44], [0.55, 0.54, 0.50], [0.30, 0.31, 0.33],
                                       [0.75, 0.78, 0.80], [0.48, 0.45, 0.40]]),
                   scale=0.45, grid=rng.integers(0, 5, size=(6, 40)))
    ceiling = Texture("checker", np.array([[0.70, 0.70, 0.68], [0.85, 0.85, 0.83]]), scale=0.6)
    floor = _floor_texture(rng, lines, unevenness)
    if not objects:
        boxes, cylinders = (), ()
    return Arena(floor, tuple(panels), boxes, cylinders, room, ceiling)


def clearance(arena: Arena, points: np.ndarray) -> float:
    """Smallest distance (m) from any of `points` (n, 2) to a wall or an object's footprint."""
    pts = np.asarray(points, dtype=np.float64)
    size_x, size_y = arena.size
    walls = np.min(np.stack([pts[:, 0], size_x - pts[:, 0], pts[:, 1], size_y - pts[:, 1]]))
    best = float(walls)
    for box in arena.all_boxes:
        c, s = libm.cos(box.yaw), libm.sin(box.yaw)
        d = pts - np.asarray(box.centre)
        local = np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c], axis=1)
        outside = np.maximum(np.abs(local) - np.asarray(box.half), 0.0)
        best = min(best, float(np.min(np.linalg.norm(outside, axis=1))))
    for cyl in arena.cylinders:
        d = np.linalg.norm(pts - np.asarray(cyl.centre), axis=1) - cyl.radius
        best = min(best, float(np.min(d)))
    return best
