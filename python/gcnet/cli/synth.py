"""``gcnet synth``: write synthetic scan pairs with exact ground truth in the PairFolder layout."""

from __future__ import annotations

import json
import time

# Kept here rather than imported from gcnet.data.synthetic: building the parser must not load
# the native extension, or `gcnet --version` could not report a broken one (tests check they match).
KINDS = ("indoor", "lidar", "object")


def run_synth(kind: str, pairs: int, overlap, seed: int, out: str, progress: bool, camera_frames: bool = False) -> int:
    from ..data.synthetic import generate

    start = time.perf_counter()
    folders = generate(kind, pairs, overlap, seed, out, progress=progress, camera_frames=camera_frames)
    seconds = time.perf_counter() - start
    overlaps = [json.loads((folder / "meta.json").read_text())["overlap"] for folder in folders]
    print(
        f"wrote {len(folders)} {kind} pairs to {out} in {seconds:.1f} s ({seconds / len(folders):.2f} s per pair); "
        f"overlap {min(overlaps):.3f}-{max(overlaps):.3f}, mean {sum(overlaps) / len(overlaps):.3f}"
    )
    return 0


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "synth", help="generate synthetic indoor / LiDAR / object scan pairs with exact ground truth"
    )
    parser.add_argument("--kind", choices=KINDS, default="indoor", help="scene and sensor (default: indoor)")
    parser.add_argument("--pairs", type=int, default=10, help="number of pairs (default: 10)")
    parser.add_argument(
        "--overlap", type=float, nargs=2, metavar=("LOW", "HIGH"), default=None,
        help="overlap range: fraction of source points within 1.5 voxels of the target (0.04 for objects) "
        "after the ground truth; e.g. 0.1 0.3 for 3DLoMatch-like pairs (default: indoor 0.3 1, lidar 0 1, object 0.3 1)",
    )
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default: 0)")
    parser.add_argument("--out", required=True, help="folder to write the pair folders into")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--camera-frames", action="store_true",
                        help="indoor: keep both fragments in their cameras' frames (3DMatch's convention) "
                        "instead of putting the source in a random frame")
    parser.set_defaults(
        run=lambda args: run_synth(args.kind, args.pairs, args.overlap, args.seed, args.out, not args.no_progress,
                                   args.camera_frames)
    )
