"""Render passes of a :class:`~.scene.RenderScene` as numpy arrays.

Two renders per image:

- **appearance** (:func:`render_rgb`): the chosen engine (Workbench studio lighting with the
  objects' textures, or Cycles / EEVEE with area lights), 8-bit sRGB PNG. Workbench's own FXAA
  costs more than the rest of the render on llvmpipe (0.15 s of 0.22 s at 640 x 480), so by
  default (``RenderScene.aa = "edges"``) Workbench renders without anti-aliasing and
  :func:`smooth_edges` blends the pixels on instance boundaries, which the exact geometry pass
  gives for free; ``aa = "fxaa"`` uses Blender's FXAA, ``"off"`` neither.
- **geometry** (:func:`render_geometry`): always Workbench with flat lighting, each object in
  its flat instance colour, no anti-aliasing and a transparent film, written as an uncompressed
  32-bit multilayer EXR with the Depth pass. Workbench's Depth is planar z; instance ids come from
  the flat colours, so masks are exact (one object per pixel, no blending).

In background mode Blender does not expose the Render Result's pixels, so both passes go
through files in the scene's temporary folder (``write_still``), read back with OpenCV and
:func:`.exr.read_exr`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .exr import read_exr
from .scene import ENGINES, RenderScene, decode_instances

BACKGROUND_DEPTH = 1e9  # Workbench writes 1e10 where no surface is hit


@dataclass
class Passes:
    """What one view renders to."""

    rgb: np.ndarray | None
    """(H, W, 3) uint8 sRGB, or None when not rendered."""
    depth: np.ndarray
    """(H, W) float32 planar depth in metres, 0 where no surface."""
    instances: np.ndarray
    """(H, W) int16 instance id of the visible surface (0 = background)."""

    def mask(self, instance_id: int) -> np.ndarray:
        """(H, W) bool visible pixels of one instance."""
        return self.instances == instance_id


def _render(rs: RenderScene) -> None:
    import bpy

    bpy.ops.render.render(write_still=True, scene=rs.scene.name)


def render_rgb(rs: RenderScene) -> np.ndarray:
    """(H, W, 3) uint8 appearance render with the scene's engine, light and intensity."""
    import cv2

    sc = rs.scene
    sc.render.engine = ENGINES[rs.engine]
    sc.render.film_transparent = False
    if rs.engine == "workbench":
        sh = sc.display.shading
        sh.light = "STUDIO"
        sh.color_type = "TEXTURE"
        sh.studiolight_intensity = rs.intensity
        sc.display.render_aa = "FXAA" if rs.aa == "fxaa" else "OFF"
    s = sc.render.image_settings
    s.media_type = "IMAGE"
    s.file_format = "PNG"
    s.color_mode = "RGB"
    s.color_depth = "8"
    s.compression = 0
    path = rs.tmp / "rgb.png"
    sc.render.filepath = str(path)
    _render(rs)
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise RuntimeError(f"Blender wrote no readable image to {path}")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def render_geometry(rs: RenderScene) -> tuple[np.ndarray, np.ndarray]:
    """Planar depth (H, W) float32 (0 = none) and instance ids (H, W) int16 (0 = background)."""
    sc = rs.scene
    sc.render.engine = ENGINES["workbench"]
    sc.render.film_transparent = True
    sh = sc.display.shading
    sh.light = "FLAT"
    sh.color_type = "OBJECT"
    sc.display.render_aa = "OFF"
    s = sc.render.image_settings
    s.media_type = "MULTI_LAYER_IMAGE"
    s.file_format = "OPEN_EXR_MULTILAYER"
    s.color_depth = "32"
    s.exr_codec = "NONE"
    s.use_exr_interleave = True
    path = rs.tmp / "geometry.exr"
    sc.render.filepath = str(path)
    _render(rs)
    channels = read_exr(path)
    layer = sc.view_layers[0].name
    try:
        rgba = np.stack([channels[f"{layer}.Combined.{c}"] for c in "RGBA"], axis=-1)
        z = channels[f"{layer}.Depth.Z"]
    except KeyError as e:
        raise RuntimeError(f"{path}: pass {e} missing (channels: {sorted(channels)})") from None
    instances = decode_instances(rgba)
    depth = np.where((z < BACKGROUND_DEPTH) & (instances > 0), z, 0.0).astype(np.float32)
    return depth, instances


def smooth_edges(rgb: np.ndarray, instances: np.ndarray) -> np.ndarray:
    """Anti-alias silhouettes: pixels next to a change of instance id get the 3 x 3 Gaussian
    blur of the image (the inside of each object is left untouched)."""
    import cv2

    k = np.ones((3, 3), np.uint8)
    ids = instances.astype(np.uint8)
    edge = cv2.dilate(ids, k) != cv2.erode(ids, k)
    blurred = cv2.GaussianBlur(rgb, (3, 3), 0)
    out = rgb.copy()
    out[edge] = blurred[edge]
    return out


def render_passes(rs: RenderScene, rgb: bool = True) -> Passes:
    """Render the appearance (when ``rgb``) and geometry passes of the scene's current state."""
    image = render_rgb(rs) if rgb else None
    depth, instances = render_geometry(rs)
    if image is not None and rs.engine == "workbench" and rs.aa == "edges":
        image = smooth_edges(image, instances)
    return Passes(image, depth, instances)
