"""Learned registration (method "gcnet"): the pipeline around the network, with oracles."""

import json

import numpy as np
import pytest
import torch

import gcnet
from gcnet.cli import main
from gcnet.data.pair_folder import write_pair
from gcnet.methods.gcnet import GCNetRegistration, LearnedFeatures, make_gcnet
from gcnet.model import build_model, get_config
from gcnet.model.checkpoint import save_checkpoint

from test_model import _rigid, _room_corner

TINY = get_config("tiny", neighbor_limits=[12, 16, 16, 16], max_points=3000, num_samples=800)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", build_model(TINY))


@pytest.fixture(scope="module")
def pair():
    T = _rigid(5)
    src = _room_corner(1500, 0)
    tgt = _room_corner(1500, 0) @ T[:3, :3].T + T[:3, 3]
    return src, tgt, T


def _oracle_describe(T_scaled):
    """A stand-in network whose descriptors are positions in the target frame: the nearest
    descriptor is then the true match, so the pipeline must recover T exactly."""

    def describe(self, source, target, timer=None):
        src = np.asarray(source, np.float64) * self.scale
        tgt = np.asarray(target, np.float64) * self.scale
        moved = src @ T_scaled[:3, :3].T + T_scaled[:3, 3]
        def feats(p):
            return (p / 10.0).astype(np.float32)
        return (LearnedFeatures(src, [feats(moved)] * 3, np.ones(len(src), np.float32)),
                LearnedFeatures(tgt, [feats(tgt)] * 3, np.ones(len(tgt), np.float32)))

    return describe


@pytest.mark.parametrize("units", [1.0, 100.0])  # metres, and the same scene in centimetres
def test_pipeline_recovers_the_pose_from_perfect_descriptors(weights, pair, monkeypatch, units):
    src, tgt, T = pair
    T_units = T.copy()
    T_units[:3, 3] *= units
    # Every point sampled, so each source point's true match is among the target samples.
    method = make_gcnet(weights=weights, voxel_size=TINY.inputs.first_voxel * units, num_samples=100_000)
    assert method.scale == pytest.approx(1 / units)
    monkeypatch.setattr(GCNetRegistration, "describe", _oracle_describe(T))
    result = method(src * units, tgt * units)
    assert result.converged
    np.testing.assert_allclose(result.transformation[:3, :3], T[:3, :3], atol=1e-5)
    np.testing.assert_allclose(result.transformation[:3, 3], T_units[:3, 3], atol=1e-5 * units)
    assert result.info["method"] == "gcnet" and result.info["voxel_size"] == pytest.approx(TINY.inputs.first_voxel * units)
    assert sum(result.info["voting_levels"]) == result.info["num_correspondences"] > 0


def test_fitness_and_rmse_mean_what_they_mean_for_every_method(weights, pair, monkeypatch):
    """"gcnet" used to report RANSAC's inlier fraction of its correspondences as fitness and its
    inlier RMSE in the network's scaled units. Now both come from the back end's evaluation of
    the level-0 source against the target, in the caller's unit: the same scene in centimetres
    gives the same fitness and 100x the RMSE, and fitness is the k-d tree's fraction."""
    from scipy.spatial import cKDTree

    src, tgt, T = pair
    rng = np.random.default_rng(3)
    keep = np.arange(len(tgt)) < 0.6 * len(tgt)  # 60 % overlap, 2 mm noise on the target
    tgt = tgt[keep] + rng.normal(scale=0.002, size=(int(keep.sum()), 3))
    monkeypatch.setattr(GCNetRegistration, "describe", _oracle_describe(T))
    out = {}
    for units in (1.0, 100.0):
        method = make_gcnet(weights=weights, voxel_size=TINY.inputs.first_voxel * units, num_samples=100_000)
        result = method(src * units, tgt * units)
        # The pose itself is right (the oracle descriptors make it so); whether it is trusted is
        # not this test's question: a bare room corner is symmetric, and the verification says so.
        np.testing.assert_allclose(result.transformation[:3, :3], T[:3, :3], atol=1e-2)
        np.testing.assert_allclose(result.transformation[:3, 3], T[:3, 3] * units, atol=1e-2 * units)
        threshold = TINY.inference.inlier_threshold_for(100_000) * units
        d, _ = cKDTree(tgt * units).query((src * units) @ result.transformation[:3, :3].T + result.transformation[:3, 3])
        assert result.fitness == pytest.approx(np.mean(d < threshold), abs=2e-3)
        out[units] = result
    assert 0.55 < out[1.0].fitness < 0.8  # 60 % of the target kept; its neighbours cover a little more
    assert out[100.0].fitness == pytest.approx(out[1.0].fitness, abs=2e-3)
    assert out[100.0].inlier_rmse == pytest.approx(100 * out[1.0].inlier_rmse, rel=0.02)
    assert 0.001 < out[1.0].inlier_rmse < 0.015  # metres: noise and point spacing, under the 0.025 threshold


def test_scaling_the_clouds_with_the_voxel_gives_the_same_descriptors(weights, pair):
    src, tgt, _ = pair
    plain = make_gcnet(weights=weights)
    scaled = make_gcnet(weights=weights, voxel_size=TINY.inputs.first_voxel * 4)
    a, b = plain.describe(src, tgt)[0], scaled.describe(src * 4, tgt * 4)[0]
    np.testing.assert_allclose(a.points, b.points, atol=1e-5)
    for x, y in zip(a.levels, b.levels):
        np.testing.assert_allclose(x, y, atol=1e-4)


def test_sampling_prefers_high_scores(weights):
    method = make_gcnet(weights=weights, num_samples=50)
    scores = np.full(1000, 1e-6, np.float32)
    scores[:50] = 1.0
    feats = LearnedFeatures(np.zeros((1000, 3)), [], scores)
    keys = method._sample(feats, np.random.default_rng(0))
    assert len(keys) == 50 == len(np.unique(keys)) and np.mean(keys < 50) > 0.95
    assert np.array_equal(method._sample(LearnedFeatures(np.zeros((10, 3)), [], np.ones(10)), None), np.arange(10))


def test_register_front_door_with_an_untrained_model(weights, pair):
    src, tgt, _ = pair
    result = gcnet.register(src, tgt, method="gcnet", weights=str(weights), num_samples=400)
    assert result.transformation.shape == (4, 4)
    assert {"pyramid", "network", "sampling", "voting", "ransac", "evaluate"} <= set(result.timings)
    assert result.correspondences.ndim == 2 and result.correspondences.shape[1] == 2


def test_settle_false_returns_the_pose_before_settling(weights, pair):
    """The native estimator's pose is settled by default (info["settled_from"] is the pose
    before, when it moved); settle=False returns that pose itself, the same RANSAC run."""
    src, tgt, _ = pair
    settled = gcnet.register(src, tgt, method="gcnet", weights=str(weights), num_samples=400)
    plain = gcnet.register(src, tgt, method="gcnet", weights=str(weights), num_samples=400, settle=False)
    assert "settle" not in plain.timings and "settled_from" not in plain.info
    # Whether or not settling ran (it runs once RANSAC found a pose) and moved the pose:
    before = settled.info.get("settled_from", settled.transformation)
    np.testing.assert_array_equal(np.asarray(before), plain.transformation)


def test_missing_weights_and_bad_device_are_clear_errors(weights):
    with pytest.raises(ValueError, match="needs weights=PATH"):
        make_gcnet()
    with pytest.raises(FileNotFoundError):
        make_gcnet(weights="/nonexistent/model.pt")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            make_gcnet(weights=weights, device="cuda")


@pytest.mark.slow
def test_cli_register_and_eval_with_weights(weights, pair, tmp_path, capsys):
    src, tgt, T = pair
    folder = write_pair(tmp_path / "pairs" / "corner", src, tgt, T)
    np.save(tmp_path / "src.npy", src)
    np.save(tmp_path / "tgt.npy", tgt)
    code = main(["register", str(tmp_path / "src.npy"), str(tmp_path / "tgt.npy"), "--method", "gcnet",
                 "--weights", str(weights), "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code in (0, 1) and np.asarray(report["T_target_source"]).shape == (4, 4)
    assert "network" in report["timings"]
    assert main(["eval", "--data", str(folder.parent), "--method", "gcnet", "--weights", str(weights),
                 "--out", str(tmp_path / "results"), "--quiet"]) == 0
    assert (tmp_path / "results").is_dir()
