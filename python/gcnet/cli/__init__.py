"""The ``gcnet`` command line (also ``python -m gcnet``)."""

from __future__ import annotations

import argparse
import importlib
import sys

from .._version import __version__
from ..extras import MissingExtraError
from . import options


def _version_text() -> str:
    try:
        from .. import _native

        threads = _native.get_num_threads()
        status = f"native extension: loaded ({threads} threads by default)"
    except ImportError as exc:
        status = f"native extension: NOT loaded ({exc}); reinstall with `pip install .`"
    return f"gcnet {__version__}\n{status}"


class _VersionAction(argparse.Action):
    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, help="show the version and whether the native core loads")

    def __call__(self, parser, namespace, values, option_string=None):
        print(_version_text())
        parser.exit()


# Each sub-command lives in its own module, which defines add_parser(subparsers) and sets
# `run` (a function of the parsed args returning an exit code) as the parser's default; the
# options several commands share come from .options.
COMMAND_MODULES = ["gcnet.cli.demo", "gcnet.cli.register", "gcnet.cli.synth", "gcnet.cli.eval", "gcnet.cli.train",
                   "gcnet.cli.convert_weights"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcnet", description="Point cloud registration with GCNet.",
                                     formatter_class=options.HelpFormatter)
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", help="one of these (`gcnet COMMAND --help` "
                                                                         "shows its options):")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "run", None):
        parser.print_help()
        return 0
    try:
        return int(args.run(args) or 0)
    except (ValueError, TypeError, OSError, MissingExtraError) as exc:
        print(f"gcnet {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
