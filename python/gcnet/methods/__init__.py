"""Registration methods by name, for ``gcnet.register(method=...)`` and ``gcnet eval --method``.

A method is built by a factory ``factory(**options) -> callable`` and the callable maps
``(source (N, 3), target (M, 3))`` float arrays to a :class:`~gcnet.result.RegistrationResult`
(or a bare 4x4 ``T_target_source``). Built-in methods are listed by import path so that
looking one up imports only what it needs (no torch or Open3D for the classical ones):

* ``fpfh``, ``fpfh-gc``: :mod:`gcnet.methods.fpfh` (training-free, numpy and the native core);
* ``gcnet``: :mod:`gcnet.methods.gcnet` (a trained GCNet; needs torch, ``pip install .[learned]``);
* ``open3d-fpfh``: :mod:`gcnet.methods.open3d_fpfh` (Open3D's recipe, the baseline; ``.[open3d]``).

Every method ends in the one back end, :func:`gcnet.registration.register_descriptors`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..result import RegistrationResult

__all__ = ["MethodInfo", "as_result", "available_methods", "describe_method", "get_factory", "get_method",
           "method_spec", "register_method", "unregister_method"]

Method = Callable[[np.ndarray, np.ndarray], "RegistrationResult | np.ndarray"]
Factory = Callable[..., Method]

@dataclass(frozen=True)
class MethodInfo:
    """One row of the method table (what :func:`describe_method` tells about a method)."""

    name: str
    summary: str
    spec: str | None  # "module:attribute" a fresh process can import, or None (a lambda, a closure)
    builtin: bool  # one of gcnet's own, as shipped (not re-registered)
    # the factory or its "module:attribute" path; a path is resolved on every lookup, never
    # cached, so that registering a name again takes effect at once
    factory: Factory | str | None = field(default=None, repr=False, compare=False)


def _builtin(name: str, spec: str, summary: str) -> MethodInfo:
    return MethodInfo(name, summary, spec, True, spec)


_BUILTINS = {info.name: info for info in (
    _builtin("fpfh", "gcnet.methods.fpfh:make_fpfh",
             "single-scale FPFH (5 voxels) + mutual matching + RANSAC, training-free"),
    _builtin("fpfh-gc", "gcnet.methods.fpfh:make_fpfh_gc",
             "FPFH at 8, 5 and 3 voxels + GCNet's consistent voting + RANSAC, training-free (the default)"),
    _builtin("gcnet", "gcnet.methods.gcnet:make_gcnet",
             "a trained GCNet (weights=PATH): learned h/m/l descriptors + consistent voting + RANSAC"),
    _builtin("open3d-fpfh", "gcnet.methods.open3d_fpfh:make_open3d_fpfh",
             "Open3D's global-registration recipe (FPFH + feature-matching RANSAC), the peer baseline"),
)}
# The one table: name -> MethodInfo.
_methods: dict[str, MethodInfo] = dict(_BUILTINS)


def _resolve(spec: str):
    module_name, sep, attribute = spec.partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(f"a method path must look like 'module:attribute', got {spec!r}")
    value = importlib.import_module(module_name)
    for part in attribute.split("."):
        value = getattr(value, part)
    return value


def _importable_spec(factory) -> str | None:
    spec = f"{getattr(factory, '__module__', '')}:{getattr(factory, '__qualname__', '')}"
    try:
        return spec if _resolve(spec) is factory else None
    except (ImportError, AttributeError, ValueError):
        return None


def register_method(name: str, factory: Factory | str, summary: str = "") -> None:
    """Make ``factory`` (or a "module:attribute" path to it) available under ``name``,
    replacing any method of that name (built-in ones included) from the next lookup on."""
    if not isinstance(name, str) or not name:
        raise ValueError("a method name must be a non-empty string")
    if not (callable(factory) or isinstance(factory, str)):
        raise TypeError(f"factory must be callable or a 'module:attribute' string, got {type(factory).__name__}")
    summary = summary or (factory if isinstance(factory, str) else getattr(factory, "__doc__", "") or "")
    lines = summary.strip().splitlines()
    spec = factory if isinstance(factory, str) else _importable_spec(factory)
    _methods[name] = MethodInfo(name, lines[0] if lines else "", spec, False, factory)


def unregister_method(name: str) -> None:
    """Remove method ``name``; a built-in one returns to gcnet's own factory."""
    _check_known(name)
    if name in _BUILTINS:
        _methods[name] = _BUILTINS[name]
    else:
        del _methods[name]


def available_methods() -> list[str]:
    """The registered method names, sorted."""
    return sorted(_methods)


def _check_known(name: str) -> None:
    if name not in _methods:
        raise ValueError(f"unknown method {name!r}; available: {', '.join(available_methods()) or 'none'}")


def describe_method(name: str) -> MethodInfo:
    """Name, one-line summary, importable path and origin of method ``name``."""
    _check_known(name)
    return _methods[name]


def method_spec(name: str) -> str:
    """An importable "module:attribute" path to the factory of ``name`` (for worker processes,
    which rebuild the method from it). A "module:attribute" name not registered is its own path.

    Raises:
        ValueError: the name is unknown, or its factory is not importable by path (a lambda,
            a closure): register it by its path instead.
    """
    if name not in _methods and ":" in name:
        return name
    info = describe_method(name)
    if info.spec is None:
        raise ValueError(f"method {name!r} cannot be rebuilt in another process: its factory is not importable "
                         "by a 'module:attribute' path; register it by that path or run in one process")
    return info.spec


def get_factory(name: str) -> Factory:
    """The factory of method ``name`` (a path resolved now)."""
    _check_known(name)
    factory = _methods[name].factory
    return _resolve(factory) if isinstance(factory, str) else factory


def get_method(name: str, **options) -> Method:
    """Build the method called ``name`` with ``options`` (e.g. voxel_size, weights): only the
    options given, checked and refused alike for every method (:func:`.builder.build_method`)."""
    from .builder import build_method

    return build_method(name, options).method


def as_result(output) -> RegistrationResult:
    """A method's output as a RegistrationResult (a bare 4x4 matrix counts as converged)."""
    if isinstance(output, RegistrationResult):
        return output
    return RegistrationResult(transformation=np.asarray(output, dtype=np.float64), converged=True)
