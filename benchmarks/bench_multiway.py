#!/usr/bin/env python
"""Multiway registration on synthetic sequences: gcnet multiway vs chained pairs vs Open3D's multiway tutorial (issue 29).

    python benchmarks/bench_multiway.py --work /tmp/bench-multiway                 # 10 indoor + 5 street sequences
    python benchmarks/bench_multiway.py --work /tmp/bench-multiway-q --quick --no-write   # 1 + 1: checks that it runs
    python benchmarks/bench_multiway.py --work W --indoor 20 --street 10 --scans 16 --seed 29500
    python benchmarks/bench_multiway.py --work W --seed 29900 --street-seed 29950 --open3d-only   # the peer first,
    python benchmarks/bench_multiway.py --work W --seed 29900 --street-seed 29950 \
        --peer-journal W/journal-open3d-12.jsonl                                    # then gcnet on the same scans

Sequences come from :mod:`gcnet.data.sequences` on fresh seeds (``--seed`` + k, never a test's
seed): indoor loops of a depth camera through a room, and drives along a street, each of
``--scans`` scans with exact poses. Per sequence, on the same scans:

* **gcnet multiway**: ``gcnet.register_multiway`` with its defaults (fpfh-gc, edges "auto",
  GTSAM with a Cauchy kernel); its edges are also re-solved with ``optimizer="open3d"``
  (Open3D's line process) to pick the optimiser by measurement;
* **gcnet chained**: the (i, i+1) poses of that run (the same registrations) chained along
  the sequence, every pair taken as it came (what a user without a pose graph does);
* **Open3D multiway tutorial**: the pipeline of Open3D's "Multiway registration" tutorial
  (every pair; odometry edges certain, the others uncertain; ``PoseGraph``,
  ``global_optimization`` with ``GlobalOptimizationLevenbergMarquardt``, its line process,
  ``edge_prune_threshold`` 0.25, reference node 0), with Open3D's FPFH + RANSAC of its global
  registration tutorial then point-to-plane ICP as each pair's registration (the tutorial's
  identity-started ICP cannot take 30 degree turns), at the voxel gcnet's auto voxel gives,
  ``open3d.utility.set_max_threads``.

Scored with :func:`gcnet.evaluation.trajectory.trajectory_errors` (no alignment; scan 0 fixes
the frame): ATE, share of scans 1..n-1 placed within 15 deg / 0.3 m (street 5 deg / 2 m).
Results go to a resumable journal in ``--work`` (one JSON line per sequence) and the
"Multiway registration" section of RESULTS.md.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import timing

THREADS = timing.threads_from_argv()

import numpy as np


def chain(n: int, edges) -> np.ndarray:
    """T_0_i from the registered (i, i+1) edges as their registrations gave them (the pairwise
    pose, not the graph-seeded refinement's); NaN from the first missing one on."""
    by_pair = {(e.i, e.j): e.pose if e.pairwise_pose is None else e.pairwise_pose for e in edges if not e.graph}
    poses = np.full((n, 4, 4), np.nan)
    poses[0] = np.eye(4)
    for i in range(n - 1):
        T = by_pair.get((i, i + 1))
        poses[i + 1] = poses[i] @ T if T is not None else np.nan
    return poses


def open3d_tutorial(clouds, voxel: float, seed: int) -> tuple[np.ndarray, float]:
    """Open3D's multiway tutorial pipeline (see the module); (poses T_0_i, seconds)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    started = time.perf_counter()
    o3d.utility.random.seed(seed)
    down, features = [], []
    for c in clouds:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(c, dtype=np.float64)))
        pcd = pcd.voxel_down_sample(voxel)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        down.append(pcd)
        features.append(reg.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)))
    n, threshold = len(clouds), 1.5 * voxel
    graph = reg.PoseGraph()
    odometry = np.eye(4)
    graph.nodes.append(reg.PoseGraphNode(odometry))
    for source_id in range(n):
        for target_id in range(source_id + 1, n):
            source, target = down[source_id], down[target_id]
            ransac = reg.registration_ransac_based_on_feature_matching(
                source, target, features[source_id], features[target_id], True, threshold,
                reg.TransformationEstimationPointToPoint(False), 3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(threshold)],
                reg.RANSACConvergenceCriteria(100000, 0.999))
            icp = reg.registration_icp(source, target, threshold, ransac.transformation,
                                       reg.TransformationEstimationPointToPlane())
            T = np.asarray(icp.transformation)  # T_target_source
            information = reg.get_information_matrix_from_point_clouds(source, target, threshold, T)
            if target_id == source_id + 1:  # odometry case, as the tutorial
                odometry = T @ odometry
                graph.nodes.append(reg.PoseGraphNode(np.linalg.inv(odometry)))
                graph.edges.append(reg.PoseGraphEdge(source_id, target_id, T, information, uncertain=False))
            else:  # loop closure case
                graph.edges.append(reg.PoseGraphEdge(source_id, target_id, T, information, uncertain=True))
    option = reg.GlobalOptimizationOption(max_correspondence_distance=threshold, edge_prune_threshold=0.25,
                                          reference_node=0)
    reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                            reg.GlobalOptimizationConvergenceCriteria(), option)
    # the tutorial's node pose maps node i into the frame of node 0 (its reference)
    poses = np.stack([np.asarray(node.pose) for node in graph.nodes])
    poses = np.linalg.inv(poses[0]) @ poses
    return poses, time.perf_counter() - started


def measure_sequence(kind: str, seed: int, scans: int, peer: dict | None = None) -> dict:
    import gcnet
    from gcnet.data.sequences import SEQUENCE_FUNCTIONS
    from gcnet.evaluation.trajectory import trajectory_errors
    from gcnet.methods.fpfh import auto_voxel_size
    from gcnet.multiway import solve_multiway
    from gcnet.multiway.edges import make_edge
    from gcnet.multiway.register import refine_and_solve

    sequence = SEQUENCE_FUNCTIONS[kind](seed, scans)
    clouds = [c.astype(np.float64) for c in sequence.clouds]
    record = {"name": f"{kind}-{seed}", "kind": kind, "seed": seed, "scans": scans,
              "points": int(sum(len(c) for c in clouds))}

    def score(poses) -> dict:
        return trajectory_errors(poses, sequence.poses, kind).to_dict()

    started = time.perf_counter()
    result = gcnet.register_multiway(clouds, progress=False, num_threads=THREADS)
    wall = time.perf_counter() - started
    record["multiway"] = {**score(result.poses), "seconds": wall, "timings": result.timings,
                          "edges": len(result.edges), "rejected": len(result.rejected_edges),
                          "rejected_disagreeing": sum("disagrees" in (e.reason or "") for e in result.rejected_edges),
                          "refined": result.refined, "graph_edges": result.graph_edges,
                          "confirmed_candidates": [[e.i, e.j] for e in result.edges if e.candidate and e.status == "used"],
                          "unplaced": {str(k): v for k, v in result.unplaced.items()}}
    record["chained"] = score(chain(scans, result.edges))
    # the same registrations, solved and refined with Open3D's optimiser (its information in frame i)
    edges = [make_edge(e.i, e.j, e.pose if e.pairwise_pose is None else e.pairwise_pose, e.score, e.converged,
                       e.registration_reason, e.voxel_size, clouds, "open3d", rivals=e.rivals)
             for e in result.edges if not e.graph]
    started = time.perf_counter()
    other = solve_multiway(scans, edges, optimizer="open3d")
    other = refine_and_solve(clouds, edges, other, min_score=other.min_score, optimizer="open3d",
                             rotation_tolerance=other.tolerance[0], translation_tolerance=None, timings={},
                             num_threads=THREADS)
    record["multiway_open3d_optimizer"] = {**score(other.poses), "optimisation_seconds": time.perf_counter() - started}
    record["multiway"]["optimisation_seconds"] = result.timings["optimisation"]
    voxel = float(np.median([e.voxel_size for e in result.edges if e.voxel_size]) if result.edges else
                  auto_voxel_size(clouds[0], clouds[1]))
    if peer is not None and abs(peer["voxel"] - voxel) <= 1e-9 * voxel:
        record["open3d"] = {**peer, "from_journal": True}  # the same scans, voxel and seed: the same pipeline
    else:
        poses, seconds = open3d_tutorial(clouds, voxel, seed)
        record["open3d"] = {**score(poses), "seconds": seconds, "voxel": voxel}
    return record


def measure_open3d(kind: str, seed: int, scans: int) -> dict:
    """Only Open3D's tutorial on one sequence, at the common voxel a multiway run uses: a record
    for ``--peer-journal`` (its "open3d" part is what :func:`measure_sequence` would write)."""
    from gcnet.data.sequences import SEQUENCE_FUNCTIONS
    from gcnet.evaluation.trajectory import trajectory_errors
    from gcnet.multiway.edges import common_voxel_size

    sequence = SEQUENCE_FUNCTIONS[kind](seed, scans)
    clouds = [c.astype(np.float64) for c in sequence.clouds]
    voxel = common_voxel_size(clouds)
    poses, seconds = open3d_tutorial(clouds, voxel, seed)
    return {"name": f"{kind}-{seed}", "kind": kind, "seed": seed, "scans": scans,
            "open3d": {**trajectory_errors(poses, sequence.poses, kind).to_dict(), "seconds": seconds, "voxel": voxel}}


def _mean(values) -> float:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def report(records: list[dict]) -> str:
    lines = []
    rows = []
    for kind in ("indoor", "street"):
        group = [r for r in records if r["kind"] == kind]
        if not group:
            continue
        for key, label in (("multiway", "gcnet multiway (GTSAM)"), ("multiway_open3d_optimizer",
                                                                     "gcnet multiway, Open3D optimiser"),
                           ("chained", "gcnet chained (i, i+1)"), ("open3d", "Open3D multiway tutorial")):
            placed = sum(r[key]["within"] for r in group) / sum(r["scans"] - 1 for r in group)
            share_placed = sum(r[key]["placed"] for r in group) / sum(r["scans"] - 1 for r in group)
            ate = [np.nan if r[key]["ate_translation"] is None else r[key]["ate_translation"] for r in group]
            worst = max((a for a in ate if np.isfinite(a)), default=float("nan"))
            rows.append([kind, str(len(group)), label, f"{100 * placed:.1f} %", f"{100 * share_placed:.1f} %",
                         f"{_mean(ate):.3f}", f"{np.nanmedian(ate):.3f}", f"{worst:.3f}",
                         f"{_mean([r[key]['ate_rotation'] for r in group]):.2f}",
                         f"{_mean([r[key].get('seconds') for r in group]):.1f}" if key in ("multiway", "open3d") else "-"])
    lines.append(timing.markdown_table(
        ["kind", "sequences", "method", "placed within rule", "placed at all", "ATE m (mean)", "ATE m (median)",
         "ATE m (worst)", "ATE deg (mean)", "s / sequence"], rows))
    for kind in ("indoor", "street"):
        group = [r for r in records if r["kind"] == kind]
        if not group:
            continue
        t = [r["multiway"]["timings"] for r in group]
        total = _mean([x["total"] for x in t])
        lines.append("")
        lines.append(f"Time of a {group[0]['scans']}-scan {kind} multiway run (mean of {len(group)}): "
                     f"{total:.1f} s; pairwise registration {100 * _mean([x['pairwise'] / x['total'] for x in t]):.1f} %, "
                     f"information matrices {100 * _mean([x['information'] / x['total'] for x in t]):.1f} %, "
                     f"candidates {100 * _mean([x.get('candidates', 0.0) / x['total'] for x in t]):.1f} % "
                     f"({_mean([x.get('candidates', 0.0) for x in t]):.2f} s; confirmed candidate edges "
                     f"{sum(len(r['multiway'].get('confirmed_candidates', [])) for r in group)} in "
                     f"{sum(bool(r['multiway'].get('confirmed_candidates')) for r in group)} runs), "
                     f"graph-seeded refinement {100 * _mean([x.get('refinement', 0.0) / x['total'] for x in t]):.1f} % "
                     f"({_mean([x.get('refinement', 0.0) for x in t]):.2f} s), "
                     f"optimisation (GTSAM, every solve, with edge switching) "
                     f"{100 * _mean([x['optimisation'] / x['total'] for x in t]):.2f} %"
                     f" ({_mean([x['optimisation'] for x in t]):.3f} s, at most "
                     f"{100 * max(x['optimisation'] / x['total'] for x in t):.2f} %); edges per run "
                     f"{_mean([r['multiway']['edges'] for r in group]):.1f} (of them graph-seeded "
                     f"{_mean([r['multiway'].get('graph_edges', 0) for r in group]):.1f}; registered edges refined "
                     f"{_mean([r['multiway'].get('refined', 0) for r in group]):.1f}), switched off for disagreeing "
                     f"{_mean([r['multiway']['rejected_disagreeing'] for r in group]):.1f}. Open3D's optimiser on the "
                     f"same registrations (both solves and the refinement): "
                     f"{_mean([r['multiway_open3d_optimizer']['optimisation_seconds'] for r in group]):.3f} s.")
    peer = [r["name"] for r in records if r["open3d"].get("from_journal")]
    if peer:
        lines.append("")
        lines.append(f"The Open3D tutorial's figures of {len(peer)} sequences come from the earlier journal given "
                     "(--peer-journal: same scans, voxel and seed; its times are that run's).")
    return "\n".join(lines)


def main() -> int:
    parser = timing.argument_parser(__doc__, quick="1 indoor and 1 street sequence of 9 scans: checks that it runs")
    parser.add_argument("--work", type=Path, required=True, help="folder for the resumable journal")
    parser.add_argument("--indoor", type=int, default=10, help="indoor sequences (default 10)")
    parser.add_argument("--street", type=int, default=5, help="street sequences (default 5)")
    parser.add_argument("--scans", type=int, default=12, help="scans per sequence (default 12)")
    parser.add_argument("--seed", type=int, default=29000, help="first seed (default 29000: no test uses these)")
    parser.add_argument("--street-seed", type=int, default=None,
                        help="first street seed (default --seed + 100)")
    parser.add_argument("--open3d-only", action="store_true",
                        help="run only Open3D's tutorial pipeline (at gcnet's common voxel) and journal it in "
                             "journal-open3d-SCANS.jsonl, for a later run's --peer-journal: it does not depend on "
                             "gcnet's multiway code, so it can run before that code is final")
    parser.add_argument("--peer-journal", type=Path, default=None,
                        help="an earlier journal of the same seeds and scans: its Open3D tutorial records are taken "
                             "where the voxel is the same (that pipeline does not depend on gcnet's changes)")
    args = parser.parse_args()
    if args.quick:
        args.indoor, args.street, args.scans = 1, 1, 9
    timing.import_gcnet()
    import open3d as o3d  # noqa: F401  (imported before the thread caps, so they apply)

    applied = timing.apply_threads(args.threads)
    from gcnet.evaluation.records import append_record, json_safe, read_records

    args.work.mkdir(parents=True, exist_ok=True)
    journal = args.work / f"journal-{'open3d-' if args.open3d_only else ''}{args.scans}.jsonl"
    done = {r["name"]: r for r in read_records(journal, repair=True)}
    peers = {r["name"]: r["open3d"] for r in read_records(args.peer_journal)} if args.peer_journal else {}
    street_seed = args.seed + 100 if args.street_seed is None else args.street_seed
    todo = [("indoor", args.seed + k) for k in range(args.indoor)] + \
           [("street", street_seed + k) for k in range(args.street)]
    for kind, seed in todo:
        if f"{kind}-{seed}" in done:
            continue
        if args.open3d_only:
            record = json_safe(measure_open3d(kind, seed, args.scans))
            append_record(journal, record)
            print(f"{record['name']}: open3d journalled ({record['open3d']['seconds']:.1f} s)", flush=True)
            continue
        if args.peer_journal and f"{kind}-{seed}" not in peers:  # an --open3d-only run may still be writing it
            peers = {r["name"]: r["open3d"] for r in read_records(args.peer_journal)}
        record = measure_sequence(kind, seed, args.scans, peers.get(f"{kind}-{seed}"))
        record = json_safe(record)  # a NaN (an error over no placed scan) is null in the journal
        append_record(journal, record)
        done[record["name"]] = record
        m, c, o = record["multiway"], record["chained"], record["open3d"]
        def ate(part: dict) -> str:
            return "-" if part["ate_translation"] is None else f"{part['ate_translation']:.3f}"

        print(f"{record['name']}: multiway {m['within']}/{args.scans - 1} ATE {ate(m)} m "
              f"({m['seconds']:.1f} s) | chained {c['within']} ATE {ate(c)} | open3d {o['within']} "
              f"ATE {ate(o)} ({o['seconds']:.1f} s)", flush=True)
    if args.open3d_only:
        return 0
    records = [done[f"{k}-{s}"] for k, s in todo]
    body = (f"{timing.today()}, {timing.machine_line()}, {args.threads} threads ({'; '.join(applied)}), "
            f"a shared machine (other agents' jobs ran beside it: times are upper bounds). Fresh seeds "
            f"{args.seed}.. (indoor) and {street_seed}.. (street), "
            f"{args.scans} scans each; "
            f"`python benchmarks/bench_multiway.py --work DIR`.\n\n" + report(records))
    print(body)
    if not args.no_write:
        timing.update_results(args.results, "Multiway registration (issue 29)", body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
