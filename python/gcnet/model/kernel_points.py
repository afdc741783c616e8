"""Rigid KPConv kernel points: one deterministic disposition in the unit ball.

KPConv places its kernel points by minimising a repulsion energy between them plus an
attraction to the centre, with the first point fixed at the centre. The disposition depends
only on the number of points, so it is computed once (a few hundred gradient steps in numpy,
seeded) and shared by every layer; each layer scales it to its own radius. Sharing one
disposition lets all KPConv layers at one pyramid level share their influence weights
(see ``kpconv.KernelInfluence``), which is what makes CPU inference cheap.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["kernel_points", "KERNEL_RATIO"]

# KPConv's releases keep the kernel points inside 0.66 of the convolution radius, so the
# influence zones of the outer points stay inside the neighbourhood that was searched.
KERNEL_RATIO = 0.66


@lru_cache(maxsize=None)
def _unit_disposition(num_points: int, seed: int = 42, steps: int = 500) -> np.ndarray:
    if num_points < 1:
        raise ValueError(f"num_points must be >= 1, got {num_points}")
    rng = np.random.default_rng(seed)
    free = rng.normal(size=(num_points - 1, 3))
    free *= (rng.uniform(size=(num_points - 1, 1)) ** (1 / 3)) / np.linalg.norm(free, axis=1, keepdims=True)
    step = 0.01
    for _ in range(steps):
        pts = np.vstack([np.zeros((1, 3)), free])
        diff = free[:, None, :] - pts[None, :, :]  # (F, P, 3)
        dist2 = np.maximum((diff**2).sum(-1), 1e-8)
        mask = np.ones_like(dist2)
        mask[np.arange(len(free)), np.arange(len(free)) + 1] = 0.0  # no self-repulsion
        # Repulsion 1/d between points (incl. the fixed centre) plus a quadratic pull inward.
        grad = -(mask[..., None] * diff / dist2[..., None] ** 1.5).sum(1) + 2.0 * free * (num_points / 3.0)
        norms = np.linalg.norm(grad, axis=1, keepdims=True)
        free = free - step * grad / np.maximum(norms, 1e-12)
        radii = np.linalg.norm(free, axis=1, keepdims=True)
        free = np.where(radii > 1.0, free / radii, free)  # stay in the unit ball
        step *= 0.995
    pts = np.vstack([np.zeros((1, 3)), free])
    pts /= max(np.linalg.norm(pts, axis=1).max(), 1e-12)  # outermost point on the unit sphere
    pts.setflags(write=False)
    return pts


def kernel_points(num_points: int, radius: float) -> np.ndarray:
    """(num_points, 3) float32 kernel points, the first at the origin, all within
    ``KERNEL_RATIO * radius``; the same disposition for every call."""
    return (_unit_disposition(int(num_points)) * (KERNEL_RATIO * float(radius))).astype(np.float32)
