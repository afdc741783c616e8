"""GCNet configurations: the hyper-parameters of SPEC sections 2-3 as dataclasses.

``GCNetConfig`` holds everything that shapes the network, its inputs, its loss, its training
and its inference, so one object (saved in every checkpoint) reproduces a run. The presets
``"3dmatch"``, ``"kitti"`` and ``"mvp"`` follow the paper and the authors' released defaults;
``tiny`` / ``small`` presets shrink the widths for CPU experiments and tests.

Units: every length is in the data's unit (metres for 3DMatch and KITTI, the normalised object
frame for MVP-RG).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

__all__ = ["GCNetConfig", "get_config", "PRESETS"]


@dataclass
class GCNetConfig:
    """All hyper-parameters of one GCNet model (network, inputs, loss, training, inference)."""

    name: str = "3dmatch"

    # --- inputs: the KPConv pyramid (SPEC 2) ---
    num_levels: int = 4  # resolutions; L = num_levels - 1 strided levels
    first_voxel: float = 0.025  # first_subsampling_dl
    conv_radius: float = 2.5  # conv radius of level l = first_voxel * conv_radius * 2^l
    kp_extent: float = 2.0  # kernel point influence extent, in layer voxels
    num_kernel_points: int = 15
    # Per-level neighbour limits; None until calibrated on the data (80th percentile).
    neighbor_limits: list[int] | None = field(default_factory=lambda: [38, 36, 35, 38])
    # How prepare_pair builds the batch. "release": as the authors' collate does, which the
    # network's order-dependent ball query needs to give the release's descriptors: level 0 in
    # the cloud's own order, the coarser levels in the order of KPConv's grid subsampling, the
    # neighbour lists of KPConv's search (ties in its order), Open3D's level-0 normals.
    # "fast": rows sorted by voxel, neighbour ties broken by index, our own PCA normals; the
    # same points and nearly the same lists, in about half the time.
    collate: str = "release"

    # Block list of the KP-FCNN (the release's ``architecture``): None derives the standard one
    # from num_levels ("simple", "resnetb", then per strided level "resnetb_strided", "resnetb",
    # "resnetb", then per level down "nearest_upsample", "unary", the last one "last_unary").
    architecture: list[str] | None = None

    # Instance-norm scope of the KPConv encoder and the decoder: "pair" normalises over the
    # stacked source + target rows together, as the authors' release does (so a cloud's
    # features depend on its partner); "cloud" normalises each cloud on its own (a batch of
    # pairs then behaves like the pairs one by one). The geometry-guided encoding and the
    # attention normalise per cloud in both cases, as the release does.
    norm_scope: str = "pair"

    # --- network widths ---
    first_feats: int = 128  # width after the first residual block (the first KPConv has half)
    gnn_feats: int = 256  # D: superpoint feature width for GGE / attention
    final_feats: int = 32  # C: descriptor width of every PHD branch
    num_heads: int = 4

    # --- GGE (geometry-guided encoding) ---
    # The release's "bottleneck" switch: True halves the PPF branch ([D/2, D, D/2] instead of
    # [D, 2D, D]) and the fused layer's input (KITTI).
    gge_bottleneck: bool = False
    ppf_radius: float = 0.8
    ppf_k: int = 64
    edgeconv_k: int = 10
    normal_radius: float = 0.1
    normal_max_nn: int = 30
    normal_orient: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the sensor position

    # --- ablation switches (paper Table 3) ---
    use_gge: bool = True  # False: plain DGCNN-style self-attention-free GNN on the encoder features
    use_phd: bool = True  # False: only the h branch is decoded (m and l are copies of h)
    use_voting: bool = True  # False: inference matches with the h level only

    # --- loss (SPEC 3) ---
    pos_margin: float = 0.1
    neg_margin: float = 1.4
    log_scale: float = 16.0
    pos_radius: float = 0.0375
    safe_radius: float = 0.1
    overlap_radius: float = 0.0375
    matchability_radius: float = 0.05
    num_loss_correspondences: int = 256
    saliency_switch_recall: float = 0.3  # saliency loss on once h-branch FMR exceeds this
    # Validation: a feature match is an inlier within this distance (SPEC 5: 0.10 m on 3DMatch),
    # a pair is "matched" (feature-match recall) when more than fmr_ratio of its matches are.
    eval_inlier_threshold: float = 0.1
    fmr_ratio: float = 0.05

    # --- training (SPEC 3) ---
    optimizer: str = "sgd"  # "sgd" (the paper's) or "adam" (converges in far fewer steps: CPU runs)
    lr: float = 0.005
    momentum: float = 0.98
    weight_decay: float = 1e-6
    lr_gamma: float = 0.95  # ExponentialLR, per epoch
    epochs: int = 40
    max_points: int = 30000  # per fragment, after subsampling
    augment_noise: float = 0.0025
    augment_rotation: float = 180.0  # degrees; 180 = the whole of SO(3)

    # --- inference ---
    num_samples: int = 5000
    voting_distance: float = 2.0  # in first voxels
    ransac_threshold: float = 0.025

    @property
    def blocks(self) -> list[str]:
        """The effective KP-FCNN block list (``architecture`` or the standard one)."""
        if self.architecture is not None:
            return list(self.architecture)
        strided = self.num_levels - 1
        encoder = ["simple", "resnetb"] + ["resnetb_strided", "resnetb", "resnetb"] * strided
        decoder = ["nearest_upsample", "unary"] * strided
        return encoder + decoder[:-1] + ["last_unary"]

    @property
    def voting_distance_m(self) -> float:
        return self.voting_distance * self.first_voxel

    def ransac_threshold_for(self, num_samples: int) -> float:
        """RANSAC inlier threshold for a number of sampled points: the release's 3DMatch rule
        (0.025 at 5,000, 0.0375 at 500-2,500, 0.05 below), scaled by this config's threshold."""
        factor = 1.0 if num_samples >= 5000 else 1.5 if num_samples >= 500 else 2.0
        return self.ransac_threshold * factor

    # --- (de)serialisation ---
    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["normal_orient"] = list(self.normal_orient)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "GCNetConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown GCNet config keys: {', '.join(unknown)}")
        values = dict(values)
        if "normal_orient" in values:
            values["normal_orient"] = tuple(float(v) for v in values["normal_orient"])
        if values.get("architecture") is not None:
            values["architecture"] = [str(v) for v in values["architecture"]]
        if values.get("neighbor_limits") is not None:
            values["neighbor_limits"] = [int(v) for v in values["neighbor_limits"]]
        config = cls(**values)
        config.validate()
        return config

    def save_yaml(self, path) -> None:
        import yaml

        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def load_yaml(cls, path) -> "GCNetConfig":
        import yaml

        values = yaml.safe_load(Path(path).read_text())
        if not isinstance(values, dict):
            raise ValueError(f"{path}: a GCNet config must be a YAML mapping")
        base = get_config(values.pop("preset")) if "preset" in values else cls()
        return cls.from_dict({**base.to_dict(), **values})

    def replace(self, **changes) -> "GCNetConfig":
        config = dataclasses.replace(self, **changes)
        config.validate()
        return config

    def validate(self) -> None:
        if self.num_levels < 2:
            raise ValueError(f"num_levels must be >= 2, got {self.num_levels}")
        for name in ("first_voxel", "conv_radius", "kp_extent", "ppf_radius", "normal_radius", "pos_radius",
                     "safe_radius", "overlap_radius", "matchability_radius", "lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("num_kernel_points", "first_feats", "gnn_feats", "final_feats", "num_heads", "ppf_k",
                     "edgeconv_k", "normal_max_nn", "num_loss_correspondences", "epochs", "max_points",
                     "num_samples"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.gnn_feats % self.num_heads:
            raise ValueError(f"gnn_feats ({self.gnn_feats}) must be divisible by num_heads ({self.num_heads})")
        if self.first_feats % 8:
            raise ValueError(f"first_feats must be a multiple of 8, got {self.first_feats}")
        if self.neighbor_limits is not None and len(self.neighbor_limits) != self.num_levels:
            raise ValueError(f"neighbor_limits needs {self.num_levels} entries, got {len(self.neighbor_limits)}")
        if self.optimizer not in ("sgd", "adam"):
            raise ValueError(f"optimizer must be 'sgd' or 'adam', got {self.optimizer!r}")
        if self.safe_radius <= self.pos_radius:
            raise ValueError("safe_radius must be larger than pos_radius")
        if self.norm_scope not in ("pair", "cloud"):
            raise ValueError(f"norm_scope must be 'pair' or 'cloud', got {self.norm_scope!r}")
        if self.collate not in ("release", "fast"):
            raise ValueError(f"collate must be 'release' or 'fast', got {self.collate!r}")
        _validate_blocks(self.blocks, self.num_levels)


_BLOCK_NAMES = ("simple", "resnetb", "resnetb_strided", "nearest_upsample", "unary", "last_unary")


def _validate_blocks(blocks: list[str], num_levels: int) -> None:
    """The block list must describe an encoder of num_levels - 1 strided levels and a decoder
    that comes back to level 0 with unaries after every upsampling, ending in last_unary."""
    unknown = sorted(set(blocks) - set(_BLOCK_NAMES))
    if unknown:
        raise ValueError(f"architecture has unknown blocks {unknown}: use {', '.join(_BLOCK_NAMES)}")
    first_up = blocks.index("nearest_upsample") if "nearest_upsample" in blocks else len(blocks)
    encoder, decoder = blocks[:first_up], blocks[first_up:]
    if not encoder or encoder[0] != "simple" or "simple" in encoder[1:]:
        raise ValueError("architecture must start with exactly one 'simple' block")
    if any(b not in ("resnetb", "resnetb_strided") for b in encoder[1:]):
        raise ValueError("the encoder part of architecture takes only 'resnetb' and 'resnetb_strided' after 'simple'")
    strided, ups = encoder.count("resnetb_strided"), decoder.count("nearest_upsample")
    if strided != num_levels - 1 or ups != num_levels - 1:
        raise ValueError(f"architecture has {strided} strided and {ups} upsampling blocks; num_levels={num_levels} "
                         f"needs {num_levels - 1} of each")
    if encoder[-1] == "resnetb_strided":
        raise ValueError("the coarsest level needs at least one 'resnetb' after its strided block")
    if not decoder or decoder[-1] != "last_unary" or decoder.count("last_unary") != 1:
        raise ValueError("architecture must end with one 'last_unary' block")
    if any(b not in ("nearest_upsample", "unary", "last_unary") for b in decoder):
        raise ValueError("the decoder part of architecture takes only 'nearest_upsample', 'unary' and 'last_unary'")
    if any(a == b == "nearest_upsample" for a, b in zip(decoder, decoder[1:])):
        raise ValueError("every 'nearest_upsample' must be followed by at least one unary block")


def _threedmatch() -> GCNetConfig:
    return GCNetConfig()


def _kitti() -> GCNetConfig:
    return GCNetConfig(
        name="kitti", first_voxel=0.3, conv_radius=4.25, first_feats=256, ppf_radius=9.6, gge_bottleneck=True,
        normal_radius=3.0, normal_max_nn=64, normal_orient=(0.0, 0.0, 100.0),
        pos_radius=0.21, safe_radius=0.75, overlap_radius=0.45, matchability_radius=0.3,
        num_loss_correspondences=512, lr=0.05, lr_gamma=0.99, epochs=150, augment_noise=0.01,
        augment_rotation=180.0, ransac_threshold=0.3, neighbor_limits=None, eval_inlier_threshold=0.6,
    )


def _mvp() -> GCNetConfig:
    return GCNetConfig(
        name="mvp", num_levels=3, first_voxel=0.04, conv_radius=2.75, first_feats=512, final_feats=96,
        architecture=["simple", "resnetb", "resnetb", "resnetb_strided", "resnetb", "resnetb", "resnetb_strided",
                      "resnetb", "resnetb", "nearest_upsample", "unary", "unary", "nearest_upsample", "unary",
                      "last_unary"],
        ppf_radius=0.64, normal_radius=0.2, pos_radius=0.018, safe_radius=0.06, overlap_radius=0.04,
        matchability_radius=0.04, log_scale=64.0, num_loss_correspondences=768, lr=0.01, epochs=200,
        augment_noise=0.0, augment_rotation=0.0, ransac_threshold=0.02, max_points=2048, neighbor_limits=None,
        eval_inlier_threshold=0.04,
    )


def _small() -> GCNetConfig:
    """3DMatch geometry at a quarter of the widths, Adam: trainable on a CPU in minutes."""
    return GCNetConfig(name="small", first_feats=32, gnn_feats=64, final_feats=32, ppf_k=32, neighbor_limits=None,
                       optimizer="adam", lr=0.005, collate="fast")


def _tiny() -> GCNetConfig:
    """The smallest sensible network: for tests and overfitting checks."""
    return GCNetConfig(name="tiny", first_feats=16, gnn_feats=32, final_feats=16, num_heads=4, ppf_k=16,
                       edgeconv_k=6, neighbor_limits=None, optimizer="adam", lr=0.005, collate="fast")


PRESETS = {"3dmatch": _threedmatch, "kitti": _kitti, "mvp": _mvp, "small": _small, "tiny": _tiny}


def get_config(name_or_config="3dmatch", **overrides) -> GCNetConfig:
    """A preset by name (``"3dmatch"``, ``"kitti"``, ``"mvp"``, ``"small"``, ``"tiny"``), a YAML
    path, a dict or a GCNetConfig, with keyword overrides applied last."""
    if isinstance(name_or_config, GCNetConfig):
        config = name_or_config
    elif isinstance(name_or_config, dict):
        config = GCNetConfig.from_dict(name_or_config)
    elif isinstance(name_or_config, (str, Path)) and str(name_or_config) in PRESETS:
        config = PRESETS[str(name_or_config)]()
    elif isinstance(name_or_config, (str, Path)) and str(name_or_config).endswith((".yaml", ".yml")):
        config = GCNetConfig.load_yaml(name_or_config)
    else:
        raise ValueError(f"unknown GCNet config {name_or_config!r}: use one of {', '.join(PRESETS)}, "
                         "a .yaml path, a dict or a GCNetConfig")
    return config.replace(**overrides) if overrides else config.replace()
