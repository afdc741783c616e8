"""The whole GCNet network: shapes, gradients, batch isolation, configs, checkpoints."""

import numpy as np
import pytest
import torch

from gcnet.model import build_model, get_config
from gcnet.model.checkpoint import VERSION, load_checkpoint, load_model, save_checkpoint
from gcnet.model.gcnet import count_parameters
from gcnet.model.inputs import prepare_pair
from gcnet.model.kpconv import KPConv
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


# Point pair features are the network's own work now (from batch["normals"]); whether
# prepare_pair still hands out the old "ppf" / "ppf_neighbors" keys must not matter here.
_OLD_PPF_KEYS = ("ppf", "ppf_neighbors")


def _prepare(src, tgt, config=TINY, **kwargs):
    batch = prepare_pair(src, tgt, config, **kwargs)
    return {k: v for k, v in batch.items() if k not in _OLD_PPF_KEYS}


@pytest.fixture(scope="module")
def batch(pair):
    src, tgt, T = pair
    return _prepare(src, tgt, T_target_source=T)


def test_output_shapes_and_unit_descriptors(batch):
    torch.manual_seed(0)
    model = build_model(TINY)
    out = model(batch)
    n0 = batch["points"][0].shape[0]
    for name in ("h", "m", "l"):
        feats = out[f"feats_{name}"]
        assert feats.shape == (n0, TINY.network.final_feats) and feats.dtype == torch.float32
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
    trainable = [(name, p) for name, p in model.named_parameters() if p.requires_grad]
    missing = [name for name, p in trainable if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing, f"no gradient reaches {missing}"
    frozen = [name for name, p in model.named_parameters() if not p.requires_grad]
    # Exactly the KPConv kernel points are parameters without gradient (the release's).
    assert frozen and all(name.endswith("conv.kernel_points") for name in frozen)
    assert all(p.grad is None for name, p in model.named_parameters() if name in frozen)


def test_kernel_points_are_stored_per_layer_and_travel_with_the_weights():
    """Each KPConv owns its (rotated) kernel points, a state-dict entry loaded with the weights."""
    model = build_model(TINY)
    convs = [m for m in model.modules() if isinstance(m, KPConv)]
    assert len(convs) == TINY.blocks.index("nearest_upsample")  # one per encoder block
    state = model.state_dict()
    keys = [k for k in state if k.endswith("kernel_points")]
    assert len(keys) == len(convs)
    first, second = convs[0].kernel_points, convs[1].kernel_points  # same level and radius
    assert first.shape == (TINY.network.num_kernel_points, 3) and not first.requires_grad
    assert not torch.allclose(first, second)  # each layer its own disposition
    torch.testing.assert_close(first.norm(dim=1), second.norm(dim=1))  # a rotation of the same one
    other = build_model(TINY)
    moved = {k: v + 0.01 if k.endswith("kernel_points") else v for k, v in state.items()}
    other.load_state_dict(moved)
    torch.testing.assert_close(other.encoder.blocks[0].conv.kernel_points, first + 0.01)


def test_loss_is_finite_without_positive_pairs(pair):
    src, tgt, T = pair
    far = T.copy()
    far[:3, 3] += 100.0  # a ground truth under which nothing overlaps
    batch = _prepare(src, tgt, T_target_source=far)
    assert len(batch["correspondences"]) == 0
    model = build_model(TINY)
    losses = GCNetLoss(TINY)(model(batch), batch, use_saliency=True)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def _encoder_skips(config, batches):
    torch.manual_seed(0)
    model = build_model(config)
    with torch.no_grad():
        return [model.encoder(b, model.norm_lengths(b)) for b in batches]


@pytest.fixture(scope="module")
def same_source_two_partners(pair):
    src, tgt, _ = pair
    return _prepare(src, tgt), _prepare(src, src[:500])


def test_cloud_scope_encoder_of_a_stacked_pair_equals_each_cloud_alone(same_source_two_partners):
    """norm_scope="cloud": per-cloud instance norms and per-cloud neighbourhoods, so the
    encoder never mixes the clouds of a pair."""
    stacked, alone = same_source_two_partners
    skips = _encoder_skips(TINY.replace(norm_scope="cloud"), (stacked, alone))
    for level in range(TINY.inputs.num_levels):
        n = int(stacked["lengths"][level][0])
        assert n == int(alone["lengths"][level][0])
        assert int(stacked["lengths"][level][1]) != int(alone["lengths"][level][1])
        torch.testing.assert_close(skips[0][level][:n], skips[1][level][:n], rtol=1e-4, atol=1e-4)


def test_pair_scope_encoder_features_depend_on_the_partner(same_source_two_partners):
    """The default norm_scope="pair" normalises over the stacked pair as the authors' release
    does: the same source gets other encoder features with another target."""
    stacked, alone = same_source_two_partners
    assert TINY.network.norm_scope == "pair"
    skips = _encoder_skips(TINY, (stacked, alone))
    for level in range(TINY.inputs.num_levels):
        n = int(stacked["lengths"][level][0])
        assert (skips[0][level][:n] - skips[1][level][:n]).abs().max() > 1e-2


def test_threedmatch_configuration_has_the_releases_size():
    """The authors' published counts: 8,862,229 values with the kernel points (11 KPConvs x 15
    x 3 = 495 of them), 8,861,734 trainable."""
    model = build_model("3dmatch")
    assert count_parameters(model, trainable_only=False) == 8_862_229
    assert count_parameters(model) == 8_861_734
    assert sum(p.numel() for k, p in model.state_dict().items() if k.endswith("kernel_points")) == 495


def test_ablation_switches_remove_their_modules(batch):
    no_phd = build_model(TINY.replace(use_phd=False))
    out = no_phd(batch)
    assert set(no_phd.decoder.branches) == {"h"}
    assert torch.equal(out["feats_m"], out["feats_h"]) and torch.equal(out["feats_l"], out["feats_h"])
    full = build_model(TINY)
    assert all(hasattr(full.interaction[i], "ppf") for i in (0, 2))
    no_gge = build_model(TINY.replace(use_gge=False))
    for i in (0, 2):  # the two GGE blocks keep only their graph encoder
        block = no_gge.interaction[i]
        assert not any(hasattr(block, name) for name in ("ppf", "fuse1", "fuse2")) and hasattr(block, "graph")
    assert count_parameters(no_gge) < count_parameters(full)
    batch_without_normals = {k: v for k, v in batch.items() if k != "normals"}
    assert no_gge(batch_without_normals)["feats_h"].shape[0] == batch["points"][0].shape[0]
    with pytest.raises(ValueError, match="normals"):
        full(batch_without_normals)
    wrong = dict(batch, normals=batch["normals"][:-1])
    with pytest.raises(ValueError, match="normals"):
        full(wrong)


def test_gge_uses_the_normals(batch):
    """The geometric branch reads batch["normals"]: other normals give other descriptors; the
    ablation without GGE ignores them."""
    torch.manual_seed(5)
    flipped = dict(batch, normals=torch.roll(batch["normals"], 1, dims=1))
    with torch.no_grad():
        model = build_model(TINY)
        assert not torch.allclose(model(batch)["feats_h"], model(flipped)["feats_h"], atol=1e-4)
        no_gge = build_model(TINY.replace(use_gge=False))
        torch.testing.assert_close(no_gge(batch)["feats_h"], no_gge(flipped)["feats_h"])


def test_checkpoint_round_trip_gives_the_same_outputs(tmp_path, batch):
    torch.manual_seed(3)
    model = build_model(TINY).eval()
    with torch.no_grad():  # kernel points unlike a fresh model's: they must come from the file
        model.encoder.blocks[1].conv.kernel_points.mul_(0.9)
    path = save_checkpoint(tmp_path / "m.pt", model, epoch=4)
    loaded = load_model(path)
    assert loaded.config == TINY and load_checkpoint(path)["epoch"] == 4
    assert load_checkpoint(path)["version"] == VERSION
    torch.testing.assert_close(loaded.encoder.blocks[1].conv.kernel_points, model.encoder.blocks[1].conv.kernel_points)
    with torch.inference_mode():
        a, b = model(batch), loaded(batch)
    for key in a:
        torch.testing.assert_close(a[key], b[key])
    # config= may name a native checkpoint's configuration, whose own values (limits) then win.
    assert load_model(path, config="tiny").config == TINY
    with pytest.raises(ValueError, match="own configuration is 'tiny', not config='small'"):
        load_model(path, config="small")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable gcnet checkpoint"):
        load_model(tmp_path / "junk.pt")
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a gcnet checkpoint"):
        load_model(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.pt")


def test_checkpoints_of_other_versions_are_refused(tmp_path):
    assert VERSION == 3
    model = build_model(TINY)
    payload = torch.load(save_checkpoint(tmp_path / "m.pt", model), weights_only=True)
    for version, message in ((1, "retrain"), (VERSION + 1, "newer")):
        torch.save(dict(payload, version=version), tmp_path / f"v{version}.pt")
        with pytest.raises(ValueError, match=message):
            load_model(tmp_path / f"v{version}.pt")
    # Weights that do not fit the configuration are refused with a message, not a traceback.
    torch.save(dict(payload, config=TINY.replace(gnn_feats=64).to_dict()), tmp_path / "wrong.pt")
    with pytest.raises(ValueError, match="do not fit"):
        load_model(tmp_path / "wrong.pt")


def test_version_2_checkpoints_with_their_flat_config_still_load(tmp_path, batch):
    """Version 2 stored the same weights with the config as one flat dict (the form the
    literal table of test_model_config.py holds): it loads into the same network."""
    from test_model_config import V2_PRESETS

    torch.manual_seed(4)
    model = build_model(TINY).eval()
    payload = torch.load(save_checkpoint(tmp_path / "m.pt", model), weights_only=True)
    flat = dict(V2_PRESETS["tiny"], neighbor_limits=[12, 16, 16, 16], max_points=3000)
    torch.save(dict(payload, version=2, config=flat), tmp_path / "v2.pt")
    loaded = load_model(tmp_path / "v2.pt")
    assert loaded.config == TINY
    with torch.inference_mode():
        a, b = model(batch), loaded(batch)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_batch_errors_name_the_problem(batch):
    model = build_model(TINY)
    with pytest.raises(ValueError, match="missing 'neighbors'"):
        model({k: v for k, v in batch.items() if k != "neighbors"})
    three = dict(batch, lengths=[torch.tensor([1, 1, int(l.sum()) - 2]) for l in batch["lengths"]])
    with pytest.raises(ValueError, match="one pair per batch"):
        model(three)


def test_a_cloud_with_one_superpoint_is_refused_by_name(pair):
    """An 8 cm source cloud keeps a single superpoint at the 3DMatch voxel sizes; the EdgeConvs
    have no neighbour to link it to (the release's knn cannot either): a ValueError that says so,
    not an IndexError from inside the graph encoder."""
    _, tgt, _ = pair
    small = np.random.default_rng(0).uniform(0.05, 0.13, (200, 3))
    batch = _prepare(small, tgt)
    assert int(batch["lengths"][-1][0]) == 1
    for config in (TINY, TINY.replace(use_gge=False)):
        with pytest.raises(ValueError, match="at least 2 points at the coarsest level"):
            build_model(config)(batch)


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
