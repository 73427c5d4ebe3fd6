"""Analytic test scenes for the pose engine: ray-cast boxes and cylinders with a solid texture.

Frames are made in closed form (ray-box slabs, ray-cylinder quadratic), independently of the
rasteriser the pose engine renders with, so tests of the engine compare it against geometry it
did not produce. The matching models are tessellated meshes with the same texture as vertex
colours. The tests in this file check the two against each other (through the rasteriser),
which also guards the scenes themselves.
"""

from __future__ import annotations

import numpy as np

from uapose.core.mesh import ObjectMesh
from uapose.core.se3 import make_transform, so3_exp
from uapose.core.sequence import Frame

BOX = np.array([0.06, 0.10, 0.16])
"""Box extents (m): a cracker-box-like cuboid, centred on the origin."""
CYL_R, CYL_H = 0.034, 0.10
"""Cylinder radius and height (m): a soup-can-like cylinder, axis z, base at z = 0."""
K = np.array([[420.0, 0.0, 159.5], [0.0, 420.0, 119.5], [0.0, 0.0, 1.0]])
W, H = 320, 240


def texture(p: np.ndarray) -> np.ndarray:
    """(M, 3) uint8 colour of object-frame points (M, 3): a smooth solid texture without symmetry."""
    a = np.array([[61.0, 23.0, 37.0], [-29.0, 53.0, 17.0], [13.0, -41.0, 67.0]])
    phase = np.array([0.3, 1.9, 4.1])
    c = 0.5 + 0.4 * np.sin(p @ a.T + phase)
    return np.clip(c * 255, 0, 255).astype(np.uint8)


def cylinder_texture(p: np.ndarray) -> np.ndarray:
    """Colour of cylinder points: varies with the angle about the axis (what only texture can fix)."""
    th = np.arctan2(p[:, 1], p[:, 0])
    z = p[:, 2] / CYL_H
    c = np.stack([0.5 + 0.4 * np.sin(3 * th + 1.0 + 2 * z), 0.5 + 0.4 * np.cos(2 * th + 0.5),
                  0.5 + 0.35 * np.sin(5 * th + 2.0 * z + 0.7)], axis=1)
    return np.clip(c * 255, 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------- meshes

def box_mesh(n: int = 16) -> ObjectMesh:
    """Closed box of extents ``BOX`` (outward counter-clockwise faces), each side an n x n grid."""
    half = BOX / 2
    verts, faces = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u_ax, v_ax = [a for a in range(3) if a != axis]
            if sign < 0:
                u_ax, v_ax = v_ax, u_ax  # keep the winding outward on both sides
            g = np.linspace(-1, 1, n + 1)
            uu, vv = np.meshgrid(g, g, indexing="ij")
            p = np.zeros((n + 1, n + 1, 3))
            p[..., axis] = sign * half[axis]
            p[..., u_ax] = uu * half[u_ax]
            p[..., v_ax] = vv * half[v_ax]
            # (u, v, axis) must be right-handed for counter-clockwise outward faces
            if np.dot(np.cross(np.eye(3)[u_ax], np.eye(3)[v_ax]), np.eye(3)[axis] * sign) < 0:
                p = p.transpose(1, 0, 2)
            base = sum(len(x) for x in verts)
            verts.append(p.reshape(-1, 3))
            idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + base
            a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            faces.append(np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]))
    v = np.concatenate(verts)
    return ObjectMesh(v, np.concatenate(faces), texture(v))


def cylinder_mesh(n_theta: int = 128, n_z: int = 12) -> ObjectMesh:
    """Closed cylinder (radius ``CYL_R``, height ``CYL_H``, axis z, base at z = 0) with caps."""
    th = 2 * np.pi * np.arange(n_theta) / n_theta
    zs = np.linspace(0, CYL_H, n_z + 1)
    side = np.stack([np.repeat(np.cos(th)[None] * CYL_R, n_z + 1, 0), np.repeat(np.sin(th)[None] * CYL_R, n_z + 1, 0),
                     np.repeat(zs[:, None], n_theta, 1)], -1).reshape(-1, 3)
    idx = np.arange((n_z + 1) * n_theta).reshape(n_z + 1, n_theta)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
    faces = [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    bottom = len(side)
    top = bottom + 1
    ring0, ring1 = idx[0], idx[-1]
    faces.append(np.stack([np.full(n_theta, bottom), np.roll(ring0, -1), ring0], -1))
    faces.append(np.stack([np.full(n_theta, top), ring1, np.roll(ring1, -1)], -1))
    v = np.concatenate([side, [[0, 0, 0], [0, 0, CYL_H]]])
    return ObjectMesh(v, np.concatenate(faces), cylinder_texture(v))


# ----------------------------------------------------------------------------- ray casting

def _rays(T: np.ndarray):
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1).reshape(-1, 3)
    R, t = T[:3, :3], T[:3, 3]
    o = -R.T @ t
    return o, d_cam @ R  # object-frame origin and (unnormalised, z_cam = 1) directions


def raycast_box(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((H, W) planar depth, 0 = miss; (H, W, 3) hit points in the object frame) of the box at ``T``."""
    o, d = _rays(T)
    half = BOX / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / d
        t2 = (half - o) / d
    tn = np.nanmax(np.minimum(t1, t2), axis=1)
    tf = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tn <= tf) & (tn > 0)
    depth = np.where(hit, tn, 0.0)  # t along a direction with z_cam = 1 is the planar depth
    p = o + d * depth[:, None]
    return depth.reshape(H, W), p.reshape(H, W, 3)


def raycast_cylinder(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Same as :func:`raycast_box` for the cylinder (side and both caps)."""
    o, d = _rays(T)
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (o[0] * d[:, 0] + o[1] * d[:, 1])
    c = o[0] ** 2 + o[1] ** 2 - CYL_R**2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        ts = (-b - np.sqrt(disc)) / (2 * a)
        zs = o[2] + ts * d[:, 2]
        side = (disc >= 0) & (ts > 0) & (zs >= 0) & (zs <= CYL_H)
        best = np.where(side, ts, np.inf)
        for zc in (0.0, CYL_H):
            tc = (zc - o[2]) / d[:, 2]
            pc = o[None, :2] + tc[:, None] * d[:, :2]
            cap = (tc > 0) & (np.sum(pc**2, axis=1) <= CYL_R**2)
            best = np.where(cap & (tc < best), tc, best)
    depth = np.where(np.isfinite(best), best, 0.0)
    p = o + d * depth[:, None]
    return depth.reshape(H, W), p.reshape(H, W, 3)


def make_frame(shape: str, T: np.ndarray, background: float = 0.0, noise: float = 0.0,
               rng: np.random.Generator | None = None) -> Frame:
    """A ray-cast frame of the box or cylinder at ``T``; background depth ``background`` (0 = none)."""
    depth, p = raycast_box(T) if shape == "box" else raycast_cylinder(T)
    mask = depth > 0
    tex = texture if shape == "box" else cylinder_texture
    rgb = np.full((H, W, 3), 70, np.uint8)
    rgb[mask] = tex(p[mask])
    d = np.where(mask, depth, background)
    if noise > 0:
        d = np.where(d > 0, d + (rng or np.random.default_rng(0)).normal(0, noise, d.shape), 0.0)
    return Frame(rgb=rgb, depth=d.astype(np.float32), K=K.copy(), mask=mask, pose=T.copy(), name="000000")


def pose_at(R: np.ndarray, center_cam, center_obj) -> np.ndarray:
    """Pose with rotation R placing the object point ``center_obj`` at camera point ``center_cam``."""
    return make_transform(R, np.asarray(center_cam, float) - R @ np.asarray(center_obj, float))


def perturb(T: np.ndarray, center_obj: np.ndarray, axis, angle_deg: float, shift) -> np.ndarray:
    """``T`` rotated by ``angle_deg`` about ``axis`` (camera frame) through the object centre, then shifted."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    Rd = so3_exp(axis * np.radians(angle_deg))
    c = T[:3, :3] @ center_obj + T[:3, 3]
    out = T.copy()
    out[:3, :3] = Rd @ T[:3, :3]
    out[:3, 3] = Rd @ (T[:3, 3] - c) + c + np.asarray(shift, float)
    return out


TILTED = so3_exp(np.array([0.9, -0.5, 0.3]))
"""A generic rotation (no face-on view)."""


# ----------------------------------------------------------------------------- checks of the scenes

def _check_against_rasterizer(mesh: ObjectMesh, frame: Frame) -> None:
    from uapose.core.raster import get_rasterizer

    r = get_rasterizer().render(mesh, frame.K, frame.pose[None], H, W, maps=("rgb",))
    both = r.mask[0] & frame.mask
    assert (r.mask[0] != frame.mask).mean() < 0.01  # edges only
    # The tessellated cylinder is a polygon: its chords sit inside the circle by r (1 - cos(pi/n)).
    assert np.percentile(np.abs(r.depth[0][both] - frame.depth[both]), 99) < 2.5e-4
    diff = np.abs(r.rgb[0][both].astype(int) - frame.rgb[both].astype(int))
    assert np.median(diff) <= 3  # vertex colours approximate the solid texture


def test_box_scene_matches_its_mesh():
    T = pose_at(TILTED, [0.01, -0.01, 0.55], [0, 0, 0])
    _check_against_rasterizer(box_mesh(), make_frame("box", T))


def test_cylinder_scene_matches_its_mesh():
    T = pose_at(TILTED, [0.0, 0.01, 0.45], [0, 0, CYL_H / 2])
    _check_against_rasterizer(cylinder_mesh(), make_frame("cylinder", T))
