"""GCNet checkpoints: the weights together with everything needed to use them again.

A checkpoint is a ``torch.save`` dict:
  format      "gcnet-checkpoint", version 1
  config      GCNetConfig.to_dict(), including the calibrated ``neighbor_limits``
  model       the network's state_dict
  optimizer, scheduler, epoch, step, use_saliency, best, history   (training state, optional)
It is loaded with ``weights_only=True``: only tensors and builtin containers are accepted, so
a checkpoint from an untrusted source cannot run code.
"""

from __future__ import annotations

from pathlib import Path

import torch

from .config import GCNetConfig
from .gcnet import GCNet

__all__ = ["save_checkpoint", "load_checkpoint", "load_model"]

FORMAT = "gcnet-checkpoint"
VERSION = 1


def save_checkpoint(path, model: GCNet, **state) -> Path:
    """Write ``model`` (weights + config) and any training ``state`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = getattr(model, "module", model)  # unwrap DistributedDataParallel
    payload = {"format": FORMAT, "version": VERSION, "config": module.config.to_dict(),
               "model": module.state_dict(), **state}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def load_checkpoint(path, map_location="cpu") -> dict:
    """The checkpoint dict (see the module docstring); raises ValueError for other files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for bad files
        raise ValueError(f"{path}: not a readable gcnet checkpoint ({exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a gcnet checkpoint (no 'format': {FORMAT!r} entry)")
    if int(payload.get("version", 0)) > VERSION:
        raise ValueError(f"{path}: checkpoint version {payload['version']} is newer than this gcnet ({VERSION})")
    return payload


def load_model(path, map_location="cpu") -> GCNet:
    """The network of a checkpoint, weights loaded, in eval mode."""
    payload = load_checkpoint(path, map_location)
    model = GCNet(GCNetConfig.from_dict(payload["config"]))
    model.load_state_dict(payload["model"])
    return model.to(map_location).eval()
