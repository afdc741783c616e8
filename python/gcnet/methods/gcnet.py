"""Learned registration with a trained GCNet (method ``"gcnet"``).

``weights`` is a native checkpoint or one of the authors' released ``.pth`` files (their
configuration recognised from the shapes, or named with ``config=``); see
:mod:`gcnet.model.checkpoint`. The recipe is the authors' evaluation recipe (their
release's test script): one pair's KPConv pyramid and superpoint normals natively (``prepare_pair``), the
network under ``torch.inference_mode``, then per cloud ``num_samples`` points drawn with
probability proportional to overlap x saliency, consistent voting over the h / m / l
descriptors, and RANSAC: the authors' estimator for their weights, gcnet's native one for
checkpoints trained here (``estimator=`` chooses).

Scale: the network works at the voxel it was trained with (``config.inputs.first_voxel``). With an
explicit ``voxel_size`` the clouds are scaled by ``first_voxel / voxel_size`` before the
network, and the pose is estimated and evaluated back in the caller's unit (by the shared back
end, :func:`gcnet.registration.register_descriptors`), so a model trained on metres can register
data in other units or densities.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, replace

import numpy as np

from .._timing import StageTimer
from ..estimation import RANSAC_DEFAULTS
from ..extras import require
from ..registration import MatchingSettings, PoseSettings, register_descriptors
from ..result import RegistrationResult
from .builder import keyword_names

__all__ = ["ESTIMATORS", "GCNetRegistration", "LearnedFeatures", "make_gcnet"]

# "auto": the authors' estimator for their weights, the native one for checkpoints trained here.
ESTIMATORS = ("auto", "authors", "native")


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
    converted by ``gcnet convert-weights``), the native one for checkpoints trained here.
    ``settle``: with the native estimator and no ``refine``, return the pose the verification's
    settling ICP moves RANSAC's to (the back end's default); the authors' estimator's pose is
    returned as it gives it."""

    def __init__(self, weights, *, device: str = "cpu", voxel_size="auto", num_samples: int | None = None,
                 max_iterations: int = RANSAC_DEFAULTS.max_iterations,
                 confidence: float = RANSAC_DEFAULTS.confidence, refine: bool = False, seed: int = 0,
                 num_threads=None, use_voting: bool | None = None, config=None, estimator: str = "auto",
                 settle: bool = True):
        torch = require("learned", "method 'gcnet'")

        from ..model.checkpoint import from_authors, load_checkpoint, model_from_checkpoint

        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"device={device!r} but torch sees no CUDA device")
        self.device = torch.device(device)
        payload = load_checkpoint(weights, map_location=self.device, config=config)
        self.model = model_from_checkpoint(payload, self.device, path=weights)
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be 'auto', 'authors' or 'native', got {estimator!r}")
        # The authors' weights get the authors' estimator unless the caller asks for ours.
        self.estimator = ("authors" if from_authors(payload) else "native") if estimator == "auto" else estimator
        self.config = self.model.config
        self.scale = 1.0 if voxel_size == "auto" else self.config.inputs.first_voxel / float(voxel_size)
        self.num_samples = int(num_samples or self.config.inference.num_samples)
        self.max_iterations, self.confidence = int(max_iterations), float(confidence)
        self.refine, self.settle, self.seed, self.num_threads = bool(refine), bool(settle), int(seed), num_threads
        self.use_voting = self.config.inference.use_voting if use_voting is None else bool(use_voting)

    def describe(self, source: np.ndarray, target: np.ndarray, timer: StageTimer | None = None):
        """Run the network on a pair: ``(LearnedFeatures source, LearnedFeatures target)``
        in the scaled frames."""
        import torch

        from ..model.inputs import batch_to_device, prepare_pair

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
        def split(rows):
            return LearnedFeatures(points[rows], [f[rows] for f in levels], scores[rows])
        return split(slice(0, n_src)), split(slice(n_src, None))

    def _sample(self, features: LearnedFeatures, rng: np.random.Generator) -> np.ndarray:
        n = len(features.points)
        if n <= self.num_samples:
            return np.arange(n)
        p = features.scores.astype(np.float64) + 1e-12
        return np.sort(rng.choice(n, self.num_samples, replace=False, p=p / p.sum()))

    def _estimator(self):
        """The authors' Open3D RANSAC as the back end's estimator, or None for the native one."""
        if self.estimator != "authors":
            return None
        from .authors_ransac import authors_ransac

        def estimate(src_points, tgt_points, src_levels, tgt_levels, voted, fixed_by, threshold):
            return authors_ransac(src_points, tgt_points, src_levels, tgt_levels, voted, fixed_by, threshold,
                                  seed=self.seed, num_threads=self.num_threads)

        return estimate

    def __call__(self, source, target) -> RegistrationResult:
        timer = StageTimer()
        src, tgt = self.describe(source, target, timer)
        rng = np.random.default_rng(self.seed)
        src_keys, tgt_keys = self._sample(src, rng), self._sample(tgt, rng)
        timer.lap("sampling")
        target_normals = None
        if self.refine:
            from .. import geometry

            target_normals = geometry.estimate_normals(tgt.points, k=self.config.inputs.normal_max_nn,
                                                       radius=self.config.inputs.normal_radius, num_threads=self.num_threads)
        # The network ran on clouds scaled to its voxel; the pose is estimated and evaluated back
        # in the caller's unit, so fitness and inlier_rmse mean what they mean for every method.
        result = register_descriptors(
            src.points / self.scale, tgt.points / self.scale, [f[src_keys] for f in src.levels],
            [f[tgt_keys] for f in tgt.levels],
            inlier_threshold=self.config.inference.inlier_threshold_for(self.num_samples) / self.scale,
            source_keys=src_keys, target_keys=tgt_keys,
            matching=MatchingSettings(voting_distance=self.config.voting_distance_m / self.scale
                                      if self.use_voting else None, match_level=0, mutual=False),
            ransac=replace(RANSAC_DEFAULTS, max_iterations=self.max_iterations, confidence=self.confidence),
            pose=PoseSettings(refine=self.refine, settle=self.settle),
            seed=self.seed, target_normals=target_normals, estimator=self._estimator(),
            num_threads=self.num_threads, timer=timer)
        result.info.update(method="gcnet", estimator=self.estimator, voxel_size=self.config.inputs.first_voxel / self.scale,
                           source_points=len(src.points), target_points=len(tgt.points))
        return result


def make_gcnet(weights=None, **options) -> GCNetRegistration:
    """Factory of method "gcnet" (``gcnet.register(..., method="gcnet", weights=PATH)``)."""
    if weights is None:
        raise ValueError("method 'gcnet' needs weights=PATH: a checkpoint written by `gcnet train`, "
                         "`gcnet convert-weights`, or one of the authors' released .pth files")
    return GCNetRegistration(weights, **options)


# What build_method checks options against (its one refusal for every method).
make_gcnet.settings = keyword_names(GCNetRegistration.__init__)
