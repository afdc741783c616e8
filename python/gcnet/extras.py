"""The optional extras: which feature needs which package, and the one error when it is missing.

``pip install .`` gives the classical registration, the command line (register, synth, eval,
demo) and every kernel with numpy alone. These layers need more:

* ``learned`` (torch): the GCNet model, ``method="gcnet"``, ``gcnet train`` and
  ``gcnet convert-weights``;
* ``open3d`` (Open3D): the ``open3d-fpfh`` baseline and the authors' RANSAC for their
  weights (every point file format is read without it);
* ``distributed`` (Dask): ``gcnet.register_many`` / ``gcnet batch`` / ``gcnet eval`` on a
  ``scheduler`` ("local:N" or a cluster's "tcp://HOST:PORT");
* ``multiway`` (GTSAM): ``gcnet.register_multiway`` / ``gcnet multiway``'s pose-graph optimiser
  (``optimizer="open3d"`` takes Open3D's instead);
* ``all``: all of them.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["EXTRAS", "MissingExtraError", "require"]

# extra -> (module, pip command, what it installs)
EXTRAS = {
    "learned": ("torch", "pip install 'gcnet[learned]'",
                "CPU-only machines: pip install torch --index-url https://download.pytorch.org/whl/cpu first"),
    "open3d": ("open3d", "pip install 'gcnet[open3d]'", "Open3D also needs the system library libusb-1.0-0"),
    "distributed": ("distributed", "pip install 'gcnet[distributed]'",
                    "every machine of a cluster needs gcnet and the same version of dask"),
    "multiway": ("gtsam", "pip install 'gcnet[multiway]'", "or pass optimizer='open3d' with the open3d extra"),
}


class MissingExtraError(ImportError):
    """A feature needs an optional extra that is not installed (the message names the pip command)."""


def require(extra: str, feature: str) -> ModuleType:
    """Import the module behind ``extra`` for ``feature`` (e.g. "method 'gcnet'"), or raise
    :class:`MissingExtraError` saying what to install."""
    module_name, command, note = EXTRAS[extra]
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        raise MissingExtraError(f"{feature} needs {module_name}, which is not installed: {command} "
                                f"(or pip install '.[{extra}]' from a clone; {note})") from exc
