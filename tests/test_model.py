"""The whole GCNet network: shapes, gradients, batch isolation, configs, checkpoints."""

import numpy as np
import pytest
import torch

from gcnet.data.collate import prepare_pair
from gcnet.model import build_model, get_config
from gcnet.model.checkpoint import load_checkpoint, load_model, save_checkpoint
from gcnet.model.config import GCNetConfig
from gcnet.model.encoder import level_influences
from gcnet.model.gcnet import count_parameters
from gcnet.model.loss import GCNetLoss

from registration_oracles import make_T, random_rotation

TINY = get_config("tiny", neighbor_limits=[12, 16, 16, 16], max_points=3000)


def _room_corner(n, seed):
    """Three perpendicular planes with a box: enough structure for normals and PPF."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 1.2, (n, 2))
    planes = [np.c_[a[:, 0], a[:, 1], np.zeros(n)], np.c_[a[:, 0], np.zeros(n), a[:, 1]],
              np.c_[np.zeros(n), a[:, 0], a[:, 1]]]
    box = rng.uniform(0.3, 0.6, (n // 2, 3))
    box[:, 2] = 0.3
    return np.vstack(planes + [box])


def _rigid(seed):
    rng = np.random.default_rng(seed)
    return make_T(random_rotation(rng), rng.uniform(-0.5, 0.5, 3))


@pytest.fixture(scope="module")
def pair():
    src = _room_corner(1500, 0)
    T = _rigid(1)
    tgt = _room_corner(1500, 2) @ T[:3, :3].T + T[:3, 3]
    return src, tgt, T


@pytest.fixture(scope="module")
def batch(pair):
    src, tgt, T = pair
    return prepare_pair(src, tgt, TINY, T_target_source=T)


def test_output_shapes_and_unit_descriptors(batch):
    torch.manual_seed(0)
    model = build_model(TINY)
    out = model(batch)
    n0 = batch["points"][0].shape[0]
    for name in ("h", "m", "l"):
        feats = out[f"feats_{name}"]
        assert feats.shape == (n0, TINY.final_feats) and feats.dtype == torch.float32
        torch.testing.assert_close(feats.norm(dim=1), torch.ones(n0), rtol=1e-5, atol=1e-5)
    assert out["overlap_logits"].shape == (n0,) and out["saliency_logits"].shape == (n0,)
    assert all(torch.isfinite(v).all() for v in out.values())
    # The three branches are different networks, so their descriptors differ.
    assert not torch.allclose(out["feats_h"], out["feats_m"])


def test_every_parameter_receives_a_gradient(batch):
    torch.manual_seed(0)
    model = build_model(TINY)
    losses = GCNetLoss(TINY)(model(batch), batch, use_saliency=True)
    losses["loss"].backward()
    missing = [name for name, p in model.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing, f"no gradient reaches {missing}"


def test_loss_is_finite_without_positive_pairs(pair):
    src, tgt, T = pair
    far = T.copy()
    far[:3, 3] += 100.0  # a ground truth under which nothing overlaps
    batch = prepare_pair(src, tgt, TINY, T_target_source=far)
    assert len(batch["correspondences"]) == 0
    model = build_model(TINY)
    losses = GCNetLoss(TINY)(model(batch), batch, use_saliency=True)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_encoder_of_a_stacked_pair_equals_each_cloud_alone(pair):
    """Per-cloud instance norms and per-cloud neighbourhoods: the encoder never mixes clouds."""
    src, tgt, _ = pair
    torch.manual_seed(0)
    model = build_model(TINY)
    stacked = prepare_pair(src, tgt, TINY)
    alone = prepare_pair(src, src[:500], TINY)  # same source, another partner
    skips = [model.encoder(b, *level_influences(b, TINY)) for b in (stacked, alone)]
    for level in range(TINY.num_levels):
        n = int(stacked["lengths"][level][0])
        assert n == int(alone["lengths"][level][0])
        torch.testing.assert_close(skips[0][level][:n], skips[1][level][:n], rtol=1e-4, atol=1e-4)


def test_threedmatch_configuration_has_the_papers_size():
    assert abs(count_parameters(build_model("3dmatch")) - 8.9e6) / 8.9e6 < 0.05


def test_ablation_switches_remove_their_modules(batch):
    no_phd = build_model(TINY.replace(use_phd=False))
    out = no_phd(batch)
    assert set(no_phd.decoder.branches) == {"h"}
    assert torch.equal(out["feats_m"], out["feats_h"]) and torch.equal(out["feats_l"], out["feats_h"])
    no_gge = build_model(TINY.replace(use_gge=False))
    assert not hasattr(no_gge.gge_in, "pointnet")
    assert count_parameters(no_gge) < count_parameters(build_model(TINY))
    batch_without_ppf = {k: v for k, v in batch.items() if k not in ("ppf", "ppf_neighbors")}
    assert no_gge(batch_without_ppf)["feats_h"].shape[0] == batch["points"][0].shape[0]
    with pytest.raises(ValueError, match="ppf"):
        build_model(TINY)(batch_without_ppf)


def test_presets_yaml_round_trip_and_bad_keys(tmp_path):
    for name in ("3dmatch", "kitti", "mvp", "small", "tiny"):
        config = get_config(name)
        config.save_yaml(tmp_path / f"{name}.yaml")
        assert get_config(tmp_path / f"{name}.yaml") == config
    assert get_config("kitti").first_voxel == 0.3 and get_config("mvp").num_levels == 3
    (tmp_path / "partial.yaml").write_text("preset: kitti\nepochs: 3\n")
    assert get_config(tmp_path / "partial.yaml") == get_config("kitti", epochs=3)
    with pytest.raises(ValueError, match="unknown GCNet config keys: bogus"):
        GCNetConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="unknown GCNet config"):
        get_config("nope")
    with pytest.raises(ValueError, match="divisible"):
        get_config("tiny", gnn_feats=30)


def test_checkpoint_round_trip_gives_the_same_outputs(tmp_path, batch):
    torch.manual_seed(3)
    model = build_model(TINY).eval()
    path = save_checkpoint(tmp_path / "m.pt", model, epoch=4)
    loaded = load_model(path)
    assert loaded.config == TINY and load_checkpoint(path)["epoch"] == 4
    with torch.inference_mode():
        a, b = model(batch), loaded(batch)
    for key in a:
        torch.testing.assert_close(a[key], b[key])
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable gcnet checkpoint"):
        load_model(tmp_path / "junk.pt")
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a gcnet checkpoint"):
        load_model(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.pt")


def test_batch_errors_name_the_problem(batch):
    model = build_model(TINY)
    with pytest.raises(ValueError, match="missing 'neighbors'"):
        model({k: v for k, v in batch.items() if k != "neighbors"})
    three = dict(batch, lengths=[torch.tensor([1, 1, int(l.sum()) - 2]) for l in batch["lengths"]])
    with pytest.raises(ValueError, match="one pair per batch"):
        model(three)


def test_inference_fast_paths_equal_the_differentiable_forward(batch):
    """Under inference_mode the CPU runs native KPConv loops and in-place norms; the outputs
    must be those of the autograd path."""
    torch.manual_seed(4)
    model = build_model(TINY)
    reference = model(batch)
    with torch.inference_mode():
        fast = model(batch)
    for key in reference:
        torch.testing.assert_close(fast[key], reference[key].detach(), rtol=2e-4, atol=2e-4)
