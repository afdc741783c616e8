"""Synthetic stand-ins for ../shared/data, made where the tests run (issue 17).

The oracle tests that use the shared data only as *a* realistic input (FPFH against Open3D, the
pyramid against the public kernels, end-to-end accuracy against a known pose, the readers against
the values in a file) also run on what this module makes, so that a plain clone runs them too:

* scans: a 3DMatch-like pair of fused RGB-D fragments from the package's procedural generator
  (:func:`gcnet.data.synthetic.indoor_pair`, fixed seed, both fragments in their cameras' frames
  as 3DMatch stores them) and a KITTI-like LiDAR pair (:func:`gcnet.data.synthetic.lidar_pair`).
  Their poses are exact by construction (the generator casts rays from known camera poses);
  :func:`moved_frame` turns a source's frame about its sensor by a rotation drawn here with numpy.
* files in the published layouts, written here with plain numpy / text formatting and never
  with gcnet's writers: the pair folders of shared/data/README.md (:func:`write_pair_folder`),
  the 3DMatch benchmark ground truth gt.log / gt.info / gt_overlap.log (:func:`write_benchmark_gt`)
  and a correspondence set in the layout of the 3DLoMatch MAC demo (:func:`write_correspondences`).
  Each returns what it wrote, so that a test checks a reader against those values.

Everything is deterministic (fixed seeds), and the costly pieces are cached per process.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

# The suite's float64 references: a scipy-drawn rigid pose (scipy_rigid takes a seed or a
# Generator) and T applied to points.
from registration_oracles import apply
from registration_oracles import scipy_rigid as rigid

# The synthetic 3DMatch-like pair: seed and overlap range (at 3.75 cm, 3DMatch's radius) chosen
# so that the default registration succeeds on it and on its neighbouring seeds (see
# tests/test_register.py); 40 % - 80 % is the 3DMatch side of the benchmark, like the real pair
# redkitchen 6 -> 0 (52 % at 10 cm).
INDOOR_SEED = 1
INDOOR_OVERLAP = (0.4, 0.8)
LIDAR_SEED = 0


def scipy_overlap(source, target, T, radius: float) -> float:
    """The fraction of source points with a target point within ``radius`` under ``T`` (cKDTree)."""
    distances, _ = cKDTree(np.asarray(target, dtype=np.float64)).query(apply(T, source))
    return float(np.mean(distances <= radius))


# ------------------------------------------------------------------------------------ scans


@functools.lru_cache(maxsize=None)
def indoor_fragments(seed: int = INDOOR_SEED, overlap: tuple = INDOOR_OVERLAP):
    """``(source, target, T_target_source, meta)`` of a synthetic 3DMatch-like pair.

    float32 fragments grid-subsampled at 2.5 cm, each in its first camera's frame (as 3DMatch's
    fragments are), 25,000 - 40,000 points each. Arrays are read-only: they are shared.
    """
    from gcnet.data.synthetic import indoor_pair

    return _frozen(indoor_pair(seed, overlap, camera_frames=True))


@functools.lru_cache(maxsize=None)
def lidar_scans(seed: int = LIDAR_SEED):
    """``(source, target, T_target_source, meta)`` of a synthetic KITTI-like LiDAR pair
    (0.3 m voxels, ~13,000 points each)."""
    from gcnet.data.synthetic import lidar_pair

    return _frozen(lidar_pair(seed))


# The random motion of the registration tests' indoor source (see indoor_pair_moved).
MOTION_SEED = 5


def indoor_pair_moved(seed: int = INDOOR_SEED):
    """:func:`indoor_fragments` with the source in a random frame (:func:`moved_frame`), as a
    registration test wants it: 3DMatch's own pairs are "ordinary rotated scans" too."""
    return moved_frame(indoor_fragments(seed), MOTION_SEED)


def scaled(pair, factor: float):
    """The pair with every length multiplied by ``factor`` (clouds and the pose's translation):
    registering it with every length parameter scaled alike is the same problem."""
    source, target, T, meta = pair
    T = T.copy()
    T[:3, 3] *= factor
    return (np.asarray(source) * np.float32(factor)).astype(np.float32), \
        (np.asarray(target) * np.float32(factor)).astype(np.float32), T, meta


def moved_frame(pair, seed: int):
    """The pair with its source's frame turned by a random rotation M about its sensor (seeded):
    the source becomes ``M s`` and the pose ``T M^-1``, so registration cannot lean on the camera
    frames' upright axes. The sensor stays at the origin, as in every scan a sensor writes (and
    as the FPFH methods' normal orientation assumes)."""
    source, target, T, meta = pair
    M = rigid(np.random.default_rng(seed), 1.0)
    M[:3, 3] = 0.0
    return apply(M, source).astype(np.float32), target, T @ np.linalg.inv(M), meta


def _frozen(sample):
    source, target, T, meta = sample
    for a in (source, target, T):
        a.setflags(write=False)
    return source, target, T, meta


# ------------------------------------------------------------------------------ pair folders


@dataclass
class PairFolderTruth:
    """What :func:`write_pair_folder` wrote: per pair name, the arrays and the meta.json dict."""

    root: Path
    pairs: dict = field(default_factory=dict)  # name -> (source, target, T, meta)
    indoor: str = "synthetic-indoor"  # the 3DMatch-like pair's name


def write_pair_folder(root: Path) -> PairFolderTruth:
    """shared/data/README.md's layout, written with numpy: ``<name>/source.npy, target.npy``
    (float32, metres), ``T_target_source.txt`` (4x4, ``p_target = R p_source + t``) and
    ``meta.json`` (kind, counts, ``overlap_after_gt`` / ``overlap_at_identity`` at ``overlap_at``,
    measured here with scipy's cKDTree and rounded to 4 decimals as in the shared files)."""
    from gcnet.data.synthetic import object_pair

    truth = PairFolderTruth(Path(root))
    object_source, object_target, object_T, _ = object_pair(2)
    # The 3DMatch-like pair of room fragments, an MVP-RG-like object, and a tiny pair 500 m from
    # the origin (float32 steps there are 0.03 mm) whose overlap is 250 / 300 by construction.
    rng = np.random.default_rng(17)
    small = rng.uniform(-1, 1, (300, 3))
    small_T = rigid(rng, 5.0)
    small_T[:3, 3] += [500.0, -200.0, 30.0]
    pairs = {
        truth.indoor: (*indoor_fragments()[:3], "indoor-rgbd", 0.0375),
        "synthetic-object": (object_source, object_target, object_T, "object", 0.04),
        "synthetic-tiny": (small.astype(np.float32), apply(small_T, small[50:]).astype(np.float32), small_T,
                           "random", 0.01),
    }
    for name, (source, target, T, kind, radius) in pairs.items():
        folder = truth.root / name
        folder.mkdir(parents=True)
        np.save(folder / "source.npy", np.asarray(source, dtype=np.float32))
        np.save(folder / "target.npy", np.asarray(target, dtype=np.float32))
        np.savetxt(folder / "T_target_source.txt", T, fmt="%.10f")
        meta = {"kind": kind, "benchmark": "none", "origin": f"tests/synthetic_sources.py ({name})",
                "source_points": len(source), "target_points": len(target), "overlap_at": radius,
                "overlap_after_gt": round(scipy_overlap(source, target, T, radius), 4),
                "overlap_at_identity": round(scipy_overlap(source, target, np.eye(4), radius), 4)}
        (folder / "meta.json").write_text(json.dumps(meta, indent=1))
        truth.pairs[name] = (np.asarray(source, np.float32), np.asarray(target, np.float32),
                             np.loadtxt(folder / "T_target_source.txt"), meta)
    return truth


# -------------------------------------------------------------------- 3DMatch benchmark files


@dataclass
class SceneTruth:
    n: int  # fragments in the scene
    log: list  # [(i, j, T)] in file order, p_i = T p_j
    info: dict  # (i, j) -> the 6x6 information matrix
    overlap: dict  # (i, j) -> overlap, every i < j
    points: dict  # (i, j) -> the points (fragment j's frame) whose Sigma gt.info holds


SUITE_OVERLAP = {"3DMatch": (0.3, 1.0), "3DLoMatch": (0.1, 0.3)}


def information_matrix(points: np.ndarray) -> np.ndarray:
    """3DMatch's Sigma = sum_p J^T J, J = [I, -2 [p]_x] (xi = (t, q_xyz)), in closed form:
    [[N I, -2 [S]_x], [2 [S]_x, 4 sum (|p|^2 I - p p^T)]] with S = sum p."""
    p = np.asarray(points, dtype=np.float64)
    s = p.sum(axis=0)
    cross = np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]])
    sigma = np.zeros((6, 6))
    sigma[:3, :3] = len(p) * np.eye(3)
    sigma[:3, 3:] = -2 * cross
    sigma[3:, :3] = 2 * cross
    sigma[3:, 3:] = 4 * (np.sum(p * p) * np.eye(3) - p.T @ p)
    return sigma + 0.0  # no -0.0: the files print 0.00000000e+00


def _row(values) -> str:
    # The published files' layout (the authors' MATLAB fprintf): "%15.8e\t" between values, a
    # space before each value after the first, a tab at the end of the line.
    return "\t ".join(f"{v:15.8e}" for v in values) + "\t\n"


def write_benchmark_gt(root: Path, seed: int = 0) -> dict:
    """``root/{3DMatch,3DLoMatch}/<scene>/{gt.log, gt.info, gt_overlap.log}`` in the published
    text layout, from random fragment poses; returns ``{suite: {scene: SceneTruth}}``.

    Two scenes of 7 and 6 fragments. Every pair i < j gets an overlap (gt_overlap.log lists them
    all, "i,j,0.xxxx"); gt.log and gt.info list the pairs of the suite's overlap range (3DMatch
    above 30 %, 3DLoMatch 10 - 30 %), each with ``T = P_i^-1 P_j`` and the Sigma of 200 - 600
    points in front of fragment j's camera (z > 0), like the real files' depth points.
    """
    rng = np.random.default_rng(seed)
    scenes = {"synthetic-scene-a": 7, "synthetic-scene-b": 6}
    truth = {suite: {} for suite in SUITE_OVERLAP}
    for scene, n in scenes.items():
        poses = [rigid(rng, 3.0) for _ in range(n)]
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        # a third of the pairs low overlap, the rest high; consecutive fragments overlap most
        overlap = {}
        for i, j in pairs:
            low = j - i > 1 and rng.random() < 0.4
            overlap[(i, j)] = round(float(rng.uniform(0.1, 0.3) if low else rng.uniform(0.31, 0.95)), 4)
        for suite, (lo, hi) in SUITE_OVERLAP.items():
            folder = Path(root) / suite / scene
            folder.mkdir(parents=True)
            chosen = [(i, j) for i, j in pairs if lo <= overlap[(i, j)] <= hi]
            log, info, points = [], {}, {}
            log_text, info_text = [], []
            for i, j in chosen:
                T = np.linalg.inv(poses[i]) @ poses[j]
                m = int(rng.integers(200, 600))
                p = np.c_[rng.uniform(-1.5, 1.5, (m, 2)), rng.uniform(0.4, 3.5, m)]
                sigma = information_matrix(p)
                log.append((i, j, T))
                info[(i, j)], points[(i, j)] = sigma, p
                log_text.append(f"{i}\t {j}\t {n}\t\n" + "".join(_row(r) for r in T))
                info_text.append(f"{i}\t {j}\t {n}\t\n" + "".join(_row(r) for r in sigma))
            (folder / "gt.log").write_text("".join(log_text))
            (folder / "gt.info").write_text("".join(info_text))
            (folder / "gt_overlap.log").write_text("".join(f"{i},{j},{overlap[(i, j)]:.4f}\n" for i, j in pairs))
            truth[suite][scene] = SceneTruth(n, log, info, dict(overlap), points)
    return truth


# ------------------------------------------------------------------------- correspondences


@dataclass
class CorrespondenceTruth:
    source: np.ndarray  # (K, 3) the source end of each correspondence
    target: np.ndarray  # (K, 3)
    labels: np.ndarray  # (K,) bool, inlier by construction
    T: np.ndarray  # the ground truth, p_target = R p_source + t


def write_correspondences(folder: Path, count: int = 6000, inliers: int = 90, seed: int = 0) -> CorrespondenceTruth:
    """The layout of shared/data/correspondences/3dlomatch-mac-demo, written with numpy:
    ``corr.txt`` (x y z of the source point then of the target point, one correspondence a line,
    10 decimals), ``label.txt`` (1 inlier / 0 outlier) and ``GTmat.txt`` (the 4x4 pose).

    The points are voxels of the synthetic indoor source fragment, so the geometry is a room's.
    Inliers (1.5 %, a 3DLoMatch-like ratio) pair a source voxel with its exact image plus < 2 cm
    of noise; outliers pair it with the image of another voxel of the fragment at least 20 cm
    away (a wrong match on the same surfaces, as a descriptor's mismatch is).
    """
    rng = np.random.default_rng(seed)
    cloud = indoor_fragments()[0].astype(np.float64)
    src = cloud[rng.choice(len(cloud), count, replace=False)]
    T = rigid(rng, 2.0)
    image = apply(T, src)
    labels = np.zeros(count, dtype=bool)
    labels[rng.choice(count, inliers, replace=False)] = True
    noise = rng.normal(size=(count, 3))
    noise *= rng.uniform(0.0, 0.02, (count, 1)) / np.linalg.norm(noise, axis=1, keepdims=True)
    tgt = image + noise
    wrong = apply(T, cloud)
    redraw = ~labels
    while redraw.any():
        tgt[redraw] = wrong[rng.integers(len(wrong), size=int(redraw.sum()))]
        redraw &= np.linalg.norm(tgt - image, axis=1) < 0.2
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    np.savetxt(folder / "corr.txt", np.c_[src, tgt], fmt="%.10f")
    np.savetxt(folder / "label.txt", labels.astype(int), fmt="%d")
    np.savetxt(folder / "GTmat.txt", T, fmt="%.10f")
    # what a reader can get back: the values as printed
    return CorrespondenceTruth(np.round(src, 10), np.round(tgt, 10), labels, np.round(T, 10))
