"""gcnet.register: the one front door."""

from __future__ import annotations

import time

from ._inputs import as_cloud
from ._validation import positive_float, positive_int, thread_count
from .methods import as_result, get_method
from .result import RegistrationResult


def register(
    source,
    target,
    *,
    method: str = "fpfh-gc",
    voxel_size: float | str = "auto",
    num_samples: int = 5000,
    max_iterations: int = 1_000_000,
    confidence: float = 0.999,
    refine: bool = False,
    seed: int = 0,
    num_threads: int | None = None,
    **options,
) -> RegistrationResult:
    """Find the rigid transform that aligns ``source`` onto ``target``.

    Args:
        source, target: (N, 3) float arrays (metres or any unit), Open3D point clouds, torch
            tensors or paths to point files. They may start in any relative pose.
        method: "fpfh-gc" (multi-scale FPFH + consistent voting + RANSAC, the default),
            "fpfh" (single-scale FPFH + mutual matching + RANSAC), or any method registered
            with :func:`gcnet.methods.register_method`.
        voxel_size: working resolution in the clouds' unit, or "auto" (chosen from the clouds'
            extent and density; reported in ``result.info["voxel_size"]``).
        num_samples: points per cloud that get descriptors.
        max_iterations, confidence: RANSAC's draw limit and stopping confidence.
        refine: polish the RANSAC pose with point-to-plane ICP.
        seed: the same seed gives the same result at any thread count.
        num_threads: OpenMP threads (None: :func:`gcnet.set_num_threads`'s default).
        **options: method-specific settings (e.g. ``weights=`` for "gcnet").

    Returns:
        RegistrationResult: ``transformation`` is T_target_source (4x4 float64,
        ``p_target = R @ p_source + t``); ``converged`` is False when no trustworthy pose was
        found (the reason is in ``info["reason"]``).
    """
    started = time.perf_counter()
    src = as_cloud(source, "source")
    tgt = as_cloud(target, "target")
    for cloud, name in ((src, "source"), (tgt, "target")):
        if len(cloud) < 3:
            raise ValueError(f"{name} must hold at least 3 points, got {len(cloud)}")
    if voxel_size != "auto":
        voxel_size = positive_float(voxel_size, "voxel_size")
    settings = dict(
        voxel_size=voxel_size,
        num_samples=positive_int(num_samples, "num_samples"),
        max_iterations=positive_int(max_iterations, "max_iterations"),
        confidence=float(confidence),
        refine=bool(refine),
        seed=int(seed),
        num_threads=thread_count(num_threads) or None,
        **options,
    )
    if not 0 < settings["confidence"] < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    result = as_result(get_method(method, **settings)(src, tgt))
    result.info.setdefault("total_seconds", time.perf_counter() - started)
    return result
