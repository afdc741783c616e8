#!/usr/bin/env python
"""Throughput of gcnet.register_many in-process vs on Dask (local:1, local:2) (issue 28).

    python benchmarks/bench_batch.py --work /tmp/bench_batch            # 40 indoor pairs (a few minutes on 2 cores)
    python benchmarks/bench_batch.py --work /tmp/bench_batch --quick    # 4 pairs: checks that it works
    python benchmarks/bench_batch.py --work W --pairs 80 --kind object  # smaller clouds: the overhead shows more

The pairs (``gcnet.data.synthetic``'s indoor rooms, 3DMatch-like, or its objects) are generated
once into ``--work/pairs`` (.npy) and reused. Each configuration registers every pair with
method fpfh-gc and the default options, given as paths (each worker reads its own files):

* in-process: ``scheduler=None``, the pairs one after another on all cores;
* local:N: a LocalCluster of N worker processes (one task each, ``cores // N`` OpenMP threads),
  started before the clock starts (its start-up is timed apart): the run's wall time is what a
  long batch pays per pair.

Reported per configuration: wall time, pairs per second, the mean pair time on its worker
(``info["seconds"]``), the per-task overhead ``(wall * workers - sum of pair times) / pairs``
(the scheduler, the transfers of the results, idle workers at the end) and its share of a
pair's time; the scaling efficiency is ``throughput(local:2) / (2 * throughput(local:1))``.
The poses of every configuration are checked bit-identical to the in-process ones.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

import gcnet
from gcnet._atomic import write_text  # atomic, as every file gcnet writes
from gcnet.data import synthetic


def make_pairs(work: Path, count: int, kind: str) -> list[tuple[str, str]]:
    folder = work / "pairs" / kind
    folder.mkdir(parents=True, exist_ok=True)
    make = {"indoor": synthetic.indoor_pair, "object": synthetic.object_pair}[kind]
    pairs = []
    for seed in range(1, count + 1):
        source, target = folder / f"{seed:04d}-source.npy", folder / f"{seed:04d}-target.npy"
        if not (source.exists() and target.exists()):  # cached: generated once per --work
            s, t, _, _ = make(seed)
            np.save(source, s)
            np.save(target, t)
        pairs.append((str(source), str(target)))
    return pairs


def measure(pairs, scheduler, workers: int, threads: int | None) -> dict:
    started = time.perf_counter()
    results = gcnet.register_many(pairs, scheduler=scheduler, progress=False,
                                  **({"num_threads": threads} if threads else {}))
    wall = time.perf_counter() - started
    seconds = np.array([r.info["seconds"] for r in results])
    overhead = (wall * workers - seconds.sum()) / len(pairs)
    return {"wall_s": wall, "pairs_per_s": len(pairs) / wall, "pair_s": float(seconds.mean()),
            "overhead_per_task_s": float(overhead), "overhead_share": float(overhead / seconds.mean()),
            "converged": int(sum(r.converged for r in results)), "poses": [r.transformation for r in results]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", required=True, type=Path, help="folder for the generated pairs (reused)")
    parser.add_argument("--pairs", type=int, default=40, help="number of pairs (default 40)")
    parser.add_argument("--kind", choices=("indoor", "object"), default="indoor")
    parser.add_argument("--quick", action="store_true", help="4 pairs: a check that it works, not a measurement")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    count = 4 if args.quick else args.pairs
    import distributed

    cores = os.cpu_count() or 1
    pairs = make_pairs(args.work, count, args.kind)
    rows = {"in-process": measure(pairs, None, 1, None)}
    for workers in (1, 2):
        started = time.perf_counter()
        with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=":0") as cluster:
            startup = time.perf_counter() - started
            # the threads local:N gives each worker, on a cluster started outside the clock
            rows[f"local:{workers}"] = dict(measure(pairs, cluster.scheduler_address, workers,
                                                    max(1, cores // workers)), startup_s=startup)
    reference = rows["in-process"]["poses"]
    identical = {name: all(np.array_equal(a, b) for a, b in zip(reference, row.pop("poses")))
                 for name, row in rows.items()}
    efficiency = rows["local:2"]["pairs_per_s"] / (2 * rows["local:1"]["pairs_per_s"])
    print(f"gcnet {gcnet.__version__}, {count} {args.kind} pairs, fpfh-gc, {cores} cores, "
          f"dask {distributed.__version__}")
    print(f"{'config':<11} {'wall s':>8} {'pairs/s':>8} {'pair s':>8} {'overhead/task s':>16} {'overhead %':>10} "
          f"{'start s':>8} {'converged':>9} {'bit-identical':>13}")
    for name, row in rows.items():
        print(f"{name:<11} {row['wall_s']:8.2f} {row['pairs_per_s']:8.3f} {row['pair_s']:8.3f} "
              f"{row['overhead_per_task_s']:16.4f} {100 * row['overhead_share']:10.1f} {row.get('startup_s', 0):8.2f} "
              f"{row['converged']:>9} {str(identical[name]):>13}")
    print(f"scaling efficiency local:2 vs 2 x local:1: {100 * efficiency:.1f} %; "
          f"local:2 vs in-process: {rows['local:2']['pairs_per_s'] / rows['in-process']['pairs_per_s']:.2f}x")
    if args.json:
        write_text(args.json, json.dumps({"pairs": count, "kind": args.kind, "cores": cores, "rows": rows,
                                         "bit_identical": identical, "scaling_efficiency": efficiency},
                                        indent=1) + "\n")
    return 0 if all(identical.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
