"""Run a registration method over every pair of a dataset and keep what it did (``gcnet eval``).

A dataset is anything with ``len``, integer indexing and, ideally, ``names`` (PairFolder,
ThreeDMatch, KITTIOdometry, MVPRG): item k is ``(source, target, T_target_source, metadata)``.
Into ``out/`` go:

* ``run.json``: method, options and data of the run; a later run into the same folder must
  match it (else ValueError), so records of different settings never mix. A damaged one (a
  run killed as it began leaves it empty) is named and rewritten from the records, which
  carry the same settings;
* ``pairs.jsonl``: one record per pair (:mod:`.records`), appended and flushed as each pair
  ends, each naming its run (``method`` and ``settings``: options, data, inlier-ratio distance,
  min_score),
  so records of another run appended to the file are refused, not summarised under this
  run's name. Re-running skips the pairs already recorded (a torn last line is dropped and redone);
* ``run.lock``: held (``fcntl.flock``) while a run works in the folder, so a second run on
  the same folder stops at once with a message instead of computing every pair again; the
  kernel releases it when the process ends, however it ends, so no stale lock survives;
* ``summary.json`` (:func:`.summary.summarise` of the selected pairs' records) and the plots
  ``rre_cdf.png``, ``rte_cdf.png``, ``inlier_ratio_hist.png``, ``score_reliability.png`` and ``before_after.png`` (the
  first successful pair, else the first with an estimate, moved by its estimate).

A pair whose reading or method call raises, or whose estimate is not converged, is recorded as
failed with the error text; the run goes on. With ``workers > 1`` the pairs go to worker
processes (spawn context; each builds the method once), read in the main process a few at a
time, and each worker gets ``cpu_count // workers`` threads unless ``threads`` says otherwise.
The method is built once in this process first, so bad options fail before any pair runs.
"""

from __future__ import annotations

import collections
import contextlib
import json
import multiprocessing
import os
import time
from pathlib import Path

import numpy as np

from .. import methods
from .._atomic import write_text
from ..errors import GCNetError
from .records import append_record, failed_record, json_safe, make_record, read_records
from .summary import summarise

PAIRS_FILE, RUN_FILE, SUMMARY_FILE, LOCK_FILE = "pairs.jsonl", "run.json", "summary.json", "run.lock"
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

_worker_method = None
_worker_scoring = (0.10, None)  # (inlier-ratio distance, min_score) of the worker's run


# ---------------------------------------------------------------------------- the method


def build_method(name: str, options: dict, threads: int | None):
    """The method ``name`` built as :func:`gcnet.register` builds it
    (:func:`gcnet.methods.builder.build_method`: only the options given, refused alike for
    every method), with ``num_threads=threads`` when set."""
    from ..methods.builder import build_method as build

    return build(name, dict(options, num_threads=threads) if threads else options)


def _init_worker(name: str, spec: str, options: dict, threads: int | None, scoring: tuple) -> None:
    global _worker_method, _worker_scoring
    if threads:  # the process-wide default too, for kernels a method calls without num_threads
        from ..threads import set_num_threads

        set_num_threads(threads)
    methods.register_method(name, spec)
    _worker_method = build_method(name, options, threads)
    _worker_scoring = scoring


def _run_pair(method, task, scoring: tuple) -> dict:
    """One pair's record: ``method`` (a BuiltMethod) run and verified as :func:`gcnet.register`
    runs it; ``scoring`` is (inlier-ratio distance, min_score)."""
    index, source, target, T_gt, metadata = task
    inlier_ratio_distance, min_score = scoring
    started = time.perf_counter()
    try:
        outcome = method.register(source, target, min_score=min_score)
    except Exception as exc:  # any failure of the method is a result, never the end of the run
        outcome = exc
    return make_record(index, outcome, T_gt, metadata, source, time.perf_counter() - started, inlier_ratio_distance)


def _worker_task(task) -> dict:
    return _run_pair(_worker_method, task, _worker_scoring)


_dask_methods: dict = {}


def _dask_task(setup: tuple, task) -> dict:
    """One pair on a Dask worker; the method is built once per worker process and ``setup``
    (name, spec, options, threads, scoring)."""
    key = repr(setup)
    if key not in _dask_methods:
        name, spec, options, threads, _ = setup
        methods.register_method(name, spec)
        _dask_methods[key] = build_method(name, options, threads)
    return _run_pair(_dask_methods[key], task, setup[4])


# ------------------------------------------------------------------------------- the run


class _Ready:
    """A finished record standing in the queue of pending results (keeps the file order)."""

    def __init__(self, record: dict):
        self.record = record

    def get(self) -> dict:
        return self.record


def _names(dataset) -> list[str]:
    names = getattr(dataset, "names", None)
    names = list(names) if names is not None else [f"{k:06d}" for k in range(len(dataset))]
    if len(set(names)) != len(names):
        raise ValueError("the dataset's pair names are not unique, so results could not be resumed by name")
    return names


def outcome(record: dict) -> str:
    """What became of a pair, for the progress line: "successful" (converged and right),
    "rejected" (an estimate the method did not trust), "wrong" (trusted but outside the
    rule), "errored" (it raised, or the pair could not be read)."""
    if record["success"]:
        return "successful"
    if record.get("T_est") is None:
        return "errored"
    if not record.get("converged"):
        return "rejected"
    return "wrong" if record["evaluated"] else "not judged"  # 3DMatch's |i - j| <= 1 pairs


def progress_status(counts) -> str:
    """The progress line's tally, every outcome named (a wrong pose is not a success)."""
    names = ["successful", "wrong", "rejected", "errored"] + (["not judged"] if counts["not judged"] else [])
    return ", ".join(f"{counts[name]} {name}" for name in names)


def _load_task(dataset, index: int, name: str):
    """(task, None) for a readable pair, else (None, failed record)."""
    try:
        source, target, T_gt, metadata = dataset[index]
    except Exception as exc:
        return None, failed_record(index, name, exc)
    metadata = dict(metadata, name=name)
    return (index, np.asarray(source), np.asarray(target), np.asarray(T_gt, dtype=np.float64), metadata), None


def canonical_data_label(label: str) -> str:
    """The same data however its folder is spelled: ``d``, ``d/`` and an absolute path (alone or
    after a "kind:" prefix) become one absolute, normalised path; other labels stay as they are."""
    label = str(label)
    kind, sep, root = label.partition(":")
    if sep and kind.isalnum() and len(kind) > 1:  # "3dmatch:ROOT", not a Windows drive letter
        return f"{kind}:{os.path.realpath(root)}" if root else label
    return os.path.realpath(label) if label else label


def _current_header(header: dict) -> dict:
    """A header in today's spelling: a run recorded before the rename had ``inlier_threshold``
    for the inlier-ratio distance and no ``min_score`` (the default then held)."""
    header = dict(header)
    if "inlier_threshold" in header and "inlier_ratio_distance" not in header:
        header["inlier_ratio_distance"] = header.pop("inlier_threshold")
    if "min_score" not in header:
        from ..verification import DEFAULT_MIN_SCORE

        header["min_score"] = DEFAULT_MIN_SCORE
    return header


def _same_run(previous: dict, header: dict) -> bool:
    a, b = _current_header(previous), _current_header(header)
    a["data"], b["data"] = canonical_data_label(a.get("data", "")), canonical_data_label(b.get("data", ""))
    return a == b


def record_run(record: dict) -> dict | None:
    """The run header a record names (None for records of a gcnet that did not name them)."""
    if "method" not in record or not isinstance(record.get("settings"), dict):
        return None
    return {"method": record["method"], **record["settings"]}


def _read_run_file(path: Path) -> tuple[dict | None, str | None]:
    """(header, None), (None, None) when there is no run.json, or (None, why it is damaged)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, None
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    if not text.strip():
        return None, "empty"
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        return None, f"not JSON: {exc}"
    if not isinstance(value, dict) or "method" not in value:
        return None, "not a run header (no method)"
    return value, None


def _recover_header(path: Path, damage: str, records: list[dict], header: dict) -> dict:
    """The header a damaged run.json held, from the records (this run's when there are none)."""
    if not records:
        return header  # killed before its first pair: nothing to keep apart
    runs = [record_run(r) for r in records]
    if any(run is None for run in runs) or any(not _same_run(run, runs[0]) for run in runs):
        raise ValueError(f"{path} is damaged ({damage}) and the records of {path.parent / PAIRS_FILE} do not all "
                         f"name one run: remove {path} if they are this run's, else choose another output folder")
    return runs[0]


def _check_run_file(path: Path, header: dict, records: list[dict]) -> None:
    """Refuse a folder of another run; write run.json for a new one, or rewrite a damaged one."""
    previous, damage = _read_run_file(path)
    if damage:
        previous = _recover_header(path, damage, records, header)
    if previous is not None and not _same_run(previous, header):
        raise ValueError(f"{path.parent} holds results of another run ({previous}); "
                         f"this run is {header}: choose another output folder")
    if damage:
        import logging

        logging.getLogger(__name__).warning("%s was damaged (%s): rewritten from the records", path, damage)
    if previous is None or damage:
        write_text(path, json.dumps(header, indent=1) + "\n")
    for number, record in enumerate(records, start=1):
        run = record_run(record)
        if run is not None and not _same_run(run, header):
            raise ValueError(f"{path.parent / PAIRS_FILE}: record {number} (pair {record['name']}) is of another run "
                             f"({run}); this run is {header}: keep each run's records in its own folder")


@contextlib.contextmanager
def _locked(out: Path, command: str = "gcnet eval"):
    """Hold ``out/run.lock`` exclusively, or fail at once naming the process that holds it."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock (two runs on one folder are then the user's to avoid)
        yield
        return
    path = out / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            raise GCNetError(f"{out} is in use by another {command} (process {holder or 'unknown'}, lock {path}): "
                             "wait for it to end, or choose another output folder") from None
        # The process id is a hint for that message; the lock itself is the flock, which the
        # kernel drops when this process ends, so the file is rewritten in place, never renamed.
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        yield
    finally:
        os.close(fd)


def _progress(enabled: bool):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), TextColumn("{task.fields[status]}"),
                    console=Console(stderr=True), disable=not enabled, transient=False)


def _pool(workers: int, initargs: tuple, threads: int | None):
    saved = {key: os.environ.get(key) for key in _THREAD_VARIABLES}
    try:
        if threads:
            os.environ.update({key: str(threads) for key in _THREAD_VARIABLES})
        return multiprocessing.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=initargs)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def run_evaluation(dataset, method: str, out, *, options: dict | None = None, workers: int = 1,
                   limit: int | None = None, threads: int | None = None, inlier_ratio_distance: float = 0.10,
                   min_score: float | None = None, data_label: str = "", progress: bool = True,
                   plots: bool = True, scheduler: str | None = None, **deprecated) -> dict:
    """Evaluate ``method`` on the first ``limit`` pairs of ``dataset`` (all when None).

    Args:
        dataset: indexable pairs (see the module docstring).
        method: a name known to :mod:`gcnet.methods` or a "module:factory" path.
        out: the results folder (created).
        options: keyword options for the method's factory (voxel_size, weights, ...): only
            those set, so the method keeps its own defaults, exactly as :func:`gcnet.register`
            passes them (one builder, :func:`gcnet.methods.builder.build_method`).
        workers: processes of a multiprocessing pool on this machine (no Dask needed); 1 runs
            in this process.
        threads: threads per method (None: the method's default with one worker, else
            ``cpu_count // workers``; on Dask, cores / tasks per worker).
        scheduler: run the pairs on Dask instead: "local:N" (the Dask spelling of
            ``workers=N``) or a scheduler address "tcp://HOST:PORT" (see :mod:`gcnet.batch`);
            the pairs are read here and sent to the workers, and the records written here, as
            they complete. Not with ``workers > 1``.
        inlier_ratio_distance: the distance under the ground truth within which a putative
            correspondence counts for the inlier ratio (0.10 m; it scores the method, it is not
            RANSAC's inlier threshold). Spelt ``inlier_threshold`` before (still taken, with a
            DeprecationWarning).
        min_score: the verification score at and above which a pose counts as converged, as
            :func:`gcnet.register`'s (None: :data:`gcnet.verification.DEFAULT_MIN_SCORE`); a
            method that verifies no pose itself is verified as register() verifies it.
        data_label: how the data was named (recorded in run.json and the summary).
        progress: show a progress bar on stderr. plots: write the PNGs.

    Returns:
        The summary dict (also written to ``out/summary.json``), with ``records``: the
        selected pairs' records in dataset order.
    """
    inlier_ratio_distance = _renamed(deprecated, inlier_ratio_distance)
    from ..verification import DEFAULT_MIN_SCORE, check_min_score

    min_score = check_min_score(DEFAULT_MIN_SCORE if min_score is None else min_score)
    options = dict(options or {})
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if scheduler is not None:
        from ..batch import parse_scheduler

        parse_scheduler(scheduler)  # a bad scheduler fails before anything is written
        if workers > 1:
            raise ValueError(f"give workers ({workers}) or scheduler ({scheduler!r}), not both: "
                             f"scheduler='local:{workers}' is workers={workers} on Dask")
    if workers > 1 and not threads:
        threads = max(1, (os.cpu_count() or 1) // workers)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _locked(out):
        return _run_in(out, dataset, method, options, workers, limit, threads, (inlier_ratio_distance, min_score),
                       data_label, progress, plots, scheduler)


def _renamed(deprecated: dict, inlier_ratio_distance: float) -> float:
    """run_evaluation's old keyword ``inlier_threshold`` (a DeprecationWarning); others refused."""
    old = deprecated.pop("inlier_threshold", None)
    if deprecated:
        raise TypeError(f"run_evaluation() got an unexpected keyword argument {next(iter(deprecated))!r}")
    if old is None:
        return inlier_ratio_distance
    import warnings

    warnings.warn("run_evaluation(inlier_threshold=) is now inlier_ratio_distance= (it scores correspondences "
                  "against the ground truth; it is not RANSAC's inlier threshold)", DeprecationWarning, stacklevel=3)
    return old


def _on_dask(dataset, names, todo, setup: tuple, scheduler: str, threads):
    """The records of the ``todo`` pairs run on Dask, as they complete (unreadable pairs' too)."""
    from ..batch import map_on_dask

    unreadable: list[dict] = []

    def calls():
        for index in todo:
            task, record = _load_task(dataset, index, names[index])
            if record is not None:
                unreadable.append(record)
            else:
                yield setup, task

    def failed(call, exc):
        index, *_, metadata = call[1]
        return failed_record(index, metadata["name"], exc)

    for record in map_on_dask(_dask_task, calls(), scheduler=scheduler, threads=threads, failed=failed):
        yield from unreadable
        unreadable.clear()
        yield record
    yield from unreadable


def _run_in(out: Path, dataset, method: str, options: dict, workers: int, limit, threads, scoring: tuple,
            data_label: str, progress: bool, plots: bool, scheduler: str | None = None) -> dict:
    """run_evaluation's work, in ``out`` and under its lock; ``scoring`` is (inlier-ratio
    distance, min_score)."""
    settings = {"options": json_safe(options), "data": data_label, "inlier_ratio_distance": scoring[0],
                "min_score": scoring[1]}
    header = {"method": method, **settings}
    pairs_path = out / PAIRS_FILE
    _check_run_file(out / RUN_FILE, header, read_records(pairs_path))
    names = _names(dataset)
    selected = range(len(names) if limit is None else min(int(limit), len(names)))
    done = {r["name"] for r in read_records(pairs_path, repair=True)}
    todo = [k for k in selected if names[k] not in done]

    local = build_method(method, options, threads)  # fails here, before any pair, on bad options
    pool = None
    if workers > 1 and len(todo) > 1:
        initargs = (method, methods.method_spec(method), options, threads, scoring)
        pool = _pool(min(workers, len(todo)), initargs, threads)
    counts = collections.Counter()
    try:
        with _progress(progress) as bar:
            task_id = bar.add_task(f"{method}", total=len(todo), status="")
            pending: collections.deque = collections.deque()

            def finish(record: dict) -> None:
                record = dict(record, method=method, settings=settings)  # each record names its run
                append_record(pairs_path, record)
                counts[outcome(record)] += 1
                bar.update(task_id, advance=1, status=progress_status(counts))

            if scheduler is not None and todo:
                setup = (method, methods.method_spec(method), options, threads, scoring)
                for record in _on_dask(dataset, names, todo, setup, scheduler, threads):
                    finish(record)
                todo = []
            for index in todo:
                task, record = _load_task(dataset, index, names[index])
                if record is not None:
                    pending.append(_Ready(record))
                elif pool is None:
                    pending.append(_Ready(_run_pair(local, task, scoring)))
                else:
                    pending.append(pool.apply_async(_worker_task, (task,)))
                # Ready heads go at once; with a pool, wait for the head only once the window is full.
                while pending and (isinstance(pending[0], _Ready) or len(pending) >= 2 * workers):
                    finish(pending.popleft().get())
            while pending:
                finish(pending.popleft().get())
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()

    by_name = {r["name"]: r for r in read_records(pairs_path)}
    records = [by_name[names[k]] for k in selected if names[k] in by_name]
    summary = {"method": method, "data": data_label, "options": header["options"], "workers": workers,
               "scheduler": scheduler, "threads": threads, **summarise(records)}
    write_text(out / SUMMARY_FILE, json.dumps(summary, indent=1, allow_nan=False) + "\n")
    if plots and records:
        from .plots import write_plots

        write_plots(records, out, title=method)
        _before_after(dataset, records, out / "before_after.png", method)
    summary["records"] = records
    return summary


def _before_after(dataset, records: list[dict], path: Path, method: str) -> None:
    """The first successful pair (else the first with an estimate), before and after moving
    its source by the estimate."""
    record = next((r for r in records if r["success"]), None) or next((r for r in records if r["T_est"] is not None), None)
    if record is None:
        return
    from ..viz import plot_before_after

    source, target, _, _ = dataset[record["index"]]
    verdict = "success" if record["success"] else record["status"]
    rre = "n/a" if record["rre"] is None else f"{record['rre']:.2f} deg"
    rte = "n/a" if record["rte"] is None else f"{record['rte']:.3f}"
    plot_before_after(source, target, np.array(record["T_est"]), path,
                      title=f"{method} on {record['name']}: RRE {rre}, RTE {rte} ({verdict})")

