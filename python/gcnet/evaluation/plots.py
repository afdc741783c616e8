"""PNG plots of an evaluation run from its records (matplotlib, imported lazily, files only).

* ``rre_cdf.png`` / ``rte_cdf.png``: the fraction of pairs (all of them, so failures keep the
  curve below 1) whose error is at most x; a pair counts only when its estimate is ok
  (converged), so failed pairs never reach the curve. Dashed lines mark the thresholds of the
  success rules in use; the x axis ends at 3 times the largest threshold at most.
* ``inlier_ratio_hist.png``: the inlier ratios of the pairs that report one, with the 5 %
  feature-matching-recall threshold.
* ``score_reliability.png``: the reliability diagram of the verification score: per score bin
  (tenths), the fraction of poses that are right, against the diagonal of perfect calibration,
  with the number of poses per bin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from .records import RULES


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> None:
    # savefig into a temporary file that is renamed: a failed write keeps the previous picture
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)


def _cdf(records, key: str, threshold_index: int, unit: str, path: Path, title: str) -> None:
    plt = _pyplot()
    errors = np.array([r[key] if r["status"] == "ok" and r[key] is not None else np.inf for r in records], float)
    finite = np.sort(errors[np.isfinite(errors)])
    # The object rule's RTE is relative to the object's size: no line in the data's unit.
    thresholds = {rule: RULES[rule][threshold_index] for rule in sorted({r["rule"] for r in records})
                  if RULES.get(rule) and not (rule == "object" and threshold_index == 1)}
    # Show every threshold with room to spare; errors far beyond it leave the curve at the edge.
    largest = max(thresholds.values(), default=0.0)
    top = float(finite[-1]) * 1.05 if len(finite) else 1.0
    limit = max(min(top, 3 * largest) if largest else top, 1.2 * largest, 1e-6)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    if len(finite):
        xs = np.concatenate([[0.0], np.repeat(finite, 2), [max(limit, top)]])
        ys = np.concatenate([[0.0, 0.0], np.repeat(np.arange(1, len(finite) + 1) / len(errors), 2)])
        ax.plot(xs, ys, color="tab:blue", lw=1.8)
    ax.set_xlim(0, limit)
    for rule, value in thresholds.items():
        ax.axvline(value, color="tab:red", ls="--", lw=1, label=f"{rule} threshold {value:g} {unit}".strip())
    ax.set_ylim(0, 1.02)
    ax.set_xlabel(f"{key.upper()} ({unit})" if unit else key.upper())
    ax.set_ylabel("fraction of pairs with error <= x")
    ax.set_title(f"{title}: {key.upper()} of {len(records)} pairs ({len(finite)} with an ok estimate)", fontsize=10)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    _save(plt, fig, path)


def _inlier_hist(records, path: Path, title: str, fmr_threshold: float) -> None:
    plt = _pyplot()
    ratios = np.array([r["inlier_ratio"] for r in records if r["inlier_ratio"] is not None], float)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    if len(ratios):
        ax.hist(100 * ratios, bins=np.linspace(0, 100, 41), color="tab:blue", edgecolor="white")
    ax.axvline(100 * fmr_threshold, color="tab:red", ls="--", lw=1, label=f"FMR threshold {100 * fmr_threshold:g} %")
    ax.set_xlim(0, 100)
    ax.set_xlabel("inlier ratio of the putative correspondences (%)")
    ax.set_ylabel("pairs")
    ax.set_title(f"{title}: inlier ratio of {len(ratios)} pairs", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(plt, fig, path)


def _reliability(records, path: Path, title: str, bins: int = 10) -> None:
    plt = _pyplot()
    judged = [(r["score"], bool(r["correct"])) for r in records
              if r.get("score") is not None and r.get("correct") is not None and r["evaluated"]]
    scores = np.array([s for s, _ in judged], float)
    correct = np.array([c for _, c in judged], float)
    which = np.minimum((scores * bins).astype(int), bins - 1)
    centres = (np.arange(bins) + 0.5) / bins
    fig, ax = plt.subplots(figsize=(5.6, 5.0))
    ax.plot([0, 1], [0, 1], color="grey", ls="--", lw=1, label="perfect calibration")
    for b in range(bins):
        mask = which == b
        if mask.any():
            ax.bar(centres[b], correct[mask].mean(), width=0.9 / bins, color="tab:blue", alpha=0.8)
            ax.text(centres[b], min(correct[mask].mean() + 0.02, 0.97), str(int(mask.sum())), ha="center", fontsize=7)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("verification score (bins of 0.1; numbers: poses per bin)")
    ax.set_ylabel("fraction of poses that are right")
    ax.set_title(f"{title}: score reliability over {len(judged)} poses", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(plt, fig, path)


def write_plots(records: list[dict], out_dir, title: str = "", fmr_threshold: float = 0.05) -> list[Path]:
    """Write the four plots into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    paths = [out / "rre_cdf.png", out / "rte_cdf.png", out / "inlier_ratio_hist.png", out / "score_reliability.png"]
    _cdf(records, "rre", 0, "deg", paths[0], title)
    _cdf(records, "rte", 1, "", paths[1], title)
    _inlier_hist(records, paths[2], title, fmr_threshold)
    _reliability(records, paths[3], title)
    return paths
