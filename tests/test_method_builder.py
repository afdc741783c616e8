"""One builder for every door (issue 27): gcnet.register, `gcnet register`, `gcnet eval` and the
batch engine build a method from the options the user set, and nothing else, refuse unknown
options alike, verify alike, and so give the same pose for the same pair, options and seed."""

from __future__ import annotations

import json

import fake_methods
import numpy as np
import pytest

import gcnet
from gcnet import cli, methods
from gcnet.batch import register_many
from gcnet.data.pair_folder import PairFolder, write_pair
from gcnet.evaluation.records import read_records
from gcnet.evaluation.runner import run_evaluation
from gcnet.methods.builder import build_method, method_settings


@pytest.fixture
def recording():
    methods.register_method("test-recording", fake_methods.make_recording)
    fake_methods.BUILT_WITH.clear()
    yield fake_methods.BUILT_WITH
    methods.unregister_method("test-recording")


@pytest.fixture(scope="module")
def small_pair():
    """A synthetic object pair (exact ground truth), subsampled to keep every method quick."""
    from gcnet.data import synthetic

    source, target, T, _ = synthetic.object_pair(9102)
    return source[::4], target[::4], T


def _write_clouds(tmp_path, source, target, T):
    np.save(tmp_path / "s.npy", source)
    np.save(tmp_path / "t.npy", target)
    return write_pair(tmp_path / "pairs" / "one", source, target, T).parent


# ----------------------------------------------------------- exactly the options the user set


def test_a_user_method_gets_exactly_the_options_given_to_gcnet_register(recording, rng):
    cloud = rng.normal(size=(50, 3))
    gcnet.register(cloud, cloud, method="test-recording")
    gcnet.register(cloud, cloud, method="test-recording", seed=7, colour="red", num_threads=1)
    assert recording == [{}, {"seed": 7, "colour": "red", "num_threads": 1}]


def test_a_user_method_gets_exactly_the_options_given_to_gcnet_register_cli(recording, rng, tmp_path):
    cloud = rng.normal(size=(50, 3))
    np.save(tmp_path / "a.npy", cloud)
    args = ["register", str(tmp_path / "a.npy"), str(tmp_path / "a.npy"), "--method", "test-recording"]
    cli.main(args)
    cli.main(args + ["--seed", "3", "--voxel-size", "0.5", "--refine"])
    assert recording == [{}, {"seed": 3, "voxel_size": 0.5, "refine": True}]


def test_a_user_method_gets_exactly_the_options_given_to_gcnet_eval(recording, rng, tmp_path):
    cloud = rng.normal(size=(50, 3))
    data = _write_clouds(tmp_path, cloud, cloud, np.eye(4))
    cli.main(["eval", "--data", str(data), "--method", "test-recording", "--out", str(tmp_path / "a"), "--quiet"])
    cli.main(["eval", "--data", str(data), "--method", "test-recording", "--out", str(tmp_path / "b"), "--quiet",
              "--seed", "5", "--voxel-size", "auto"])
    assert recording == [{}, {"seed": 5, "voxel_size": "auto"}]


def test_a_user_method_gets_exactly_the_options_given_to_the_batch_engine(recording, rng):
    cloud = rng.normal(size=(50, 3))
    register_many([(cloud, cloud)], method="test-recording", progress=False, seed=11)
    assert recording == [{"seed": 11}]


# ------------------------------------------------------------------- one refusal for every method


@pytest.mark.parametrize("name", ["fpfh", "fpfh-gc", "gcnet", "open3d-fpfh"])
def test_an_unknown_option_is_refused_alike_by_every_built_in_method(name):
    # checked against the method's settings before its factory runs: no torch, Open3D or weights needed
    with pytest.raises(TypeError, match=rf"method '{name}' has no setting 'colour'; its settings: .*seed"):
        build_method(name, {"colour": "red"})
    settings = method_settings(methods.get_factory(name))
    assert {"voxel_size", "seed", "num_threads", "max_iterations"} <= set(settings)


def test_open3d_fpfh_refuses_what_it_used_to_drop_silently():
    assert "num_samples" not in method_settings(methods.get_factory("open3d-fpfh"))
    with pytest.raises(TypeError, match="'open3d-fpfh' has no setting 'weights'"):
        gcnet.register(np.eye(3), np.eye(3), method="open3d-fpfh", weights="model.pt")


def test_a_user_factory_with_named_keywords_is_checked_by_its_signature(rng):
    methods.register_method("test-named", lambda voxel_size="auto", seed=0: (lambda s, t: np.eye(4)))
    try:
        with pytest.raises(TypeError, match=r"'test-named' has no setting 'refine'; its settings: voxel_size, seed"):
            gcnet.register(rng.normal(size=(20, 3)), rng.normal(size=(20, 3)), method="test-named", refine=True)
    finally:
        methods.unregister_method("test-named")


@pytest.mark.parametrize("options, error", [({"seed": -1}, ValueError), ({"seed": 2**63}, ValueError),
                                            ({"seed": 1.5}, TypeError), ({"num_samples": 0}, ValueError),
                                            ({"confidence": 1.0}, ValueError), ({"voxel_size": -0.1}, ValueError)])
def test_shared_options_are_checked_at_every_door(options, error, tmp_path, rng):
    key = next(iter(options))
    with pytest.raises(error, match=key):
        build_method("fpfh", options)
    cloud = rng.normal(size=(50, 3))
    with pytest.raises(error, match=key):
        gcnet.register(cloud, cloud, method="fpfh", **options)
    with pytest.raises(error, match=key):
        run_evaluation([(cloud, cloud, np.eye(4), {})], "fpfh", tmp_path / "out", options=options, progress=False)


def test_a_method_s_own_default_holds_through_register(rng):
    """open3d-fpfh's tutorial draw limit (100,000) used to be replaced by register()'s 1,000,000:
    the verification's test count is the draw limit, so it shows which one ran."""
    pytest.importorskip("open3d")
    from gcnet.data import synthetic

    source, target, _, _ = synthetic.object_pair(9102)
    result = gcnet.register(source[::4], target[::4], method="open3d-fpfh", voxel_size=0.05)
    if result.converged or "verification" in result.info:
        assert result.info["verification"]["num_tests"] == 100_000


# ---------------------------------------------------------------- the same pose through every door


def _learned_options(tmp_path_factory):
    torch = pytest.importorskip("torch")
    from gcnet.model import build_model, get_config
    from gcnet.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    config = get_config("tiny", neighbor_limits=[12, 16, 16, 16], max_points=3000, num_samples=400)
    return {"weights": str(save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", build_model(config)))}


@pytest.mark.parametrize("name", ["fpfh", "fpfh-gc", "open3d-fpfh", "gcnet"])
def test_register_and_eval_give_bit_identical_poses(name, small_pair, tmp_path, tmp_path_factory):
    source, target, T = small_pair
    options = {"seed": 3}
    if name == "open3d-fpfh":
        pytest.importorskip("open3d")
        options["voxel_size"] = 0.05  # a coarse voxel keeps Open3D's recipe quick
        # Open3D's RANSAC draws from one generator shared by its threads, so with several its
        # pose depends on their scheduling (seen under load); with one it is the seed's alone.
        options["num_threads"] = 1
    if name == "gcnet":
        options.update(_learned_options(tmp_path_factory))
    data = _write_clouds(tmp_path, source, target, T)
    pose = gcnet.register(source, target, method=name, **options)
    summary = run_evaluation(PairFolder(data), name, tmp_path / "out", options=options, progress=False, plots=False)
    (record,) = summary["records"]
    np.testing.assert_array_equal(np.array(record["T_est"]), pose.transformation)
    assert record["converged"] == pose.converged and record["score"] == pose.score
    (batch,) = register_many([(tmp_path / "s.npy", tmp_path / "t.npy")], method=name, progress=False, **options)
    np.testing.assert_array_equal(batch.transformation, pose.transformation)


# ----------------------------------------------------------------- eval verifies as register does


def test_eval_verifies_a_method_that_does_not_and_takes_min_score(small_pair, tmp_path, capsys):
    methods.register_method("test-bare", fake_methods.make_bare)
    try:
        data = _write_clouds(tmp_path, *small_pair)
        summary = run_evaluation(PairFolder(data), "test-bare", tmp_path / "bare", progress=False, plots=False)
        (record,) = summary["records"]
        assert not record["converged"] and "reported no correspondences" in record["error"]
    finally:
        methods.unregister_method("test-bare")
    scores = {}
    for min_score in ("0.0", "1.0"):
        out = tmp_path / f"min-{min_score}"
        cli.main(["eval", "--data", str(data), "--method", "fpfh-gc", "--out", str(out), "--quiet",
                  "--min-score", min_score])
        (record,) = read_records(out / "pairs.jsonl")
        assert json.loads((out / "run.json").read_text())["min_score"] == float(min_score)
        assert record["converged"] == (record["score"] >= float(min_score))
        scores[min_score] = record["score"]
    assert scores["0.0"] == scores["1.0"]  # the threshold decides, the score is the method's


def test_the_old_inlier_threshold_flag_still_works_with_a_note(small_pair, tmp_path, capsys):
    data = _write_clouds(tmp_path, *small_pair)
    cli.main(["eval", "--data", str(data), "--method", "fpfh", "--out", str(tmp_path / "out"), "--quiet",
              "--inlier-threshold", "0.2"])
    assert "--inlier-threshold is now --inlier-ratio-distance" in capsys.readouterr().err
    assert json.loads((tmp_path / "out" / "run.json").read_text())["inlier_ratio_distance"] == 0.2
    with pytest.warns(DeprecationWarning, match="inlier_ratio_distance"):
        summary = run_evaluation(PairFolder(data), "fpfh", tmp_path / "out", inlier_threshold=0.2, data_label=str(data),
                                 progress=False, plots=False)
    assert summary["pairs"] == 1  # the same run as the command's: resumed, not refused


def test_register_cli_takes_voxel_size_auto(small_pair, tmp_path, capsys):
    source, target, _ = small_pair
    _write_clouds(tmp_path, source, target, np.eye(4))
    code = cli.main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--voxel-size", "auto", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code in (0, 1) and report["info"]["voxel_size"] > 0


def test_the_fpfh_threshold_in_voxels_says_so_and_its_old_name_still_works(small_pair):
    source, target, _ = small_pair
    new = gcnet.register(source, target, method="fpfh", inlier_threshold_voxels=2.0, voxel_size=0.05)
    with pytest.warns(DeprecationWarning, match="inlier_threshold_voxels"):
        old = gcnet.register(source, target, method="fpfh", inlier_threshold=2.0, voxel_size=0.05)
    np.testing.assert_array_equal(new.transformation, old.transformation)
    default = gcnet.register(source, target, method="fpfh", voxel_size=0.05)
    # the inlier mask is the residual test at the final pose, at 2 (and by default 1.5) voxels of 0.05
    for result, distance in ((new, 0.10), (default, 0.075)):
        moved = result.info["src_corr_points"] @ result.transformation[:3, :3].T + result.transformation[:3, 3]
        residual = np.linalg.norm(moved - result.info["tgt_corr_points"], axis=1)
        np.testing.assert_array_equal(result.inlier_mask, residual < distance)
