#!/usr/bin/env python
"""Time gcnet's registration pipeline against KISS-Matcher and Open3D, and its RANSAC against Open3D, in one
process, on the same inputs.

Run from anywhere (the package must be importable; nothing is built or installed here)::

    python benchmarks/bench_registration.py                 # full run (~5-7 min on 2 cores), updates RESULTS.md
    python benchmarks/bench_registration.py --quick         # 3DMatch pairs only, 3 runs (~1-2 min)
    python benchmarks/bench_registration.py --no-write      # print only, leave RESULTS.md alone
    python benchmarks/bench_registration.py --wait-idle 60  # on a shared machine: wait (<= 60 s) for idle
                                                            # CPUs before timing each method
    python benchmarks/bench_registration.py --runs 7        # timed runs per pair and method (default 5)
    python benchmarks/bench_registration.py --threads 4     # another thread count for every library (default 2)

The plumbing (threads, load monitoring, version header, tables, RESULTS.md) is benchmarks/timing.py.
Every library runs on ``--threads`` threads, 2 by default: gcnet ``num_threads`` (and
``gcnet.set_num_threads``), ``open3d.utility.set_max_threads`` (Open3D's TBB threads ignore
OMP_NUM_THREADS), and ``OMP_NUM_THREADS`` set before anything is imported. KISS-Matcher runs on
TBB with no thread setting of its own (none in ``KISSMatcherConfig`` or the module): when the
process may use more CPUs than ``--threads``, it is pinned to that many with ``os.sched_setaffinity``
before any registration (TBB sizes its pool from the affinity mask), which every library then
shares; the table's threads line says whether that happened. The CPU time other
processes took while timing is measured (``others' CPU`` column): a method timed while others
took more than 10 % is timed again (``--retries``, default 2) and the least disturbed attempt is
kept; above 5 % over the kept measurements the run is flagged as disturbed.

1. End to end, per real pair under ``<repo>/../shared/data/pairs`` (through ``gcnet.data.PairFolder``):
   the three 3DMatch pairs (the target's inputs) and, for information, the 3DLoMatch, LiDAR and
   bunny pairs.

   * ours: ``gcnet.register(method="fpfh-gc")`` and ``gcnet.register(method="fpfh")``, default
     settings except the voxel and the threads;
   * KISS-Matcher (``pip install kiss-matcher``; skipped with a note when it is not installed):
     ``kiss_matcher.KISSMatcher(KISSMatcherConfig(v)).estimate(source, target)``, defaults except
     the voxel, through ``timing.kiss_register`` (the clouds cast to float32 inside the timed region;
     below a 1 cm voxel, i.e. on the bunny, both clouds are scaled up for it and its translation
     scaled back, see there).
     Its per-stage times are its own timers (``get_extraction_time``, ``get_matching_time``,
     ``get_rejection_time``, ``get_solver_time``); its success needs ``valid``. It takes no seed:
     its runs repeat one deterministic estimate;
   * Open3D: the "Global registration" tutorial recipe, method "open3d-fpfh"
     (``gcnet.methods.get_method("open3d-fpfh", ...)``, i.e. ``gcnet.methods.open3d_fpfh``:
     voxel_down_sample; normals KDTreeSearchParamHybrid(2v, 30); FPFH KDTreeSearchParamHybrid(5v, 100);
     ``registration_ransac_based_on_feature_matching`` with mutual_filter=True, distance 1.5v,
     PointToPoint(False), ransac_n=3, edge-length 0.9 + distance 1.5v checkers,
     RANSACConvergenceCriteria(100000, 0.999)).

   The voxel v is ``gcnet.methods.fpfh.auto_voxel_size(source, target)``, computed once per pair
   outside the timed region and passed to all four, so every method works at the same
   resolution (its cost, a few ms, is printed apart). The timed region starts from the raw
   float arrays (Open3D's ``Vector3dVector`` conversion is inside it, as is gcnet's input
   validation). The Open3D wrapper also recomputes the putative correspondences after RANSAC
   for its report; that bookkeeping is timed apart by the wrapper (``putative_seconds``) and
   subtracted. Run k uses seed k for every method (``o3d.utility.random.seed`` for Open3D), so
   the success count is over seeds; times are medians over those runs after one warm-up run
   (seed 1000). Errors are RRE (degrees) / RTE (m) against ``T_target_source.txt``; success:
   RRE < 15 deg and RTE < 0.3 m (LiDAR: RTE < 0.5 m; bunny: RRE < 5 deg). "IR" is the inlier
   ratio of each method's putative correspondences under the ground truth at 1.5 v.

   Targets: fpfh-gc's total median time over the 3DMatch pairs <= 0.3 x Open3D's, with at least
   as many successful runs; fpfh-gc's median time per 3DMatch pair (the median over the three
   pairs of each pair's median) <= 0.8 x KISS-Matcher's (0.5 x is the aim); on
   3dmatch-hotel3-15-8, fpfh-gc's FPFH stage (``timings["fpfh"]``, all scales) and its voting
   (``timings["voting"]``) <= 60 ms each (the issue sets these at 2 threads); and over every pair
   run, fpfh-gc at least as many successful runs as each peer.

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

import itertools
import statistics
import sys
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import timing

THREADS = timing.threads_from_argv()  # sets OMP_NUM_THREADS before any OpenMP user loads

import numpy as np

gcnet = timing.import_gcnet()
from gcnet import estimation, transforms
from gcnet.evaluation.metrics import inlier_ratio, transformation_errors
from gcnet.methods import get_method
from gcnet.methods.fpfh import auto_voxel_size

import open3d as o3d

try:  # a benchmark peer only (pip install kiss-matcher); its rows are left out without it
    import kiss_matcher
except ImportError:
    kiss_matcher = None
PIN_NOTE = timing.pin_to_cores(THREADS)  # before any TBB pool exists: KISS-Matcher's only thread cap

reg = o3d.pipelines.registration
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

OURS_GC = "gcnet fpfh-gc"
OURS_FPFH = "gcnet fpfh"
O3D_FPFH = "open3d fpfh+ransac"
KISS = "kiss-matcher"
GC_RANSAC = "gcnet estimation.ransac"
O3D_RANSAC = "open3d ransac_based_on_correspondence"
O3D_RANSAC_1M = "open3d, 1M draws (info)"
O3D_RANSAC_MS_BEFORE = 25.0  # the figure the RANSAC target was set against
TARGET_RATIO = 0.3
KISS_RATIO, KISS_RATIO_AIM = 0.8, 0.5  # fpfh-gc's median per 3DMatch pair over KISS-Matcher's
STAGE_PAIR, STAGE_MAX_MS = "3dmatch-hotel3-15-8", 60.0  # fpfh-gc's "fpfh" and "voting" stages there
WARMUP_SEED = 1000
STAGE_ORDER = ["voxelize", "normals", "fpfh", "voting", "matching", "ransac", "icp", "evaluate"]
SYNTHETIC = "synthetic 5k, 10 %"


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
    def label(self) -> str:
        return self.name + (" (info)" if self.info_only else "")


def load_pairs(quick: bool) -> list[Pair]:
    pairs = []
    for p in timing.shared_pairs():
        name = p.metadata["name"]
        kind = timing.real_pair_rule(name)
        if kind is None or (quick and kind[0] != "3dmatch"):
            continue
        pairs.append(Pair(name, kind[0], p.source, p.target, p.T_target_source, kind[1], kind[2]))
    pairs.sort(key=lambda p: (p.info_only, p.name))
    return pairs


def synthetic_correspondences(n=5000, inlier_fraction=0.10, noise=0.01, side=2.0, seed=20261213):
    """(source (n, 3), target (n, 3), T_target_source, inlier mask): row k of each is a pair."""
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = transforms.random_rotation(rng)
    T[:3, 3] = rng.uniform(-1.0, 1.0, 3)
    src = rng.uniform(-side / 2, side / 2, (n, 3))
    inliers = np.zeros(n, bool)
    inliers[rng.choice(n, int(round(inlier_fraction * n)), replace=False)] = True
    tgt = transforms.apply(T, src)
    tgt[inliers] += rng.normal(0.0, noise, (int(inliers.sum()), 3))
    tgt[~inliers] = transforms.apply(T, rng.uniform(-side / 2, side / 2, (int((~inliers).sum()), 3)))
    return src, tgt, T, inliers


def load_mac_demo():
    d = timing.SHARED_DATA / "correspondences" / "3dlomatch-mac-demo"
    try:
        corr = np.loadtxt(d / "corr.txt")
        T = np.loadtxt(d / "GTmat.txt")
    except OSError:
        return None
    return np.ascontiguousarray(corr[:, :3]), np.ascontiguousarray(corr[:, 3:6]), T


# --------------------------------------------------------------------------------------------
# Bookkeeping: a timing.Row per method and input, its per-run outcomes in Row.data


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


def successes(row: timing.Row) -> int:
    return sum(r.success for r in row.data)


def median(row: timing.Row, attr: str) -> float:
    vals = [getattr(r, attr) for r in row.data if getattr(r, attr) is not None]
    return statistics.median(vals) if vals else float("nan")


def stage_medians(row: timing.Row) -> dict[str, float]:
    names = [s for s in STAGE_ORDER if any(s in r.stages for r in row.data)]
    names += [s for r in row.data for s in r.stages if s not in names]
    return {s: statistics.median(r.stages.get(s, 0.0) for r in row.data) * 1e3 for s in dict.fromkeys(names)}


def fmt_median(row: timing.Row, attr: str, spec: str, missing: str = "?") -> str:
    value = median(row, attr)
    return missing if np.isnan(value) else format(value, spec)


@dataclass
class Bench:
    session: timing.Session
    cfg: dict
    e2e: list[timing.Row] = field(default_factory=list)
    ransac: list[timing.Row] = field(default_factory=list)

    def timed(self, fn, seeds, warmup_seed=WARMUP_SEED, min_runs=None, max_runs=None, budget_s=0.0):
        """Time ``fn(seed)`` with timing.measure (seed k in timed run k, one warm-up unless
        ``warmup_seed`` is None); returns ([(seconds, output)] per timed run, others' CPU share).

        The session's load tracker repeats a measurement disturbed by other processes (``--retries``).
        """
        seeds = list(seeds)
        min_runs = len(seeds) if min_runs is None else min_runs
        max_runs = min_runs if max_runs is None else max_runs

        def attempt():
            outputs: list = []
            stream = itertools.chain([] if warmup_seed is None else [warmup_seed], seeds,
                                     itertools.count(max(seeds) + 1 if seeds else 0))

            def call(seed):
                outputs.append(fn(seed))

            t = timing.measure(call, setup=lambda: (next(stream),), warmup=0 if warmup_seed is None else 1,
                               min_runs=min_runs, max_runs=max_runs, budget_s=budget_s)
            t.result = list(zip(t.times, outputs[len(outputs) - len(t.times):]))
            return t

        sample = self.session.load.run(attempt)
        return sample.timing.result, sample.share

    def row(self, rows, key, name, ours, runs, share, note="", columns=None) -> timing.Row:
        row = timing.Row(key, name, ours, [r.seconds for r in runs], share, columns or {}, note, runs)
        rows.append(row)
        return row


def summary(row: timing.Row) -> str:
    busy = "" if row.others is None else f", others {row.others:.0%}"
    return f"{row.impl} {timing.fmt_ms(row.median_ms)} ms ({successes(row)}/{row.runs} ok{busy})"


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


def e2e_columns(row: timing.Row, kiss: timing.Row | None = None) -> dict[str, str]:
    stages = stage_medians(row)
    slowest = max(stages, key=stages.get) if stages else "?"
    share = sum(stages.values()) or 1.0
    vs_kiss = f"{row.median_ms / kiss.median_ms:.2f}x" if kiss is not None and row.ours else ""
    return {"success": f"{successes(row)}/{row.runs}", "RRE deg": fmt_median(row, "rre", ".2f"),
            "RTE m": fmt_median(row, "rte", ".3f"), "IR": fmt_median(row, "ir", ".1%"), "ours/KISS": vs_kiss,
            "slowest stage": f"{slowest} ({stages.get(slowest, 0) / share:.0%})"}


def kiss_result(source, target, voxel: float):
    """KISS-Matcher's estimate as the parts of a RegistrationResult that e2e_run reads."""
    out = timing.kiss_register(source, target, voxel)
    return SimpleNamespace(transformation=out.transformation, converged=out.valid, info={"kiss_scale": out.scale},
                           timings=out.stages)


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
        (O3D_FPFH, False, lambda s: get_method("open3d-fpfh", voxel_size=voxel, seed=s,
                                               num_threads=THREADS)(pair.source, pair.target)),
    ]
    if kiss_matcher is not None:  # no seed: each run repeats the same estimate
        methods.insert(2, (KISS, False, lambda _s: kiss_result(pair.source, pair.target, voxel)))
    rows = {}
    for name, ours, fn in methods:
        outs, share = b.timed(fn, seeds)
        runs = [e2e_run(pair, voxel, sec, res, res.info.get("putative_seconds", 0.0)) for sec, res in outs]
        note = "putative-correspondence report subtracted" if name == O3D_FPFH else ""
        rows[name] = b.row(b.e2e, (pair.label,), name, ours, runs, share, note)
    for row in rows.values():
        row.columns = e2e_columns(row, rows.get(KISS))
    line = "; ".join(summary(r) for r in rows.values())
    print(f"  {pair.name} (voxel {voxel * 100:.2f} cm, auto_voxel_size {voxel_ms:.1f} ms): {line}", flush=True)
    # sanity: both pipelines saw about the same number of voxels
    ours_pts, peer_pts = rows[OURS_GC].data[0].points, rows[O3D_FPFH].data[0].points
    if ours_pts and peer_pts and None not in ours_pts + peer_pts:
        for a, c, which in ((ours_pts[0], peer_pts[0], "source"), (ours_pts[1], peer_pts[1], "target")):
            if abs(a - c) > 0.15 * max(a, c):
                b.session.warn(f"{pair.name}: {which} voxels gcnet {a} vs open3d {c} differ by > 15 %")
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
        resid = np.linalg.norm(transforms.apply(E, src) - tgt, axis=1)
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
        row = b.row(b.ransac, (input_name,), name, is_ours, [as_run(sec, out) for sec, out in outs], share, note)
        row.columns = {"success": f"{successes(row)}/{row.runs}", "RRE deg": fmt_median(row, "rre", ".3f"),
                       "RTE m": fmt_median(row, "rte", ".4f"), "inliers": fmt_median(row, "inliers", ".2%"),
                       "draws": fmt_median(row, "iterations", ",.0f", "-")}
        line.append(summary(row))
    print(f"  {input_name}: " + "; ".join(line), flush=True)


# --------------------------------------------------------------------------------------------
# Tables and verdicts


def stage_table(rows: list[timing.Row]) -> str:
    body = []
    for r in rows:
        if r.impl == KISS:
            continue
        stages = stage_medians(r)
        body.append([r.key[0].removesuffix(" (info)"), r.impl]
                    + [timing.fmt_ms(stages[s]) if s in stages else "-" for s in STAGE_ORDER if s != "icp"]
                    + [timing.fmt_ms(sum(stages.values()))])
    return timing.markdown_table(["pair", "method"] + [s for s in STAGE_ORDER if s != "icp"] + ["sum"], body,
                                 align="ll" + "r" * 8)


def kiss_stage_table(rows: list[timing.Row]) -> str:
    """KISS-Matcher's per-stage medians (its own timers), ms, beside its wall-clock median."""
    body = []
    for r in rows:
        if r.impl != KISS:
            continue
        stages = stage_medians(r)
        body.append([r.key[0].removesuffix(" (info)")] + [timing.fmt_ms(stages.get(s, float("nan")))
                                                          for s in timing.KISS_STAGES]
                    + [timing.fmt_ms(sum(stages.values())), timing.fmt_ms(r.median_ms)])
    return timing.markdown_table(["pair", *timing.KISS_STAGES, "sum", "wall"], body, align="l" + "r" * 6)


def kiss_verdicts(b: Bench, threads: int) -> list[timing.Verdict]:
    """The issue's targets against KISS-Matcher, and the stage and success targets."""
    out = []
    at = f"{threads} threads" + ("" if threads == 2 else " (the targets are set at 2)")
    keys = sorted({r.key for r in b.e2e if r.key[0].startswith("3dmatch-")})
    ours = [timing.find_row(b.e2e, k, OURS_GC) for k in keys]
    kiss = [timing.find_row(b.e2e, k, KISS) for k in keys]
    if keys and None not in kiss:
        m_ours = statistics.median(r.median_ms for r in ours)
        m_kiss = statistics.median(r.median_ms for r in kiss)
        x = m_ours / m_kiss
        out.append(timing.Verdict(
            f"fpfh-gc's median time per 3DMatch pair <= {KISS_RATIO:g}x KISS-Matcher's (aim {KISS_RATIO_AIM:g}x)",
            f"{len(keys)} 3DMatch pairs, {at}",
            f"{timing.fmt_ms(m_ours)} / {timing.fmt_ms(m_kiss)} ms = {x:.2f}x"
            + (" (aim met)" if x <= KISS_RATIO_AIM else ""), f"<= {KISS_RATIO:g}x", x <= KISS_RATIO))
    row = timing.find_row(b.e2e, (STAGE_PAIR,), OURS_GC)
    if row is not None:
        stages = stage_medians(row)
        for stage, what in (("fpfh", "FPFH stage (all scales)"), ("voting", "voting")):
            ms = stages.get(stage, float("nan"))
            out.append(timing.Verdict(f"fpfh-gc's {what}, `timings[\"{stage}\"]`", f"{STAGE_PAIR}, {at}",
                                      f"{timing.fmt_ms(ms)} ms", f"<= {STAGE_MAX_MS:g} ms", ms <= STAGE_MAX_MS))
    all_keys = sorted({r.key for r in b.e2e})
    ours_all = [timing.find_row(b.e2e, k, OURS_GC) for k in all_keys]
    for peer in (KISS, O3D_FPFH):
        rows = [timing.find_row(b.e2e, k, peer) for k in all_keys]
        if not all_keys or None in rows:
            continue
        s_ours, s_peer = sum(map(successes, ours_all)), sum(map(successes, rows))
        n = sum(r.runs for r in ours_all)
        out.append(timing.Verdict(f"fpfh-gc at least as many successful runs as {peer}",
                                  f"{len(all_keys)} pairs x runs", f"{s_ours}/{n} vs {s_peer}/{n}",
                                  f">= {peer}'s", s_ours >= s_peer))
    return out


def verdicts(b: Bench) -> list[timing.Verdict]:
    out = []
    keys = sorted({r.key for r in b.e2e if not r.key[0].endswith(" (info)")})
    if keys:
        ours = [timing.find_row(b.e2e, k, OURS_GC) for k in keys]
        peer = [timing.find_row(b.e2e, k, O3D_FPFH) for k in keys]
        t_ours, t_peer = sum(r.median_ms for r in ours), sum(r.median_ms for r in peer)
        s_ours, s_peer = sum(map(successes, ours)), sum(map(successes, peer))
        n_runs = sum(r.runs for r in ours)
        ratio = t_ours / t_peer
        out.append(timing.Verdict(
            f"fpfh-gc <= {TARGET_RATIO}x Open3D's time at equal or better success", f"{len(keys)} 3DMatch pairs",
            f"{timing.fmt_ms(t_ours)} / {timing.fmt_ms(t_peer)} ms = {ratio:.2f}x; "
            f"success {s_ours}/{n_runs} vs {s_peer}/{n_runs}",
            f"<= {TARGET_RATIO}x, success >= Open3D's", ratio <= TARGET_RATIO and s_ours >= s_peer))
    ours, peer = timing.find_row(b.ransac, (SYNTHETIC,), GC_RANSAC), timing.find_row(b.ransac, (SYNTHETIC,), O3D_RANSAC)
    if ours and peer:
        out.append(timing.Verdict(
            f"RANSAC faster than Open3D ({O3D_RANSAC_MS_BEFORE:g} ms measured before), both recover the pose", SYNTHETIC,
            f"{timing.fmt_ms(ours.median_ms)} vs {timing.fmt_ms(peer.median_ms)} ms ({peer.median_ms / ours.median_ms:.1f}x); "
            f"recovered {successes(ours)}/{ours.runs} vs {successes(peer)}/{peer.runs}", "faster, all recovered",
            ours.median_ms < peer.median_ms and successes(ours) == ours.runs and successes(peer) == peer.runs))
    return out


# --------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = timing.argument_parser(__doc__, quick="3DMatch pairs only, 3 runs each, no 1M-draw Open3D run")
    ap.add_argument("--runs", type=int, default=None, help="timed end-to-end runs per pair and method (default 5, --quick 3)")
    ap.add_argument("--retries", type=int, default=2, metavar="N",
                    help="re-time a method up to N times when other processes took > "
                         f"{timing.BUSY_SHARE * 100:.0f}%% of the CPUs "
                    "meanwhile, keeping the least disturbed attempt (default 2; 0: never)")
    args = ap.parse_args(argv)
    runs = args.runs if args.runs is not None else (3 if args.quick else 5)
    if runs < 1:
        ap.error("--runs must be >= 1")
    cfg = dict(runs=runs, ransac_min_runs=7, ransac_max_runs=10 if args.quick else 30,
               ransac_budget_s=0.3 if args.quick else 1.0, demo_seeds=10, o3d_1m_seeds=0 if args.quick else 3)
    session = timing.Session(__file__, args, "gcnet registration benchmark", argv=argv, retries=args.retries,
                             packages=["kiss-matcher"], thread_notes=[PIN_NOTE])
    if kiss_matcher is None:
        session.warn("kiss_matcher is not installed (pip install kiss-matcher): KISS-Matcher's rows and targets are left out")
    b = Bench(session, cfg)
    print(f"{runs} timed runs per pair and method after 1 warm-up")

    pairs = load_pairs(args.quick)
    if not pairs:
        print(f"  (no pairs under {timing.SHARED_DATA / 'pairs'}: skipping the end-to-end part)")
    print("end to end (gcnet.register vs KISS-Matcher and Open3D's tutorial recipe, same voxel):", flush=True)
    voxels = {p.name: bench_pair(b, p) for p in pairs}

    print("RANSAC on given correspondences:", flush=True)
    src, tgt, T, _inl = synthetic_correspondences()
    bench_ransac(b, SYNTHETIC, src, tgt, T, 0.05, min_runs=cfg["ransac_min_runs"],
                 max_runs=cfg["ransac_max_runs"], budget_s=cfg["ransac_budget_s"])
    demo = load_mac_demo()
    if demo is None:
        print("  (no correspondences/3dlomatch-mac-demo: skipping it)")
    else:
        bench_ransac(b, "3dlomatch-mac-demo, 1.3 %", *demo, 0.1, min_runs=0, max_runs=0, budget_s=0,
                     seeds=range(cfg["demo_seeds"]), o3d_1m_seeds=cfg["o3d_1m_seeds"])

    e2e_table = timing.comparison_table(b.e2e, ["pair"], direction="ours/peer", peer=O3D_FPFH, impl_header="method",
                                        ratio_header="ours/Open3D", note_header=None,
                                        column_headers=["success", "RRE deg", "RTE m", "IR", "ours/KISS",
                                                        "slowest stage"],
                                        column_align="rrrrrl")
    r_table = timing.comparison_table(b.ransac, ["correspondences"], note_header="settings",
                                      column_headers=["success", "RRE deg", "RTE m", "inliers", "draws"],
                                      column_align="rrrrr")
    voxel_line = ", ".join(f"{n.split('-', 1)[1]} {v * 100:.2f} cm" for n, v in voxels.items())
    method_lines = [
        "- End to end: `gcnet.register` (fpfh-gc, fpfh; defaults) vs KISS-Matcher (`KISSMatcherConfig(voxel)` "
        "defaults, its own `valid` required, no seed: its runs repeat one estimate) and Open3D's global-registration "
        "tutorial recipe (method `open3d-fpfh`, `gcnet.methods.open3d_fpfh`), all at the voxel of "
        f"`gcnet.methods.fpfh.auto_voxel_size` ({voxel_line}); from raw numpy arrays; median of {runs} runs "
        "(seed k in run k) after one warm-up; success RRE < 15 deg and RTE < 0.3 m (LiDAR RTE < 0.5 m, bunny "
        "RRE < 5 deg) over those runs; IR = putative correspondences' inlier ratio at 1.5 voxels. Ratio = ours / "
        "Open3D (< 1: gcnet faster; the inverse of this file's usual peer/ours); ours/KISS likewise.",
        "- RANSAC: on given correspondences (Open3D types built outside the timed region); synthetic = 5,000 "
        "pairs in a 2 m cube, 10 % inliers with 1 cm noise, threshold 5 cm, median of >= 7 runs; MAC 3DLoMatch "
        "demo = 6,614 pairs, 1.3 % inliers, threshold 10 cm, 10 seeds; success RRE < 5 deg and RTE < 10 cm. "
        "Ratio = peer / ours (> 1: gcnet faster); inliers = fraction of the given pairs within the threshold. "
        "Others' CPU per method.",
    ]
    blocks = [e2e_table, "Per-stage medians, ms (gcnet: RegistrationResult.timings; Open3D: the wrapper's stage laps):",
              stage_table(b.e2e)]
    if kiss_matcher is not None:
        blocks += ["KISS-Matcher's per-stage medians, ms (its own timers; wall = the whole timed call):",
                   kiss_stage_table(b.e2e)]
    blocks.append(r_table)
    return session.finish(blocks, verdicts(b) + kiss_verdicts(b, THREADS), method_lines,
                          kept=timing.kept_share(b.e2e + b.ransac), quick=args.quick)


if __name__ == "__main__":
    sys.exit(main())
