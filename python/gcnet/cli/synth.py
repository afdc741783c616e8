"""``gcnet synth``: write synthetic scan pairs with exact ground truth in the PairFolder layout."""

from __future__ import annotations

import json
import time

from . import options

# Read from gcnet.data.synthetic when first needed: importing it loads the native extension,
# which building the parser must not (`gcnet --version` reports a broken one).
KINDS = options.LazyChoices("gcnet.data.synthetic", "KINDS")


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
    p = options.add_command(subparsers, "synth",
                            "generate synthetic indoor / LiDAR / object scan pairs with exact ground truth")
    p.add_argument("--kind", choices=KINDS, default="indoor", metavar="KIND",
                   help="scene and sensor: %(choices)s")
    p.add_argument("--pairs", type=int, default=10, metavar="N", help="number of pairs")
    p.add_argument(
        "--overlap", type=float, nargs=2, metavar=("LOW", "HIGH"), default=None,
        help="overlap range: fraction of source points within 1.5 voxels of the target (0.04 for objects) "
        "after the ground truth; e.g. 0.1 0.3 for 3DLoMatch-like pairs (default: the kind's own range, "
        "gcnet.data.synthetic.DEFAULT_OVERLAP)",
    )
    options.add_seed(p, help="dataset seed: pair i is generated from (seed, i) alone")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write the pair folders into")
    p.add_argument("--camera-frames", action="store_true",
                   help="indoor: keep both fragments in their cameras' frames (3DMatch's convention) "
                   "instead of turning the source's frame at random about its camera")
    options.add_quiet(p, shows="the progress bar on stderr")
    p.set_defaults(
        run=lambda args: run_synth(args.kind, args.pairs, args.overlap, args.seed, args.out, options.progress(args),
                                   args.camera_frames)
    )
