"""Inspection renders: pose hypotheses of a model drawn over a test image as contours.

Each pose is rendered on its own (Workbench geometry pass, exact masks), its silhouette traced
with OpenCV and drawn over the image; optionally the silhouette is tinted too. Used by the
add-on and in reports to compare estimates with the image.
"""

from __future__ import annotations

import numpy as np

from .assets import as_textured_mesh
from .passes import render_geometry
from .scene import RenderScene

PALETTE = [(0, 255, 0), (255, 64, 64), (64, 160, 255), (255, 200, 0), (255, 0, 255), (0, 255, 255)]
"""Default contour colours (RGB); the first pose is green."""


def render_masks(mesh, poses: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, H, W) bool silhouettes of ``mesh`` at ``poses`` (N, 4, 4) object-to-camera."""
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    mesh = as_textured_mesh(mesh)
    out = np.zeros((len(poses), height, width), bool)
    with RenderScene(K, width, height, name="uapose_overlay") as rs:
        rs.add(mesh, "object", instance_id=1)
        for i, T in enumerate(poses):
            rs.set_pose("object", T)
            _, inst = render_geometry(rs)
            out[i] = inst == 1
    return out


def overlay_poses(image: np.ndarray, mesh, poses: np.ndarray, K: np.ndarray,
                  colors: list[tuple[int, int, int]] | None = None, thickness: int = 2,
                  fill_alpha: float = 0.0) -> np.ndarray:
    """Draw the silhouette contours of ``mesh`` at each pose over ``image``.

    Args:
        image: (H, W, 3) uint8 RGB (or (H, W) grey) test image.
        mesh: mesh file, ``TexturedMesh``, ``core.mesh.ObjectMesh`` or ``trimesh.Trimesh``.
        poses: (N, 4, 4) or (4, 4) object-to-camera hypotheses.
        K: (3, 3) intrinsics of ``image``.
        colors: RGB colour per pose (cycled); default :data:`PALETTE`.
        thickness: contour width in pixels.
        fill_alpha: 0..1 tint of the silhouette interior in the pose's colour.

    Returns:
        (H, W, 3) uint8 RGB image.
    """
    import cv2

    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image: expected (H, W, 3) or (H, W), got {np.asarray(image).shape}")
    out = img.astype(np.uint8).copy()
    h, w = out.shape[:2]
    colors = colors or PALETTE
    masks = render_masks(mesh, poses, K, w, h)
    for i, m in enumerate(masks):
        c = colors[i % len(colors)]
        if fill_alpha > 0:
            out[m] = ((1 - fill_alpha) * out[m] + fill_alpha * np.array(c)).astype(np.uint8)
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, tuple(int(x) for x in c), thickness)
    return out
