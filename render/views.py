"""Icosphere views of one object: RGB, depth, mask and pose per viewpoint (SPEC section 6).

Used as augmented supervision for the neural SDF in the single-image mode and as Blender-made
benchmark views. The object sits alone in front of a plain background; each camera looks at the
object's bounding-box centre from a viewpoint of ``core.se3.icosphere_viewpoints(n)``.
"""

from __future__ import annotations

import numpy as np

from ..core.se3 import icosphere_viewpoints, look_at_rotation, make_transform
from ..core.sequence import Frame
from .assets import as_textured_mesh, default_intrinsics
from .passes import render_passes
from .scene import Engine, RenderScene


def view_poses(center: np.ndarray, n: int, distance: float) -> np.ndarray:
    """(n, 4, 4) object-to-camera poses looking at ``center`` (3,) from icosphere viewpoints."""
    R = look_at_rotation(icosphere_viewpoints(n))
    t = np.array([0.0, 0.0, distance]) - R @ np.asarray(center, np.float64)
    return make_transform(R, t)


def render_views(mesh_path, n: int = 24, K: np.ndarray | None = None, width: int = 320, height: int = 240,
                 distance: float | None = None, seed: int = 0, engine: Engine = "workbench",
                 background: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list[Frame]:
    """Render ``n`` views of a mesh from an icosphere around it.

    Args:
        mesh_path: mesh file, or a ``TexturedMesh`` / ``core.mesh.ObjectMesh`` / ``trimesh.Trimesh``.
        n: number of viewpoints (12, 42, 162... are icosphere vertices; other n a Fibonacci sphere).
        K: (3, 3) intrinsics; default :func:`.assets.default_intrinsics` of the size.
        width, height: image size.
        distance: camera distance to the object centre in metres; default such that the bounding
            sphere spans 70 % of the shorter image side.
        seed: seeds the slight per-view lighting variation (light rotation and strength).
        engine: appearance engine; depth and masks are exact in every engine.
        background: linear RGB world colour.

    Returns:
        n :class:`core.sequence.Frame` (rgb (H, W, 3) uint8, depth (H, W) float32 m, mask
        (H, W) bool, pose (4, 4) object-to-camera, name ``000000``...).
    """
    if n < 1:
        raise ValueError(f"n: need at least one view, got {n}")
    mesh = as_textured_mesh(mesh_path)
    K = default_intrinsics(width, height) if K is None else np.asarray(K, np.float64)
    if distance is None:
        distance = K[0, 0] * mesh.radius / (0.35 * min(width, height))
    if distance <= mesh.radius:
        raise ValueError(f"distance: {distance:.3f} m puts the camera inside the object (radius {mesh.radius:.3f} m)")
    poses = view_poses(mesh.center, n, float(distance))
    rng = np.random.default_rng(seed)
    frames: list[Frame] = []
    with RenderScene(K, width, height, engine=engine, background=background, name="uapose_views") as rs:
        rs.add(mesh, "object", instance_id=1)
        for i, T in enumerate(poses):
            rs.set_pose("object", T)
            rs.set_lighting(rng.uniform(-0.3, 0.3), rng.uniform(0.9, 1.1))
            p = render_passes(rs)
            mask = p.mask(1)
            frames.append(Frame(rgb=p.rgb, depth=np.where(mask, p.depth, 0.0).astype(np.float32), K=K.copy(),
                                mask=mask, pose=T, name=f"{i:06d}"))
    return frames
