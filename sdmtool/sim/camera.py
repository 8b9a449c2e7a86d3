"""A pinhole camera mounted low on the small robot, rendering the arena by ray casting.

Each pixel casts one ray from the camera centre; the nearest hit among the floor, the arena walls,
the boxes, the cylinders and the room beyond gives its colour (texture x Lambertian shading under
one light, the shipped recordings' unless `render` is given another `Light`, plus soft contact
shadows on the paper). All of it is vectorised numpy over the pixels, so a 320x256 view takes a
few tens of milliseconds. Moving the robot therefore gives real parallax and perspective, not a
shifted crop of one picture.

Frames: the robot pose is (x, y, yaw) on the floor; the camera sits `forward_offset` ahead of the
robot centre at `mount_height`, looks along the robot's heading, pitched down by `pitch_deg`.
Image rows run top to bottom, columns left to right (as a ROS image).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from sdmtool.sim import scalar_math as libm
from sdmtool.sim.arena import (
    ROOM_HEIGHT,
    ROOM_MARGIN,
    WALL_HEIGHT,
    Arena,
    Box,
    Cylinder,
)

_LIGHT = np.array([-0.45, -0.30, 0.84]) / np.linalg.norm([-0.45, -0.30, 0.84])
_AMBIENT = 0.62


@dataclass(frozen=True)
class Light:
    """The scene's one light: unit direction towards it, the ambient share, and optionally a
    `modulation`: the factor (n,) on the radiance at world points (n, 3) where rays hit the arena
    (light falling off across the sheet, dappled shadows; `conditions.py`). The room beyond the
    walls is background and keeps its radiance."""

    direction: np.ndarray = field(default_factory=lambda: _LIGHT)
    ambient: float = _AMBIENT
    modulation: Callable[[np.ndarray], np.ndarray] | None = None


# The shipped recordings' light: render() without `light` computes with exactly these numbers.
DEFAULT_LIGHT = Light()


def _shade(normals_dot_light: np.ndarray | float, ambient: float = _AMBIENT) -> np.ndarray | float:
    return ambient + (1.0 - ambient) * np.maximum(normals_dot_light, 0.0)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: image size, horizontal field of view, mounting on the robot."""

    width: int = 240  # 3x the paper's 80x64, same aspect: ingest's resize does real work
    height: int = 192
    hfov_deg: float = 60.0
    mount_height: float = 0.10  # m above the floor: Lizard is a small robot
    pitch_deg: float = 6.0  # looking down by this much
    forward_offset: float = 0.05  # m ahead of the robot centre

    @property
    def focal_px(self) -> float:
        return self.width / 2 / libm.tan(np.radians(self.hfov_deg) / 2)

    @cached_property
    def _rays_robot(self) -> np.ndarray:
        """Unit ray directions (H*W, 3) in the robot frame (x forward, y left, z up)."""
        f = self.focal_px
        u = np.arange(self.width) - (self.width - 1) / 2
        v = np.arange(self.height) - (self.height - 1) / 2
        uu, vv = np.meshgrid(u, v)
        d = np.stack([np.full(uu.shape, f), -uu, -vv], axis=-1).reshape(-1, 3)
        p = np.radians(self.pitch_deg)  # rotate about the robot's y axis, nose down
        rot = np.array([[libm.cos(p), 0, libm.sin(p)], [0, 1, 0], [-libm.sin(p), 0, libm.cos(p)]])
        d = d @ rot.T
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    @cached_property
    def _rays_up(self) -> np.ndarray:
        """The rays' height components (H*W,), contiguous: the same in the robot and the world
        frame, whatever the pose."""
        return np.ascontiguousarray(self._rays_robot[:, 2])

    @cached_property
    def _floor_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """The rays that can reach the floor, whatever the pose: their indices (ascending) and
        distances to the floor plane. A ray's height component and the camera's height do not
        change with the pose, so neither does which rays head down nor how far they go."""
        t = _safe_div(-self.mount_height, self._rays_robot[:, 2])
        down = np.flatnonzero((self._rays_robot[:, 2] < 0) & np.isfinite(t) & (t > 1e-9))
        return down, t[down]

    def rays(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """Camera origin (3,) and world ray directions (H*W, 3) for robot pose (x, y, yaw)."""
        c, s = libm.cos(yaw), libm.sin(yaw)
        origin = np.array([x + self.forward_offset * c, y + self.forward_offset * s,
                           self.mount_height])
        r = self._rays_robot
        world = np.empty_like(r)
        world[:, 0] = c * r[:, 0] - s * r[:, 1]
        world[:, 1] = s * r[:, 0] + c * r[:, 1]
        world[:, 2] = r[:, 2]
        return origin, world


class _Hits:
    """Nearest-hit bookkeeping over all rays: distance and colour so far."""

    def __init__(self, n: int):
        self.t = np.full(n, np.inf)
        self.rgb = np.zeros((n, 3))

    def closer(self, t: np.ndarray, valid: np.ndarray) -> np.ndarray:
        return valid & (t > 1e-9) & (t < self.t)


def _safe_div(a: np.ndarray | float, b: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.asarray(a) / b
    return np.where(np.abs(b) < 1e-12, np.inf, out)


def _room(hits: _Hits, arena: Arena, o: np.ndarray, d_all: np.ndarray) -> None:
    """Background: the inside of the lab room box around the arena (walls and ceiling).

    Only rays that left the arena over the walls see it.
    """
    missed = np.flatnonzero(~np.isfinite(hits.t))
    if missed.size == 0:
        return
    d = d_all[missed]
    lo = np.array([-ROOM_MARGIN, -ROOM_MARGIN, 0.0])
    hi = np.array([arena.size[0] + ROOM_MARGIN, arena.size[1] + ROOM_MARGIN, ROOM_HEIGHT])
    t_axes = np.maximum(_safe_div(lo - o, d), _safe_div(hi - o, d))  # exit distance per axis
    t_axes = np.where(np.isfinite(t_axes), t_axes, np.inf)
    axis = np.argmin(t_axes, axis=1)
    t = t_axes[np.arange(len(d)), axis]
    p = o + d * t[:, None]
    rgb = np.empty((len(d), 3))
    side_x, side_y, top = axis == 0, axis == 1, axis == 2
    rgb[side_x] = arena.room.sample(p[side_x, 1] + ROOM_MARGIN, p[side_x, 2])
    rgb[side_y] = arena.room.sample(p[side_y, 0] + ROOM_MARGIN, p[side_y, 2])
    rgb[top] = arena.ceiling.sample(p[top, 0], p[top, 1]) * 1.05
    # The room is only background: it keeps t = inf so that anything in the arena covers it.
    hits.rgb[missed] = rgb * 0.8


def _walls(hits: _Hits, arena: Arena, o: np.ndarray, plane: _FloorPlane, dz: np.ndarray, light: Light) -> None:
    """The four arena walls, seen from inside (`plane`: the rays' floor-plane directions, `dz`
    their height components)."""
    size_x, size_y = arena.size
    dx, dy = plane.dx, plane.dy
    # The wall each ray heads for on each axis, one division per ray (the same quotients).
    tx = _safe_div(np.where(dx > 0, size_x - o[0], -o[0]), dx)
    ty = _safe_div(np.where(dy > 0, size_y - o[1], -o[1]), dy)
    t = np.minimum(tx, ty)
    z = o[2] + dz * t
    hit = np.flatnonzero(hits.closer(t, (z >= 0) & (z <= WALL_HEIGHT)))
    if hit.size == 0:
        return
    t, z, dxm, dym = t[hit], z[hit], dx[hit], dy[hit]
    px, py = o[0] + dxm * t, o[1] + dym * t
    on_x = tx[hit] <= ty[hit]
    wall = np.where(on_x, np.where(dxm > 0, 1, 3), np.where(dym > 0, 2, 0))
    # counter-clockwise coordinate along each wall
    along = np.where(wall == 0, px, np.where(wall == 1, py, np.where(wall == 2, size_x - px, size_y - py)))
    normals = np.array([[0, 1, 0], [-1, 0, 0], [0, -1, 0], [1, 0, 0]], dtype=float)
    rgb = np.empty((len(t), 3))
    for w in range(4):
        panels = [pn for pn in arena.panels if pn.wall == w]
        starts = np.array([pn.start for pn in panels])
        sel = np.flatnonzero(wall == w)
        along_w, z_w = along[sel], z[sel]
        which = np.searchsorted(starts, along_w, side="right") - 1
        part = np.empty((sel.size, 3))
        for k, panel in enumerate(panels):
            m = np.flatnonzero(which == k)
            part[m] = panel.texture.sample(along_w[m] - panel.start, z_w[m])
        rgb[sel] = part * _shade(normals[w] @ light.direction, light.ambient)
    # A darker skirting strip where the walls meet the paper, as card walls have.
    rgb[z < 0.012] *= 0.55
    hits.t[hit] = t
    hits.rgb[hit] = rgb


class _FloorPlane:
    """The rays' floor-plane directions, contiguous, and their squared lengths: computed once
    per view for the culls of every object."""

    def __init__(self, d: np.ndarray):
        self.dx = np.ascontiguousarray(d[:, 0])
        self.dy = np.ascontiguousarray(d[:, 1])
        self.norm2 = self.dx * self.dx + self.dy * self.dy


def _candidates(o: np.ndarray, plane: _FloorPlane, centre: tuple[float, float], radius: float) -> np.ndarray:
    """Indices of rays whose floor-plane projection passes within `radius` of `centre`, ahead.

    A cheap cull: an object covers a small part of the view, so the exact intersection runs on
    those rays only.
    """
    cx, cy = centre[0] - o[0], centre[1] - o[1]
    dx, dy = plane.dx, plane.dy
    cross = dx * cy - dy * cx
    near = np.flatnonzero(cross * cross <= radius * radius * plane.norm2)
    if cx * cx + cy * cy < radius**2:  # the camera inside the circle: every direction is ahead
        return near
    # Ahead of the camera: tested on the rays passing close only, the same values rays alone give.
    return near[dx[near] * cx + dy[near] * cy > 0]


def _may_reach(hits: _Hits, o: np.ndarray, d: np.ndarray, plane: _FloorPlane, idx: np.ndarray,
               centre: tuple[float, float], radius: float, height: float) -> np.ndarray | None:
    """Which of the candidate rays `idx` can still hit an object standing within `radius` of
    `centre` up to `height`, or None for all of them (the camera inside that circle).

    Any point of the object is at least D - radius from the camera across the floor (D: the
    camera's distance to `centre`), so a ray gets there no sooner than t_min = (D - radius) /
    |its floor direction|: one that already hit something closer (hits.t < t_min), or that
    rises above `height` before t_min, cannot hit the object, and the exact test would turn it
    down. A margin (a millionth of t_min, 1e-6 m in height) keeps every ray the exact test could
    accept, rounding included, so the culled rays only save that test's work; the others go
    through it unchanged.
    """
    cx, cy = centre[0] - o[0], centre[1] - o[1]
    gap = float(np.sqrt(cx * cx + cy * cy)) - radius
    if gap <= 1e-6:
        return None
    with np.errstate(divide="ignore"):
        t_min = gap / np.sqrt(plane.norm2[idx])
    t_min *= 1 - 1e-6
    dz = d[idx, 2]
    return (hits.t[idx] >= t_min) & ~((dz > 0) & (o[2] + dz * t_min > height + 1e-6))


def _box(hits: _Hits, box: Box, o: np.ndarray, d: np.ndarray, plane: _FloorPlane, light: Light) -> None:
    idx = _candidates(o, plane, box.centre, float(np.hypot(*box.half)))
    if idx.size == 0:
        return
    c, s = libm.cos(box.yaw), libm.sin(box.yaw)
    to_local = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    ol = to_local @ (o - np.array([box.centre[0], box.centre[1], 0.0]))
    dl = d[idx] @ to_local.T
    reach = _may_reach(hits, o, d, plane, idx, box.centre, float(np.hypot(*box.half)), box.height)
    if reach is not None:
        idx, dl = idx[reach], dl[reach]
        if idx.size == 0:
            return
    lo = np.array([-box.half[0], -box.half[1], 0.0])
    hi = np.array([box.half[0], box.half[1], box.height])
    t1, t2 = _safe_div(lo - ol, dl), _safe_div(hi - ol, dl)
    # Rays parallel to a slab: inside it the slab never bounds them, outside they miss.
    inside = (ol >= lo) & (ol <= hi)
    parallel = np.abs(dl) < 1e-12
    near = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    far = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    t_in, t_out = near.max(axis=1), far.min(axis=1)
    ok = (t_in <= t_out) & (t_in > 1e-9) & (t_in < hits.t[idx])
    if not ok.any():
        return
    t = t_in[ok]
    axis = np.argmax(near[ok], axis=1)
    p = ol + dl[ok] * t[:, None]
    sign = -np.sign(dl[ok][np.arange(len(t)), axis])
    normal_local = np.zeros((len(t), 3))
    normal_local[np.arange(len(t)), axis] = sign
    normal = normal_local @ to_local  # back to world (to_local is orthonormal)
    u = np.where(axis == 0, p[:, 1] + box.half[1], p[:, 0] + box.half[0])
    v = np.where(axis == 2, p[:, 1] + box.half[1], p[:, 2])
    rgb = box.texture.sample(u, v) * _shade(normal @ light.direction, light.ambient)[:, None]
    hits.t[idx[ok]] = t
    hits.rgb[idx[ok]] = rgb


def _cylinder(hits: _Hits, cyl: Cylinder, o: np.ndarray, d: np.ndarray, plane: _FloorPlane, light: Light) -> None:
    idx = _candidates(o, plane, cyl.centre, cyl.radius)
    if idx.size == 0:
        return
    dd = d[idx]
    oc = o[:2] - np.asarray(cyl.centre)
    a = dd[:, 0] ** 2 + dd[:, 1] ** 2
    b = 2 * (dd[:, :2] @ oc)
    cc = oc @ oc - cyl.radius**2
    disc = b * b - 4 * a * cc
    ok = (disc >= 0) & (a > 1e-12)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / (2 * a)
    z = o[2] + dd[:, 2] * t
    ok &= (z >= 0) & (z <= cyl.height) & (t > 1e-9) & (t < hits.t[idx])
    if not ok.any():
        return
    t = t[ok]
    p = o + dd[ok] * t[:, None]
    n_xy = (p[:, :2] - np.asarray(cyl.centre)) / cyl.radius
    angle = libm.arctan2(n_xy[:, 1], n_xy[:, 0]) + np.pi
    rgb = cyl.texture.sample(angle * cyl.radius, p[:, 2]) * _shade(n_xy @ light.direction[:2], light.ambient)[:, None]
    hits.t[idx[ok]] = t
    hits.rgb[idx[ok]] = rgb


def _near(x: np.ndarray, y: np.ndarray, centre: tuple[float, float], reach: float) -> np.ndarray:
    """Indices of the points with |x - cx| + |y - cy| < reach, ascending. A sum of two magnitudes
    is no smaller than the first (rounding keeps that order), so only the points with
    |x - cx| < reach can qualify: the sum is formed on those alone, with the same values."""
    ax = np.abs(x - centre[0])
    maybe = np.flatnonzero(ax < reach)
    return maybe[ax[maybe] + np.abs(y[maybe] - centre[1]) < reach]


def _contact_shadow(arena: Arena, xy: np.ndarray) -> np.ndarray:
    """Darkening of the paper close to walls and objects (soft ambient occlusion)."""
    x, y = xy[:, 0], xy[:, 1]
    wall_d = np.minimum(np.minimum(x, arena.size[0] - x), np.minimum(y, arena.size[1] - y))
    factor = 1 - 0.22 * libm.exp(-wall_d / 0.05)
    for box in arena.all_boxes:
        reach = float(np.hypot(*box.half)) + 0.15  # the shadow is negligible beyond this
        near = _near(x, y, box.centre, 1.5 * reach)
        if near.size == 0:
            continue
        c, s = libm.cos(box.yaw), libm.sin(box.yaw)
        dx, dy = x[near] - box.centre[0], y[near] - box.centre[1]
        # The distance to the footprint, as np.linalg.norm computes it: sqrt(a * a + b * b).
        a = np.maximum(np.abs(dx * c + dy * s) - box.half[0], 0.0)
        b = np.maximum(np.abs(-dx * s + dy * c) - box.half[1], 0.0)
        dist = np.sqrt(a * a + b * b)
        factor[near] *= 1 - 0.45 * libm.exp(-dist / 0.025)
    for cyl in arena.cylinders:
        reach = cyl.radius + 0.15
        near = _near(x, y, cyl.centre, 1.5 * reach)
        if near.size == 0:
            continue
        dist = np.maximum(np.hypot(x[near] - cyl.centre[0], y[near] - cyl.centre[1]) - cyl.radius, 0.0)
        factor[near] *= 1 - 0.45 * libm.exp(-dist / 0.025)
    return factor


def _floor(hits: _Hits, arena: Arena, o: np.ndarray, plane: _FloorPlane, light: Light, camera: Camera) -> None:
    # Only the rays heading down reach the floor: the others are never closer than what they hit.
    down, t_down = camera._floor_rays
    px, py = o[0] + plane.dx[down] * t_down, o[1] + plane.dy[down] * t_down
    inside = (px >= 0) & (px < arena.size[0]) & (py >= 0) & (py < arena.size[1])
    keep = np.flatnonzero(inside & (t_down < hits.t[down]))
    if keep.size == 0:
        return
    xy = np.stack([px[keep], py[keep]], axis=1)
    ny, nx, _ = arena.floor.shape
    # Bilinear texture lookup: nearest-texel steps would show on the lines close to the camera.
    fx = np.clip(xy[:, 0] / arena.texel - 0.5, 0, nx - 1.001)
    fy = np.clip(xy[:, 1] / arena.texel - 0.5, 0, ny - 1.001)
    ix, iy = fx.astype(np.int64), fy.astype(np.int64)
    wx, wy = (fx - ix)[:, None], (fy - iy)[:, None]
    # The four texels by flat index: the same values as floor[iy, ix] and friends, 6x faster.
    texels = arena.floor.reshape(-1, 3)
    k = iy * nx + ix
    tex = ((texels.take(k, axis=0) * (1 - wx) + texels.take(k + 1, axis=0) * wx) * (1 - wy)
           + (texels.take(k + nx, axis=0) * (1 - wx) + texels.take(k + nx + 1, axis=0) * wx) * wy)
    rgb = tex * (_shade(light.direction[2], light.ambient) * _contact_shadow(arena, xy))[:, None]
    hit = down[keep]
    hits.t[hit] = t_down[keep]
    hits.rgb[hit] = rgb


def _modulate(hits: _Hits, o: np.ndarray, d: np.ndarray, modulation: Callable[[np.ndarray], np.ndarray]) -> None:
    """Scale what the rays hit inside the arena by the light's factor at the hit points; the room
    beyond (t = inf) is left as it is."""
    hit = np.flatnonzero(np.isfinite(hits.t))
    points = o + d[hit] * hits.t[hit, None]
    hits.rgb[hit] *= np.asarray(modulation(points), dtype=np.float64)[:, None]


def render(arena: Arena, camera: Camera, x: float, y: float, yaw: float,
           light: Light | None = None) -> np.ndarray:
    """The noiseless view from robot pose (x, y, yaw): (H, W, 3) float32 radiance in [0, 1].

    `light`: another light than the shipped recordings' (`DEFAULT_LIGHT`, the same numbers).
    """
    light = DEFAULT_LIGHT if light is None else light
    o, d = camera.rays(x, y, yaw)
    hits = _Hits(len(d))
    plane = _FloorPlane(d)
    _walls(hits, arena, o, plane, camera._rays_up, light)
    _floor(hits, arena, o, plane, light, camera)
    _room(hits, arena, o, d)
    for box in arena.all_boxes:
        _box(hits, box, o, d, plane, light)
    for cyl in arena.cylinders:
        _cylinder(hits, cyl, o, d, plane, light)
    if light.modulation is not None:  # the shipped light has none: its views keep their bytes
        _modulate(hits, o, d, light.modulation)
    return np.clip(hits.rgb, 0.0, 1.0).reshape(camera.height, camera.width, 3).astype(np.float32)
