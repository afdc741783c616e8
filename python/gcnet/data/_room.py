"""Procedural furnished rooms for the indoor (3DMatch-like) generator.

World frame: z up, metres; the room's interior spans ``[0, W] x [0, D] x [0, H]``. Walls,
floor and ceiling are 10 cm thick boxes outside it, so the interior is closed and every camera
ray inside hits something.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..transforms import euler_zyx
from ._meshes import LocalFrame, MeshBuilder
from ._raycast import RaycastScene

_Z = np.array([0.0, 0.0, 1.0])


@dataclass
class Room:
    scene: RaycastScene
    size: np.ndarray  # (3,) interior W, D, H
    # Floor footprints of the furniture as circles (x, y, radius): where a camera must not stand.
    obstacles: list[tuple[float, float, float]] = field(default_factory=list)
    num_parts: int = 0

    def is_free(self, xy, clearance: float) -> bool:
        x, y = float(xy[0]), float(xy[1])
        W, D = self.size[0], self.size[1]
        if not (clearance <= x <= W - clearance and clearance <= y <= D - clearance):
            return False
        return all(np.hypot(x - ox, y - oy) > r + clearance for ox, oy, r in self.obstacles)


class _Walls:
    """Wall k: runs from ``start[k]`` along ``along[k]`` for ``length[k]``; ``inward[k]`` points
    into the room. A wall-aligned local frame has x along the wall, y inward, z up."""

    def __init__(self, W: float, D: float):
        self.start = [np.array(p, dtype=float) for p in ((0, 0, 0), (W, 0, 0), (W, D, 0), (0, D, 0))]
        self.along = [np.array(v, dtype=float) for v in ((1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0))]
        self.length = [W, D, W, D]
        self.inward = [np.cross(_Z, u) for u in self.along]

    def frame(self, builder: MeshBuilder, k: int, s: float, offset: float = 0.0) -> LocalFrame:
        origin = self.start[k] + self.along[k] * s + self.inward[k] * offset
        return builder.frame(origin, np.stack([self.along[k], self.inward[k], _Z], axis=1))


def _shell(b: MeshBuilder, W: float, D: float, H: float) -> None:
    t = 0.1
    b.add_box((W + 2 * t, D + 2 * t, t), (W / 2, D / 2, -t / 2))
    b.add_box((W + 2 * t, D + 2 * t, t), (W / 2, D / 2, H + t / 2))
    b.add_box((t, D + 2 * t, H), (-t / 2, D / 2, H / 2))
    b.add_box((t, D + 2 * t, H), (W + t / 2, D / 2, H / 2))
    b.add_box((W, t, H), (W / 2, -t / 2, H / 2))
    b.add_box((W, t, H), (W / 2, D + t / 2, H / 2))


def _wall_details(b: MeshBuilder, walls: _Walls, rng: np.random.Generator) -> None:
    """Doors, windows, pictures and radiators: thin boxes that break the walls' symmetry."""
    for k in range(4):
        for _ in range(rng.integers(1, 4)):
            kind = rng.choice(["door", "window", "picture", "radiator"])
            w = {"door": rng.uniform(0.8, 1.0), "window": rng.uniform(0.8, 1.6),
                 "picture": rng.uniform(0.3, 1.0), "radiator": rng.uniform(0.6, 1.2)}[kind]
            if walls.length[k] < w + 0.4:
                continue
            f = walls.frame(b, k, rng.uniform(w / 2 + 0.2, walls.length[k] - w / 2 - 0.2))
            if kind == "door":
                h = rng.uniform(2.0, 2.1)
                f.box((w, 0.04, h), (0, 0.02, h / 2))
                f.cylinder(0.02, 0.12, (w / 2 - 0.1, 0.1, 1.0), tilt=_axis_y())
            elif kind == "window":
                z0, h = rng.uniform(0.8, 1.0), rng.uniform(0.8, 1.3)
                f.box((w, 0.06, h), (0, 0.03, z0 + h / 2))
                f.box((w + 0.1, 0.18, 0.03), (0, 0.09, z0 - 0.015))
            elif kind == "picture":
                h, zc = rng.uniform(0.3, 0.8), rng.uniform(1.3, 1.7)
                f.box((w, rng.uniform(0.02, 0.05), h), (0, 0.02, zc))
            else:
                h, d = rng.uniform(0.5, 0.7), rng.uniform(0.08, 0.12)
                f.box((w, d, h), (0, d / 2 + 0.04, 0.12 + h / 2))


def _axis_y() -> np.ndarray:
    """Rotation taking a primitive's z axis onto y (cylinders lying along y)."""
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _axis_x() -> np.ndarray:
    return np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def _table_clutter(f: LocalFrame, L: float, Wd: float, top: float, rng: np.random.Generator) -> None:
    for _ in range(rng.integers(0, 6)):
        x, y = rng.uniform(-L / 2 + 0.12, L / 2 - 0.12), rng.uniform(-Wd / 2 + 0.12, Wd / 2 - 0.12)
        kind = rng.integers(0, 5)
        if kind == 0:  # book or box
            size = (rng.uniform(0.12, 0.3), rng.uniform(0.1, 0.22), rng.uniform(0.02, 0.12))
            f.box(size, (x, y, top + size[2] / 2), yaw=rng.uniform(0, np.pi))
        elif kind == 1:  # cup, bottle
            h = rng.uniform(0.08, 0.3)
            f.cylinder(rng.uniform(0.03, 0.05), h, (x, y, top + h / 2))
        elif kind == 2:  # bowl, ring
            tube = rng.uniform(0.015, 0.03)
            f.torus(rng.uniform(0.05, 0.1), tube, (x, y, top + tube))
        elif kind == 3:  # ball, fruit
            r = rng.uniform(0.03, 0.08)
            f.sphere(r, (x, y, top + r))
        else:  # monitor on a stand
            w, h = rng.uniform(0.4, 0.6), rng.uniform(0.25, 0.35)
            yaw = rng.uniform(0, np.pi)
            f.box((0.2, 0.15, 0.02), (x, y, top + 0.01), yaw=yaw)
            f.cylinder(0.02, 0.1, (x, y, top + 0.07))
            f.box((w, 0.03, h), (x, y, top + 0.12 + h / 2), yaw=yaw)


def _table(f: LocalFrame, L: float, Wd: float, rng: np.random.Generator) -> None:
    top = rng.uniform(0.7, 0.78)
    f.box((L, Wd, 0.04), (0, 0, top - 0.02))
    for sx in (-1, 1):
        for sy in (-1, 1):
            f.cylinder(0.025, top - 0.04, (sx * (L / 2 - 0.07), sy * (Wd / 2 - 0.07), (top - 0.04) / 2))
    _table_clutter(f, L, Wd, top, rng)


def _chair(f: LocalFrame) -> None:
    """Faces local +y; footprint radius 0.33."""
    f.box((0.45, 0.45, 0.05), (0, 0, 0.45))
    for sx in (-1, 1):
        for sy in (-1, 1):
            f.cylinder(0.015, 0.43, (sx * 0.2, sy * 0.2, 0.215))
    f.box((0.45, 0.04, 0.45), (0, -0.205, 0.7))


def _bookshelf(f: LocalFrame, w: float, d: float, h: float, rng: np.random.Generator) -> None:
    t = 0.02
    f.box((w, 0.01, h), (0, 0.005, h / 2))
    for sx in (-1, 1):
        f.box((t, d, h), (sx * (w / 2 - t / 2), d / 2, h / 2))
    levels = np.linspace(0.0, h - t, rng.integers(3, 6) + 1)
    for z in levels:
        f.box((w - 2 * t, d, t), (0, d / 2, z + t / 2))
    for z0, z1 in zip(levels[:-1], levels[1:]):
        x = -w / 2 + t
        while x < w / 2 - t - 0.06:
            bw = rng.uniform(0.02, 0.06)
            if rng.random() < 0.7:  # a book; otherwise a gap
                bh = min(rng.uniform(0.15, 0.3), z1 - z0 - t - 0.01)
                bd = rng.uniform(0.6, 0.95) * d
                f.box((bw, bd, bh), (x + bw / 2, 0.01 + bd / 2, z0 + t + bh / 2))
            x += bw + 0.002


def _cabinet(f: LocalFrame, w: float, d: float, h: float, rng: np.random.Generator) -> None:
    f.box((w, d, h), (0, d / 2, h / 2))
    for _ in range(rng.integers(1, 5)):  # handles on the front
        f.box((0.1, 0.02, 0.02), (rng.uniform(-w / 2 + 0.1, w / 2 - 0.1), d + 0.02, rng.uniform(0.1, h - 0.05)))


def _sofa(f: LocalFrame, L: float) -> None:
    f.box((L, 0.85, 0.42), (0, 0.435, 0.21))
    f.box((L, 0.2, 0.45), (0, 0.11, 0.645))
    for sx in (-1, 1):
        f.box((0.2, 0.85, 0.22), (sx * (L / 2 - 0.1), 0.435, 0.53))


def _floor_item(f: LocalFrame, rng: np.random.Generator) -> float:
    """A small free-standing object at the frame origin; returns its footprint radius."""
    kind = rng.integers(0, 5)
    if kind == 0:  # bin
        r, h = rng.uniform(0.12, 0.2), rng.uniform(0.3, 0.5)
        f.cylinder(r, h, (0, 0, h / 2))
        return r
    if kind == 1:  # potted plant
        r, h, crown = rng.uniform(0.12, 0.2), rng.uniform(0.2, 0.35), rng.uniform(0.25, 0.4)
        f.cylinder(r, h, (0, 0, h / 2))
        f.sphere(crown, (0, 0, h + crown * 0.8))
        return crown
    if kind == 2:  # floor lamp
        h = rng.uniform(1.2, 1.6)
        f.cylinder(0.15, 0.03, (0, 0, 0.015))
        f.cylinder(0.015, h, (0, 0, h / 2))
        f.cone(0.2, 0.25, (0, 0, h - 0.05))  # the shade
        return 0.2
    if kind == 3:  # stack of boxes, each smaller than the one below
        z, size = 0.0, rng.uniform(0.3, 0.6)
        radius = size / np.sqrt(2)
        for _ in range(rng.integers(1, 4)):
            dims = (size * rng.uniform(0.7, 1.0), size * rng.uniform(0.7, 1.0), size * rng.uniform(0.4, 0.8))
            f.box(dims, (0, 0, z + dims[2] / 2), yaw=rng.uniform(0, np.pi / 2))
            z += dims[2]
            size *= 0.8
        return radius
    r = rng.uniform(0.1, 0.2)  # ball
    f.sphere(r, (0, 0, r), resolution=16)
    return r


def _try_place(room_free, radius: float, W: float, D: float, rng, tries: int = 30):
    for _ in range(tries):
        xy = (rng.uniform(radius + 0.05, W - radius - 0.05), rng.uniform(radius + 0.05, D - radius - 0.05))
        if room_free(xy, radius):
            return xy
    return None


def make_room(rng: np.random.Generator) -> Room:
    """A closed rectangular room (3.5-7 x 3-6 x 2.4-3 m) with wall details, furniture and clutter."""
    W, D, H = rng.uniform(3.5, 7.0), rng.uniform(3.0, 6.0), rng.uniform(2.4, 3.0)
    b = MeshBuilder()
    room = Room(scene=None, size=np.array([W, D, H]))
    walls = _Walls(W, D)
    _shell(b, W, D, H)
    _wall_details(b, walls, rng)
    for _ in range(rng.integers(1, 3)):  # ceiling lights
        b.add_cylinder(rng.uniform(0.15, 0.3), 0.08, (rng.uniform(1, W - 1), rng.uniform(1, D - 1), H - 0.04))

    def free(xy, radius):
        return all(np.hypot(xy[0] - ox, xy[1] - oy) > r + radius for ox, oy, r in room.obstacles)

    # Against the walls: bookshelves, cabinets, sofas.
    for _ in range(rng.integers(2, 5)):
        kind = rng.integers(0, 3)
        w = rng.uniform(1.6, 2.2) if kind == 2 else rng.uniform(0.6, 1.6)
        d = 0.95 if kind == 2 else rng.uniform(0.3, 0.6)
        k = int(rng.integers(0, 4))
        if walls.length[k] < w + 0.2:
            continue
        s = rng.uniform(w / 2 + 0.05, walls.length[k] - w / 2 - 0.05)
        centre = walls.start[k] + walls.along[k] * s + walls.inward[k] * (d / 2)
        radius = 0.5 * np.hypot(w, d)
        if not free(centre, radius * 0.9):
            continue
        f = walls.frame(b, k, s, 0.005)
        if kind == 0:
            _bookshelf(f, w, d, rng.uniform(1.0, 2.1), rng)
        elif kind == 1:
            _cabinet(f, w, d, rng.uniform(0.6, 1.2), rng)
        else:
            _sofa(f, w)
        room.obstacles.append((centre[0], centre[1], radius))

    # Free-standing tables with chairs around them.
    for _ in range(rng.integers(1, 3)):
        L, Wd = rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0)
        radius = 0.5 * np.hypot(L, Wd)
        xy = _try_place(free, radius, W, D, rng)
        if xy is None:
            continue
        yaw = rng.uniform(0, np.pi)
        _table(b.frame((xy[0], xy[1], 0.0), euler_zyx(yaw)), L, Wd, rng)
        room.obstacles.append((xy[0], xy[1], radius))
        for _ in range(rng.integers(0, 4)):
            side = rng.integers(0, 4)
            local = [(0, -(Wd / 2 + 0.25)), (0, Wd / 2 + 0.25), (-(L / 2 + 0.25), 0), (L / 2 + 0.25, 0)][side]
            local = (local[0] + rng.uniform(-0.2, 0.2) * (side < 2), local[1])
            c = np.array(xy) + euler_zyx(yaw)[:2, :2] @ np.asarray(local, dtype=float)
            if not (0.35 < c[0] < W - 0.35 and 0.35 < c[1] < D - 0.35) or not free(c, 0.3):
                continue
            facing = np.arctan2(xy[1] - c[1], xy[0] - c[0]) - np.pi / 2 + rng.normal(0, 0.2)
            _chair(b.frame((c[0], c[1], 0.0), euler_zyx(facing)))
            room.obstacles.append((c[0], c[1], 0.33))

    # Floor clutter.
    for _ in range(rng.integers(2, 7)):
        xy = _try_place(free, 0.4, W, D, rng)
        if xy is None:
            continue
        r = _floor_item(b.frame((xy[0], xy[1], 0.0), euler_zyx(rng.uniform(0, 2 * np.pi))), rng)
        room.obstacles.append((xy[0], xy[1], r))

    room.scene = b.scene()
    room.num_parts = b.num_parts
    return room
