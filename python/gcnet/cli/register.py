"""``gcnet register SRC TGT``: register two point files and print T_target_source.

Before registering: the output paths are checked (:mod:`.outputs`: never an input or one another, a
writable folder, an extension their writer knows; ``--out -`` is standard output, and the
report then goes to stderr), ``--show`` needs a display and Open3D, and clouds whose
extents differ more than 20x get a warning naming the likely unit mismatch. After: the pose is
printed, written only when trusted (``--write-anyway`` otherwise); ``--plot`` writes the
before/after picture with the inlier correspondences in any case (it helps to look at a
failure), and ``--show`` opens it in an Open3D window.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

from .._inputs import drop_nonfinite
# A cloud's size as the verification measures it (the diagonal of its bounding box): one definition.
from ..verification import UNIT_RATIO
from ..verification import _extent as extent
from . import options
from .outputs import STDOUT, check_outputs

# Ratios of common units, for the warning's guess at a mismatch.
_UNIT_PAIRS = ((1000.0, "millimetres and metres"), (100.0, "centimetres and metres"),
               (25.4, "millimetres and inches"), (39.37, "inches and metres"), (304.8, "millimetres and feet"))
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def _format_matrix(T: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v: .8f}" for v in row) for row in T)


def unit_warning(source: np.ndarray, target: np.ndarray) -> str | None:
    """The warning for two clouds whose extents differ more than UNIT_RATIO (20x), else None."""
    sizes = extent(source), extent(target)
    if not min(sizes) > 0 or not math.isfinite(max(sizes)):  # NaN compares false: no ratio to speak of
        return None
    ratio = max(sizes) / min(sizes)
    if ratio <= UNIT_RATIO:
        return None
    bigger, smaller = ("source", "target") if sizes[0] > sizes[1] else ("target", "source")
    # Two scans of one scene differ in extent too: the nearest common ratio, within 1.3x.
    factor, units = min(_UNIT_PAIRS, key=lambda pair: abs(math.log(ratio / pair[0])))
    guess = f" ({units}?)" if abs(math.log(ratio / factor)) < math.log(1.3) else ""
    return (f"gcnet register: warning: the {bigger} is {ratio:.0f}x larger than the {smaller} (extents "
            f"{sizes[0]:.4g} and {sizes[1]:.4g}): the clouds are probably in different units{guess}; no rigid "
            "pose aligns them until both are in one unit")


def _check_show() -> None:
    """--show needs a display and Open3D: say so before the registration, not after."""
    from ..extras import require
    from ..viz import display_problem

    problem = display_problem()
    if problem:
        raise ValueError(f"--show opens a window, but there is {problem}: use --plot FILE.png for a picture")
    require("open3d", "gcnet register --show")


def _plot(args, source, target, result) -> None:
    from ..viz import plot_before_after

    state = "converged" if result.converged else "NOT converged"
    score = "" if result.score is None else f", score {result.score:.2f}"
    plot_before_after(source, target, result.transformation, args.plot, unit="input units",
                      title=f"gcnet register ({args.method}): {state}{score}, {result.num_inliers} inliers",
                      src_corr_points=result.info.get("src_corr_points"), tgt_corr_points=result.info.get("tgt_corr_points"),
                      inlier_mask=result.inlier_mask)


def _read(path, name: str) -> np.ndarray:
    """A cloud file's points (any numeric type, converted exactly, as register() converts an
    array), rows with NaN / inf coordinates dropped with a note on stderr."""
    from .. import io

    points, dropped = drop_nonfinite(io.read_points(path))
    if dropped:
        print(f"gcnet register: note: dropped {dropped:,} of {dropped + len(points):,} points of the {name} "
              f"{path} with NaN or infinite coordinates (points without a return)", file=sys.stderr)
    return points


def run(args) -> int:
    from .. import api, io, transforms

    if args.out == STDOUT and args.json:
        raise ValueError("--out - and --json both write to standard output: name a file for one of them")
    check_outputs([("--out", args.out, None), ("--save-aligned", args.save_aligned, io.WRITABLE_EXTENSIONS,
                    "point cloud"), ("--plot", args.plot, PLOT_SUFFIXES, "picture")],
                  inputs=[("the source", args.source), ("the target", args.target)], stdout_ok=("--out",))
    # With the pose on standard output, the report goes to stderr so that stdout is the pose file.
    report = sys.stderr if args.out == STDOUT else sys.stdout
    if args.show:
        _check_show()
    source = _read(args.source, "source")
    target = _read(args.target, "target")
    warning = unit_warning(source, target)
    if warning:
        print(warning, file=sys.stderr)
    result = api.register(source, target, method=args.method, num_threads=args.threads, min_score=args.min_score,
                          **options.register_options(args))
    T = result.transformation
    # An untrusted pose is not written where a pipeline would pick it up as a result.
    write = result.converged or args.write_anyway
    if write and args.out == STDOUT:
        sys.stdout.write(io.format_pose(T))
        sys.stdout.flush()
    elif write and args.out:
        io.write_pose(args.out, T)
    if write and args.save_aligned:
        io.write_points(args.save_aligned, transforms.apply(T, source))
    if args.json:
        # The result's own summary: its keys are RegistrationResult attribute names, and its
        # values plain Python (a method's numpy scalars would not serialise).
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print("T_target_source =", file=report)
        print(_format_matrix(T), file=report)
        score = "n/a" if result.score is None else f"{result.score:.3f}"
        print(f"converged: {result.converged}   score: {score}   fitness: {result.fitness:.3f}   "
              f"inlier RMSE: {result.inlier_rmse:.4f}", file=report)
        print(f"voxel size: {result.info.get('voxel_size', float('nan')):.4f}   correspondences: "
              f"{result.num_correspondences} ({result.num_inliers} inliers)", file=report)
        print("timings: " + ", ".join(f"{k} {1000 * v:.0f} ms" for k, v in result.timings.items()), file=report)
    if args.plot:  # written whatever the verdict: a picture helps to see why a pose failed
        _plot(args, source, target, result)
        if not args.json:
            print(f"before/after picture: {args.plot}", file=report)
    if not result.converged:
        reason = result.info.get("reason", "no trustworthy pose found")
        unwritten = [f"{option} {path}" for path, option in ((args.out, "--out"), (args.save_aligned, "--save-aligned"))
                     if path]
        note = ""
        if unwritten and not args.write_anyway:
            note = f" (not written: {', '.join(unwritten)}; --write-anyway writes them)"
        print(f"gcnet register: not converged: {reason}{note}", file=sys.stderr)
    if args.show:
        from ..viz import show_registration

        show_registration(source, target, T, src_corr_points=result.info.get("src_corr_points"),
                          tgt_corr_points=result.info.get("tgt_corr_points"), inlier_mask=result.inlier_mask,
                          title=f"gcnet register: {args.source} onto {args.target}")
    return 0 if result.converged else 1


def add_parser(subparsers) -> None:
    p = options.add_command(subparsers, "register", "register SOURCE onto TARGET and print T_target_source")
    p.add_argument("source", help="source cloud (.ply .pcd .xyz .npy .npz .bin .pth)")
    p.add_argument("target", help="target cloud (same formats)")
    options.add_method_options(p)
    options.add_threads(p)
    options.add_quiet(p, shows=None)
    p.add_argument("--out", default=None, metavar="FILE",
                   help="also write the 4x4 T_target_source to this text file; - writes it to standard output, "
                        "and the report to stderr (default: print only)")
    p.add_argument("--save-aligned", default=None, metavar="FILE",
                   help="also write the transformed source cloud here (default: not written)")
    options.add_min_score(p, help="verification score in [0, 1] at and above which the pose is trusted (exit "
                                  "status 0)")
    p.add_argument("--write-anyway", action="store_true",
                   help="write --out / --save-aligned even when the pose is not trusted (exit status is still 1)")
    p.add_argument("--plot", default=None, metavar="FILE.png",
                   help="also write the before/after picture with the inlier correspondences here, trusted pose "
                        "or not (default: no picture)")
    p.add_argument("--show", action="store_true",
                   help="open the aligned pair in an Open3D window (needs a display and the open3d extra)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (keys: RegistrationResult "
                                                       "attributes) instead of text")
    p.set_defaults(run=run)
