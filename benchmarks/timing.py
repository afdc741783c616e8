"""Shared timing, table and RESULTS.md helpers for the benchmark scripts in this folder.

Nothing here imports gcnet or a peer library: it only times callables and formats results.
"""

from __future__ import annotations

import datetime as _dt
import gc
import math
import os
import platform
import re
import statistics
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable


@dataclass
class Timing:
    """Wall-clock times (seconds) of the timed runs of one callable, warm-up excluded."""

    times: list[float]
    result: Any = field(default=None, repr=False)  # the last run's return value, for sanity checks

    @property
    def median_ms(self) -> float:
        return statistics.median(self.times) * 1e3

    @property
    def min_ms(self) -> float:
        return min(self.times) * 1e3

    @property
    def runs(self) -> int:
        return len(self.times)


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
# Tables


def fmt_ms(ms: float) -> str:
    if ms >= 100:
        return f"{ms:.0f}"
    if ms >= 10:
        return f"{ms:.1f}"
    if ms >= 1:
        return f"{ms:.2f}"
    return f"{ms:.3f}"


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


# --------------------------------------------------------------------------------------------
# Machine description and RESULTS.md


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


def git_revision(repo: Path) -> str:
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
# Interference: how much CPU other processes (and the hypervisor) took while we were timing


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


def print_summary(n_pass: int, n_targets: int, elapsed_s: float, waited_s: float, load_line: str,
                  warnings: list[str], warnings_title: str = "SANITY WARNINGS:") -> None:
    """The closing lines every benchmark prints after its tables."""
    print(f"\ntargets: {n_pass}/{n_targets} PASS; total {elapsed_s:.0f} s"
          + (f" ({waited_s:.0f} s of it waiting for an idle machine)" if waited_s >= 1 else ""))
    print(load_line)
    if warnings:
        print(f"\n{warnings_title}")
        for w in warnings:
            print(f"  - {w}")


def write_results_section(path: Path, script: str, flags: str, quick: bool, elapsed_s: float, waited_s: float,
                          versions: dict[str, str], method_lines: list[str], blocks: list[str], n_pass: int,
                          n_targets: int, warnings: list[str]) -> None:
    """Replace today's section of ``script`` in RESULTS.md: command, machine, versions, the
    script's own method notes, its tables (``blocks``), the target count and any warnings."""
    usable, logical = core_counts()
    cmd = f"python benchmarks/{script}{flags}"
    heading = f"{today()} · {script}{' --quick' if quick else ''} · {platform.machine()} · {cpu_model()}"
    lines = [
        f"- Command: `{cmd}` ({elapsed_s:.0f} s in all"
        + (f", {waited_s:.0f} s of it waiting for an idle machine)" if waited_s >= 1 else ")"),
        f"- Machine: `{platform.machine()}`, {cpu_model()}, {usable} usable cores ({logical} logical CPUs)",
        "- Versions: " + ", ".join(f"{k} {v}" for k, v in versions.items()),
        *method_lines,
    ]
    for block in blocks:
        lines += ["", block]
    lines += ["", f"Targets: {n_pass}/{n_targets} PASS."]
    if warnings:
        lines += ["", "Sanity warnings:", *[f"- {w}" for w in warnings]]
    update_results(path, heading, "\n".join(lines))
    print(f"\nupdated {path}")
