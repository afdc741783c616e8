"""``gcnet batch``: register every pair of a list, resumably, in-process or on Dask.

    gcnet batch PAIRS.txt --out DIR [--method NAME] [--scheduler local:N|tcp://HOST:PORT]

``PAIRS.txt`` holds one ``source target`` pair of point files a line (blank lines and ``#``
comments skipped; relative paths are relative to the file's folder). Into ``DIR`` go:

* ``results.jsonl``: one record per pair (index, name, source, target, method, settings,
  converged, score, reason, transformation, seconds), each appended by this process (workers
  only compute) with one ``os.write`` of the whole line and an fsync, so a killed run leaves
  whole records and at most one torn last line, which a rerun drops and redoes. A rerun skips
  the pairs whose record is present: nothing lost, nothing twice;
* ``poses/<index>-<name>.txt``: each converged pair's 4x4 T_target_source
  (:func:`gcnet.io.write_pose`), written before its record, so a record's pose is on disk;
* ``run.lock``: held while a run works in ``DIR`` (the lock of ``gcnet eval``): a second run
  on the same folder is refused at once.
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

from . import options

RESULTS_FILE, POSES_FOLDER = "results.jsonl", "poses"


def read_pair_list(path) -> list[tuple[str, str]]:
    """The (source, target) paths of a pair list, relative ones joined to the list's folder.
    A line that is not two paths is a ValueError naming the file and line."""
    path = Path(path)
    folder = path.resolve().parent  # absolute: records name the same files whatever the working folder
    pairs = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        text = line.split("#", 1)[0].strip() if not line.lstrip().startswith("#") else ""
        if not text:
            continue
        try:
            words = shlex.split(text)
        except ValueError as exc:
            raise ValueError(f"{path}: line {number}: {exc}") from None
        if len(words) != 2:
            raise ValueError(f"{path}: line {number}: expected 'source target' (two paths), got {len(words)} "
                             f"word(s): {text!r}")
        pairs.append(tuple(str(folder / w) if not os.path.isabs(w) else w for w in words))
    return pairs


def pair_name(index: int, source: str, target: str) -> str:
    return f"{index:05d}-{Path(source).stem}-{Path(target).stem}"


def _done(records: list[dict], pairs, method: str, settings: dict, path: Path) -> set[int]:
    """The indices already recorded, after checking that each record is of this run and pair."""
    done = set()
    for record in records:
        index = record.get("index")
        if record.get("method") != method or record.get("settings") != settings:
            raise ValueError(f"{path}: the record of pair {index} is of another run (method {record.get('method')}, "
                             f"settings {record.get('settings')}); this run is method {method}, settings {settings}: "
                             "keep each run in its own --out folder")
        if not isinstance(index, int) or not 0 <= index < len(pairs) or \
                (record.get("source"), record.get("target")) != pairs[index]:
            raise ValueError(f"{path}: the record of pair {index} ({record.get('source')} -> {record.get('target')}) "
                             "is not that line of the pair list: the list changed; use another --out folder")
        done.add(index)
    return done


def run_batch(pairs_file, out, *, method: str = "fpfh-gc", scheduler=None, register_options: dict | None = None,
              progress: bool = True) -> list[dict]:
    """Register the pairs of ``pairs_file`` into ``out`` (see the module); the records of every
    pair, in list order."""
    from .._pose_files import write_pose
    from ..batch import iter_register, parse_scheduler
    from ..evaluation.records import append_record, json_safe, read_records
    from ..evaluation.runner import _locked, _progress

    parse_scheduler(scheduler)  # a bad --scheduler fails before anything is written
    pairs = read_pair_list(pairs_file)
    settings = json_safe(dict(register_options or {}))
    out = Path(out)
    (out / POSES_FOLDER).mkdir(parents=True, exist_ok=True)
    path = out / RESULTS_FILE
    with _locked(out, command="gcnet batch"):
        done = _done(read_records(path, repair=True), pairs, method, settings, path)
        todo = [(i, s, t) for i, (s, t) in enumerate(pairs) if i not in done]
        bar = _progress(progress)
        with bar:
            task = bar.add_task("batch", total=len(pairs), completed=len(done), status="")
            for index, result, seconds in iter_register(todo, method=method, scheduler=scheduler,
                                                        **(register_options or {})):
                source, target = pairs[index]
                name = pair_name(index, source, target)
                if result.converged:
                    write_pose(out / POSES_FOLDER / f"{name}.txt", result.transformation)
                append_record(path, {"index": index, "name": name, "source": source, "target": target,
                                   "method": method, "settings": settings, "converged": bool(result.converged),
                                   "score": json_safe(result.score), "reason": result.info.get("reason"),
                                   "transformation": json_safe(result.transformation), "seconds": seconds})
                bar.advance(task)
    return sorted(read_records(path), key=lambda r: r["index"])


def run(args) -> int:
    register_options = options.register_options(args)
    if args.threads:
        register_options["num_threads"] = args.threads
    records = run_batch(args.pairs, args.out, method=args.method, scheduler=args.scheduler,
                        register_options=register_options, progress=options.progress(args))
    converged = sum(r["converged"] for r in records)
    print(f"{converged} of {len(records)} pairs converged; records in {Path(args.out) / RESULTS_FILE}, poses in "
          f"{Path(args.out) / POSES_FOLDER}", file=sys.stderr)
    return 0


def add_scheduler(parser) -> None:
    """--scheduler, spelled as gcnet.register_many's ``scheduler`` (used by batch and eval)."""
    parser.add_argument("--scheduler", default=None, metavar="local:N|tcp://HOST:PORT",
                        help="where the pairs run: local:N (N Dask worker processes here) or a Dask scheduler's "
                             "address (default: this process; Dask is the distributed extra)")


def add_parser(subparsers) -> None:
    p = options.add_command(subparsers, "batch", "register every pair of a list (resumable; in-process or on Dask)")
    p.add_argument("pairs", metavar="PAIRS.txt", help="one 'source target' pair of point files a line (# comments; "
                                                      "relative paths are relative to this file)")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder: results.jsonl, poses/ (re-running "
                                                               "into it resumes)")
    options.add_method_options(p, factories=True)
    add_scheduler(p)
    options.add_threads(p, help="threads per pair (default: in-process all cores; on Dask cores / tasks per worker)")
    options.add_quiet(p, shows="the progress bar on stderr")
    p.set_defaults(run=run)
