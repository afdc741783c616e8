"""One way to build and run a method, whatever the door: :func:`gcnet.register`, ``gcnet
register``, ``gcnet eval`` (and its worker processes) and the batch engine (which goes through
:func:`gcnet.register`).

:func:`build_method` checks the options every method shares where they are given (voxel_size,
num_samples, max_iterations, confidence, refine, seed, num_threads), refuses an option the
method has no setting for (one TypeError naming the option, the method and its settings) and
hands the factory only the options given, so each method's own defaults hold wherever it is
called from. :meth:`BuiltMethod.register` runs it on one pair: the clouds in their canonical
float64 form, the method, then the verification of a pose the method did not verify itself (a
user's method), or else its ``min_score``. The same pair, options and seed therefore give the
same pose through every door.
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, field

from .._inputs import as_cloud
from .._validation import positive_float, positive_int, seed, thread_count, unit_interval
from ..result import RegistrationResult
from . import as_result, available_methods, get_factory, register_method

__all__ = ["BuiltMethod", "build_method", "keyword_names", "method_settings", "resolve_name"]


def keyword_names(function) -> tuple[str, ...]:
    """The names ``function`` takes as keywords (``self`` and ``*args`` / ``**kwargs`` left out)."""
    parameters = inspect.signature(function).parameters.values()
    return tuple(p.name for p in parameters
                 if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self")


def method_settings(factory) -> tuple[str, ...] | None:
    """The option names ``factory`` takes: its ``settings`` attribute when it declares one (the
    built-in factories do), else the keywords of its signature; None when it takes any
    (``**options``): then it is the factory's to refuse what it does not know."""
    declared = getattr(factory, "settings", None)
    if declared is not None:
        return tuple(declared)
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # a builtin without a signature: nothing to check against
        return None
    if any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values()):
        return None
    return keyword_names(factory)


def resolve_name(name: str) -> str:
    """``name``, with a "module:attribute" path not registered yet registered under itself (so
    that every door, worker processes included, takes a factory by its path)."""
    if not isinstance(name, str):
        raise TypeError(f"method must be a method name or 'module:factory', got {type(name).__name__} {name!r}")
    if name not in available_methods() and ":" in name:
        register_method(name, name)
    return name


def _checked(options: dict) -> dict:
    """The shared options, checked where given (errors name the option); others untouched."""
    out = dict(options)
    if out.get("voxel_size") not in (None, "auto"):
        out["voxel_size"] = positive_float(out["voxel_size"], "voxel_size")
    for key in ("num_samples", "max_iterations"):
        if out.get(key) is not None:
            out[key] = positive_int(out[key], key)
    if out.get("confidence") is not None:
        out["confidence"] = unit_interval(out["confidence"], "confidence")
    if out.get("seed") is not None:
        out["seed"] = seed(out["seed"])
    if "num_threads" in out:  # None, like 0, is "the process-wide default": the method's own default
        threads = thread_count(out.pop("num_threads"))
        if threads:
            out["num_threads"] = threads
    return out


@dataclass(frozen=True)
class BuiltMethod:
    """A method built from its options: ``method(source, target)`` is the factory's callable;
    ``options`` what it was built with (only what the caller set)."""

    name: str
    options: dict = field(default_factory=dict)
    method: object = None

    def register(self, source, target, *, min_score: float | None = None) -> RegistrationResult:
        """Register ``source`` (N, 3) onto ``target`` (M, 3) (anything :func:`gcnet.register`
        reads), with a verified score: the method's own, held to ``min_score``, or, for a
        method that reports none, :func:`gcnet.verification.verify_pose` on what it reports.
        ``min_score`` None is :data:`gcnet.verification.DEFAULT_MIN_SCORE`."""
        from ..verification import DEFAULT_MIN_SCORE, apply_min_score, check_min_score

        started = time.perf_counter()
        min_score = check_min_score(DEFAULT_MIN_SCORE if min_score is None else min_score)
        src, tgt = as_cloud(source, "source"), as_cloud(target, "target")
        for cloud, name in ((src, "source"), (tgt, "target")):
            if len(cloud) < 3:
                raise ValueError(f"{name} must hold at least 3 points, got {len(cloud)}")
        result = as_result(self.method(src, tgt))
        if result.score is None:
            from ._foreign import verify_foreign

            verify_foreign(result, src, tgt, min_score)
        else:
            apply_min_score(result, min_score)
        voxel_size = self.options.get("voxel_size")
        if not result.converged and voxel_size not in (None, "auto"):
            from ._foreign import explain_small_voxel

            explain_small_voxel(result, src, voxel_size)
        result.info.setdefault("total_seconds", time.perf_counter() - started)
        return result


def build_method(name: str, options: dict | None = None) -> BuiltMethod:
    """Method ``name`` (a registered name or a "module:factory" path) built with ``options``:
    only the options the caller set, checked, and refused (TypeError naming the option and the
    method's settings) when the method has no such setting."""
    name = resolve_name(name)
    factory = get_factory(name)
    options = _checked(options or {})
    settings = method_settings(factory)
    if settings is not None:
        unknown = [key for key in options if key not in settings]
        if unknown:
            raise TypeError(f"method {name!r} has no setting {unknown[0]!r}; its settings: {', '.join(settings)}")
    return BuiltMethod(name, options, factory(**options))
