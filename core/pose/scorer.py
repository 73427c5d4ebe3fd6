"""Hypothesis scoring: the :class:`Scorer` interface and the training-free default.

The paper ranks refined hypotheses with FoundationPose's selector network; here
:class:`RenderCompareScorer` renders every hypothesis once (crop, with colour and uncertainty)
and measures its agreement with the frame on the model's seen part:

- ``depth_fit``: seen rendered pixels whose depth is within ``score_depth_tol`` of the observed
  depth inside the observed mask, over the union of the seen render and the observed mask
  (an IoU that also demands depth agreement);
- ``iou``: mask IoU of the whole render with the observed mask;
- ``color``: correlation of rendered and observed chromaticity (r, g, b over r + g + b) on those
  depth inliers. Chromaticity ignores shading, which the model's baked vertex colours and the
  frame's lighting do not share; intensity correlation was tried first and preferred wrong poses
  on the mustard bottle, whose intensity varies mostly with shading. Colour is what separates
  the poses of a textured near-symmetric object (the soup can, the bottle's front and back).

``score = w_depth * depth_fit + w_iou * iou + w_color * color`` (the colour correlation is not
clipped at 0: between two poses that both correlate negatively, the less negative one is better). The same render pass
gives the uncertainty rate and seen IoU of SPEC section 2 (same definitions as
``core.confidence``, measured at crop resolution, with observed-mask pixels outside a crop still
counted in the union), which the uncertainty filters of selection need.

Occlusion (``occlusion_aware``, on by default): rendered pixels outside the observed mask whose
observed depth lies in front of the render (a gripper, a hand) are left out of every count,
because the frame cannot show them. Without this a correct pose of a half-occluded object has a
seen IoU near 0.5 and the T_s filter drops it; ``--no-occlusion-aware`` gives the literal
definitions of SPEC section 2.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..mesh import ObjectMesh
from ..raster import get_rasterizer
from .kernels import score_batch
from .observation import Observation, prepare_observation
from ..camera import crop_intrinsics_batch
from .model_arrays import ModelCache, check_poses
from .settings import PoseSettings


SCORE_CHUNK = 128
"""Poses rendered and scored at a time. Each pose's figures come from its own render alone, so chunks change
nothing; all 504 registration hypotheses rendered at once with colour and uncertainty (60 MiB) made scoring the
peak of ``run --model``'s memory (docs/speed.md)."""


@runtime_checkable
class Scorer(Protocol):
    """Scores a batch of poses of ``model`` against one frame (higher is better)."""

    def score(self, model: ObjectMesh, frame, poses: np.ndarray) -> np.ndarray:
        """(N,) float scores of poses (N, 4, 4) against ``frame`` (a Frame or an Observation)."""
        ...


@dataclass
class ScoreDetails:
    """Per-hypothesis measurements of one scoring pass; every array is (N,)."""

    score: np.ndarray
    depth_fit: np.ndarray
    iou: np.ndarray
    color: np.ndarray
    """Chromaticity correlation on the depth inliers, in [-1, 1]."""
    intensity: np.ndarray
    """Intensity ZNCC on the depth inliers, in [-1, 1] (diagnostic; not in the score)."""
    seen_iou: np.ndarray
    uncertainty_rate: np.ndarray
    depth_inliers: np.ndarray


class RenderCompareScorer:
    """Training-free scorer (see the module docstring).

    Args:
        settings: score weights, depth tolerance, crop size and margin.
        rasterizer: a ``core.raster.Rasterizer`` (default ``get_rasterizer(settings.rasterizer)``).
    """

    def __init__(self, settings: PoseSettings | None = None, rasterizer=None) -> None:
        self.settings = settings or PoseSettings()
        self.rasterizer = rasterizer or get_rasterizer(self.settings.rasterizer)
        self._models = ModelCache()

    def evaluate(self, model: ObjectMesh, frame, poses: np.ndarray) -> ScoreDetails:
        """Score, its parts, seen IoU and uncertainty rate of every pose (N, 4, 4)."""
        P = check_poses(poses)
        s = self.settings
        obs: Observation = prepare_observation(frame, s.photo_blur)
        m = self._models.get(model)
        size = s.score_size
        Kc = crop_intrinsics_batch(obs.K, P, m.center, m.radius, size, s.crop_margin)
        st = np.empty((len(P), 7))
        for a in range(0, len(P), SCORE_CHUNK):
            b = slice(a, a + SCORE_CHUNK)
            r = self.rasterizer.render(model, Kc[b], P[b], size, size, maps=("rgb", "uncertainty"))
            st[b] = score_batch(r.depth, r.mask, r.rgb, r.uncertainty, Kc[b], obs.K, obs.depth, obs.mask, obs.rgb,
                                float(obs.mask_area), float(s.score_depth_tol), bool(s.occlusion_aware))
            del r  # its buffers go back to the rasteriser's pool for the next chunk
        iou, seen, unc, fit, color, intensity, n_in = (st[:, i] for i in range(7))
        score = s.score_w_depth * fit + s.score_w_iou * iou + s.score_w_color * color
        # A pose whose centre is behind the camera cannot be right, whatever its render shows.
        behind = (P[:, :3, :3] @ m.center + P[:, :3, 3])[:, 2] <= 0
        score = np.where(behind, -np.inf, score)
        return ScoreDetails(score=score, depth_fit=fit, iou=iou, color=color, intensity=intensity, seen_iou=seen,
                            uncertainty_rate=unc, depth_inliers=n_in.astype(np.int64))

    def score(self, model: ObjectMesh, frame, poses: np.ndarray) -> np.ndarray:
        """(N,) scores (see :class:`Scorer`)."""
        return self.evaluate(model, frame, poses).score
