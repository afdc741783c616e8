"""Is this pose right? Verification of a registration, a calibrated score and the reason.

RANSAC returns the pose with the most inlier correspondences, and that pose exists even when
the two clouds share nothing: the best of a million random draws always fits a handful of
matches. Whether the pose can be trusted is a separate question, judged here at the final pose
(after any refinement) on evidence the hypothesis search did not optimise directly:

* **Significance of the inliers (a-contrario).** Under the null hypothesis "the pose is wrong",
  a correspondence is an inlier by chance with probability ``p0``: the fraction of (source,
  target) correspondence point pairs that lie within the inlier threshold of each other at this
  very pose, measured on the correspondence points themselves (so it adapts to the densities,
  the overlap and the threshold). The number of false alarms of ``k`` inliers among ``K`` is
  ``NFA = N_tests * P[Binomial(K, p0) >= k]``, with ``N_tests`` the hypotheses RANSAC drew
  (the best of many draws is expected to look good); the tail uses the Chernoff bound
  ``exp(-K KL(k/K || p0))``, so ``log10_nfa`` is an upper bound, never optimistic. A pose is
  meaningful only where ``log10_nfa`` is well below 0.
* **Spread of the inliers.** Inliers on one plane (or a line) fix the pose only up to a
  sliding or turning motion: the smallest principal standard deviation of the inlier points,
  in inlier thresholds (``inlier_spread``), is small then.
* **Surface coincidence.** At a right pose the two surfaces coincide over the overlap: most
  source points that come near the target come within the threshold. At a wrong pose the
  surfaces cross: points near the target are mostly not on it. ``coincidence`` is the fraction
  of source points within 4 thresholds of the target that are within 1, and ``fitness`` the
  fraction of all source points within 1 (the overlap the pose implies). Both are measured
  again (``settled_*``) after a short point-to-point ICP on a sample of the source, so that a
  right pose RANSAC left a few degrees off is judged by the surfaces it settles onto.
* **A rival pose.** The back end also searches RANSAC's runner-ups (distinct poses on the
  correspondences the best leaves unexplained); one nearly as strong means the scene offers two
  answers (a symmetric room, a corridor), and ``runner_up_ratio`` (its inliers / this pose's)
  lowers the score. Where such a rival was verified too (``rival_verified``: the back end
  verifies a runner-up with 70 % of the best's support), its score replaces its inlier count,
  and as the two cannot both be right, with ``s`` this pose's score and ``r`` the rival's
  (``rival_score``), the score becomes
  ``s (1 - r) / (1 - s r)``, the chance that this pose is the right one given that at most one
  of the two is (two poses that verify equally well are a coin toss, and say so). A runner-up
  that verifies badly still says the correspondences split between two poses: the same ratio,
  verified or not (``inliers_split``), weighs in the surfaces' factor, where it makes surfaces
  that fit count for less (a wrong pose of a symmetric room whose verified runner-up scores 0
  is as ambiguous as one whose runner-up went unverified).
* **Units.** Two clouds whose extents differ by more than 20x are almost surely in different
  units; no rigid pose can align them.
* **Free space** (:mod:`gcnet.negative_evidence`). A range sensor saw the space between itself
  and each point empty; at a right pose neither cloud's points land in the other's seen-empty
  space. ``free_space`` is the fraction of the moved points some ray of the other scan passed
  through (the larger of the two directions; the sensors are the frames' origins unless
  ``viewpoints`` says otherwise). It is what a room turned by 90 degrees cannot fake: its walls
  fit, its furniture lands where the other scan saw nothing.
* **Chance support.** ``chance_coincidence`` is the coincidence at poses that cannot be right
  (this one turned 40 degrees about random axes); where it reaches NO_STRUCTURE_RATIO of the pose's own,
  the support is
  what any pose gets (a dense volume, a threshold above the point spacing) and verifies nothing.
* **Handedness and scale.** The correspondences are fitted once with the source mirrored and
  once rescaled by the scale their pairwise distances agree on; a fit that explains far more
  of them than the rigid pose says the clouds are mirrored, or that the source is about ``s``
  times the target's scale, and no rigid pose is trusted.
* **Symmetric rivals** (:mod:`gcnet.verification_rivals`). The pose turned by 90 / 180 / 270
  degrees about the scene's dominant axes (its Manhattan frame), each settled and measured on
  the same surface evidence (coincidence, fitness, free space). The best one's score (this
  pose's correspondence factor times its surface factor: a symmetric scene's correspondences
  cannot tell the two apart) conditions the score as a verified rival does; where it fits as
  well, the reason says the scene is symmetric.

The score combines them as the product of two logistic factors (:data:`SCORE_MODEL`), one
for the correspondences (significance, spread, runner-up) and one for the surfaces
(coincidence, fitness, free space, chance coincidence), conditioned on the stronger rival,
fitted on synthetic pairs of every band (indoor 30-100 % and 10-30 % overlap, LiDAR, objects),
the shared real pairs and pairs with no right pose, for both classical methods, so that among
results with score ``s`` about a fraction ``s`` are correct (``benchmarks/bench_verification.py``
fits it on its design seeds and measures it band by band on fresh seeds; the figures are in
benchmarks/RESULTS.md: at 10-30 % overlap, on four fresh seeds, 71-100 % of fpfh-gc's wrong poses
are flagged and 82-100 % of the right ones kept, under the 90 % targets on some seeds; more elsewhere).
``converged`` is ``score >= min_score`` (default :data:`DEFAULT_MIN_SCORE`). The score is 0,
whatever the weights, where nothing can verify the pose (units, threshold, flat inliers), where
the clouds look mirrored or scaled, and where the support is chance support.

Cost: radius-capped searches on the process's threads (a turned pose's points lie far off the target, where
an uncapped kNN search visits most of the tree): one of 1,000 sampled points per judged pose for
the settling (then four small ICP steps in numpy on the points within reach), a 3x3
eigen-decomposition and sums over the nearest-neighbour distances the evaluation already
computed; the free-space test searches of at most 1,000 points a pose and side, the chance test of 400; the
handedness and scale fits two RANSAC runs of at most 1,000 draws; the symmetric rivals' screen
27 turns on 100 points and the best 6 on 300; the runner-up search two RANSAC runs of at most
3,000 draws. About 17,000 queries for a 3DMatch pair; the milliseconds and the share of the
registration time are in benchmarks/RESULTS.md (benchmarks/bench_verification.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import transforms
from ._validation import as_finite_points, non_negative_int, positive_float, unit_interval
from .negative_evidence import SEARCH_THREADS

# gcnet.geometry (the native core) is imported where a search runs, so that this module, and the
# command line that reads DEFAULT_MIN_SCORE from it, load without the extension.

__all__ = ["DEFAULT_MIN_SCORE", "SCORE_MODEL", "Verification", "apply_min_score", "check_min_score", "score_from_evidence",
           "settle_pose", "verify_pose"]

DEFAULT_MIN_SCORE = 0.5
UNIT_RATIO = 20.0  # extents differing more than this: a unit mismatch
MIN_INLIER_SPREAD = 0.25  # in inlier thresholds: inliers flatter than this lie on one plane or line
CHANCE_SAMPLES = 500  # correspondences sampled to measure the chance rate p0
COINCIDENCE_RADIUS = 4.0  # in inlier thresholds
SURFACE_SAMPLES = 1000  # source points the settling ICP moves
SETTLING_RADII = (3.0, 2.0, 1.5, 1.0)  # correspondence distance of each ICP step, in thresholds
SETTLING_CANDIDATES = 10  # nearest target points kept per sample point for the settling ICP

# The score is a product of two logistic factors, one per kind of evidence, fitted jointly by
# maximum likelihood (benchmarks/bench_verification.py fit; this model on design seeds 4242 and
# 4343, collected with 1,000 free-space samples: 302 poses of fpfh and fpfh-gc on indoor 30-100 %
# and 10-30 % overlap, LiDAR, objects, the shared real pairs and pairs with no right pose, those
# the hard rules leave; refitted on 2026-12-24 with inliers_split), then conditioned on
# the stronger rival (a verified one's score, or the best symmetric turn's: this pose's
# correspondence factor times the turn's surface factor):
#   score = exclusive(sigmoid(correspondences) * sigmoid(geometry), rival),
#   correspondences = bias + significance * log10(-log10_nfa) + log_spread * ln(spread)
#                     + runner_up_ratio * (runner-up inliers / inliers, when it was not verified),
#   geometry = bias + settled_coincidence * coincidence + settled_fitness * fitness (both after
#              the settling ICP) + free_space * (share of points in seen-empty space)
#              + chance_coincidence * (coincidence at poses turned 40 degrees)
#              + inliers_split * (runner-up inliers / inliers, verified or not).
# A product, not one sum, because the two must hold together: correspondences that all agree
# with a wrong pose (a symmetric scene, a repeated structure) are as significant as the right
# pose's, and only the surfaces tell them apart; surfaces that coincide on a plane say nothing
# without correspondences spread off it. (Fitness and coincidence are correlated: at a given
# coincidence more overlap adds nothing, hence the small negative weight on fitness.)
SCORE_MODEL = {
    "correspondences": {"bias": 0.997, "significance": 5.495, "log_spread": 6.876, "runner_up_ratio": -2.902},
    "geometry": {"bias": -4.123, "settled_coincidence": 16.727, "settled_fitness": 0.897, "free_space": -61.084,
                 "chance_coincidence": -14.156, "inliers_split": -2.751},
}
# Each factor's features, in SCORE_MODEL's order (its keys besides the bias): one list to edit.
FACTOR_FEATURES = {factor: tuple(name for name in weights if name != "bias") for factor, weights in SCORE_MODEL.items()}
# Poses turned 40 degrees coinciding this share of a pose's coincidence: support any pose would
# have (uniform volumes 0.88-0.90 in design seed 4242; right poses 0.38 at most).
NO_STRUCTURE_RATIO = 0.7
FREE_SPACE_REASON = 0.05  # free-space violations this frequent are named in the reason
SYMMETRY_REASON = 0.8  # a symmetric rival scoring this share of the pose's own score is named


@dataclass
class Verification:
    """The verdict on one pose.

    Attributes:
        score: in [0, 1], calibrated: about a fraction ``score`` of poses with this score are
            right. 0 when there is no pose to judge.
        converged: ``score >= min_score``.
        reason: None when converged, else why the pose is not trusted, in words.
        evidence: the measurements the score is made of (see the module docstring).
    """

    score: float
    converged: bool
    reason: str | None
    evidence: dict = field(default_factory=dict)

    def apply(self, result):
        """Write this verdict into a RegistrationResult (in place; returns it): ``score``,
        ``converged``, ``info["verification"]`` and, when not converged, ``info["reason"]``."""
        result.score, result.converged = self.score, self.converged
        result.info["verification"] = self.evidence
        if self.reason:
            result.info["reason"] = self.reason
        return result


def _log10_binomial_tail(k: int, n: int, p: float) -> float:
    """log10 of the Chernoff bound on P[Binomial(n, p) >= k] (0 when k <= n p)."""
    if n <= 0 or k <= n * p:
        return 0.0
    if p <= 0:
        return -math.inf
    q = k / n
    if q >= 1:
        return n * math.log10(p)
    kl = q * math.log(q / p) + (1 - q) * math.log((1 - q) / (1 - p))
    return -n * kl / math.log(10)


def _chance_rate(moved_src_corr: np.ndarray, tgt_corr: np.ndarray, threshold: float, rng) -> float:
    """Probability that a random (source, target) correspondence pair is within ``threshold``
    at this pose: the inlier rate chance alone would give."""
    from . import geometry

    k = len(moved_src_corr)
    sample = moved_src_corr if k <= CHANCE_SAMPLES else moved_src_corr[rng.choice(k, CHANCE_SAMPLES, replace=False)]
    idx = geometry.radius_neighbors(sample, tgt_corr, threshold, num_threads=SEARCH_THREADS)
    hits = int(np.count_nonzero(idx < len(tgt_corr)))
    # One pseudo-count keeps p0 > 0: "never seen" is not "impossible".
    return (hits + 1.0) / (len(sample) * len(tgt_corr) + 1.0)


def _surface_agreement(distances: np.ndarray, threshold: float) -> tuple[float, float]:
    """(fitness, coincidence) of nearest-target distances: the fraction within the threshold,
    and the fraction of those within COINCIDENCE_RADIUS thresholds that are within one."""
    within = int(np.count_nonzero(distances < threshold))
    near = int(np.count_nonzero(distances < COINCIDENCE_RADIUS * threshold))
    return (within / len(distances) if len(distances) else 0.0), (within / near if near else 0.0)


def _settled_surfaces(src, tgt, T, threshold, rng):
    """The surfaces' agreement after a short point-to-point ICP from ``T`` on a sample of the
    source: (fitness, coincidence, motion in thresholds, (fitness, coincidence) of the sample at
    ``T`` itself, the settled pose), or None without points. A right but coarse pose (a few degrees
    off, as RANSAC leaves low-overlap or small clouds) settles onto coinciding surfaces; a wrong
    one stays crossed. ``T`` itself is not changed; :func:`settle_pose` returns the settled pose."""
    return _settled_surfaces_many(src, tgt, [T], threshold, rng)[0]


def _settled_surfaces_many(src, tgt, poses, threshold, rng) -> list:
    """:func:`_settled_surfaces` of each pose in ``poses``, on one sample of the source.

    One kNN search (for all the poses at once: the target's tree is built once) gives each
    sample point its nearest target candidates within reach; the ICP steps then pick the nearest
    candidate in numpy (the settling moves points by a fraction of that distance, so the
    candidates stay the right ones)."""
    from . import geometry

    if len(src) < 3 or len(tgt) < 1:
        return [None] * len(poses)
    sample = src if len(src) <= SURFACE_SAMPLES else src[np.sort(rng.choice(len(src), SURFACE_SAMPLES, replace=False))]
    starts = [transforms.apply(T, sample) for T in poses]
    # The nearest few within the reach, capped at SETTLING_CANDIDATES: the search keeps only
    # those (a wide radius search would gather and sort hundreds a point on a dense surface), and
    # stops at the reach where a kNN search of a turned rival's points, far off the target,
    # visits most of its leaves (the same candidates as kNN cut at the reach).
    reach = (SETTLING_RADII[0] + COINCIDENCE_RADIUS) * threshold
    index, dist = geometry.radius_neighbors(np.concatenate(starts), tgt, reach,
                                            max_neighbors=min(SETTLING_CANDIDATES, len(tgt)),
                                            return_distances=True,
                                            num_threads=SEARCH_THREADS)
    return [_settle_from(tgt, T, start, i, d, threshold)
            for T, start, i, d in zip(poses, starts, np.split(index, len(poses)), np.split(dist, len(poses)))]


def _settle_from(tgt, T, start, index, dist, threshold):
    from . import estimation

    reach = (SETTLING_RADII[0] + COINCIDENCE_RADIUS) * threshold
    valid = dist <= reach
    # Only the sample points with a candidate within reach can ever be near (the others stay at
    # +inf), and only as many columns as the fullest row fills: a turned rival's sample is
    # mostly far off the target, and the steps below then work on the few that are not.
    seen = np.flatnonzero(valid.any(axis=1))
    width = int(valid.sum(axis=1).max()) if len(seen) else 0
    valid = valid[seen, :width]
    candidates = tgt[np.where(valid, index[seen, :width], 0)]  # (R, C, 3); invalid slots masked below
    slot = np.full(len(start), -1)
    slot[seen] = np.arange(len(seen))  # each sample point's row in candidates

    def nearest(moved):
        dist, best = np.full(len(moved), np.inf), np.zeros(len(moved), int)
        if width:
            d = np.linalg.norm(candidates - moved[seen, None, :], axis=2)
            d[~valid] = np.inf
            best[seen] = np.argmin(d, axis=1)
            dist[seen] = d[np.arange(len(seen)), best[seen]]
        return dist, best

    at_start = _surface_agreement(nearest(start)[0], threshold)
    moved, settled = start, np.array(T, np.float64)
    for radius in SETTLING_RADII:
        dist, best = nearest(moved)
        close = dist < radius * threshold
        if np.count_nonzero(close) < 3:
            break
        step = estimation.fit_rigid(moved[close], candidates[slot[close], best[close]])
        if step is None:
            break
        moved, settled = transforms.apply(step, moved), step @ settled
    # Points that came within reach only after moving are not seen: they count as far, as at T.
    fitness, coincidence = _surface_agreement(nearest(moved)[0], threshold)
    motion = float(np.sqrt(np.mean(np.sum((moved - start) ** 2, axis=1)))) / threshold
    return fitness, coincidence, motion, at_start, settled


def settle_pose(source, target, transformation, inlier_threshold: float, *, seed: int = 0) -> np.ndarray:
    """The pose the verification's settling ICP moves ``transformation`` to (4x4 float64
    T_target_source): four point-to-point steps at 3, 2, 1.5 and 1 inlier thresholds on a sample
    of at most SURFACE_SAMPLES source points. RANSAC's pose from sparse correspondences can sit
    a few degrees off on low-overlap pairs; settled, it lies on the surfaces, which is also where
    the verification judges it. The settled pose is kept only where more of the sample lies
    within the threshold than at ``transformation`` (a pose already on the surfaces, as from
    exact correspondences, is returned as it is); without points to settle on, likewise.
    source (N, 3), target (M, 3) float arrays in their own frames; ``seed`` picks the sample."""
    src = np.asarray(as_finite_points(source, "source"), np.float64)
    tgt = np.asarray(as_finite_points(target, "target"), np.float64)
    T = transforms.as_transform(transformation, "transformation")
    threshold = positive_float(inlier_threshold, "inlier_threshold")
    settled = _settled_surfaces(src, tgt, T, threshold, np.random.default_rng(seed))
    if settled is None:
        return T
    fitness, _, _, (fitness_at_start, _), pose = settled
    return pose if fitness > fitness_at_start else T


def _extent(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(points, axis=0))) if len(points) else 0.0


def _features(evidence: dict) -> dict:
    nfa = evidence["log10_nfa"]
    return {
        "significance": math.log10(max(-nfa, 0.1)) if math.isfinite(nfa) else 4.0,
        "inlier_spread": min(evidence["inlier_spread"], 5.0),
        # Spread matters most near zero (flat inliers): its log tells 0.05 from 0.3 from 1.5.
        "log_spread": math.log(min(max(evidence["inlier_spread"], 0.01), 5.0)),
        "fitness": evidence["fitness"],
        "coincidence": evidence["coincidence"],
        "settled_fitness": evidence.get("settled_fitness", 0.0),
        "settled_coincidence": evidence.get("settled_coincidence", 0.0),
        "settling_motion": min(evidence.get("settling_motion", 0.0), 5.0),
        # A rival that was verified is judged by its score (rival_score), not by its inlier count.
        "runner_up_ratio": 0.0 if evidence.get("rival_verified") else evidence.get("runner_up_ratio", 0.0),
        # The same ratio whether or not the rival was verified, for the surfaces' factor: surfaces
        # that fit tell less where the correspondences split between two poses (of the weak band's
        # accepted poses on four design seeds, 8 of 9 wrong ones had a ratio >= 0.6, 9 of 97 right
        # ones; a verified rival scoring 0 had taken the ratio out of the score).
        "inliers_split": evidence.get("runner_up_ratio", 0.0),
        "log_inliers": math.log(max(evidence["num_inliers"], 1)),
        # Moved points in space the other sensor saw empty (0 where no sensor is known).
        "free_space": evidence.get("free_space") or 0.0,
        "chance_coincidence": evidence.get("chance_coincidence", 0.0),
        "inlier_ratio": evidence["num_inliers"] / max(evidence["num_correspondences"], 1),
    }


def _sigmoid(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-z)) if z > -700 else 0.0


def score_from_evidence(evidence: dict, model: dict | None = None) -> float:
    """The calibrated score of an evidence dict (as in ``Verification.evidence``)."""
    factors = _factor_scores(evidence, model)
    return float(_exclusive(math.prod(factors.values()), _strongest_rival(evidence, factors, model)))


def symmetric_rival_features(evidence: dict, shared: dict | None = None) -> list[dict]:
    """The judged symmetric rivals' features, each completed by the pose's own (``shared``, else
    ``_features(evidence)``) where it lacks one: the two share their correspondences, and
    evidence recorded before a feature existed lacks it."""
    rivals = evidence.get("symmetry_rivals") or ([evidence["symmetry_rival"]["features"]]
                                                 if evidence.get("symmetry_rival") else [])
    if not rivals:
        return []
    shared = _features(evidence) if shared is None else shared
    return [{**shared, **features} for features in rivals]


def _symmetry_rival_score(evidence: dict, factors: dict, model: dict | None = None) -> float:
    """The score of the best symmetric rival: this pose's correspondences (the two share them,
    and a symmetric scene's descriptors cannot tell them apart) times the rival's surfaces."""
    rivals = symmetric_rival_features(evidence)
    if not rivals:
        return 0.0
    return factors["correspondences"] * max(_sigmoid(_geometry_logit(features, model)) for features in rivals)


def _strongest_rival(evidence: dict, factors: dict, model: dict | None = None) -> float:
    return max(evidence.get("rival_score", 0.0), _symmetry_rival_score(evidence, factors, model))


def _geometry_logit(features: dict, model: dict | None = None) -> float:
    weights = (SCORE_MODEL if model is None else model)["geometry"]
    return weights["bias"] + sum(weights[name] * features[name] for name in FACTOR_FEATURES["geometry"])


def _exclusive(score: float, rival: float) -> float:
    """P(this pose is right | at most one of it and a distinct rival is), each judged alone."""
    if rival <= 0:
        return score
    both = score * rival
    return score * (1 - rival) / (1 - both) if both < 1 else 0.5


def _factor_scores(evidence: dict, model: dict | None = None) -> dict:
    model = SCORE_MODEL if model is None else model
    features = _features(evidence)
    return {factor: _sigmoid(weights["bias"] + sum(weights[name] * features[name] for name in FACTOR_FEATURES[factor]))
            for factor, weights in model.items()}


def _reason(evidence: dict, score: float, min_score: float) -> str:
    """Why a pose is not trusted, from the weaker of the two kinds of evidence."""
    ratio = evidence["extent_ratio"]
    if ratio > UNIT_RATIO or ratio < 1 / UNIT_RATIO:
        bigger, smaller = ("source", "target") if ratio > 1 else ("target", "source")
        factor = "infinitely" if ratio in (0.0, math.inf) else f"{max(ratio, 1 / ratio):.0f}x"
        return f"the {bigger} looks {factor} larger than the {smaller}: check the units"
    if evidence.get("threshold_extent_ratio", 0.0) >= 1.0:
        return (f"the inlier threshold is {evidence['threshold_extent_ratio']:.3g}x the smaller cloud's extent "
                "(its bounding-box diagonal): every pose fits within it, so no pose can be verified")
    k, n = evidence["num_inliers"], evidence["num_correspondences"]
    if evidence.get("mirrored"):
        return (f"the clouds look mirrored: with one cloud reflected, {evidence['mirrored_inliers']} of {n} "
                f"correspondences fit one pose where the best rigid pose explains {k} (a left- vs right-handed "
                "frame? no rigid pose aligns a cloud with its mirror image)")
    if evidence.get("scaled"):
        return (f"the source is about {evidence['scale']:.2g}x the target's scale: rescaled, "
                f"{evidence['scaled_inliers']} of {n} correspondences fit one pose where the best rigid pose explains "
                f"{k} (check the units; no rigid pose aligns clouds of different scales)")
    if n and k >= 3 and evidence["inlier_spread"] >= MIN_INLIER_SPREAD and _no_structure(evidence):
        return (f"the clouds have no structure to verify a pose with: poses turned 40 degrees coincide about as well "
                f"({100 * evidence['chance_coincidence']:.0f} % against {100 * evidence['settled_coincidence']:.0f} %),"
                " as in a dense volume or with an inlier threshold above the point spacing")
    if n == 0:
        return "there are no correspondences to verify the pose with"
    if k < 3:
        return f"only {k} of {n} correspondences agree with the pose"
    if evidence["inlier_spread"] < MIN_INLIER_SPREAD:
        return (f"the {k} inliers lie on one plane or line: the pose is ambiguous "
                f"(score {score:.2f} < min_score={min_score:g})")
    factors = _factor_scores(evidence)
    symmetric, own = _symmetry_rival_score(evidence, factors), math.prod(factors.values())
    if symmetric > evidence.get("rival_score", 0.0) and symmetric >= max(SYMMETRY_REASON * own, 0.25):
        rival = evidence["symmetry_rival"]
        how = "better" if symmetric > own / SYMMETRY_REASON else "as well"
        return (f"the scene is symmetric: the pose {rival['description']} fits {how} (its score {symmetric:.2f}, "
                f"this pose's {own:.2f} alone), and at most one of the two is right "
                f"(score {score:.2f} < min_score={min_score:g})")
    rival = evidence.get("rival_score", 0.0)
    if rival > 0 and math.prod(factors.values()) >= min_score:
        return (f"another distinct pose fits about as well (its score {rival:.2f}): the scene is ambiguous, as a "
                f"symmetric room or a repeated structure is (score {score:.2f} < min_score={min_score:g})")
    if factors["correspondences"] <= factors["geometry"]:
        if evidence["inlier_spread"] < 0.5:
            return (f"the {k} inliers lie on one plane or line: the pose is ambiguous "
                    f"(score {score:.2f} < min_score={min_score:g})")
        return (f"too few consistent inliers for this overlap: {k} of {n} correspondences, where chance alone "
                f"gives about {evidence['expected_by_chance']:.1f} (score {score:.2f} < min_score={min_score:g})")
    fitness = evidence.get("settled_fitness", evidence["fitness"])
    coincidence = evidence.get("settled_coincidence", evidence["coincidence"])
    if (evidence.get("free_space") or 0.0) >= FREE_SPACE_REASON:
        return (f"{100 * evidence['free_space']:.0f} % of the points the other scan looks through land in space its "
                f"sensor saw empty: the scans disagree about what is there (score {score:.2f} < min_score={min_score:g})")
    if coincidence < 0.5:
        return (f"the surfaces cross instead of coinciding at this pose: only {100 * coincidence:.0f} % of the "
                f"source points near the target lie on it (score {score:.2f} < min_score={min_score:g})")
    return (f"the pose overlaps the clouds by only {100 * fitness:.0f} %, too little to confirm it "
            f"(score {score:.2f} < min_score={min_score:g})")


def verify_pose(
    source,
    target,
    transformation,
    source_corr_points,
    target_corr_points,
    inlier_threshold: float,
    *,
    num_tests: int = 1,
    nearest_distances=None,
    runner_up_inliers: int | None = None,
    rival_score: float | None = None,
    correspondence_pose=None,
    viewpoints=None,
    symmetry: bool = True,
    min_score: float = DEFAULT_MIN_SCORE,
    seed: int = 0,
) -> Verification:
    """Judge the pose ``transformation`` (4x4 T_target_source) of a registration.

    Args:
        source: (N, 3) and target: (M, 3) float arrays, the clouds the pose was estimated on
            (each in its own frame; the caller's unit).
        source_corr_points, target_corr_points: (K, 3) the putative correspondences' points
            (source frame / target frame), all of them, inliers or not.
        inlier_threshold: the inlier distance of the estimation, in the points' unit.
        num_tests: hypotheses the estimator tried (RANSAC's draws), the a-contrario test count.
        nearest_distances: (N,) distance of each moved source point to its nearest target
            point, if already computed (:func:`gcnet.registration.evaluate_registration` does):
            the unsettled ``fitness`` / ``coincidence`` then cover every point, else the sample.
        runner_up_inliers: the inliers of the strongest distinct pose the estimator found
            besides this one (None: not searched). A runner-up nearly as strong makes the pose
            ambiguous, as in a symmetric room.
        rival_score: the verified score of the strongest distinct pose besides this one, when
            it was verified (None: not verified); the two cannot both be right.
        correspondence_pose: the pose the correspondence evidence is judged at, when it is not
            ``transformation``: the hypothesis before a local refinement (ICP moves the pose
            within its basin, and its fit to the surfaces leaves fewer of the sparse
            correspondences within the threshold, not fewer reasons to trust it).
        viewpoints: ``(source_sensor, target_sensor)``, each a (3,) point in its cloud's frame
            or None, for the free-space test; None (default): each frame's origin, where it lies
            near its cloud (:func:`gcnet.negative_evidence.sensor_viewpoint`).
        symmetry: judge the pose against the turns its scene's symmetry offers
            (:mod:`gcnet.verification_rivals`); False skips them.
        min_score: the score at and above which the pose counts as converged.
        seed: for the samples the evidence is measured on.

    Returns:
        Verification with ``score``, ``converged``, ``reason`` and ``evidence``.
    """
    from . import negative_evidence, verification_rivals

    src, tgt, sc, tc = (np.asarray(as_finite_points(value, name), np.float64) for value, name in (
        (source, "source"), (target, "target"), (source_corr_points, "source_corr_points"),
        (target_corr_points, "target_corr_points")))
    T = transforms.as_transform(transformation, "transformation")
    if len(sc) != len(tc):
        raise ValueError(f"source_corr_points and target_corr_points differ in length ({len(sc)} vs {len(tc)})")
    min_score = check_min_score(min_score)
    threshold = positive_float(inlier_threshold, "inlier_threshold")
    num_tests = non_negative_int(num_tests, "num_tests")
    if runner_up_inliers is not None:
        runner_up_inliers = non_negative_int(runner_up_inliers, "runner_up_inliers")
    if nearest_distances is not None:
        nearest_distances = np.asarray(nearest_distances, np.float64)
        if nearest_distances.shape != (len(src),):
            raise ValueError(f"nearest_distances must hold one distance per source point ({len(src)},), "
                             f"got shape {nearest_distances.shape}")
        if np.isnan(nearest_distances).any() or (nearest_distances < 0).any():
            raise ValueError("nearest_distances must be non-negative distances (no NaN)")
    if correspondence_pose is not None:
        correspondence_pose = transforms.as_transform(correspondence_pose, "correspondence_pose")
    viewpoints = _check_viewpoints(viewpoints)
    if not isinstance(symmetry, (bool, np.bool_)):
        raise TypeError(f"symmetry must be True or False, got {symmetry!r}")
    evidence = _correspondence_evidence(src, tgt, T, sc, tc, threshold, num_tests, correspondence_pose, seed)
    k = evidence["num_inliers"]
    evidence["runner_up_ratio"] = (min(runner_up_inliers / k, 1.0) if runner_up_inliers is not None and k > 0
                                   else 0.0)
    evidence["rival_verified"] = rival_score is not None
    evidence["rival_score"] = 0.0 if rival_score is None else unit_interval(rival_score, "rival_score",
                                                                            include_zero=True, include_one=True)
    judged = _judgeable(evidence)
    # Also where the inliers lie on one plane: that is how a rigid pose fits a mirror image best,
    # and "mirrored" is the more useful reason.
    if len(sc) >= 3 and evidence["threshold_extent_ratio"] < 1.0:
        evidence.update(negative_evidence.handedness_and_scale(sc, tc, k, threshold, seed))
    rivals = []
    if judged and symmetry and not evidence.get("mirrored") and not evidence.get("scaled"):
        moved = transforms.apply(T if correspondence_pose is None else correspondence_pose, sc)
        screened, own = verification_rivals.symmetry_rivals(
            src, tgt, T, moved[evidence["_inliers"]].mean(axis=0), threshold, np.random.default_rng(seed),
            lambda d: _surface_agreement(d, threshold)[1], COINCIDENCE_RADIUS * threshold)
        # Every screened rival is judged, however far below the pose it screens: a turned object
        # screening at 0.3 of its pose's coincidence settled into a rival scoring 0.97 (design
        # seed 4444), so a cut on the screen changes verdicts.
        evidence["symmetry_screen"] = {"own": own, "rivals": [c for _, _, c in screened]}
        rivals = [(pose, description) for pose, description, _ in screened]
    evidence.pop("_inliers")
    # The pose and its rivals are measured together: each search's tree is built once for all.
    surfaces = _surface_evidence(src, tgt, [T] + [pose for pose, _ in rivals], threshold, viewpoints, seed,
                                 measure=k >= 3)
    evidence.update(surfaces[0])
    if nearest_distances is not None:  # every source point's: exact, rather than the sample's
        evidence["fitness"], evidence["coincidence"] = _surface_agreement(nearest_distances, threshold)
    if surfaces[0] and rivals:
        candidates = []
        for (pose, description), rival in zip(rivals, surfaces[1:]):
            rival["chance_coincidence"] = evidence["chance_coincidence"]  # the same clouds
            features = _features({**evidence, **rival})
            candidates.append({"features": {name: features[name] for name in FACTOR_FEATURES["geometry"]},
                               "description": description, "transformation": pose.tolist()})
        # The one that fits best; all of them for the fit (bench_verification.py).
        evidence["symmetry_rival"] = max(candidates, key=lambda r: _geometry_logit(r["features"]))
        evidence["symmetry_rivals"] = [r["features"] for r in candidates]
        # every judged rival's pose (unsettled), for a caller that can settle the ambiguity
        # elsewhere (a pose graph: gcnet.multiway.candidates)
        evidence["symmetry_rival_poses"] = [r["transformation"] for r in candidates]
    score = 0.0 if hard_rejection(evidence) else score_from_evidence(evidence)
    return _verdict(score, evidence, min_score)


def _check_viewpoints(viewpoints):
    if viewpoints is None:
        return (None, None)
    try:
        pair = list(viewpoints)
    except TypeError:
        raise TypeError(f"viewpoints must be a (source_sensor, target_sensor) pair, got {viewpoints!r}") from None
    if len(pair) != 2:
        raise ValueError(f"viewpoints must be a (source_sensor, target_sensor) pair, got {len(pair)} items")
    checked = []
    for name, point in zip(("source", "target"), pair):
        if point is None:
            checked.append(None)
            continue
        point = np.asarray(point, np.float64)
        if point.shape != (3,) or not np.isfinite(point).all():
            raise ValueError(f"viewpoints' {name} sensor must be a finite (3,) point or None, got {pair}")
        checked.append(point)
    return tuple(checked)


def _judgeable(evidence: dict) -> bool:
    """Whether the pose can be verified at all (units, threshold, inliers off one plane)."""
    units_ok = 1 / UNIT_RATIO <= evidence["extent_ratio"] <= UNIT_RATIO
    # A threshold as long as a cloud's diagonal makes every pose fit: nothing to verify with.
    threshold_ok = evidence["threshold_extent_ratio"] < 1.0
    # Inliers within a fraction of a threshold of one plane (or line) fix no pose, whatever the
    # fitted weights say: one right pose in 461 of design seed 777001 and fresh seed 27182 lies
    # below MIN_INLIER_SPREAD, 138 wrong ones do.
    spread_ok = evidence["inlier_spread"] >= MIN_INLIER_SPREAD
    return evidence["num_inliers"] >= 3 and units_ok and threshold_ok and spread_ok


def hard_rejection(evidence: dict) -> bool:
    """Whether the evidence rules the pose out whatever the fitted score: nothing to verify
    with, a reflection or a scale change, or support any pose would have."""
    return (not _judgeable(evidence) or bool(evidence.get("mirrored")) or bool(evidence.get("scaled"))
            or _no_structure(evidence))


def _no_structure(evidence: dict) -> bool:
    """Support any pose would have: poses turned 40 degrees coincide about as well (at least
    NO_STRUCTURE_RATIO of this pose's settled coincidence)."""
    coincidence = evidence.get("settled_coincidence", 0.0)
    return coincidence > 0 and evidence.get("chance_coincidence", 0.0) >= NO_STRUCTURE_RATIO * coincidence


def _correspondence_evidence(src, tgt, T, sc, tc, threshold, num_tests, correspondence_pose, seed) -> dict:
    """The units and the correspondences' evidence at ``correspondence_pose`` (else ``T``),
    with the inlier mask under ``_inliers``."""
    src_extent, tgt_extent = _extent(src), _extent(tgt)
    ratio = src_extent / tgt_extent if tgt_extent > 0 else (math.inf if src_extent > 0 else 1.0)
    evidence = {"extent_ratio": ratio, "num_correspondences": len(sc),
                "threshold_extent_ratio": threshold / min(src_extent, tgt_extent) if min(src_extent, tgt_extent) > 0
                else math.inf}
    moved = transforms.apply(T if correspondence_pose is None else correspondence_pose, sc)
    inliers = np.linalg.norm(moved - tc, axis=1) < threshold
    k = int(np.count_nonzero(inliers))
    evidence["num_inliers"] = k
    if k >= 3:
        p0 = _chance_rate(moved, tc, threshold, np.random.default_rng(seed))
        centred = moved[inliers] - moved[inliers].mean(axis=0)
        principal = np.sqrt(np.maximum(np.linalg.eigvalsh(centred.T @ centred / k), 0.0))
        spread, flatness = float(principal[0]) / threshold, float(principal[1] / max(principal[2], 1e-12))
    else:
        p0, spread, flatness = 1.0, 0.0, 0.0
    evidence["expected_by_chance"] = p0 * len(sc)
    evidence["log10_nfa"] = math.log10(max(int(num_tests), 1)) + _log10_binomial_tail(k, len(sc), p0) if k >= 3 else 0.0
    evidence["inlier_spread"] = spread
    evidence["inlier_flatness"] = flatness  # middle / largest principal std: 0 on a line
    evidence["num_tests"] = int(num_tests)
    evidence["_inliers"] = inliers
    return evidence


def _surface_evidence(src, tgt, poses, threshold, viewpoints, seed, measure: bool = True) -> list[dict]:
    """The surfaces' evidence at each pose (the first with its chance coincidence too): settled
    fitness / coincidence / motion, the sample's at the pose itself, and free space at the
    settled pose. Without ``measure`` (fewer than 3 inliers), the zeros of no evidence."""
    from . import negative_evidence

    empty = {"settled_fitness": 0.0, "settled_coincidence": 0.0, "settling_motion": 0.0, "fitness": 0.0,
             "coincidence": 0.0}
    settled = _settled_surfaces_many(src, tgt, poses, threshold, np.random.default_rng(seed)) if measure \
        else [None] * len(poses)
    if settled[0] is None:
        return [dict(empty)] + [{} for _ in poses[1:]]
    results = [{"settled_fitness": f, "settled_coincidence": c, "settling_motion": m, "fitness": at[0],
                "coincidence": at[1]} for f, c, m, at, _ in settled]
    # Each pose's samples from its own generator of the same seed, as if measured alone.
    rngs = [np.random.default_rng(seed + 1) for _ in poses]
    free = negative_evidence.poses_free_space(src, tgt, [item[4] for item in settled], threshold, rngs, viewpoints)
    for result, value in zip(results, free):
        result["free_space"] = value
    pose = settled[0][4]
    centre = transforms.apply(pose, src[:: max(1, len(src) // 500)]).mean(axis=0)
    results[0]["chance_coincidence"] = negative_evidence.chance_coincidence(
        src, tgt, pose, centre, threshold, rngs[0], lambda d: _surface_agreement(d, threshold)[1],
        COINCIDENCE_RADIUS * threshold)
    return results


def check_min_score(value) -> float:
    """``min_score`` as a float in [0, 1] (the one check register, verify_pose and
    apply_min_score share)."""
    return unit_interval(value, "min_score", include_zero=True, include_one=True)


def _verdict(score: float, evidence: dict, min_score: float) -> Verification:
    converged = score >= min_score and evidence["num_inliers"] >= 3
    return Verification(score, converged, None if converged else _reason(evidence, score, min_score), evidence)


def apply_min_score(result, min_score: float):
    """Re-judge a verified RegistrationResult at another ``min_score`` (in place; returns it):
    ``converged`` and ``info["reason"]`` follow the score. A result without a pose to judge
    (no verification evidence) keeps ``converged=False`` and its reason."""
    min_score = check_min_score(min_score)
    evidence = result.info.get("verification")
    if result.score is None or not isinstance(evidence, dict):
        return result
    verdict = _verdict(result.score, evidence, min_score)
    result.converged = verdict.converged
    if verdict.converged:
        result.info.pop("reason", None)
    else:
        result.info["reason"] = verdict.reason
    return result
