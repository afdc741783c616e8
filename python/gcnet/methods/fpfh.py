"""The training-free methods "fpfh" and "fpfh-gc": voxelise, normals, FPFH at one or several
radii, then the shared back end (:func:`gcnet.registration.register_descriptors`): mutual
matching or consistent voting, RANSAC, optional point-to-plane ICP, evaluation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import geometry
from .._timing import StageTimer
from ..features import fpfh
from ..registration import register_descriptors
from ..result import RegistrationResult

# Fewer voxels than this and FPFH has too little surface to describe.
MIN_POINTS = 10


@dataclass
class FPFHConfig:
    """How the classical pipeline runs; radii and thresholds are in voxels."""

    radii: tuple[float, ...] = (15.0, 10.0, 5.0)  # one FPFH level per radius, coarsest first
    max_neighbors: int | None = None  # per radius; None keeps all (levels stay distinct)
    voting: bool = True  # consistent voting across levels, else mutual matching on the last
    voting_distance: float = 2.0
    normal_radius: float = 2.0
    normal_neighbors: int = 30
    inlier_threshold: float = 1.5
    num_samples: int = 5000
    max_iterations: int = 1_000_000
    confidence: float = 0.999
    refine: bool = False
    settle: bool = True  # without refine, the pose the verification's settling ICP moves it to
    alternative_hypotheses: int = 2  # runner-up poses verified against RANSAC's best (0: none)
    seed: int = 0
    num_threads: int | None = None


def auto_voxel_size(source: np.ndarray, target: np.ndarray, wanted_points: int = 6000) -> float:
    """A voxel that leaves about ``wanted_points`` points in the larger cloud.

    Scans are surfaces, so the voxel count falls roughly as 1 / voxel^2: a few Newton-like
    steps from a guess based on the bounding box settle it.
    """
    cloud = source if len(source) >= len(target) else target
    extent = np.ptp(cloud, axis=0)
    diagonal = float(np.linalg.norm(extent))
    if not diagonal > 0:
        raise ValueError("the clouds have no extent: all points coincide")
    voxel = diagonal / np.sqrt(wanted_points)
    for _ in range(6):
        count = len(geometry.grid_subsample(cloud, voxel).points)
        if abs(count - wanted_points) < 0.1 * wanted_points or count >= len(cloud) * 0.95:
            break
        voxel *= np.sqrt(count / wanted_points)
    return float(voxel)


def _shape_rank(points: np.ndarray) -> int:
    """1 for collinear, 2 for planar, 3 for a cloud with volume (relative to its size)."""
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred[:: max(1, len(centred) // 20000)], compute_uv=False)
    return int(np.sum(sv > 1e-3 * sv[0])) if sv[0] > 0 else 0


def _failed(reason: str, timings: dict, info: dict) -> RegistrationResult:
    info = dict(info, reason=reason)
    return RegistrationResult(np.eye(4), converged=False, timings=timings, info=info)


def _describe(points, normals, keypoints, config, voxel):
    radii = [r * voxel for r in config.radii]
    return fpfh(points, normals, radii, keypoints, config.max_neighbors, num_threads=config.num_threads)


def register_fpfh(source, target, voxel_size: float, config: FPFHConfig) -> RegistrationResult:
    """Register two (N, 3) float arrays; returns T_target_source in the caller's frames."""
    timer = StageTimer()
    timings = timer.timings
    lap = timer.lap
    info = {"voxel_size": voxel_size, "method": "fpfh-gc" if config.voting else "fpfh"}

    threads = config.num_threads
    src = geometry.grid_subsample(source, voxel_size, num_threads=threads).points.astype(np.float64)
    tgt = geometry.grid_subsample(target, voxel_size, num_threads=threads).points.astype(np.float64)
    info.update(source_points=len(src), target_points=len(tgt))
    lap("voxelize")
    if min(len(src), len(tgt)) < MIN_POINTS:
        return _failed(f"fewer than {MIN_POINTS} voxels at voxel_size={voxel_size:g}", timings, info)
    if min(_shape_rank(src), _shape_rank(tgt)) < 3:
        return _failed("degenerate geometry: a cloud is collinear or planar, so the pose is ambiguous", timings, info)

    # Normals face each cloud's centroid: a rule that rotates with the cloud, so descriptors of
    # the same surface agree between the two scans.
    kw = dict(k=config.normal_neighbors, radius=config.normal_radius * voxel_size, num_threads=threads)
    src_normals = geometry.estimate_normals(src, orient_towards=src.mean(axis=0), **kw)
    tgt_normals = geometry.estimate_normals(tgt, orient_towards=tgt.mean(axis=0), **kw)
    lap("normals")

    rng = np.random.default_rng(config.seed)
    src_keys = np.sort(rng.choice(len(src), min(config.num_samples, len(src)), replace=False))
    tgt_keys = np.sort(rng.choice(len(tgt), min(config.num_samples, len(tgt)), replace=False))
    src_levels = _describe(src, src_normals, src_keys, config, voxel_size)
    tgt_levels = _describe(tgt, tgt_normals, tgt_keys, config, voxel_size)
    lap("fpfh")

    result = register_descriptors(
        src, tgt, src_levels, tgt_levels, inlier_threshold=config.inlier_threshold * voxel_size,
        source_keys=src_keys, target_keys=tgt_keys,
        voting_distance=config.voting_distance * voxel_size if config.voting else None, mutual=True,
        max_iterations=config.max_iterations, confidence=config.confidence, seed=config.seed,
        refine=config.refine, settle=config.settle, target_normals=tgt_normals, alternative_hypotheses=config.alternative_hypotheses,
        num_threads=threads, timer=timer)
    result.info.update(info)
    return result


def _factory(voting: bool, radii: tuple[float, ...], max_neighbors):
    def make(voxel_size="auto", **options):
        config = FPFHConfig(voting=voting, radii=radii, max_neighbors=max_neighbors)
        for key, value in options.items():
            if not hasattr(config, key):
                raise TypeError(f"unknown option {key!r} for the FPFH methods")
            setattr(config, key, value)

        def run(source, target) -> RegistrationResult:
            voxel = auto_voxel_size(source, target) if voxel_size == "auto" else voxel_size
            return register_fpfh(source, target, voxel, config)

        return run

    return make


# "fpfh": the Open3D-style baseline (one level at 5 voxels, 100 neighbours, mutual matching).
make_fpfh = _factory(voting=False, radii=(5.0,), max_neighbors=100)
# "fpfh-gc": FPFH at 15, 10 and 5 voxels with consistent voting (the paper's FPFH + GC).
make_fpfh_gc = _factory(voting=True, radii=(15.0, 10.0, 5.0), max_neighbors=None)
