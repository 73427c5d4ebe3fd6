"""Per-vertex uncertainty U (paper sec. 3.2.2): u = 0 if a build view sees the vertex, else 1.

A vertex is *seen* in a view when it projects inside the image, the view's object mask covers
its pixel, and the rasterised z-buffer there lies within a tolerance of the vertex's own depth
(nothing of the mesh is in front of it). Both tests look at the 3x3 pixel neighbourhood: a
vertex on a silhouette rim or on a face seen at a grazing angle sits between pixel centres.

The depth tolerance grows with the viewing angle: between the vertex and the nearest pixel
centre (up to about one pixel away) the surface depth changes by the pixel footprint ``z / f``
times ``tan(theta)``, theta the angle between the vertex normal and the ray (capped at 75 deg).
"""

from __future__ import annotations

import numpy as np

from ..mesh import ObjectMesh


def default_tolerance(mesh: ObjectMesh) -> float:
    """Depth tolerance (metres) of the visibility test: 2 % of the mesh radius, at least 2 mm."""
    return max(0.002, 0.02 * mesh.radius)


def _neighbourhood_any(img: np.ndarray, v: np.ndarray, u: np.ndarray, fn) -> np.ndarray:
    """For pixels (v, u): whether ``fn(value)`` holds for any pixel of the 3x3 neighbourhood."""
    h, w = img.shape
    hit = np.zeros(len(u), bool)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            vv = np.clip(v + dv, 0, h - 1)
            uu = np.clip(u + du, 0, w - 1)
            hit |= fn(img[vv, uu])
    return hit


def visible_vertices(mesh: ObjectMesh, depth: np.ndarray, K: np.ndarray, pose: np.ndarray,
                     mask: np.ndarray | None, tolerance: float, normals: np.ndarray | None = None) -> np.ndarray:
    """(V,) bool: vertices seen in one view, given the mesh's rendered z-buffer ``depth`` (H, W).

    ``normals`` (V, 3) object-frame unit vertex normals widen the tolerance at grazing angles.
    """
    R, t = pose[:3, :3], pose[:3, 3]
    pc = mesh.vertices.astype(np.float64) @ R.T + t
    z = pc[:, 2]
    tol = np.full(len(z), tolerance)
    if normals is not None:
        ray = pc / np.maximum(np.linalg.norm(pc, axis=1, keepdims=True), 1e-12)
        cos_t = np.clip(np.abs(np.einsum("ij,ij->i", normals @ R.T, ray)), np.cos(np.radians(75)), 1.0)
        tan_t = np.sqrt(1.0 - cos_t**2) / cos_t
        tol = tol + np.abs(z) / min(K[0, 0], K[1, 1]) * tan_t
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    u = np.round(K[0, 0] * pc[:, 0] / zs + K[0, 2]).astype(np.int64)
    v = np.round(K[1, 1] * pc[:, 1] / zs + K[1, 2]).astype(np.int64)
    h, w = depth.shape
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    seen = np.zeros(len(z), bool)
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        return seen
    ui, vi, zi, ti = u[idx], v[idx], z[idx], tol[idx]
    ok = _neighbourhood_any(depth, vi, ui, lambda d: (d > 0) & (np.abs(d - zi) <= ti))
    if mask is not None:
        ok &= _neighbourhood_any(mask, vi, ui, lambda m: m)
    seen[idx[ok]] = True
    return seen


def compute_uncertainty(mesh: ObjectMesh, views, rasterizer=None, tolerance: float | None = None) -> np.ndarray:
    """(V,) float32 uncertainty of ``mesh``'s vertices: 0 seen in any of ``views``, 1 unseen.

    Args:
        mesh: the model in the object frame.
        views: frames with ``K``, ``pose`` (object-to-camera) and ``mask`` (None: the whole image
            counts); only their image size is read from ``depth``.
        rasterizer: a :class:`core.raster.Rasterizer`; default ``get_rasterizer()``.
        tolerance: depth tolerance in metres at normal incidence; default :func:`default_tolerance`.
    """
    if rasterizer is None:
        from ..raster import get_rasterizer

        rasterizer = get_rasterizer()
    from .extract import vertex_normals

    tol = default_tolerance(mesh) if tolerance is None else float(tolerance)
    normals = vertex_normals(mesh.vertices, mesh.faces)
    seen = np.zeros(len(mesh.vertices), bool)
    for i, view in enumerate(views):
        if view.pose is None:
            raise ValueError(f"views[{i}]: needs a pose to test visibility")
        h, w = view.depth.shape if view.depth is not None else view.mask.shape
        K = np.asarray(view.K, np.float64)
        pose = np.asarray(view.pose, np.float64)
        out = rasterizer.render(mesh, K, pose[None], h, w, maps=())
        seen |= visible_vertices(mesh, out.depth[0], K, pose, view.mask, tol, normals)
    return np.where(seen, 0.0, 1.0).astype(np.float32)
