"""The numbers of an evaluation run, from its per-pair records (:mod:`.records`), and their tables.

Definitions (each a plain function of the records, so anyone can recompute them):

* ``success_rate``: successful / evaluated pairs (the records' ``success`` and ``evaluated``);
  ``scene_success_rate``: the mean over scenes of the per-scene rate, when every evaluated pair
  has a ``meta.scene`` (3DMatch's scene recall), else null;
* ``success_rate_rre_rte``: for 3DMatch pairs judged by RMSE, the share of evaluated pairs that
  are ok with RRE < 15 deg and RTE < 0.3 (the alternative 3DMatch success criterion);
* ``rre_median`` / ``rre_mean`` / ``rte_median`` / ``rte_mean``: over the successful pairs (the
  benchmarks' convention; null without successes);
* ``inlier_ratio_mean`` / ``_median`` over the pairs that report one (``inlier_ratio_pairs``);
  ``feature_matching_recall``: share of those pairs with inlier ratio > 5 %, averaged per scene
  when every such pair has a scene;
* ``time_mean_seconds``: mean wall time of the method calls (pairs that could not be read have
  no time);
* ``mvp``: MVP-RG's L_R, L_t, L_RMSE (means of rre, rte, point_error over all pairs; NaN, written
  as null, if a pair has no estimate) when every pair is of kind "object";
* how often ``converged`` was right, over the evaluated pairs with an estimate, against the
  ground truth (the records' ``correct``: the pose within the pair's rule): ``correct``
  (how many), ``converged_precision`` = correct among converged, ``converged_recall`` =
  converged among correct, ``wrong_rejected`` = not converged among wrong; ``score_ece``: the
  verification score's expected calibration error (10 equal-width bins; null without scores);
* ``rule_text``: the rules in use, in words.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from .metrics import feature_matching_recall
from .records import RULE_TEXT


def calibration_error(scores, correct, bins: int = 10) -> float | None:
    """Expected calibration error: over ``bins`` equal-width score bins, the bin-size-weighted
    |mean score - fraction correct| (0 for a perfectly calibrated score); None without scores."""
    scores = np.asarray(scores, dtype=np.float64)
    correct = np.asarray(correct, dtype=np.float64)
    if not len(scores):
        return None
    which = np.minimum((scores * bins).astype(int), bins - 1)
    return float(sum(np.count_nonzero(which == b) / len(scores) * abs(scores[which == b].mean() - correct[which == b].mean())
                     for b in range(bins) if np.any(which == b)))


def flag_quality(records: list[dict]) -> dict:
    """How often ``converged`` was right (see the module docstring), over the evaluated records
    that have an estimate and a ground-truth verdict."""
    judged = [r for r in records if r["evaluated"] and r.get("correct") is not None]
    correct = np.array([bool(r["correct"]) for r in judged], bool)
    converged = np.array([bool(r.get("converged")) for r in judged], bool)
    scored = [(r["score"], r["correct"]) for r in judged if r.get("score") is not None]
    def rate(hits, pool):
        return float(np.mean(hits[pool])) if pool.any() else None
    return {
        "judged": len(judged),
        "correct": int(correct.sum()),
        "converged_precision": rate(correct, converged),
        "converged_recall": rate(converged, correct),
        "wrong_rejected": rate(~converged, ~correct),
        "score_ece": calibration_error([s for s, _ in scored], [c for _, c in scored]),
    }


def _stat(values, fn):
    return float(fn(values)) if len(values) else None


def _scene_rate(records, flag: str):
    scenes = [r.get("meta", {}).get("scene") for r in records]
    if not records or any(s is None for s in scenes):
        return None
    rates = [np.mean([r[flag] for r, s in zip(records, scenes) if s == scene]) for scene in dict.fromkeys(scenes)]
    return float(np.mean(rates))


def _nan_mean(values) -> float | None:
    mean = float(np.mean([np.nan if v is None else v for v in values]))
    return mean if np.isfinite(mean) else None


def summarise(records: list[dict], fmr_threshold: float = 0.05) -> dict:
    """The summary of a run (see the module docstring); ``records`` in any order."""
    records = sorted(records, key=lambda r: r["index"])
    evaluated = [r for r in records if r["evaluated"]]
    successful = [r for r in records if r["success"]]
    with_ir = [r for r in records if r["inlier_ratio"] is not None]
    timed = [r["seconds"] for r in records if r["seconds"] is not None]
    rules = Counter(r["rule"] for r in records)
    summary = {
        "pairs": len(records),
        "ok": sum(r["status"] == "ok" for r in records),
        "failed": sum(r["status"] == "failed" for r in records),
        "evaluated": len(evaluated),
        "successful": len(successful),
        "rules": dict(rules),
        "success_rate": len(successful) / len(evaluated) if evaluated else None,
        "scene_success_rate": _scene_rate(evaluated, "success"),
        "success_rate_rre_rte": None,
        "rre_median": _stat([r["rre"] for r in successful], np.median),
        "rre_mean": _stat([r["rre"] for r in successful], np.mean),
        "rte_median": _stat([r["rte"] for r in successful], np.median),
        "rte_mean": _stat([r["rte"] for r in successful], np.mean),
        "inlier_ratio_pairs": len(with_ir),
        "inlier_ratio_mean": _stat([r["inlier_ratio"] for r in with_ir], np.mean),
        "inlier_ratio_median": _stat([r["inlier_ratio"] for r in with_ir], np.median),
        "feature_matching_recall": None,
        "time_mean_seconds": _stat(timed, np.mean),
        "mvp": None,
        "rule_text": {rule: RULE_TEXT.get(rule, rule) for rule in rules},
        **flag_quality(records),
    }
    if with_ir:
        scenes = [r.get("meta", {}).get("scene") for r in with_ir]
        summary["feature_matching_recall"] = feature_matching_recall(
            [r["inlier_ratio"] for r in with_ir], None if None in scenes else scenes, fmr_threshold)
    rmse_pairs = [r for r in evaluated if r["rule"] == "3dmatch-rmse"]
    if rmse_pairs:
        summary["success_rate_rre_rte"] = float(np.mean(
            [r["status"] == "ok" and r["rre"] < 15.0 and r["rte"] < 0.3 for r in rmse_pairs]))
    if records and all(r.get("meta", {}).get("kind") == "object" for r in records):
        summary["mvp"] = {"L_R": _nan_mean([r["rre"] for r in records]), "L_t": _nan_mean([r["rte"] for r in records]),
                          "L_RMSE": _nan_mean([r["point_error"] for r in records])}
    return summary


# ----------------------------------------------------------------------------------- tables


def _fmt(value, scale: float = 1.0, digits: int = 3, unit: str = "") -> str:
    return "n/a" if value is None else f"{value * scale:.{digits}f}{unit}"


def summary_table(summary: dict, title: str = "evaluation"):
    """A rich Table of the summary's main numbers."""
    from rich.table import Table

    table = Table(title=title, show_header=True, header_style="bold")
    table.add_column("metric")
    table.add_column("value", justify="right")
    words = summary.get("rule_text", {})
    rules = "; ".join(f"{words.get(rule, rule)} x{count}" for rule, count in summary["rules"].items())
    rows = [
        ("pairs", f"{summary['pairs']} ({summary['ok']} ok, {summary['failed']} failed)"),
        ("success rule", rules or "n/a"),
        ("success rate", f"{_fmt(summary['success_rate'], 100, 1, ' %')} of {summary['evaluated']} evaluated"),
    ]
    if summary.get("judged"):
        rows += [
            ("poses right (whatever converged says)", f"{summary['correct']} of {summary['judged']}"),
            ("converged precision (right when it says so)", _fmt(summary["converged_precision"], 100, 1, " %")),
            ("converged recall (right poses it accepts)", _fmt(summary["converged_recall"], 100, 1, " %")),
            ("wrong poses it rejects", _fmt(summary["wrong_rejected"], 100, 1, " %")),
            ("score calibration error (ECE, 10 bins)", _fmt(summary["score_ece"])),
        ]
    if summary["scene_success_rate"] is not None:
        rows.append(("scene success rate (recall)", _fmt(summary["scene_success_rate"], 100, 1, " %")))
    if summary["success_rate_rre_rte"] is not None:
        rows.append(("success rate, RRE < 15 deg & RTE < 0.3", _fmt(summary["success_rate_rre_rte"], 100, 1, " %")))
    rows += [
        ("RRE median / mean (successful), deg", f"{_fmt(summary['rre_median'])} / {_fmt(summary['rre_mean'])}"),
        ("RTE median / mean (successful)", f"{_fmt(summary['rte_median'], digits=4)} / {_fmt(summary['rte_mean'], digits=4)}"),
        (f"inlier ratio mean / median ({summary['inlier_ratio_pairs']} pairs)",
         f"{_fmt(summary['inlier_ratio_mean'], 100, 1, ' %')} / {_fmt(summary['inlier_ratio_median'], 100, 1, ' %')}"),
        ("feature-matching recall", _fmt(summary["feature_matching_recall"], 100, 1, " %")),
        ("mean time per pair", _fmt(summary["time_mean_seconds"], 1000, 0, " ms")),
    ]
    if summary["mvp"] is not None:
        mvp = summary["mvp"]
        rows.append(("MVP-RG L_R / L_t / L_RMSE",
                     f"{_fmt(mvp['L_R'])} / {_fmt(mvp['L_t'], digits=4)} / {_fmt(mvp['L_RMSE'], digits=4)}"))
    for name, value in rows:
        table.add_row(name, value)
    return table


def pairs_table(records: list[dict], title: str = "pairs"):
    """A rich Table with one row per pair (for small runs)."""
    from rich.table import Table

    table = Table(title=title, show_header=True, header_style="bold")
    table.add_column("pair", overflow="fold")
    for column, justify in (("status", "left"), ("success", "left"), ("RRE deg", "right"), ("RTE", "right"),
                            ("inlier ratio", "right"), ("time", "right")):
        table.add_column(column, justify=justify)
    for r in sorted(records, key=lambda r: r["index"]):
        status = r["status"] if r["status"] == "ok" else f"failed: {str(r['error'])[:50]}"
        table.add_row(r["name"], status, "yes" if r["success"] else "no", _fmt(r["rre"], digits=2),
                      _fmt(r["rte"], digits=3), _fmt(r["inlier_ratio"], 100, 1, " %"),
                      _fmt(r["seconds"], 1000, 0, " ms"))
    return table
