"""Fake registration methods for the evaluation runner tests (importable by worker processes).

The fake pairs keep source and target point k in correspondence (target = T source, same
order), so index-aligned Kabsch recovers the ground truth exactly.

* ``make_kabsch``: the ground truth; putative correspondences are point k -> point k for the
  first half and point k -> point k + 1 for the rest, so the inlier ratio is known.
* ``make_identity``: the identity, trusted (converged, score 1: a method that verifies its
  own poses, wrongly), with no correspondences reported.
* ``make_bare``: a bare identity matrix (no score: gcnet's builder verifies it, and finds
  nothing to verify it with).
* ``make_recording``: the identity, after appending the options it was built with to
  ``BUILT_WITH`` (what each door passes a user's method).
* ``make_flaky``: raises for a 150-point source, reports no convergence for a 160-point
  source, else as ``make_kabsch``.

``CALLS`` counts the calls in this process (to check that a resumed run skips done pairs).
"""

from __future__ import annotations

import numpy as np

from gcnet.result import RegistrationResult
from oracles import kabsch

CALLS: list[int] = []
RAISE_AT, GIVE_UP_AT = 150, 160


def half_right_correspondences(n: int) -> np.ndarray:
    """(n, 2): k -> k for k < n // 2, k -> (k + 1) % n after."""
    k = np.arange(n)
    return np.stack([k, np.where(k < n // 2, k, (k + 1) % n)], axis=1)


def _kabsch_result(source, target) -> RegistrationResult:
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    corr = half_right_correspondences(len(source))
    return RegistrationResult(kabsch(source, target)[0], fitness=1.0, inlier_rmse=0.0, correspondences=corr,
                              inlier_mask=corr[:, 0] == corr[:, 1], num_iterations=1, converged=True,
                              timings={"kabsch": 0.0},
                              info={"src_corr_points": source[corr[:, 0]], "tgt_corr_points": target[corr[:, 1]],
                                    "note": "fake"})


def make_kabsch(**options):
    def run(source, target):
        CALLS.append(len(source))
        return _kabsch_result(source, target)

    return run


def make_identity(**options):
    def run(source, target):
        CALLS.append(len(source))
        return RegistrationResult(np.eye(4), converged=True, score=1.0)

    return run


def make_bare(**options):
    def run(source, target):
        CALLS.append(len(source))
        return np.eye(4)

    return run


BUILT_WITH: list[dict] = []


def make_recording(**options):
    BUILT_WITH.append(dict(options))
    return lambda source, target: np.eye(4)


def make_flaky(**options):
    def run(source, target):
        CALLS.append(len(source))
        if len(source) == RAISE_AT:
            raise RuntimeError("boom")
        if len(source) == GIVE_UP_AT:
            return RegistrationResult(np.eye(4), converged=False, info={"reason": "fake: gave up"})
        return _kabsch_result(source, target)

    return run


INTERRUPT_AT = 140  # make_interrupting: Ctrl-C arrives while the 140-point pair runs


def make_interrupting(**options):
    def run(source, target):
        CALLS.append(len(source))
        if len(source) == INTERRUPT_AT:
            raise KeyboardInterrupt
        return _kabsch_result(source, target)

    return run
