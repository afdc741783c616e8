"""gcnet.register: the one front door."""

from __future__ import annotations

import os

from ._inputs import as_cloud
from .methods.builder import build_method
from .result import RegistrationResult
from .verification import DEFAULT_MIN_SCORE


def register(
    source,
    target,
    *,
    method: str = "fpfh-gc",
    voxel_size: float | str | None = None,
    num_samples: int | None = None,
    max_iterations: int | None = None,
    confidence: float | None = None,
    refine: bool | None = None,
    seed: int | None = None,
    min_score: float = DEFAULT_MIN_SCORE,
    num_threads: int | None = None,
    **options,
) -> RegistrationResult:
    """Find the rigid transform that aligns ``source`` onto ``target``.

    Args:
        source, target: (N, 3) arrays of real numbers (float16/32/64 or integers, converted
            exactly to float64; metres or any unit), nested lists of numbers, Open3D point
            clouds, torch tensors or paths to point files. They may start in any relative pose.
        method: "fpfh-gc" (multi-scale FPFH + consistent voting + RANSAC, the default),
            "fpfh" (single-scale FPFH + mutual matching + RANSAC), "gcnet" (the learned
            network: needs ``weights=`` a checkpoint and the learned extra), "open3d-fpfh"
            (Open3D's FPFH + RANSAC recipe, the peer baseline: the open3d extra), or any method
            registered with :func:`gcnet.methods.register_method`
            (:func:`gcnet.methods.available_methods` lists them), or a "module:factory" path.
        voxel_size, num_samples, max_iterations, confidence, refine, seed: the settings most
            methods share; each left at None is not passed, so the method's own default holds
            (the same default ``gcnet register``, ``gcnet eval`` and ``gcnet batch`` give it).
            voxel_size: working resolution in the clouds' unit, or "auto" (the FPFH methods:
            chosen from the clouds' extent and density; "gcnet": the model's own voxel;
            reported in ``result.info["voxel_size"]``). num_samples: points per cloud that get
            descriptors (FPFH: 5000; "gcnet": its checkpoint's ``inference.num_samples``).
            max_iterations, confidence: RANSAC's draw limit and stopping confidence (gcnet's
            RANSAC: :data:`gcnet.estimation.RANSAC_DEFAULTS`; "open3d-fpfh": the tutorial's
            100,000 draws). refine: polish the RANSAC pose with point-to-plane ICP (default
            off). seed: an integer in [0, 2**63) (default 0); the same seed gives the same
            result at any thread count.
        min_score: the verification score (in [0, 1]) at and above which the result counts as
            converged (:data:`gcnet.verification.DEFAULT_MIN_SCORE` by default; lower accepts
            more poses and more wrong ones).
        num_threads: OpenMP threads (None: :func:`gcnet.set_num_threads`'s default).
        **options: method-specific settings (e.g. ``weights=`` for "gcnet"); one the method
            has no setting for is a TypeError naming it and the method's settings. The FPFH methods
            turn their normals to face each cloud's sensor: ``viewpoint="auto"`` (the default:
            the origin of each cloud's frame, where scans put their sensor, unless it lies more
            than a bounding-box diagonal off the cloud, then its centroid), ``"origin"``,
            ``"centroid"``, or one (3,) point for both; ``source_viewpoint=`` /
            ``target_viewpoint=`` give each cloud its own, and a ``.pcd`` path whose header
            names a VIEWPOINT passes its translation as that cloud's (unless ``viewpoint`` is
            given). ``info["viewpoint"]`` says which rule each cloud got.

    Returns:
        RegistrationResult: ``transformation`` is T_target_source (4x4 float64,
        ``p_target = R @ p_source + t``); ``score`` the calibrated verification score (about a
        fraction ``score`` of results with this score are right); ``converged`` is
        ``score >= min_score``, False when no trustworthy pose was found, with the reason in
        words in ``info["reason"]``.

    Every input form of the same points (float32, float64 or integer arrays, lists, Open3D
    clouds, torch tensors, .ply / .pcd / .npy / ... files) is brought to one float64 form first, so they all
    give bit-identical poses.
    """
    src = as_cloud(source, "source")
    tgt = as_cloud(target, "target")
    given = dict(voxel_size=voxel_size, num_samples=num_samples, max_iterations=max_iterations,
                 confidence=confidence, refine=refine, seed=seed, num_threads=num_threads)
    settings = {key: value for key, value in given.items() if value is not None}
    settings.update(options)
    if method in VIEWPOINT_METHODS and "viewpoint" not in options:
        settings.update(_file_viewpoints(source, target, options))
    return build_method(method, settings).register(src, tgt, min_score=min_score)


# The methods whose normals face a viewpoint (FPFHConfig.viewpoint): a cloud file that names its
# sensor's position (a PCD's VIEWPOINT) gives them that point.
VIEWPOINT_METHODS = ("fpfh", "fpfh-gc")


def _file_viewpoints(source, target, options) -> dict:
    """source_viewpoint / target_viewpoint from the files that name one, unless given."""
    from .io import read_viewpoint

    found = {}
    for value, key in ((source, "source_viewpoint"), (target, "target_viewpoint")):
        if key not in options and isinstance(value, (str, os.PathLike)):
            point = read_viewpoint(value)
            if point is not None:
                found[key] = point
    return found
