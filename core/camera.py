"""Pinhole camera conventions (SPEC section 7).

OpenCV camera (x right, y down, z forward), intrinsics ``K`` (3, 3), pixel centres at integer
coordinates, planar depth in metres. A pose ``T`` (4, 4) maps object to camera:
``x_cam = R @ x_obj + t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def check_intrinsics(K: np.ndarray, name: str = "K") -> np.ndarray:
    """Return ``K`` as float64 (3, 3) or (N, 3, 3); raise ``ValueError`` naming ``name`` if malformed."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape[-2:] != (3, 3) or K.ndim not in (2, 3):
        raise ValueError(f"{name}: expected shape (3, 3) or (N, 3, 3), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"{name}: contains non-finite values")
    if np.any(K[..., 0, 0] <= 0) or np.any(K[..., 1, 1] <= 0):
        raise ValueError(f"{name}: focal lengths must be positive, got fx={K[..., 0, 0]}, fy={K[..., 1, 1]}")
    return K


def backproject(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame points of the valid pixels of a depth map.

    Args:
        depth: (H, W) planar depth in metres, 0 (or non-finite) where there is no reading.
        K: (3, 3) intrinsics.
        mask: optional (H, W) bool; only these pixels are used.

    Returns:
        (M, 3) float64 points, in row-major pixel order.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth: expected (H, W), got {depth.shape}")
    K = check_intrinsics(K)
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        if mask.shape != depth.shape:
            raise ValueError(f"mask: shape {mask.shape} does not match depth {depth.shape}")
        valid &= mask.astype(bool)
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def depth_to_points_image(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) camera-frame point per pixel (zeros where depth is 0)."""
    K = check_intrinsics(K)
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    z = np.where(np.isfinite(depth), depth, 0.0)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=-1)


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) of camera-frame points (..., 3)."""
    K = check_intrinsics(K)
    p = np.asarray(points, dtype=np.float64)
    z = p[..., 2]
    return np.stack([K[0, 0] * p[..., 0] / z + K[0, 2], K[1, 1] * p[..., 1] / z + K[1, 2]], axis=-1)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (4, 4) or (N, 4, 4) transforms to (M, 3) points: (M, 3) or (N, M, 3)."""
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]


@dataclass(frozen=True)
class Window:
    """A crop of the original image, resampled to ``out_w`` x ``out_h`` pixels.

    ``x0, y0, w, h`` are in edge coordinates of the original image (pixel ``u`` spans
    [u, u + 1), so its centre ``u`` sits at edge coordinate u + 0.5): the window spans
    [x0, x0 + w) x [y0, y0 + h). ``full_window(W, H)`` maps every pixel onto itself.
    """

    x0: float
    y0: float
    w: float
    h: float
    out_w: int
    out_h: int

    def intrinsics(self, K: np.ndarray) -> np.ndarray:
        """The (3, 3) intrinsics of the crop's output pixels."""
        return crop_intrinsics(K, self)


def crop_intrinsics(K: np.ndarray, window: Window) -> np.ndarray:
    """Intrinsics of a crop window resampled to (out_h, out_w).

    Pixel centres on integers: an original pixel coordinate ``u`` maps to
    ``(u + 0.5 - x0) * sx - 0.5`` with ``sx = out_w / w``.
    """
    K = check_intrinsics(K)
    A = _window_affine(np.array([window.x0]), np.array([window.y0]), np.array([window.out_w / window.w]),
                       np.array([window.out_h / window.h]))[0]
    return A @ K


def _window_affine(x0: np.ndarray, y0: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
    """(N, 3, 3) frame-to-crop pixel maps of N windows (SPEC section 7: ``u -> (u + 0.5 - x0) sx - 0.5``)."""
    A = np.zeros((len(x0), 3, 3))
    A[:, 0, 0] = sx
    A[:, 1, 1] = sy
    A[:, 0, 2] = (0.5 - x0) * sx - 0.5
    A[:, 1, 2] = (0.5 - y0) * sy - 0.5
    A[:, 2, 2] = 1.0
    return A


def crop_intrinsics_batch(K: np.ndarray, poses: np.ndarray, center: np.ndarray, radius: float,
                          size: int, margin: float) -> np.ndarray:
    """(N, 3, 3) intrinsics of square ``size`` x ``size`` crops around each pose's projected object centre.

    The batched :func:`object_window` + :func:`crop_intrinsics`: side = projected bounding-sphere
    diameter x ``margin``, ``center`` (3,) the object-frame centre, poses (N, 4, 4). Unlike
    ``object_window`` a centre behind the camera does not raise (depth clamped to 1 mm): hypotheses
    can be wrong, and the scorer rejects them.
    """
    K = check_intrinsics(K)
    pc = poses[:, :3, :3] @ center + poses[:, :3, 3]
    z = np.maximum(pc[:, 2], 1e-3)
    u = K[0, 0] * pc[:, 0] / z + K[0, 2]
    v = K[1, 1] * pc[:, 1] / z + K[1, 2]
    side = 2.0 * radius * margin * max(K[0, 0], K[1, 1]) / z
    s = size / side
    return _window_affine(u - side / 2 + 0.5, v - side / 2 + 0.5, s, s) @ K


def full_window(width: int, height: int) -> Window:
    """The whole image at its own resolution (crop intrinsics equal K)."""
    return Window(0.0, 0.0, float(width), float(height), int(width), int(height))


def object_window(
    K: np.ndarray, T: np.ndarray, radius: float, out_size: int = 160, margin: float = 1.4
) -> Window:
    """A square window around an object of bounding-sphere ``radius`` at pose ``T`` (4, 4).

    The side is the projected diameter times ``margin``, centred on the projected object
    centre (FoundationPose-style crops).
    """
    K = check_intrinsics(K)
    t = np.asarray(T, dtype=np.float64)[:3, 3]
    if t[2] <= 0:
        raise ValueError(f"object_window: object centre is behind the camera (z = {t[2]:.4f} m)")
    centre = project(t, K)
    side = 2.0 * radius * margin * max(K[0, 0], K[1, 1]) / t[2]
    return Window(centre[0] - side / 2 + 0.5, centre[1] - side / 2 + 0.5, side, side, out_size, out_size)


def crop_image(image: np.ndarray, K: np.ndarray, window: Window, interpolation: str = "nearest") -> np.ndarray:
    """Resample ``image`` (H, W[, C]) into the window's (out_h, out_w[, C]) (zeros outside)."""
    import cv2

    A = crop_intrinsics(K, window) @ np.linalg.inv(check_intrinsics(K))
    flags = {"nearest": cv2.INTER_NEAREST, "linear": cv2.INTER_LINEAR}[interpolation]
    src = image.astype(np.uint8) if image.dtype == bool else image
    out = cv2.warpAffine(src, A[:2], (window.out_w, window.out_h), flags=flags,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(bool) if image.dtype == bool else out
