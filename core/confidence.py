"""Pose confidence from renders of the hybrid model (SPEC section 2): uncertainty rate and seen IoU.

For pose ``n`` with rendered mask ``m``, uncertainty map ``U`` (both from the rasteriser) and
test mask ``t`` in the same pixel grid:

- uncertainty rate = sum(U & m) / sum(m); **1.0 when nothing is rendered** (an invisible model
  offers no evidence, so the pose counts as fully uncertain and the T_u filter drops it).
- seen IoU = |(m & ~U) & t| / |(m & ~U) | t|; **0.0 when that union is empty** (nothing seen and
  nothing in the test mask: no overlap to speak of).

The test mask is usually a full-image mask while hypotheses are rendered in per-pose crops:
:func:`crop_masks` resamples it into each crop with the crop's intrinsics.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .camera import check_intrinsics
from .raster.base import RenderOutput


@nb.njit(parallel=True, cache=True, nogil=True)
def _confidence_kernel(mask, unc, test, test_stride):
    """mask, unc: (N, P) uint8 0/1; test: (1 or N, P) uint8 0/1. Branch-free so it vectorises."""
    n_pose, n_pix = mask.shape
    rate = np.empty(n_pose)
    iou = np.empty(n_pose)
    for n in nb.prange(n_pose):
        tn = n * test_stride  # 0: one test mask for every pose
        n_mask = 0
        n_unc = 0
        inter = 0
        union = 0
        for i in range(n_pix):
            m = mask[n, i]
            un = m & unc[n, i]
            seen = m ^ un
            t = test[tn, i]
            n_mask += m
            n_unc += un
            inter += seen & t
            union += seen | t
        rate[n] = n_unc / n_mask if n_mask > 0 else 1.0
        iou[n] = inter / union if union > 0 else 0.0
    return rate, iou


def _check_render(render: RenderOutput) -> tuple[np.ndarray, np.ndarray]:
    if render.uncertainty is None:
        raise ValueError("render: has no uncertainty map (render with maps including 'uncertainty')")
    mask = np.ascontiguousarray(render.mask, dtype=np.bool_)
    unc = np.ascontiguousarray(render.uncertainty, dtype=np.bool_)
    if mask.ndim != 3 or unc.shape != mask.shape:
        raise ValueError(f"render: mask {mask.shape} and uncertainty {unc.shape} must both be (N, H, W)")
    return mask, unc


def _flat(a: np.ndarray) -> np.ndarray:
    """(N, H, W) bool -> (N, H * W) uint8 view (bool is one byte holding 0 or 1)."""
    return a.reshape(a.shape[0], -1).view(np.uint8)


def _check_test(test_masks: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    test = np.asarray(test_masks)
    if test.ndim == 2:
        test = test[None]
    if test.ndim != 3 or test.shape[1:] != shape[1:] or test.shape[0] not in (1, shape[0]):
        raise ValueError(
            f"test_masks: expected (H, W) or (N, H, W) = {shape[1:]} or {shape}, got {np.shape(test_masks)}")
    return np.ascontiguousarray(test, dtype=np.bool_)


def confidence(render: RenderOutput, test_masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Uncertainty rate and seen IoU of every pose, in one pass over the pixels.

    Args:
        render: N renders with ``uncertainty`` (see :class:`RenderOutput`).
        test_masks: (H, W) or (N, H, W) bool test mask(s) in the render's pixel grid.

    Returns:
        rate: (N,) float64 uncertainty rate (1.0 where nothing is rendered).
        iou: (N,) float64 seen IoU (0.0 where the union is empty).
    """
    mask, unc = _check_render(render)
    test = _check_test(test_masks, mask.shape)
    return _confidence_kernel(_flat(mask), _flat(unc), _flat(test), 1 if test.shape[0] > 1 else 0)


def uncertainty_rate(render: RenderOutput) -> np.ndarray:
    """(N,) float64 sum(U & m) / sum(m) per pose; 1.0 where nothing is rendered."""
    mask, unc = _check_render(render)
    return _confidence_kernel(_flat(mask), _flat(unc), np.zeros((1, mask[0].size), np.uint8), 0)[0]


def seen_iou(render: RenderOutput, test_masks: np.ndarray) -> np.ndarray:
    """(N,) float64 IoU(m & ~U, test mask) per pose; 0.0 where the union is empty.

    Args:
        render: N renders with ``uncertainty``.
        test_masks: (H, W) or (N, H, W) bool, already in the render's pixel grid.
    """
    return confidence(render, test_masks)[1]


@nb.njit(parallel=True, cache=True, nogil=True)
def _crop_kernel(mask, A, height, width, out):
    h0, w0 = mask.shape
    for n in nb.prange(A.shape[0]):
        if A[n, 0, 1] == 0.0 and A[n, 1, 0] == 0.0:
            # axis-aligned crop (what crop_intrinsics makes): columns and rows map separately
            cols = np.empty(width, np.int64)
            for u in range(width):
                xi = int(np.floor(A[n, 0, 0] * u + A[n, 0, 2] + 0.5))
                cols[u] = xi if 0 <= xi < w0 else -1
            for v in range(height):
                yi = int(np.floor(A[n, 1, 1] * v + A[n, 1, 2] + 0.5))
                if yi < 0 or yi >= h0:
                    out[n, v, :] = False
                    continue
                row = mask[yi]
                for u in range(width):
                    xi = cols[u]
                    out[n, v, u] = row[max(xi, 0)] & (xi >= 0)
            continue
        for v in range(height):
            for u in range(width):
                # crop pixel centre (u, v) -> original pixel coordinates; nearest original pixel
                x = A[n, 0, 0] * u + A[n, 0, 1] * v + A[n, 0, 2]
                y = A[n, 1, 0] * u + A[n, 1, 1] * v + A[n, 1, 2]
                xi = int(np.floor(x + 0.5))
                yi = int(np.floor(y + 0.5))
                out[n, v, u] = 0 <= xi < w0 and 0 <= yi < h0 and mask[yi, xi]


def crop_masks(mask: np.ndarray, K_full: np.ndarray, K_crops: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resample a full-image mask into each pose's crop (nearest pixel, False outside the image).

    Consistent with :func:`core.camera.crop_intrinsics`: crop pixel ``(u, v)`` of pose ``n`` looks
    up the original pixel nearest to ``K_full @ inv(K_crops[n]) @ (u, v, 1)``.

    Args:
        mask: (H0, W0) bool full-image mask.
        K_full: (3, 3) intrinsics of ``mask``.
        K_crops: (3, 3) or (N, 3, 3) intrinsics of the crops (from ``crop_intrinsics``).
        height, width: crop size.

    Returns:
        (N, height, width) bool.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask: expected (H, W), got {mask.shape}")
    K_full = check_intrinsics(K_full, "K_full")
    if K_full.ndim != 2:
        raise ValueError(f"K_full: expected (3, 3), got {K_full.shape}")
    K_crops = check_intrinsics(K_crops, "K_crops")
    if K_crops.ndim == 2:
        K_crops = K_crops[None]
    height, width = int(height), int(width)
    if height <= 0 or width <= 0:
        raise ValueError(f"height, width: must be positive, got {height} x {width}")
    A = np.ascontiguousarray(K_full[None] @ np.linalg.inv(K_crops))
    out = np.empty((len(K_crops), height, width), np.bool_)
    _crop_kernel(np.ascontiguousarray(mask, dtype=np.bool_), A, height, width, out)
    return out
