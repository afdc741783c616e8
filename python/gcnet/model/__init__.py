"""The GCNet network (PyTorch): KPConv encoder, GGE, cross-attention, pyramid hierarchy decoder.

The configurations (:mod:`.config`) need only numpy; the network, its inputs and its loss need
torch (the ``learned`` extra), imported when first used: a missing torch is one
:class:`~gcnet.extras.MissingExtraError` naming the pip command.
"""

from ..extras import require
from .config import PRESETS, GCNetConfig, get_config

__all__ = ["GCNetConfig", "get_config", "PRESETS", "build_model", "GCNet", "GCNetLoss"]


def __getattr__(name):
    if name in ("build_model", "GCNet", "GCNetLoss"):
        require("learned", f"gcnet.model.{name}")
    if name in ("build_model", "GCNet"):
        from . import gcnet as _net

        return getattr(_net, name)
    if name == "GCNetLoss":
        from .loss import GCNetLoss

        return GCNetLoss
    raise AttributeError(f"module 'gcnet.model' has no attribute {name!r}")
