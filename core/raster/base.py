"""The rasteriser interface: what every backend (CPU numba today, GPU later) provides.

Callers pass per-pose intrinsics, so crops are just intrinsics: build them with
``core.camera.crop_intrinsics`` / ``object_window`` (a 160x160 crop around each hypothesis
renders with that crop's K).

Conventions every backend keeps (``tests/test_raster.py`` checks them; ``docs/rasteriser.md``):

- A face covers pixel ``(u, v)`` when the point ``(u, v)`` (pixel centres on integers, SPEC 7)
  lies inside or on its projected triangle; the nearest face wins (z-buffer). Depth is planar z.
- Colours, uncertainty and normals interpolate perspective-correctly over the visible face.
- Uncertainty map: a pixel is uncertain when the interpolated vertex uncertainty (0 seen,
  1 unseen) is >= 0.5; False outside the mask.
- Back faces: culled only where that cannot change the image (closed, consistently oriented
  meshes); other meshes render two-sided, with normals flipped towards the camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..mesh import ObjectMesh


@dataclass
class RenderOutput:
    """Renders of N poses at (H, W). Pixels where the object is absent hold 0 (face id -1)."""

    depth: np.ndarray
    """(N, H, W) float32 planar depth in metres, 0 where empty."""
    mask: np.ndarray
    """(N, H, W) bool object mask."""
    face_ids: np.ndarray
    """(N, H, W) int32 visible face per pixel, -1 where empty."""
    rgb: np.ndarray | None = None
    """(N, H, W, 3) uint8 interpolated vertex colours."""
    uncertainty: np.ndarray | None = None
    """(N, H, W) bool uncertain (unseen) pixels, inside the mask only."""
    normals: np.ndarray | None = None
    """(N, H, W, 3) float32 unit camera-frame normals facing the camera, 0 where empty."""


@runtime_checkable
class Rasterizer(Protocol):
    """Renders one mesh under many poses in one call."""

    def render(
        self,
        mesh: ObjectMesh,
        K: np.ndarray,
        poses: np.ndarray,
        height: int,
        width: int,
        maps: tuple[str, ...] = ("rgb", "uncertainty", "normals"),
    ) -> RenderOutput:
        """Render ``mesh`` at ``poses``.

        Args:
            mesh: the model.
            K: (3, 3) or (N, 3, 3) intrinsics (per-pose crops).
            poses: (N, 4, 4) object-to-camera transforms.
            height, width: output size.
            maps: which optional maps to fill in besides depth, mask and face ids.
        """
        ...


def get_rasterizer(name: str = "auto") -> Rasterizer:
    """The rasteriser backend ``name`` ("auto" = the fastest available; today "numba")."""
    if name in ("auto", "numba"):
        from .numba_backend import NumbaRasterizer

        return NumbaRasterizer()
    raise ValueError(f"unknown rasteriser backend {name!r} (available: 'numba')")
