"""Are the classical methods' poses bit-identical across a refactor?

``record OUT.npz`` registers the shared real pairs and ``--synthetic`` generated pairs (indoor,
LiDAR, object; written beside OUT.npz as a PairFolder, so that ``check`` registers the very same
points even if the generator changed) with ``fpfh-gc``, ``fpfh`` and ``fpfh`` + ICP and stores
every 4x4 pose; ``check OUT.npz`` does it again with the current code and reports, per pair and
method, whether the pose is the same to the last bit. Run ``record`` before a change and
``check`` after it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import gcnet
from gcnet.data import PairFolder, write_pair
from timing import DEFAULT_THREADS, SHARED_DATA

SHARED_PAIRS = SHARED_DATA / "pairs"
METHODS = {"fpfh-gc": {}, "fpfh": {}, "fpfh+icp": {"refine": True}}
KINDS = ("indoor", "lidar", "object")


def _synthetic_folder(poses_file: Path) -> Path:
    return poses_file.with_name(poses_file.stem + "-synthetic-pairs")


def _write_synthetic(folder: Path, count: int) -> None:
    from gcnet.data import synthetic

    for i in range(count):
        kind = KINDS[i % len(KINDS)]
        source, target, T, meta = getattr(synthetic, f"{kind}_pair")(9100 + i)
        write_pair(folder / f"synthetic-{kind}-{9100 + i}", source, target, T, meta)


def _pairs(synthetic_folder: Path):
    roots = [root for root in (SHARED_PAIRS, synthetic_folder) if root.is_dir()]
    for root in roots:
        for pair in PairFolder(root):
            yield pair.metadata["name"], pair.source, pair.target


def _poses(synthetic_folder: Path, threads: int) -> dict[str, np.ndarray]:
    poses = {}
    for name, source, target in _pairs(synthetic_folder):
        for method, options in METHODS.items():
            result = gcnet.register(source, target, method=method.split("+")[0], num_threads=threads, **options)
            poses[f"{name}/{method}"] = result.transformation
        print(f"  {name}", file=sys.stderr, flush=True)
    return poses


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("record", "check"))
    parser.add_argument("file", type=Path)
    parser.add_argument("--synthetic", type=int, default=20, help="synthetic pairs (default 20)")
    parser.add_argument("--threads", type=int, default=DEFAULT_THREADS,
                        help=f"OpenMP threads (default {DEFAULT_THREADS}: $GCNET_BENCH_THREADS, else every core)")
    args = parser.parse_args(argv)
    synthetic_folder = _synthetic_folder(args.file)
    if args.action == "record":
        _write_synthetic(synthetic_folder, args.synthetic)
    poses = _poses(synthetic_folder, args.threads)
    if args.action == "record":
        np.savez(args.file, **poses)
        print(f"recorded {len(poses)} entries to {args.file}")
        return 0
    before = np.load(args.file)
    differing = [key for key in before.files if key not in poses or not np.array_equal(before[key], poses[key])]
    compared = len(before.files)
    print(f"{compared - len(differing)} of {compared} entries bit-identical (gcnet {gcnet.__version__})")
    for key in differing:
        print(f"  differs: {key}")
    return 1 if differing else 0


if __name__ == "__main__":
    raise SystemExit(main())
