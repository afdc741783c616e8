"""What a multiway result makes: the merged scene and a picture of the pose graph.

* :func:`merged_cloud`: every placed cloud mapped into cloud 0's frame, grid-subsampled;
* :func:`plot_multiway`: two panels (matplotlib, written atomically as every gcnet picture):
  the pose graph seen from above (clouds at their positions, trusted edges green, switched-off
  edges red and dashed, clouds not placed listed) and a top view of the merged scene. "Above"
  is the merged scene's plane of largest extent (its first two principal axes), since a
  sensor frame does not say where up is.
"""

from __future__ import annotations

import numpy as np

from .._atomic import atomic_path
from ..geometry import grid_subsample
from ..transforms import apply

__all__ = ["merged_cloud", "plot_multiway"]


def merged_cloud(clouds, result, voxel_size: float) -> np.ndarray:
    """(M, 3) float64: the placed clouds in cloud 0's frame, grid-subsampled at ``voxel_size``
    (the clouds' unit). ``clouds``: the n (N_i, 3) arrays the result was registered from."""
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    parts = [apply(result.poses[k], np.asarray(c, dtype=np.float64)) for k, c in enumerate(clouds) if result.placed[k]]
    return grid_subsample(np.concatenate(parts), float(voxel_size)).points


def _top_axes(points: np.ndarray) -> np.ndarray:
    """(3, 2): the two principal axes of largest extent, the projection of a top view."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred[:: max(1, len(centred) // 20000)], full_matrices=False)
    return vt[:2].T


def plot_multiway(path, result, merged: np.ndarray, title: str = "") -> None:
    """Write the pose graph and the merged scene's top view to ``path`` (.png, .pdf, .svg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes2 = _top_axes(merged)
    centre = merged.mean(axis=0)
    flat = (merged - centre) @ axes2
    positions = np.full((len(result.poses), 2), np.nan)
    placed = np.flatnonzero(result.placed)
    positions[placed] = (result.poses[placed, :3, 3] - centre) @ axes2
    fig, (graph, scene) = plt.subplots(1, 2, figsize=(13, 6))
    graph.scatter(flat[:, 0], flat[:, 1], s=0.2, c="0.85", rasterized=True)
    for e in result.edges:
        if result.placed[e.i] and result.placed[e.j]:
            used = e.status == "used"
            graph.plot(*positions[[e.i, e.j]].T, color="tab:green" if used else "tab:red",
                       linestyle="-" if used else "--", linewidth=1.6 if used else 0.8, alpha=0.9 if used else 0.6)
    graph.scatter(*positions[placed].T, s=30, c="tab:blue", zorder=3)
    for k in placed:
        graph.annotate(str(k), positions[k], textcoords="offset points", xytext=(4, 4), fontsize=8)
    graph.plot([], [], color="tab:green", label=f"trusted edges ({len(result.used_edges)})")
    graph.plot([], [], color="tab:red", linestyle="--", label=f"switched off / untrusted ({len(result.rejected_edges)})")
    graph.legend(loc="best", fontsize=8)
    missing = sorted(result.unplaced)
    graph.set_title("pose graph" + (f" (not placed: {', '.join(map(str, missing))})" if missing else ""))
    order = np.argsort(merged @ np.cross(axes2[:, 0], axes2[:, 1]))  # lowest first: the top stays visible
    height = (merged - centre) @ np.cross(axes2[:, 0], axes2[:, 1])
    scene.scatter(flat[order, 0], flat[order, 1], s=0.3, c=height[order], cmap="viridis", rasterized=True)
    scene.set_title(f"merged scene, top view ({len(merged):,} points)")
    for ax in (graph, scene):
        ax.set_aspect("equal")
        ax.set_xlabel("first principal axis (clouds' unit)")
        ax.set_ylabel("second principal axis")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:  # a failed write keeps the previous picture
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
