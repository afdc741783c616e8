"""gcnet: point cloud registration with GCNet (CVPR 2023) on a native C++ core.

``import gcnet`` is cheap: submodules load on first use, and torch and Open3D are imported
only by the parts that need them. Lazy loading also lets ``gcnet --version`` report a broken
native extension instead of failing to start.
"""

from __future__ import annotations

import importlib
import os

from ._version import __version__

# OpenMP threads that wait at a barrier spin for a long while by default; on a busy machine
# (or beside another library's thread pool) the spinning steals the cores the work needs, and
# kernels measured here ran 3-10x slower. A short spin before sleeping costs little when idle.
# libgomp reads this once, when the native extension first loads it; users can override it.
if "OMP_WAIT_POLICY" not in os.environ:
    os.environ.setdefault("GOMP_SPINCOUNT", "10000")

# name -> (module, attribute of it; None: the module itself)
_LAZY = {
    "register": ("gcnet.api", "register"),
    "register_many": ("gcnet.batch", "register_many"),
    "register_multiway": ("gcnet.multiway", "register_multiway"),
    "RegistrationResult": ("gcnet.result", "RegistrationResult"),
    "consistent_voting": ("gcnet.matching", "consistent_voting"),
    "ransac": ("gcnet.estimation", "ransac"),
    "set_num_threads": ("gcnet.threads", "set_num_threads"),
    "get_num_threads": ("gcnet.threads", "get_num_threads"),
}
# The public submodules, so that `import gcnet; gcnet.io.read_points(...)` works as the README
# writes it. Each loads on first access (torch only with the network or the training loop).
_SUBMODULES = ("batch", "cli", "data", "errors", "estimation", "evaluation", "extras", "features", "geometry", "io",
               "matching", "methods", "model", "multiway", "negative_evidence", "registration", "train", "transforms",
               "verification", "verification_rivals", "viz")
_LAZY.update({name: (f"gcnet.{name}", None) for name in _SUBMODULES})

# Submodules stay out of __all__: `from gcnet import *` would otherwise import torch and Open3D.
__all__ = ["__version__", *(name for name, (_, attribute) in _LAZY.items() if attribute is not None)]


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'gcnet' has no attribute {name!r}")
    module_name, attribute = _LAZY[name]
    module = importlib.import_module(module_name)
    value = module if attribute is None else getattr(module, attribute)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
