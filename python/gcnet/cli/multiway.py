"""``gcnet multiway``: many scans into one frame through a pose graph, resumably.

    gcnet multiway SCAN... --out trajectory.log [--merged scene.ply] [--voxel-size V] [--plot graph.png]

The scans in acquisition order (any point format gcnet reads). Written, each atomically:

* ``--out``: the poses in the 3DMatch / Redwood ``.log`` layout: per placed scan i a line
  ``0 i N`` and the 4x4 ``T_0_i`` (scan i's points into scan 0's frame), readable by
  :func:`gcnet.io.read_gt_log`. A scan not connected to scan 0 by trusted edges has no block
  (its pose is not guessed) and is named on stderr;
* ``<out stem>.edges.jsonl`` next to it: one record per registered edge (i, j, the two scans,
  method, settings, converged, score, reason, T_i_j, voxel_size, seconds), appended as each
  edge completes (``records.append_record``: whole lines, a torn last one dropped). A rerun of
  the same command skips the edges recorded and registers the rest; records of another run
  (other scans, method or settings) are refused. ``<out stem>.lock`` keeps a second run out;
* ``--merged``: the placed scans in scan 0's frame, voxelised at ``--voxel-size`` (default: the
  run's working voxel);
* ``--no-refine``: no ICP anywhere (each pair's pose as its global registration gives it, and
  no graph-seeded refinement); the edge records say ``refine: false`` in their settings, so a
  journal of a refined run is not resumed by it;
* ``--plot``: the pose graph (trusted edges green, switched-off ones red) and a top view of the
  merged scene.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

from ..verification import DEFAULT_MIN_SCORE
from . import options
from .register import PLOT_SUFFIXES

LOG_SUFFIXES = (".log", ".txt")


def edges_file(out) -> Path:
    out = Path(out)
    return out.with_name(out.stem + ".edges.jsonl")


def _known_edges(records, scans, method: str, settings: dict, path: Path, arrays, optimizer: str) -> dict:
    """{(i, j): Edge} of the records, after checking each is of this run."""
    from ..multiway.edges import make_edge

    known = {}
    for record in records:
        i, j = record.get("i"), record.get("j")
        if record.get("method") != method or record.get("settings") != settings:
            raise ValueError(f"{path}: the record of edge ({i}, {j}) is of another run (method {record.get('method')}, "
                             f"settings {record.get('settings')}); this run is method {method}, settings {settings}: "
                             "use another --out")
        if not (isinstance(i, int) and isinstance(j, int) and 0 <= i < len(scans) and 0 <= j < len(scans)) or \
                (record.get("source"), record.get("target")) != (scans[j], scans[i]):
            raise ValueError(f"{path}: the record of edge ({i}, {j}) names other scans ({record.get('source')} -> "
                             f"{record.get('target')}): the scan list changed; use another --out")
        known[(i, j)] = make_edge(i, j, record["transformation"], record["score"], record["converged"],
                                  record.get("reason"), record.get("voxel_size"), arrays, optimizer, record["seconds"],
                                  record.get("rivals") or ())
    return known


def run_multiway_command(scans, out, *, method: str = "fpfh-gc", scheduler=None, min_score: float = DEFAULT_MIN_SCORE,
                         optimizer: str = "gtsam", register_options: dict | None = None, merged=None,
                         merged_voxel: float | None = None, plot=None, progress: bool = True,
                         refine_edges: bool = True, ordered: bool = True):
    """The command's work (see the module); returns the MultiwayResult. ``refine_edges``: the
    graph-seeded refinement (:mod:`gcnet.multiway.refine`); ``ordered``: the scans are one
    sensor path in acquisition order (:func:`gcnet.register_multiway`'s). Neither changes an
    edge record, so a rerun with or without them resumes the same journal."""
    from .._pose_files import write_gt_log
    from ..batch import parse_scheduler
    from ..evaluation.records import append_record, json_safe, read_records
    from ..io import write_points
    from ..multiway.register import load_clouds, multiway_options, run_multiway
    from ..multiway.scene import merged_cloud, plot_multiway
    from ..verification import check_min_score

    parse_scheduler(scheduler)  # a bad --scheduler fails before anything is written
    min_score = check_min_score(min_score)
    scans = [str(Path(s).resolve()) for s in scans]
    inputs, arrays = load_clouds(scans)
    pairwise = multiway_options(method, arrays, register_options or {})
    settings = json_safe({**pairwise, "min_score": min_score, "optimizer": optimizer})
    out = Path(out)
    path = edges_file(out)
    with _lock(out):
        known = _known_edges(read_records(path, repair=True), scans, method, settings, path, arrays, optimizer)

        def record(edge) -> None:
            append_record(path, {"name": f"{edge.i}-{edge.j}", "i": edge.i, "j": edge.j, "source": scans[edge.j],
                                 "target": scans[edge.i], "method": method, "settings": settings,
                                 "converged": edge.converged, "score": json_safe(edge.score),
                                 "reason": edge.registration_reason, "transformation": json_safe(edge.pose),
                                 "voxel_size": edge.voxel_size, "seconds": edge.seconds,
                                 "rivals": [json_safe(r) for r in edge.rivals]})

        result = run_multiway(inputs, arrays, "auto", method=method, scheduler=scheduler, min_score=min_score,
                              optimizer=optimizer, progress=progress, rotation_tolerance=5.0,
                              translation_tolerance=None, max_loop_edges=None, options=pairwise, known=known,
                              on_edge=record, refine_edges=refine_edges, ordered=ordered)
        n = len(scans)
        write_gt_log(out, [(0, k, n, result.poses[k]) for k in range(n) if result.placed[k]])
        voxel = merged_voxel or pairwise.get("voxel_size") or float(
            sum(e.voxel_size for e in result.edges if e.voxel_size) / max(1, len(result.edges)))
        scene = merged_cloud(arrays, result, voxel) if (merged or plot) else None
        if merged:
            write_points(merged, scene)
        if plot:
            plot_multiway(plot, result, scene, title=f"gcnet multiway: {n} scans, {int(result.placed.sum())} placed")
    return result


@contextlib.contextmanager
def _lock(out: Path):
    """Hold ``<out stem>.lock`` (an fcntl.flock, as gcnet eval's run.lock) while a run works
    towards ``out``, or fail at once: two runs appending to one edge journal would interleave."""
    from ..errors import GCNetError

    try:
        import fcntl
    except ImportError:  # not POSIX: no lock (two runs on one output are then the user's to avoid)
        yield
        return
    path = out.with_name(out.stem + ".lock")
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise GCNetError(f"{out} is being written by another gcnet multiway (lock {path}): wait for it to end, "
                             "or choose another --out") from None
        yield
    finally:
        os.close(fd)


def run(args) -> int:
    from .outputs import check_outputs
    from .. import io

    check_outputs([("--out", args.out, LOG_SUFFIXES, "pose log"),
                   ("--merged", args.merged, io.WRITABLE_EXTENSIONS, "point cloud"),
                   ("--plot", args.plot, PLOT_SUFFIXES, "picture")],
                  inputs=[(f"scan {k}", s) for k, s in enumerate(args.scans)])
    register_options = options.register_options(args)
    if args.no_refine:
        if args.refine:
            raise ValueError("--refine and --no-refine contradict each other: give one")
        register_options["refine"] = False
    if args.threads:
        register_options["num_threads"] = args.threads
    merged_voxel = register_options.get("voxel_size") if register_options.get("voxel_size") != "auto" else None
    result = run_multiway_command(args.scans, args.out, method=args.method, scheduler=args.scheduler,
                                  min_score=args.min_score, optimizer=args.optimizer,
                                  register_options=register_options, merged=args.merged, merged_voxel=merged_voxel,
                                  plot=args.plot, progress=options.progress(args), refine_edges=not args.no_refine,
                                  ordered=not args.unordered)
    n = len(args.scans)
    print(f"{int(result.placed.sum())} of {n} scans placed; {len(result.used_edges)} edges used, "
          f"{len(result.rejected_edges)} rejected; poses in {args.out}, edges in {edges_file(args.out)}", file=sys.stderr)
    for k, why in sorted(result.unplaced.items()):
        print(f"scan {k} ({args.scans[k]}) not placed: {why}", file=sys.stderr)
    return 0


def add_parser(subparsers) -> None:
    from .batch import add_scheduler

    p = options.add_command(subparsers, "multiway", "register many scans into the first one's frame through a pose "
                                                    "graph (resumable)")
    p.add_argument("scans", nargs="+", metavar="SCAN", help="point files in acquisition order (at least 2)")
    p.add_argument("--out", required=True, metavar="trajectory.log",
                   help="the poses in the 3DMatch/Redwood .log layout (0 i N + the 4x4 of scan i in scan 0's frame); "
                        "the edges go to <stem>.edges.jsonl beside it (re-running resumes)")
    p.add_argument("--merged", default=None, metavar="scene.ply",
                   help="also write the placed scans merged in scan 0's frame, voxelised at --voxel-size (default: not written)")
    p.add_argument("--plot", default=None, metavar="graph.png",
                   help="also write the pose graph (trusted / switched-off edges) and a top view of the merged scene "
                        "(default: no picture)")
    p.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE, metavar="S",
                   help="an edge scoring below S is not a constraint")
    p.add_argument("--optimizer", default="gtsam", choices=("gtsam", "open3d"),
                   help="the pose-graph optimiser: GTSAM (the multiway extra) or Open3D's (the open3d extra)")
    options.add_method_options(p, factories=True)
    p.add_argument("--no-refine", action="store_true",
                   help="no point-to-plane ICP: neither each pair's polish (multiway's default is --refine) nor "
                        "the refinement of the trusted edges from the optimised graph")
    p.add_argument("--unordered", action="store_true",
                   help="the scans are in no particular order (or their path jumps): the steps between consecutive "
                        "scans are no evidence (default: one sensor path in acquisition order)")
    add_scheduler(p)
    options.add_threads(p, help="threads per pair (default: in-process all cores; on Dask cores / tasks per worker)")
    options.add_quiet(p, shows="the progress bar over the edges on stderr")
    p.set_defaults(run=run)
