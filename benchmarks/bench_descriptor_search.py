"""How fast is the exact descriptor nearest-neighbour search? The voting stage of ``fpfh-gc`` on
the real pairs, and the kernel alone.

* voting: ``gcnet.register(source, target, method="fpfh-gc")`` on each shared 3DMatch pair,
  ``result.timings["voting"]`` (three exact nearest-neighbour searches of the FPFH levels and
  the voting rule), median over ``--runs`` registrations;
* kernel: ``gcnet.matching.nearest_features`` on 5000 x 5000 FPFH-like 33-d rows (three
  histograms of 11 bins summing to 100 each, seeded), median of timing.measure's runs.

It times whatever gcnet is importable (``PYTHONPATH``), so an older build can be timed the same
way for a before/after comparison; ``--check-against FILE.npz`` compares the kernel's indices
and squared distances with ones saved by ``--save FILE.npz`` from another build, bit for bit.
It prints a Markdown block and writes nothing.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import timing

THREADS = timing.threads_from_argv()


def fpfh_like(rng: np.random.Generator, rows: int, bins: int = 11) -> np.ndarray:
    """(rows, 3 bins) float32: three histograms per row, each summing to 100 (as FPFH's)."""
    w = rng.random((rows, 3, bins)) ** 4
    return (100.0 * w / w.sum(axis=2, keepdims=True)).reshape(rows, 3 * bins).astype(np.float32)


def main(argv=None) -> int:
    parser = timing.argument_parser(__doc__, results=False)
    parser.add_argument("--runs", type=int, default=5, help="registrations per pair (default 5)")
    parser.add_argument("--save", type=Path, help="save the kernel's answers to this .npz")
    parser.add_argument("--check-against", type=Path, help="compare the kernel's answers with this .npz")
    args = parser.parse_args(argv)
    timing.apply_threads(args.threads)
    gcnet = timing.import_gcnet()
    from gcnet import matching

    print(f"gcnet {gcnet.__file__}; {timing.machine_line()}; {args.threads} threads")
    rows = []
    for pair in timing.shared_pairs(("3dmatch",)):
        name = pair.metadata["name"]
        times = []
        for _ in range(args.runs + 1):  # the first is a warm-up
            result = gcnet.register(pair.source, pair.target, method="fpfh-gc", num_threads=args.threads)
            times.append(result.timings["voting"])
        voting = statistics.median(times[1:])
        rows.append([name, timing.fmt_ms(voting * 1e3), timing.fmt_ms(min(times[1:]) * 1e3)])
        print(f"  {name}: voting median {voting * 1e3:.1f} ms", flush=True)

    rng = np.random.default_rng(5000)
    queries, refs = fpfh_like(rng, 5000), fpfh_like(rng, 5000)
    kernel = timing.measure(lambda: matching.nearest_features(queries, refs, num_threads=args.threads),
                            min_runs=5, budget_s=2.0)
    indices, distances = kernel.result
    rows.append(["kernel 5000 x 5000 x 33", timing.fmt_ms(kernel.median_ms), timing.fmt_ms(kernel.min_ms)])
    # On a shared machine wall time depends on the others' load; one thread's CPU time much less.
    cpu = []
    for _ in range(5):
        t0 = time.process_time()
        matching.nearest_features(queries, refs, num_threads=1)
        cpu.append(time.process_time() - t0)
    rows.append(["kernel, 1 thread, CPU time", timing.fmt_ms(statistics.median(cpu) * 1e3),
                 timing.fmt_ms(min(cpu) * 1e3)])
    if args.save:
        np.savez(args.save, indices=indices, distances=distances)
    if args.check_against:
        before = np.load(args.check_against)
        same = np.array_equal(before["indices"], indices) and before["distances"].tobytes() == distances.tobytes()
        print(f"  kernel answers bit-identical to {args.check_against}: {same}")
    print()
    print(timing.markdown_table(["input", "median", "min"], rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
