"""GCNet configurations: the hyper-parameters of the GCNet model and its training loss
(docs/model_interfaces.md), in one section per reader.

``GCNetConfig`` holds everything that shapes the network, its inputs, its loss, its training
and its inference, so one object (saved in every checkpoint) reproduces a run. Its fields are
grouped by the code that reads them:

* ``inputs`` (:class:`InputsConfig`): the KPConv pyramid, augmentation and normals of one pair,
  read by :mod:`gcnet.model.inputs` (the encoder sizes its layers from the pyramid's levels,
  voxel and radius too);
* ``network`` (:class:`NetworkConfig`): widths, heads, the block list, normalisation, the
  geometry-guided encoding and the ablation switches, read by the modules of the network;
* ``loss`` (:class:`LossConfig`): :class:`~gcnet.model.loss.GCNetLoss` (``pos_radius`` also
  decides the batch's ground-truth correspondences);
* ``training`` (:class:`TrainingConfig`): :mod:`gcnet.train` alone: optimiser, schedule, the
  saliency switch and the validation metrics;
* ``inference`` (:class:`InferenceConfig`): the learned registration method (sampling, voting,
  RANSAC).

``name`` stays at the top. The presets ``"3dmatch"``, ``"kitti"`` and ``"mvp"`` follow the paper
and the authors' released defaults; ``tiny`` / ``small`` shrink the widths for CPU experiments
and tests.

Keys: a field is named ``"section.key"`` (``"inputs.first_voxel"``) or, since every field name
is unique across the sections, by its plain ``"key"`` (``"first_voxel"``), in
:func:`get_config` overrides, :meth:`GCNetConfig.replace`, YAML files and ``gcnet train --set``.
:meth:`GCNetConfig.to_dict` gives the nested form (one mapping per section), which checkpoints
(version 3) and YAML files store; :meth:`GCNetConfig.from_dict` also reads the flat dict of one
level that version-2 checkpoints hold.

Units: every length is in the data's unit (metres for 3DMatch and KITTI, the normalised object
frame for MVP-RG) unless its comment says "in voxels".
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

__all__ = [
    "GCNetConfig",
    "InputsConfig",
    "NetworkConfig",
    "LossConfig",
    "TrainingConfig",
    "InferenceConfig",
    "get_config",
    "as_config",
    "PRESETS",
]


@dataclass
class InputsConfig:
    """The batch of one pair (the model's inputs, docs/model_interfaces.md): voxelisation, the KPConv
    pyramid, augmentation, normals.

    Read by :func:`~gcnet.model.inputs.prepare_pair` and
    :func:`~gcnet.model.inputs.calibrate_neighbor_limits`; the encoder reads ``num_levels``,
    ``first_voxel`` and ``conv_radius`` to match the pyramid it is given.
    """

    num_levels: int = 4  # resolutions; L = num_levels - 1 strided levels
    first_voxel: float = 0.025  # level-0 voxel (the release's first_subsampling_dl); level l: * 2^l
    conv_radius: float = 2.5  # in voxels: the conv radius of level l is first_voxel * 2^l * conv_radius
    # Per-level neighbour limits (counts; a None entry: that level unlimited); None until
    # calibrated on the data (80th percentile).
    neighbor_limits: list[int | None] | None = field(default_factory=lambda: [38, 36, 35, 38])
    # How prepare_pair builds the batch. "release": as the authors' collate does, which the
    # network's order-dependent ball query needs to give the release's descriptors: level 0 in
    # the cloud's own order, the coarser levels in the order of KPConv's grid subsampling, the
    # neighbour lists of KPConv's search (ties in its order), Open3D's level-0 normals.
    # "fast": rows sorted by voxel, neighbour ties broken by index, our own PCA normals; the
    # same points and nearly the same lists, in about half the time.
    collate: str = "release"
    max_points: int = 30000  # level-0 points per cloud (after voxelisation), a random subset beyond
    augment_noise: float = 0.0025  # training: uniform noise of +- this on the level-0 points
    augment_rotation: float = 180.0  # training: degrees of one cloud's random rotation; 180 = all of SO(3)
    normal_radius: float = 0.1  # level-0 normals: neighbourhood radius
    normal_max_nn: int = 30  # level-0 normals: at most this many neighbours
    normal_orient: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the sensor position, in each cloud's frame

    def __post_init__(self):
        # YAML and JSON give lists; the comparisons and the round trip need one spelling.
        self.normal_orient = tuple(float(v) for v in self.normal_orient)
        if self.neighbor_limits is not None:
            self.neighbor_limits = [None if v is None else int(v) for v in self.neighbor_limits]


@dataclass
class NetworkConfig:
    """The network's shape: read by the encoder, GGE, attention, decoder and heads
    (:mod:`gcnet.model.gcnet`), and by :mod:`gcnet.model.reference_weights`."""

    # Block list of the KP-FCNN (the release's ``architecture``): None derives the standard one
    # from inputs.num_levels ("simple", "resnetb", then per strided level "resnetb_strided",
    # "resnetb", "resnetb", then per level down "nearest_upsample", "unary", the last one
    # "last_unary"); see GCNetConfig.blocks.
    architecture: list[str] | None = None
    # Instance-norm scope of the KPConv encoder and the decoder: "pair" normalises over the
    # stacked source + target rows together, as the authors' release does (so a cloud's
    # features depend on its partner); "cloud" normalises each cloud on its own (a batch of
    # pairs then behaves like the pairs one by one). The geometry-guided encoding and the
    # attention normalise per cloud in both cases, as the release does.
    norm_scope: str = "pair"

    # --- widths (channels) ---
    first_feats: int = 128  # width after the first residual block (the first KPConv has half)
    gnn_feats: int = 256  # D: superpoint feature width for GGE / attention
    final_feats: int = 32  # C: descriptor width of every PHD branch
    num_heads: int = 4

    # --- KPConv ---
    num_kernel_points: int = 15
    kp_extent: float = 2.0  # in voxels: kernel point influence extent of level l is first_voxel * 2^l * kp_extent

    # --- GGE (geometry-guided encoding) ---
    # The release's "bottleneck" switch: True halves the PPF branch ([D/2, D, D/2] instead of
    # [D, 2D, D]) and the fused layer's input (KITTI).
    gge_bottleneck: bool = False
    ppf_radius: float = 0.8  # the superpoints' point pair features: ball radius
    ppf_k: int = 64  # the superpoints' point pair features: at most this many neighbours
    edgeconv_k: int = 10  # k of the DGCNN graph branch

    # --- ablation switches (paper Table 3) ---
    use_gge: bool = True  # False: plain DGCNN-style self-attention-free GNN on the encoder features
    use_phd: bool = True  # False: only the h branch is decoded (m and l are copies of h)

    def __post_init__(self):
        if self.architecture is not None:
            self.architecture = [str(v) for v in self.architecture]


@dataclass
class LossConfig:
    """The training loss (the paper's circle, overlap and saliency losses): read by
    :class:`~gcnet.model.loss.GCNetLoss`; ``pos_radius`` also decides the batch's ground-truth
    correspondences (:func:`~gcnet.model.inputs.prepare_pair`)."""

    pos_margin: float = 0.1  # circle loss margins, on descriptor distances (unitless)
    neg_margin: float = 1.4
    log_scale: float = 16.0
    pos_radius: float = 0.0375  # a pair of points closer than this (after T) is a positive
    safe_radius: float = 0.1  # ... and farther than this a negative
    overlap_radius: float = 0.0375  # overlap labels: a point with a partner within this
    matchability_radius: float = 0.05  # saliency labels: the matched partner within this
    num_loss_correspondences: int = 256  # correspondences drawn per pair for the circle loss


@dataclass
class TrainingConfig:
    """Optimiser, schedule, the saliency switch and the validation metrics (the benchmarks' IR / FMR): read by
    :mod:`gcnet.train` alone."""

    optimizer: str = "sgd"  # "sgd" (the paper's) or "adam" (converges in far fewer steps: CPU runs)
    lr: float = 0.005
    momentum: float = 0.98  # SGD only
    weight_decay: float = 1e-6
    lr_gamma: float = 0.95  # ExponentialLR, per epoch
    epochs: int = 40
    saliency_switch_recall: float = 0.3  # saliency loss on once the h branch's validation FMR exceeds this
    # Validation: a feature match is an inlier within this distance (the 3DMatch protocol: 0.10 m),
    # a pair is "matched" (feature-match recall) when more than fmr_ratio of its matches are.
    eval_inlier_threshold: float = 0.1
    fmr_ratio: float = 0.05


@dataclass
class InferenceConfig:
    """Registration with a trained network: read by the learned method (:mod:`gcnet.methods.gcnet`)."""

    num_samples: int = 5000  # points sampled per cloud (overlap x saliency)
    voting_distance: float = 2.0  # in first voxels (GCNetConfig.voting_distance_m in data units)
    # RANSAC's (and the verification's) inlier distance at 5,000 samples, in data units (see
    # inlier_threshold_for); spelt ransac_threshold before (still read, with a DeprecationWarning)
    inlier_threshold: float = 0.025
    use_voting: bool = True  # False: match with the h level only (the paper's ablation)

    def inlier_threshold_for(self, num_samples: int) -> float:
        """The inlier threshold for a number of sampled points: the release's 3DMatch rule
        (0.025 at 5,000, 0.0375 at 500-2,500, 0.05 below), scaled by this config's threshold."""
        factor = 1.0 if num_samples >= 5000 else 1.5 if num_samples >= 500 else 2.0
        return self.inlier_threshold * factor


# Section name -> its dataclass, in the order to_dict writes them.
SECTIONS: dict[str, type] = {
    "inputs": InputsConfig,
    "network": NetworkConfig,
    "loss": LossConfig,
    "training": TrainingConfig,
    "inference": InferenceConfig,
}


def _sections_of_keys() -> dict[str, list[str]]:
    """Plain field name -> the sections that have a field of that name."""
    out: dict[str, list[str]] = {}
    for section, cls in SECTIONS.items():
        for f in fields(cls):
            out.setdefault(f.name, []).append(section)
    return out


_SECTIONS_OF_KEY = _sections_of_keys()

# Old field name -> today's: checkpoints and YAML files written before a rename still load.
RENAMED_KEYS = {"ransac_threshold": "inlier_threshold"}


def _current_name(name: str) -> str:
    """``name``, or the name it was renamed to (with a DeprecationWarning)."""
    if name not in RENAMED_KEYS:
        return name
    import warnings

    warnings.warn(f"GCNet config key {name!r} is now {RENAMED_KEYS[name]!r}", DeprecationWarning, stacklevel=4)
    return RENAMED_KEYS[name]


def _qualified(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` in any accepted spelling as ``{"section.key": value}`` (and ``"name"``).

    Accepted keys: ``"name"``; a section name with a mapping of its fields (or a section
    object: all of its fields); ``"section.key"``; a plain ``"key"`` that exactly one section
    has. Unknown keys raise ValueError naming all of them; a field given twice (e.g. flat and
    nested) raises ValueError naming both spellings.
    """
    out: dict[str, Any] = {}
    spelled: dict[str, str] = {}
    unknown: list[str] = []

    def put(key: str, value: Any, as_written: str) -> None:
        if key in out:
            raise ValueError(f"GCNet config key {key} is given twice (as {spelled[key]} and as {as_written})")
        out[key], spelled[key] = value, as_written

    for key, value in values.items():
        key = str(key)
        section, dot, sub = key.partition(".")
        key = f"{section}.{_current_name(sub)}" if dot else _current_name(key)
        sub = key.partition(".")[2]
        if key == "name":
            put(key, value, key)
        elif key in SECTIONS:
            cls = SECTIONS[key]
            if isinstance(value, cls):
                value = {f.name: getattr(value, f.name) for f in fields(cls)}
            if not isinstance(value, Mapping):
                raise TypeError(f"GCNet config section {key} must be a mapping of its fields or a {cls.__name__}, "
                                f"got {type(value).__name__}")
            known = {f.name for f in fields(cls)}
            for name, v in value.items():
                name = _current_name(str(name))
                if name in known:
                    put(f"{key}.{name}", v, f"{key}: {name}")
                else:
                    unknown.append(f"{key}.{name}")
        elif dot:
            if section in SECTIONS and sub in {f.name for f in fields(SECTIONS[section])}:
                put(key, value, key)
            else:
                unknown.append(key)
        elif key in _SECTIONS_OF_KEY:
            owners = _SECTIONS_OF_KEY[key]
            if len(owners) > 1:
                raise ValueError(f"GCNet config key {key!r} is ambiguous: use one of "
                                 f"{', '.join(f'{s}.{key}' for s in owners)}")
            put(f"{owners[0]}.{key}", value, key)
        else:
            unknown.append(key)
    if unknown:
        raise ValueError(f"unknown GCNet config keys: {', '.join(sorted(unknown))}")
    return out


@dataclass
class GCNetConfig:
    """All hyper-parameters of one GCNet model, one section per reader (see the module's doc)."""

    name: str = "3dmatch"
    inputs: InputsConfig = field(default_factory=InputsConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    inference: InferenceConfig = field(default_factory=InferenceConfig)

    @property
    def blocks(self) -> list[str]:
        """The effective KP-FCNN block list (``network.architecture`` or the standard one for
        ``inputs.num_levels``)."""
        if self.network.architecture is not None:
            return list(self.network.architecture)
        strided = self.inputs.num_levels - 1
        encoder = ["simple", "resnetb"] + ["resnetb_strided", "resnetb", "resnetb"] * strided
        decoder = ["nearest_upsample", "unary"] * strided
        return encoder + decoder[:-1] + ["last_unary"]

    @property
    def voting_distance_m(self) -> float:
        """``inference.voting_distance`` in data units (it counts first voxels)."""
        return self.inference.voting_distance * self.inputs.first_voxel

    # --- (de)serialisation ---
    def to_dict(self) -> dict[str, Any]:
        """``{"name": ..., "inputs": {...}, "network": {...}, "loss": {...}, "training": {...},
        "inference": {...}}`` of builtin values (what checkpoints and YAML files store)."""
        out: dict[str, Any] = {"name": self.name}
        for section in SECTIONS:
            out[section] = dataclasses.asdict(getattr(self, section))
        out["inputs"]["normal_orient"] = list(self.inputs.normal_orient)
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "GCNetConfig":
        """A config from a nested dict (``to_dict``), a flat one (version-2 checkpoints:
        ``{"name": ..., "first_voxel": ..., ...}``) or any mix of the spellings
        :meth:`replace` takes; missing fields take the class defaults (the 3DMatch values)."""
        if not isinstance(values, Mapping):
            raise TypeError(f"values must be a mapping of GCNet config keys, got {type(values).__name__}")
        return cls().replace(**values)

    def save_yaml(self, path) -> None:
        import yaml

        from .._atomic import write_text

        write_text(path, yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def load_yaml(cls, path) -> "GCNetConfig":
        """A YAML mapping in any spelling of :meth:`replace`; a top-level ``preset: NAME`` starts
        from that preset instead of the class defaults."""
        import yaml

        values = yaml.safe_load(Path(path).read_text())
        if not isinstance(values, dict):
            raise ValueError(f"{path}: a GCNet config must be a YAML mapping")
        base = get_config(values.pop("preset")) if "preset" in values else cls()
        return base.replace(**values)

    def replace(self, **changes) -> "GCNetConfig":
        """A validated copy with ``changes`` applied: keys ``"name"``, ``"section.key"``, a
        plain ``"key"`` (unique across the sections), or a section name with a mapping of some
        of its fields (the others keep this config's values). Every section is copied, so the
        copy shares no section object with ``self``."""
        updates = _qualified(changes)
        per_section: dict[str, dict[str, Any]] = {section: {} for section in SECTIONS}
        for key, value in updates.items():
            if key != "name":
                section, _, sub = key.partition(".")
                per_section[section][sub] = value
        config = GCNetConfig(
            name=str(updates.get("name", self.name)),
            **{section: dataclasses.replace(getattr(self, section), **per_section[section]) for section in SECTIONS},
        )
        config.validate()
        return config

    def validate(self) -> None:
        """Raise ValueError naming the first field (as ``section.key``) out of its range."""
        inputs, network, loss = self.inputs, self.network, self.loss
        if inputs.num_levels < 2:
            raise ValueError(f"inputs.num_levels must be >= 2, got {inputs.num_levels}")
        for key in _POSITIVE:
            if not self._value(key) > 0:
                raise ValueError(f"{key} must be > 0, got {self._value(key)}")
        for key in _AT_LEAST_ONE:
            if int(self._value(key)) < 1:
                raise ValueError(f"{key} must be >= 1, got {self._value(key)}")
        if network.gnn_feats % network.num_heads:
            raise ValueError(f"network.gnn_feats ({network.gnn_feats}) must be divisible by network.num_heads "
                             f"({network.num_heads})")
        if network.first_feats % 8:
            raise ValueError(f"network.first_feats must be a multiple of 8, got {network.first_feats}")
        if inputs.neighbor_limits is not None and len(inputs.neighbor_limits) != inputs.num_levels:
            raise ValueError(f"inputs.neighbor_limits needs {inputs.num_levels} entries (inputs.num_levels), "
                             f"got {len(inputs.neighbor_limits)}")
        if loss.safe_radius <= loss.pos_radius:
            raise ValueError("loss.safe_radius must be larger than loss.pos_radius")
        for key, choices in _CHOICES.items():
            if self._value(key) not in choices:
                raise ValueError(f"{key} must be {' or '.join(map(repr, choices))}, got {self._value(key)!r}")
        _validate_blocks(self.blocks, inputs.num_levels)

    def _value(self, key: str) -> Any:
        section, _, sub = key.partition(".")
        return getattr(getattr(self, section), sub)


_POSITIVE = ("inputs.first_voxel", "inputs.conv_radius", "network.kp_extent", "network.ppf_radius",
             "inputs.normal_radius", "loss.pos_radius", "loss.safe_radius", "loss.overlap_radius",
             "loss.matchability_radius", "training.lr")
_AT_LEAST_ONE = ("network.num_kernel_points", "network.first_feats", "network.gnn_feats", "network.final_feats",
                 "network.num_heads", "network.ppf_k", "network.edgeconv_k", "inputs.normal_max_nn",
                 "loss.num_loss_correspondences", "training.epochs", "inputs.max_points", "inference.num_samples")
_CHOICES = {"training.optimizer": ("sgd", "adam"), "network.norm_scope": ("pair", "cloud"),
            "inputs.collate": ("release", "fast")}


_BLOCK_NAMES = ("simple", "resnetb", "resnetb_strided", "nearest_upsample", "unary", "last_unary")


def _validate_blocks(blocks: list[str], num_levels: int) -> None:
    """The block list must describe an encoder of num_levels - 1 strided levels and a decoder
    that comes back to level 0 with unaries after every upsampling, ending in last_unary."""
    unknown = sorted(set(blocks) - set(_BLOCK_NAMES))
    if unknown:
        raise ValueError(f"network.architecture has unknown blocks {unknown}: use {', '.join(_BLOCK_NAMES)}")
    first_up = blocks.index("nearest_upsample") if "nearest_upsample" in blocks else len(blocks)
    encoder, decoder = blocks[:first_up], blocks[first_up:]
    if not encoder or encoder[0] != "simple" or "simple" in encoder[1:]:
        raise ValueError("network.architecture must start with exactly one 'simple' block")
    if any(b not in ("resnetb", "resnetb_strided") for b in encoder[1:]):
        raise ValueError("the encoder part of network.architecture takes only 'resnetb' and 'resnetb_strided' "
                         "after 'simple'")
    strided, ups = encoder.count("resnetb_strided"), decoder.count("nearest_upsample")
    if strided != num_levels - 1 or ups != num_levels - 1:
        raise ValueError(f"network.architecture has {strided} strided and {ups} upsampling blocks; "
                         f"inputs.num_levels={num_levels} needs {num_levels - 1} of each")
    if encoder[-1] == "resnetb_strided":
        raise ValueError("the coarsest level needs at least one 'resnetb' after its strided block")
    if not decoder or decoder[-1] != "last_unary" or decoder.count("last_unary") != 1:
        raise ValueError("network.architecture must end with one 'last_unary' block")
    if any(b not in ("nearest_upsample", "unary", "last_unary") for b in decoder):
        raise ValueError("the decoder part of network.architecture takes only 'nearest_upsample', 'unary' and "
                         "'last_unary'")
    if any(a == b == "nearest_upsample" for a, b in zip(decoder, decoder[1:])):
        raise ValueError("every 'nearest_upsample' must be followed by at least one unary block")


def _threedmatch() -> GCNetConfig:
    return GCNetConfig()


def _kitti() -> GCNetConfig:
    return GCNetConfig(
        name="kitti",
        inputs=InputsConfig(first_voxel=0.3, conv_radius=4.25, neighbor_limits=None, augment_noise=0.01,
                            augment_rotation=180.0, normal_radius=3.0, normal_max_nn=64,
                            normal_orient=(0.0, 0.0, 100.0)),
        network=NetworkConfig(first_feats=256, gge_bottleneck=True, ppf_radius=9.6),
        loss=LossConfig(pos_radius=0.21, safe_radius=0.75, overlap_radius=0.45, matchability_radius=0.3,
                        num_loss_correspondences=512),
        training=TrainingConfig(lr=0.05, lr_gamma=0.99, epochs=150, eval_inlier_threshold=0.6),
        inference=InferenceConfig(inlier_threshold=0.3),
    )


def _mvp() -> GCNetConfig:
    return GCNetConfig(
        name="mvp",
        inputs=InputsConfig(num_levels=3, first_voxel=0.04, conv_radius=2.75, neighbor_limits=None, max_points=2048,
                            augment_noise=0.0, augment_rotation=0.0, normal_radius=0.2),
        network=NetworkConfig(
            architecture=["simple", "resnetb", "resnetb", "resnetb_strided", "resnetb", "resnetb", "resnetb_strided",
                          "resnetb", "resnetb", "nearest_upsample", "unary", "unary", "nearest_upsample", "unary",
                          "last_unary"],
            first_feats=512, final_feats=96, ppf_radius=0.64),
        loss=LossConfig(log_scale=64.0, pos_radius=0.018, safe_radius=0.06, overlap_radius=0.04,
                        matchability_radius=0.04, num_loss_correspondences=768),
        training=TrainingConfig(lr=0.01, epochs=200, eval_inlier_threshold=0.04),
        inference=InferenceConfig(inlier_threshold=0.02),
    )


def _small() -> GCNetConfig:
    """3DMatch geometry at a quarter of the widths, Adam: trainable on a CPU in minutes."""
    return GCNetConfig(name="small", inputs=InputsConfig(neighbor_limits=None, collate="fast"),
                       network=NetworkConfig(first_feats=32, gnn_feats=64, final_feats=32, ppf_k=32),
                       training=TrainingConfig(optimizer="adam", lr=0.005))


def _tiny() -> GCNetConfig:
    """The smallest sensible network: for tests and overfitting checks."""
    return GCNetConfig(name="tiny", inputs=InputsConfig(neighbor_limits=None, collate="fast"),
                       network=NetworkConfig(first_feats=16, gnn_feats=32, final_feats=16, num_heads=4, ppf_k=16,
                                             edgeconv_k=6),
                       training=TrainingConfig(optimizer="adam", lr=0.005))


PRESETS = {"3dmatch": _threedmatch, "kitti": _kitti, "mvp": _mvp, "small": _small, "tiny": _tiny}


def get_config(name_or_config="3dmatch", **overrides) -> GCNetConfig:
    """A preset by name (``"3dmatch"``, ``"kitti"``, ``"mvp"``, ``"small"``, ``"tiny"``), a YAML
    path, a dict (nested or flat, :meth:`GCNetConfig.from_dict`) or a GCNetConfig, as a new
    validated config with keyword overrides applied last. Override keys: ``"section.key"``
    (pass them as ``**{"inputs.first_voxel": 0.3}``), a plain ``key`` (``first_voxel=0.3``;
    every field name is unique across the sections) or a section with a mapping of some of
    its fields (``inputs={"first_voxel": 0.3}``)."""
    if isinstance(name_or_config, GCNetConfig):
        config = name_or_config
    elif isinstance(name_or_config, Mapping):
        config = GCNetConfig.from_dict(name_or_config)
    elif isinstance(name_or_config, (str, Path)) and str(name_or_config) in PRESETS:
        config = PRESETS[str(name_or_config)]()
    elif isinstance(name_or_config, (str, Path)) and str(name_or_config).endswith((".yaml", ".yml")):
        config = GCNetConfig.load_yaml(name_or_config)
    else:
        raise ValueError(f"unknown GCNet config {name_or_config!r}: use one of {', '.join(PRESETS)}, "
                         "a .yaml path, a dict or a GCNetConfig")
    return config.replace(**overrides)


def as_config(config) -> GCNetConfig:
    """``config`` itself when it is a GCNetConfig, else :func:`get_config` of it (a preset name,
    a YAML path or a dict)."""
    return config if isinstance(config, GCNetConfig) else get_config(config)
