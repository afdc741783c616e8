"""The harness every benchmark script in this folder shares, so that each script is its measurements.

* threads: ``threads_from_argv`` (before numpy or a peer loads: OpenMP reads OMP_NUM_THREADS once),
  the ``--threads`` flag and ``apply_threads`` (gcnet, OMP, torch and Open3D where loaded);
* the command line: ``argument_parser`` with the flags the scripts share;
* timing: ``measure`` (warm-up, median of runs, GC off) and ``Timing``;
* load: ``CpuMonitor`` (other processes' CPU time from /proc/stat), ``LoadTracker`` (waits for an
  idle machine, re-times disturbed measurements, the load averages before and after);
* the machine: ``environment`` (gcnet version and git commit, library versions, CPU, threads, date);
* tables: ``Row`` (one implementation on one input: ours or a peer), ``comparison_table`` (medians
  and the peer/ours or ours/peer ratio), ``Verdict`` and ``verdict_table`` (PASS/FAIL per target);
* inputs: ``shared_pairs`` (the real pairs of ``SHARED_DATA/pairs``: $GCNET_SHARED_DATA, else
  ``<repo>/../shared/data``, through PairFolder)
  and ``real_pair_rule`` (how the benchmarks judge each);
* KISS-Matcher, a peer no thread setting reaches: ``pin_to_cores`` (caps its TBB pool through the
  process's CPU affinity), ``kiss_register`` (one registration, clouds scaled up where the voxel is
  below what it accepts, ``kiss_scale``), ``widest_simd`` for the machine line;
* ``Session``: the above for one run of a script, ending in ``finish`` (summary, RESULTS.md section).

This module imports only the standard library at load; gcnet, torch and Open3D are touched only by
the functions that need them, so a script can import it before setting anything up.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import gc
import importlib
import importlib.metadata
import math
import os
import platform
import re
import shlex
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
# The real data: $GCNET_SHARED_DATA, else the shared/data folder beside the repository.
SHARED_DATA = Path(os.environ.get("GCNET_SHARED_DATA") or REPO.parent / "shared" / "data")
RESULTS = HERE / "RESULTS.md"
# --threads' default: $GCNET_BENCH_THREADS, else every core of this machine (RESULTS.md names the
# machine and thread count of each recorded run).
DEFAULT_THREADS = int(os.environ.get("GCNET_BENCH_THREADS") or os.cpu_count() or 1)
DISTURBED_SHARE = 0.05  # above this share of the CPUs taken by others, a run is flagged as disturbed
BUSY_SHARE = 0.10  # above this share, a measurement is redone (when retries are asked for)


# --------------------------------------------------------------------------------------------
# Threads


def threads_from_argv(argv: Sequence[str] | None = None, default: int = DEFAULT_THREADS) -> int:
    """The ``--threads N`` of the command line, read before argparse runs, and OMP_NUM_THREADS set to it.

    Call it before numpy or any peer library is imported: OpenMP runtimes (pykdtree's, OpenBLAS's)
    read OMP_NUM_THREADS once, when they load. A malformed value is left for argparse to reject.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    threads = default
    for i, arg in enumerate(argv):
        value = None
        if arg == "--threads" and i + 1 < len(argv):
            value = argv[i + 1]
        elif arg.startswith("--threads="):
            value = arg.split("=", 1)[1]
        if value is not None and value.isdigit() and int(value) > 0:
            threads = int(value)
    os.environ["OMP_NUM_THREADS"] = str(threads)
    return threads


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_threads_argument(parser: argparse.ArgumentParser, default: int = DEFAULT_THREADS) -> None:
    parser.add_argument("--threads", type=_positive_int, default=default, metavar="N",
                        help=f"threads for gcnet and every peer library (default {default})")


def apply_threads(threads: int) -> list[str]:
    """Cap gcnet and the loaded libraries at ``threads``; returns what was set, for the report.

    torch and Open3D are capped only when the script has imported them (importing them here would
    cost seconds and load what a script does not use). Open3D needs its own cap: its TBB threads
    ignore OMP_NUM_THREADS.
    """
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import gcnet

    gcnet.set_num_threads(threads)
    applied = ["gcnet `set_num_threads` and `num_threads=`", "`OMP_NUM_THREADS`"]
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
        applied.append("`torch.set_num_threads`")
    if "open3d" in sys.modules:
        sys.modules["open3d"].utility.set_max_threads(threads)
        applied.append("`open3d.utility.set_max_threads`")
    return applied


def pin_to_cores(threads: int) -> str:
    """Pin this process to ``threads`` of its usable CPUs (the lowest-numbered ones) when it may
    use more; returns a note for the report's threads line saying which it was.

    Why: KISS-Matcher runs on TBB, and kiss_matcher 1.0.2 offers no thread setting (none in
    KISSMatcherConfig, no module function) while TBB ignores OMP_NUM_THREADS; TBB sizes its pool
    from the process's CPU affinity when it first runs, so the pin must come before any
    registration. Every library of the process then shares those CPUs, which keeps the
    comparison fair.
    """
    usable = sorted(os.sched_getaffinity(0))
    if threads >= len(usable):
        return (f"KISS-Matcher's TBB (no thread setting) on the process's {len(usable)} usable CPUs: "
                "no pinning needed")
    cores = usable[:threads]
    os.sched_setaffinity(0, cores)
    return (f"process pinned to CPUs {','.join(map(str, cores))} with `os.sched_setaffinity`: the cap of "
            "KISS-Matcher's TBB, which has no thread setting")


def import_gcnet(attempts: int = 5, pause_s: float = 60.0):
    """``import gcnet`` and its native extension, retried for a few minutes: on the shared
    development machine gcnet is rebuilt in place now and then, and the extension is briefly absent."""
    for k in range(attempts):
        try:
            gcnet = importlib.import_module("gcnet")
            importlib.import_module("gcnet.geometry")  # loads gcnet._native
            return gcnet
        except ImportError as exc:
            if k == attempts - 1:
                raise
            print(f"importing gcnet failed ({exc}); retrying in {pause_s:.0f} s", flush=True)
            for name in [m for m in sys.modules if m == "gcnet" or m.startswith("gcnet.")]:
                del sys.modules[name]
            time.sleep(pause_s)
    raise AssertionError("unreachable")


# --------------------------------------------------------------------------------------------
# The command line


def argument_parser(doc: str, *, quick: str | None = None, results: bool = True) -> argparse.ArgumentParser:
    """A parser with the flags every benchmark shares: ``--threads``, ``--wait-idle`` and, when
    the script records results, ``--no-write`` and ``--results``; ``--quick`` when ``quick`` (its
    help text) is given. The description is the module docstring's first paragraph."""
    parser = argparse.ArgumentParser(description=doc.strip().split("\n\n")[0])
    if quick is not None:
        parser.add_argument("--quick", action="store_true", help=quick)
    if results:
        parser.add_argument("--no-write", action="store_true", help="print only: leave RESULTS.md alone")
        parser.add_argument("--results", type=Path, default=RESULTS, metavar="FILE",
                            help="the results file to update (default benchmarks/RESULTS.md)")
    parser.add_argument(
        "--wait-idle", type=float, default=0.0, metavar="SECONDS",
        help="before each measurement, wait up to SECONDS for other processes to leave the CPUs "
        "(< 10%% busy); for shared machines. Default 0: do not wait",
    )
    add_threads_argument(parser)
    return parser


# --------------------------------------------------------------------------------------------
# Timing


class _Times:
    """The median (what gets reported), minimum and count of a ``times`` list of seconds."""

    times: list[float]

    @property
    def median_ms(self) -> float:
        return statistics.median(self.times) * 1e3

    @property
    def min_ms(self) -> float:
        return min(self.times) * 1e3

    @property
    def runs(self) -> int:
        return len(self.times)


@dataclass
class Timing(_Times):
    """Wall-clock times (seconds) of the timed runs of one callable, warm-up excluded."""

    times: list[float]
    result: Any = field(default=None, repr=False)  # the last run's return value, for sanity checks


def measure(
    fn: Callable[..., Any],
    *,
    setup: Callable[[], tuple] | None = None,
    warmup: int = 1,
    min_runs: int = 5,
    max_runs: int = 30,
    budget_s: float = 1.0,
) -> Timing:
    """Time ``fn`` after ``warmup`` untimed calls; the median of the runs is what gets reported.

    The number of timed runs is ``min_runs``, raised towards ``max_runs`` for fast callables so
    that the timed runs take about ``budget_s`` in all. ``setup``, when given, is called before
    every run (warm-up included) outside the timed region and its tuple is passed to ``fn``: use
    it for work a peer needs but that we do not want to charge it (e.g. building a fresh
    container that the timed call mutates). The garbage collector is off during each run.
    """
    if min_runs < 1 or warmup < 0:
        raise ValueError("min_runs must be >= 1 and warmup >= 0")
    result = None
    first = None
    for _ in range(warmup):
        args = setup() if setup is not None else ()
        t0 = time.perf_counter()
        result = fn(*args)
        first = time.perf_counter() - t0
    runs = min_runs
    if first is not None and first > 0:
        runs = max(min_runs, min(max_runs, math.ceil(budget_s / first)))
    times = []
    for _ in range(runs):
        args = setup() if setup is not None else ()
        gc.collect()
        gc.disable()
        try:
            t0 = time.perf_counter()
            result = fn(*args)
            times.append(time.perf_counter() - t0)
        finally:
            gc.enable()
    return Timing(times, result)


# --------------------------------------------------------------------------------------------
# Load: how much CPU other processes (and the hypervisor) took while we were timing


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for ln in f:
                if ln.startswith("model name"):
                    return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def core_counts() -> tuple[int, int]:
    """(cores usable by this process, logical CPUs of the machine)."""
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count() or 1
    return usable, os.cpu_count() or usable


def _proc_stat() -> tuple[float, float] | None:
    """(busy, steal) CPU-seconds of the whole machine since boot, from /proc/stat."""
    try:
        with open("/proc/stat", encoding="utf-8") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    v = [int(x) for x in fields[1:]]
    v += [0] * (8 - len(v))
    user, nice, system, _idle, _iowait, irq, softirq, steal = v[:8]  # user includes guest time
    tick = os.sysconf("SC_CLK_TCK")
    return (user + nice + system + irq + softirq) / tick, steal / tick


class CpuMonitor:
    """Compare the machine's busy CPU time with this process's own over an interval.

    ``others_cpu_s`` is CPU time used by other processes while the benchmark ran: with 2 cores
    and 2 threads per library, any of it slows the timings down and makes them noisy.
    """

    def __init__(self):
        self._t0 = time.perf_counter()
        self._own0 = sum(os.times()[:2])
        self._stat0 = _proc_stat()

    def report(self) -> dict[str, float] | None:
        stat = _proc_stat()
        if stat is None or self._stat0 is None:
            return None
        wall = time.perf_counter() - self._t0
        own = sum(os.times()[:2]) - self._own0
        busy = stat[0] - self._stat0[0]
        steal = stat[1] - self._stat0[1]
        cores = core_counts()[1]
        others = max(0.0, busy - own)
        return {
            "wall_s": wall,
            "own_cpu_s": own,
            "others_cpu_s": others,
            "steal_s": steal,
            "others_share": others / max(wall * cores, 1e-9),
            "steal_share": steal / max(wall * cores, 1e-9),
        }


def others_share(window_s: float = 0.25) -> float | None:
    """Share of the machine's CPUs used by other processes over the next ``window_s`` seconds."""
    mon = CpuMonitor()
    time.sleep(window_s)
    rep = mon.report()
    return None if rep is None else rep["others_share"] + rep["steal_share"]


def wait_for_idle(max_wait_s: float, threshold: float = 0.1, window_s: float = 0.25) -> float:
    """Sleep until other processes use less than ``threshold`` of the CPUs, at most ``max_wait_s``.

    Returns the seconds waited. Does nothing when ``max_wait_s`` <= 0 or /proc/stat is missing.
    """
    if max_wait_s <= 0:
        return 0.0
    t0 = time.perf_counter()
    while True:
        share = others_share(window_s)
        waited = time.perf_counter() - t0
        if share is None or share < threshold or waited >= max_wait_s:
            return waited


def load_share(others_cpu_s: float, wall_s: float, load_known: bool = True) -> float | None:
    """Other processes' share of the machine's CPUs during ``wall_s`` seconds of timing."""
    if not load_known or wall_s <= 0:
        return None
    return others_cpu_s / (wall_s * core_counts()[1])


def _loadavg() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


@dataclass
class Sample:
    """One measurement under a CpuMonitor: its Timing and what other processes took meanwhile."""

    timing: Timing
    others_cpu_s: float | None  # other processes' CPU-seconds plus hypervisor steal; None: unknown
    wall_s: float

    @property
    def share(self) -> float | None:
        return None if self.others_cpu_s is None else load_share(self.others_cpu_s, self.wall_s)


def combined_share(samples: Sequence[Sample]) -> float | None:
    """Other processes' share of the CPUs over several measurements together; None if any is unknown."""
    if not samples or any(s.others_cpu_s is None for s in samples):
        return None
    return load_share(sum(s.others_cpu_s for s in samples), sum(s.wall_s for s in samples))


class LoadTracker:
    """Measurements under load monitoring, and the load over the whole run.

    Before every measurement (every attempt) it waits up to ``wait_idle_s`` for an idle machine.
    A measurement during which other processes took more than ``busy_share`` of the CPUs is
    repeated up to ``retries`` times and the least disturbed attempt is kept. The 1-minute load
    average is read when the tracker starts and again in ``load_lines``.
    """

    def __init__(self, wait_idle_s: float = 0.0, retries: int = 0, busy_share: float = BUSY_SHARE):
        self.wait_idle_s = wait_idle_s
        self.retries = max(0, retries)
        self.busy_share = busy_share
        self.waited_s = 0.0
        self.timed_wall_s = 0.0  # wall time spent measuring (waits excluded), over all attempts
        self.others_cpu_s = 0.0  # CPU time other processes (and hypervisor steal) took meanwhile
        self.load_known = True
        self.retried = 0  # measurements repeated because other processes were busy
        self.loadavg_before = _loadavg()

    def run(self, attempt: Callable[[], Timing]) -> Sample:
        """Run ``attempt`` (one whole measurement, returning its Timing) under a CpuMonitor."""
        best = None
        for k in range(self.retries + 1):
            self.waited_s += wait_for_idle(self.wait_idle_s)
            mon = CpuMonitor()
            t = attempt()
            rep = mon.report()
            if rep is None:
                self.load_known = False
                sample = Sample(t, None, 0.0)
            else:
                others = rep["others_cpu_s"] + rep["steal_s"]
                self.others_cpu_s += others
                self.timed_wall_s += rep["wall_s"]
                sample = Sample(t, others, rep["wall_s"])
            share = sample.share
            if best is None or (share is not None and best.share is not None and share < best.share):
                best = sample
            if share is None or share <= self.busy_share:
                break
            if k < self.retries:
                self.retried += 1
                print(f"    (other processes took {share:.0%} of the CPUs: timing again)", flush=True)
        return best

    def measure(self, fn: Callable[..., Any], **options) -> Sample:
        """``measure(fn, **options)`` under the tracker."""
        return self.run(lambda: measure(fn, **options))

    def share(self) -> float | None:
        """Other processes' share of the CPUs over every measurement so far."""
        return load_share(self.others_cpu_s, self.timed_wall_s, self.load_known)

    def busy_warning(self) -> str | None:
        """A warning when the load average says the machine is already busy (read at the start)."""
        usable = core_counts()[0]
        if self.loadavg_before is None or self.loadavg_before < 0.5 * usable:
            return None
        return (f"the machine is busy: 1-minute load average {self.loadavg_before:.2f} on {usable} cores before "
                "timing; timings will be slow and noisy (see --wait-idle)")

    def load_lines(self, kept: float | None = None) -> list[str]:
        """The load over the run: other processes' CPU (over all attempts, and over the kept
        measurements when ``kept`` is given) and the load averages before and after."""
        share = self.share()
        if share is None:
            line = "CPU used by other processes while timing: unknown (nothing measured, or no /proc/stat)"
        else:
            judged = share if kept is None else kept
            line = (f"CPU used by other processes (and hypervisor steal) while timing: {self.others_cpu_s:.1f} CPU-s, "
                    f"{share:.0%} of the machine")
            if self.retries:
                line += f" over all attempts ({self.retried} measurements redone)"
            if kept is not None:
                line += f", {kept:.0%} over the measurements kept"
            if judged > DISTURBED_SHARE:
                line += " -- TIMINGS DISTURBED, rerun on an idle machine (see --wait-idle)"
        after = _loadavg()
        if self.loadavg_before is None or after is None:
            return [line]
        return [line, f"1-minute load average: {self.loadavg_before:.2f} before, {after:.2f} after "
                      f"(our own threads included), {core_counts()[0]} usable cores"]


# --------------------------------------------------------------------------------------------
# The machine and versions


def git_revision(repo: Path = REPO) -> str:
    try:
        rev = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(
            ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, timeout=10
        )
        if rev.returncode != 0:
            return "unknown"
        return rev.stdout.strip() + (" (uncommitted changes)" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def today() -> str:
    return _dt.date.today().isoformat()


def package_version(dist: str, module: str | None = None) -> str | None:
    """The installed version of distribution ``dist`` without importing it (torch takes seconds);
    the loaded module's ``__version__`` when the distribution has no metadata; None if neither."""
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        loaded = sys.modules.get(module or dist)
        return getattr(loaded, "__version__", None) if loaded is not None else None


COMMON_PACKAGES = ("numpy", "torch", "open3d")


def versions(packages: Sequence[str] = ()) -> dict[str, str]:
    """gcnet (with its git commit), python, numpy, torch, open3d and ``packages``, where installed."""
    import gcnet

    out = {"gcnet": f"{gcnet.__version__} (git {git_revision()})", "python": platform.python_version()}
    for dist in dict.fromkeys([*COMMON_PACKAGES, *packages]):
        v = package_version(dist, dist.replace("-", "_"))
        if v is not None:
            out[dist] = v
    return out


def foreign_gcnet() -> str | None:
    """Where gcnet was imported from, when that is not this checkout (an installed copy of other
    code, whose numbers the header's git commit would misattribute); None when it is."""
    import gcnet

    where = Path(gcnet.__file__).resolve().parent
    return None if where.is_relative_to(REPO) else str(where)


def machine_line() -> str:
    usable, logical = core_counts()
    return f"`{platform.machine()}`, {cpu_model()}, {usable} usable cores ({logical} logical CPUs)"


# CPU flag (from /proc/cpuinfo) -> name, widest first
_SIMD_FLAGS = (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"), ("sse4_2", "SSE4.2"), ("sve", "SVE"),
               ("asimd", "NEON"))


def widest_simd() -> str:
    """The widest SIMD extension the CPU reports ("AVX2", "AVX-512", ...; "unknown" without /proc/cpuinfo)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            flags = next((set(ln.split(":", 1)[1].split()) for ln in f if ln.startswith(("flags", "Features"))), set())
    except OSError:
        return "unknown"
    return next((name for flag, name in _SIMD_FLAGS if flag in flags), "none")


# --------------------------------------------------------------------------------------------
# Tables


def fmt_ms(ms: float) -> str:
    if ms >= 100:
        return f"{ms:.0f}"
    if ms >= 10:
        return f"{ms:.1f}"
    if ms >= 1:
        return f"{ms:.2f}"
    return f"{ms:.3f}"


def fmt_share(share: float | None) -> str:
    return "?" if share is None else f"{share:.0%}"


def markdown_table(headers: list[str], rows: list[list[str]], align: str | None = None) -> str:
    """A GitHub markdown table, columns padded so that it also reads well in a terminal."""
    cells = [headers] + rows
    widths = [max(len(str(r[i])) for r in cells) for i in range(len(headers))]
    align = align or "l" * len(headers)

    def line(r):
        out = []
        for i, c in enumerate(r):
            c = str(c)
            out.append(c.rjust(widths[i]) if align[i] == "r" else c.ljust(widths[i]))
        return "| " + " | ".join(out) + " |"

    sep = "|" + "|".join(("-" * (w + 1) + ":") if a == "r" else ("-" * (w + 2)) for w, a in zip(widths, align)) + "|"
    return "\n".join([line(headers), sep] + [line(r) for r in rows])


@dataclass
class Row(_Times):
    """One implementation (ours or a peer) measured on one input.

    ``key`` names what was measured on what (the leading columns: e.g. kernel, input, points);
    rows with the same key are compared. ``columns`` are the benchmark's own trailing columns
    (an output summary, errors), ``data`` its own payload (e.g. per-run errors for its verdicts).
    """

    key: tuple[str, ...]
    impl: str
    ours: bool
    times: list[float]  # seconds of the timed runs
    others: float | None = None  # share of the machine's CPUs other processes took meanwhile
    columns: dict[str, str] = field(default_factory=dict)
    note: str = ""
    data: Any = field(default=None, repr=False)


def find_row(rows: Sequence[Row], key: tuple[str, ...], impl: str) -> Row | None:
    return next((r for r in rows if r.key == key and r.impl == impl), None)


def ratio(rows: Sequence[Row], row: Row, direction: str = "peer/ours", peer: str | None = None) -> float | None:
    """``row``'s ratio within its key: "peer/ours" (a peer's median over ours: > 1, gcnet faster;
    None for our row) or "ours/peer" (our median over ``peer``'s, or the key's only peer's:
    < 1, gcnet faster; None for the peer's row)."""
    same = [r for r in rows if r.key == row.key]
    if direction == "peer/ours":
        if row.ours:
            return None
        base = next(r for r in same if r.ours)
        return row.median_ms / base.median_ms
    if direction == "ours/peer":
        if not row.ours:
            return None
        base = next(r for r in same if not r.ours and (peer is None or r.impl == peer))
        return row.median_ms / base.median_ms
    raise ValueError(f"direction must be 'peer/ours' or 'ours/peer', got {direction!r}")


def comparison_table(rows: Sequence[Row], key_headers: Sequence[str], *, direction: str = "peer/ours",
                     peer: str | None = None, impl_header: str = "implementation", ratio_header: str | None = None,
                     column_headers: Sequence[str] = (), note_header: str | None = "note", key_align: str = "",
                     column_align: str = "") -> str:
    """The rows as a table: key columns, implementation, median ms, runs, ratio (the reference
    row reads "ours" or "peer"), the benchmark's columns, others' CPU share and the note."""
    headers = [*key_headers, impl_header, "median ms", "runs", ratio_header or direction, *column_headers,
               "others' CPU"] + ([note_header] if note_header else [])
    align = (key_align or "l" * len(key_headers)) + "lrrr" + (column_align or "l" * len(column_headers)) + "r"
    align += "l" if note_header else ""
    reference = "ours" if direction == "peer/ours" else "peer"
    body = []
    for r in rows:
        x = ratio(rows, r, direction, peer)
        body.append([*r.key, r.impl, fmt_ms(r.median_ms), str(r.runs), reference if x is None else f"{x:.2f}x",
                     *(r.columns.get(h, "") for h in column_headers), fmt_share(r.others)]
                    + ([r.note] if note_header else []))
    return markdown_table(headers, body, align)


def kept_share(rows: Sequence[Row]) -> float | None:
    """Others' CPU share over the measurements kept in the tables (weighted by their timed seconds)."""
    kept = [(r.others, sum(r.times)) for r in rows]
    if not kept or any(o is None for o, _ in kept):
        return None
    return sum(o * w for o, w in kept) / max(sum(w for _, w in kept), 1e-9)


@dataclass
class Verdict:
    """One target: what it asks, on which input, what was measured, what it requires, and the outcome."""

    target: str
    input: str
    measured: str
    required: str
    passed: bool


def ratio_verdict(rows: Sequence[Row], text: str, input_label: str, key: tuple[str, ...], peer: str, need: float,
                  strict: bool = False) -> Verdict | None:
    """A target on a peer/ours ratio: ``peer``'s median >= ``need`` times ours (> when ``strict``)
    on the rows of ``key``, reported as ``input_label``; None when that peer did not run there."""
    row = find_row(rows, key, peer)
    if row is None:
        return None
    x = ratio(rows, row)
    sign = ">" if strict else ">="
    return Verdict(text, input_label, f"{x:.2f}x", f"{sign} {need:g}x",
                   x > need if strict else x >= need)


def verdict_table(verdicts: Sequence[Verdict], measured_header: str = "measured") -> str:
    rows = [[v.target, v.input, v.measured, v.required, "PASS" if v.passed else "FAIL"] for v in verdicts]
    return markdown_table(["target", "input", measured_header, "required", "verdict"], rows, align="llrrl")


# --------------------------------------------------------------------------------------------
# Inputs


def real_pair_rule(name: str) -> tuple[str, float, float] | None:
    """(kind, max RRE deg, max RTE m) by which the benchmarks judge a shared real pair, from its
    name: 3DMatch and 3DLoMatch 15 deg / 0.3 m, LiDAR 15 deg / 0.5 m, the bunny 5 deg / 0.3 m;
    None: a pair no benchmark uses. Both bounds are strict."""
    if name.startswith("3dmatch-"):
        return "3dmatch", 15.0, 0.3
    if name.startswith("3dlomatch-"):
        return "3dlomatch", 15.0, 0.3
    if name.startswith("lidar-"):
        return "lidar", 15.0, 0.5
    if "bunny" in name:
        return "bunny", 5.0, 0.3
    return None


def shared_pairs(prefixes: Sequence[str] = ()) -> list:
    """The real pairs under ``SHARED_DATA / "pairs"`` (gcnet.data.Pair tuples, in name order),
    those whose name starts with one of ``prefixes`` when given; [] when the folder is absent."""
    root = SHARED_DATA / "pairs"
    if not root.is_dir():
        return []
    from gcnet.data import PairFolder

    folder = PairFolder(root)
    return [folder[name] for name in folder.names if not prefixes or name.startswith(tuple(prefixes))]


# --------------------------------------------------------------------------------------------
# KISS-Matcher (a benchmark peer only; gcnet never imports it)


KISS_MIN_VOXEL = 0.01  # KISS-Matcher refuses small voxels ("Too small voxel size"); kept above 1 cm
KISS_STAGES = ("extraction", "matching", "rejection", "solver")  # its per-stage timers (get_<stage>_time)


def kiss_scale(voxel: float, min_voxel: float = KISS_MIN_VOXEL) -> float:
    """The factor KISS-Matcher's inputs are multiplied by: 1 when ``voxel`` (m) >= ``min_voxel``,
    else ``min_voxel / voxel`` (the voxel, scaled with the clouds, is then exactly ``min_voxel``)."""
    if not voxel > 0:
        raise ValueError(f"voxel must be > 0, got {voxel}")
    return 1.0 if voxel >= min_voxel else min_voxel / voxel


@dataclass
class KissOutcome:
    """One KISS-Matcher registration, in the caller's units (the scale undone)."""

    transformation: Any  # float64 (4, 4) T_target_source: p_target = R p_source + t
    valid: bool  # KISS-Matcher's own verdict (its "converged")
    stages: dict[str, float]  # seconds per stage (KISS_STAGES), KISS-Matcher's own timers
    scale: float  # the factor both clouds and the voxel were multiplied by (kiss_scale)


def _kiss_estimate(source, target, voxel: float):
    """(rotation (3, 3), translation (3,), valid, stage seconds) of kiss_matcher on float32 clouds."""
    import kiss_matcher

    matcher = kiss_matcher.KISSMatcher(kiss_matcher.KISSMatcherConfig(float(voxel)))
    sol = matcher.estimate(source, target)
    stages = {s: float(getattr(matcher, f"get_{s}_time")()) for s in KISS_STAGES}
    return sol.rotation, sol.translation, bool(sol.valid), stages


def kiss_register(source, target, voxel: float, *, min_voxel: float = KISS_MIN_VOXEL,
                  estimate: Callable | None = None) -> KissOutcome:
    """Register (N, 3) ``source`` onto (M, 3) ``target`` (any float dtype, metres) with KISS-Matcher
    at ``voxel``; ``estimate`` (the same signature as ``_kiss_estimate``) replaces it in tests.

    Below ``min_voxel`` both clouds and the voxel are multiplied by ``kiss_scale(voxel)``: a rigid
    motion of the scaled clouds has the same rotation and its translation times the scale, so the
    translation is divided by it again. The clouds go in as float32 (KISS-Matcher's type).
    """
    import numpy as np

    for name, cloud in (("source", source), ("target", target)):
        if np.shape(cloud)[0] < 3:  # kiss_matcher 1.0.2 segfaults on an empty cloud
            raise ValueError(f"{name} must hold at least 3 points, got {np.shape(cloud)[0]}")
    scale = kiss_scale(voxel, min_voxel)
    src = np.ascontiguousarray(np.asarray(source, dtype=np.float64) * scale, dtype=np.float32)
    tgt = np.ascontiguousarray(np.asarray(target, dtype=np.float64) * scale, dtype=np.float32)
    R, t, valid, stages = (estimate or _kiss_estimate)(src, tgt, voxel * scale)
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3) / scale
    return KissOutcome(T, bool(valid), dict(stages), scale)


# --------------------------------------------------------------------------------------------
# RESULTS.md


RESULTS_HEADER = """# gcnet benchmark results

Each section is one run of a script in this folder, on the machine it names. Sections are keyed
by date, script and machine: rerunning on the same day and machine replaces that section, other
sections are kept. Ratios are peer median / gcnet median (> 1: gcnet is faster).
"""


def update_results(path: Path, heading: str, body: str) -> None:
    """Insert or replace the ``## heading`` section of ``path`` (created if missing)."""
    text = path.read_text(encoding="utf-8") if path.exists() else RESULTS_HEADER
    section = f"## {heading}\n\n{body.strip()}\n"
    pattern = re.compile(rf"^## {re.escape(heading)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(text):
        text = pattern.sub(lambda _m: section + "\n", text, count=1)
    else:
        text = text.rstrip() + "\n\n" + section
    path.write_text(text.rstrip() + "\n", encoding="utf-8")


# --------------------------------------------------------------------------------------------
# One run of a benchmark script


class Session:
    """One run of a benchmark: threads applied, the version header printed, load tracked,
    warnings collected; ``finish`` prints the tables and the summary and writes RESULTS.md.

    Create it after the script has imported its peers (so that their thread caps apply).
    """

    def __init__(self, script_file: str, args: argparse.Namespace, title: str, *, argv: Sequence[str] | None = None,
                 packages: Sequence[str] = (), thread_notes: Sequence[str] = (), retries: int = 0):
        self.script = Path(script_file).name
        self.args = args
        self.argv = list(sys.argv[1:] if argv is None else argv)
        self.threads = args.threads
        self.thread_notes = [*apply_threads(self.threads), *thread_notes]
        self.load = LoadTracker(getattr(args, "wait_idle", 0.0), retries)
        self.warnings: list[str] = []
        self.started = time.perf_counter()
        self.versions = versions(packages)
        print(f"{title} ({self.script}, {today()})")
        print("  " + ", ".join(f"{k} {v}" for k, v in self.versions.items()))
        print(f"  {machine_line().replace('`', '')}; {self.threads} threads for every library", flush=True)
        foreign = foreign_gcnet()
        if foreign:
            self.warn(f"gcnet is imported from {foreign}, not from this checkout ({REPO}): the git commit "
                      "above is not the code being timed")
        busy = self.load.busy_warning()
        if busy:
            print(f"  WARNING: {busy}", flush=True)

    def warn(self, message: str) -> None:
        """A sanity warning: printed now, listed again in the summary and RESULTS.md."""
        self.warnings.append(message)
        print(f"    SANITY WARNING: {message}", flush=True)

    def threads_line(self) -> str:
        return f"- Threads: {self.threads} for every library ({', '.join(self.thread_notes)})"

    def finish(self, blocks: Sequence[str], verdicts: Sequence[Verdict], method_lines: Sequence[str], *,
               kept: float | None = None, quick: bool = False, measured_header: str = "measured",
               warnings_title: str = "SANITY WARNINGS:") -> int:
        """Print ``blocks`` (tables, text) and the verdicts, then the summary; unless ``--no-write``,
        replace today's section of this script in the results file. Returns the exit status (0)."""
        elapsed = time.perf_counter() - self.started
        load_lines = self.load.load_lines(kept)
        blocks = list(blocks)
        if verdicts:
            blocks.append(verdict_table(verdicts, measured_header))
        n_pass = sum(v.passed for v in verdicts)
        for block in blocks:
            print()
            print(block)
        waited = self.load.waited_s
        print(f"\ntargets: {n_pass}/{len(verdicts)} PASS; total {elapsed:.0f} s"
              + (f" ({waited:.0f} s of it waiting for an idle machine)" if waited >= 1 else ""))
        for line in load_lines:
            print(line)
        if self.warnings:
            print(f"\n{warnings_title}")
            for w in self.warnings:
                print(f"  - {w}")
        if getattr(self.args, "no_write", True):
            return 0
        busy = self.load.busy_warning() is not None
        command = " ".join(["python", f"benchmarks/{self.script}", *map(shlex.quote, self.argv)])
        lines = [
            f"- Command: `{command}` ({elapsed:.0f} s in all"
            + (f", {waited:.0f} s of it waiting for an idle machine)" if waited >= 1 else ")"),
            f"- Machine: {machine_line()}",
            "- Versions: " + ", ".join(f"{k} {v}" for k, v in self.versions.items()),
            self.threads_line(),
            *method_lines,
            "- Load: " + "; ".join(load_lines) + (" -- the machine was busy before timing" if busy else ""),
        ]
        for block in blocks:
            lines += ["", block]
        lines += ["", f"Targets: {n_pass}/{len(verdicts)} PASS."]
        if self.warnings:
            lines += ["", "Sanity warnings:", *[f"- {w}" for w in self.warnings]]
        heading = f"{today()} · {self.script}{' --quick' if quick else ''} · {platform.machine()} · {cpu_model()}"
        update_results(self.args.results, heading, "\n".join(lines))
        print(f"\nupdated {self.args.results}")
        return 0
