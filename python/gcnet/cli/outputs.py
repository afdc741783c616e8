"""The output files of a command, checked before any work: never an input, never one another.

A command names its outputs (option, path, the extensions it can write) and its inputs; a
path that names an input (by resolved path or by inode, so a symbolic or hard link counts),
two outputs that name one file, a folder that is missing or cannot be written, or an extension
the writer does not know, is refused with one ValueError naming the option and both paths,
before the registration runs, so a bad path costs nothing and writes nothing.
"""

from __future__ import annotations

from .._atomic import probe_writable, same_file

STDOUT = "-"  # the conventional name of standard output


def check_outputs(outputs, inputs=(), stdout_ok: tuple[str, ...] = ()) -> None:
    """Refuse bad output paths.

    Args:
        outputs: (option, path or None, extensions or None[, what]) per output; None paths are
            skipped, extensions (lower case, with the dot) are what the writer accepts, ``what``
            names such a file in the message ("picture", "point cloud").
        inputs: (what, path) per input file ("the source", "SOURCE").
        stdout_ok: the options for which ``-`` means standard output.
    """
    named = [(entry[0], entry[1], entry[2], entry[3] if len(entry) > 3 else "") for entry in outputs if entry[1]]
    for option, path, suffixes, what in named:
        if path == STDOUT:
            if option not in stdout_ok:
                raise ValueError(f"{option} -: only {' / '.join(stdout_ok) or 'no option'} can write to standard "
                                 "output; name a file")
            continue
        for role, source in inputs:
            if source and same_file(path, source):
                raise ValueError(f"{option} {path} is {role} {source}: an output never replaces an input, "
                                 "name another file")
        problem = probe_writable(path)
        if problem:
            raise ValueError(f"{option} {path}: {problem}")
        if suffixes and not path.lower().endswith(tuple(suffixes)):
            raise ValueError(f"{option} {path}: name a {what + ' ' if what else ''}file this option can write "
                             f"({', '.join(suffixes)})")
    files = [(option, path) for option, path, _, _ in named if path != STDOUT]
    for k, (option, path) in enumerate(files):
        for other_option, other in files[:k]:
            if same_file(path, other):
                raise ValueError(f"{other_option} {other} and {option} {path} name one file: the second write would "
                                 "replace the first, name two files")
