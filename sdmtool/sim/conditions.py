"""The learnt route under other conditions: another season, another light, another speed.

A place-recognition case (`sdmtool simulate navigation --conditions other`, docs/simulation.md):
the learning traversal in the testbed as it was learnt, and a test traversal of the same route
months later:

- **another season**: the same geometry (walls, panels' edges, boxes, cylinders, the lines on the
  paper), each texture's details changed: its colours tinted warmer and drawn again around the old
  ones, its pattern's period and phase moved, a third of a poster's blocks recoloured; the paper
  yellowed, with new unevenness and fallen leaves on it. A frame looks like the learnt one in
  layout, not in detail;
- **another light**: from the other side and lower (less ambient), falling off across the sheet,
  warmer, the camera's exposure darker and flatter;
- **another speed**: 1.3x the learnt speed and a third of a view spacing further on at the
  start, a centimetre to the side and a degree off in heading: its views lie between the learnt
  ones, not on them.

Everything is drawn from the seed's streams `[seed, 41]` (the season) and `[seed, 43, k]` (the
traversals), none of which the shipped recordings use, so they keep their bytes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sdmtool.sim import scalar_math as libm
from sdmtool.sim.arena import Arena, Box, Cylinder, Texture, WallPanel, smooth_field
from sdmtool.sim.camera import Light
from sdmtool.sim.navigation import VIEW_SPACING, RunSpec

CONDITIONS = ("same", "other")

# The test traversal's drive: faster, started between two learnt views, a little off the line.
OTHER_SPEED = 1.3
OTHER_START_M = VIEW_SPACING / 3
OTHER_LATERAL_M = 0.015
OTHER_HEADING_DEG = 1.5
# The season's strength: how far colours move (the tint and a spread around it), how much a
# pattern's period changes, the share of a poster's blocks recoloured.
SEASON_TINT = np.array([1.10, 0.93, 0.72])  # warmer, as autumn light through leaves
SEASON_COLOUR_SD = 0.20
SEASON_SCALE_SD = 0.30
SEASON_BLOCKS_REDRAWN = 0.60
LEAVES_PER_M2 = 40.0
# The light: from the north-east and lower than the learnt one's (south-west, high), less ambient,
# falling off by OTHER_GRADIENT across the sheet from west to east, through a canopy of leaves
# whose shadows (patches about DAPPLE_CELL across) take up to DAPPLE_DEPTH of it; a warm colour.
OTHER_LIGHT_DIRECTION = np.array([0.55, 0.40, 0.45])
OTHER_AMBIENT = 0.48
OTHER_GRADIENT = 0.30  # relative change of the lit radiance from the west edge to the east edge
DAPPLE_CELL = 0.05  # m
DAPPLE_DEPTH = 0.70
OTHER_TINT = (1.06, 0.97, 0.84)


def learn_spec(name: str = "season_learn") -> RunSpec:
    """The learning traversal: the learnt route at the learnt speed, the learning run's sensor."""
    return RunSpec(name, noise_dn=1.0)


def other_spec(name: str = "season_test") -> RunSpec:
    """The test traversal under other conditions: faster, offset, another exposure, more noise."""
    return RunSpec(name, lateral_m=OTHER_LATERAL_M, heading_deg=OTHER_HEADING_DEG, start_m=OTHER_START_M,
                   speed_factor=OTHER_SPEED, brightness=-0.05, contrast=0.82, noise_dn=2.0)


def same_spec(name: str) -> RunSpec:
    """A test traversal under the same conditions: the repeat runs' small drift, sensor noise."""
    return RunSpec(name, lateral_drift_m=0.001, heading_drift_deg=0.1, noise_dn=1.0)


@dataclass(frozen=True)
class Dapple:
    """The other light's modulation (`camera.Light.modulation`): light falling off from west to
    east across the sheet, times the shadows of a leaf canopy above it, projected along the light
    onto whatever the rays hit (so walls and boxes carry them too, shifted with their height)."""

    canopy: np.ndarray  # (ny, nx) shadow share in [0, 1] on a grid of `cell` metres, wrapping
    cell: float
    shift: tuple[float, float]  # horizontal shift of the shadow per metre of height
    depth: float
    gradient: float  # relative change per metre east of `centre_x`
    centre_x: float

    def __call__(self, points: np.ndarray) -> np.ndarray:
        # Bilinear lookup of the canopy at the points' projections along the light.
        u = (points[:, 0] + points[:, 2] * self.shift[0]) / self.cell
        v = (points[:, 1] + points[:, 2] * self.shift[1]) / self.cell
        iu, iv = np.floor(u), np.floor(v)
        fu, fv = u - iu, v - iv
        ny, nx = self.canopy.shape
        i0, j0 = iv.astype(np.int64) % ny, iu.astype(np.int64) % nx
        i1, j1 = (i0 + 1) % ny, (j0 + 1) % nx
        c = self.canopy
        shadow = ((c[i0, j0] * (1 - fu) + c[i0, j1] * fu) * (1 - fv)
                  + (c[i1, j0] * (1 - fu) + c[i1, j1] * fu) * fv)
        falloff = 1.0 + self.gradient * (points[:, 0] - self.centre_x)
        return np.maximum((1.0 - self.depth * shadow) * falloff, 0.2)


def other_light(size: tuple[float, float], seed: int) -> Light:
    """The other light over a sheet of `size` metres (the gradient spans its width whatever its
    size), its canopy drawn from the seed's stream `[seed, 42]`."""
    direction = OTHER_LIGHT_DIRECTION / np.linalg.norm(OTHER_LIGHT_DIRECTION)
    rng = np.random.default_rng([seed, 42])
    margin = 1.0  # the walls' and boxes' shadows fall up to about this far beyond the sheet
    ny = int(np.ceil((size[1] + 2 * margin) / DAPPLE_CELL))
    nx = int(np.ceil((size[0] + 2 * margin) / DAPPLE_CELL))
    # Leaves and gaps: a random field pushed towards 0 and 1 with soft edges between.
    canopy = np.clip(rng.normal(0.0, 1.0, size=(ny, nx)) * 1.5 + 0.5, 0.0, 1.0)
    shift = (-float(direction[0] / direction[2]), -float(direction[1] / direction[2]))
    dapple = Dapple(canopy, DAPPLE_CELL, shift, DAPPLE_DEPTH, -OTHER_GRADIENT / size[0], size[0] / 2)
    return Light(direction, OTHER_AMBIENT, dapple)


@dataclass(frozen=True)
class ShiftedTexture(Texture):
    """A texture whose pattern is moved by (du, dv) metres along the surface."""

    du: float = 0.0
    dv: float = 0.0

    def sample(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return super().sample(u + self.du, v + self.dv)


def season_texture(texture: Texture, rng: np.random.Generator) -> Texture:
    """The same kind of pattern in another season: colours moved, period and phase changed."""
    colours = np.clip(texture.colours * SEASON_TINT
                      + rng.normal(0.0, SEASON_COLOUR_SD, size=texture.colours.shape), 0.03, 0.97)
    if texture.kind == "plain":
        return Texture("plain", colours)
    scale = texture.scale * float(np.clip(1.0 + rng.normal(0.0, SEASON_SCALE_SD), 0.7, 1.4))
    grid = texture.grid
    if grid is not None:
        redraw = rng.random(grid.shape) < SEASON_BLOCKS_REDRAWN
        grid = np.where(redraw, rng.integers(0, len(colours), size=grid.shape), grid)
    du, dv = (float(v) for v in rng.uniform(0.0, 2.0 * scale, size=2))
    return ShiftedTexture(texture.kind, colours, scale, grid, du, dv)


def season_floor(floor: np.ndarray, texel: float, rng: np.random.Generator) -> np.ndarray:
    """The paper in another season: yellowed, new unevenness over the old, fallen leaves on it
    (ellipses of 1 to 3 cm in browns and yellows). Same dtype and size as `floor`."""
    ny, nx, _ = floor.shape
    out = np.empty_like(floor)
    paper = np.array([1.0, 0.97, 0.88], dtype=np.float32)  # yellowed
    field = smooth_field(rng, ny, nx, max(1, int(round(0.12 / texel))))
    for start in range(0, ny, 512):
        rows = slice(start, min(ny, start + 512))
        shade = 1.0 + 0.04 * field[rows]
        out[rows] = np.clip(floor[rows] * paper * shade[:, :, None], 0.0, 1.0)
    del field
    n_leaves = int(round(LEAVES_PER_M2 * nx * ny * texel * texel))
    centres = rng.uniform(0.0, 1.0, size=(n_leaves, 2)) * np.array([nx, ny])
    axes = rng.uniform(0.005, 0.015, size=(n_leaves, 2)) / texel  # half axes in texels
    angles = rng.uniform(0.0, np.pi, size=n_leaves)
    palette = np.array([[0.55, 0.30, 0.10], [0.70, 0.45, 0.12], [0.80, 0.65, 0.20],
                        [0.45, 0.22, 0.08]], dtype=np.float32)
    colour = palette[rng.integers(0, len(palette), size=n_leaves)]
    for (cx, cy), (ax, ay), angle, rgb in zip(centres, axes, angles, colour, strict=True):
        _leaf(out, cx, cy, ax, ay, float(angle), rgb)
    return out


def _leaf(floor: np.ndarray, cx: float, cy: float, ax: float, ay: float, angle: float,
          rgb: np.ndarray) -> None:
    """Paint one leaf (a filled ellipse with a soft one-texel rim) onto `floor` in place."""
    ny, nx, _ = floor.shape
    r = int(np.ceil(max(ax, ay))) + 1
    x0, x1 = max(0, int(cx) - r), min(nx, int(cx) + r + 1)
    y0, y1 = max(0, int(cy) - r), min(ny, int(cy) + r + 1)
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    c, s = float(libm.cos(angle)), float(libm.sin(angle))
    dx, dy = xx + 0.5 - cx, yy + 0.5 - cy
    u, v = (dx * c + dy * s) / ax, (-dx * s + dy * c) / ay
    dist = np.sqrt(u * u + v * v)
    cover = np.clip((1.0 - dist) * min(ax, ay) + 0.5, 0.0, 1.0).astype(np.float32)[:, :, None]
    patch = floor[y0:y1, x0:x1]
    floor[y0:y1, x0:x1] = patch * (1 - cover) + rgb * cover


def season_arena(arena: Arena, seed: int) -> Arena:
    """The same arena (geometry, panels' edges, objects, lines) in another season, from the seed's
    stream `[seed, 41]`: every texture and the paper changed as the module docstring says."""
    rng = np.random.default_rng([seed, 41])
    panels = tuple(WallPanel(p.wall, p.start, season_texture(p.texture, rng)) for p in arena.panels)
    boxes = tuple(_season_box(b, rng) for b in arena.boxes)
    extra = tuple(_season_box(b, rng) for b in arena.extra_boxes)
    cylinders = tuple(_season_cylinder(c, rng) for c in arena.cylinders)
    floor = season_floor(arena.floor, arena.texel, rng)
    return replace(arena, floor=floor, panels=panels, boxes=boxes, cylinders=cylinders, extra_boxes=extra)


def _season_box(box: Box, rng: np.random.Generator) -> Box:
    return replace(box, texture=season_texture(box.texture, rng))


def _season_cylinder(cyl: Cylinder, rng: np.random.Generator) -> Cylinder:
    return replace(cyl, texture=season_texture(cyl.texture, rng))
