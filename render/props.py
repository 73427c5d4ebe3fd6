"""Procedural scene props: table, gripper-like occluder (robot), hand-like occluder (hand).

All props are plain trimesh geometry turned into :class:`~.assets.TexturedMesh`, built in the
frame they attach to: the table in the world (top at z = 0), the gripper and the hand in the
held object's frame, sized from its bounding box, so they move rigidly with the object.
"""

from __future__ import annotations

import numpy as np

from .assets import TexturedMesh, solid_mesh

GRIPPER_COLOR = (0.08, 0.08, 0.09)
"""Linear RGB of the gripper (dark anodised metal)."""
SKIN_COLOR = (0.62, 0.36, 0.25)
"""Linear RGB of the hand."""


def _concat(parts: list) -> "object":
    import trimesh

    return trimesh.util.concatenate(parts)


def _box(extents, center) -> "object":
    import trimesh

    return trimesh.creation.box(extents=extents, transform=_translation(center))


def _translation(t) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


def table(size: float = 1.6, seed: int = 0, texture_size: int = 512) -> TexturedMesh:
    """A square table top at z = 0 (world), ``size`` metres wide, with a procedural wood texture."""
    rng = np.random.default_rng(seed)
    s = size / 2
    V = np.array([[-s, -s, 0.0], [s, -s, 0.0], [s, s, 0.0], [-s, s, 0.0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    uv_v = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    n = texture_size
    y, x = np.mgrid[0:n, 0:n] / n
    warp = sum(rng.uniform(0.01, 0.03) * np.sin(2 * np.pi * (k * y + rng.uniform())) for k in (1, 2, 3))
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (38 * (x + warp)) + 3 * np.sin(2 * np.pi * 2 * y))
    fine = rng.normal(0, 1, (n, n)).cumsum(axis=0)
    fine = (fine - fine.mean()) / (fine.std() + 1e-9)
    base = np.array([150, 105, 65], np.float64)
    tex = base * (0.8 + 0.18 * grain[..., None]) + 6 * fine[..., None]
    tex = np.clip(tex, 0, 255).astype(np.uint8)
    return TexturedMesh(V, F, uv_v[F], tex, name="table")


def gripper(extent: np.ndarray, center: np.ndarray) -> TexturedMesh:
    """A two-finger parallel gripper holding an object of bounding box ``extent`` (3,) about ``center``.

    The fingers close along the object's shorter horizontal axis, high on the object (80 % of its
    height), the palm sits behind it and a short wrist link runs up and away, so the gripper occludes
    the object's upper part from most viewpoints.
    """
    e = np.asarray(extent, np.float64)
    c = np.asarray(center, np.float64)
    close = 0 if e[0] <= e[1] else 1  # fingers press on +-close axis
    app = 1 - close  # the gripper approaches along this axis
    z = c[2] + 0.3 * e[2]
    finger_len = 0.55 * e[app] + 0.015
    fh, ft = 0.028, 0.009  # finger height and thickness
    parts = []
    for side in (-1, 1):
        ext = np.zeros(3)
        ext[close], ext[app], ext[2] = ft, finger_len, fh
        pos = c.copy()
        pos[close] += side * (e[close] / 2 + ft / 2 + 0.002)
        pos[app] = c[app] + e[app] / 2 - finger_len / 2 + 0.02
        pos[2] = z
        parts.append(_box(ext, pos))
    palm_ext = np.zeros(3)
    palm_ext[close], palm_ext[app], palm_ext[2] = e[close] + 2 * ft + 0.02, 0.03, 0.045
    palm = c.copy()
    palm[app] = c[app] + e[app] / 2 + 0.02 + 0.015
    palm[2] = z
    parts.append(_box(palm_ext, palm))
    # Wrist link: a short box from the palm, up and away from the object.
    import trimesh

    arm = trimesh.creation.box(extents=[0.035, 0.035, 0.09])
    direction = np.zeros(3)
    direction[app] = 1.0
    direction[2] = 1.2
    direction /= np.linalg.norm(direction)
    R = trimesh.geometry.align_vectors([0, 0, 1], direction)
    R[:3, 3] = palm + direction * (0.045 + 0.015)
    arm.apply_transform(R)
    parts.append(arm)
    return solid_mesh(_concat(parts), GRIPPER_COLOR, "gripper")


def hand(extent: np.ndarray, center: np.ndarray) -> TexturedMesh:
    """A hand-like occluder holding an object: a palm on its back (+y), three fingers wrapping
    over its front (-y) at different heights, a thumb on the other side and a forearm."""
    import trimesh

    e = np.asarray(extent, np.float64)
    c = np.asarray(center, np.float64)
    parts = []
    palm = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    palm.apply_scale([max(0.035, 0.35 * e[0]), 0.015, 0.04])
    palm.apply_translation(c + [0.0, e[1] / 2 + 0.018, -0.05 * e[2]])
    parts.append(palm)
    r = 0.008
    heights = c[2] + e[2] * np.array([0.1, -0.05, -0.2])
    lengths = np.array([0.7, 0.8, 0.6]) * (e[0] + 0.02)
    for k, (zk, lk) in enumerate(zip(heights, lengths)):
        # A finger runs along x across the front face, from the +x side, curling round the object.
        f = trimesh.creation.capsule(height=lk, radius=r, count=[8, 8])
        f.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], [1, 0, 0]))
        f.apply_translation([c[0] + e[0] / 2 - lk / 2 + 0.01, c[1] - e[1] / 2 - r - 0.002, zk])
        parts.append(f)
        side = trimesh.creation.capsule(height=e[1], radius=r, count=[8, 8])
        side.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], [0, 1, 0]))
        side.apply_translation([c[0] + e[0] / 2 + r + 0.002, c[1], zk])
        parts.append(side)
    thumb = trimesh.creation.capsule(height=0.7 * e[1] + 0.02, radius=0.011, count=[8, 8])
    thumb.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], [0, 1, 0]))
    thumb.apply_translation([c[0] - e[0] / 2 - 0.013, c[1] - 0.1 * e[1], c[2] + 0.05 * e[2]])
    parts.append(thumb)
    arm = trimesh.creation.capsule(height=0.3, radius=0.03, count=[12, 12])
    arm.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], [0.3, 1.0, -0.6]))
    d = np.array([0.3, 1.0, -0.6]) / np.linalg.norm([0.3, 1.0, -0.6])
    arm.apply_translation(c + [0.0, e[1] / 2 + 0.03, -0.05 * e[2]] + d * 0.17)
    parts.append(arm)
    return solid_mesh(_concat(parts), SKIN_COLOR, "hand")
