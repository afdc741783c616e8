"""``gcnet demo``: the native kernels on a synthetic room scan, with timings and self-checks.

Until the registration pipeline lands this is the project's main job: it needs no data, shows
what each kernel does and how fast, and checks the results against what the scene implies.
"""

from __future__ import annotations

import time

import numpy as np


def synthetic_room(num_points: int = 200_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on the floor, walls and a box of a 4 x 3 x 2.5 m room, with 2 mm noise.

    Returns ``(points (N, 3) float32, true_normals (N, 3) float32)``.
    """
    rng = np.random.default_rng(seed)
    # (origin, edge u, edge v, normal) of each rectangle; the box sits on the floor.
    faces = [
        ((0, 0, 0), (4, 0, 0), (0, 3, 0), (0, 0, 1)),
        ((0, 0, 0), (4, 0, 0), (0, 0, 2.5), (0, 1, 0)),
        ((0, 0, 0), (0, 3, 0), (0, 0, 2.5), (1, 0, 0)),
        ((4, 0, 0), (0, 3, 0), (0, 0, 2.5), (-1, 0, 0)),
        ((1.5, 1.0, 0.8), (1.0, 0, 0), (0, 0.8, 0), (0, 0, 1)),
        ((1.5, 1.0, 0), (1.0, 0, 0), (0, 0, 0.8), (0, -1, 0)),
        ((1.5, 1.0, 0), (0, 0.8, 0), (0, 0, 0.8), (-1, 0, 0)),
    ]
    areas = np.array([np.linalg.norm(np.cross(u, v)) for _, u, v, _ in faces])
    counts = rng.multinomial(num_points, areas / areas.sum())
    points, normals = [], []
    for (origin, u, v, n), count in zip(faces, counts):
        st = rng.random((count, 2))
        p = np.asarray(origin) + st[:, :1] * np.asarray(u) + st[:, 1:] * np.asarray(v)
        points.append(p + rng.normal(scale=0.002, size=p.shape))
        normals.append(np.broadcast_to(np.asarray(n, dtype=float), p.shape))
    return np.concatenate(points).astype(np.float32), np.concatenate(normals).astype(np.float32)


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, 1000 * (time.perf_counter() - start)


def run_demo(num_points: int, voxel_size: float, seed: int) -> int:
    from . import geometry, get_num_threads

    points, true_normals = synthetic_room(num_points, seed)
    print(f"synthetic room: {len(points):,} points, {get_num_threads()} threads")

    sub, ms = _timed(geometry.grid_subsample, points, voxel_size, features=true_normals)
    print(f"grid_subsample  {ms:7.1f} ms  {len(points):,} -> {len(sub.points):,} points at {voxel_size} m voxels")

    normals, ms = _timed(geometry.estimate_normals, sub.points, k=30, radius=4 * voxel_size,
                         orient_towards=(2.0, 1.5, 1.25))
    reference = sub.features / np.linalg.norm(sub.features, axis=1, keepdims=True)
    agree = float(np.mean(np.abs(np.sum(normals * reference, axis=1)) > 0.95))
    print(f"estimate_normals{ms:7.1f} ms  {100 * agree:.1f} % within 18 deg of the true surface normal")

    (_, dist), ms = _timed(geometry.knn, sub.points, sub.points, 16)
    print(f"knn k=16        {ms:7.1f} ms  median distance to the 16th neighbour {np.median(dist[:, -1]) * 100:.1f} cm")

    pyramid, ms = _timed(geometry.kpconv_pyramid, sub.points, None, voxel_size, 4, 2.5, [38, 36, 35, 38])
    sizes = " -> ".join(f"{len(p):,}" for p in pyramid.points)
    print(f"kpconv_pyramid  {ms:7.1f} ms  4 levels: {sizes} points")
    ok = agree > 0.9
    print("result: OK" if ok else "result: normals disagree with the scene: something is wrong")
    return 0 if ok else 1


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="run the native kernels on a synthetic room scan (no data needed)")
    parser.add_argument("--points", type=int, default=200_000, help="points in the synthetic scan")
    parser.add_argument("--voxel-size", type=float, default=0.025, help="grid subsampling voxel in metres")
    parser.add_argument("--seed", type=int, default=0)
    parser.set_defaults(run=lambda args: run_demo(args.points, args.voxel_size, args.seed))
