"""Analytic RGB-D views of a sphere and a box for the model tests (closed-form ray casting).

Independent of the rasteriser and of Blender: each pixel's ray is intersected with the shape
in closed form. Colours are a known function of the surface normal, so learnt vertex colours
can be checked against it.
"""

from __future__ import annotations

import numpy as np

from uapose.core.se3 import look_at_rotation, make_transform
from uapose.core.sequence import Frame


def intrinsics(width: int, height: int, f: float) -> np.ndarray:
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def poses_around(center: np.ndarray, directions: np.ndarray, distance: float) -> np.ndarray:
    """(N, 4, 4) object-to-camera poses of cameras at center + distance * dir, looking at center."""
    d = np.asarray(directions, np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    R = look_at_rotation(d)
    t = np.array([0.0, 0.0, distance]) - R @ np.asarray(center, np.float64)
    return make_transform(R, t)


def normal_color(n: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 colour of a surface with unit normal n: 255 * (0.5 + 0.35 n).

    Kept away from 0 and 255: a sigmoid output needs long training to reach saturation.
    """
    return np.clip(np.round(255.0 * (0.5 + 0.35 * n)), 0, 255).astype(np.uint8)


def _rays(K: np.ndarray, pose: np.ndarray, width: int, height: int):
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    pix = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3).astype(np.float64)
    d_cam = pix @ np.linalg.inv(K).T  # z-component 1: t is planar depth
    R, t = pose[:3, :3], pose[:3, 3]
    origin = -R.T @ t
    return origin, d_cam @ R  # object-frame directions (rows: R^T d)


def _frame(hit, depth, normal, K, pose, width, height, name):
    rgb = np.zeros((height * width, 3), np.uint8)
    rgb[hit] = normal_color(normal[hit])
    return Frame(rgb=rgb.reshape(height, width, 3), depth=np.where(hit, depth, 0).astype(np.float32).reshape(height, width),
                 K=K.copy(), mask=hit.reshape(height, width), pose=pose.copy(), name=name)


def render_sphere(center, radius, K, pose, width, height, name="") -> Frame:
    """Exact view of a sphere: depth (planar), mask, colour from the normal."""
    o, d = _rays(K, pose, width, height)
    oc = o - np.asarray(center, np.float64)
    a = np.einsum("ij,ij->i", d, d)
    b = 2.0 * d @ oc
    c = oc @ oc - radius**2
    disc = b * b - 4 * a * c
    hit = disc > 0
    t = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
    n = (o + t[:, None] * d - center) / radius
    return _frame(hit & (t > 0), t, n, K, pose, width, height, name)


def render_box(center, half_extent, K, pose, width, height, name="") -> Frame:
    """Exact view of an axis-aligned box (slab method): depth, mask, colour from the face normal."""
    o, d = _rays(K, pose, width, height)
    lo = np.asarray(center) - np.asarray(half_extent)
    hi = np.asarray(center) + np.asarray(half_extent)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (lo - o) * inv
        t1 = (hi - o) * inv
    tmin = np.minimum(t0, t1)
    t_near = tmin.max(1)
    t_far = np.maximum(t0, t1).min(1)
    hit = (t_far > t_near) & (t_near > 0)
    axis = tmin.argmax(1)
    n = np.zeros_like(d)
    n[np.arange(len(d)), axis] = -np.sign(d[np.arange(len(d)), axis])
    return _frame(hit, t_near, n, K, pose, width, height, name)


def box_surface_points(center, half_extent, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points uniform on the box surface (area-weighted faces)."""
    rng = np.random.default_rng(seed)
    h = np.asarray(half_extent, np.float64)
    areas = np.array([h[1] * h[2], h[0] * h[2], h[0] * h[1]]).repeat(2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = rng.uniform(-1, 1, (n, 3)) * h
    axis = face // 2
    p[np.arange(n), axis] = np.where(face % 2 == 0, -1, 1) * h[axis]
    return p + np.asarray(center)


def box_normals(points, center, half_extent) -> np.ndarray:
    """(n, 3) outward face normal of the nearest face for points on or near the box surface."""
    q = (np.asarray(points) - center) / np.asarray(half_extent)
    axis = np.abs(q).argmax(1)
    n = np.zeros_like(q)
    n[np.arange(len(q)), axis] = np.sign(q[np.arange(len(q)), axis])
    return n


# ------------------------------------------------------------------- checks of the ray caster


def test_sphere_view_depth_and_silhouette_closed_form():
    center, r, dist = np.array([0.01, -0.02, 0.03]), 0.05, 0.4
    K = intrinsics(121, 101, 200.0)
    pose = poses_around(center, np.array([[0.3, -1.0, 0.5]]), dist)[0]
    f = render_sphere(center, r, K, pose, 121, 101)
    # the centre pixel looks straight at the sphere centre: depth = distance - radius
    assert abs(f.depth[50, 60] - (dist - r)) < 1e-6
    # silhouette: a circle of angular radius asin(r / dist); its area in pixels (small-angle
    # pinhole, the projection of a sphere is an ellipse close to a circle on the axis)
    rad_px = 200.0 * np.tan(np.arcsin(r / dist))
    assert abs(f.mask.sum() / (np.pi * rad_px**2) - 1) < 0.03
    assert np.all(f.rgb[~f.mask] == 0)


def test_box_view_front_face_depth_and_colour():
    center, h = np.zeros(3), np.array([0.04, 0.025, 0.015])
    K = intrinsics(81, 61, 150.0)
    pose = poses_around(center, np.array([[0.0, 0.0, 1.0]]), 0.3)[0]  # camera above, looking down -z
    f = render_box(center, h, K, pose, 81, 61)
    assert abs(f.depth[30, 40] - (0.3 - h[2])) < 1e-6
    assert np.array_equal(f.rgb[30, 40], normal_color(np.array([0.0, 0.0, 1.0])))
    # the top face projects to a 2 h_x x 2 h_y rectangle at depth 0.3 - h_z
    z = 0.3 - h[2]
    expected = (2 * h[0] * 150 / z) * (2 * h[1] * 150 / z)
    assert abs(f.mask.sum() / expected - 1) < 0.1
