"""The explicit half of the hybrid model: a triangle mesh with vertex colours and uncertainty.

``u = 0`` marks a vertex seen in a view the model was built from, ``u = 1`` an unseen one
(SPEC section 2). Saved as PLY with vertex colours and a float ``uncertainty`` vertex property,
which trimesh and Blender both read.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

_DATA_FIELDS = frozenset(("vertices", "faces", "colors", "uncertainty"))
_VERSIONS = itertools.count(1)


@dataclass
class ObjectMesh:
    """A triangle mesh in the object frame (metres) with per-vertex colour and uncertainty.

    :attr:`version` identifies the mesh's content within the process: it changes whenever one of the four
    arrays is assigned, and the caches of what is derived from a mesh (the rasteriser's prepared arrays, the
    pose engine's model arrays, :attr:`center` and :attr:`radius`) key on it instead of hashing the arrays at
    every render. An array edited in place (``mesh.uncertainty[:] = 0``) must be followed by
    :meth:`changed`; assigning a new array (``mesh.uncertainty = u``) needs nothing.
    """

    vertices: np.ndarray
    """(V, 3) float32 positions in metres."""
    faces: np.ndarray
    """(F, 3) int32 vertex indices, counter-clockwise seen from outside."""
    colors: np.ndarray = field(default=None)  # type: ignore[assignment]
    """(V, 3) uint8 RGB; mid grey when not given."""
    uncertainty: np.ndarray = field(default=None)  # type: ignore[assignment]
    """(V,) float32, 0 = seen, 1 = unseen; all seen when not given."""

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"vertices: expected (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"faces: expected (F, 3), got {self.faces.shape}")
        n = len(self.vertices)
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= n):
            raise ValueError(f"faces: indices must lie in [0, {n}), got [{self.faces.min()}, {self.faces.max()}]")
        if self.colors is None:
            self.colors = np.full((n, 3), 128, np.uint8)
        self.colors = np.ascontiguousarray(np.asarray(self.colors)[:, :3], dtype=np.uint8)
        if self.uncertainty is None:
            self.uncertainty = np.zeros(n, np.float32)
        self.uncertainty = np.ascontiguousarray(self.uncertainty, dtype=np.float32).reshape(-1)
        if len(self.colors) != n or len(self.uncertainty) != n:
            raise ValueError(
                f"colors {self.colors.shape} / uncertainty {self.uncertainty.shape} do not match {n} vertices")

    def __setattr__(self, name: str, value) -> None:
        object.__setattr__(self, name, value)
        if name in _DATA_FIELDS:
            self.changed()

    def changed(self) -> None:
        """Give the mesh a new :attr:`version` (call it after editing one of its arrays in place)."""
        object.__setattr__(self, "_version", next(_VERSIONS))
        object.__setattr__(self, "_derived", {})

    @property
    def version(self) -> int:
        """Unique in this process to the mesh and its content (see the class docstring); never reused."""
        return self._version

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("_version", "_derived")}

    def __setstate__(self, state: dict) -> None:
        # A copy or an unpickled mesh (another process's counter) gets a version of its own.
        self.__dict__.update(state)
        self.changed()

    def derived(self, key: str, make):
        """``make(self)``, computed once per :attr:`version` and kept under ``key``."""
        d = self._derived
        if key not in d:
            d[key] = make(self)
        return d[key]

    @property
    def radius(self) -> float:
        """Bounding-sphere radius about the bounding-box centre (metres)."""
        return self.derived("radius", _radius)

    @property
    def center(self) -> np.ndarray:
        """(3,) bounding-box centre."""
        return self.derived("center", _center).copy()

    @property
    def seen_fraction(self) -> float:
        """Fraction of vertices marked seen."""
        return float(np.mean(self.uncertainty < 0.5)) if len(self.uncertainty) else 0.0

    def to_trimesh(self):
        import trimesh

        m = trimesh.Trimesh(self.vertices, self.faces, process=False)
        m.visual.vertex_colors = np.concatenate([self.colors, np.full((len(self.colors), 1), 255, np.uint8)], 1)
        m.vertex_attributes["uncertainty"] = self.uncertainty
        return m

    def save_ply(self, path: str | Path) -> Path:
        """Write a binary PLY with colours and the ``uncertainty`` vertex property (the layout of ``_PLY_VERTEX``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        vertex = np.empty(len(self.vertices), _PLY_VERTEX)
        for k, axis in enumerate("xyz"):
            vertex[axis] = self.vertices[:, k]
        for k, channel in enumerate(("red", "green", "blue")):
            vertex[channel] = self.colors[:, k]
        vertex["alpha"] = 255
        vertex["uncertainty"] = self.uncertainty
        face = np.empty(len(self.faces), _PLY_FACE)
        face["n"] = 3
        face["vertex_indices"] = self.faces
        with open(path, "wb") as f:
            f.write(_ply_header(len(vertex), len(face)))
            f.write(vertex.tobytes())
            f.write(face.tobytes())
        return path

    @classmethod
    def from_trimesh(cls, mesh, uncertainty: np.ndarray | None = None) -> "ObjectMesh":
        """From a ``trimesh.Trimesh`` (vertex colours, or texture colours sampled per vertex)."""
        visual = mesh.visual
        texture = getattr(visual, "kind", None) == "texture"
        colors = _texture_colors(visual) if texture else None
        if colors is None:  # vertex or face colours, or a texture that is not a plain RGB image (trimesh samples it)
            colors = _visual_colors(visual.to_color() if texture else visual, mesh.faces, len(mesh.vertices))
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces), colors, uncertainty)


def simplified(mesh: ObjectMesh, max_faces: int) -> ObjectMesh:
    """``mesh`` with at most about ``max_faces`` faces (quadric edge collapse), for renders too coarse to show more.

    Each kept vertex takes the mean colour and uncertainty of the vertices collapsed into it. ``mesh`` itself
    when it has no more faces than that. Computed once per mesh version (:meth:`ObjectMesh.derived`).
    """
    if max_faces < 1:
        raise ValueError(f"max_faces: must be >= 1, got {max_faces}")
    if len(mesh.faces) <= max_faces:
        return mesh
    return mesh.derived(f"simplified:{max_faces}", lambda m: _simplify(m, max_faces))


def _simplify(mesh: ObjectMesh, max_faces: int) -> ObjectMesh:
    import fast_simplification

    reduction = 1.0 - max_faces / len(mesh.faces)
    _, _, collapses = fast_simplification.simplify(mesh.vertices, mesh.faces, reduction, return_collapses=True)
    # Replaying the collapses gives the same mesh plus where each input vertex went.
    vertices, faces, into = fast_simplification.replay_simplification(mesh.vertices, mesh.faces, collapses)
    n = len(vertices)
    used = into >= 0  # a vertex in no face goes nowhere (-1)
    into = into[used]
    count = np.maximum(np.bincount(into, minlength=n), 1).astype(np.float64)
    colors = np.stack([np.bincount(into, mesh.colors[used, k], n) for k in range(3)], 1) / count[:, None]
    uncertainty = np.bincount(into, mesh.uncertainty[used], n) / count
    return ObjectMesh(vertices, faces, np.rint(colors).clip(0, 255).astype(np.uint8), uncertainty)


# The one PLY layout this project writes (trimesh's export of ``to_trimesh()``, which Blender and the add-on read):
# binary little-endian, float x y z, uchar red green blue alpha, float uncertainty; faces as uchar-counted int
# triangles. Written and read here with numpy: importing trimesh for it cost 0.7 s of every run (docs/speed.md).
_PLY_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                        ("alpha", "u1"), ("uncertainty", "<f4")])
_PLY_FACE = np.dtype([("n", "u1"), ("vertex_indices", "<i4", (3,))])
_PLY_TYPES = {"<f4": "float", "u1": "uchar"}


def _ply_header(n_vertices: int, n_faces: int) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0", "comment written by uapose (core/mesh.py)",
             f"element vertex {n_vertices}"]
    lines += [f"property {_PLY_TYPES[_PLY_VERTEX[name].str.replace('|', '')]} {name}" for name in _PLY_VERTEX.names]
    lines += [f"element face {n_faces}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(lines) + "\n").encode("ascii")


def _read_own_ply(path: Path) -> "ObjectMesh | None":
    """The mesh of a PLY in this project's layout (see ``_PLY_VERTEX``); None for any other file (trimesh reads it)."""
    with open(path, "rb") as f:
        head = f.read(1024)
        end = head.find(b"end_header\n")
        if not head.startswith(b"ply\n") or end < 0:
            return None
        lines = [ln for ln in head[:end].decode("ascii", "replace").split("\n") if ln and not ln.startswith("comment")]
        counts = [ln.split()[2] for ln in lines if ln.startswith("element ")]
        if len(counts) != 2 or not all(c.isdigit() for c in counts):
            return None
        nv, nf = int(counts[0]), int(counts[1])
        expected = [ln for ln in _ply_header(nv, nf).decode("ascii").split("\n") if ln and not ln.startswith("comment")]
        if lines + ["end_header"] != expected:
            return None
        f.seek(end + len(b"end_header\n"))
        body = f.read()
    if len(body) != nv * _PLY_VERTEX.itemsize + nf * _PLY_FACE.itemsize:
        return None
    vertex = np.frombuffer(body, _PLY_VERTEX, count=nv)
    face = np.frombuffer(body, _PLY_FACE, count=nf, offset=nv * _PLY_VERTEX.itemsize)
    if nf and not np.all(face["n"] == 3):
        return None
    return ObjectMesh(np.stack([vertex["x"], vertex["y"], vertex["z"]], 1), face["vertex_indices"],
                      np.stack([vertex["red"], vertex["green"], vertex["blue"]], 1), vertex["uncertainty"])


def _visual_colors(visual, faces: np.ndarray, n_vertices: int) -> np.ndarray | None:
    """(V, 3) uint8 vertex colours of a trimesh colour visual: its vertex colours, or face colours averaged over
    each vertex's faces; None when it has neither."""
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        return np.asarray(visual.vertex_colors)[:, :3]
    if kind != "face":
        return None
    colors = np.asarray(visual.face_colors)[:, :3]
    per_vertex = np.zeros((n_vertices, 3))
    count = np.zeros(n_vertices)
    for k in range(3):
        np.add.at(per_vertex, faces[:, k], colors)
        np.add.at(count, faces[:, k], 1)
    return (per_vertex / np.maximum(count, 1)[:, None]).astype(np.uint8)


def _texture_colors(visual) -> np.ndarray | None:
    """(V, 3) uint8 texture colour at each vertex's UV, as trimesh's ``TextureVisuals.to_color()`` samples it (nearest
    texel), for a plain image texture in RGB; None for anything else (the caller asks trimesh).

    trimesh converts the whole image to RGBA and copies it first: for the 4096 x 4096 YCB textures that put 245 MiB
    on the peak memory of ``run --model``; this reads the RGB texels in place (docs/speed.md).
    """
    image = getattr(getattr(visual, "material", None), "image", None)
    uv = getattr(visual, "uv", None)
    if image is None or uv is None or getattr(image, "mode", None) != "RGB":
        return None
    uv = np.asarray(uv, dtype=np.float64)
    w, h = image.width, image.height
    x = (uv[:, 0] * (w - 1)) % w
    y = ((1 - uv[:, 1]) * (h - 1)) % h
    texels = np.asarray(image)
    return np.ascontiguousarray(texels[y.round().astype(np.int64) % h, x.round().astype(np.int64) % w], np.uint8)


def _center(m: ObjectMesh) -> np.ndarray:
    return (m.vertices.min(0) + m.vertices.max(0)).astype(np.float64) / 2


def _radius(m: ObjectMesh) -> float:
    centre = (m.vertices.min(0) + m.vertices.max(0)) / 2
    return float(np.linalg.norm(m.vertices - centre, axis=1).max())


def _load_single(trimesh, path: Path):
    """``trimesh.load(path, process=False, force="mesh")`` without its copy of a file's only mesh.

    ``force="mesh"`` bakes every mesh of the file's scene into a new one; for a file of one mesh in place that
    is a deep copy of it, texture image included (0.75 s of the 1.3 s that loading the textured YCB scan took,
    under load). The mesh itself is the same, so it is returned as it is, with the file's metadata.
    """
    scene = trimesh.load_scene(path, process=False)
    nodes = scene.graph.nodes_geometry
    if len(scene.geometry) == 1 and len(nodes) == 1:
        transform, name = scene.graph[nodes[0]]
        geom = scene.geometry[name]
        if isinstance(geom, trimesh.Trimesh) and np.array_equal(transform, np.eye(4)):
            geom.metadata.update(scene.metadata)
            return geom
    return scene.to_mesh()


def load_mesh(path: str | Path) -> ObjectMesh:
    """Load a mesh file (PLY, OBJ, GLB, ...) as an :class:`ObjectMesh`.

    A PLY written by :meth:`ObjectMesh.save_ply` keeps its ``uncertainty``; any other file is
    taken as fully seen. Textured meshes get per-vertex colours sampled from their texture.

    Our own PLYs are read with numpy; other files with trimesh, and what trimesh made of them is kept in
    the user cache (:func:`mesh_cache_file`), so the next process reads that instead (loading the textured
    YCB scan: 0.93-1.22 s, trimesh's import included, against 9-15 ms; docs/speed.md).
    """
    from .errors import UserError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    if path.suffix.lower() == ".ply":
        try:
            mesh = _read_own_ply(path)
        except ValueError as e:  # our layout with bad content (face indices out of range)
            raise UserError(f"{path}: cannot read a triangle mesh ({e})") from None
        except OSError:
            mesh = None  # trimesh tries and names the problem
        if mesh is not None:
            if len(mesh.faces) == 0:
                raise UserError(f"{path}: no triangle mesh in the file")
            return mesh
    cached = mesh_cache_file(path)  # only for files that are not ours: it scans the folder for companions
    if cached is not None:
        try:
            mesh = _read_own_ply(cached)
        except (OSError, ValueError):  # missing, or a damaged entry: read the file again
            mesh = None
        if mesh is not None and len(mesh.faces):
            return mesh
    mesh = _load_with_trimesh(path)
    if cached is not None:
        try:
            from .io_utils import replace_atomically

            replace_atomically(cached, mesh.save_ply)
            _trim_cache(cached.parent)
        except OSError:
            pass  # a read-only or full cache costs speed, not the run
    return mesh


MESH_CACHE_ENV = "UAPOSE_MESH_CACHE"
"""Set to 0 to read every mesh file afresh (no user cache)."""
MESH_CACHE_MAX = 32
"""Meshes kept in the cache (the oldest written go first)."""
_COMPANIONS = frozenset((".mtl", ".png", ".jpg", ".jpeg", ".tga", ".bmp", ".tif", ".tiff", ".webp", ".bin", ".gltf"))


def mesh_cache_file(path: str | Path) -> Path | None:
    """Where the cache keeps what a mesh file loads as: a key over the file and every possible material or texture
    file beside it (path, size, modification time), so editing any of them makes a new entry. None when off."""
    if os.environ.get(MESH_CACHE_ENV, "1") == "0":
        return None
    import hashlib

    from .io_utils import cache_root

    path = Path(path).resolve()
    try:
        st = path.stat()
        items = [(str(path), st.st_size, st.st_mtime_ns)]
        with os.scandir(path.parent) as it:
            for e in it:
                if e.is_file() and os.path.splitext(e.name)[1].lower() in _COMPANIONS:
                    es = e.stat()
                    items.append((e.name, es.st_size, es.st_mtime_ns))
    except OSError:
        return None
    key = hashlib.blake2b(repr(sorted(items)).encode(), digest_size=10).hexdigest()
    return cache_root() / "meshes" / f"{path.stem}-{key}.ply"


def _trim_cache(folder: Path) -> None:
    # another process's entry being written (replace_atomically's temporary file) is not an entry yet
    entries = sorted((p for p in folder.glob("*.ply") if ".tmp." not in p.name), key=lambda p: p.stat().st_mtime)
    for old in entries[:-MESH_CACHE_MAX]:
        old.unlink(missing_ok=True)


def _load_with_trimesh(path: Path) -> ObjectMesh:
    import trimesh

    from .errors import UserError

    try:
        loaded = _load_single(trimesh, path)
    except (ValueError, KeyError, IndexError, AttributeError, TypeError, OSError) as e:
        # trimesh's messages do not name the file ("not a mesh" can read as a KeyError)
        raise UserError(f"{path}: cannot read a triangle mesh ({type(e).__name__}: {e})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise UserError(f"{path}: no triangle mesh in the file")
    uncertainty = None
    raw = loaded.metadata.get("_ply_raw", {}).get("vertex", {}).get("data") if loaded.metadata else None
    if raw is not None and "uncertainty" in raw.dtype.names:
        uncertainty = np.asarray(raw["uncertainty"], np.float32).reshape(-1)
    return ObjectMesh.from_trimesh(loaded, uncertainty)
