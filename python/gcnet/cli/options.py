"""The options several sub-commands share, each spelled once: ``--threads``, ``--seed``,
``--quiet``, and the method options of ``register`` and ``eval`` (``--method``,
``--voxel-size``, ``--refine`` and the learned method's ``--weights``, ``--config``,
``--device``, ``--estimator``), with :func:`register_options` turning them back into
``gcnet.register()`` keywords.

Building a parser must not load the native extension (``gcnet --version`` reports a broken
one), so choices owned by modules that load it are read from them only when used
(:class:`LazyChoices`).
"""

from __future__ import annotations

import argparse
import importlib
import math
from collections.abc import Sequence

# What gcnet.data.open_dataset reads (its docstring is the reference: importing gcnet.data
# would load the native extension while the parser is built).
DATA_SPEC_HELP = ("a folder of pair folders (or pairs:DIR; each DIR/NAME/ holds source.EXT and target.EXT in any "
                  "point format gcnet reads, T_target_source.txt (4x4, p_target = R p_source + t) and optionally "
                  "meta.json), 3dmatch:ROOT, 3dlomatch:ROOT, kitti:ROOT or mvp:FILE")


class HelpFormatter(argparse.HelpFormatter):
    """Appends "(default: X)" to an option's help unless the help already names its default
    in words, or there is nothing to show (a None or False default: the help says what
    leaving the option out means)."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if ("default" in text or not action.option_strings or default is None or default is False
                or default is argparse.SUPPRESS):
            return text
        if isinstance(default, (list, tuple)):
            return text + " (default: " + " ".join(map(str, default)) + ")"
        return text + " (default: %(default)s)"


class LazyChoices(Sequence):
    """argparse ``choices`` read from ``module.attribute`` on first use (a value to check, the
    help, an error message), not when the parser is built. Give the option a ``metavar``:
    without one, argparse lists the choices as soon as the option is added."""

    def __init__(self, module: str, attribute: str):
        self._where = (module, attribute)
        self._values: tuple | None = None

    def _load(self) -> tuple:
        if self._values is None:
            module, attribute = self._where
            self._values = tuple(getattr(importlib.import_module(module), attribute))
        return self._values

    def __getitem__(self, index):
        return self._load()[index]

    def __len__(self) -> int:
        return len(self._load())

    def __eq__(self, other) -> bool:  # the same owner means the same choices, without loading them
        return isinstance(other, LazyChoices) and self._where == other._where

    def __hash__(self) -> int:
        return hash(self._where)

    def __contains__(self, value) -> bool:
        return value in self._load()


def add_command(subparsers, name: str, summary: str) -> argparse.ArgumentParser:
    """A sub-command's parser, with the house help formatter and ``summary`` both in the
    command list and atop its own help."""
    return subparsers.add_parser(name, help=summary, description=summary, formatter_class=HelpFormatter)


def add_threads(parser, help: str = "threads of the native kernels (default: gcnet.set_num_threads's, "
                                    "all cores)") -> None:
    parser.add_argument("--threads", type=int, default=None, metavar="N", help=help)


def add_seed(parser, default: int | None = 0, help: str = "random seed: the same seed gives the same "
                                                             "result at any thread count") -> None:
    parser.add_argument("--seed", type=int, default=default, help=help)


def add_quiet(parser, shows: str | None = "a progress bar on stderr") -> None:
    """``--quiet``, which every sub-command takes; ``shows`` says what it hides (None: this
    command shows no progress, and takes the option so that scripts can pass it to any)."""
    if shows is None:
        text = "hide progress output (this command shows none; accepted by every command)"
    else:
        text = f"hide progress output ({shows}); results, warnings and errors still print"
    parser.add_argument("--quiet", action="store_true", help=text)


def add_min_score(parser, help: str = "verification score in [0, 1] at and above which a pose counts as "
                                      "converged, as in gcnet register") -> None:
    """--min-score, with the verification's default (read without loading the native core)."""
    from ..verification import DEFAULT_MIN_SCORE

    parser.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE, metavar="S", help=help)


def deprecated_flag(command: str, old: str, new: str) -> None:
    """Say on stderr (and as a DeprecationWarning) that ``old`` is now spelt ``new``."""
    import sys
    import warnings

    message = f"{old} is now {new} (the old spelling still works, for now)"
    warnings.warn(message, DeprecationWarning, stacklevel=2)
    print(f"{command}: note: {message}", file=sys.stderr)


def progress(args) -> bool:
    """Whether to show progress output."""
    return not args.quiet


# The methods that cannot run without --weights (a command without that option does not offer them).
WEIGHTED_METHODS = ("gcnet",)


def add_method(parser, *, factories: bool = False, weights: bool = True) -> None:
    """--method: a registered method's name (``factories``: or "module:factory", which
    ``gcnet eval`` registers; ``weights=False``: a command without --weights, whose help leaves
    out the methods that need one)."""
    from ..methods import available_methods  # numpy only: the registry imports methods on lookup

    names = ", ".join(m for m in available_methods() if weights or m not in WEIGHTED_METHODS)
    parser.add_argument("--method", default="fpfh-gc",
                        help=f"registration method: {names}" + (", or module:factory" if factories else ""))


def voxel_size(text: str):
    """--voxel-size's value: "auto" or a positive number."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number or auto, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a positive number or auto, got {text!r}")
    return value


def viewpoint(text: str):
    """--viewpoint's value: a rule name or a point "X,Y,Z"."""
    if text in ("auto", "origin", "centroid"):
        return text
    try:
        point = [float(word) for word in text.split(",")]
    except ValueError:
        point = []
    if len(point) != 3 or not all(math.isfinite(v) for v in point):
        raise argparse.ArgumentTypeError(f"expected auto, origin, centroid or a point X,Y,Z, got {text!r}")
    return tuple(point)


def add_method_options(parser, *, factories: bool = False) -> None:
    """--method, --voxel-size, --refine, --seed and the learned method's options (read back by
    :func:`register_options`); each defaults to None, "not given", so that the method's own
    default holds (the same through every command)."""
    add_method(parser, factories=factories)
    parser.add_argument("--voxel-size", type=voxel_size, default=None, metavar="V",
                        help="working voxel in the clouds' unit, or auto: chosen from the clouds (default: the "
                             "method's)")
    parser.add_argument("--refine", action="store_true", help="polish the pose with point-to-plane ICP")
    parser.add_argument("--viewpoint", type=viewpoint, default=None, metavar="RULE|X,Y,Z",
                        help="FPFH methods: where the normals face: auto (each cloud's frame origin, its sensor, "
                             "unless far off the cloud, then its centroid; a .pcd's VIEWPOINT when it has one), "
                             "origin, centroid, or a point X,Y,Z for both clouds (default: auto)")
    add_seed(parser, None, "random seed of the method: the same seed gives the same result at any thread count "
                           "(default: the method's, 0 for gcnet's own)")
    group = parser.add_argument_group("learned method (--method gcnet)")
    group.add_argument("--weights", default=None, metavar="CKPT",
                       help="checkpoint: one written by `gcnet train` / `gcnet convert-weights`, or an authors' "
                            "GCNet .pth (default: none; --method gcnet needs one)")
    group.add_argument("--config", default=None,
                       help="configuration of --weights: 3dmatch, kitti or mvp (default: recognised from the "
                            "checkpoint)")
    group.add_argument("--device", default=None, help="torch device: cpu, cuda, cuda:N (default: cpu)")
    group.add_argument("--estimator", default=None, choices=LazyChoices("gcnet.methods.gcnet", "ESTIMATORS"),
                       metavar="ESTIMATOR",
                       help="pose estimator: authors (their Open3D RANSAC), native (gcnet's seeded RANSAC) or "
                            "auto (the authors' for their weights, native otherwise; the default)")


def register_options(args) -> dict:
    """The method options of ``add_method_options`` as ``gcnet.register()`` keywords (the
    factory options of ``gcnet eval``): only the options given, so that every method keeps
    its own defaults."""
    if args.config is not None and args.weights is None:
        raise ValueError("--config names the configuration of --weights: give --weights too")
    if getattr(args, "method", None) in WEIGHTED_METHODS and args.weights is None:
        raise ValueError(f"--method {args.method} needs --weights CKPT: a checkpoint written by `gcnet train` or "
                         "`gcnet convert-weights`, or an authors' GCNet .pth")
    options = {key: getattr(args, key)
               for key in ("voxel_size", "seed", "weights", "config", "device", "estimator", "viewpoint")
               if getattr(args, key, None) is not None}
    if args.refine:
        options["refine"] = True
    return options
