"""Object-centric normalisation: the object's observed points -> the unit cube [-1, 1]^3.

The SDF lives in normalised coordinates ``x_n = (x - center) * scale``. ``center`` and ``scale``
come from the masked, back-projected depth of the build views, cleaned so that a few stray
points (mask bleeding onto the background, depth noise at silhouettes) do not inflate the box:

1. voxel down-sampling (one point per occupied voxel: uniform density, fast);
2. statistical outlier removal (mean distance to the k nearest neighbours);
3. the main clusters: the 26-connected components of occupied voxels that hold at least 5 % of the
   points (the largest always): a partial view can show one object as separate surfaces.

The cube holds the cleaned box times ``1 + margin`` (isotropic: the SDF stays metric up to
one factor), so the unseen back of a partially observed object still has room.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import backproject, transform_points
from ..se3 import inverse


@dataclass(frozen=True)
class Normalization:
    """``x_n = (x - center) * scale`` maps the object frame (metres) into the cube [-1, 1]^3."""

    center: np.ndarray
    """(3,) float64 cube centre in the object frame (metres)."""
    scale: float
    """Normalised units per metre."""

    def to_normalized(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) object-frame metres -> normalised."""
        return (np.asarray(points, np.float64) - self.center) * self.scale

    def to_object(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) normalised -> object-frame metres."""
        return np.asarray(points, np.float64) / self.scale + self.center

    @property
    def half_size_m(self) -> float:
        """Half the cube side in metres."""
        return 1.0 / self.scale

    def to_dict(self) -> dict:
        return {"center": [float(c) for c in self.center], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalization":
        return cls(np.asarray(d["center"], np.float64), float(d["scale"]))


def views_point_cloud(views, max_points_per_view: int = 20000, seed: int = 0) -> np.ndarray:
    """Object-frame points (M, 3) of the masked valid depth of every view.

    Each view needs ``depth``, ``K``, ``mask`` and ``pose`` (object-to-camera); at most
    ``max_points_per_view`` random pixels per view are used (the cloud only sets a box).
    """
    rng = np.random.default_rng(seed)
    clouds = []
    for i, v in enumerate(views):
        if v.pose is None or v.mask is None:
            raise ValueError(f"views[{i}]: needs a pose and a mask")
        pts = backproject(v.depth, v.K, v.mask)
        if len(pts) > max_points_per_view:
            pts = pts[rng.choice(len(pts), max_points_per_view, replace=False)]
        clouds.append(transform_points(inverse(np.asarray(v.pose, np.float64)), pts))
    if not clouds or sum(len(c) for c in clouds) == 0:
        raise ValueError("views: no masked pixel with valid depth in any view")
    return np.concatenate(clouds, 0)


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the mean) per occupied voxel of side ``voxel``: (M, 3) -> (M', 3)."""
    ijk = np.floor(points / voxel).astype(np.int64)
    ijk -= ijk.min(0)
    dims = ijk.max(0) + 1
    keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]  # 1-D keys: much faster than unique rows
    _, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.zeros((len(counts), 3))
    np.add.at(out, inv, points)
    return out / counts[:, None]


def remove_outliers(points: np.ndarray, k: int = 8, std_ratio: float = 2.5) -> np.ndarray:
    """Drop points whose mean k-NN distance exceeds mean + ``std_ratio`` * std over the cloud."""
    from scipy.spatial import cKDTree

    if len(points) <= k + 1:
        return points
    d, _ = cKDTree(points).query(points, k=k + 1)
    mean_d = d[:, 1:].mean(1)
    keep = mean_d <= mean_d.mean() + std_ratio * mean_d.std()
    return points[keep]


def main_cluster(points: np.ndarray, voxel: float, min_fraction: float = 0.05) -> np.ndarray:
    """Points of the 26-connected components of voxels of side ``voxel`` that hold at least
    ``min_fraction`` of the points, the largest always.

    Not the largest component alone: a partial view often shows one object as separate surfaces
    (a drill's barrel in front of its handle, with a depth jump and the join hidden between them);
    keeping only the largest dropped the handle, and the model with it. Strays (mask bleeding,
    flying depth pixels) are a few points each.
    """
    from scipy import ndimage

    lo = points.min(0)
    ijk = np.floor((points - lo) / voxel).astype(np.int64)
    shape = ijk.max(0) + 1
    if np.prod(shape) > 64_000_000:  # degenerate spread: the outlier step already ran, keep all
        return points
    grid = np.zeros(shape, np.bool_)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    labels, n = ndimage.label(grid, structure=np.ones((3, 3, 3)))
    if n <= 1:
        return points
    lab = labels[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    counts = np.bincount(lab, minlength=n + 1)
    counts[0] = 0
    keep = counts >= min_fraction * len(points)
    keep[counts.argmax()] = True
    return points[keep[lab]]


def clean_points(points: np.ndarray, voxel: float | None = None) -> np.ndarray:
    """Down-sample, remove outliers, keep the main clusters. ``voxel`` defaults to 1/100 of the extent."""
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points: expected non-empty (M, 3), got {points.shape}")
    if voxel is None:
        # robust extent (2nd-98th percentile) so that strays do not set the voxel size
        lo, hi = np.percentile(points, [2, 98], axis=0)
        voxel = max(float(np.max(hi - lo)) / 100.0, 1e-4)
    pts = voxel_downsample(points, voxel)
    pts = remove_outliers(pts)
    # clusters: voxels 3x coarser bridge the small holes of one view's sampling
    return main_cluster(pts, 3.0 * voxel)


def fit_normalization(points: np.ndarray, margin: float = 0.25, voxel: float | None = None) -> Normalization:
    """The cube around the cleaned points' bounding box, half side = max half extent * (1 + margin).

    Args:
        points: (M, 3) object-frame points in metres.
        margin: relative padding on each side.
        voxel: down-sampling voxel (metres); default 1/100 of the robust extent.
    """
    pts = clean_points(points, voxel)
    lo, hi = pts.min(0), pts.max(0)
    half = 0.5 * float(np.max(hi - lo)) * (1.0 + margin)
    if half <= 0:
        raise ValueError("points: all points coincide, cannot fit a normalisation")
    return Normalization(center=(lo + hi) / 2.0, scale=1.0 / half)
