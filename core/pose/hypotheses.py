"""First-frame pose hypotheses (paper section 3.3, "Pose Initialization").

Rotations: N_v icosphere viewpoints looking at the object centre x N_in in-plane rotations
(``core.se3.rotation_hypotheses``). Translation: the object's bounding-box centre is put on the
ray through the centre of the mask, at the median valid depth inside the mask after dropping
depth outliers (background or occluder readings leaking into the mask).
"""

from __future__ import annotations

import numpy as np

from ..camera import check_intrinsics
from ..se3 import make_transform, rotation_hypotheses


def robust_median_depth(depth: np.ndarray, mask: np.ndarray, window: float = 0.0) -> float | None:
    """Median of the valid depths inside ``mask`` after dropping outliers; None when there are none.

    Outliers: readings further than ``max(3 * 1.4826 * MAD, window)`` from the first median.

    Args:
        depth: (H, W) metres, 0 = no reading.
        mask: (H, W) bool.
        window: smallest accepted half-width (m); use the object radius so that a deep object
            keeps its far side.
    """
    d = np.asarray(depth, dtype=np.float64)[np.asarray(mask, dtype=bool)]
    d = d[np.isfinite(d) & (d > 0)]
    if d.size == 0:
        return None
    med = float(np.median(d))
    mad = float(np.median(np.abs(d - med)))
    keep = np.abs(d - med) <= max(3.0 * 1.4826 * mad, window, 1e-6)
    return float(np.median(d[keep]))


def initial_center(depth: np.ndarray, mask: np.ndarray, K: np.ndarray, radius: float = 0.0,
                   depth_offset: float = 0.0) -> np.ndarray | None:
    """(3,) camera-frame point: the mask centroid's ray at the robust median depth; None if no depth.

    Args:
        depth, mask: (H, W) frame depth (m) and object mask.
        K: (3, 3) intrinsics.
        radius: object radius (m), the outlier window of :func:`robust_median_depth`.
        depth_offset: added depth, in units of ``radius`` (0 = the paper's median depth).
    """
    K = check_intrinsics(K)
    mask = np.asarray(mask, dtype=bool)
    v, u = np.nonzero(mask)
    if u.size == 0:
        return None
    z = robust_median_depth(depth, mask, window=radius)
    if z is None:
        return None
    z += depth_offset * radius
    uc, vc = float(u.mean()), float(v.mean())
    return np.array([(uc - K[0, 2]) * z / K[0, 0], (vc - K[1, 2]) * z / K[1, 1], z])


def make_hypotheses(rotations: np.ndarray, center_cam: np.ndarray, center_obj: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses with rotations (N, 3, 3) that put the object point ``center_obj`` at ``center_cam``."""
    R = np.asarray(rotations, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"rotations: expected (N, 3, 3), got {R.shape}")
    t = np.asarray(center_cam, dtype=np.float64)[None] - R @ np.asarray(center_obj, dtype=np.float64)
    return make_transform(R, t)


def first_frame_hypotheses(depth: np.ndarray, mask: np.ndarray, K: np.ndarray, center_obj: np.ndarray,
                           radius: float, n_views: int = 42, n_inplane: int = 12,
                           depth_offset: float = 0.0) -> np.ndarray | None:
    """The N_v x N_in hypotheses (N, 4, 4) of a frame, or None when the mask has no valid depth."""
    c = initial_center(depth, mask, K, radius=radius, depth_offset=depth_offset)
    if c is None:
        return None
    return make_hypotheses(rotation_hypotheses(n_views, n_inplane), c, center_obj)
