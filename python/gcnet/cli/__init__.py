"""The ``gcnet`` command line (also ``python -m gcnet``)."""

from __future__ import annotations

import argparse
import importlib
import re
import sys

from .._version import __version__
from ..errors import GCNetError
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
COMMAND_MODULES = ["gcnet.cli.demo", "gcnet.cli.register", "gcnet.cli.synth", "gcnet.cli.eval", "gcnet.cli.batch",
                   "gcnet.cli.multiway", "gcnet.cli.train",
                   "gcnet.cli.convert_weights"]


# What an interrupted command leaves, and how to go on (eval appends and syncs each pair's record;
# train writes last.pt after every epoch).
INTERRUPTED = {
    "eval": "The records of the pairs already done are kept: run the same command again to resume.",
    "batch": "The records of the pairs already done are kept: run the same command again to resume.",
    "multiway": "The records of the edges already registered are kept: run the same command again to resume.",
    "train": "The last finished epoch is kept in {out}/last.pt: run again with --resume auto to go on.",
}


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
    except KeyboardInterrupt:
        # Ctrl-C is the user's choice, not a bug: one line, and what is kept.
        kept = INTERRUPTED.get(args.command, "").format(out=getattr(args, "out", None) or "OUT")
        print(f"gcnet {args.command}: interrupted. {kept}".rstrip(), file=sys.stderr)
        return 130
    except (GCNetError, ValueError, TypeError, OSError, MissingExtraError) as exc:
        print(f"gcnet {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:
        if not _raised_by_a_reader(exc):
            raise  # a bug, not bad input: keep the traceback
        print(f"gcnet {args.command}: error: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
        return 2


def _raised_by_a_reader(exc: BaseException) -> bool:
    """Whether ``exc`` passed through one of gcnet's modules that parse files (each says so
    with ``PARSES_FILES = True``): whatever escapes those is a statement about a file, not a bug
    of the command, so it is reported like a FileFormatError."""
    tb = exc.__traceback__
    while tb is not None:
        module = tb.tb_frame.f_globals
        if module.get("PARSES_FILES") is True and module.get("__name__", "").startswith("gcnet."):
            return True
        tb = tb.tb_next
    return False


def _one_line(exc: BaseException) -> str:
    # one line, without terminal colour codes (a third-party library may embed ANSI escapes)
    text = re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", str(exc))
    return " ".join(text.split()) or type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
