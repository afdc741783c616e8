"""The GCNet network (PyTorch): KPConv encoder, GGE, cross-attention, pyramid hierarchy decoder.

Importing this package imports torch; ``import gcnet`` alone never does.
"""

from .config import PRESETS, GCNetConfig, get_config

__all__ = ["GCNetConfig", "get_config", "PRESETS", "build_model", "GCNet", "GCNetLoss"]


def __getattr__(name):
    if name in ("build_model", "GCNet"):
        from . import gcnet as _net

        return getattr(_net, name)
    if name == "GCNetLoss":
        from .loss import GCNetLoss

        return GCNetLoss
    raise AttributeError(f"module 'gcnet.model' has no attribute {name!r}")
