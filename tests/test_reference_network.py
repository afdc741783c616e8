"""Our GCNet IS the authors' GCNet: parameter counts, every stored output, their checkpoints.

The oracle is independent of this project: the authors' release was run on a real 3DMatch pair
(``reference_fixture``); we load its weights, feed its inputs and compare what every block
computes, in forward order, so a failure names the first block that diverges.
"""

from __future__ import annotations

import pickle
import re

import numpy as np
import pytest
import torch

import reference_fixture as ref
from gcnet.cli import main as cli_main
from gcnet.model import build_model, get_config
from gcnet.model.checkpoint import load_checkpoint, load_model
from gcnet.model.gcnet import count_parameters
from gcnet.model.reference_weights import from_reference_state_dict, reference_key_map

FINAL_ATOL = 1e-4  # the bound on the three final outputs
BLOCK_RTOL = 1e-4  # intermediates: max |diff| relative to the tensor's largest magnitude


@pytest.mark.parametrize("name", ["3dmatch", "kitti", "mvp"])
def test_parameter_counts_and_state_dict_shapes_are_the_releases(name):
    release = ref.shapes(name)
    model = build_model(name)
    assert count_parameters(model, trainable_only=False) == release["parameters"]
    assert count_parameters(model) == release["trainable"]
    # Zero tensors of the release's shapes must map onto every one of our tensors, exactly.
    zeros = {key: torch.zeros(shape) for key, shape in release["state_dict"].items()}
    model.load_state_dict(from_reference_state_dict(zeros, name), strict=True)


def test_the_configurations_carry_the_releases_defining_values():
    for name in ("3dmatch", "kitti", "mvp"):
        theirs = ref.shapes(name)["config"]
        ours = get_config(name)
        inputs, net = ours.inputs, ours.network
        assert ours.blocks == theirs["architecture"]
        assert (inputs.num_levels, inputs.first_voxel, inputs.conv_radius, net.first_feats, net.final_feats) == (
            theirs["num_layers"], theirs["first_subsampling_dl"], theirs["conv_radius"], theirs["first_feats_dim"],
            theirs["final_feats_dim"])
        assert (net.gnn_feats, net.edgeconv_k, net.num_heads, net.ppf_k, net.gge_bottleneck) == (
            theirs["gnn_feats_dim"], theirs["dgcnn_k"], theirs["num_head"], theirs["ppf_k"], theirs["bottleneck"])
        assert net.ppf_radius == pytest.approx(theirs["first_subsampling_dl"] * theirs["radius_mul"])
        assert net.num_kernel_points == theirs["num_kernel_points"] and net.kp_extent == theirs["KP_extent"]
        assert net.norm_scope == "pair"  # the release's instance norm over the stacked pair


def _reference_model():
    model = build_model("3dmatch")
    model.load_state_dict(from_reference_state_dict(ref.state_dict(), "3dmatch"))
    return model.eval()


class _Recorder:
    """Forward hooks on our modules, keyed by module path: the outputs of every call."""

    def __init__(self, model):
        self.calls: dict[str, list] = {}
        for path, module in model.named_modules():
            module.register_forward_hook(self._hook(path))
        attention = model.interaction[1]
        raw = attention.message

        def message(x, y):  # the block output before the residual, as the fixture stores it
            out = raw(x, y)
            self.calls.setdefault("interaction.1#message", []).append(out)
            return out

        attention.message = message

    def _hook(self, path):
        def hook(module, args, output):
            self.calls.setdefault(path, []).append(output)
        return hook


@pytest.fixture(scope="module")
def run():
    """(our model, recorded calls, our outputs, the fixture's outputs)."""
    ref.require_fixture(f"run our GCNet with the weights and input batch of {ref.RELEASE} and compare every "
                        "block's output with theirs (1e-4)")
    torch.set_num_threads(2)
    model = _reference_model()
    recorder = _Recorder(model)
    with torch.inference_mode():
        out = model(ref.batch())
    return model, recorder.calls, out, ref.outputs()


def _comparisons(model, calls, out, theirs):
    """[(fixture key, ours, theirs)] in forward order, every stored intermediate included."""
    sizes = [len(p) for p in ref.batch()["points"]]
    rows = {n: theirs[f"rows_idx_level{l}"] for l, n in enumerate(sizes)}
    cols = [theirs["cols_idx_gnn_src"], theirs["cols_idx_gnn_tgt"]]
    key_map = reference_key_map(model.config, model.state_dict().keys())

    def stored_rows(t):
        t = t.numpy()
        return t[rows[len(t)]]

    items = []
    for i in range(len(model.encoder.blocks)):
        items.append((f"encoder_blocks.{i}#call0.out", stored_rows(calls[f"encoder.blocks.{i}"][0])))
    items.append(("bottleneck#call0.out", calls["bottleneck"][0].numpy().T[None]))
    for j in (0, 2):
        for k in (0, 1):
            if j == 2:
                items.append((f"info_interative.blocks.2#call{k}.in.1", calls["interaction.1"][0][k].numpy()[cols[k]]
                              .T[None]))
            for theirs_name, ours in (("ppf", "ppf"), ("gcn", "graph")):
                items.append((f"info_interative.blocks.{j}.{theirs_name}#call{k}.out",
                              calls[f"interaction.{j}.{ours}"][k].numpy()[cols[k]].T[None]))
            items.append((f"info_interative.blocks.{j}#call{k}.out",
                          calls[f"interaction.{j}"][k].numpy()[cols[k]].T[None]))
        if j == 0:
            for k in (0, 1):
                items.append((f"info_interative.blocks.1#call{k}.out",
                              calls["interaction.1#message"][k].numpy()[cols[k]].T[None]))
    items.append(("info_interative#call0.out.0", calls["interaction.2"][0].numpy().T[None]))
    items.append(("info_interative#call0.out.1", calls["interaction.2"][1].numpy().T[None]))
    items.append(("pro_gnn#call0.out", calls["overlap.project"][0].numpy().T[None]))
    items.append(("attn_score#call0.out", calls["overlap.score"][0].numpy().T[None]))
    items.append(("decoder_blocks.0#call0.in.0.cols256_258", calls["overlap"][0].numpy()[:, -2:]))
    for key in sorted(theirs, key=lambda k: [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", k)]):
        match = re.fullmatch(r"(decoder_blocks(?:_m|_l)?)\.(\d+)#call0\.out", key)
        if match:
            module = key_map[f"{match[1]}.{match[2]}.mlp.weight"].rsplit(".linear.weight", 1)[0]
            items.append((key, stored_rows(calls[module][0])))
    c = model.config.network.final_feats
    h = torch.cat([out["feats_h"], torch.sigmoid(out["overlap_logits"])[:, None],
                   torch.sigmoid(out["saliency_logits"])[:, None]], 1)
    items += [("output.feats_h", h.numpy()), ("output.feats_m", out["feats_m"].numpy()),
              ("output.feats_l", out["feats_l"].numpy()),
              ("output.temperature", model.overlap.temperature.detach().numpy())]
    assert h.shape[1] == c + 2
    return [(key, ours, theirs[key]) for key, ours in items if key in theirs]


def test_every_stored_output_is_compared(run):
    model, calls, out, theirs = run
    compared = {key for key, _, _ in _comparisons(model, calls, out, theirs)}
    inputs_or_indices = {k for k in theirs if k.startswith(("rows_idx", "cols_idx", "info_interative#call0.in."))}
    assert set(theirs) - inputs_or_indices == compared


def test_every_block_reproduces_the_release(run):
    """Within 1e-4 of each tensor's scale, in forward order: the first divergence is named."""
    for key, ours, theirs in _comparisons(*run):
        assert ours.shape == theirs.shape, f"{key}: shape {ours.shape}, the release's {theirs.shape}"
        scale = max(float(np.abs(theirs).max()), 1e-12)
        diff = float(np.abs(ours - theirs).max())
        assert diff <= BLOCK_RTOL * scale, (f"first divergence at {key}: max |diff| {diff:.3g} "
                                            f"({diff / scale:.3g} of the tensor's scale {scale:.3g})")


def test_final_outputs_within_1e_4(run):
    _, _, out, theirs = run
    h = theirs["output.feats_h"]
    assert np.abs(out["feats_h"].numpy() - h[:, :32]).max() <= FINAL_ATOL
    assert np.abs(torch.sigmoid(out["overlap_logits"]).numpy() - h[:, 32]).max() <= FINAL_ATOL
    assert np.abs(torch.sigmoid(out["saliency_logits"]).numpy() - h[:, 33]).max() <= FINAL_ATOL
    assert np.abs(out["feats_m"].numpy() - theirs["output.feats_m"]).max() <= FINAL_ATOL
    assert np.abs(out["feats_l"].numpy() - theirs["output.feats_l"]).max() <= FINAL_ATOL


# ------------------------------------------------------------------------------------ loading


def _write_reference(path, wrap):
    state = ref.state_dict()
    if wrap == "module":
        state = {f"module.{k}": v for k, v in state.items()}
    payload = {"model": state, "epoch": 7} if wrap == "nested" else state
    torch.save(payload, path)
    return path


@pytest.mark.parametrize("wrap", ["bare", "nested", "module"])
@pytest.mark.slow
def test_authors_checkpoint_formats_load_and_give_the_releases_outputs(tmp_path, run, wrap):
    _, _, out, theirs = run
    path = _write_reference(tmp_path / f"{wrap}.pth", wrap)
    payload = load_checkpoint(path)
    assert payload["source"] == "reference" and payload["config"]["name"] == "3dmatch"
    model = load_model(path)
    with torch.inference_mode():
        again = model(ref.batch())
    assert np.abs(again["feats_h"].numpy() - theirs["output.feats_h"][:, :32]).max() <= FINAL_ATOL
    torch.testing.assert_close(again["feats_h"], out["feats_h"], rtol=0, atol=0)


def test_a_checkpoint_for_another_configuration_is_refused_with_the_keys(tmp_path):
    ref.require_fixture(f"check that the checkpoint of {ref.RELEASE} is refused for another configuration")
    path = _write_reference(tmp_path / "m.pth", "bare")
    with pytest.raises(ValueError, match=r"does not fit the 'kitti' configuration.*encoder_blocks\.\d+\."):
        load_checkpoint(path, config="kitti")
    state = ref.state_dict()
    del state["pro_gnn.bias"]
    state["encoder_blocks.0.KPConv.weights"] = torch.zeros(15, 1, 32)
    torch.save(state, tmp_path / "broken.pth")
    with pytest.raises(ValueError, match=r"fits none of the paper configurations"):
        load_checkpoint(tmp_path / "broken.pth")
    with pytest.raises(ValueError, match=r"missing: pro_gnn\.bias.*wrong shape: encoder_blocks\.0\.KPConv\.weights"):
        load_checkpoint(tmp_path / "broken.pth", config="3dmatch")


class _RunsCode:
    def __reduce__(self):  # unpickling this calls open(marker, "w"): a file appears if it runs
        return (open, (str(_RunsCode.marker), "w"))


def test_a_pth_whose_pickle_runs_code_is_refused_without_running_it(tmp_path):
    _RunsCode.marker = tmp_path / "ran"
    state = {"encoder_blocks.0.KPConv.weights": torch.zeros(1), "info_interative.x": _RunsCode()}
    path = tmp_path / "evil.pth"
    with open(path, "wb") as f:
        pickle.dump(state, f)
    torch.save({"model": state}, tmp_path / "evil-zip.pth")
    for file in (path, tmp_path / "evil-zip.pth"):
        with pytest.raises(ValueError, match="not a readable gcnet checkpoint"):
            load_checkpoint(file)
    assert not _RunsCode.marker.exists()


def test_convert_weights_writes_a_native_checkpoint(tmp_path, capsys):
    ref.require_fixture(f"convert the checkpoint of {ref.RELEASE} with gcnet convert-weights")
    source = _write_reference(tmp_path / "theirs.pth", "module")
    target = tmp_path / "ours.pt"
    assert cli_main(["convert-weights", str(source), str(target), "--config", "3dmatch"]) == 0
    native = load_checkpoint(target)
    assert native["format"] == "gcnet-checkpoint" and "source" not in native
    expected = from_reference_state_dict(ref.state_dict(), "3dmatch")
    assert set(native["model"]) == set(expected)
    for key, value in expected.items():
        torch.testing.assert_close(native["model"][key], value, rtol=0, atol=0)
    assert cli_main(["convert-weights", str(target), str(tmp_path / "again.pt")]) == 2
    assert "already a native gcnet checkpoint" in capsys.readouterr().err


# ------------------------------------------------------------------------- from raw points


@pytest.mark.slow
def test_whole_path_from_raw_points_matches_the_releases_descriptor_matches(run):
    """prepare_pair on the raw pair (gcnet's own native normals and pyramid, in the release's
    collate mode that the paper configurations default to) + the release's weights:
    matching each source point to its nearest target descriptor must pick the target point the
    release's descriptors pick, for >= 99 % of the source points."""
    from gcnet.model.inputs import prepare_pair

    model, _, _, theirs = run
    source, target = np.load(ref.PAIR_DIR / "source.npy"), np.load(ref.PAIR_DIR / "target.npy")
    batch = prepare_pair(source, target, "3dmatch")
    with torch.inference_mode():
        ours = model(batch)["feats_h"].numpy()
    fixture_points = ref.inputs()["points_l0"]
    n_theirs = int(ref.inputs()["stacked_lengths_l0"][0])
    n_ours = int(batch["lengths"][0][0])
    assert n_ours == n_theirs

    def rows_by_point(points, offset):
        return {p.tobytes(): offset + i for i, p in enumerate(np.asarray(points, np.float32))}

    # Level 0 holds the raw points bit for bit, in another order: map our rows to theirs per cloud
    # (the two fragments may share coordinates).
    mine = batch["points"][0].numpy()
    to_theirs = np.concatenate([
        [index[p.tobytes()] for p in rows]
        for index, rows in ((rows_by_point(fixture_points[:n_theirs], 0), mine[:n_ours]),
                            (rows_by_point(fixture_points[n_theirs:], n_theirs), mine[n_ours:]))])
    desc_theirs = theirs["output.feats_h"][:, :32]

    def matches(desc, src_rows, tgt_rows):
        d = torch.cdist(torch.from_numpy(desc[src_rows]), torch.from_numpy(desc[tgt_rows]))
        return tgt_rows[d.argmin(dim=1).numpy()]

    src_ours, tgt_ours = np.arange(n_ours), np.arange(n_ours, len(mine))
    picked_ours = to_theirs[matches(ours, src_ours, tgt_ours)]
    picked_theirs = matches(desc_theirs, to_theirs[src_ours], to_theirs[tgt_ours])
    agreement = float(np.mean(picked_ours == picked_theirs))
    assert agreement >= 0.99, f"only {100 * agreement:.2f} % of the source points pick the release's target point"
    # The release collate rebuilds the release's batch itself, so the descriptors are the same too.
    assert np.abs(ours - desc_theirs[to_theirs]).max() <= FINAL_ATOL
