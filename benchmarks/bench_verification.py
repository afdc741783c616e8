"""Is `converged` right? The verification's confusion tables, calibration and its fit.

Three steps, each a sub-command:

* ``collect --seed S --pairs N --out FILE.jsonl``: N synthetic pairs of each kind (``--kinds``:
  indoor at 30-100 % and at 10-30 % overlap ("indoor-low"), LiDAR, objects; pair i of kind k is
  ``gcnet.data.synthetic.<k>_pair(pair_seed(S, i))``), with ``--real`` the shared real pairs and
  with ``--negatives M`` M pairs that have no right pose (negative_pairs.py); each registered by ``fpfh``
  and ``fpfh-gc``; one JSON line per (pair, method) with the pose errors, the ground-truth
  verdict (``gcnet.evaluation.records.pose_within_rule``, each kind its benchmark's rule), the
  result's ``converged`` / ``score`` / verification evidence and the seconds spent verifying.
* ``fit FILE.jsonl ...``: fits the score model (the two logistic factors of
  ``gcnet.verification.SCORE_MODEL``, jointly by maximum likelihood) on design files and prints
  it, to paste into the module.
  Fit only on design seeds; measure on others.
* ``report FILE.jsonl ...``: per band (indoor 30-100 %, indoor 10-30 %, LiDAR, objects, the real
  pairs; pooled) and method, wrong poses flagged, right ones kept, the score's expected
  calibration error over 10 bins and the precision of the flag; the pairs with no right pose:
  how many were rejected and what the reasons named; ``--detail`` adds the full confusion table,
  ``--write-results`` writes the tables into RESULTS.md.

Design seeds used while building the verification: 1000, 2000, 5000, 6000, 424242, 777001, and
for issue 25 (free space, symmetric rivals, handedness and scale; the current model is fitted on
them) 4242 and 4343, with seed 0 (the README's low-overlap example) looked at; fresh for its table:
90210; then 31416 and 16180 (each fresh for its table, then looked at: the third round's 1,000
free-space samples were chosen on 16180), and 57721 fresh for the third round's table.
Before issue 25: 1000, 2000, 5000, 6000, 424242 and 777001
(the current model is fitted on 777001, 60 pairs per kind and the real pairs, after the FPFH methods' normals came to
face the sensor and fpfh-gc's radii became 8 / 5 / 3 voxels). The
figures reported in RESULTS.md for the current model come from seeds the design never saw
(31337 first), and the shared real pairs.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import re
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import timing
from negative_pairs import negative_pairs

# Each band of the report is drawn on its own: indoor at 30-100 % and at 10-30 % overlap (the weak
# band, 3DLoMatch-like), LiDAR, objects; the shared real pairs with --real, pairs with no right
# pose with --negatives (negative_pairs.py).
KINDS = ("indoor", "indoor-low", "lidar", "object")
SYNTHETIC_KIND = {"indoor": "indoor", "indoor-low": "indoor", "lidar": "lidar", "object": "object"}
OVERLAP = {"indoor": (0.3, 1.0), "indoor-low": (0.1, 0.3), "lidar": (0.0, 1.0), "object": (0.3, 1.0)}
METHODS = ("fpfh", "fpfh-gc")
SYNTHETIC_NAME = re.compile(rf"^({'|'.join(KINDS)})-s\d+-\d+$")  # what _pairs names them
BANDS = ("indoor 30-100 %", "indoor 10-30 %", "lidar", "object", "real", "no right pose")


def _pairs(seed: int, count: int, real: bool, start: int = 0, kinds=KINDS, negatives: int = 0):
    from gcnet.data import synthetic

    shared = list(timing.shared_pairs()) if real or negatives else []
    for pair in shared if real else []:
        yield pair.metadata["name"], pair.metadata, pair.source, pair.target, pair.T_target_source
    for i in range(start, start + count):
        for kind in kinds:
            try:
                src, tgt, T, meta = synthetic.PAIR_FUNCTIONS[SYNTHETIC_KIND[kind]](synthetic.pair_seed(seed, i),
                                                                                  OVERLAP[kind])
            except ValueError as exc:  # a seed whose scene cannot reach the overlap range
                print(f"skipped {kind} {i}: {exc}", file=sys.stderr)
                continue
            yield f"{kind}-s{seed}-{i:05d}", meta, src, tgt, T
    fragments = [p.source for p in shared if str(p.metadata.get("kind", "")).startswith("indoor")]
    for name, meta, src, tgt in negative_pairs(seed, negatives, fragments):
        yield name, meta, src, tgt, None


def band(record: dict) -> str:
    """The report's band of a record: real, no right pose, or the synthetic kind (indoor split
    at 30 % overlap)."""
    if record["kind"] == "negative":
        return "no right pose"
    if not SYNTHETIC_NAME.match(record["name"]):
        return "real"
    if record["kind"] == "indoor":
        return "indoor 10-30 %" if (record.get("overlap") or 0.0) < 0.3 else "indoor 30-100 %"
    return record["kind"]


def _meets_rule(T, *, has_pose: bool, rule: str, T_gt, radius: float) -> bool:
    """Whether the pose T meets its kind's success rule (False without a pose)."""
    from gcnet.evaluation.records import pose_within_rule
    from gcnet.transforms import transformation_errors

    return bool(has_pose and pose_within_rule(rule, *transformation_errors(np.array(T), T_gt), None, radius))


def collect(args) -> None:
    import gcnet
    from gcnet import registration

    if args.contender_support is not None:  # an experiment on the back end's constant
        registration.CONTENDER_SUPPORT = args.contender_support
    from gcnet.evaluation.records import object_radius, rule_for
    from gcnet.transforms import transformation_errors

    with open(args.out, "w", encoding="utf-8") as out:
        for name, meta, src, tgt, T_gt in _pairs(args.seed, args.pairs, args.real, args.start, args.kinds,
                                                 args.negatives):
            rule = rule_for(meta) if T_gt is not None else "none"
            for method in args.methods:
                started = time.perf_counter()
                result = gcnet.register(src, tgt, method=method, num_threads=args.threads,
                                        alternative_hypotheses=args.alternatives, settle=args.settle)
                seconds = time.perf_counter() - started
                if T_gt is None:  # no right pose: every pose is wrong
                    _negative_record(out, name, meta, method, result, seconds)
                    continue
                rre, rte = transformation_errors(result.transformation, T_gt)
                has_pose = "verification" in result.info
                radius = object_radius(src)
                right = functools.partial(_meets_rule, has_pose=has_pose, rule=rule, T_gt=T_gt, radius=radius)

                # The pose before the settling ICP moved it (the back end's settled_from), and
                # RANSAC's own best, had the verification not chosen among the hypotheses.
                unsettled = result.info.get("settled_from", result.transformation)
                ransac_best = result.info.get("hypotheses", [{}])[0].get("transformation")
                unsettled_correct = right(unsettled)
                ransac_correct = right(ransac_best) if ransac_best is not None and result.info.get("chosen_hypothesis") \
                    else unsettled_correct
                record = {
                    "name": name, "kind": str(meta.get("kind")), "rule": rule, "method": method,
                    "overlap": meta.get("overlap"), "rre": rre, "rte": rte,
                    "correct": right(result.transformation),
                    "has_pose": has_pose, "converged": bool(result.converged), "score": result.score,
                    "reason": result.info.get("reason"), "evidence": result.info.get("verification"),
                    "chosen_hypothesis": result.info.get("chosen_hypothesis", 0), "ransac_correct": ransac_correct,
                    "unsettled_correct": unsettled_correct,
                    "hypotheses": [{k: v for k, v in h.items() if k != "transformation"}
                                   for h in result.info.get("hypotheses", [])],
                    "seconds": seconds, "verify_seconds": result.timings.get("verify", 0.0),
                    "hypotheses_seconds": result.timings.get("hypotheses", 0.0),
                    "settle_seconds": result.timings.get("settle", 0.0),
                }
                out.write(json.dumps(record, default=float) + "\n")
                out.flush()
            print(name, flush=True)


def _negative_record(out, name, meta, method, result, seconds) -> None:
    record = {"name": name, "kind": "negative", "negative": meta["negative"], "rule": "none", "method": method,
              "overlap": None, "rre": None, "rte": None, "correct": False,
              "has_pose": "verification" in result.info, "converged": bool(result.converged), "score": result.score,
              "reason": result.info.get("reason"), "evidence": result.info.get("verification"),
              "seconds": seconds, "verify_seconds": result.timings.get("verify", 0.0),
              "hypotheses_seconds": result.timings.get("hypotheses", 0.0),
              "settle_seconds": result.timings.get("settle", 0.0)}
    out.write(json.dumps(record, default=float) + "\n")
    out.flush()


def _load(paths) -> list[dict]:
    records = []
    for path in paths:
        with open(path, encoding="utf-8") as f:
            records += [json.loads(line) for line in f if line.strip()]
    return records


def _evidence(record: dict) -> dict:
    """The record's verification evidence, with the verified rival (rival_verified,
    rival_score) read from its hypotheses where the evidence predates those fields."""
    evidence = dict(record["evidence"])
    if "rival_verified" not in evidence:
        chosen = record.get("chosen_hypothesis") or 0
        rivals = [h["score"] for i, h in enumerate(record.get("hypotheses") or [])
                  if i != chosen and h.get("score") is not None]
        evidence["rival_verified"], evidence["rival_score"] = bool(rivals), max(rivals, default=0.0)
    return evidence


def _design_matrix(records):
    from gcnet.verification import _features, hard_rejection, symmetric_rival_features

    # Poses the hard rules reject score 0 whatever the weights: they say nothing about them.
    rows = [r for r in records if r["has_pose"] and r["evidence"] and not hard_rejection(_evidence(r))]
    evidence = [_evidence(r) for r in rows]
    features = [_features(e) for e in evidence]
    y = np.array([r["correct"] for r in rows], dtype=np.float64)
    rivals = np.array([e.get("rival_score", 0.0) for e in evidence])
    symmetric = [symmetric_rival_features(e, f) for e, f in zip(evidence, features)]
    return features, y, rivals, symmetric


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-np.clip(z, -700, 700)))


def model_scores(model: dict, features: list[dict], rivals, symmetric) -> np.ndarray:
    """gcnet.verification.score_from_evidence for many poses at once (the same formula):
    sigmoid(correspondences) * sigmoid(geometry), conditioned on the stronger of the verified
    rival (its score) and the best symmetric rival (this pose's correspondence factor times the
    rival's geometry factor)."""
    from gcnet.verification import FACTOR_FEATURES

    def logit(factor, f):
        weights = model[factor]
        return weights["bias"] + sum(weights[name] * f[name] for name in FACTOR_FEATURES[factor])

    c = _sigmoid(np.array([logit("correspondences", f) for f in features]))
    g = _sigmoid(np.array([logit("geometry", f) for f in features]))
    g_sym = np.array([max((_sigmoid(logit("geometry", r)) for r in rs), default=0.0) for rs in symmetric])
    return _exclusive(c * g, np.maximum(np.asarray(rivals, np.float64), c * g_sym))


def _exclusive(p, r):
    both = p * r
    return np.where(r > 0, p * (1 - r) / np.maximum(1 - both, 1e-12), p)


def fit_product_model(features: list[dict], y: np.ndarray, rivals=None, symmetric=None, l2: float = 1e-3) -> dict:
    """Maximum-likelihood weights of the score (gcnet.verification.SCORE_MODEL's two logistic
    factors, gcnet.verification.FACTOR_FEATURES) with its rivals as the module applies them
    (:func:`model_scores`), by L-BFGS from several starts."""
    from scipy.optimize import minimize

    from gcnet.verification import FACTOR_FEATURES

    factors = list(FACTOR_FEATURES)
    n = len(y)
    r = np.minimum(np.zeros(n) if rivals is None else np.asarray(rivals, np.float64), 1 - 1e-9)
    symmetric = symmetric if symmetric is not None else [[] for _ in range(n)]
    blocks = [np.array([[f[name] for name in FACTOR_FEATURES[factor]] + [1.0] for f in features]) for factor in factors]
    sizes = [b.shape[1] for b in blocks]
    # The symmetric rivals' geometry features, flattened, with the pose each belongs to.
    owner = np.array([i for i, rs in enumerate(symmetric) for _ in rs], dtype=np.int64)
    rival_block = np.array([[f[name] for name in FACTOR_FEATURES["geometry"]] + [1.0]
                            for rs in symmetric for f in rs]).reshape(-1, sizes[factors.index("geometry")])

    def nll(w):
        parts = dict(zip(factors, np.split(w, np.cumsum(sizes)[:-1])))
        c = _sigmoid(blocks[factors.index("correspondences")] @ parts["correspondences"])
        g = _sigmoid(blocks[factors.index("geometry")] @ parts["geometry"])
        g_sym = np.zeros(n)
        if len(owner):
            np.maximum.at(g_sym, owner, _sigmoid(rival_block @ parts["geometry"]))
        p = np.clip(_exclusive(c * g, np.maximum(r, c * g_sym)), 1e-12, 1 - 1e-12)
        return -(y * np.log(p) + (1 - y) * np.log1p(-p)).sum() + l2 * (w @ w)

    rng = np.random.default_rng(0)
    best = None
    for start in range(8):
        w0 = rng.normal(scale=1.0, size=sum(sizes)) if start else np.zeros(sum(sizes))
        res = minimize(nll, w0, method="L-BFGS-B")
        if best is None or res.fun < best.fun:
            best = res
    parts = np.split(best.x, np.cumsum(sizes)[:-1])
    return {factor: {"bias": round(float(p[-1]), 3), **{name: round(float(v), 3)
                                                        for name, v in zip(FACTOR_FEATURES[factor], p[:-1])}}
            for factor, p in zip(factors, parts)}


def fit(args) -> None:
    features, y, rivals, symmetric = _design_matrix(_load(args.files))
    model = fit_product_model(features, y, rivals, symmetric)
    print(f"{len(y)} poses ({int(y.sum())} correct)")
    print("SCORE_MODEL =", json.dumps(model, indent=4))
    from gcnet.evaluation.summary import calibration_error

    scores = model_scores(model, features, rivals, symmetric)
    print(f"on the design data: ECE {calibration_error(scores, y):.3f}")
    for threshold in (0.2, 0.3, 0.4, 0.5, 0.6, 0.7):
        accepted = scores >= threshold
        print(f"  min_score {threshold:.1f}: wrong rejected {100 * np.mean(~accepted[y == 0]):.1f} %, "
              f"correct kept {100 * np.mean(accepted[y == 1]):.1f} %")


def _row(label: str, records: list[dict]) -> str:
    from gcnet.evaluation.summary import calibration_error

    correct = np.array([r["correct"] for r in records], bool)
    converged = np.array([r["converged"] for r in records], bool)
    had_pose = np.array([r["has_pose"] for r in records], bool)
    scores = np.array([r["score"] or 0.0 for r in records], float)
    wrong = ~correct
    kept = converged[correct].mean() if correct.any() else math.nan
    rejected = (~converged[wrong]).mean() if wrong.any() else math.nan
    precision_after = correct[converged].mean() if converged.any() else math.nan
    ransac_correct = np.array([r.get("ransac_correct", r["correct"]) for r in records], bool)
    unsettled_correct = np.array([r.get("unsettled_correct", r["correct"]) for r in records], bool)
    # Before: converged meant "RANSAC found a pose", and the pose was RANSAC's best.
    precision_before = ransac_correct[had_pose].mean() if had_pose.any() else math.nan
    return (f"| {label} | {len(records)} | {correct.sum()} | {wrong.sum()} | {(converged & correct).sum()} | "
            f"{(~converged & correct).sum()} | {(converged & wrong).sum()} | {(~converged & wrong).sum()} | "
            f"{100 * rejected:.1f} % | {100 * kept:.1f} % | {calibration_error(scores, correct):.3f} | "
            f"{100 * ransac_correct.mean():.1f} % -> {100 * unsettled_correct.mean():.1f} % -> {100 * correct.mean():.1f} % | "
            f"{100 * precision_before:.1f} % -> {100 * precision_after:.1f} % |")


def _band_row(label: str, records: list[dict]) -> str:
    """One band's line: wrong flagged, right kept, ECE, converged precision."""
    from gcnet.evaluation.summary import calibration_error

    correct = np.array([r["correct"] for r in records], bool)
    converged = np.array([r["converged"] for r in records], bool)
    scores = np.array([r["score"] or 0.0 for r in records], float)
    wrong = ~correct

    def share(part, whole) -> str:
        return f"{part}/{whole} ({100 * part / whole:.0f} %)" if whole else "-"

    ece = f"{calibration_error(scores, correct):.3f}" if len(records) else "-"
    return (f"| {label} | {len(records)} | {share(int((~converged & wrong).sum()), int(wrong.sum()))} | "
            f"{share(int((converged & correct).sum()), int(correct.sum()))} | {ece} | "
            f"{share(int((converged & correct).sum()), int(converged.sum()))} |")


REASON_WORDS = (("mirrored", "mirrored"), ("scale", "scale"), ("no structure", "structure"),
                ("symmetric", "symmetric"), ("free space", "saw empty"))


def _negative_lines(records: list[dict]) -> list[str]:
    """No-right-pose pairs: rejected per kind, and what the reasons said."""
    lines = ["", "| no right pose / method | pairs | not converged | reasons: " +
             " / ".join(name for name, _ in REASON_WORDS) + " / other |", "|---|---|---|---|"]
    groups = defaultdict(list)
    for r in records:
        groups[(r.get("negative", "?"), r["method"])].append(r)
        groups[("all", r["method"])].append(r)
        groups[("all", "both")].append(r)
    for (kind, method), rows in sorted(groups.items()):
        rejected = [r for r in rows if not r["converged"]]
        counts = [sum(1 for r in rejected if word in (r.get("reason") or "")) for _, word in REASON_WORDS]
        other = len(rejected) - sum(counts)
        lines.append(f"| {kind} / {method} | {len(rows)} | {len(rejected)}/{len(rows)} "
                     f"({100 * len(rejected) / len(rows):.0f} %) | {' / '.join(map(str, counts))} / {other} |")
    return lines


def report(args) -> None:
    records = _load(args.files)
    header = ("| band / method | poses | wrong flagged (converged=False) | right kept (converged=True) | ECE (10 bins) | "
              "converged precision |\n|---|---|---|---|---|---|")
    groups = defaultdict(list)
    positives = [r for r in records if r["kind"] != "negative"]
    for r in positives:
        groups[(band(r), r["method"])].append(r)
        groups[("pooled", r["method"])].append(r)
        groups[("pooled", "both")].append(r)
    order = {name: i for i, name in enumerate(BANDS + ("pooled",))}
    keys = sorted(groups, key=lambda key: (order.get(key[0], 99), key[1]))
    lines = [header] + [_band_row(f"{name} / {method}", groups[(name, method)]) for name, method in keys]
    negatives = [r for r in records if r["kind"] == "negative"]
    if negatives:
        lines += _negative_lines(negatives)
    if args.detail:
        detail = ("| kind / method | poses | correct | wrong | conv & correct | rejected & correct | conv & wrong | "
                  "rejected & wrong | wrong rejected | correct kept | ECE (10 bins) | poses right (RANSAC's best -> "
                  "verified best -> settled) | right among converged (before -> after verification) |\n"
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        lines += ["", detail] + [_row(f"{name} / {method}", groups[(name, method)]) for name, method in keys]
    share = [(r["verify_seconds"] + r.get("hypotheses_seconds", 0.0) + r.get("settle_seconds", 0.0)) / r["seconds"]
             for r in records if r["seconds"] > 0]
    lines.append(f"\nverification time (verify + hypotheses + settle stages): median {100 * np.median(share):.1f} % of the "
                 f"registration time, 95th percentile {100 * np.percentile(share, 95):.1f} %")
    text = "\n".join(lines)
    print(text)
    if args.write_results:
        heading = f"bench_verification: is `converged` right? ({args.label or ', '.join(args.files)})"
        body = (f"{timing.today()}, {timing.machine_line()}, gcnet {timing.git_revision()}.\n\n{text}\n")
        timing.update_results(HERE / "RESULTS.md", heading, body)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect")
    c.add_argument("--seed", type=int, required=True)
    c.add_argument("--pairs", type=int, default=100, help="pairs per kind")
    c.add_argument("--start", type=int, default=0, help="index of the first pair (to split a run)")
    c.add_argument("--methods", nargs="+", default=list(METHODS))
    c.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS, help="synthetic kinds (bands) to draw")
    c.add_argument("--negatives", type=int, default=0, help="pairs with no right pose (negative_pairs.py)")
    c.add_argument("--real", action="store_true", help="also the shared real pairs")
    c.add_argument("--threads", type=int, default=None)
    c.add_argument("--alternatives", type=int, default=2,
                   help="runner-up hypotheses verified against RANSAC's best (0: RANSAC's best as it is)")
    c.add_argument("--contender-support", type=float, default=None,
                   help="verify runner-ups with at least this share of the best's inliers (default: the back end's)")
    c.add_argument("--no-settle", dest="settle", action="store_false",
                   help="return RANSAC's pose, not the pose the verification's settling ICP moves it to")
    c.add_argument("--out", required=True)
    f = sub.add_parser("fit")
    f.add_argument("files", nargs="+")
    r = sub.add_parser("report")
    r.add_argument("files", nargs="+")
    r.add_argument("--write-results", action="store_true", help="add (or replace) this section of RESULTS.md")
    r.add_argument("--label", default=None, help="what the files are, for the section heading")
    r.add_argument("--detail", action="store_true", help="also the full confusion table per band")
    args = parser.parse_args(argv)
    {"collect": collect, "fit": fit, "report": report}[args.command](args)


if __name__ == "__main__":
    main()
