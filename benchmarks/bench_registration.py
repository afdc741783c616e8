#!/usr/bin/env python
"""Time gcnet's registration pipeline and its RANSAC against Open3D, in one process, on the same inputs.

Run from anywhere (the package must be importable; nothing is built or installed here)::

    python benchmarks/bench_registration.py                 # full run (~4-6 min on 2 cores), updates RESULTS.md
    python benchmarks/bench_registration.py --quick         # 3DMatch pairs only, 3 runs (~1-2 min)
    python benchmarks/bench_registration.py --no-write      # print only, leave RESULTS.md alone
    python benchmarks/bench_registration.py --wait-idle 60  # on a shared machine: wait (<= 60 s) for idle
                                                            # CPUs before timing each method
    python benchmarks/bench_registration.py --runs 7        # timed runs per pair and method (default 5)

Every library runs on 2 threads: gcnet ``num_threads=2`` (and ``gcnet.set_num_threads(2)``),
``open3d.utility.set_max_threads(2)`` (Open3D's TBB threads ignore OMP_NUM_THREADS), and
``OMP_NUM_THREADS=2`` set below before anything is imported. The CPU time other processes took
while timing is measured (``others' CPU`` column): a method timed while others took more than
10 % is timed again (``--retries``, default 2) and the least disturbed attempt is kept; above 5 %
over the kept measurements the run is flagged as disturbed.

1. End to end, per real pair under ``<repo>/../shared/data/pairs``: the three 3DMatch pairs
   (the target's inputs) and, for information, the 3DLoMatch, LiDAR and bunny pairs.

   * ours: ``gcnet.register(method="fpfh-gc")`` and ``gcnet.register(method="fpfh")``, default
     settings except the voxel and the threads;
   * Open3D: the "Global registration" tutorial recipe, run by
     ``gcnet.evaluation.open3d_baseline.make_open3d_fpfh`` (voxel_down_sample; normals
     KDTreeSearchParamHybrid(2v, 30); FPFH KDTreeSearchParamHybrid(5v, 100);
     ``registration_ransac_based_on_feature_matching`` with mutual_filter=True, distance 1.5v,
     PointToPoint(False), ransac_n=3, edge-length 0.9 + distance 1.5v checkers,
     RANSACConvergenceCriteria(100000, 0.999)).

   The voxel v is ``gcnet.classical.auto_voxel_size(source, target)``, computed once per pair
   outside the timed region and passed to all three, so every method works at the same
   resolution (its cost, a few ms, is printed apart). The timed region starts from the raw
   float arrays (Open3D's ``Vector3dVector`` conversion is inside it, as is gcnet's input
   validation). The Open3D wrapper also recomputes the putative correspondences after RANSAC
   for its report; that bookkeeping is timed apart by the wrapper (``putative_seconds``) and
   subtracted. Run k uses seed k for every method (``o3d.utility.random.seed`` for Open3D), so
   the success count is over seeds; times are medians over those runs after one warm-up run
   (seed 1000). Errors are RRE (degrees) / RTE (m) against ``T_target_source.txt``; success:
   RRE < 15 deg and RTE < 0.3 m (LiDAR: RTE < 0.5 m; bunny: RRE < 5 deg). "IR" is the inlier
   ratio of each method's putative correspondences under the ground truth at 1.5 v.

   Target: fpfh-gc's total median time over the 3DMatch pairs <= 0.3 x Open3D's, with at least
   as many successful runs.

2. RANSAC alone, on correspondences given to both (conversion to Open3D types outside the
   timed region):

   * synthetic: 5,000 source points uniform in a 2 m cube, a random rigid transform (fixed
     seed), 10 % inliers (target = T source + N(0, 1 cm) per axis), 90 % outliers (target = T of
     an independent uniform point of the cube); threshold 0.05 m. ``gcnet.estimation.ransac``
     (defaults: up to 1,000,000 draws, confidence 0.999, edge ratio 0.9) vs Open3D
     ``registration_ransac_based_on_correspondence`` (PointToPoint(False), ransac_n=3,
     edge-length 0.9 + distance 0.05 checkers, RANSACConvergenceCriteria(100000, 0.999)).
     Median of >= 7 runs (more for fast calls, about 1 s of runs), seed k in run k. Recovered:
     RRE < 5 deg and RTE < 0.1 m in every run. Target: gcnet faster than Open3D (Open3D was
     measured at 25 ms before).
   * ``correspondences/3dlomatch-mac-demo`` (MAC's 3DLoMatch demo: 6,614 correspondences,
     1.3 % inliers): 10 seeds each after one warm-up, threshold 0.1 m, same settings; success within 5 deg /
     10 cm. For information (full run only), Open3D with 1,000,000 draws on 3 seeds.

   "inliers" is the fraction of the given correspondences within the threshold under the
   estimate (Open3D's own ``fitness`` counts source points near any target point, so it is
   not comparable and not shown).
"""

from __future__ import annotations

import os

THREADS = 2
os.environ["OMP_NUM_THREADS"] = str(THREADS)  # any OpenMP user reads it at load

import argparse  # noqa: E402
import itertools  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DATA = REPO.parent / "shared" / "data"
sys.path.insert(0, str(HERE))

import timing  # noqa: E402


def _import_gcnet(attempts: int = 5, pause_s: float = 60.0):
    """gcnet is rebuilt in place by others now and then: retry the import for a few minutes."""
    for k in range(attempts):
        try:
            import gcnet  # noqa: F401
            from gcnet import classical, estimation  # noqa: F401
            from gcnet.evaluation import metrics, open3d_baseline  # noqa: F401

            return gcnet
        except ImportError as exc:
            if k == attempts - 1:
                raise
            print(f"importing gcnet failed ({exc}); retrying in {pause_s:.0f} s", flush=True)
            for name in [m for m in sys.modules if m == "gcnet" or m.startswith("gcnet.")]:
                del sys.modules[name]
            time.sleep(pause_s)
    raise AssertionError("unreachable")


gcnet = _import_gcnet()
from gcnet import estimation  # noqa: E402
from gcnet.classical import auto_voxel_size  # noqa: E402
from gcnet.evaluation.metrics import inlier_ratio, transformation_errors  # noqa: E402
from gcnet.evaluation.open3d_baseline import make_open3d_fpfh  # noqa: E402

import open3d as o3d  # noqa: E402

reg = o3d.pipelines.registration
o3d.utility.set_max_threads(THREADS)
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
gcnet.set_num_threads(THREADS)

OURS_GC = "gcnet fpfh-gc"
OURS_FPFH = "gcnet fpfh"
O3D_FPFH = "open3d fpfh+ransac"
GC_RANSAC = "gcnet estimation.ransac"
O3D_RANSAC = "open3d ransac_based_on_correspondence"
O3D_RANSAC_1M = "open3d, 1M draws (info)"
O3D_RANSAC_MS_BEFORE = 25.0  # the figure the RANSAC target was set against
TARGET_RATIO = 0.3
BUSY_SHARE = 0.10  # above this share of the CPUs taken by others, a measurement is redone (--retries)
WARMUP_SEED = 1000
STAGE_ORDER = ["voxelize", "normals", "fpfh", "voting", "matching", "ransac", "icp", "evaluate"]


# --------------------------------------------------------------------------------------------
# Inputs


@dataclass
class Pair:
    name: str
    kind: str  # "3dmatch" (the target's pairs), "3dlomatch", "lidar", "bunny"
    source: np.ndarray
    target: np.ndarray
    T: np.ndarray
    max_rre: float = 15.0
    max_rte: float = 0.3

    @property
    def info_only(self) -> bool:
        return self.kind != "3dmatch"

    @property
    def criterion(self) -> str:
        return f"RRE < {self.max_rre:g} deg, RTE < {self.max_rte:g} m"


def load_pairs(quick: bool) -> list[Pair]:
    root = DATA / "pairs"
    pairs = []
    if not root.is_dir():
        return pairs
    for d in sorted(root.iterdir()):
        name = d.name
        if name.startswith("3dmatch-"):
            kind, rre, rte = "3dmatch", 15.0, 0.3
        elif name.startswith("3dlomatch-"):
            kind, rre, rte = "3dlomatch", 15.0, 0.3
        elif name.startswith("lidar-"):
            kind, rre, rte = "lidar", 15.0, 0.5
        elif "bunny" in name:
            kind, rre, rte = "bunny", 5.0, 0.3
        else:
            continue
        if quick and kind != "3dmatch":
            continue
        try:
            src = np.load(d / "source.npy")
            tgt = np.load(d / "target.npy")
            T = np.loadtxt(d / "T_target_source.txt")
        except OSError:
            continue
        pairs.append(Pair(name, kind, np.ascontiguousarray(src), np.ascontiguousarray(tgt), T, rre, rte))
    pairs.sort(key=lambda p: (p.info_only, p.name))
    return pairs


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def synthetic_correspondences(n=5000, inlier_fraction=0.10, noise=0.01, side=2.0, seed=20261213):
    """(source (n, 3), target (n, 3), T_target_source, inlier mask): row k of each is a pair."""
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng)
    T[:3, 3] = rng.uniform(-1.0, 1.0, 3)
    src = rng.uniform(-side / 2, side / 2, (n, 3))
    inliers = np.zeros(n, bool)
    inliers[rng.choice(n, int(round(inlier_fraction * n)), replace=False)] = True
    tgt = src @ T[:3, :3].T + T[:3, 3]
    tgt[inliers] += rng.normal(0.0, noise, (int(inliers.sum()), 3))
    tgt[~inliers] = rng.uniform(-side / 2, side / 2, (int((~inliers).sum()), 3)) @ T[:3, :3].T + T[:3, 3]
    return src, tgt, T, inliers


def load_mac_demo():
    d = DATA / "correspondences" / "3dlomatch-mac-demo"
    try:
        corr = np.loadtxt(d / "corr.txt")
        T = np.loadtxt(d / "GTmat.txt")
    except OSError:
        return None
    return np.ascontiguousarray(corr[:, :3]), np.ascontiguousarray(corr[:, 3:6]), T


# --------------------------------------------------------------------------------------------
# Bookkeeping


@dataclass
class Run:
    """One timed run of one method."""

    seconds: float
    rre: float
    rte: float
    success: bool
    stages: dict[str, float] = field(default_factory=dict)
    ir: float | None = None  # putative correspondences' inlier ratio under the ground truth
    inliers: float | None = None  # fraction of given correspondences within the threshold (RANSAC)
    iterations: int | None = None
    points: tuple[int, int] | None = None


@dataclass
class Row:
    section: str  # "e2e" or "ransac"
    input: str
    method: str
    runs: list[Run]
    ours: bool
    others: float | None
    note: str = ""
    info_only: bool = False

    @property
    def median_ms(self) -> float:
        return timing.Timing([r.seconds for r in self.runs]).median_ms

    @property
    def successes(self) -> int:
        return sum(r.success for r in self.runs)

    def median(self, attr: str) -> float:
        vals = [getattr(r, attr) for r in self.runs if getattr(r, attr) is not None]
        return statistics.median(vals) if vals else float("nan")

    def stage_medians(self) -> dict[str, float]:
        names = [s for s in STAGE_ORDER if any(s in r.stages for r in self.runs)]
        names += [s for r in self.runs for s in r.stages if s not in names]
        return {s: statistics.median(r.stages.get(s, 0.0) for r in self.runs) * 1e3 for s in dict.fromkeys(names)}


@dataclass
class Bench:
    cfg: dict
    rows: list[Row] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    waited_s: float = 0.0
    timed_wall_s: float = 0.0
    others_cpu_s: float = 0.0
    load_known: bool = True
    retried: int = 0  # measurements repeated because other processes were busy

    def others_share(self, others_cpu_s=None, wall_s=None):
        return timing.load_share(self.others_cpu_s if others_cpu_s is None else others_cpu_s,
                                 self.timed_wall_s if wall_s is None else wall_s, self.load_known)

    def kept_share(self) -> float | None:
        """Others' CPU share over the measurements kept in the tables (wall-weighted)."""
        kept = [(r.others, sum(x.seconds for x in r.runs)) for r in self.rows]
        if not kept or any(o is None for o, _ in kept):
            return None
        return sum(o * w for o, w in kept) / max(sum(w for _, w in kept), 1e-9)

    def timed(self, fn, seeds, warmup_seed=WARMUP_SEED, min_runs=None, max_runs=None, budget_s=0.0):
        """Time ``fn(seed)`` with timing.measure (seed k in timed run k, one warm-up unless
        ``warmup_seed`` is None); returns ([(seconds, output)] per timed run, others' CPU share).

        When other processes took more than ``BUSY_SHARE`` of the CPUs meanwhile, the whole
        measurement is repeated (after waiting for idle again), up to ``cfg["retries"]`` times;
        the least disturbed attempt is kept.
        """
        best = None
        for attempt in range(self.cfg["retries"] + 1):
            outs, share = self._timed_once(fn, seeds, warmup_seed, min_runs, max_runs, budget_s)
            if best is None or (share is not None and best[1] is not None and share < best[1]):
                best = (outs, share)
            if share is None or share <= BUSY_SHARE:
                break
            if attempt < self.cfg["retries"]:
                self.retried += 1
                print(f"    (other processes took {share:.0%} of the CPUs: timing again)", flush=True)
        return best

    def _timed_once(self, fn, seeds, warmup_seed, min_runs, max_runs, budget_s):
        self.waited_s += timing.wait_for_idle(self.cfg["wait_idle_s"])
        seeds = list(seeds)
        min_runs = len(seeds) if min_runs is None else min_runs
        max_runs = min_runs if max_runs is None else max_runs
        outputs: list = []
        stream = itertools.chain([] if warmup_seed is None else [warmup_seed], seeds,
                                 itertools.count(max(seeds) + 1 if seeds else 0))

        def call(seed):
            out = fn(seed)
            outputs.append(out)
            return None

        mon = timing.CpuMonitor()
        t = timing.measure(call, setup=lambda: (next(stream),), warmup=0 if warmup_seed is None else 1,
                           min_runs=min_runs, max_runs=max_runs, budget_s=budget_s)
        rep = mon.report()
        share = None
        if rep is None:
            self.load_known = False
        else:
            self.others_cpu_s += rep["others_cpu_s"] + rep["steal_s"]
            self.timed_wall_s += rep["wall_s"]
            share = self.others_share(rep["others_cpu_s"] + rep["steal_s"], rep["wall_s"])
        outputs = outputs[len(outputs) - len(t.times):]
        return list(zip(t.times, outputs)), share


# --------------------------------------------------------------------------------------------
# 1. End to end


def e2e_run(pair: Pair, voxel: float, seconds: float, result, putative_s: float = 0.0) -> Run:
    rre, rte = transformation_errors(result.transformation, pair.T)
    ok = bool(result.converged) and rre < pair.max_rre and rte < pair.max_rte
    ir = None
    src_c, tgt_c = result.info.get("src_corr_points"), result.info.get("tgt_corr_points")
    if src_c is not None and len(src_c):
        ir = inlier_ratio(src_c, tgt_c, pair.T, threshold=1.5 * voxel)
    return Run(seconds - putative_s, float(rre), float(rte), ok, dict(result.timings), ir,
               points=(result.info.get("source_points"), result.info.get("target_points")))


def bench_pair(b: Bench, pair: Pair) -> float:
    t0 = time.perf_counter()
    voxel = auto_voxel_size(pair.source, pair.target)
    voxel_ms = (time.perf_counter() - t0) * 1e3
    seeds = range(b.cfg["runs"])
    methods = [
        (OURS_GC, True, lambda s: gcnet.register(pair.source, pair.target, method="fpfh-gc", voxel_size=voxel,
                                                  seed=s, num_threads=THREADS)),
        (OURS_FPFH, True, lambda s: gcnet.register(pair.source, pair.target, method="fpfh", voxel_size=voxel,
                                                    seed=s, num_threads=THREADS)),
        (O3D_FPFH, False, lambda s: make_open3d_fpfh(voxel_size=voxel, seed=s, num_threads=THREADS)(pair.source, pair.target)),
    ]
    line = []
    rows = {}
    for name, ours, fn in methods:
        outs, share = b.timed(fn, seeds)
        runs = [e2e_run(pair, voxel, sec, res, res.info.get("putative_seconds", 0.0)) for sec, res in outs]
        note = "putative-correspondence report subtracted" if not ours else ""
        row = Row("e2e", pair.name, name, runs, ours, share, note, pair.info_only)
        rows[name] = row
        b.rows.append(row)
        busy = "" if share is None else f", others {share:.0%}"
        line.append(f"{name} {timing.fmt_ms(row.median_ms)} ms ({row.successes}/{len(runs)} ok{busy})")
    print(f"  {pair.name} (voxel {voxel * 100:.2f} cm, auto_voxel_size {voxel_ms:.1f} ms): " + "; ".join(line), flush=True)
    # sanity: both pipelines saw about the same number of voxels
    ours_pts, peer_pts = rows[OURS_GC].runs[0].points, rows[O3D_FPFH].runs[0].points
    if ours_pts and peer_pts and None not in ours_pts + peer_pts:
        for a, c, which in ((ours_pts[0], peer_pts[0], "source"), (ours_pts[1], peer_pts[1], "target")):
            if abs(a - c) > 0.15 * max(a, c):
                msg = f"{pair.name}: {which} voxels gcnet {a} vs open3d {c} differ by > 15 %"
                b.warnings.append(msg)
                print(f"    SANITY WARNING: {msg}", flush=True)
    return voxel


# --------------------------------------------------------------------------------------------
# 2. RANSAC alone


def bench_ransac(b: Bench, input_name: str, src, tgt, T_gt, threshold, *, min_runs, max_runs, budget_s,
                 seeds=None, max_rre=5.0, max_rte=0.1, o3d_1m_seeds=0):
    corr = np.stack([np.arange(len(src))] * 2, axis=1).astype(np.int64)
    src_pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(src, np.float64)))
    tgt_pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(tgt, np.float64)))
    corr_o3d = o3d.utility.Vector2iVector(corr.astype(np.int32))

    def o3d_ransac(seed, iterations=100_000):
        o3d.utility.random.seed(int(seed))
        out = reg.registration_ransac_based_on_correspondence(
            src_pc, tgt_pc, corr_o3d, threshold, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(threshold)],
            reg.RANSACConvergenceCriteria(iterations, 0.999),
        )
        return np.array(out.transformation), None

    def ours(seed):
        r = estimation.ransac(src, tgt, corr, threshold, seed=seed, num_threads=THREADS)
        return r.transformation, r.num_iterations

    def as_run(sec, out):
        E, iterations = out
        rre, rte = transformation_errors(E, T_gt)
        resid = np.linalg.norm(src @ E[:3, :3].T + E[:3, 3] - tgt, axis=1)
        return Run(sec, float(rre), float(rte), bool(rre < max_rre and rte < max_rte),
                   inliers=float(np.mean(resid < threshold)), iterations=iterations)

    impls = [(GC_RANSAC, True, ours, "defaults (<= 1M draws, confidence 0.999)"),
             (O3D_RANSAC, False, o3d_ransac, "RANSACConvergenceCriteria(100000, 0.999)")]
    if o3d_1m_seeds:
        impls.append((O3D_RANSAC_1M, False, lambda s: o3d_ransac(s, 1_000_000), "RANSACConvergenceCriteria(1000000, 0.999)"))
    line = []
    for name, is_ours, fn, note in impls:
        if name == O3D_RANSAC_1M:
            outs, share = b.timed(fn, range(o3d_1m_seeds), warmup_seed=None)
        elif seeds is not None:
            outs, share = b.timed(fn, seeds)
        else:
            outs, share = b.timed(fn, [], min_runs=min_runs, max_runs=max_runs, budget_s=budget_s)
        runs = [as_run(sec, out) for sec, out in outs]
        row = Row("ransac", input_name, name, runs, is_ours, share, note, info_only=name == O3D_RANSAC_1M)
        b.rows.append(row)
        busy = "" if share is None else f", others {share:.0%}"
        line.append(f"{name} {timing.fmt_ms(row.median_ms)} ms ({row.successes}/{len(runs)} ok{busy})")
    print(f"  {input_name}: " + "; ".join(line), flush=True)


# --------------------------------------------------------------------------------------------
# Tables and verdicts


def find(b: Bench, section: str, input_name: str, method: str) -> Row | None:
    return next((r for r in b.rows if r.section == section and r.input == input_name and r.method == method), None)


def e2e_tables(b: Bench) -> tuple[str, str]:
    rows, stage_rows = [], []
    for r in (r for r in b.rows if r.section == "e2e"):
        peer = find(b, "e2e", r.input, O3D_FPFH)
        ratio = "peer" if not r.ours else f"{r.median_ms / peer.median_ms:.2f}x"
        stages = r.stage_medians()
        slowest = max(stages, key=stages.get) if stages else "?"
        share = sum(stages.values()) or 1.0
        rows.append([
            r.input + (" (info)" if r.info_only else ""), r.method, timing.fmt_ms(r.median_ms), str(len(r.runs)),
            ratio, f"{r.successes}/{len(r.runs)}", f"{r.median('rre'):.2f}", f"{r.median('rte'):.3f}",
            "?" if np.isnan(r.median("ir")) else f"{r.median('ir'):.1%}",
            f"{slowest} ({stages.get(slowest, 0) / share:.0%})", "?" if r.others is None else f"{r.others:.0%}",
        ])
        stage_rows.append([r.input, r.method] + [
            timing.fmt_ms(stages[s]) if s in stages else "-" for s in STAGE_ORDER if s != "icp"
        ] + [timing.fmt_ms(sum(stages.values()))])
    table = timing.markdown_table(
        ["pair", "method", "median ms", "runs", "ours/Open3D", "success", "RRE deg", "RTE m", "IR", "slowest stage",
         "others' CPU"], rows, align="llrrrrrrrlr")
    stable = timing.markdown_table(
        ["pair", "method"] + [s for s in STAGE_ORDER if s != "icp"] + ["sum"], stage_rows, align="ll" + "r" * 8)
    return table, stable


def ransac_table(b: Bench) -> str:
    rows = []
    for r in (r for r in b.rows if r.section == "ransac"):
        ratio = "ours" if r.ours else f"{r.median_ms / find(b, 'ransac', r.input, GC_RANSAC).median_ms:.2f}x"
        rows.append([
            r.input, r.method, timing.fmt_ms(r.median_ms), str(len(r.runs)), ratio, f"{r.successes}/{len(r.runs)}",
            f"{r.median('rre'):.3f}", f"{r.median('rte'):.4f}", f"{r.median('inliers'):.2%}",
            "-" if np.isnan(r.median("iterations")) else f"{r.median('iterations'):,.0f}",
            "?" if r.others is None else f"{r.others:.0%}", r.note,
        ])
    return timing.markdown_table(
        ["correspondences", "implementation", "median ms", "runs", "peer/ours", "success", "RRE deg", "RTE m",
         "inliers", "draws", "others' CPU", "settings"], rows, align="llrrrrrrrrrl")


def verdicts(b: Bench) -> list[list[str]]:
    out = []
    e2e = [r for r in b.rows if r.section == "e2e" and not r.info_only]
    names = sorted({r.input for r in e2e})
    if names:
        ours = [find(b, "e2e", n, OURS_GC) for n in names]
        peer = [find(b, "e2e", n, O3D_FPFH) for n in names]
        t_ours, t_peer = sum(r.median_ms for r in ours), sum(r.median_ms for r in peer)
        s_ours, s_peer = sum(r.successes for r in ours), sum(r.successes for r in peer)
        n_runs = sum(len(r.runs) for r in ours)
        ratio = t_ours / t_peer
        ok = ratio <= TARGET_RATIO and s_ours >= s_peer
        out.append([
            f"fpfh-gc <= {TARGET_RATIO}x Open3D's time at equal or better success",
            f"{len(names)} 3DMatch pairs",
            f"{timing.fmt_ms(t_ours)} / {timing.fmt_ms(t_peer)} ms = {ratio:.2f}x; success {s_ours}/{n_runs} vs {s_peer}/{n_runs}",
            "PASS" if ok else "FAIL",
        ])
    ours, peer = find(b, "ransac", "synthetic 5k, 10 %", GC_RANSAC), find(b, "ransac", "synthetic 5k, 10 %", O3D_RANSAC)
    if ours and peer:
        ok = ours.median_ms < peer.median_ms and ours.successes == len(ours.runs) and peer.successes == len(peer.runs)
        out.append([
            f"RANSAC faster than Open3D ({O3D_RANSAC_MS_BEFORE:g} ms measured before), both recover the pose",
            "synthetic 5k, 10 %",
            f"{timing.fmt_ms(ours.median_ms)} vs {timing.fmt_ms(peer.median_ms)} ms ({peer.median_ms / ours.median_ms:.1f}x); "
            f"recovered {ours.successes}/{len(ours.runs)} vs {peer.successes}/{len(peer.runs)}",
            "PASS" if ok else "FAIL",
        ])
    return out


def versions() -> dict[str, str]:
    return {
        "gcnet": f"{gcnet.__version__} (git {timing.git_revision(REPO)})",
        "open3d": o3d.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


# --------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3DMatch pairs only, 3 runs each, no 1M-draw Open3D run")
    ap.add_argument("--no-write", action="store_true", help="do not update benchmarks/RESULTS.md")
    ap.add_argument("--runs", type=int, default=None, help="timed end-to-end runs per pair and method (default 5, --quick 3)")
    ap.add_argument("--retries", type=int, default=2, metavar="N",
                    help=f"re-time a method up to N times when other processes took > {BUSY_SHARE * 100:.0f}%% of the CPUs "
                    "meanwhile, keeping the least disturbed attempt (default 2; 0: never)")
    ap.add_argument(
        "--wait-idle", type=float, default=0.0, metavar="SECONDS",
        help="before timing each method, wait up to SECONDS for other processes to leave the CPUs "
        "(< 10%% busy); for shared machines. Default 0: do not wait",
    )
    args = ap.parse_args(argv)
    runs = args.runs if args.runs is not None else (3 if args.quick else 5)
    if runs < 1:
        ap.error("--runs must be >= 1")
    cfg = dict(runs=runs, wait_idle_s=args.wait_idle, retries=max(0, args.retries), ransac_min_runs=7, ransac_max_runs=10 if args.quick else 30,
               ransac_budget_s=0.3 if args.quick else 1.0, demo_seeds=10, o3d_1m_seeds=0 if args.quick else 3)
    b = Bench(cfg)
    t_start = time.perf_counter()
    usable = timing.core_counts()[0]
    print(f"gcnet registration benchmark: {THREADS} threads each, {usable} usable cores; "
          f"{runs} timed runs per pair and method after 1 warm-up")

    pairs = load_pairs(args.quick)
    if not pairs:
        print(f"  (no pairs under {DATA / 'pairs'}: skipping the end-to-end part)")
    print("end to end (gcnet.register vs Open3D's tutorial recipe, same voxel):", flush=True)
    voxels = {p.name: bench_pair(b, p) for p in pairs}

    print("RANSAC on given correspondences:", flush=True)
    src, tgt, T, _inl = synthetic_correspondences()
    bench_ransac(b, "synthetic 5k, 10 %", src, tgt, T, 0.05, min_runs=cfg["ransac_min_runs"],
                 max_runs=cfg["ransac_max_runs"], budget_s=cfg["ransac_budget_s"])
    demo = load_mac_demo()
    if demo is None:
        print("  (no correspondences/3dlomatch-mac-demo: skipping it)")
    else:
        bench_ransac(b, "3dlomatch-mac-demo, 1.3 %", *demo, 0.1, min_runs=0, max_runs=0, budget_s=0,
                     seeds=range(cfg["demo_seeds"]), o3d_1m_seeds=cfg["o3d_1m_seeds"])

    elapsed = time.perf_counter() - t_start
    share = b.others_share()
    kept = b.kept_share()
    load_line = "CPU used by other processes while timing: unknown (no /proc/stat)"
    if share is not None and kept is not None:
        load_line = (
            f"CPU used by other processes (and hypervisor steal) while timing: {b.others_cpu_s:.1f} CPU-s, "
            f"{share:.0%} of the machine over all attempts ({b.retried} measurements redone), "
            f"{kept:.0%} over the measurements kept"
            + (" -- TIMINGS DISTURBED, rerun on an idle machine (see --wait-idle)" if kept > 0.05 else "")
        )
    e2e_table, stage_table = e2e_tables(b)
    r_table = ransac_table(b)
    vrows = verdicts(b)
    vtable = timing.markdown_table(["target", "input", "measured", "verdict"], vrows)
    n_pass = sum(r[-1] == "PASS" for r in vrows)
    voxel_line = ", ".join(f"{n.split('-', 1)[1]} {v * 100:.2f} cm" for n, v in voxels.items())
    print()
    print(e2e_table)
    print()
    print("Per-stage medians, ms (gcnet: RegistrationResult.timings; Open3D: the wrapper's stage laps):")
    print(stage_table)
    print()
    print(r_table)
    print()
    print(vtable)
    timing.print_summary(n_pass, len(vrows), elapsed, b.waited_s, load_line, b.warnings)

    if not args.no_write:
        flags = ((" --quick" if args.quick else "")
                 + (f" --runs {args.runs}" if args.runs is not None else "")
                 + (f" --retries {args.retries}" if args.retries != 2 else "")
                 + (f" --wait-idle {args.wait_idle:g}" if args.wait_idle else ""))
        method_lines = [
            f"- Threads: {THREADS} for every library (gcnet `num_threads`, `open3d.utility.set_max_threads`)",
            f"- End to end: `gcnet.register` (fpfh-gc, fpfh; defaults) vs Open3D's global-registration tutorial "
            "recipe (`gcnet.evaluation.open3d_baseline`), all at the voxel of `gcnet.classical.auto_voxel_size` "
            f"({voxel_line}); from raw numpy arrays; median of {runs} runs (seed k in run k) after one warm-up; "
            "success RRE < 15 deg and RTE < 0.3 m (LiDAR RTE < 0.5 m, bunny RRE < 5 deg) over those runs; "
            "IR = putative correspondences' inlier ratio at 1.5 voxels. Ratio = ours / Open3D (< 1: gcnet faster; "
            "the inverse of this file's usual peer/ours).",
            "- RANSAC: on given correspondences (Open3D types built outside the timed region); synthetic = 5,000 "
            "pairs in a 2 m cube, 10 % inliers with 1 cm noise, threshold 5 cm, median of >= 7 runs; MAC 3DLoMatch "
            "demo = 6,614 pairs, 1.3 % inliers, threshold 10 cm, 10 seeds; success RRE < 5 deg and RTE < 10 cm. "
            "Ratio = peer / ours (> 1: gcnet faster); inliers = fraction of the given pairs within the threshold.",
            f"- Load: {load_line} (per method in the `others' CPU` columns)",
        ]
        blocks = [e2e_table, "Per-stage medians (ms):", stage_table, r_table, vtable]
        timing.write_results_section(HERE / "RESULTS.md", "bench_registration.py", flags, args.quick, elapsed,
                                     b.waited_s, versions(), method_lines, blocks, n_pass, len(vrows), b.warnings)
    return 0


if __name__ == "__main__":
    sys.exit(main())
