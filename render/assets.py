"""Textured meshes as plain arrays, ready to become Blender meshes (no bpy here).

A mesh file (OBJ + MTL + texture, PLY, GLB/glTF) is read with trimesh in its own units (metres
for the YCB scans) and kept as vertices, faces, per-corner UVs and one RGB texture. Meshes with
vertex or face colours and no texture get a per-face colour atlas (one texel per face, sampled
with closest interpolation), so every object renders through the same textured path. Building
the Blender mesh from these arrays (instead of Blender's importers, which convert axes) keeps the
Blender object frame identical to the file's frame, which the ray-cast tests rely on.

Textures are downscaled once per process (``max_texture``) and cached: the YCB scans come with
4096 x 4096 maps, which cost seconds to upload to the software GPU and gain nothing at 640 x 480.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class TexturedMesh:
    """A triangle mesh with one texture, in the file's object frame."""

    vertices: np.ndarray
    """(V, 3) float32 positions."""
    faces: np.ndarray
    """(F, 3) int32 vertex indices."""
    uv: np.ndarray | None
    """(F, 3, 2) float32 texture coordinates per face corner (OpenGL convention, v up), or None."""
    texture: np.ndarray | None
    """(h, w, 3) uint8 RGB texture, top row first, or None."""
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)
    """Linear RGB base colour used when there is no texture."""
    name: str = "mesh"
    closest: bool = False
    """Sample the texture without interpolation (colour atlases)."""

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"{self.name}: vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"{self.name}: faces must be (F, 3), got {self.faces.shape}")
        if self.uv is not None:
            self.uv = np.ascontiguousarray(self.uv, dtype=np.float32).reshape(len(self.faces), 3, 2)

    def to_trimesh(self):
        """The geometry as a ``trimesh.Trimesh`` (no texture), e.g. for ray casting."""
        import trimesh

        return trimesh.Trimesh(self.vertices.astype(np.float64), self.faces, process=False)

    @property
    def extent(self) -> np.ndarray:
        return (self.vertices.max(0) - self.vertices.min(0)).astype(np.float64)

    @property
    def center(self) -> np.ndarray:
        return ((self.vertices.max(0) + self.vertices.min(0)) / 2).astype(np.float64)

    @property
    def radius(self) -> float:
        """Bounding-sphere radius about the bounding-box centre."""
        return float(np.linalg.norm(self.vertices - self.center, axis=1).max())


_CACHE: dict[tuple, TexturedMesh] = {}


def _downscale(texture: np.ndarray, max_texture: int) -> np.ndarray:
    import cv2

    h, w = texture.shape[:2]
    if max_texture and max(h, w) > max_texture:
        s = max_texture / max(h, w)
        texture = cv2.resize(texture, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(texture)


def _face_colour_atlas(face_colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One texel per face: (F, 3) uint8 colours -> texture (s, s, 3), uv (F, 3, 2)."""
    n = len(face_colors)
    side = max(1, int(np.ceil(np.sqrt(n))))
    tex = np.zeros((side * side, 3), np.uint8)
    tex[:n] = face_colors[:, :3]
    tex = tex.reshape(side, side, 3)
    idx = np.arange(n)
    row, col = idx // side, idx % side
    u = (col + 0.5) / side
    v = 1.0 - (row + 0.5) / side  # texture row 0 is the top, v = 1
    uv = np.repeat(np.stack([u, v], 1)[:, None, :], 3, axis=1)
    return tex, uv.astype(np.float32)


def load_textured_mesh(path: str | Path, max_texture: int = 1024, scale: float = 1.0) -> TexturedMesh:
    """Read a mesh file as a :class:`TexturedMesh` (cached per path, size, mtime and options).

    Args:
        path: OBJ (with its MTL and texture), PLY, GLB or glTF file.
        max_texture: longest texture side kept (0 keeps the original).
        scale: factor applied to the vertices (1 for files in metres).
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns, int(max_texture), float(scale))
    if key in _CACHE:
        return _CACHE[key]
    loaded = trimesh.load(path, process=False, force="mesh")
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{path}: no triangle mesh in the file")
    V = np.asarray(loaded.vertices, np.float64) * scale
    F = np.asarray(loaded.faces, np.int32)
    uv = texture = None
    closest = False
    visual = loaded.visual
    image = None
    if getattr(visual, "kind", None) == "texture" and getattr(visual, "uv", None) is not None:
        material = visual.material
        image = getattr(material, "image", None) or getattr(material, "baseColorTexture", None)
    if image is not None:
        texture = _downscale(np.asarray(image.convert("RGB")), max_texture)
        uvs = np.asarray(visual.uv, np.float64)
        uv = uvs[F]
    else:
        colors = None
        if getattr(visual, "kind", None) == "texture":
            visual = visual.to_color()
        if getattr(visual, "kind", None) == "vertex":
            vc = np.asarray(visual.vertex_colors, np.float64)[:, :3]
            colors = vc[F].mean(axis=1)
        elif getattr(visual, "kind", None) == "face":
            colors = np.asarray(visual.face_colors, np.float64)[:, :3]
        if colors is not None:
            texture, uv = _face_colour_atlas(np.round(colors).astype(np.uint8))
            closest = True
    mesh = TexturedMesh(V, F, uv, texture, name=path.stem, closest=closest)
    _CACHE[key] = mesh
    return mesh


def solid_mesh(tm, color: tuple[float, float, float], name: str) -> TexturedMesh:
    """A ``trimesh.Trimesh`` as an untextured :class:`TexturedMesh` of one linear RGB colour."""
    return TexturedMesh(np.asarray(tm.vertices), np.asarray(tm.faces), None, None, color=tuple(color), name=name)


def as_textured_mesh(mesh, max_texture: int = 1024) -> TexturedMesh:
    """Accept a path, a :class:`TexturedMesh`, a ``core.mesh.ObjectMesh`` or a ``trimesh.Trimesh``."""
    if isinstance(mesh, TexturedMesh):
        return mesh
    if isinstance(mesh, (str, Path)):
        return load_textured_mesh(mesh, max_texture=max_texture)
    vertices = getattr(mesh, "vertices", None)
    faces = getattr(mesh, "faces", None)
    if vertices is None or faces is None:
        raise TypeError(f"mesh: expected a path, TexturedMesh, ObjectMesh or trimesh.Trimesh, got {type(mesh).__name__}")
    F = np.asarray(faces, np.int64)
    colors = getattr(mesh, "colors", None)  # ObjectMesh
    if colors is None and getattr(getattr(mesh, "visual", None), "kind", None) == "vertex":
        colors = np.asarray(mesh.visual.vertex_colors)[:, :3]
    if colors is None:
        return TexturedMesh(np.asarray(vertices), F, None, None, name="mesh")
    face_colors = np.round(np.asarray(colors, np.float64)[F].mean(axis=1)).astype(np.uint8)
    texture, uv = _face_colour_atlas(face_colors)
    return TexturedMesh(np.asarray(vertices), F, uv, texture, name="mesh", closest=True)


def default_intrinsics(width: int, height: int) -> np.ndarray:
    """(3, 3) Kinect-like intrinsics for an image size: fx = fy = 0.96 W (615 px at 640 x 480),
    principal point at the image centre."""
    f = 0.96 * width
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
