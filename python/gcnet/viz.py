"""Pictures of registrations: before/after PNGs (matplotlib, imported lazily, files only) and
an interactive Open3D window (:func:`show_registration`, the ``open3d`` extra)."""

from __future__ import annotations

import os
import sys

import numpy as np

from ._atomic import atomic_path
from .transforms import apply

__all__ = ["before_after_figure", "plot_before_after", "show_registration", "display_problem"]

# The colours of the two clouds and of the inlier correspondences, in the PNG and the window.
SOURCE_COLOUR, TARGET_COLOUR, INLIER_COLOUR = "tab:orange", "tab:blue", "tab:green"
_RGB = {"tab:orange": (1.0, 0.5, 0.05), "tab:blue": (0.12, 0.47, 0.71), "tab:green": (0.17, 0.63, 0.17)}


def _subsample(points: np.ndarray, limit: int, seed: int = 0) -> np.ndarray:
    if len(points) <= limit:
        return points
    return points[np.random.default_rng(seed).choice(len(points), limit, replace=False)]


def _corr_points(src_corr_points, tgt_corr_points, old: dict, caller: str):
    """The correspondence points, by their one name (a result's ``info["src_corr_points"]`` /
    ``["tgt_corr_points"]``) or by the old keywords ``source_corr`` / ``target_corr`` (a
    DeprecationWarning); any other keyword is refused."""
    renamed = {"source_corr": "src_corr_points", "target_corr": "tgt_corr_points"}
    unknown = [key for key in old if key not in renamed]
    if unknown:
        raise TypeError(f"{caller}() got an unexpected keyword argument {unknown[0]!r}")
    if old:
        import warnings

        warnings.warn(f"{caller}: source_corr / target_corr are now src_corr_points / tgt_corr_points (the names "
                      "of a result's info keys)", DeprecationWarning, stacklevel=3)
    return (old.get("source_corr", src_corr_points), old.get("target_corr", tgt_corr_points))


def _inlier_pairs(src_corr_points, tgt_corr_points, inlier_mask, limit: int):
    """The inlier correspondences (source points, target points), at most ``limit`` of them
    (a seeded subset), or None when there are none to draw."""
    if src_corr_points is None or tgt_corr_points is None:
        return None
    src = np.asarray(src_corr_points, np.float64).reshape(-1, 3)
    tgt = np.asarray(tgt_corr_points, np.float64).reshape(-1, 3)
    if len(src) != len(tgt):
        raise ValueError(f"src_corr_points and tgt_corr_points differ in length ({len(src)} vs {len(tgt)})")
    if inlier_mask is not None:
        mask = np.asarray(inlier_mask, bool).reshape(-1)
        if len(mask) != len(src):
            raise ValueError(f"inlier_mask has {len(mask)} entries for {len(src)} correspondences")
        src, tgt = src[mask], tgt[mask]
    if len(src) == 0:
        return None
    if len(src) > limit:
        rows = np.sort(np.random.default_rng(3).choice(len(src), limit, replace=False))
        src, tgt = src[rows], tgt[rows]
    return src, tgt


# The share of points each side of a view may leave outside it: a few stray points (a sensor's
# zero returns at the origin) must not squash the cloud into a corner.
ROBUST_TAIL = 0.005


def view_limits(clouds, axes: tuple[int, int], tail: float = ROBUST_TAIL) -> tuple[tuple, tuple]:
    """((lo, hi), (lo, hi)) of the view on coordinates ``axes`` that holds all but the ``tail``
    fraction of points at either end of each axis of the (N, 3) ``clouds`` taken together,
    with a 5 % margin; one range for every panel that shows these clouds."""
    points = np.concatenate([np.asarray(c, np.float64).reshape(-1, 3) for c in clouds])
    points = points[np.isfinite(points).all(axis=1)]
    limits = []
    for axis in axes:
        if not len(points):
            limits.append((-1.0, 1.0))
            continue
        lo, hi = np.quantile(points[:, axis], [tail, 1 - tail])
        pad = 0.05 * (hi - lo) if hi > lo else max(abs(lo), 1.0) * 0.05
        limits.append((float(lo - pad), float(hi + pad)))
    return limits[0], limits[1]


def before_after_figure(source, target, T_target_source, *, title: str = "", unit: str = "input units",
                        src_corr_points=None, tgt_corr_points=None, inlier_mask=None, max_points: int = 20000,
                        max_lines: int = 300, **old_names):
    """The matplotlib Figure of :func:`plot_before_after` (the caller closes it)."""
    src_corr_points, tgt_corr_points = _corr_points(src_corr_points, tgt_corr_points, old_names,
                                                    "before_after_figure")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    src = _subsample(np.asarray(source, np.float64), max_points, 1)
    tgt = _subsample(np.asarray(target, np.float64), max_points, 2)
    T = np.asarray(T_target_source, np.float64)
    moved = apply(T, src)
    pairs = _inlier_pairs(src_corr_points, tgt_corr_points, inlier_mask, max_lines)
    fig, axes = plt.subplots(2, 2, figsize=(11, 9))
    views = ((0, 1, "top view (x, y)"), (0, 2, "side view (x, z)"))
    # One range per view, before and after alike, robust to stray points.
    limits = [view_limits((tgt, src, moved), (i, j)) for i, j, _ in views]
    for column, (label, s) in enumerate((("before", src), ("after", moved))):
        for row, (i, j, plane) in enumerate(views):
            ax = axes[row, column]
            ax.scatter(tgt[:, i], tgt[:, j], s=0.3, c=TARGET_COLOUR, alpha=0.5, label="target", rasterized=True)
            ax.scatter(s[:, i], s[:, j], s=0.3, c=SOURCE_COLOUR, alpha=0.5, label="source", rasterized=True)
            if pairs is not None:
                ends = pairs[0] if column == 0 else apply(T, pairs[0])
                segments = np.stack([ends[:, [i, j]], pairs[1][:, [i, j]]], axis=1)
                ax.add_collection(LineCollection(segments, colors=INLIER_COLOUR, linewidths=0.5, alpha=0.8,
                                                 label=f"inlier correspondences ({len(segments)} drawn)"))
            ax.set_xlim(*limits[row][0])
            ax.set_ylim(*limits[row][1])
            ax.set_aspect("equal", adjustable="box")
            ax.set_title(f"{label}: {plane}")
            ax.set_xlabel(f"{'xyz'[i]} ({unit})", fontsize=8)
            ax.set_ylabel(f"{'xyz'[j]} ({unit})", fontsize=8)
            ax.tick_params(labelsize=7)
    for ax in axes[0]:  # before and after each say what is drawn
        ax.legend(loc="upper right", markerscale=15, fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_before_after(source, target, T_target_source, path, *, title: str = "", unit: str = "input units",
                      src_corr_points=None, tgt_corr_points=None, inlier_mask=None, max_points: int = 20000,
                      max_lines: int = 300, **old_names) -> None:
    """Write a PNG: the pair as given (left) and with the source moved by T (right).

    Each panel shows the clouds from above (x-y) and from the side (x-z), source in orange and
    target in blue, so a misalignment shows in at least one view; the axes are labelled in
    ``unit`` (the clouds' unit, "m" for metres; "input units" when it is not known). Given the
    correspondences' points (``src_corr_points`` (K, 3) in the source frame, ``tgt_corr_points``
    (K, 3) in the target's: a result's ``info["src_corr_points"]`` / ``info["tgt_corr_points"]``;
    the old keywords ``source_corr`` / ``target_corr`` still work, with a DeprecationWarning) and
    ``inlier_mask``, up to ``max_lines`` inlier correspondences are drawn in green: long lines
    before, short ones after a right pose.
    """
    import matplotlib.pyplot as plt

    src_corr_points, tgt_corr_points = _corr_points(src_corr_points, tgt_corr_points, old_names,
                                                    "plot_before_after")
    fig = before_after_figure(source, target, T_target_source, title=title, unit=unit,
                              src_corr_points=src_corr_points, tgt_corr_points=tgt_corr_points,
                              inlier_mask=inlier_mask, max_points=max_points, max_lines=max_lines)
    try:
        with atomic_path(path) as tmp:  # a failed write keeps the previous picture
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)


def display_problem() -> str | None:
    """Why no window can open here (None: a display is there). On Linux and the BSDs a window
    needs an X11 (``DISPLAY``) or Wayland (``WAYLAND_DISPLAY``) display; macOS and Windows have one."""
    if sys.platform.startswith(("darwin", "win", "cygwin")):
        return None
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    return "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"


def show_registration(source, target, T_target_source, *, src_corr_points=None, tgt_corr_points=None,
                      inlier_mask=None, title: str = "gcnet", max_lines: int = 300, **old_names) -> None:
    """Open an Open3D window with the target (blue), the source moved by T (orange) and the
    inlier correspondences (green lines; ``src_corr_points`` / ``tgt_corr_points`` as in
    :func:`plot_before_after`); returns when the window is closed. Needs the ``open3d`` extra
    and a display (:func:`display_problem`)."""
    src_corr_points, tgt_corr_points = _corr_points(src_corr_points, tgt_corr_points, old_names,
                                                    "show_registration")
    from .errors import GCNetError
    from .extras import require
    from ._open3d import cloud

    problem = display_problem()
    if problem:
        raise GCNetError(f"cannot open a window: {problem}")
    o3d = require("open3d", "the registration viewer")
    T = np.asarray(T_target_source, np.float64)
    moved = cloud(o3d, apply(T, np.asarray(source, np.float64)))
    moved.paint_uniform_color(_RGB[SOURCE_COLOUR])
    fixed = cloud(o3d, np.asarray(target, np.float64))
    fixed.paint_uniform_color(_RGB[TARGET_COLOUR])
    geometries = [fixed, moved]
    pairs = _inlier_pairs(src_corr_points, tgt_corr_points, inlier_mask, max_lines)
    if pairs is not None:
        ends = np.vstack([apply(T, pairs[0]), pairs[1]])
        n = len(pairs[0])
        lines = o3d.geometry.LineSet(o3d.utility.Vector3dVector(ends),
                                     o3d.utility.Vector2iVector(np.column_stack([np.arange(n), np.arange(n) + n])))
        lines.paint_uniform_color(_RGB[INLIER_COLOUR])
        geometries.append(lines)
    o3d.visualization.draw_geometries(geometries, window_name=title)
