"""Procedural streets for the outdoor LiDAR (KITTI-like) generator.

World frame: z up, metres; the street runs along x over ``[-length/2, length/2]``, the road
spans ``|y| <= road_half_width``, sidewalks (15 cm kerb) beyond it, then buildings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..transforms import euler_zyx
from ._meshes import LocalFrame, MeshBuilder
from ._raycast import RaycastScene

_WHEEL_AXLE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # cylinder z -> y


@dataclass
class Street:
    scene: RaycastScene
    length: float
    road_half_width: float
    # |y| below which a vehicle can drive without hitting the parked cars.
    lane_half_width: float
    num_parts: int


def _car(f: LocalFrame, rng: np.random.Generator) -> None:
    """A car on the ground at the frame origin, facing local +x."""
    L, W, h = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9), rng.uniform(0.6, 0.8)
    f.box((L, W, h), (0, 0, 0.3 + h / 2))
    cabin = (L * rng.uniform(0.45, 0.6), W - 0.15, rng.uniform(0.45, 0.6))
    f.box(cabin, (-L * rng.uniform(0.0, 0.1), 0, 0.3 + h + cabin[2] / 2))
    for sx in (-1, 1):
        for sy in (-1, 1):
            f.cylinder(0.32, 0.22, (sx * (L / 2 - 0.75), sy * (W / 2 - 0.05), 0.32), tilt=_WHEEL_AXLE)


def _building_row(b: MeshBuilder, side: int, y0: float, length: float, rng: np.random.Generator) -> None:
    """Buildings along one side (side = +1 or -1) starting at |y| = y0."""
    x = -length / 2
    while x < length / 2:
        w = rng.uniform(8.0, 30.0)
        if rng.random() < 0.8:
            depth, height, setback = rng.uniform(8, 20), rng.uniform(4, 25), rng.uniform(0, 3)
            yc = side * (y0 + setback + depth / 2)
            b.add_box((w, depth, height), (x + w / 2, yc, height / 2))
            face = side * (y0 + setback)  # the facade towards the street
            for _ in range(rng.integers(0, 6)):  # balconies, awnings, porches
                bw, bd, bh = rng.uniform(1.5, 4.0), rng.uniform(0.5, 1.5), rng.uniform(0.15, 1.0)
                bz = rng.uniform(0.5, max(0.6, height - 1.0))
                b.add_box((bw, bd, bh), (x + rng.uniform(bw / 2, max(bw / 2 + 0.01, w - bw / 2)), face - side * bd / 2, bz))
            if rng.random() < 0.4:  # a smaller storey on the roof
                rw, rd, rh = w * rng.uniform(0.3, 0.7), depth * rng.uniform(0.3, 0.7), rng.uniform(2, 4)
                b.add_box((rw, rd, rh), (x + w / 2, yc, height + rh / 2))
        x += w + (rng.uniform(0, 8) if rng.random() < 0.5 else 0.0)


def _street_furniture(b: MeshBuilder, side: int, y: float, length: float, rng: np.random.Generator) -> None:
    """Poles, signs and trees along one sidewalk (at |y| = y, on the 15 cm kerb)."""
    x = -length / 2 + rng.uniform(0, 10)
    while x < length / 2:
        f = b.frame((x, side * y, 0.15))
        kind = rng.integers(0, 3)
        if kind == 0:  # street light with an arm over the road
            h = rng.uniform(5, 9)
            f.cylinder(rng.uniform(0.08, 0.15), h, (0, 0, h / 2))
            f.box((0.15, 1.5, 0.1), (0, -side * 0.75, h))
        elif kind == 1:  # sign post
            h = rng.uniform(2.0, 3.0)
            f.cylinder(0.04, h, (0, 0, h / 2))
            f.box((0.05, 0.6, 0.6), (0, 0, h + 0.3))
        else:  # tree
            h, crown = rng.uniform(2, 4), rng.uniform(1.5, 3.0)
            f.cylinder(rng.uniform(0.15, 0.25), h, (0, 0, h / 2))
            f.sphere(crown, (0, 0, h + crown * 0.8), resolution=12)
        x += rng.uniform(8, 30)


def make_street(rng: np.random.Generator, length: float = 240.0) -> Street:
    """A straight street with buildings, street furniture and parked cars on both sides."""
    b = MeshBuilder()
    road = rng.uniform(3.5, 7.0)
    walk = rng.uniform(2.0, 4.0)
    b.add_box((length + 200, 2 * (road + walk) + 200, 0.2), (0, 0, -0.1))  # ground to the horizon
    for side in (-1, 1):
        b.add_box((length, walk, 0.15), (0, side * (road + walk / 2), 0.075))
        _building_row(b, side, road + walk, length, rng)
        _street_furniture(b, side, road + rng.uniform(0.4, 0.8), length, rng)
        x = -length / 2
        while x < length / 2:  # parked cars along the kerb
            x += rng.uniform(0.5, 15.0)
            if rng.random() < 0.7:
                f = b.frame((x + 2.4, side * (road - 1.1), 0.0), euler_zyx(rng.normal(0, np.radians(2))))
                _car(f, rng)
            x += 5.0
    scene = b.scene()
    return Street(scene, length, road, max(0.0, road - 2.4), b.num_parts)
