"""Pose refinement: the :class:`Refiner` interface and the training-free render-and-compare default.

The paper refines with FoundationPose's network (paper section 3.3); its weights cannot be had
here (SPEC section 5), so :class:`RenderCompareRefiner` does what the network learnt to do, by
optimisation: per iteration it renders every hypothesis once on a crop around it, turns the
rendered pixels into model surface points (with normal and colour value), and runs a few robust
Gauss-Newton / Levenberg-Marquardt steps that re-associate those points with the frame by
projection (projective association), on three terms:

- depth: point-to-plane distance to the observed point at the same pixel (Huber, outliers beyond
  ``depth_reject`` dropped); it fixes translation and most of the rotation;
- photometric: the frame's chromaticity along the model's main colour direction (normalised per
  hypothesis: gain/offset-free) minus the model's vertex value, through the image gradient of a
  blurred copy (coarse to fine). Chromaticity, not intensity: frame intensity is mostly shading,
  which the model lacks. It joins for the last ``photo_iters`` iterations only and acts only along
  directions the geometry constrains weakly (``photo_weak``), so it fixes what geometry cannot (a
  textured cylinder's rotation about its axis) without pulling a well-constrained pose towards a
  wrong texture match;
- the model's unseen surface counts less (vertex uncertainty interpolated): its depth and
  photometric residuals are weighted by ``w_unseen``, and the silhouette term uses seen surface
  only. That surface's shape and colour are the SDF's guesses (grown from a sphere prior), and
  fitting them to the frame pulled a tracked partial model off as soon as its unseen side came
  into view. Not in the paper, whose learned refiner sees the whole model alike; ``w_unseen = 1``
  restores that for depth and colour;
- keypoints (when the caller has them): 3D point-to-point distances of SIFT matches to posed views
  (``core/pose/keypoints.py``), Huber at ``kp_scale``; they hold what depth and outline cannot;
- silhouette: the observed mask's signed distance at rendered contour points (and at rendered
  points outside the mask), so that poses with little depth overlap still move the right way;
  outside the mask only where the frame sees past the model point, and contour points only towards
  the object's own edge, not an occluder's (an occluder must not drag it).

Each step is clipped (``max_rot_step``, ``max_trans_step``), non-finite updates are dropped and
rotations stay orthonormal. Any learned refiner can replace this one by implementing
:class:`Refiner`.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from ..mesh import ObjectMesh
from ..raster import get_rasterizer
from ..se3 import orthonormalize
from ..camera import crop_intrinsics_batch
from .kernels import refine_batch
from .model_arrays import ModelCache, check_poses
from .observation import Observation, prepare_observation
from .settings import PoseSettings


@runtime_checkable
class Refiner(Protocol):
    """Improves a batch of poses of ``model`` against one frame."""

    def refine(self, model: ObjectMesh, frame, poses: np.ndarray, iterations: int) -> np.ndarray:
        """Refined poses.

        Args:
            model: the object model (vertex colours and uncertainty).
            frame: a ``core.sequence.Frame`` (rgb, depth, K, mask) or a prepared ``Observation``.
            poses: (N, 4, 4) object-to-camera hypotheses.
            iterations: refinement iterations (the paper: 5 on the first frame, 2 when tracking).

        Returns:
            (N, 4, 4) refined poses, finite, with orthonormal rotations.
        """
        ...


def photo_blur_schedule(start: float, end: float, iterations: int) -> list[float]:
    """Gaussian sigmas of the photometric gradient per iteration: geometric from ``start`` to ``end``."""
    if iterations <= 1:
        return [end] * max(iterations, 0)
    start = max(start, end, 1e-3)
    return [float(start * (max(end, 1e-3) / start) ** (k / (iterations - 1))) for k in range(iterations)]


class RenderCompareRefiner:
    """Training-free render-and-compare refiner (see the module docstring).

    Args:
        settings: the pose settings (term weights and scales, step limits, crop margin).
        crop_size: side of the square refinement renders (default ``settings.refine_size``).
        rasterizer: a ``core.raster.Rasterizer`` (default ``get_rasterizer(settings.rasterizer)``).
    """

    def __init__(self, settings: PoseSettings | None = None, crop_size: int | None = None, rasterizer=None) -> None:
        self.settings = settings or PoseSettings()
        self.crop_size = int(crop_size or self.settings.refine_size)
        self.rasterizer = rasterizer or get_rasterizer(self.settings.rasterizer)
        self._models = ModelCache()
        self.last_inliers: np.ndarray | None = None
        """(N,) depth inliers of the last Gauss-Newton step of the last call (diagnostics)."""

    def _params(self, radius: float) -> np.ndarray:
        s = self.settings
        return np.array([s.depth_scale, s.depth_reject, s.w_depth, s.sil_scale, s.w_sil, s.photo_scale,
                         s.w_photo, s.lm_damping, math.radians(s.max_rot_step), s.max_trans_step, s.photo_gate,
                         s.lm_floor, max(radius, 1e-3), s.photo_weak, s.w_unseen, s.w_kp, s.kp_scale,
                         3.0 * s.kp_inlier_dist])

    def refine(self, model: ObjectMesh, frame, poses: np.ndarray, iterations: int, matches=None) -> np.ndarray:
        """(N, 4, 4) refined poses (see :class:`Refiner`).

        ``matches``: optional ``core.pose.keypoints.KeypointMatches`` (3D-3D keypoint correspondences) that join
        as a point-to-point term (``w_kp``) in every iteration.
        """
        P = check_poses(poses)
        if iterations < 0:
            raise ValueError(f"iterations: must be >= 0, got {iterations}")
        obs: Observation = prepare_observation(frame, self.settings.photo_blur)
        m = self._models.get(model)
        s = self.settings
        params = self._params(m.radius)
        inliers = np.zeros(len(P), np.int64)
        # The photometric term joins for the last ``photo_iters`` iterations only: from a coarse
        # hypothesis (registration) intensity gradients latch onto the wrong texture, so geometry
        # goes first. Its blur runs coarse to fine over those iterations.
        n_photo = min(max(s.photo_iters, 0), iterations)
        vseen = 1.0 - np.clip(model.uncertainty.astype(np.float64), 0.0, 1.0)
        blurs = photo_blur_schedule(s.photo_blur_start, s.photo_blur, n_photo)
        geometric = params.copy()
        geometric[6] = 0.0  # w_photo
        for it in range(iterations):
            k = it - (iterations - n_photo)
            if k >= 0:
                photo, pgrad = obs.photometric_maps(m.photo_dir, blurs[k])
                it_params = params
            else:
                photo, pgrad = obs.photometric_maps(m.photo_dir, s.photo_blur)
                it_params = geometric
            Kc = crop_intrinsics_batch(obs.K, P, m.center, m.radius, self.crop_size, s.crop_margin)
            r = self.rasterizer.render(model, Kc, P, self.crop_size, self.crop_size, maps=())
            P, inliers = refine_batch(
                P, r.depth, r.face_ids, Kc, obs.K, m.vertices, m.faces, m.face_normals, m.photo, vseen, m.center,
                obs.depth, obs.mask, photo, pgrad, obs.sdf, obs.sdf_grad, (obs.roi[2], obs.roi[0]),
                int(s.max_points), int(s.gn_steps), it_params,
                None if matches is None else matches.object_points, None if matches is None else matches.camera_points)
        self.last_inliers = inliers
        P = P.copy()
        P[:, :3, :3] = orthonormalize(P[:, :3, :3])
        return P
