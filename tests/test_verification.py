"""gcnet.verification: the evidence against independent oracles, and the verdict on known poses."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import gcnet
from gcnet import registration, verification
from gcnet.data.synthetic import indoor_pair
from gcnet.transforms import apply


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 5000), frac=st.floats(0, 1), p=st.floats(1e-6, 0.5))
def test_the_binomial_tail_bound_is_never_optimistic(n, frac, p):
    """The Chernoff bound is an upper bound of the exact tail (scipy), and within a factor
    that grows only like sqrt(n) of it (so the test stays a sharp one)."""
    k = int(round(frac * n))
    exact = stats.binom.logsf(k - 1, n, p) / math.log(10)  # log10 P[X >= k]
    bound = verification._log10_binomial_tail(k, n, p)
    assert bound >= exact - 1e-9
    if k > n * p and exact > -300:
        assert bound - exact <= 0.5 * math.log10(n) + 1.5


def _scene():
    """A real-looking pair (ray-cast room fragments, 2.5 cm voxels) with exact ground truth,
    subsampled to the working voxel (fresh copies of one cached pair)."""
    return tuple(np.copy(x) if isinstance(x, np.ndarray) else x for x in _cached_scene())


@functools.lru_cache(maxsize=1)
def _cached_scene():
    source, target, T_gt, _ = indoor_pair(5, (0.5, 1.0))
    voxel = 0.05
    src = gcnet.geometry.grid_subsample(source, voxel).points.astype(np.float64)
    tgt = gcnet.geometry.grid_subsample(target, voxel).points.astype(np.float64)
    return src, tgt, T_gt, 1.5 * voxel


def test_the_chance_rate_is_the_brute_force_fraction_of_close_pairs():
    rng = np.random.default_rng(0)
    a = rng.random((400, 3))
    b = rng.random((300, 3))
    close = np.linalg.norm(a[:, None] - b[None], axis=2) <= 0.1
    expected = (close.sum() + 1.0) / (a.shape[0] * b.shape[0] + 1.0)
    got = verification._chance_rate(a, b, 0.1, rng)
    assert got == pytest.approx(expected, rel=1e-12)


def test_the_settled_surfaces_match_an_exact_icp_oracle():
    """The settling ICP (one radius search, then candidates in numpy) against the same steps
    done with an exact scipy k-d tree, from a pose a few degrees off."""
    src, tgt, T_gt, threshold = _scene()
    T = _about_source_centre(src, Rotation.from_euler("z", 3, degrees=True).as_matrix(), T_gt)
    rng = np.random.default_rng(0)
    sample = src[np.sort(rng.choice(len(src), verification.SURFACE_SAMPLES, replace=False))] \
        if len(src) > verification.SURFACE_SAMPLES else src
    moved, tree = apply(T, sample), cKDTree(tgt)
    for radius in verification.SETTLING_RADII:
        d, i = tree.query(moved)
        close = d < radius * threshold
        moved = apply(gcnet.estimation.fit_rigid(moved[close], tgt[i[close]]), moved)
    d, _ = tree.query(moved)
    fitness, coincidence, motion, _, _ = verification._settled_surfaces(src, tgt, T, threshold, np.random.default_rng(0))
    assert fitness == pytest.approx(np.mean(d < threshold), abs=2e-3)
    assert coincidence == pytest.approx(np.sum(d < threshold) / np.sum(d < 4 * threshold), abs=2e-3)
    assert motion > 0.1  # it did move off the tilted start


@pytest.mark.parametrize("degrees, shift", [(4.0, 0.0), (6.0, 0.04), (2.0, 0.06)])
def test_settle_pose_moves_a_coarse_pose_onto_the_known_one(degrees, shift):
    """A right pose left a few degrees and centimetres off (as RANSAC leaves low-overlap pairs)
    settles much closer to the ground truth; the oracle is the known transform."""
    src, tgt, T_gt, threshold = _scene()
    T = _about_source_centre(src, Rotation.from_euler("zx", [degrees, degrees / 2], degrees=True).as_matrix(), T_gt)
    T[:3, 3] += shift * np.array([0.6, -0.8, 0.0])
    start = gcnet.transforms.transformation_errors(T, T_gt)
    settled = verification.settle_pose(src, tgt, T, threshold)
    after = gcnet.transforms.transformation_errors(settled, T_gt)
    # Halved, or within the settling's own precision on this 5 cm scene (four short ICP steps on
    # 1,000 sampled points end about 1 deg off whatever the start; 0.8-1.2 deg measured).
    assert (after[0] < 0.5 * start[0] or after[0] < 1.25) and after[0] < 3.0
    assert after[1] < 0.5 * max(start[1], threshold)
    assert gcnet.transforms.rigidity_problem(settled) is None


def test_settle_pose_keeps_a_pose_already_on_the_surfaces_and_a_wrong_one_wrong():
    """Settling is kept only where it brings more of the sample onto the target: exact points
    at their exact pose come back unchanged; and it is local: a pose 90 degrees off stays off."""
    src, tgt, T_gt, threshold = _scene()
    np.testing.assert_array_equal(verification.settle_pose(src, src, np.eye(4), threshold), np.eye(4))
    T_wrong = _about_source_centre(src, Rotation.from_euler("x", 90, degrees=True).as_matrix(), T_gt)
    assert gcnet.transforms.transformation_errors(verification.settle_pose(src, tgt, T_wrong, threshold), T_gt)[0] > 45
    with pytest.raises(ValueError, match="inlier_threshold"):
        verification.settle_pose(src, tgt, T_gt, 0.0)


def test_the_back_end_returns_the_settled_pose_unless_told_not_to():
    """settle=True (the default without refine) returns settle_pose of the pose RANSAC gave
    with settle=False, on correspondences paired from noisy, differently sampled surfaces."""
    src, tgt, T_gt, threshold = _scene()
    rng = np.random.default_rng(4)
    corr = _correspondences(src, tgt, T_gt, threshold, outliers=300, rng=rng)
    corr = corr[np.unique(corr[:, 1], return_index=True)[1]]
    codes = rng.normal(size=(len(corr), 32))
    kw = dict(inlier_threshold=threshold, source_keys=corr[:, 0], target_keys=corr[:, 1], seed=3)
    plain = registration.register_descriptors(src, tgt, codes, codes, settle=False, **kw)
    settled = registration.register_descriptors(src, tgt, codes, codes, **kw)
    assert "settle" not in plain.timings and "settle" in settled.timings
    np.testing.assert_array_equal(settled.transformation,
                                  verification.settle_pose(src, tgt, plain.transformation, threshold, seed=3))
    moved = apply(settled.transformation, src[settled.correspondences[:, 0]])
    residual = np.linalg.norm(moved - tgt[settled.correspondences[:, 1]], axis=1)
    np.testing.assert_array_equal(settled.inlier_mask, residual < threshold)


@settings(max_examples=200, deadline=None)
@given(s=st.floats(0, 1), r=st.floats(0, 1))
def test_a_rival_pose_is_conditioned_on_at_most_one_being_right(s, r):
    """The brute-force oracle: the four joint outcomes of two independent verdicts, keeping
    those where at most one pose is right."""
    outcomes = {(a, b): (s if a else 1 - s) * (r if b else 1 - r) for a in (0, 1) for b in (0, 1)}
    allowed = sum(p for (a, b), p in outcomes.items() if not (a and b))
    if allowed < 1e-9:
        return
    expected = outcomes[(1, 0)] / allowed
    assert verification._exclusive(s, r) == pytest.approx(expected, abs=1e-9)
    assert verification._exclusive(s, r) <= s + 1e-12
    assert verification._exclusive(s, r) + verification._exclusive(r, s) <= 1 + 1e-9


def test_a_rival_that_verifies_as_well_makes_the_pose_a_coin_toss():
    """The right pose alone is trusted; with an equally good distinct rival it is not, and the
    reason names the ambiguity."""
    src, tgt, T_gt, threshold = _scene()
    corr = _correspondences(src, tgt, T_gt, threshold, outliers=2000, rng=np.random.default_rng(5))
    args = (src, tgt, T_gt, src[corr[:, 0]], tgt[corr[:, 1]], threshold)
    # symmetry=False: the formula for a verified rival alone, without the scene's symmetric turns.
    alone = verification.verify_pose(*args, num_tests=1000, symmetry=False)
    rivalled = verification.verify_pose(*args, num_tests=1000, rival_score=alone.score, symmetry=False)
    assert alone.converged and alone.evidence["rival_score"] == 0.0
    assert rivalled.score == pytest.approx(alone.score / (1 + alone.score))  # s(1-s)/(1-s^2)
    assert not rivalled.converged and "another distinct pose" in rivalled.reason
    with pytest.raises(ValueError, match="rival_score"):
        verification.verify_pose(*args, rival_score=1.5)


def _correspondences(src, tgt, T, threshold, outliers: int, rng):
    """Each source point paired with its nearest target point under ``T`` (kept when closer
    than ``threshold``: what an ideal matcher believing T would give), plus random pairs."""
    dist, index = cKDTree(tgt).query(apply(T, src))
    keep = np.flatnonzero(dist < threshold)
    pairs = np.stack([keep, index[keep]], axis=1)
    noise = np.stack([rng.integers(0, len(src), outliers), rng.integers(0, len(tgt), outliers)], axis=1)
    return np.concatenate([pairs, noise])


def _about_source_centre(src, R, T):
    """T composed with a rotation R of the source about its own centroid."""
    c = src.mean(axis=0)
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = c - R @ c
    return T @ M


def test_the_right_pose_is_accepted_and_a_wrong_one_fed_as_correspondences_rejected():
    """The issue's oracle: correspondences built from the ground truth give a trusted pose; the
    same construction from the ground truth turned 90 degrees about a horizontal axis (so every
    correspondence agrees with the wrong pose) gives a pose the verification rejects, with a
    reason, although RANSAC fits it as well as it fits the right one."""
    src, tgt, T_gt, threshold = _scene()
    rng = np.random.default_rng(1)
    T_wrong = _about_source_centre(src, Rotation.from_euler("x", 90, degrees=True).as_matrix(), T_gt)
    verdicts = {}
    for label, T in (("right", T_gt), ("wrong", T_wrong)):
        corr = _correspondences(src, tgt, T, threshold, outliers=2000, rng=rng)
        fit = gcnet.estimation.ransac(src, tgt, corr, threshold, seed=0)
        assert fit.converged
        # RANSAC recovers the pose the correspondences were made from, right or wrong.
        assert gcnet.transforms.transformation_errors(fit.transformation, T)[0] < 5
        verdicts[label] = verification.verify_pose(src, tgt, fit.transformation, src[corr[:, 0]], tgt[corr[:, 1]],
                                                   threshold, num_tests=fit.num_iterations)
    assert verdicts["right"].converged and verdicts["right"].reason is None
    assert verdicts["right"].score > 0.9
    assert not verdicts["wrong"].converged
    assert verdicts["wrong"].score < 0.2
    assert verdicts["wrong"].reason


def test_bring_your_own_descriptor_gets_the_same_verdicts():
    """The back end end to end: descriptors that make exact matching return the right (or the
    wrong) correspondences; register_descriptors verifies what RANSAC finds."""
    src, tgt, T_gt, threshold = _scene()
    rng = np.random.default_rng(2)
    T_wrong = _about_source_centre(src, Rotation.from_euler("y", 90, degrees=True).as_matrix(), T_gt)
    for T, trusted in ((T_gt, True), (T_wrong, False)):
        corr = _correspondences(src, tgt, T, threshold, outliers=0, rng=rng)
        corr = corr[np.unique(corr[:, 1], return_index=True)[1]]  # one source per target: mutual NN
        codes = rng.normal(size=(len(corr), 32))
        result = registration.register_descriptors(src, tgt, codes, codes, inlier_threshold=threshold,
                                                   source_keys=corr[:, 0], target_keys=corr[:, 1])
        assert result.converged is trusted, result.info.get("reason")
        assert (result.score >= verification.DEFAULT_MIN_SCORE) is trusted
        assert ("reason" in result.info) is not trusted


def test_unrelated_clouds_are_not_converged_with_a_reason():
    rng = np.random.default_rng(3)
    result = gcnet.register(rng.random((3000, 3)), rng.random((3000, 3)) + 5.0)
    assert not result.converged
    assert result.score is not None and result.score < verification.DEFAULT_MIN_SCORE
    assert result.info["reason"]


def test_a_unit_mismatch_is_named():
    src, tgt, T_gt, threshold = _scene()
    corr = _correspondences(src, tgt, T_gt, threshold, outliers=0, rng=np.random.default_rng(4))
    verdict = verification.verify_pose(src * 1000.0, tgt, T_gt, src[corr[:, 0]], tgt[corr[:, 1]], threshold)
    assert not verdict.converged and verdict.score == 0.0
    def extent(p):
        return np.linalg.norm(p.max(axis=0) - p.min(axis=0))
    assert f"source looks {1000 * extent(src) / extent(tgt):.0f}x larger" in verdict.reason
    assert "units" in verdict.reason


def test_inliers_on_one_plane_are_called_ambiguous():
    """A floor seen by both scans, and everything else different: the floor's correspondences
    agree with the pose, but a floor cannot tell one in-plane slide or turn from another."""
    rng = np.random.default_rng(5)
    plane = np.c_[rng.random((800, 2)), np.zeros(800)]
    src = np.concatenate([plane, rng.random((800, 3)) + [0, 0, 0.2]])
    tgt = np.concatenate([plane, rng.random((800, 3)) + [0, 0, 0.2]])
    verdict = verification.verify_pose(src, tgt, np.eye(4), plane, plane.copy(), 0.02)
    assert verdict.evidence["inlier_spread"] < 0.5
    assert not verdict.converged and "plane" in verdict.reason


def test_the_inlier_spread_is_the_smallest_principal_deviation():
    rng = np.random.default_rng(6)
    pts = rng.normal(size=(2000, 3)) * [3.0, 2.0, 0.5]
    verdict = verification.verify_pose(pts, pts, np.eye(4), pts, pts, 0.1)
    expected = np.sqrt(np.linalg.eigvalsh(np.cov(pts.T, bias=True))[0]) / 0.1
    assert verdict.evidence["inlier_spread"] == pytest.approx(expected, rel=1e-9)


def test_min_score_moves_the_verdict_not_the_pose():
    rng = np.random.default_rng(7)
    a, b = rng.random((3000, 3)), rng.random((3000, 3))
    default = gcnet.register(a, b)
    lenient = gcnet.register(a, b, min_score=0.0)
    np.testing.assert_array_equal(default.transformation, lenient.transformation)
    assert lenient.score == default.score
    assert lenient.converged == (lenient.info["verification"]["num_inliers"] >= 3)
    with pytest.raises(ValueError, match="min_score"):
        gcnet.register(a, b, min_score=1.5)


@pytest.mark.parametrize("seed, error", [(-1, ValueError), (1.5, TypeError), (2**64, ValueError), (True, TypeError)])
def test_register_refuses_seeds_it_cannot_honour(seed, error):
    rng = np.random.default_rng(8)
    cloud = rng.random((500, 3))
    with pytest.raises(error, match="seed"):
        gcnet.register(cloud, cloud, seed=seed)


def test_a_user_method_is_verified_or_not_trusted():
    """A method of the user's own goes through the same verification when it reports its
    correspondences; without them, or with a pose that is not rigid, it is not trusted."""
    from gcnet import methods

    src, tgt, T_gt, threshold = _scene()
    corr = _correspondences(src, tgt, T_gt, threshold, outliers=500, rng=np.random.default_rng(9))
    outputs = {
        "right": gcnet.result.RegistrationResult(T_gt, converged=True, num_iterations=100, info={
            "src_corr_points": src[corr[:, 0]], "tgt_corr_points": tgt[corr[:, 1]], "inlier_threshold": threshold}),
        "bare": T_gt,
        "scaled": gcnet.result.RegistrationResult(np.diag([2.0, 2.0, 2.0, 1.0]) @ T_gt, converged=True, info={
            "src_corr_points": src[corr[:, 0]], "tgt_corr_points": tgt[corr[:, 1]], "inlier_threshold": threshold}),
    }
    verdicts = {}
    for label, output in outputs.items():
        methods.register_method(f"user-{label}", lambda output=output, **options: (lambda s, t: output))
        try:
            verdicts[label] = gcnet.register(src, tgt, method=f"user-{label}")
        finally:
            methods.unregister_method(f"user-{label}")
    assert verdicts["right"].converged and verdicts["right"].score > 0.9
    assert not verdicts["bare"].converged and "cannot be verified" in verdicts["bare"].info["reason"]
    assert not verdicts["scaled"].converged and "not a rigid transform" in verdicts["scaled"].info["reason"]


def test_every_weight_of_the_score_model_names_a_feature_and_the_score_is_their_product():
    # FACTOR_FEATURES is derived from SCORE_MODEL's keys: a misspelt key must name no feature
    # silently, and the score must be the two logistic factors' product written out by hand.
    evidence = {"log10_nfa": -12.0, "inlier_spread": 1.5, "fitness": 0.4, "coincidence": 0.7, "num_inliers": 40,
                "num_correspondences": 300, "settled_fitness": 0.45, "settled_coincidence": 0.8,
                "free_space": 0.01, "chance_coincidence": 0.1, "runner_up_ratio": 0.3}
    features = verification._features(evidence)
    expected = 1.0
    for factor, weights in verification.SCORE_MODEL.items():
        assert set(verification.FACTOR_FEATURES[factor]) == set(weights) - {"bias"}
        assert set(verification.FACTOR_FEATURES[factor]) <= set(features)
        z = weights["bias"] + sum(w * features[name] for name, w in weights.items() if name != "bias")
        expected *= 1.0 / (1.0 + math.exp(-z))
    assert verification.score_from_evidence(evidence) == pytest.approx(expected, rel=1e-12)


_SPLIT_EVIDENCE = {"log10_nfa": -30.0, "inlier_spread": 1.2, "fitness": 0.3, "coincidence": 0.7, "num_inliers": 45,
                   "num_correspondences": 900, "settled_fitness": 0.3, "settled_coincidence": 0.75,
                   "free_space": 0.0, "chance_coincidence": 0.15}


@settings(max_examples=100, deadline=None)
@given(low=st.floats(0, 1), high=st.floats(0, 1), verified=st.booleans())
def test_correspondences_split_between_two_poses_lower_the_score_even_where_the_rival_was_verified(low, high, verified):
    # A verified runner-up scoring 0 used to take the split out of the score altogether: of the
    # weak band's accepted wrong poses on four design seeds, 6 of 9 had such a rival.
    low, high = min(low, high), max(low, high)

    def score(ratio):
        evidence = dict(_SPLIT_EVIDENCE, runner_up_ratio=ratio, rival_verified=verified, rival_score=0.0)
        assert verification._features(evidence)["inliers_split"] == ratio
        return verification.score_from_evidence(evidence)

    assert score(high) <= score(low) + 1e-15
    if high - low > 0.1:
        assert score(high) < score(low)


def test_a_symmetric_rival_shares_the_pose_s_correspondence_split():
    # the rivals' recorded features are surfaces only; what they lack they share with the pose
    rival = {"settled_coincidence": 0.7, "settled_fitness": 0.25, "free_space": 0.0, "chance_coincidence": 0.15}
    evidence = dict(_SPLIT_EVIDENCE, runner_up_ratio=0.9, rival_verified=True, rival_score=0.0,
                    symmetry_rivals=[dict(rival)])
    factors = verification._factor_scores(evidence)
    weights = verification.SCORE_MODEL["geometry"]
    z = weights["bias"] + sum(w * {**rival, "inliers_split": 0.9}[name] for name, w in weights.items() if name != "bias")
    expected = factors["correspondences"] / (1.0 + math.exp(-z))
    assert verification._symmetry_rival_score(evidence, factors) == pytest.approx(expected, rel=1e-12)
