"""The one back end (gcnet.registration) and the method registry, against independent oracles.

Oracles: scipy's k-d tree for the evaluation, known transforms for the registration, plain
numpy residuals for the inlier masks.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import gcnet
from gcnet import methods
from gcnet.registration import evaluate_registration, register_descriptors


def _rigid(seed: int, angle_deg: float = 40.0, shift: float = 0.5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(angle_deg) * axis / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = rng.normal(size=3) * shift
    return T


def _moved(points, T):
    return points @ T[:3, :3].T + T[:3, 3]


@pytest.mark.parametrize("seed", range(4))
def test_evaluate_registration_matches_a_kd_tree(seed):
    rng = np.random.default_rng(seed)
    source = rng.uniform(-1, 1, size=(500, 3))
    target = rng.uniform(-1, 1, size=(400, 3))
    T = _rigid(seed, 10.0, 0.05)
    threshold = 0.08
    out = evaluate_registration(source, target, T, threshold)
    d, j = cKDTree(target).query(_moved(source, T))
    close = d < threshold
    assert out["fitness"] == pytest.approx(close.mean())
    assert out["inlier_rmse"] == pytest.approx(np.sqrt(np.mean(d[close] ** 2)), rel=1e-5)
    np.testing.assert_array_equal(out["correspondence_set"], np.stack([np.flatnonzero(close), j[close]], axis=1))


def test_evaluate_registration_without_inliers_and_bad_input():
    source = np.zeros((5, 3))
    target = np.full((5, 3), 10.0)
    out = evaluate_registration(source, target, np.eye(4), 0.1)
    assert out["fitness"] == 0.0 and out["inlier_rmse"] == float("inf") and out["correspondence_set"].shape == (0, 2)
    with pytest.raises(ValueError, match="transformation"):
        evaluate_registration(source, target, np.eye(3), 0.1)
    with pytest.raises(ValueError, match="inlier_threshold"):
        evaluate_registration(source, target, np.eye(4), -1.0)


def _own_descriptor_pair(seed: int, overlap: int = 300, extra: int = 200):
    """A user's own descriptor: random codes shared by the true matches (with noise), random
    codes elsewhere. The target holds the overlapping points moved by T plus its own clutter."""
    rng = np.random.default_rng(seed)
    shared = rng.uniform(-2, 2, size=(overlap, 3))
    source = np.concatenate([shared, rng.uniform(-2, 2, size=(extra, 3))])
    T = _rigid(seed)
    target = np.concatenate([_moved(shared, T), rng.uniform(-2, 2, size=(extra, 3)) + 5.0])
    codes = rng.normal(size=(overlap, 16))
    src_desc = np.concatenate([codes, rng.normal(size=(extra, 16))]) + 0.01 * rng.normal(size=(len(source), 16))
    tgt_desc = np.concatenate([codes, rng.normal(size=(extra, 16))]) + 0.01 * rng.normal(size=(len(target), 16))
    return source, target, src_desc.astype(np.float32), tgt_desc.astype(np.float32), T


@pytest.mark.parametrize("seed", range(3))
def test_bring_your_own_descriptor_recovers_a_known_transform(seed):
    source, target, src_desc, tgt_desc, T = _own_descriptor_pair(seed)
    result = register_descriptors(source, target, src_desc, tgt_desc, inlier_threshold=0.02, seed=seed)
    assert result.converged
    np.testing.assert_allclose(result.transformation, T, atol=1e-5)
    # correspondences index the clouds; the mask is the residual test at the final pose
    c = result.correspondences
    residual = np.linalg.norm(_moved(source[c[:, 0]], result.transformation) - target[c[:, 1]], axis=1)
    np.testing.assert_array_equal(result.inlier_mask, residual < 0.02)
    # fitness over the whole source: the 300 shared of 500 points land on the target
    assert result.fitness == pytest.approx(300 / 500)
    assert {"matching", "ransac", "evaluate", "verify"} <= set(result.timings) <= {"matching", "ransac", "hypotheses",
                                                                                  "settle", "evaluate", "verify"}
    assert result.score > 0.9 and result.info["verification"]["num_inliers"] == result.num_inliers


def test_key_points_and_voting_levels_through_the_back_end():
    source, target, src_desc, tgt_desc, T = _own_descriptor_pair(7)
    src_keys = np.arange(0, len(source), 2)
    tgt_keys = np.arange(0, len(target), 2)
    levels_s = [src_desc[src_keys], src_desc[src_keys][:, :8]]
    levels_t = [tgt_desc[tgt_keys], tgt_desc[tgt_keys][:, :8]]
    result = register_descriptors(source, target, levels_s, levels_t, inlier_threshold=0.02, source_keys=src_keys,
                                  target_keys=tgt_keys, voting_distance=0.05)
    assert result.converged and "voting" in result.timings
    np.testing.assert_allclose(result.transformation, T, atol=1e-5)
    assert np.isin(result.correspondences[:, 0], src_keys).all() and np.isin(result.correspondences[:, 1], tgt_keys).all()
    assert sum(result.info["voting_levels"]) == result.info["num_correspondences"]


def test_back_end_bad_input_names_the_argument():
    source, target, src_desc, tgt_desc, _ = _own_descriptor_pair(0)
    with pytest.raises(ValueError, match="source_levels"):
        register_descriptors(source, target, src_desc[:10], tgt_desc, inlier_threshold=0.02)
    with pytest.raises(ValueError, match="target_keys"):
        register_descriptors(source, target, src_desc, tgt_desc[:5], inlier_threshold=0.02,
                             target_keys=np.array([0, 1, 2, 3, len(target)]))
    with pytest.raises(ValueError, match="levels"):
        register_descriptors(source, target, [src_desc, src_desc], [tgt_desc], inlier_threshold=0.02)
    with pytest.raises(ValueError, match="target_normals"):
        register_descriptors(source, target, src_desc, tgt_desc, inlier_threshold=0.02, refine=True)


@pytest.fixture(scope="module", params=["synthetic", "shared"])
def kitchen(request):
    """(source, target) of an indoor pair: a synthetic room pair everywhere, and the real
    3dmatch-redkitchen-5-0 where ../shared/data is present."""
    import synthetic_sources
    from conftest import read_real_pair

    if request.param == "synthetic":
        return synthetic_sources.indoor_pair_moved()[:2]
    return read_real_pair("3dmatch-redkitchen-5-0", "check the refined inlier mask and the classical "
                          "fitness on the real pair 3dmatch-redkitchen-5-0")[:2]


@pytest.mark.parametrize("method", ["fpfh", "fpfh-gc"])
def test_refine_recomputes_the_inlier_mask_at_the_refined_pose(kitchen, method):
    """With refine=True the mask used to stay RANSAC's, computed at the pose before ICP."""
    source, target = kitchen
    result = gcnet.register(source, target, method=method, refine=True)
    assert result.converged and "icp" in result.timings
    threshold = 1.5 * result.info["voxel_size"]
    moved = _moved(result.info["src_corr_points"], result.transformation)
    residual = np.linalg.norm(moved - result.info["tgt_corr_points"], axis=1)
    np.testing.assert_array_equal(result.inlier_mask, residual < threshold)


def test_classical_fitness_is_the_evaluation_of_the_voxelised_source(kitchen):
    source, target = kitchen
    result = gcnet.register(source, target)
    voxel = result.info["voxel_size"]
    src = gcnet.geometry.grid_subsample(source, voxel).points.astype(np.float64)
    tgt = gcnet.geometry.grid_subsample(target, voxel).points.astype(np.float64)
    d, _ = cKDTree(tgt).query(_moved(src, result.transformation))
    close = d < 1.5 * voxel
    assert result.fitness == pytest.approx(close.mean())
    assert result.inlier_rmse == pytest.approx(np.sqrt(np.mean(d[close] ** 2)), rel=1e-5)


def test_stage_settings_objects_and_the_flat_keywords_are_one_path():
    """register_descriptors takes MatchingSettings / RansacSettings / PoseSettings; the flat
    keywords it took before fold into them, so both spellings give the same pose bit for bit,
    and a field of no stage is refused."""
    from dataclasses import replace

    from gcnet.estimation import RANSAC_DEFAULTS
    from gcnet.registration import MatchingSettings, PoseSettings

    source, target, src_desc, tgt_desc, T = _own_descriptor_pair(7)
    levels_s, levels_t = [src_desc, src_desc[:, :8]], [tgt_desc, tgt_desc[:, :8]]
    flat = register_descriptors(source, target, levels_s, levels_t, inlier_threshold=0.02, seed=4,
                                voting_distance=0.05, max_iterations=5000, alternative_hypotheses=0, settle=False)
    typed = register_descriptors(source, target, levels_s, levels_t, inlier_threshold=0.02, seed=4,
                                 matching=MatchingSettings(voting_distance=0.05),
                                 ransac=replace(RANSAC_DEFAULTS, max_iterations=5000),
                                 pose=PoseSettings(alternative_hypotheses=0, settle=False))
    np.testing.assert_array_equal(flat.transformation, typed.transformation)
    np.testing.assert_allclose(typed.transformation, T, atol=1e-5)
    assert flat.num_iterations == typed.num_iterations <= 5000 and "settle" not in typed.timings
    with pytest.raises(TypeError, match="'colour'"):
        register_descriptors(source, target, src_desc, tgt_desc, inlier_threshold=0.02, colour="red")
    with pytest.raises(AttributeError):  # frozen: a shared default cannot be changed by one caller
        RANSAC_DEFAULTS.max_iterations = 1


# ------------------------------------------------------------------------- the registry


def _constant_factory(value):
    def make(**options):
        return lambda source, target: value

    return make


def test_registering_a_name_again_takes_effect_after_first_use():
    """get_method used to cache the factory it first imported: registering the name again by
    its "module:attribute" path afterwards was silently ignored."""
    rng = np.random.default_rng(0)
    source = rng.normal(size=(50, 3))
    T = _rigid(1)
    target = _moved(source, T)
    methods.register_method("test-again", "fake_methods:make_identity")
    try:
        np.testing.assert_array_equal(gcnet.register(source, target, method="test-again").transformation, np.eye(4))
        methods.register_method("test-again", "fake_methods:make_kabsch")
        np.testing.assert_allclose(gcnet.register(source, target, method="test-again").transformation, T, atol=1e-9)
        # a built-in name too, after it has been used
        gcnet.register(source, target, method="fpfh", num_samples=10)
        methods.register_method("fpfh", "fake_methods:make_kabsch")
        np.testing.assert_allclose(gcnet.register(source, target, method="fpfh").transformation, T, atol=1e-9)
    finally:
        methods.unregister_method("test-again")
        methods.unregister_method("fpfh")


def test_describe_method_and_method_spec_are_public():
    names = methods.available_methods()
    assert {"fpfh", "fpfh-gc", "gcnet", "open3d-fpfh"} <= set(names)
    for name in ("fpfh", "fpfh-gc", "gcnet", "open3d-fpfh"):
        info = methods.describe_method(name)
        assert info.builtin and info.summary and info.spec == methods.method_spec(name)
        module_name, attribute = info.spec.split(":")
        assert module_name.startswith("gcnet.methods.")
    methods.register_method("test-lambda", lambda **o: (lambda s, t: np.eye(4)), summary="a closure")
    try:
        assert methods.describe_method("test-lambda").spec is None and not methods.describe_method("test-lambda").builtin
        with pytest.raises(ValueError, match="cannot be rebuilt"):
            methods.method_spec("test-lambda")
    finally:
        methods.unregister_method("test-lambda")
    assert methods.method_spec("some.module:factory") == "some.module:factory"
    with pytest.raises(ValueError, match="unknown method"):
        methods.describe_method("no-such-method")


def test_a_built_in_name_can_be_replaced_and_restored():
    methods.register_method("fpfh", _constant_factory(np.eye(4)))
    try:
        assert not methods.describe_method("fpfh").builtin
    finally:
        methods.unregister_method("fpfh")
    assert methods.describe_method("fpfh").builtin


def test_the_runner_reads_no_private_registry_names():
    import inspect

    from gcnet.evaluation import runner

    source = inspect.getsource(runner)
    assert "methods._" not in source
