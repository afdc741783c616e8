"""Pairs that have no right pose: what a verification must reject whatever pose it is shown.

Four kinds, each something a mapping user feeds in by accident:

* ``cross-room``: the source scan of one synthetic room against the target scan of another
  (a loop-closure candidate from the wrong place); ``gcnet.data.synthetic.indoor_pair`` of two
  seeds.
* ``mirrored``: a fragment against its own mirror image (x -> -x in the sensor's frame, then
  turned at random about the sensor: a left- vs right-handed camera convention). The fragments
  are the shared real 3DMatch pairs' and synthetic indoor scans.
* ``scaled``: a fragment against a copy scaled by 1.2-3x about its sensor and turned at random
  (a unit or intrinsics mistake).
* ``random-volume``: two independent uniform random volumes (a 2 m cube, 20,000 points each): no
  structure, and at any pose every point has a neighbour within the threshold.

``negative_pairs(seed, count)`` yields ``count`` pairs, the kinds in turn, as
``(name, meta, source, target)`` (float32 (N, 3) / (M, 3), each in its own frame); pair i is
drawn from ``numpy.random.default_rng([seed, i])`` and the synthetic seeds ``pair_seed(seed, i)``,
so the figures of RESULTS.md can be made again.
"""

from __future__ import annotations

import numpy as np

NEGATIVE_KINDS = ("cross-room", "mirrored", "scaled", "random-volume")
VOLUME_POINTS = 20_000
VOLUME_SIDE = 2.0
SCALES = (1.2, 3.0)


def _fragments(rng, seed: int, index: int, real: list[np.ndarray]) -> np.ndarray:
    """A fragment in its sensor's frame: a shared real one (every other call, when there are
    any), else a synthetic indoor scan."""
    from gcnet.data import synthetic

    if real and index % 2 == 0:
        return real[(index // 2) % len(real)]
    return synthetic.indoor_pair(synthetic.pair_seed(seed, 10_000 + index))[1].astype(np.float64)


def _turn(points: np.ndarray, rng) -> np.ndarray:
    from gcnet.transforms import random_rotation

    return points @ random_rotation(rng).T  # about the origin: the sensor stays at the origin


def negative_pairs(seed: int, count: int, real_fragments: list[np.ndarray] | None = None):
    """``count`` pairs with no right pose, kinds in turn (see the module docstring)."""
    from gcnet.data import synthetic

    real = [np.asarray(f, np.float64) for f in (real_fragments or [])]
    for i in range(count):
        kind = NEGATIVE_KINDS[i % len(NEGATIVE_KINDS)]
        rng = np.random.default_rng([seed, i])
        meta = {"kind": "negative", "negative": kind}
        if kind == "cross-room":
            source = synthetic.indoor_pair(synthetic.pair_seed(seed, 20_000 + i))[0]
            target = synthetic.indoor_pair(synthetic.pair_seed(seed, 30_000 + i))[1]
        elif kind == "mirrored":
            target = _fragments(rng, seed, i, real)
            source = _turn(target * np.array([-1.0, 1.0, 1.0]), rng)
        elif kind == "scaled":
            target = _fragments(rng, seed, i, real)
            factor = float(rng.uniform(*SCALES))
            meta["scale"] = factor
            source = _turn(target * factor, rng)
        else:
            source = rng.uniform(-VOLUME_SIDE / 2, VOLUME_SIDE / 2, (VOLUME_POINTS, 3))
            target = rng.uniform(-VOLUME_SIDE / 2, VOLUME_SIDE / 2, (VOLUME_POINTS, 3))
        yield f"negative-{kind}-s{seed}-{i:05d}", meta, np.asarray(source, np.float32), np.asarray(target, np.float32)
