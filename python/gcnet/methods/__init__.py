"""Registration methods by name, for ``gcnet.register(method=...)`` and ``gcnet eval --method``.

A method is built by a factory ``factory(**options) -> callable`` and the callable maps
``(source (N, 3), target (M, 3))`` float arrays to a :class:`~gcnet.result.RegistrationResult`
(or a bare 4x4 ``T_target_source``). Built-in methods are listed by import path so that
looking one up imports only what it needs (no torch or Open3D for the classical pipeline).
"""

from __future__ import annotations

import importlib
from typing import Callable

import numpy as np

from ..result import RegistrationResult

Method = Callable[[np.ndarray, np.ndarray], "RegistrationResult | np.ndarray"]

# name -> "module:factory"
_BUILTIN: dict[str, str] = {
    "fpfh": "gcnet.methods.fpfh:make_fpfh",
    "fpfh-gc": "gcnet.methods.fpfh:make_fpfh_gc",
    "open3d-fpfh": "gcnet.methods.open3d_fpfh:make_open3d_fpfh",
    "gcnet": "gcnet.methods.gcnet:make_gcnet",
}
_FACTORIES: dict[str, Callable[..., Method]] = {}


def register_method(name: str, factory: Callable[..., Method] | str) -> None:
    """Make ``factory`` (or a "module:attribute" path to it) available under ``name``."""
    if isinstance(factory, str):
        _BUILTIN[name] = factory
    else:
        _FACTORIES[name] = factory


def available_methods() -> list[str]:
    return sorted(set(_BUILTIN) | set(_FACTORIES))


def get_method(name: str, **options) -> Method:
    """Build the method called ``name`` with ``options`` (e.g. voxel_size, weights)."""
    if name not in _FACTORIES:
        if name not in _BUILTIN:
            raise ValueError(f"unknown method {name!r}; available: {', '.join(available_methods()) or 'none'}")
        module_name, attribute = _BUILTIN[name].split(":")
        _FACTORIES[name] = getattr(importlib.import_module(module_name), attribute)
    return _FACTORIES[name](**options)


def as_result(output) -> RegistrationResult:
    """A method's output as a RegistrationResult (a bare 4x4 matrix counts as converged)."""
    if isinstance(output, RegistrationResult):
        return output
    return RegistrationResult(transformation=np.asarray(output, dtype=np.float64), converged=True)
