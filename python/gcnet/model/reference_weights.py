"""The authors' GCNet weights (zhulf0804/GCNet, ``models/NgeNet.py``) on this project's modules.

A state dict of the release names its tensors after its modules (``encoder_blocks.3.unary1.mlp.weight``,
``info_interative.blocks.1.q_conv.weight``, ...) and stores 1x1 convolutions as (out, in, 1) or
(out, in, 1, 1) weights. :func:`reference_key_map` walks the configuration's block list the way
the release builds its network and names, for every release key, the key of this project's
module that computes the same thing; :func:`from_reference_state_dict` renames, reshapes the
1x1 convolutions to linear weights and checks every shape against the configuration.

Checkpoints as the authors distribute them may wrap the state dict (``{"model": ...}``,
``{"state_dict": ...}``) and prefix every key with ``module.`` (DataParallel):
:func:`unwrap_reference` undoes both.
"""

from __future__ import annotations

from typing import Mapping

import torch

from .config import GCNetConfig, as_config, get_config
from .decoder import decoder_stages
from .encoder import encoder_blocks

__all__ = ["reference_key_map", "from_reference_state_dict", "unwrap_reference", "looks_like_reference",
           "convert_reference", "PAPER_CONFIGS"]

# The configurations the authors released weights for.
PAPER_CONFIGS = ("3dmatch", "kitti", "mvp")

_WRAPPERS = ("model", "state_dict", "model_state_dict", "net", "network")


def _encoder_keys(config: GCNetConfig) -> dict[str, str]:
    out = {}
    for i, name in enumerate(encoder_blocks(config)):
        ref, own = f"encoder_blocks.{i}", f"encoder.blocks.{i}"
        out[f"{ref}.KPConv.weights"] = f"{own}.conv.weights"
        out[f"{ref}.KPConv.kernel_points"] = f"{own}.conv.kernel_points"
        if name != "simple":
            out[f"{ref}.unary1.mlp.weight"] = f"{own}.reduce.linear.weight"
            out[f"{ref}.unary2.mlp.weight"] = f"{own}.expand.weight"
            out[f"{ref}.unary_shortcut.mlp.weight"] = f"{own}.shortcut.weight"
    return out


def _graph_keys(ref: str, own: str) -> dict[str, str]:
    return {f"{ref}conv1.0.weight": f"{own}graph.edge1.linear.weight",
            f"{ref}conv2.0.weight": f"{own}graph.edge2.linear.weight",
            f"{ref}conv3.0.weight": f"{own}graph.out.weight"}


def _interaction_keys(config: GCNetConfig) -> dict[str, str]:
    out = {}
    for j, kind in enumerate(("gge", "cross_attn", "gge")):
        ref, own = f"info_interative.blocks.{j}.", f"interaction.{j}."
        if kind == "cross_attn":
            for theirs, ours in (("conv", "project"), ("q_conv", "q"), ("k_conv", "k"), ("v_conv", "v"),
                                 ("mlp.0", "mlp_in"), ("mlp.3", "mlp_out")):
                out.update({f"{ref}{theirs}.{p}": f"{own}{ours}.{p}" for p in ("weight", "bias")})
        elif not config.network.use_gge:  # the release's "gcn" layer: the graph branch alone
            out.update(_graph_keys(ref, own))
        else:
            out.update(_graph_keys(f"{ref}gcn.", own))
            for t in range(3):
                out[f"{ref}ppf.local_feature_fused.blocks.conv2d_{t}.weight"] = f"{own}ppf.layers.{t}.weight"
            for theirs, ours in (("fused.0", "fuse1"), ("fused.3", "fuse2")):
                out.update({f"{ref}{theirs}.{p}": f"{own}{ours}.{p}" for p in ("weight", "bias")})
    return out


def _decoder_keys(config: GCNetConfig) -> dict[str, str]:
    """The release lists decoder blocks with the upsamplings among them: h from the first
    upsampling, m from the first block after it, l from the first block after the second."""
    out = {}
    stages = decoder_stages(config.blocks)
    branches = [("h", "decoder_blocks", 0, True)]
    if config.network.use_phd:
        branches += [("m", "decoder_blocks_m", 0, False), ("l", "decoder_blocks_l", 1, False)]
    for branch, ref, start, with_upsampling in branches:
        if start >= len(stages):
            continue
        index, step = 0, 0
        for s, stage in enumerate(stages[start:]):
            if s > 0 or with_upsampling:
                index += 1  # the nearest_upsample block, which has no weights
            for name in stage:
                own = f"decoder.branches.{branch}.steps.{step}.linear"
                out[f"{ref}.{index}.mlp.weight"] = f"{own}.weight"
                if name == "last_unary":
                    out[f"{ref}.{index}.bn.bias"] = f"{own}.bias"
                index, step = index + 1, step + 1
    return out


def reference_key_map(config, own_keys=None) -> dict[str, str]:
    """{release key: this project's key} for every tensor of the configuration's network
    (``own_keys``: the network's state-dict keys, when the caller has built it already)."""
    config = as_config(config)
    if own_keys is None:
        own_keys = _expected_state(config).keys()
    out = _encoder_keys(config)
    out.update({"bottleneck.weight": "bottleneck.weight", "bottleneck.bias": "bottleneck.bias"})
    out.update(_interaction_keys(config))
    out.update({"pro_gnn.weight": "overlap.project.weight", "pro_gnn.bias": "overlap.project.bias",
                "attn_score.weight": "overlap.score.weight", "attn_score.bias": "overlap.score.bias",
                "epsilon": "overlap.epsilon"})
    out.update(_decoder_keys(config))
    # A residual block has a reducing unary and a shortcut only where the widths differ.
    own_keys = set(own_keys)
    return {ref: own for ref, own in out.items() if own in own_keys}


def unwrap_reference(payload) -> dict[str, torch.Tensor]:
    """The flat state dict inside an authors' checkpoint: nested under one of the usual keys or
    not, with or without the ``module.`` prefix of DataParallel."""
    state = payload
    for _ in range(3):
        if isinstance(state, Mapping) and not _tensor_dict(state):
            inner = next((state[k] for k in _WRAPPERS if isinstance(state.get(k), Mapping)), None)
            if inner is None:
                break
            state = inner
    if not isinstance(state, Mapping) or not _tensor_dict(state):
        raise ValueError("no state dict of tensors found (looked at the top level and under "
                         f"{', '.join(repr(k) for k in _WRAPPERS)})")
    tensors = {str(k): v for k, v in state.items() if isinstance(v, torch.Tensor)}
    if tensors and all(k.startswith("module.") for k in tensors):
        tensors = {k[len("module."):]: v for k, v in tensors.items()}
    return tensors


def _tensor_dict(state: Mapping) -> bool:
    return bool(state) and sum(isinstance(v, torch.Tensor) for v in state.values()) >= len(state) / 2


def looks_like_reference(state: Mapping[str, torch.Tensor]) -> bool:
    """True when the keys are the release's (its encoder and attention-stage names)."""
    return any(k.startswith("encoder_blocks.") for k in state) and any(k.startswith("info_interative.") for k in state)


def _fit(value: torch.Tensor, shape: torch.Size) -> torch.Tensor | None:
    """``value`` reshaped to ``shape`` when they differ only by trailing 1x1 kernel axes."""
    if tuple(value.shape) == tuple(shape):
        return value
    squeezed = tuple(value.shape)
    while len(squeezed) > len(shape) and squeezed[-1] == 1:
        squeezed = squeezed[:-1]
    return value.reshape(shape) if squeezed == tuple(shape) else None


def _expected_state(config: GCNetConfig) -> dict[str, torch.Tensor]:
    """The network's state dict on the meta device: names, shapes and dtypes, no values (the
    kernel points, built from numpy, come out as small CPU tensors)."""
    from .gcnet import GCNet

    with torch.device("meta"):
        return GCNet(config).state_dict()


def from_reference_state_dict(state: Mapping[str, torch.Tensor], config) -> dict[str, torch.Tensor]:
    """This project's state dict for ``config`` from a release state dict (already unwrapped).

    Raises ValueError naming the keys that are missing, unexpected or of the wrong shape for
    this configuration (the usual sign of a checkpoint for another configuration)."""
    config = as_config(config)
    expected = _expected_state(config)
    key_map = reference_key_map(config, expected.keys())
    missing = sorted(set(key_map) - set(state))
    unexpected = sorted(set(state) - set(key_map))
    wrong, converted = [], {}
    for ref_key, own_key in key_map.items():
        if ref_key not in state:
            continue
        fitted = _fit(state[ref_key].detach(), expected[own_key].shape)
        if fitted is None:
            wrong.append(f"{ref_key} {tuple(state[ref_key].shape)} (expected {tuple(expected[own_key].shape)})")
        else:
            converted[own_key] = fitted.to(expected[own_key].dtype).clone()
    problems = []
    for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong)):
        if keys:
            shown = ", ".join(keys[:8]) + (f", ... ({len(keys)} in all)" if len(keys) > 8 else "")
            problems.append(f"{label}: {shown}")
    if problems:
        raise ValueError(f"the authors' checkpoint does not fit the {config.name!r} configuration; "
                         + "; ".join(problems))
    return converted


def convert_reference(state: Mapping[str, torch.Tensor], config=None) -> tuple[GCNetConfig, dict[str, torch.Tensor]]:
    """``(configuration, this project's state dict)`` for a release state dict: ``config`` if
    given, else the paper configuration whose network has exactly these keys and shapes."""
    if config is not None:
        config = as_config(config)
        return config, from_reference_state_dict(state, config)
    for name in PAPER_CONFIGS:
        try:
            return get_config(name), from_reference_state_dict(state, name)
        except ValueError:
            continue
    raise ValueError("the authors' checkpoint fits none of the paper configurations "
                     f"({', '.join(PAPER_CONFIGS)}): name one with config=")
