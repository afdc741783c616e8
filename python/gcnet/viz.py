"""Pictures of registrations (matplotlib, imported lazily; files only, no windows)."""

from __future__ import annotations

import numpy as np

from .transforms import apply


def _subsample(points: np.ndarray, limit: int, seed: int = 0) -> np.ndarray:
    if len(points) <= limit:
        return points
    return points[np.random.default_rng(seed).choice(len(points), limit, replace=False)]


def plot_before_after(source, target, T_target_source, path, *, title: str = "", max_points: int = 20000) -> None:
    """Write a PNG: the pair as given (left) and with the source moved by T (right).

    Each panel shows the clouds from above (x-y) and from the side (x-z), source in orange and
    target in blue, so a misalignment shows in at least one view.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    src = _subsample(np.asarray(source, np.float64), max_points, 1)
    tgt = _subsample(np.asarray(target, np.float64), max_points, 2)
    T = np.asarray(T_target_source, np.float64)
    moved = apply(T, src)
    fig, axes = plt.subplots(2, 2, figsize=(11, 9))
    for column, (label, s) in enumerate((("before", src), ("after", moved))):
        for row, (i, j, plane) in enumerate(((0, 1, "top view (x, y)"), (0, 2, "side view (x, z)"))):
            ax = axes[row, column]
            ax.scatter(tgt[:, i], tgt[:, j], s=0.3, c="tab:blue", alpha=0.5, label="target", rasterized=True)
            ax.scatter(s[:, i], s[:, j], s=0.3, c="tab:orange", alpha=0.5, label="source", rasterized=True)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(f"{label}: {plane}")
            ax.tick_params(labelsize=7)
    axes[0, 0].legend(loc="upper right", markerscale=15, fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
