"""``PriorMaskSource``: the baseline, the prior (the predicted pose's projection) checked against depth.

This is what the online loop did before mask sources existed (``core.online.loop.projected_mask``): it
knows nothing of the image beyond depth, so an occluding hand or gripper inside the projection stays in
the mask, and the mask repeats the model's own pose error (SPEC section 5: seen IoU then compares the
model with itself). Kept as the reference point of ``uapose bench-masks``.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import cv2
import numpy as np

from ..sequence import Frame
from .base import MaskInfo, check_first_mask


class Prior(NamedTuple):
    """What the loop passes to :meth:`MaskSource.mask` besides the frame: a render at the predicted pose."""

    mask: np.ndarray
    """(H, W) bool projection of the model"""
    depth: np.ndarray
    """(H, W) float32 rendered depth in metres, 0 outside"""
    unseen: np.ndarray
    """(H, W) bool pixels showing the model's unseen (uncertain) surface, whose depth is a guess"""


def render_prior(mesh, K: np.ndarray, pose: np.ndarray, height: int, width: int, rasterizer=None) -> Prior:
    """The :class:`Prior` of ``mesh`` rendered at the (4, 4) object-to-camera ``pose`` with intrinsics ``K``."""
    if rasterizer is None:
        from ..raster import get_rasterizer

        rasterizer = get_rasterizer()
    r = rasterizer.render(mesh, K, np.asarray(pose, dtype=np.float64)[None], height, width, maps=("uncertainty",))
    return Prior(r.mask[0], r.depth[0], r.uncertainty[0])


class PriorMaskSource:
    """:class:`~.base.MaskSource` returning the prior dilated by ``dilate_px`` inside the object's depth band."""

    name = "prior"

    def __init__(self, dilate_px: int = 0, depth_margin: float = 0.04) -> None:
        if dilate_px < 0 or depth_margin <= 0:
            raise ValueError(f"dilate_px >= 0 and depth_margin > 0 needed, got {dilate_px}, {depth_margin}")
        self.dilate_px, self.depth_margin = dilate_px, depth_margin
        self._prev: np.ndarray | None = None
        self._z = (0.0, np.inf)

    def start(self, frame0: Frame, mask0: np.ndarray) -> None:
        m = check_first_mask(frame0, mask0)
        z = frame0.depth[m]
        z = z[z > 0]
        self._z = (float(np.percentile(z, 2)), float(np.percentile(z, 98)))
        self._prev = m

    def mask(self, frame: Frame, prior: np.ndarray | None = None, prior_depth: np.ndarray | None = None,
             prior_unseen: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
        """The prior inside the depth band; ``prior_depth`` and ``prior_unseen`` are not used (the old behaviour had none)."""
        t0 = time.perf_counter()
        if self._prev is None:
            raise RuntimeError("PriorMaskSource.mask: call start(frame0, mask0) first")
        if prior is None or not np.any(prior):
            out = self._prev.copy()  # nothing else to go on: hold the last mask
        else:
            out = np.asarray(prior, bool)
            if self.dilate_px:
                k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * self.dilate_px + 1,) * 2)
                out = cv2.dilate(out.astype(np.uint8), k) > 0
            lo, hi = self._z
            d = frame.depth
            out = out & ((d <= 0) | ((d > lo - self.depth_margin) & (d < hi + self.depth_margin)))
            z = d[out]
            z = z[z > 0]
            if z.size >= 20:
                self._z = (float(np.percentile(z, 2)), float(np.percentile(z, 98)))
        ratio = int(out.sum()) / max(int(self._prev.sum()), 1)
        self._prev = out if out.any() else self._prev
        return out, MaskInfo(self.name, int(out.sum()), float(ratio), ms=(time.perf_counter() - t0) * 1000.0)
