"""Learned registration with a trained GCNet (method ``"gcnet"``).

``weights`` is a native checkpoint or one of the authors' released ``.pth`` files (their
configuration recognised from the shapes, or named with ``config=``); see
:mod:`gcnet.model.checkpoint`. The recipe is the authors' evaluation recipe (SPEC sections 1
and 4): one pair's KPConv pyramid and superpoint normals natively (``prepare_pair``), the
network under ``torch.inference_mode``, then per cloud ``num_samples`` points drawn with
probability proportional to overlap x saliency, consistent voting over the h / m / l
descriptors, and RANSAC: the authors' estimator for their weights, gcnet's native one for
checkpoints trained here (``estimator=`` chooses).

Scale: the network works at the voxel it was trained with (``config.first_voxel``). With an
explicit ``voxel_size`` the clouds are scaled by ``first_voxel / voxel_size`` before the
network and the translation is scaled back, so a model trained on metres can register data
in other units or densities.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np

from .. import estimation, matching
from .._timing import StageTimer
from ..result import RegistrationResult

__all__ = ["GCNetRegistration", "LearnedFeatures", "make_gcnet"]


@dataclass
class LearnedFeatures:
    """Network outputs of one pair at level 0, split per cloud (each in its own frame).

    ``points`` (N, 3) float64; ``levels`` [h, m, l] each (N, C) float32 unit descriptors;
    ``scores`` (N,) float32 overlap x saliency probability."""

    points: np.ndarray
    levels: list[np.ndarray]
    scores: np.ndarray


@contextlib.contextmanager
def _torch_threads(count):
    import torch

    if not count:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(int(count))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


class GCNetRegistration:
    """A loaded GCNet and the settings of its registration pipeline (callable on a pair).

    ``estimator``: "authors" (Open3D's feature-matching RANSAC as the release's evaluation runs
    it, :mod:`.authors_ransac`), "native" (this project's seeded RANSAC, ``max_iterations`` /
    ``confidence``), or "auto": the authors' for their weights (read from their .pth or
    converted by ``gcnet convert-weights``), the native one for checkpoints trained here."""

    def __init__(self, weights, *, device: str = "cpu", voxel_size="auto", num_samples: int | None = None,
                 max_iterations: int = 1_000_000, confidence: float = 0.999, refine: bool = False, seed: int = 0,
                 num_threads=None, use_voting: bool | None = None, config=None, estimator: str = "auto"):
        import torch

        from ..model.checkpoint import from_authors, load_checkpoint, model_from_checkpoint

        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"device={device!r} but torch sees no CUDA device")
        self.device = torch.device(device)
        payload = load_checkpoint(weights, map_location=self.device, config=config)
        self.model = model_from_checkpoint(payload, self.device, path=weights)
        if estimator not in ("auto", "authors", "native"):
            raise ValueError(f"estimator must be 'auto', 'authors' or 'native', got {estimator!r}")
        # The authors' weights get the authors' estimator unless the caller asks for ours.
        self.estimator = ("authors" if from_authors(payload) else "native") if estimator == "auto" else estimator
        self.config = self.model.config
        self.scale = 1.0 if voxel_size == "auto" else self.config.first_voxel / float(voxel_size)
        self.num_samples = int(num_samples or self.config.num_samples)
        self.max_iterations, self.confidence = int(max_iterations), float(confidence)
        self.refine, self.seed, self.num_threads = bool(refine), int(seed), num_threads
        self.use_voting = self.config.use_voting if use_voting is None else bool(use_voting)

    def describe(self, source: np.ndarray, target: np.ndarray, timer: StageTimer | None = None):
        """Run the network on a pair: ``(LearnedFeatures source, LearnedFeatures target)``
        in the scaled frames."""
        import torch

        from ..data.collate import batch_to_device, prepare_pair

        timer = timer or StageTimer()
        batch = prepare_pair(np.asarray(source, np.float64) * self.scale, np.asarray(target, np.float64) * self.scale,
                             self.config, num_threads=self.num_threads)
        timer.lap("pyramid")
        with _torch_threads(self.num_threads), torch.inference_mode():
            out = self.model(batch_to_device(batch, self.device))
        timer.lap("network")
        n_src = int(batch["lengths"][0][0])
        points = batch["points"][0].numpy().astype(np.float64)
        levels = [out[f"feats_{name}"].float().cpu().numpy() for name in ("h", "m", "l")]
        scores = (torch.sigmoid(out["overlap_logits"]) * torch.sigmoid(out["saliency_logits"])).float().cpu().numpy()
        split = lambda rows: LearnedFeatures(points[rows], [f[rows] for f in levels], scores[rows])  # noqa: E731
        return split(slice(0, n_src)), split(slice(n_src, None))

    def _sample(self, features: LearnedFeatures, rng: np.random.Generator) -> np.ndarray:
        n = len(features.points)
        if n <= self.num_samples:
            return np.arange(n)
        p = features.scores.astype(np.float64) + 1e-12
        return np.sort(rng.choice(n, self.num_samples, replace=False, p=p / p.sum()))

    def __call__(self, source, target) -> RegistrationResult:
        timer = StageTimer()
        src, tgt = self.describe(source, target, timer)
        rng = np.random.default_rng(self.seed)
        src_keys, tgt_keys = self._sample(src, rng), self._sample(tgt, rng)
        timer.lap("sampling")
        info = {"method": "gcnet", "voxel_size": self.config.first_voxel / self.scale,
                "source_points": len(src.points), "target_points": len(tgt.points)}
        src_levels = [f[src_keys] for f in src.levels]
        tgt_levels = [f[tgt_keys] for f in tgt.levels]
        fixed_by = None
        if self.use_voting:
            pairs, fixed_by = matching.consistent_voting(src_levels, tgt_levels, src.points[src_keys],
                                                         tgt.points[tgt_keys], self.config.voting_distance_m,
                                                         num_threads=self.num_threads)
            info["voting_levels"] = np.bincount(fixed_by, minlength=3).tolist()
        else:
            pairs = matching.match_features(src_levels[0], tgt_levels[0], num_threads=self.num_threads)
        correspondences = np.stack([src_keys[pairs[:, 0]], tgt_keys[pairs[:, 1]]], axis=1).astype(np.int64)
        info["num_correspondences"] = len(correspondences)
        timer.lap("matching")
        threshold = self.config.ransac_threshold_for(self.num_samples)
        if self.estimator == "authors":
            from .authors_ransac import authors_ransac

            result = authors_ransac(src.points[src_keys], tgt.points[tgt_keys], src_levels, tgt_levels,
                                    pairs if self.use_voting else None, fixed_by, threshold, seed=self.seed,
                                    num_threads=self.num_threads)
            # Back to the indices of the clouds' level-0 points, as the native path reports them.
            result.correspondences = np.stack([src_keys[result.correspondences[:, 0]],
                                               tgt_keys[result.correspondences[:, 1]]], axis=1).astype(np.int64)
            correspondences = result.correspondences
            info["num_correspondences"] = len(correspondences)
        else:
            result = estimation.ransac(src.points, tgt.points, correspondences, threshold,
                                       max_iterations=self.max_iterations, confidence=self.confidence, seed=self.seed,
                                       num_threads=self.num_threads)
        info["estimator"] = self.estimator
        timer.lap("ransac")
        T = result.transformation
        if result.converged and self.refine:
            from .. import geometry

            normals = geometry.estimate_normals(tgt.points, k=self.config.normal_max_nn,
                                                radius=self.config.normal_radius, num_threads=self.num_threads)
            T = estimation.icp_point_to_plane(src.points, tgt.points, normals, T, max_distance=threshold,
                                              num_threads=self.num_threads)["transformation"]
            timer.lap("icp")
        T = T.copy()
        T[:3, 3] /= self.scale  # back to the caller's unit
        result.transformation = T
        result.info.update(info, src_corr_points=src.points[correspondences[:, 0]] / self.scale,
                           tgt_corr_points=tgt.points[correspondences[:, 1]] / self.scale)
        result.timings = timer.timings
        return result


def make_gcnet(weights=None, **options) -> GCNetRegistration:
    """Factory of method "gcnet" (``gcnet.register(..., method="gcnet", weights=PATH)``)."""
    if weights is None:
        raise ValueError("method 'gcnet' needs weights=PATH: a checkpoint written by `gcnet train`, "
                         "`gcnet convert-weights`, or one of the authors' released .pth files")
    return GCNetRegistration(weights, **options)
