"""The training-free methods "fpfh" and "fpfh-gc": voxelise, normals, FPFH at one or several
radii, then the shared back end (:func:`gcnet.registration.register_descriptors`): mutual
matching or consistent voting, RANSAC, optional point-to-plane ICP, evaluation."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields, replace

import numpy as np

from .. import geometry
from .._timing import StageTimer
from ..estimation import RANSAC_DEFAULTS
from ..features import fpfh
from ..registration import MatchingSettings, PoseSettings, register_descriptors
from ..result import RegistrationResult
from ..threads import get_num_threads

# Fewer voxels than this and FPFH has too little surface to describe.
MIN_POINTS = 10


@dataclass(frozen=True)
class FPFHConfig:
    """How the classical pipeline runs: its settings, stage by stage, as the options of methods
    "fpfh" and "fpfh-gc" (radii, distances and thresholds in voxels; RANSAC's defaults are
    :data:`gcnet.estimation.RANSAC_DEFAULTS`)."""

    radii: tuple[float, ...] = (8.0, 5.0, 3.0)  # one FPFH level per radius, coarsest first
    max_neighbors: int | None = None  # per radius; None keeps all (levels stay distinct)
    voting: bool = True  # consistent voting across levels, else mutual matching on the last
    voting_distance: float = 2.0
    normal_radius: float = 2.0
    normal_neighbors: int = 30
    viewpoint: object = "auto"  # where the normals face: see orientation_viewpoint
    source_viewpoint: object = None  # per cloud, in place of viewpoint (e.g. a PCD's VIEWPOINT)
    target_viewpoint: object = None
    inlier_threshold_voxels: float = 1.5  # RANSAC's, ICP's and the verification's inlier distance
    num_samples: int = 5000  # key points per cloud that get descriptors
    max_iterations: int = RANSAC_DEFAULTS.max_iterations
    confidence: float = RANSAC_DEFAULTS.confidence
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
    previous = None  # (voxel, count) of the last step
    for _ in range(6):
        count = len(geometry.grid_subsample(cloud, voxel).points)
        if abs(count - wanted_points) < 0.1 * wanted_points or count >= len(cloud) * 0.95:
            break
        if previous is not None and voxel < previous[0] and count < 1.05 * previous[1]:
            # A finer voxel kept no more points: the cloud has fewer distinct points than it
            # has rows (duplicates), and the voxel has reached their spacing.
            return float(previous[0])
        previous = (voxel, count)
        voxel *= np.sqrt(count / wanted_points)
    return float(voxel)


def _shape_rank(points: np.ndarray) -> int:
    """1 for collinear, 2 for planar, 3 for a cloud with volume (relative to its size)."""
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred[:: max(1, len(centred) // 20000)], compute_uv=False)
    return int(np.sum(sv > 1e-3 * sv[0])) if sv[0] > 0 else 0


# The origin of a cloud's frame is taken for its sensor when it lies within this many bounding-box
# diagonals of the box: a depth camera sits a little in front of what it sees, a LiDAR inside its
# scan; an origin much farther away (map or geodetic coordinates, a cloud shifted far off) is no
# viewpoint of it.
SENSOR_ORIGIN_REACH = 1.0

VIEWPOINTS = ("auto", "origin", "centroid")


def orientation_viewpoint(points: np.ndarray, viewpoint="auto") -> tuple[np.ndarray, str]:
    """The point the normals of ``points`` are turned to face, and the rule that chose it.

    FPFH depends on the normals' signs, so both clouds must orient the same surface alike.
    Facing the sensor does that whatever the overlap: scans come in their sensor's frame
    (3DMatch fragments in their first camera's, KITTI scans in the LiDAR's), which is also
    what Open3D's and PCL's normal estimators assume. Facing each cloud's centroid does not:
    two scans of one wall have different centroids, most of all at low overlap, so the wall's
    normals flip between them.

    Args:
        points: (N, 3) float array in its own frame.
        viewpoint: ``"auto"`` (the frame's origin when it lies within SENSOR_ORIGIN_REACH
            bounding-box diagonals of the cloud, else the centroid), ``"origin"``,
            ``"centroid"``, or a (3,) point in the cloud's frame (the sensor's position, e.g. a
            PCD file's VIEWPOINT).

    Returns:
        ``(point (3,) float64, rule)`` with rule ``"origin"``, ``"centroid"`` or ``"given"``.
    """
    if isinstance(viewpoint, str):
        if viewpoint not in VIEWPOINTS:
            raise ValueError(f"viewpoint must be one of {VIEWPOINTS} or a (3,) point, got {viewpoint!r}")
        if viewpoint == "auto":
            low, high = points.min(axis=0), points.max(axis=0)
            outside = np.linalg.norm(np.maximum(0.0, np.maximum(low, -high)))  # origin to the box
            viewpoint = "origin" if outside <= SENSOR_ORIGIN_REACH * np.linalg.norm(high - low) else "centroid"
        return (np.zeros(3) if viewpoint == "origin" else points.mean(axis=0)), viewpoint
    try:
        point = np.asarray(viewpoint, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"viewpoint must be a rule name or a (3,) point, got {viewpoint!r}") from exc
    if point.shape != (3,) or not np.isfinite(point).all():
        raise ValueError(f"viewpoint must be a finite (3,) point, got {viewpoint!r}")
    return point, "given"


def _failed(reason: str, timings: dict, info: dict) -> RegistrationResult:
    info = dict(info, reason=reason)
    return RegistrationResult(np.eye(4), converged=False, timings=timings, info=info)


def _describe(points, normals, keypoints, config, voxel, num_threads):
    radii = [r * voxel for r in config.radii]
    return fpfh(points, normals, radii, keypoints, config.max_neighbors, num_threads=num_threads)


def _describe_both(source, target, config, voxel):
    """The FPFH levels of both clouds ((points, normals, keypoints) each). With two or more
    threads the clouds are described at the same time, each on half of them: one cloud's
    kernel has serial stretches (its index, its sorts) and barriers, which the other fills, so
    this takes about two thirds of describing them one after the other on all threads. The
    descriptors are the same at any thread count, so the split changes no bit."""
    threads = config.num_threads or get_num_threads()
    if threads < 2:
        return [_describe(*cloud, config, voxel, threads) for cloud in (source, target)]
    with ThreadPoolExecutor(max_workers=2) as pool:  # the native kernel releases the GIL
        futures = [pool.submit(_describe, *cloud, config, voxel, share)
                   for cloud, share in ((source, threads - threads // 2), (target, threads // 2))]
        return [future.result() for future in futures]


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

    kw = dict(k=config.normal_neighbors, radius=config.normal_radius * voxel_size, num_threads=threads)
    (src_view, src_rule), (tgt_view, tgt_rule) = (
        orientation_viewpoint(cloud, config.viewpoint if own is None else own)
        for cloud, own in ((src, config.source_viewpoint), (tgt, config.target_viewpoint)))
    info["viewpoint"] = [src_rule, tgt_rule]
    src_normals = geometry.estimate_normals(src, orient_towards=src_view, **kw)
    tgt_normals = geometry.estimate_normals(tgt, orient_towards=tgt_view, **kw)
    lap("normals")

    rng = np.random.default_rng(config.seed)
    src_keys = np.sort(rng.choice(len(src), min(config.num_samples, len(src)), replace=False))
    tgt_keys = np.sort(rng.choice(len(tgt), min(config.num_samples, len(tgt)), replace=False))
    src_levels, tgt_levels = _describe_both((src, src_normals, src_keys), (tgt, tgt_normals, tgt_keys), config,
                                            voxel_size)
    lap("fpfh")

    result = register_descriptors(
        src, tgt, src_levels, tgt_levels, inlier_threshold=config.inlier_threshold_voxels * voxel_size,
        source_keys=src_keys, target_keys=tgt_keys,
        matching=MatchingSettings(voting_distance=config.voting_distance * voxel_size if config.voting else None),
        ransac=replace(RANSAC_DEFAULTS, max_iterations=config.max_iterations, confidence=config.confidence),
        pose=PoseSettings(alternative_hypotheses=config.alternative_hypotheses, refine=config.refine,
                          settle=config.settle),
        seed=config.seed, target_normals=tgt_normals, num_threads=threads, timer=timer)
    result.info.update(info)
    return result


def _factory(voting: bool, radii: tuple[float, ...], max_neighbors):
    def make(voxel_size="auto", **options):
        if "inlier_threshold" in options:  # its old name, which did not say it counts voxels
            import warnings

            warnings.warn("the FPFH methods' inlier_threshold is now inlier_threshold_voxels (it is in voxels)",
                          DeprecationWarning, stacklevel=2)
            options["inlier_threshold_voxels"] = options.pop("inlier_threshold")
        names = {f.name for f in fields(FPFHConfig)}
        unknown = [key for key in options if key not in names]
        if unknown:  # build_method refuses these first; this is for a direct call
            raise TypeError(f"unknown option {unknown[0]!r} for the FPFH methods; their settings: {', '.join(names)}")
        config = replace(FPFHConfig(voting=voting, radii=radii, max_neighbors=max_neighbors), **options)

        def run(source, target) -> RegistrationResult:
            voxel = auto_voxel_size(source, target) if voxel_size == "auto" else voxel_size
            return register_fpfh(source, target, voxel, config)

        return run

    # What build_method checks options against (its one refusal for every method).
    make.settings = ("voxel_size", *(f.name for f in fields(FPFHConfig)), "inlier_threshold")
    return make


# "fpfh": the Open3D-style baseline (one level at 5 voxels, 100 neighbours, mutual matching).
make_fpfh = _factory(voting=False, radii=(5.0,), max_neighbors=100)
# "fpfh-gc": FPFH at three radii with consistent voting (the paper's FPFH + GC). The paper's radii
# are 15, 10 and 5 voxels of 2.5 cm on 3DMatch (37.5 / 25 / 12.5 cm); the automatic voxel here is
# about twice as coarse (~4.5 cm on a 3DMatch fragment), and 8, 5 and 3 voxels keep the paper's
# sizes in metres (36 / 23 / 14 cm) and its ratios between levels (about 1.6: levels that close
# vote alike, so voting would select less). Measured on dev pairs (seeds 9101 / 9102, 16 each,
# normals facing the sensor): indoor 10-30 % overlap 8/16 -> 11/16 against 15 / 10 / 5 voxels,
# 30-100 % 16/16 -> 15/16, LiDAR 8/8 both, the real pairs 12/12 both; the voted inlier ratio on
# the three 3DMatch pairs is 1.73x fpfh's (2.5x at 15 / 10 / 5, 1.33x at 7 / 5 / 3.5), at a
# third of the FPFH time (a descriptor's cost grows with its radius squared, and one that sees
# 15 voxels far reaches past the overlap's edge). radii=(15, 10, 5) gives the old levels.
make_fpfh_gc = _factory(voting=True, radii=(8.0, 5.0, 3.0), max_neighbors=None)
