#!/usr/bin/env python
"""Time gcnet's geometry kernels against their peers, in one process, on the same inputs.

Run from anywhere (the package must be importable; nothing is built or installed here)::

    python benchmarks/bench_geometry.py              # full run (~4-6 min on 2 cores), updates RESULTS.md
    python benchmarks/bench_geometry.py --quick      # fewer runs and inputs (~1.5 min)
    python benchmarks/bench_geometry.py --no-write   # print only, leave RESULTS.md alone
    python benchmarks/bench_geometry.py --wait-idle 60   # on a shared machine: wait (<= 60 s) for idle CPUs
                                                     # before timing each implementation
    python benchmarks/bench_geometry.py --threads 4  # another thread count for every library (default 2)

The plumbing (threads, load monitoring, version header, tables, RESULTS.md) is benchmarks/timing.py.
With 2 cores and 2 threads per library, any other busy process distorts the timings (gcnet's
OpenMP barriers suffer most): the CPU time other processes took during each group is measured
(``others' CPU`` column) and the run is flagged as disturbed when it exceeds 5 %.

What is compared (every library on ``--threads`` threads, 2 by default: gcnet ``num_threads``,
``open3d.utility.set_max_threads`` since Open3D's TBB threads ignore OMP_NUM_THREADS,
small_gicp ``num_threads``, scipy ``workers``, pykdtree through ``OMP_NUM_THREADS`` set
before anything is imported):

* ``grid_subsample`` vs Open3D legacy ``PointCloud.voxel_down_sample`` and
  ``small_gicp.voxelgrid_sampling`` (2.5 cm on the LiDAR scan and the 300k / 1M clouds, 5 cm on
  the merged 3DMatch pairs, which are already at 2.5 cm).
* ``radius_neighbors`` (r = 6.25 cm, at most 40) vs ``open3d.core.nns`` hybrid search and
  ``scipy.spatial.cKDTree.query(k=40, distance_upper_bound=r)``, index build timed for all.
* ``knn`` (k = 16) vs ``pykdtree`` and ``cKDTree``, tree build timed for all.
* ``estimate_normals`` (k = 30, r = 10 cm) vs Open3D legacy and ``open3d.t``.
* ``kpconv_pyramid`` (3DMatch settings) vs the same pyramid composed from ``open3d.t``
  voxel_down_sample + NearestNeighborSearch hybrid searches.
* For information, every kernel on a 1M-point cloud, against the target's peer only (scipy and
  ``open3d.t`` normals take 5-15 s a call there), and kpconv_pyramid on a pair of 300k clouds.

Each implementation gets its natural input, prepared outside the timed region: float32 for
gcnet, pykdtree and ``open3d.core`` tensors; float64 for scipy and small_gicp's numpy overload;
an Open3D legacy ``PointCloud`` (its ``Vector3dVector`` conversion is timed separately, for
information). Each timing is the median of >= 5 runs (more for fast calls, ~1 s of runs) after
one warm-up run. Ratios are peer / gcnet: > 1 means gcnet is faster.

Inputs (absent shared inputs are skipped):

* ``<repo>/../shared/data/pairs/3dmatch-*`` (through ``gcnet.data.PairFolder``): real 3DMatch
  fragment pairs at 2.5 cm. "merged" = the source mapped into the target frame with the ground
  truth, stacked on the target (about 35k-43k points; the searches and normals use the largest,
  hotel3, 42,950 points).
* ``pairs/lidar-outdoor-small_gicp``: its source, a real Velodyne scan, 69,792 points.
* ``indoor-300k`` / ``indoor-1M``: synthetic, from ``gcnet.data.synthetic.indoor_pair``: pair i
  is ``indoor_pair(pair_seed(300001, i))`` (the pairs ``gcnet synth --seed 300001`` writes),
  merged as above and put under a random rotation (so that no input grid lines up with the
  kernels' 2.5 cm grid); consecutive pairs are laid 1 m apart along x until the count is reached, and
  a fixed random subset of that count is kept, in random order. 300k points take 4-5 pairs,
  1M about 12 (generated once per run, about 4 s a pair, not timed). ``indoor-300k`` is pairs
  0, 1, ...; the second cloud of the "indoor-300k pair" for kpconv_pyramid is the pairs after
  them, under a rigid motion (25 deg about z); ``indoor-1M`` is pairs 0, 1, ... again. (Until
  2026-12 these were ``room-300k`` / ``room-1M``, boxes and cylinders sampled by area inside the
  script: the synthetic rows are not comparable with those.)
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import timing  # sets the thread count before numpy / OpenMP load

THREADS = timing.threads_from_argv()  # sets OMP_NUM_THREADS before pykdtree (or numpy) loads

import numpy as np

gcnet = timing.import_gcnet()
from gcnet import geometry as g
from gcnet import transforms

import open3d as o3d
import pykdtree.kdtree
import small_gicp
from scipy.spatial import cKDTree

o3c = o3d.core
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

# KPConv settings of GCNet / GeoTransformer on 3DMatch.
KP_FIRST_VOXEL = 0.025
KP_LEVELS = 4
KP_CONV_RADIUS = 2.5
KP_LIMITS = [38, 36, 35, 38]
SYNTHETIC_SEED = 300_001


# --------------------------------------------------------------------------------------------
# Inputs


def merged(src: np.ndarray, tgt: np.ndarray, T: np.ndarray) -> np.ndarray:
    """The pair as one scene: source mapped into the target frame, stacked on the target."""
    moved = transforms.apply(T, src).astype(np.float32)
    return np.ascontiguousarray(np.concatenate([moved, tgt]))


def as_f32(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float32)


class IndoorScans:
    """Large synthetic indoor clouds from ``gcnet.data.synthetic`` (see the module docstring).

    Pair i is ``indoor_pair(pair_seed(seed, i))``, merged, under a random rotation drawn from
    ``default_rng([seed, i])``; pairs are generated on first use and kept.
    """

    def __init__(self, seed: int):
        self.seed = seed
        self.generated_s = 0.0
        self._merged: list[np.ndarray] = []

    def merged(self, i: int) -> np.ndarray:
        from gcnet.data import synthetic

        while len(self._merged) <= i:
            t0 = time.perf_counter()
            i_new = len(self._merged)
            src, tgt, T, _meta = synthetic.indoor_pair(synthetic.pair_seed(self.seed, i_new))
            # Each fragment is already on a 2.5 cm grid of its own frame: unrotated, a 2.5 cm grid
            # aligned with it (ours, at the origin) keeps almost every point while Open3D's (at the
            # cloud's corner) merges many, 6-23 % fewer voxels; rotated, both agree within 0.3 %.
            R = transforms.random_rotation(np.random.default_rng([self.seed, i_new]))
            self._merged.append(as_f32(transforms.rotate(R, merged(src, tgt, T))))
            self.generated_s += time.perf_counter() - t0
        return self._merged[i]

    def cloud(self, n: int, first: int = 0, yaw_deg: float = 0.0, shift=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, int]:
        """``n`` points of pairs ``first``, ``first + 1``, ... laid 1 m apart along x, a fixed random
        subset in random order, then rotated by ``yaw_deg`` about z and shifted. Returns the (n, 3)
        float32 cloud and the index of the first pair it did not use."""
        parts, total, i, x_end = [], 0, first, None
        while total < n:
            p = self.merged(i).astype(np.float64)
            if x_end is not None:
                p[:, 0] += x_end + 1.0 - p[:, 0].min()
            x_end = p[:, 0].max()
            parts.append(p)
            total += len(p)
            i += 1
        pts = np.concatenate(parts)
        pts = pts[np.random.default_rng(n).permutation(len(pts))[:n]]
        a = np.deg2rad(yaw_deg)
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        return as_f32(transforms.apply(transforms.from_rotation_translation(R, shift), pts)), i


# --------------------------------------------------------------------------------------------
# Bookkeeping


@dataclass
class Impl:
    name: str
    fn: object
    setup: object = None
    ours: bool = False
    note: str = ""


@dataclass
class Bench:
    session: timing.Session
    cfg: dict
    rows: list[timing.Row] = field(default_factory=list)
    verdicts: list[timing.Verdict] = field(default_factory=list)

    def group(self, kernel, input_name, n, impls, describe, check=None, skip=()):
        """Time every implementation on one input; ``describe(result)`` sums up an output.

        ``skip``: names of peers not to run (their sanity checks are skipped too). Returns the
        rows' key, (kernel, input, points).
        """
        impls = [im for im in impls if im.ours or im.name not in skip]
        results, samples = {}, {}
        for im in impls:
            s = self.session.load.measure(im.fn, setup=im.setup, min_runs=self.cfg["min_runs"],
                                          max_runs=self.cfg["max_runs"], budget_s=self.cfg["budget_s"])
            samples[im.name] = s
            results[im.name] = s.timing.result
            s.timing.result = None
        others = timing.combined_share(list(samples.values()))
        key = (kernel, input_name, f"{n:,}")
        for im in impls:
            self.rows.append(timing.Row(key, im.name, im.ours, samples[im.name].timing.times, others,
                                        {"output": describe(im.name, results[im.name])}, im.note))
        line = "; ".join(f"{im.name} {timing.fmt_ms(samples[im.name].timing.median_ms)}" for im in impls)
        busy = "" if others is None else f"  [other processes: {others:.0%} of the CPUs]"
        print(f"  {kernel} / {input_name}: {line} (ms){busy}", flush=True)
        if check is not None:
            for msg in check(results):
                self.session.warn(f"{kernel} / {input_name}: {msg}")
        del results
        return key

    def target(self, text, key, peer, need, strict=False):
        v = timing.ratio_verdict(self.rows, text, key[1], key, peer, need, strict)
        if v is not None:
            self.verdicts.append(v)


def ballpark(name_a, a, name_b, b, tol):
    """A warning if a and b differ by more than the relative tolerance ``tol``."""
    if a == b == 0:
        return []
    rel = abs(a - b) / max(abs(a), abs(b))
    return [] if rel <= tol else [f"{name_a} = {a:.4g} vs {name_b} = {b:.4g} differ by {rel:.1%} (> {tol:.0%})"]


# --------------------------------------------------------------------------------------------
# Kernels


GC_GRID = "gcnet grid_subsample"
O3D_VOXEL = "open3d legacy voxel_down_sample"
O3D_VOXEL_CONV = "open3d legacy, incl. Vector3dVector"
SG_VOXEL = "small_gicp voxelgrid_sampling"
SG_VOXEL_PC = "small_gicp, prebuilt PointCloud"


def bench_grid(b: Bench, input_name: str, x: np.ndarray, voxel: float):
    x64 = np.ascontiguousarray(x, dtype=np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x64))
    sg_cloud = small_gicp.PointCloud(x64)
    impls = [
        Impl(GC_GRID, lambda: g.grid_subsample(x, voxel, num_threads=THREADS), ours=True, note="float32 in"),
        Impl(O3D_VOXEL, lambda: pcd.voxel_down_sample(voxel), note="PointCloud prebuilt (conversion not timed)"),
        Impl(O3D_VOXEL_CONV, lambda: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x64)).voxel_down_sample(voxel), note="info"),
        Impl(SG_VOXEL, lambda: small_gicp.voxelgrid_sampling(x64, voxel, num_threads=THREADS), note="float64 numpy in"),
        Impl(SG_VOXEL_PC, lambda: small_gicp.voxelgrid_sampling(sg_cloud, voxel, num_threads=THREADS), note="info"),
    ]

    def count(name, r):
        if name == GC_GRID:
            return len(r.points)
        if name.startswith("open3d"):
            return len(r.points)
        return r.size()

    def check(res):
        n_ours = count(GC_GRID, res[GC_GRID])
        out = ballpark("gcnet voxels", n_ours, "open3d voxels", count(O3D_VOXEL, res[O3D_VOXEL]), 0.15)
        out += ballpark("gcnet voxels", n_ours, "small_gicp voxels", count(SG_VOXEL, res[SG_VOXEL]), 0.15)
        return out

    return b.group("grid_subsample", input_name, len(x), impls, lambda name, r: f"{count(name, r)} pts", check)


GC_RADIUS = "gcnet radius_neighbors"
O3D_HYBRID = "open3d.core.nns hybrid_search"
SCIPY = "scipy cKDTree"


def bench_radius(b: Bench, input_name: str, x: np.ndarray, radius=0.0625, limit=40, skip=()):
    x64 = np.ascontiguousarray(x, dtype=np.float64)
    xt = o3c.Tensor.from_numpy(x)

    def o3d_hybrid():
        nns = o3c.nns.NearestNeighborSearch(xt)
        nns.hybrid_index(radius)
        return nns.hybrid_search(xt, radius, limit)

    impls = [
        Impl(GC_RADIUS, lambda: g.radius_neighbors(x, x, radius, limit, num_threads=THREADS), ours=True, note="tree built per call"),
        Impl(O3D_HYBRID, o3d_hybrid, note="index build timed"),
        Impl(SCIPY, lambda: cKDTree(x64).query(x64, k=limit, distance_upper_bound=radius, workers=THREADS), note="query(k, distance_upper_bound), build timed"),
    ]

    def mean_count(name, r):
        if name == GC_RADIUS:
            return float((r < len(x)).sum(1).mean())
        if name == O3D_HYBRID:
            return float(r[2].numpy().mean())
        return float(np.isfinite(r[0]).sum(1).mean())

    def check(res):
        m = mean_count(GC_RADIUS, res[GC_RADIUS])
        return [w for peer in (O3D_HYBRID, SCIPY) if peer in res for w in ballpark("gcnet mean count", m, f"{peer} mean count", mean_count(peer, res[peer]), 0.02)]

    return b.group("radius_neighbors", input_name, len(x), impls, lambda name, r: f"{mean_count(name, r):.1f} nbrs/pt", check, skip)


GC_KNN = "gcnet knn"
PYKD = "pykdtree KDTree"


def bench_knn(b: Bench, input_name: str, x: np.ndarray, k=16, skip=()):
    x64 = np.ascontiguousarray(x, dtype=np.float64)
    impls = [
        Impl(GC_KNN, lambda: g.knn(x, x, k, num_threads=THREADS), ours=True, note="tree built per call"),
        Impl(PYKD, lambda: pykdtree.kdtree.KDTree(x).query(x, k=k), note="float32, build timed"),
        Impl(SCIPY, lambda: cKDTree(x64).query(x64, k=k, workers=THREADS), note="float64, build timed"),
    ]

    def kth(name, r):
        d = r[1] if name == GC_KNN else r[0]
        return float(np.asarray(d, dtype=np.float64)[:, -1].mean())

    def check(res):
        m = kth(GC_KNN, res[GC_KNN])
        return [w for peer in (PYKD, SCIPY) if peer in res for w in ballpark("gcnet mean k-th dist", m, peer, kth(peer, res[peer]), 1e-3)]

    return b.group("knn", input_name, len(x), impls, lambda name, r: f"k-th {kth(name, r) * 100:.2f} cm", check, skip)


GC_NORMALS = "gcnet estimate_normals"
O3D_NORMALS = "open3d legacy estimate_normals"
O3DT_NORMALS = "open3d.t estimate_normals"


def bench_normals(b: Bench, input_name: str, x: np.ndarray, k=30, radius=0.1, skip=()):
    x64 = np.ascontiguousarray(x, dtype=np.float64)

    def fresh_legacy():
        return (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x64)),)

    def legacy(pcd):
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=k))
        return pcd

    def fresh_t():
        return (o3d.t.geometry.PointCloud(o3c.Tensor.from_numpy(x)),)

    def tensor(pcd):
        pcd.estimate_normals(max_nn=k, radius=radius)
        return pcd

    impls = [
        Impl(GC_NORMALS, lambda: g.estimate_normals(x, k, radius, num_threads=THREADS), ours=True),
        Impl(O3D_NORMALS, legacy, setup=fresh_legacy, note="fresh PointCloud per run, not timed"),
        Impl(O3DT_NORMALS, tensor, setup=fresh_t, note="fresh PointCloud per run, not timed"),
    ]

    def normals(name, r):
        if name == GC_NORMALS:
            return np.asarray(r, dtype=np.float64)
        if name == O3D_NORMALS:
            return np.asarray(r.normals)
        return r.point.normals.numpy().astype(np.float64)

    def check(res):
        ours = normals(GC_NORMALS, res[GC_NORMALS])
        out = []
        for peer in (p for p in (O3D_NORMALS, O3DT_NORMALS) if p in res):
            agree = float(np.median(np.abs((ours * normals(peer, res[peer])).sum(1))))
            if agree < 0.99:
                out.append(f"median |cos| between gcnet and {peer} normals is {agree:.3f} (< 0.99)")
        return out

    return b.group("estimate_normals", input_name, len(x), impls, lambda name, r: f"{len(normals(name, r))} normals", check, skip)


GC_KP = "gcnet kpconv_pyramid"
O3D_KP = "open3d.t composition"


def o3d_pyramid(clouds, first_voxel=KP_FIRST_VOXEL, levels=KP_LEVELS, conv_radius=KP_CONV_RADIUS, limits=KP_LIMITS):
    """The KPConv pyramid from open3d.t parts, per cloud: voxel_down_sample per level, then
    NearestNeighborSearch hybrid searches for conv (level l in level l, r_l, limit_l), pooling
    (level l+1 in level l, r_l, limit_l) and upsampling (level l in level l+1, 2 r_l = r_{l+1},
    1 neighbour) lists. One index per level and cloud serves all three (the CPU index does not
    depend on the radius). Results stay per cloud as Open3D returns them (-1 padding, local
    indices): the stacking/offsetting that gcnet's output includes is not charged to the peer."""
    out = []
    for x in clouds:
        pc = o3d.t.geometry.PointCloud(o3c.Tensor.from_numpy(x))
        pts = []
        for level in range(levels):
            pc = pc.voxel_down_sample(first_voxel * 2**level)
            pts.append(pc.point.positions)
        conv, pool, up = [], [], []
        for level in range(levels):
            r = first_voxel * conv_radius * 2**level
            nns = o3c.nns.NearestNeighborSearch(pts[level])
            nns.hybrid_index(r)
            conv.append(nns.hybrid_search(pts[level], r, limits[level]))
            if level + 1 < levels:
                pool.append(nns.hybrid_search(pts[level + 1], r, limits[level]))
            if level > 0:
                up.append(nns.hybrid_search(pts[level - 1], r, 1))
        out.append((pts, conv, pool, up))
    return out


def bench_kpconv(b: Bench, input_name: str, clouds: list[np.ndarray]):
    stacked = np.ascontiguousarray(np.concatenate(clouds))
    lengths = [len(c) for c in clouds]
    impls = [
        Impl(GC_KP, lambda: g.kpconv_pyramid(stacked, lengths, KP_FIRST_VOXEL, KP_LEVELS, KP_CONV_RADIUS, KP_LIMITS, num_threads=THREADS), ours=True, note="one call, stacked batch"),
        Impl(O3D_KP, lambda: o3d_pyramid(clouds), note="per cloud, voxel + hybrid_search per level"),
    ]

    def level_sizes(name, r):
        if name == GC_KP:
            return [len(p) for p in r.points]
        return [sum(int(c[0][level].shape[0]) for c in r) for level in range(KP_LEVELS)]

    def conv_mean(name, r, level):
        if name == GC_KP:
            nb = r.neighbors[level]
            return float((nb < len(r.points[level])).sum(1).mean())
        counts = np.concatenate([c[1][level][2].numpy() for c in r])
        return float(counts.mean())

    def check(res):
        out = []
        a, c = level_sizes(GC_KP, res[GC_KP]), level_sizes(O3D_KP, res[O3D_KP])
        for level in range(KP_LEVELS):
            out += ballpark(f"gcnet level-{level} points", a[level], "open3d", c[level], 0.2)
        out += ballpark("gcnet level-0 conv nbrs", conv_mean(GC_KP, res[GC_KP], 0), "open3d", conv_mean(O3D_KP, res[O3D_KP], 0), 0.1)
        return out

    return b.group("kpconv_pyramid", input_name, len(stacked), impls, lambda name, r: "levels " + "/".join(map(str, level_sizes(name, r))), check)


# --------------------------------------------------------------------------------------------
# The run


def main(argv=None) -> int:
    ap = timing.argument_parser(__doc__, quick="fewer runs and inputs (no 1M cloud, one 3DMatch pair)")
    args = ap.parse_args(argv)

    cfg = dict(min_runs=5, max_runs=30, budget_s=1.0)
    if args.quick:
        cfg = dict(min_runs=3, max_runs=10, budget_s=0.3)
    session = timing.Session(__file__, args, "gcnet geometry benchmark", argv=argv,
                             packages=("small_gicp", "scipy", "pykdtree"),
                             thread_notes=("small_gicp `num_threads`", "scipy `workers`", "pykdtree `OMP_NUM_THREADS`"))
    b = Bench(session, cfg)

    pairs = {p.metadata["name"]: (as_f32(p.source), as_f32(p.target), p.T_target_source)
             for p in timing.shared_pairs(("3dmatch-",))}
    if args.quick and pairs:
        name = "3dmatch-hotel3-15-8" if "3dmatch-hotel3-15-8" in pairs else next(iter(pairs))
        pairs = {name: pairs[name]}
    merged_clouds = {name: merged(*p) for name, p in pairs.items()}
    lidar = [as_f32(p.source) for p in timing.shared_pairs(("lidar-outdoor-small_gicp",))]
    lidar = lidar[0] if lidar else None
    indoor = IndoorScans(SYNTHETIC_SEED)
    indoor300, after300 = indoor.cloud(300_000)
    indoor300b = None if args.quick else indoor.cloud(300_000, after300, yaw_deg=25.0, shift=(0.3, -0.2, 0.05))[0]
    indoor1m = None if args.quick else indoor.cloud(1_000_000)[0]
    print(f"  synthetic inputs: {len(indoor._merged)} indoor pairs generated in {indoor.generated_s:.0f} s (not timed)")
    search_name, search_cloud = None, None
    if merged_clouds:
        search_name = max(merged_clouds, key=lambda k: len(merged_clouds[k]))
        search_cloud = merged_clouds[search_name]
        search_name = f"{search_name.removeprefix('3dmatch-')} merged"

    print(f"median of >= {cfg['min_runs']} runs after 1 warm-up; ratio = peer / gcnet")
    if not pairs:
        print(f"  (no 3DMatch pairs under {timing.SHARED_DATA / 'pairs'}: skipping those inputs)")
    if lidar is None:
        print("  (no LiDAR pair: skipping it)")

    # grid_subsample
    grid_inputs = []
    if lidar is not None:
        grid_inputs.append(("lidar source, 2.5 cm", lidar, 0.025))
    grid_inputs.append(("indoor-300k, 2.5 cm", indoor300, 0.025))
    if indoor1m is not None:
        grid_inputs.append(("indoor-1M, 2.5 cm", indoor1m, 0.025))
    for name, x in merged_clouds.items():
        grid_inputs.append((f"{name.removeprefix('3dmatch-')} merged, 5 cm", x, 0.05))
    for name, x, voxel in grid_inputs:
        key = bench_grid(b, name, x, voxel)
        b.target("grid_subsample >= small_gicp", key, SG_VOXEL, 1.0)
        b.target("grid_subsample >= 3x open3d legacy", key, O3D_VOXEL, 3.0)

    # searches and normals on the ~45k merged 3DMatch cloud
    if search_cloud is not None:
        key = bench_radius(b, search_name, search_cloud)
        b.target("radius_neighbors >= 1.5x open3d hybrid", key, O3D_HYBRID, 1.5)
        key = bench_knn(b, search_name, search_cloud)
        b.target("knn >= pykdtree", key, PYKD, 1.0)
        key = bench_normals(b, search_name, search_cloud)
        b.target("normals >= 2x open3d legacy", key, O3D_NORMALS, 2.0)
        b.target("normals faster than open3d.t", key, O3DT_NORMALS, 1.0, strict=True)

    # kpconv_pyramid on the 3DMatch pairs (source + target stacked), then the 300k pair (info)
    for name, (src, tgt, _T) in pairs.items():
        key = bench_kpconv(b, f"{name.removeprefix('3dmatch-')} pair", [src, tgt])
        b.target("kpconv_pyramid <= 0.25x open3d.t", key, O3D_KP, 4.0)
    if indoor300b is not None:
        bench_kpconv(b, "indoor-300k pair (info)", [indoor300, indoor300b])

    # every kernel on the 1M cloud, for information (grid_subsample is above)
    # (against the target's peer only: scipy and open3d.t normals take 5-15 s a call at 1M points)
    if indoor1m is not None:
        bench_radius(b, "indoor-1M (info)", indoor1m, skip={SCIPY})
        bench_knn(b, "indoor-1M (info)", indoor1m, skip={SCIPY})
        bench_normals(b, "indoor-1M (info)", indoor1m, skip={O3DT_NORMALS})
        bench_kpconv(b, "indoor-1M (info)", [indoor1m])

    table = timing.comparison_table(b.rows, ["kernel", "input", "points"], column_headers=["output"], key_align="llr")
    method_lines = [
        f"- Timing: median of >= {cfg['min_runs']} runs (up to {cfg['max_runs']}, about {cfg['budget_s']:g} s of runs) "
        "after one warm-up; inputs converted to each library's type outside the timed region; "
        "tree/index builds inside it. Ratio = peer / gcnet (> 1: gcnet faster). Others' CPU per group.",
        "- Inputs: real 3DMatch pairs at 2.5 cm (`merged` = source mapped by the ground truth + target), "
        "the small_gicp Velodyne scan, and synthetic indoor clouds (300k, 1M points) from "
        f"`gcnet.data.synthetic.indoor_pair` (seed {SYNTHETIC_SEED}; see the script's docstring).",
    ]
    return session.finish([table], b.verdicts, method_lines, quick=args.quick, measured_header="peer/ours",
                          warnings_title="SANITY WARNINGS (peers may not compute comparable things):")


if __name__ == "__main__":
    sys.exit(main())
