"""Many pairs at once: :func:`register_many`, in this process or on a Dask cluster (issue 28).

One ``scheduler`` option, spelled the same in the API and on the command line:

* ``None``: a plain loop in this process (no Dask needed);
* ``"local:N"``: a ``dask.distributed.LocalCluster`` of N worker processes on this machine, one
  task at a time each (``threads_per_worker=1``), each worker's OpenMP threads set to
  ``max(1, cores // N)`` so that workers x threads fits the machine;
* ``"tcp://HOST:PORT"``: an existing scheduler (``dask scheduler`` + ``dask worker``, or
  dask-jobqueue); each worker's OpenMP threads are ``max(1, cores // nthreads)`` of its host.

Paths are sent as (absolute) paths and each worker reads its own files, so large arrays never
pass through the scheduler; arrays are sent with their task. Every pair gets the same options,
seed included, so a pair's pose does not depend on which worker ran it nor on how many threads
it had (:func:`gcnet.register` is thread-count independent): a distributed run gives the
in-process poses bit for bit. A pair whose reading or registration raises is that pair's result
(``converged=False``, ``info["reason"]`` naming the error); a worker that dies mid-pair has its
pair re-run elsewhere by Dask. Dask is imported only when a scheduler is given (the
``distributed`` extra).
"""

from __future__ import annotations

import os
import time
from typing import Callable, Iterable, Iterator

import numpy as np

from .result import RegistrationResult

__all__ = ["register_many", "iter_register", "map_on_dask", "parse_scheduler", "Scheduler"]


# ---------------------------------------------------------------------------- the scheduler


class Scheduler:
    """A parsed ``scheduler`` option: ``kind`` is "inprocess", "local" (``workers`` processes)
    or "address" (``address`` of an existing Dask scheduler)."""

    def __init__(self, kind: str, workers: int = 1, address: str | None = None):
        self.kind, self.workers, self.address = kind, workers, address

    def __repr__(self) -> str:
        return {"inprocess": "None", "local": f"'local:{self.workers}'"}.get(self.kind, repr(self.address))


def parse_scheduler(value) -> Scheduler:
    """``None`` / ``"local:N"`` (N >= 1) / ``"tcp://HOST:PORT"`` (any Dask address with a
    ``scheme://``) as a :class:`Scheduler`; anything else is a ValueError naming ``scheduler``."""
    if value is None:
        return Scheduler("inprocess")
    if not isinstance(value, str):
        raise TypeError(f"scheduler must be None, 'local:N' or a scheduler address 'tcp://HOST:PORT', "
                        f"got {type(value).__name__} {value!r}")
    if value.startswith("local:"):
        count = value[len("local:"):]
        if not count.isdigit() or int(count) < 1:
            raise ValueError(f"scheduler 'local:N' needs a positive whole N, got {value!r}")
        return Scheduler("local", workers=int(count))
    if "://" in value and value.split("://", 1)[1]:
        return Scheduler("address", address=value)
    raise ValueError(f"scheduler must be None, 'local:N' or a scheduler address such as 'tcp://HOST:PORT', "
                     f"got {value!r}")


# ---------------------------------------------------------------------------- one pair


def _failed(exc: BaseException) -> RegistrationResult:
    return RegistrationResult(transformation=np.eye(4), converged=False, score=0.0,
                              info={"reason": f"{type(exc).__name__}: {' '.join(str(exc).split())}"})


def _method_name(method: str) -> str:
    """A "module:attribute" method is registered on the fly (in each worker, too), as every door
    registers it (:func:`gcnet.methods.builder.resolve_name`)."""
    from .methods.builder import resolve_name

    return resolve_name(method)


def register_pair(index: int, source, target, method: str, options: dict) -> tuple[int, RegistrationResult, float]:
    """One pair's task (run in this process or in a worker): ``(index, result, seconds)``.
    ``source`` / ``target`` are paths (read here, by the worker) or (N, 3) arrays. Never
    raises: an error is a not-converged result whose ``info["reason"]`` names it."""
    from .api import register

    started = time.perf_counter()
    try:
        result = register(source, target, method=_method_name(method), **options)
    except Exception as exc:  # one pair's failure is that pair's result, never the batch's end
        result = _failed(exc)
    return index, result, time.perf_counter() - started


def _as_task_input(value):
    # a path goes as an absolute path (a worker's working folder may differ); arrays as they are
    return os.path.abspath(os.fspath(value)) if isinstance(value, (str, os.PathLike)) else value


def _thread_share(cores: int | None, tasks_at_once: int) -> int:
    return max(1, (cores or 1) // max(1, tasks_at_once))


def _threads_plugin(distributed, threads: int | None):
    """A worker plugin that sets a worker's OpenMP threads when it starts (restarted workers
    included): ``threads`` when given, else its host's cores over its concurrent tasks. Made
    here, not at module level, so that importing this module never imports Dask (a class
    defined in a function travels to the workers by value)."""

    class GCNetThreads(distributed.WorkerPlugin):
        name = "gcnet-threads"

        def __init__(self, threads: int | None):
            self.threads = threads

        def setup(self, worker) -> None:
            from gcnet.threads import set_num_threads

            set_num_threads(self.threads or max(1, (os.cpu_count() or 1) // max(1, worker.state.nthreads)))

    return GCNetThreads(threads)


# ---------------------------------------------------------------------------- the engine


def _distributed(feature: str):
    from .extras import require

    require("distributed", feature)
    import distributed

    return distributed


def iter_register(pairs: Iterable, *, method: str = "fpfh-gc", scheduler=None, progress: bool = True,
                  on_start: Callable[[int], None] | None = None,
                  **options) -> Iterator[tuple[int, RegistrationResult, float]]:
    """``(index, result, seconds)`` for each ``(index, source, target)`` of ``pairs``, as the
    pairs complete (in input order in-process). The engine under :func:`register_many` and
    ``gcnet batch``; ``on_start(total)`` is called once the pairs are counted."""
    plan = parse_scheduler(scheduler)
    tasks = [(int(i), _as_task_input(s), _as_task_input(t)) for i, s, t in pairs]
    if on_start:
        on_start(len(tasks))
    if not tasks:
        return
    from . import methods

    if _method_name(method) not in methods.available_methods():  # a misspelt method fails once, not per pair
        raise ValueError(f"method must be one of {', '.join(methods.available_methods())} or 'module:factory', "
                         f"got {method!r}")
    if plan.kind == "inprocess":
        for index, source, target in tasks:
            yield register_pair(index, source, target, method, options)
        return
    yield from map_on_dask(register_pair, ((i, s, t, method, options) for i, s, t in tasks), scheduler=scheduler,
                           threads=options.get("num_threads"), failed=lambda call, exc: (call[0], _failed(exc), 0.0))


def map_on_dask(function, calls: Iterable[tuple], *, scheduler, threads: int | None = None,
                failed: Callable[[tuple, Exception], object]) -> Iterator:
    """``function(*call)`` for each of ``calls`` on the Dask ``scheduler`` ("local:N" or an
    address), yielded as they complete. At most two tasks per worker thread (at least 8) are in
    flight, so a long list's inputs are never all held at once; ``calls`` is read as tasks end.
    A task the scheduler gives up on (its workers died more often than Dask's
    ``allowed-failures``) yields ``failed(call, exc)``; a worker that dies once has its task
    re-run elsewhere by Dask. ``threads``: each worker's OpenMP threads (None: cores / tasks)."""
    plan = parse_scheduler(scheduler)
    if plan.kind == "inprocess":
        raise ValueError("map_on_dask needs a scheduler: 'local:N' or a Dask scheduler address")
    distributed = _distributed(f"scheduler {plan!r}")
    with _client(distributed, plan, threads) as client:
        window = max(8, 2 * sum(client.nthreads().values()))
        calls = iter(calls)
        running, call_of = distributed.as_completed(), {}

        def submit_next() -> None:
            call = next(calls, None)
            if call is not None:
                future = client.submit(function, *call, pure=False)
                call_of[future.key] = call
                running.add(future)

        for _ in range(window):
            submit_next()
        for future in running:
            call = call_of.pop(future.key)
            try:
                value = future.result()
            except Exception as exc:  # the scheduler gave up on it (e.g. KilledWorker): that call's failure
                value = failed(call, exc)
            future.release()
            submit_next()
            yield value


class _client:
    """A Dask client on the planned cluster (a LocalCluster started and closed here for
    "local:N"), with the threads plugin registered."""

    def __init__(self, distributed, plan: Scheduler, threads: int | None):
        self.distributed, self.plan, self.threads, self.cluster = distributed, plan, threads, None

    def __enter__(self):
        d = self.distributed
        if self.plan.kind == "local":
            threads = self.threads or _thread_share(os.cpu_count(), self.plan.workers)
            self.cluster = d.LocalCluster(n_workers=self.plan.workers, threads_per_worker=1, processes=True,
                                          host="127.0.0.1", dashboard_address=":0")  # any free port: 8787 may be taken
            self.client = d.Client(self.cluster)
        else:
            self.client, threads = d.Client(self.plan.address), self.threads
        self.client.register_plugin(_threads_plugin(d, threads), name="gcnet-threads")
        return self.client

    def __exit__(self, *exc):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        return False


def _progress_bar(enabled: bool, total: int):
    from .evaluation.runner import _progress

    bar = _progress(enabled)
    task = bar.add_task("register", total=total, status="")
    return bar, task


def register_many(pairs: Iterable, *, method: str = "fpfh-gc", scheduler=None, progress: bool = True,
                  **options) -> list[RegistrationResult]:
    """Register many (source, target) pairs; the results in the input order.

    Args:
        pairs: an iterable of ``(source, target)``, each a path to a point file (read by the
            worker that runs the pair) or an (N, 3) array of real numbers, any form
            :func:`gcnet.register` takes.
        method: the method for every pair (as :func:`gcnet.register`'s ``method``; a
            "module:attribute" method is registered in each worker).
        scheduler: ``None`` (this process), ``"local:N"`` (N worker processes here) or a Dask
            scheduler address ``"tcp://HOST:PORT"``; see :mod:`gcnet.batch`. Dask is the
            ``distributed`` extra.
        progress: show a progress bar (on stderr).
        **options: :func:`gcnet.register`'s options (``seed``, ``voxel_size``, ...), the same for
            every pair, so the poses do not depend on the scheduler.

    Returns:
        list of RegistrationResult, one per pair in input order. A pair that failed (a missing
        file, bad points, a method's error, a worker lost more often than Dask allows) has
        ``converged=False``, ``score=0.0``, the identity and its error in ``info["reason"]``;
        ``info["seconds"]`` is each pair's wall time on its worker.
    """
    indexed = [(i, *_pair(p, i)) for i, p in enumerate(pairs)]
    results: list[RegistrationResult | None] = [None] * len(indexed)
    bar, task = _progress_bar(progress, len(indexed))
    with bar:
        for index, result, seconds in iter_register(indexed, method=method, scheduler=scheduler, **options):
            result.info.setdefault("seconds", seconds)
            results[index] = result
            bar.advance(task)
    return results  # type: ignore[return-value]


def _pair(pair, index: int) -> tuple:
    try:
        source, target = pair
    except (TypeError, ValueError):
        raise ValueError(f"pairs[{index}] must be a (source, target) pair, got {type(pair).__name__}") from None
    return source, target
