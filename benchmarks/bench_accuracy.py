#!/usr/bin/env python
"""Success per band, side by side: gcnet's fpfh-gc and fpfh against KISS-Matcher and Open3D's FPFH + RANSAC.

Run from anywhere (the package must be importable; nothing is built or installed here)::

    python benchmarks/bench_accuracy.py --work /tmp/gcnet-accuracy    # full run, updates RESULTS.md: 4 x 30
                                                                      # synthetic pairs, 6 real x 3 seeds (about
                                                                      # 12 min on 2 idle cores, 25 when busy)
    python benchmarks/bench_accuracy.py --work /tmp/gcnet-acc-quick --quick --no-write   # 2 pairs a band,
                                                                      # 1 seed (about 1 min idle, 2.5 busy)
    python benchmarks/bench_accuracy.py --work DIR --bands real,indoor-low --methods fpfh-gc,kiss-matcher
    python benchmarks/bench_accuracy.py --work DIR --pairs-per-band 50 --seed 24001 --seeds 3 --threads 2

The plumbing (threads, load monitoring, version header, tables, verdicts, RESULTS.md) is
benchmarks/timing.py. Bands:

* ``real``: the shared real pairs under ``<repo>/../shared/data/pairs`` (``timing.shared_pairs``,
  through ``gcnet.data.PairFolder``), judged as bench_registration judges them
  (``timing.real_pair_rule``: 3DMatch / 3DLoMatch 15 deg / 0.3 m, LiDAR 15 deg / 0.5 m, the bunny
  5 deg / 0.3 m); each pair is run ``--seeds`` times, seed k in run k, for every method;
* synthetic (``gcnet.data.synthetic``), ``--pairs-per-band`` pairs each (30 by default), one run
  each with seed 0: ``indoor`` (``indoor_pair``, overlap 30-100 %), ``indoor-low`` (``indoor_pair``,
  10-30 %), ``lidar`` (``lidar_pair``, its default range), ``object`` (``object_pair``, its default
  30-100 %). Pair i of band b is ``<kind>_pair(pair_seed(--seed, BAND_STREAM[b] * 1,000,000 + i))``
  (``synthetic_seed``): independent streams per band, so that indoor and indoor-low share no room.
  They are judged by gcnet eval's rules (``gcnet.evaluation.records``: ``rule_for`` /
  ``pose_within_rule``): indoor 15 deg / 0.3 m, LiDAR KITTI's 5 deg / 2 m, objects 10 deg and 10 %
  of the object's radius (``object_radius`` of the source cloud).

Methods, all on the same voxel (``gcnet.methods.fpfh.auto_voxel_size(source, target)``, computed once
per pair outside the timed call) and on ``--threads`` threads:

* ``fpfh-gc``, ``fpfh``: ``gcnet.register(method=..., voxel_size=v, seed=k, num_threads=threads)``;
* ``kiss-matcher``: ``kiss_matcher.KISSMatcher(KISSMatcherConfig(v)).estimate`` through
  ``timing.kiss_register``; it takes no seed. It refuses small voxels, so where v < 1 cm (the
  bunny; some synthetic objects, whose 2,048 points in a unit sphere give v of about 1 cm) BOTH
  clouds and v are multiplied by ``timing.kiss_scale(v)`` (v becomes 1 cm) for KISS-Matcher only,
  and its translation is divided by that factor again; the per-band table says in how many runs
  and by up to what factor. Its TBB pool has no thread
  setting: the process is pinned to ``--threads`` CPUs (``os.sched_setaffinity``, see
  ``timing.pin_to_cores``) when it may use more, which then holds for every method;
* ``open3d-fpfh``: Open3D's global-registration tutorial recipe (``gcnet.methods.get_method``), its
  putative-correspondence report (``info["putative_seconds"]``) subtracted from its time.

A run succeeds when the method says converged (gcnet's ``converged``, KISS-Matcher's ``valid``) and the
pose is within the band's rule; "converged precision" is, among the runs that said converged, the
share within the rule. A method that raises on a pair fails that pair (its record keeps the error).
Times are wall-clock per call (median per band), from the raw arrays.

Resumable: each (band, pair, method, seed) is one JSON line in ``--work``/records.jsonl, written with a
single ``os.write`` of the complete line and fsynced; a rerun with the same ``--work`` skips what is
there (a line cut short by a kill is dropped) and generates only the pairs it still needs. The
tables are made from every record of the requested bands, methods, pairs and seeds.

Targets (the issue's): on the real pairs and on each synthetic band, fpfh-gc's success >= KISS-Matcher's
and >= Open3D's; on indoor 10-30 %, fpfh-gc's success >= 40 %.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

import timing

if __name__ == "__main__":
    THREADS = timing.threads_from_argv()  # sets OMP_NUM_THREADS before any OpenMP user loads

import numpy as np

# band -> (synthetic kind, overlap range or None for the kind's default, label); "real": the shared pairs
REAL = "real"
BANDS = {
    REAL: (None, None, "real pairs (shared/data/pairs)"),
    "indoor": ("indoor", (0.3, 1.0), "indoor, overlap 30-100 %"),
    "indoor-low": ("indoor", (0.1, 0.3), "indoor, overlap 10-30 %"),
    "lidar": ("lidar", None, "LiDAR (KITTI-like)"),
    "object": ("object", None, "objects (MVP-RG-like)"),
}
BAND_STREAM = {"indoor": 1, "indoor-low": 2, "lidar": 3, "object": 4}  # seed streams, see synthetic_seed
METHODS = ("fpfh-gc", "fpfh", "kiss-matcher", "open3d-fpfh")
OURS = "fpfh-gc"
PEERS = ("kiss-matcher", "open3d-fpfh")  # the targets' peers
LOW_BAND, LOW_MIN_SUCCESS = "indoor-low", 0.40
DEFAULT_SEED = 24001
DEFAULT_PAIRS, QUICK_PAIRS = 30, 2
DEFAULT_SEEDS, QUICK_SEEDS = 3, 1
SYNTHETIC_RUN_SEED = 0  # the one run of a synthetic pair
RECORDS = "records.jsonl"
MAX_STARTS = 2  # a run that took the process down this many times is recorded as failed


# --------------------------------------------------------------------------------------------
# The journal: one JSON line per (band, pair, method, seed)


def record_key(record: dict) -> tuple[str, str, str, int]:
    """(band, pair name, method, seed): what a record is the result of."""
    return str(record["band"]), str(record["name"]), str(record["method"]), int(record["seed"])


def append_line(path: Path, record: dict) -> None:
    """Append ``record`` to the journal as one whole line (gcnet's own appender,
    ``gcnet.evaluation.records.append_record``: one ``os.write``, then fsync), so that a kill
    leaves whole lines or a cut last line, which ``load_journal`` drops."""
    from gcnet.evaluation.records import append_record

    append_record(path, record)


def load_journal(path: Path) -> tuple[dict[tuple[str, str, str, int], dict], dict[tuple[str, str, str, int], int]]:
    """(the records of ``path`` by ``record_key``, the keys started but never finished -> how many
    times); ({}, {}) when the file does not exist.

    Before each run a ``{"started": true, ...}`` line is written: a key with such lines and no
    record is a run during which the process died (a kill, or a crash inside a peer's native
    code, which no ``except`` catches). A last line without its newline (a run killed while
    writing) is cut off the file, so that appending goes on cleanly; a later record of the same
    key replaces an earlier one.
    """
    from gcnet.evaluation.records import read_records

    done, starts = {}, {}
    for r in read_records(path, repair=True):
        key = record_key(r)
        if r.get("started"):
            starts[key] = starts.get(key, 0) + 1
        else:
            done[key] = r
    return done, {k: n for k, n in starts.items() if k not in done}


def started_line(band: str, name: str, method: str, seed: int) -> dict:
    """The journal line written before a run (see ``load_journal``)."""
    return {"band": band, "name": name, "method": method, "seed": int(seed), "started": True}


def crash_record(band: str, name: str, method: str, seed: int, starts: int) -> dict:
    """The failure recorded for a run that took the process down ``starts`` times (instead of a
    third try: a resumed run must not crash on the same pair for ever)."""
    return {"band": band, "name": name, "method": method, "seed": int(seed), "converged": False, "correct": None,
            "success": False, "rre": None, "rte": None, "seconds": None,
            "error": f"the process died during this run {starts} times (a crash in the method, or killed)"}


def missing(done: dict, band: str, name: str, methods: Iterable[str], seeds: Iterable[int]) -> list[tuple[str, int]]:
    """The (method, seed) runs of pair ``name`` in ``band`` that the journal ``done`` lacks, in order."""
    return [(m, s) for m in methods for s in seeds if (band, name, m, s) not in done]


def synthetic_seed(seed: int, band: str, index: int) -> int:
    """The generator seed of pair ``index`` of synthetic ``band`` for ``--seed`` ``seed``."""
    from gcnet.data.synthetic import pair_seed

    return pair_seed(seed, BAND_STREAM[band] * 1_000_000 + index)


# --------------------------------------------------------------------------------------------
# Inputs


@dataclass
class Case:
    """One pair of one band: (N, 3) / (M, 3) clouds in their own frames, float32 or float64."""

    band: str
    name: str
    source: np.ndarray
    target: np.ndarray
    T: np.ndarray  # float64 (4, 4) ground-truth T_target_source
    rule: str  # "real" (timing.real_pair_rule) or a gcnet.evaluation.records rule
    meta: dict


def real_cases(band: str = REAL) -> Iterator[Case]:
    for p in timing.shared_pairs():
        name = p.metadata["name"]
        if timing.real_pair_rule(name) is not None:
            yield Case(band, name, p.source, p.target, np.asarray(p.T_target_source, np.float64), "real",
                       {"name": name})


def synthetic_name(band: str, seed: int, index: int) -> str:
    return f"{band}-s{seed}-{index:05d}"


def synthetic_case(band: str, seed: int, index: int) -> Case:
    from gcnet.data import synthetic
    from gcnet.evaluation.records import rule_for

    kind, overlap, _label = BANDS[band]
    fn = {"indoor": synthetic.indoor_pair, "lidar": synthetic.lidar_pair, "object": synthetic.object_pair}[kind]
    pair_seed = synthetic_seed(seed, band, index)
    source, target, T, meta = fn(pair_seed) if overlap is None else fn(pair_seed, overlap)
    meta = {k: meta[k] for k in ("kind", "seed", "overlap", "source_points", "target_points") if k in meta}
    return Case(band, synthetic_name(band, seed, index), source, target, T, rule_for(meta), meta)


# --------------------------------------------------------------------------------------------
# One run of one method


def within_rule(case: Case, rre: float, rte: float) -> bool:
    """Whether errors (degrees, metres) meet ``case``'s rule."""
    if case.rule == "real":
        _kind, max_rre, max_rte = timing.real_pair_rule(case.name)
        return bool(rre < max_rre and rte < max_rte)
    from gcnet.evaluation.records import object_radius, pose_within_rule

    radius = object_radius(case.source) if case.rule == "object" else None
    return pose_within_rule(case.rule, rre, rte, radius=radius)


def call_method(method: str, case: Case, voxel: float, seed: int, threads: int) -> tuple[np.ndarray, bool, float, dict]:
    """(T_target_source (4, 4), converged, seconds to subtract from the wall time, extras) of one run."""
    if method in ("fpfh-gc", "fpfh"):
        import gcnet

        r = gcnet.register(case.source, case.target, method=method, voxel_size=voxel, seed=seed, num_threads=threads)
        return r.transformation, bool(r.converged), 0.0, {}
    if method == "kiss-matcher":
        out = timing.kiss_register(case.source, case.target, voxel)
        return out.transformation, out.valid, 0.0, {"kiss_scale": out.scale}
    if method == "open3d-fpfh":
        from gcnet.methods import get_method

        r = get_method("open3d-fpfh", voxel_size=voxel, seed=seed, num_threads=threads)(case.source, case.target)
        return r.transformation, bool(r.converged), float(r.info.get("putative_seconds", 0.0)), {}
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def run_one(session, case: Case, method: str, seed: int, voxel: float, threads: int) -> dict:
    """The record of one run; an exception is the pair's failure, its text kept in ``error``."""
    from gcnet.evaluation.metrics import transformation_errors

    record = {"band": case.band, "name": case.name, "method": method, "seed": int(seed), "rule": case.rule,
              "voxel": float(voxel), "threads": int(threads), "converged": False, "correct": None, "success": False,
              "rre": None, "rte": None, "seconds": None, "error": None, "meta": case.meta}

    def attempt():
        t0 = time.perf_counter()
        out = call_method(method, case, voxel, seed, threads)
        return timing.Timing([time.perf_counter() - t0 - out[2]], out)

    try:
        sample = session.load.run(attempt)
    except Exception as exc:  # any failure of a method is that pair's failure
        record["error"] = f"{type(exc).__name__}: {exc}"
        return record
    T, converged, _sub, extras = sample.timing.result
    record.update(extras, seconds=sample.timing.times[0], converged=converged)
    T = np.asarray(T, dtype=np.float64)
    if not np.isfinite(T).all():
        record["error"] = "non-finite pose"
        return record
    rre, rte = transformation_errors(T, case.T)
    correct = within_rule(case, float(rre), float(rte))
    record.update(rre=float(rre), rte=float(rte), correct=correct, success=bool(converged and correct))
    return record


# --------------------------------------------------------------------------------------------
# Tables and verdicts


@dataclass
class Tally:
    """One method on one band, from its records."""

    runs: int
    successes: int
    converged: int
    converged_correct: int
    errors: int
    median_ms: float
    scaled: int = 0  # KISS-Matcher runs whose clouds were scaled up (voxel < 1 cm)
    max_scale: float = 1.0

    @property
    def rate(self) -> float:
        return self.successes / self.runs if self.runs else float("nan")

    @property
    def precision(self) -> float:
        return self.converged_correct / self.converged if self.converged else float("nan")


def tally(records: list[dict]) -> Tally:
    times = [r["seconds"] for r in records if r.get("seconds") is not None]
    return Tally(
        runs=len(records), successes=sum(bool(r["success"]) for r in records),
        converged=sum(bool(r["converged"]) for r in records),
        converged_correct=sum(bool(r["converged"]) and bool(r["correct"]) for r in records),
        errors=sum(r.get("error") is not None for r in records),
        median_ms=statistics.median(times) * 1e3 if times else float("nan"),
        scaled=sum(r.get("kiss_scale", 1.0) != 1.0 for r in records),
        max_scale=max([r.get("kiss_scale", 1.0) for r in records], default=1.0))


def fmt_pct(x: float) -> str:
    return "-" if x != x else f"{x:.0%}"


def band_table(tallies: dict[str, Tally]) -> str:
    rows = []
    for method, t in tallies.items():
        note = ""
        if t.scaled:
            note = f"voxel < 1 cm in {t.scaled}/{t.runs} runs: both clouds scaled up (up to x{t.max_scale:.2f})"
        rows.append([method, fmt_pct(t.rate), f"{t.successes}/{t.runs}", fmt_pct(t.precision),
                     f"{t.converged_correct}/{t.converged}", timing.fmt_ms(t.median_ms) if t.median_ms == t.median_ms
                     else "-", str(t.errors), note])
    return timing.markdown_table(["method", "success", "count", "converged precision", "right/converged",
                                  "median ms", "failed", "note"], rows, align="lrrrrrrl")


def verdicts(tallies: dict[str, dict[str, Tally]]) -> list[timing.Verdict]:
    out = []
    for band, by_method in tallies.items():
        ours = by_method.get(OURS)
        if ours is None or not ours.runs:
            continue
        label = BANDS[band][2]
        for peer in PEERS:
            t = by_method.get(peer)
            if t is None or not t.runs:
                continue
            out.append(timing.Verdict(f"fpfh-gc's success >= {peer}'s", label,
                                      f"{fmt_pct(ours.rate)} ({ours.successes}/{ours.runs}) vs {fmt_pct(t.rate)} "
                                      f"({t.successes}/{t.runs})", f">= {peer}'s", ours.rate >= t.rate))
        if band == LOW_BAND:
            out.append(timing.Verdict("fpfh-gc's success on indoor 10-30 % overlap", label,
                                      f"{fmt_pct(ours.rate)} ({ours.successes}/{ours.runs})",
                                      f">= {LOW_MIN_SUCCESS:.0%}", ours.rate >= LOW_MIN_SUCCESS))
    return out


# --------------------------------------------------------------------------------------------


def comma_list(allowed: Iterable[str]) -> Callable[[str], list[str]]:
    allowed = list(allowed)

    def parse(text: str) -> list[str]:
        items = [x.strip() for x in text.split(",") if x.strip()]
        bad = [x for x in items if x not in allowed]
        if bad or not items:
            import argparse

            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {', '.join(allowed)}; got {text!r}")
        return list(dict.fromkeys(items))

    return parse


def parse_args(argv=None):
    ap = timing.argument_parser(__doc__, quick=f"{QUICK_PAIRS} synthetic pairs a band and {QUICK_SEEDS} seed on the real "
                                "pairs (unless --pairs-per-band / --seeds say otherwise)")
    ap.add_argument("--work", type=Path, required=True, metavar="DIR",
                    help=f"folder of the resumable journal ({RECORDS}); a rerun skips the runs it holds")
    ap.add_argument("--bands", type=comma_list(BANDS), default=list(BANDS), metavar="LIST",
                    help=f"bands to run, comma-separated (default all: {','.join(BANDS)})")
    ap.add_argument("--methods", type=comma_list(METHODS), default=list(METHODS), metavar="LIST",
                    help=f"methods, comma-separated (default all: {','.join(METHODS)})")
    ap.add_argument("--pairs-per-band", type=timing._positive_int, default=None, metavar="N",
                    help=f"synthetic pairs per band (default {DEFAULT_PAIRS}, --quick {QUICK_PAIRS})")
    ap.add_argument("--seeds", type=timing._positive_int, default=None, metavar="N",
                    help=f"runs per real pair and method, seed k in run k (default {DEFAULT_SEEDS}, --quick {QUICK_SEEDS})")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, metavar="S",
                    help=f"seed of the synthetic pairs (default {DEFAULT_SEED}); pick fresh ones, not design seeds")
    args = ap.parse_args(argv)
    if args.seed < 0:
        ap.error(f"--seed must be >= 0, got {args.seed}")
    args.pairs_per_band = args.pairs_per_band or (QUICK_PAIRS if args.quick else DEFAULT_PAIRS)
    args.seeds = args.seeds or (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)
    return args


def cases_of(band: str, args, done: dict, seeds: list[int]) -> Iterator[tuple[Case | None, str, list[tuple[str, int]]]]:
    """(case or None when nothing is left to run, pair name, runs left) for each pair of ``band``."""
    if band == REAL:
        for case in real_cases():
            yield case, case.name, missing(done, band, case.name, args.methods, seeds)
        return
    for i in range(args.pairs_per_band):
        name = synthetic_name(band, args.seed, i)
        todo = missing(done, band, name, args.methods, [SYNTHETIC_RUN_SEED])
        yield (synthetic_case(band, args.seed, i) if todo else None), name, todo


def main(argv=None) -> int:
    args = parse_args(argv)
    threads = args.threads
    pin = timing.pin_to_cores(threads)  # before any TBB pool exists: KISS-Matcher's only thread cap
    timing.import_gcnet()
    if "open3d-fpfh" in args.methods:
        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    from gcnet.methods.fpfh import auto_voxel_size

    session = timing.Session(__file__, args, "gcnet accuracy per band", argv=argv, packages=["kiss-matcher"],
                             thread_notes=[pin])
    if "kiss-matcher" in args.methods:
        try:
            import kiss_matcher  # noqa: F401
        except ImportError:
            session.warn("kiss_matcher is not installed (pip install kiss-matcher): its runs fail with ImportError")
    args.work.mkdir(parents=True, exist_ok=True)
    journal = args.work / RECORDS
    done, unfinished = load_journal(journal)
    print(f"journal {journal}: {len(done)} records already there"
          + (f", {len(unfinished)} runs started and never finished (retried once, then failed)" if unfinished else ""),
          flush=True)
    other_threads = sorted({r["threads"] for r in done.values() if r.get("threads") != threads})
    if other_threads:
        session.warn(f"the journal holds runs made at {other_threads} threads, not {threads}: their times are mixed in")
    real_seeds = list(range(args.seeds))
    names: dict[str, list[str]] = {}
    for band in args.bands:
        print(f"{BANDS[band][2]}:", flush=True)
        names[band] = []
        seeds = real_seeds if band == REAL else [SYNTHETIC_RUN_SEED]
        skipped = 0
        for case, name, todo in cases_of(band, args, done, seeds):
            names[band].append(name)
            if not todo:
                skipped += 1
                continue
            voxel = auto_voxel_size(case.source, case.target)
            line = []
            for method, seed in todo:
                starts = unfinished.get((band, name, method, seed), 0)
                if starts >= MAX_STARTS:
                    record = crash_record(band, name, method, seed, starts)
                else:
                    append_line(journal, started_line(band, name, method, seed))
                    record = run_one(session, case, method, seed, voxel, threads)
                append_line(journal, record)
                done[record_key(record)] = record
                line.append(f"{method}{'' if band != REAL else f'/s{seed}'} "
                            + ("ok" if record["success"] else ("ERR" if record["error"] else "x")))
            print(f"  {name} (voxel {voxel * 100:.2f} cm): " + ", ".join(line), flush=True)
        if skipped:
            print(f"  ({skipped} pairs already done in the journal)", flush=True)
    tallies: dict[str, dict[str, Tally]] = {}
    blocks: list[str] = []
    for band in args.bands:
        seeds = real_seeds if band == REAL else [SYNTHETIC_RUN_SEED]
        tallies[band] = {m: tally([done[(band, n, m, s)] for n in names[band] for s in seeds if (band, n, m, s) in done])
                         for m in args.methods}
        n_pairs = len(names[band])
        blocks += [f"{BANDS[band][2]}: {n_pairs} pairs" + (f" x {len(seeds)} seed(s)" if band == REAL else ""),
                   band_table(tallies[band])]
    summary = [[BANDS[b][2]] + [f"{fmt_pct(tallies[b][m].rate)} ({tallies[b][m].successes}/{tallies[b][m].runs})"
                                 for m in args.methods] for b in args.bands]
    blocks.insert(0, "Success per band, side by side:\n\n"
                  + timing.markdown_table(["band", *args.methods], summary, align="l" + "r" * len(args.methods)))
    method_lines = [
        f"- Bands: real = the shared pairs, seeds {real_seeds} (seed k in run k, every method), judged as "
        "bench_registration does; synthetic = gcnet.data.synthetic from --seed "
        f"{args.seed}, {args.pairs_per_band} pairs a band (pair i of band b: pair_seed(seed, stream_b * 10^6 + i)), "
        "judged by gcnet eval's rules (indoor 15 deg / 0.3 m; LiDAR 5 deg / 2 m; objects 10 deg / 10 % of the radius)",
        f"- Methods: {', '.join(args.methods)}, all at gcnet's auto voxel; success = converged (gcnet's flag, KISS-Matcher's "
        "`valid`) and within the rule; converged precision = right / converged; KISS-Matcher below a 1 cm voxel: both "
        "clouds scaled up to a 1 cm voxel, its translation scaled back; times are wall-clock per call from raw arrays",
        f"- CPU: {timing.cpu_model()}, widest SIMD {timing.widest_simd()}",
        f"- Journal: {journal} ({len(done)} records; runs made before this invocation are counted, not re-timed)",
    ]
    return session.finish(blocks, verdicts(tallies), method_lines, quick=args.quick)


if __name__ == "__main__":
    sys.exit(main())
