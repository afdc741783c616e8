"""``gcnet convert-weights IN.pth OUT.pt``: an authors' GCNet checkpoint as a native one."""

from __future__ import annotations

import sys

from .._atomic import same_file
from ..extras import require
from . import options


def run(args) -> int:
    if same_file(args.source, args.destination):  # the authors' file is an input: never written over
        raise ValueError(f"DESTINATION {args.destination} is the SOURCE {args.source}: an output never replaces an "
                         "input, name another file")
    require("learned", "gcnet convert-weights")
    from ..model.checkpoint import convert_reference_checkpoint, load_checkpoint

    path = convert_reference_checkpoint(args.source, args.destination, config=args.config)
    config = load_checkpoint(path)["config"]
    print(f"wrote {path} (configuration {config['name']!r})", file=sys.stderr)
    return 0


def add_parser(subparsers) -> None:
    p = options.add_command(subparsers, "convert-weights",
                            "convert an authors' GCNet checkpoint into a gcnet checkpoint")
    p.add_argument("source", help="the authors' .pth (a state dict, possibly under 'model' / 'state_dict', "
                                  "possibly with 'module.' prefixes)")
    p.add_argument("destination", help="the gcnet checkpoint to write (.pt)")
    p.add_argument("--config", default=None, help="3dmatch, kitti or mvp (default: recognised from the shapes)")
    options.add_quiet(p, shows=None)
    p.set_defaults(run=run)
