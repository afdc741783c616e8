"""gcnet.model.config: the sectioned GCNetConfig against the flat configuration it replaced.

The oracle is ``V2_PRESETS``: every preset's ``to_dict()`` as the flat GCNetConfig wrote it
before the fields moved into sections (dumped from that code, the form version-2 checkpoints
store). The sectioned presets must flatten to exactly these values, and these dicts must still
load.
"""

from __future__ import annotations

import pytest
import yaml

from gcnet.model import config as config_module
from gcnet.model.config import PRESETS, GCNetConfig, InputsConfig, get_config

# Dumped with the flat GCNetConfig (git 5ce2f04): {preset: GCNetConfig.to_dict()}.
V2_PRESETS = {
    "3dmatch": {
        "name": "3dmatch", "num_levels": 4, "first_voxel": 0.025, "conv_radius": 2.5, "kp_extent": 2.0,
        "num_kernel_points": 15, "neighbor_limits": [38, 36, 35, 38], "collate": "release", "architecture": None,
        "norm_scope": "pair", "first_feats": 128, "gnn_feats": 256, "final_feats": 32, "num_heads": 4,
        "gge_bottleneck": False, "ppf_radius": 0.8, "ppf_k": 64, "edgeconv_k": 10, "normal_radius": 0.1,
        "normal_max_nn": 30, "normal_orient": [0.0, 0.0, 0.0], "use_gge": True, "use_phd": True, "use_voting": True,
        "pos_margin": 0.1, "neg_margin": 1.4, "log_scale": 16.0, "pos_radius": 0.0375, "safe_radius": 0.1,
        "overlap_radius": 0.0375, "matchability_radius": 0.05, "num_loss_correspondences": 256,
        "saliency_switch_recall": 0.3, "eval_inlier_threshold": 0.1, "fmr_ratio": 0.05, "optimizer": "sgd",
        "lr": 0.005, "momentum": 0.98, "weight_decay": 1e-06, "lr_gamma": 0.95, "epochs": 40, "max_points": 30000,
        "augment_noise": 0.0025, "augment_rotation": 180.0, "num_samples": 5000, "voting_distance": 2.0,
        "inlier_threshold": 0.025,
    },
    "kitti": {
        "name": "kitti", "num_levels": 4, "first_voxel": 0.3, "conv_radius": 4.25, "kp_extent": 2.0,
        "num_kernel_points": 15, "neighbor_limits": None, "collate": "release", "architecture": None,
        "norm_scope": "pair", "first_feats": 256, "gnn_feats": 256, "final_feats": 32, "num_heads": 4,
        "gge_bottleneck": True, "ppf_radius": 9.6, "ppf_k": 64, "edgeconv_k": 10, "normal_radius": 3.0,
        "normal_max_nn": 64, "normal_orient": [0.0, 0.0, 100.0], "use_gge": True, "use_phd": True,
        "use_voting": True, "pos_margin": 0.1, "neg_margin": 1.4, "log_scale": 16.0, "pos_radius": 0.21,
        "safe_radius": 0.75, "overlap_radius": 0.45, "matchability_radius": 0.3, "num_loss_correspondences": 512,
        "saliency_switch_recall": 0.3, "eval_inlier_threshold": 0.6, "fmr_ratio": 0.05, "optimizer": "sgd",
        "lr": 0.05, "momentum": 0.98, "weight_decay": 1e-06, "lr_gamma": 0.99, "epochs": 150, "max_points": 30000,
        "augment_noise": 0.01, "augment_rotation": 180.0, "num_samples": 5000, "voting_distance": 2.0,
        "inlier_threshold": 0.3,
    },
    "mvp": {
        "name": "mvp", "num_levels": 3, "first_voxel": 0.04, "conv_radius": 2.75, "kp_extent": 2.0,
        "num_kernel_points": 15, "neighbor_limits": None, "collate": "release",
        "architecture": ["simple", "resnetb", "resnetb", "resnetb_strided", "resnetb", "resnetb", "resnetb_strided",
                         "resnetb", "resnetb", "nearest_upsample", "unary", "unary", "nearest_upsample", "unary",
                         "last_unary"],
        "norm_scope": "pair", "first_feats": 512, "gnn_feats": 256, "final_feats": 96, "num_heads": 4,
        "gge_bottleneck": False, "ppf_radius": 0.64, "ppf_k": 64, "edgeconv_k": 10, "normal_radius": 0.2,
        "normal_max_nn": 30, "normal_orient": [0.0, 0.0, 0.0], "use_gge": True, "use_phd": True, "use_voting": True,
        "pos_margin": 0.1, "neg_margin": 1.4, "log_scale": 64.0, "pos_radius": 0.018, "safe_radius": 0.06,
        "overlap_radius": 0.04, "matchability_radius": 0.04, "num_loss_correspondences": 768,
        "saliency_switch_recall": 0.3, "eval_inlier_threshold": 0.04, "fmr_ratio": 0.05, "optimizer": "sgd",
        "lr": 0.01, "momentum": 0.98, "weight_decay": 1e-06, "lr_gamma": 0.95, "epochs": 200, "max_points": 2048,
        "augment_noise": 0.0, "augment_rotation": 0.0, "num_samples": 5000, "voting_distance": 2.0,
        "inlier_threshold": 0.02,
    },
    "small": {
        "name": "small", "num_levels": 4, "first_voxel": 0.025, "conv_radius": 2.5, "kp_extent": 2.0,
        "num_kernel_points": 15, "neighbor_limits": None, "collate": "fast", "architecture": None,
        "norm_scope": "pair", "first_feats": 32, "gnn_feats": 64, "final_feats": 32, "num_heads": 4,
        "gge_bottleneck": False, "ppf_radius": 0.8, "ppf_k": 32, "edgeconv_k": 10, "normal_radius": 0.1,
        "normal_max_nn": 30, "normal_orient": [0.0, 0.0, 0.0], "use_gge": True, "use_phd": True, "use_voting": True,
        "pos_margin": 0.1, "neg_margin": 1.4, "log_scale": 16.0, "pos_radius": 0.0375, "safe_radius": 0.1,
        "overlap_radius": 0.0375, "matchability_radius": 0.05, "num_loss_correspondences": 256,
        "saliency_switch_recall": 0.3, "eval_inlier_threshold": 0.1, "fmr_ratio": 0.05, "optimizer": "adam",
        "lr": 0.005, "momentum": 0.98, "weight_decay": 1e-06, "lr_gamma": 0.95, "epochs": 40, "max_points": 30000,
        "augment_noise": 0.0025, "augment_rotation": 180.0, "num_samples": 5000, "voting_distance": 2.0,
        "inlier_threshold": 0.025,
    },
    "tiny": {
        "name": "tiny", "num_levels": 4, "first_voxel": 0.025, "conv_radius": 2.5, "kp_extent": 2.0,
        "num_kernel_points": 15, "neighbor_limits": None, "collate": "fast", "architecture": None,
        "norm_scope": "pair", "first_feats": 16, "gnn_feats": 32, "final_feats": 16, "num_heads": 4,
        "gge_bottleneck": False, "ppf_radius": 0.8, "ppf_k": 16, "edgeconv_k": 6, "normal_radius": 0.1,
        "normal_max_nn": 30, "normal_orient": [0.0, 0.0, 0.0], "use_gge": True, "use_phd": True, "use_voting": True,
        "pos_margin": 0.1, "neg_margin": 1.4, "log_scale": 16.0, "pos_radius": 0.0375, "safe_radius": 0.1,
        "overlap_radius": 0.0375, "matchability_radius": 0.05, "num_loss_correspondences": 256,
        "saliency_switch_recall": 0.3, "eval_inlier_threshold": 0.1, "fmr_ratio": 0.05, "optimizer": "adam",
        "lr": 0.005, "momentum": 0.98, "weight_decay": 1e-06, "lr_gamma": 0.95, "epochs": 40, "max_points": 30000,
        "augment_noise": 0.0025, "augment_rotation": 180.0, "num_samples": 5000, "voting_distance": 2.0,
        "inlier_threshold": 0.025,
    },
}

SECTION_NAMES = ("inputs", "network", "loss", "training", "inference")


def flatten(nested: dict) -> dict:
    """The nested to_dict() as one flat dict (name + every section's fields)."""
    assert list(nested) == ["name", *SECTION_NAMES]
    flat = {"name": nested["name"]}
    for section in SECTION_NAMES:
        assert not set(flat) & set(nested[section]), f"{section} repeats a field name"
        flat.update(nested[section])
    return flat


@pytest.mark.parametrize("name", list(V2_PRESETS))
def test_presets_keep_every_value_of_the_flat_configuration(name):
    assert set(PRESETS) == set(V2_PRESETS)
    assert flatten(get_config(name).to_dict()) == V2_PRESETS[name]  # same keys, same values


@pytest.mark.parametrize("name", list(V2_PRESETS))
def test_flat_version_2_dicts_still_load(name):
    config = GCNetConfig.from_dict(V2_PRESETS[name])
    assert config == get_config(name)
    assert config.to_dict() == get_config(name).to_dict()


def test_sections_hold_the_fields_their_readers_use():
    config = get_config("kitti")
    assert config.inputs.first_voxel == 0.3 and config.inputs.normal_orient == (0.0, 0.0, 100.0)
    assert config.network.first_feats == 256 and config.network.gge_bottleneck is True
    assert config.loss.pos_radius == 0.21 and config.training.lr == 0.05 and config.training.epochs == 150
    assert config.inference.inlier_threshold == 0.3
    assert config.voting_distance_m == pytest.approx(2.0 * 0.3)
    assert config.inference.inlier_threshold_for(5000) == 0.3
    assert config.inference.inlier_threshold_for(1000) == pytest.approx(0.45)
    assert config.inference.inlier_threshold_for(250) == pytest.approx(0.6)
    assert get_config("mvp").inputs.num_levels == 3 and len(get_config("mvp").blocks) == 15


def test_yaml_round_trip_is_exact_and_nested(tmp_path):
    for name in PRESETS:
        config = get_config(name)
        path = tmp_path / f"{name}.yaml"
        config.save_yaml(path)
        stored = yaml.safe_load(path.read_text())
        assert list(stored) == ["name", *SECTION_NAMES] and flatten(stored) == V2_PRESETS[name]
        assert get_config(path) == config and GCNetConfig.load_yaml(path) == config
    # an unlimited level (None) and YAML's lists come back as they were given
    config = get_config("tiny", neighbor_limits=[20, None, 15, 12], normal_orient=[0, 0, 1])
    config.save_yaml(tmp_path / "limits.yaml")
    loaded = get_config(tmp_path / "limits.yaml")
    assert loaded == config and loaded.inputs.neighbor_limits == [20, None, 15, 12]
    assert loaded.inputs.normal_orient == (0.0, 0.0, 1.0)


def test_yaml_overrides_merge_into_the_preset_section_by_section(tmp_path):
    # A nested section names only some fields: the others keep the preset's values (not the
    # class defaults), and a flat key (the old spelling) still works.
    (tmp_path / "partial.yaml").write_text("preset: kitti\nepochs: 3\ninputs:\n  max_points: 1000\n")
    loaded = get_config(tmp_path / "partial.yaml")
    expected = dict(V2_PRESETS["kitti"], epochs=3, max_points=1000)
    assert flatten(loaded.to_dict()) == expected
    (tmp_path / "flat.yaml").write_text(yaml.safe_dump(V2_PRESETS["mvp"]))
    assert get_config(tmp_path / "flat.yaml") == get_config("mvp")


def test_overrides_accept_section_key_plain_key_and_section_mappings():
    expected = dict(V2_PRESETS["tiny"], first_voxel=0.05, lr=0.1)
    spellings = [
        get_config("tiny", **{"inputs.first_voxel": 0.05, "training.lr": 0.1}),
        get_config("tiny", first_voxel=0.05, lr=0.1),
        get_config("tiny", inputs={"first_voxel": 0.05}, training={"lr": 0.1}),
        get_config("tiny").replace(inputs=InputsConfig(**dict(get_config("tiny").to_dict()["inputs"],
                                                                first_voxel=0.05)), lr=0.1),
    ]
    for config in spellings:
        assert flatten(config.to_dict()) == expected
    assert get_config("tiny", name="mine").name == "mine"


def test_unknown_and_repeated_keys_are_refused_by_name():
    with pytest.raises(ValueError, match="unknown GCNet config keys: bogus$"):
        GCNetConfig.from_dict({"bogus": 1})
    # a real field under the wrong section is unknown too
    with pytest.raises(ValueError, match=r"unknown GCNet config keys: inputs\.lr, network\.bogus, zzz"):
        GCNetConfig.from_dict({"zzz": 1, "inputs": {"lr": 1}, "network.bogus": 2})
    twice = r"inputs\.first_voxel is given twice \(as first_voxel and as inputs\.first_voxel\)"
    with pytest.raises(ValueError, match=twice):
        get_config("tiny", first_voxel=0.1, **{"inputs.first_voxel": 0.2})
    with pytest.raises(ValueError, match="given twice"):
        GCNetConfig.from_dict({"epochs": 2, "training": {"epochs": 3}})
    with pytest.raises(TypeError, match="section loss must be a mapping"):
        get_config("tiny", loss=0.5)
    with pytest.raises(ValueError, match="unknown GCNet config"):
        get_config("nope")


def test_a_plain_key_two_sections_share_must_be_qualified(monkeypatch):
    # No field name is shared today; the rule is checked with a pretend second owner.
    monkeypatch.setitem(config_module._SECTIONS_OF_KEY, "lr", ["training", "loss"])
    with pytest.raises(ValueError, match=r"'lr' is ambiguous: use one of training\.lr, loss\.lr"):
        get_config("tiny", lr=0.1)
    assert get_config("tiny", **{"training.lr": 0.1}).training.lr == 0.1


def test_validation_errors_name_the_section_and_key():
    for key, value, message in (("first_voxel", 0.0, r"inputs\.first_voxel must be > 0"),
                                ("epochs", 0, r"training\.epochs must be >= 1"),
                                ("gnn_feats", 30, r"network\.gnn_feats \(30\) must be divisible by network\.num_heads"),
                                ("neighbor_limits", [1, 2], r"inputs\.neighbor_limits needs 4 entries"),
                                ("collate", "kpconv", r"inputs\.collate must be 'release' or 'fast'"),
                                ("safe_radius", 0.01, r"loss\.safe_radius must be larger than loss\.pos_radius")):
        with pytest.raises(ValueError, match=message):
            get_config("tiny", **{key: value})


def test_replace_copies_every_section():
    config = get_config("3dmatch")
    copy = config.replace()
    assert copy == config
    for section in SECTION_NAMES:
        assert getattr(copy, section) is not getattr(config, section)
    copy.inputs.neighbor_limits.append(1)
    assert config.inputs.neighbor_limits == [38, 36, 35, 38]
    assert get_config(config) is not config and get_config(config) == config


@pytest.mark.parametrize("spelling", [{"ransac_threshold": 0.07}, {"inference.ransac_threshold": 0.07},
                                      {"inference": {"ransac_threshold": 0.07}}])
def test_the_old_name_of_the_inlier_threshold_still_loads(spelling):
    """Checkpoints and YAML files written before the rename keep their threshold."""
    with pytest.warns(DeprecationWarning, match="'ransac_threshold' is now 'inlier_threshold'"):
        config = GCNetConfig.from_dict(spelling)
    assert config.inference.inlier_threshold == 0.07
    assert config.inference.inlier_threshold_for(1000) == pytest.approx(0.105)
