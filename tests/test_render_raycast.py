"""An independent reference for the Blender passes: exact ray-triangle intersection.

``raycast_depth`` shoots one ray through every pixel centre (OpenCV convention, SPEC section 7)
and intersects it with the triangles (Moller-Trumbore), in numpy, with no rasterisation and no
Blender. Candidate (pixel, triangle) pairs come from each projected triangle's bounding box.
The tests in this file check the reference itself against closed forms.
"""

from __future__ import annotations

import numpy as np


def raycast_depth(vertices: np.ndarray, faces: np.ndarray, T: np.ndarray, K: np.ndarray,
                  width: int, height: int, ids: np.ndarray | None = None):
    """Planar depth and hit triangle per pixel.

    Args:
        vertices: (V, 3) object-frame vertices; faces: (F, 3).
        T: (4, 4) object-to-camera pose (OpenCV).
        K: (3, 3) intrinsics; width, height: image size.
        ids: optional (F,) int label per face (returned per pixel, -1 where no hit).

    Returns:
        depth (H, W) float64 (0 = no hit), label (H, W) int (face label or face index, -1 = none).
    """
    V = np.asarray(vertices, np.float64) @ T[:3, :3].T + T[:3, 3]
    F = np.asarray(faces, np.int64)
    tri = V[F]  # (F, 3, 3)
    front = np.all(tri[:, :, 2] > 1e-6, axis=1)
    tri, fidx = tri[front], np.nonzero(front)[0]
    uvp = tri[:, :, :2] / tri[:, :, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    u0 = np.clip(np.floor(uvp[:, :, 0].min(1)).astype(int), 0, width - 1)
    u1 = np.clip(np.ceil(uvp[:, :, 0].max(1)).astype(int), 0, width - 1)
    v0 = np.clip(np.floor(uvp[:, :, 1].min(1)).astype(int), 0, height - 1)
    v1 = np.clip(np.ceil(uvp[:, :, 1].max(1)).astype(int), 0, height - 1)
    inside = (uvp[:, :, 0].max(1) >= 0) & (uvp[:, :, 0].min(1) <= width - 1) & \
             (uvp[:, :, 1].max(1) >= 0) & (uvp[:, :, 1].min(1) <= height - 1)
    nu, nv = (u1 - u0 + 1) * inside, (v1 - v0 + 1) * inside
    counts = nu * nv
    t_idx = np.repeat(np.arange(len(tri)), counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    pu = u0[t_idx] + offs % np.maximum(nu[t_idx], 1)
    pv = v0[t_idx] + offs // np.maximum(nu[t_idx], 1)
    d = np.stack([(pu - K[0, 2]) / K[0, 0], (pv - K[1, 2]) / K[1, 1], np.ones(len(pu))], 1)
    a, b, c = tri[t_idx, 0], tri[t_idx, 1], tri[t_idx, 2]
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-15
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = -a  # ray origin is the camera centre
    bu = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    bv = np.einsum("ij,ij->i", d, q) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv  # d has z = 1, so t is the planar depth
    hit = ok & (bu >= 0) & (bv >= 0) & (bu + bv <= 1) & (t > 0)
    pix = (pv * width + pu)[hit]
    t, tri_hit = t[hit], t_idx[hit]
    depth = np.full(width * height, np.inf)
    np.minimum.at(depth, pix, t)
    label = np.full(width * height, -1, np.int64)
    nearest = t <= depth[pix]
    labels = fidx[tri_hit] if ids is None else np.asarray(ids)[fidx[tri_hit]]
    label[pix[nearest]] = labels[nearest]
    depth[~np.isfinite(depth)] = 0.0
    return depth.reshape(height, width), label.reshape(height, width)


def test_raycast_plane_closed_form():
    # A plane z = 0.5 + 0.1 x (camera frame) seen head-on: depth at pixel u is 0.5 / (1 - 0.1 (u - cx) / fx).
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    xs, ys = np.meshgrid(np.linspace(-2, 2, 5), np.linspace(-2, 2, 5))
    V = np.stack([xs.ravel(), ys.ravel(), 0.5 + 0.1 * xs.ravel()], 1)
    F = []
    for i in range(4):
        for j in range(4):
            a = i * 5 + j
            F += [[a, a + 1, a + 5], [a + 1, a + 6, a + 5]]
    depth, label = raycast_depth(V, np.array(F), np.eye(4), K, 64, 48)
    u = np.arange(64)
    expected = 0.5 / (1 - 0.1 * (u - 31.5) / 100.0)
    assert np.all(label >= 0)
    np.testing.assert_allclose(depth, np.broadcast_to(expected, (48, 64)), rtol=1e-12)


def test_raycast_sphere_silhouette_and_depth():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.1)
    K = np.array([[200.0, 0, 39.5], [0, 200.0, 29.5], [0, 0, 1]])
    T = np.eye(4)
    T[2, 3] = 1.0
    depth, _ = raycast_depth(sphere.vertices, sphere.faces, T, K, 80, 60)
    u, v = np.meshgrid(np.arange(80), np.arange(60))
    x, y = (u - 39.5) / 200.0, (v - 29.5) / 200.0
    # Ray (x, y, 1) t meets |p - (0,0,1)| = 0.1: t^2 (x^2+y^2+1) - 2 t + 0.99 = 0.
    a = x**2 + y**2 + 1
    disc = 1 - a * 0.99
    hit = disc > 0
    t = (1 - np.sqrt(np.where(hit, disc, 0))) / a
    inner = disc > 0.004  # away from the silhouette the tessellation error is below 1 mm
    assert np.all(depth[inner] > 0)
    assert np.abs(depth[inner] - t[inner]).max() < 1e-3
    assert np.all(depth[disc < -0.002] == 0)
