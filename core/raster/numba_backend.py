"""The CPU rasteriser: numba kernels, one thread per pose (``prange``), z-buffer plus a resolve pass.

How a batch renders (see ``docs/rasteriser.md``):

1. Per pose, every vertex goes to the camera frame (``R v + t``) and to pixels with that pose's K.
2. Visibility pass: each face is rasterised into a per-pose ``1/z`` buffer and a face-id buffer.
   Pixel centres sit on integer coordinates (SPEC section 7): face ``f`` covers pixel ``(u, v)`` when
   the point ``(u, v)`` lies inside or on the projected triangle. Edge functions of a shared edge
   are always evaluated with its two vertices in index order, so two faces sharing an edge get
   exactly opposite values and no pixel centre falls through the crack between them.
3. Resolve pass: each covered pixel recomputes its face's barycentrics once and fills planar
   depth (``z = 1 / sum(b_i / z_i)``, exact for a planar triangle), perspective-correct colour,
   uncertainty and normals. Only the winning face is shaded, so overdraw costs no shading.

Back faces (``backface``):

- ``"auto"`` (default): cull back faces when the mesh is a closed, consistently oriented surface
  (after welding vertices that share a position, e.g. along UV seams), since no back face of
  such a surface can be seen from outside; otherwise render both sides. An inward-oriented
  closed mesh (negative signed volume) has its other side culled.
- ``"cull"``: always cull faces whose vertices run clockwise on screen (back faces of a
  counter-clockwise-outward mesh).
- ``"none"``: render both sides (correct for any mesh, about twice the rasterisation work on a
  closed one). Seen through a hole, an open mesh shows its inside.

Faces with a vertex closer than ``znear`` to the camera plane are dropped (no clipping).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Literal

import numba as nb
import numpy as np

from ..camera import check_intrinsics
from ..mesh import ObjectMesh
from .base import RenderOutput

MAPS = ("rgb", "uncertainty", "normals")

UNCERTAIN_THRESHOLD = 0.5
"""A pixel is uncertain when its perspective-correct interpolated vertex uncertainty is >= this."""


# ----------------------------------------------------------------------------------------------
# mesh preparation (cached per mesh version)


@dataclass
class _Prepared:
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int32, reordered by normal direction (see _face_order)
    face_index: np.ndarray  # (F,) int32 original index of each reordered face
    colors: np.ndarray  # (V, 3) float32
    uncertainty: np.ndarray  # (V,) float32
    vertex_normals: np.ndarray  # (V, 3) float64 unit (object frame)
    closed_sign: int  # +1 closed outward, -1 closed inward, 0 open / inconsistent


_CACHE: dict[object, _Prepared] = {}
_CACHE_MAX = 8


def _mesh_key(mesh: ObjectMesh) -> object:
    """The mesh's :attr:`~core.mesh.ObjectMesh.version` (unique to its content in this process); a content hash
    for mesh-like objects without one. Hashing the four arrays cost about 1.3 ms a render on the 16k-face scan,
    two to three renders a tracked frame (docs/speed.md)."""
    version = getattr(mesh, "version", None)
    if version is not None:
        return version
    return _content_key(mesh)


def _content_key(mesh) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for a in (mesh.vertices, mesh.faces, mesh.colors, mesh.uncertainty):
        h.update(np.ascontiguousarray(a).view(np.uint8).reshape(-1))
        h.update(str(a.shape).encode())
    return h.digest()


def _weld(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((V,) welded id of every vertex, (W,) one vertex index per welded id): vertices that share a position
    (to 1e-9 of the mesh's extent) get one id. One sort of the rows as bytes: ``np.unique(axis=0)``, twice per
    mesh, was half of preparing a rebuilt model (docs/speed.md)."""
    v = np.asarray(vertices, np.float64)
    scale = max(float(np.abs(v).max()), 1e-12) if v.size else 1.0
    q = np.ascontiguousarray(np.round(v / (scale * 1e-9)).astype(np.int64))
    keys = q.view(np.dtype((np.void, q.dtype.itemsize * q.shape[1]))).reshape(-1)
    _, first, weld = np.unique(keys, return_index=True, return_inverse=True)
    return weld.reshape(-1), first


def closed_orientation(vertices: np.ndarray, faces: np.ndarray) -> int:
    """+1 / -1 when the surface is closed and consistently oriented outward / inward, else 0.

    Vertices sharing a position are welded first (UV seams split vertices without opening the
    surface). Closed and consistent means: for every edge, the faces using it as ``a -> b``
    are exactly as many as those using it as ``b -> a``. The sign is that of the enclosed volume.

    Args:
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices.
    """
    if len(faces) == 0:
        return 0
    v = np.asarray(vertices, np.float64)
    weld, first = _weld(v)
    f = weld[np.asarray(faces, np.int64)]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    if len(f) == 0:
        return 0
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    n = int(weld.max()) + 1
    fwd = np.sort(a * n + b)
    rev = np.sort(b * n + a)
    if not np.array_equal(fwd, rev):
        return 0
    p = v[first][f]  # welded positions (F, 3, 3)
    volume = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
    if abs(volume) < 1e-18:
        return 0
    return 1 if volume > 0 else -1


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals (positions welded so seams stay smooth)."""
    v = np.asarray(vertices, np.float64)
    weld = _weld(v)[0]
    tri = v[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
    acc = np.zeros((int(weld.max()) + 1, 3))
    for k in range(3):
        np.add.at(acc, weld[faces[:, k]], fn)
    n = acc[weld]
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(norm > 0, n / np.maximum(norm, 1e-300), 0.0)


def _face_order(vertices: np.ndarray, faces: np.ndarray, bins: int = 4) -> np.ndarray:
    """(F,) face order grouped by normal direction (cube-map cells, ``6 * bins**2`` of them).

    Neighbouring faces in the loop then mostly agree on "back-facing" and "empty", which keeps
    the rasteriser's skip branch predictable; the order does not change any output.
    """
    v = np.asarray(vertices, np.float64)
    tri = v[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.abs(n).argmax(1)
    rows = np.arange(len(n))
    major = n[rows, axis]
    side = axis * 2 + (major < 0)
    safe = np.where(major == 0, 1.0, np.abs(major))
    other = np.stack([n[rows, (axis + 1) % 3], n[rows, (axis + 2) % 3]], 1) / safe[:, None]
    cell = np.clip(((other + 1) / 2 * bins).astype(np.int64), 0, bins - 1)
    key = (side * bins + cell[:, 0]) * bins + cell[:, 1]
    return np.argsort(key, kind="stable")


def prepare_mesh(mesh: ObjectMesh) -> _Prepared:
    """Per-mesh arrays the kernels use, cached by mesh version (a changed mesh is re-prepared)."""
    key = _mesh_key(mesh)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    order = _face_order(mesh.vertices, mesh.faces) if len(mesh.faces) else np.zeros(0, np.int64)
    prepared = _Prepared(
        vertices=np.ascontiguousarray(mesh.vertices, np.float64),
        faces=np.ascontiguousarray(mesh.faces[order], np.int32),
        face_index=np.ascontiguousarray(order, np.int32),
        colors=np.ascontiguousarray(mesh.colors, np.float32),
        uncertainty=np.ascontiguousarray(mesh.uncertainty, np.float32),
        vertex_normals=np.ascontiguousarray(_vertex_normals(mesh.vertices, mesh.faces)),
        closed_sign=closed_orientation(mesh.vertices, mesh.faces),
    )
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = prepared
    return prepared


# ----------------------------------------------------------------------------------------------
# kernels


@nb.njit(cache=True, inline="always")
def _edge(P, i, j, px, py):
    """Edge function of the directed edge i -> j at (px, py), evaluated in vertex-index order.

    Evaluating a shared edge always from its lower-index vertex makes the two faces on either
    side get exactly opposite values, so no pixel centre falls through the crack between them.
    """
    if i < j:
        return (P[j, 0] - P[i, 0]) * (py - P[i, 1]) - (P[j, 1] - P[i, 1]) * (px - P[i, 0])
    return -((P[i, 0] - P[j, 0]) * (py - P[j, 1]) - (P[i, 1] - P[j, 1]) * (px - P[j, 0]))


@nb.njit(cache=True, nogil=True)
def _render_one(
    n, verts, faces, face_index, colors, unc, vnormals, Ks, Rs, ts, height, width, cull, znear,
    flat_normals, do_rgb, do_unc, do_normals,
    depth_out, fid_out, mask_out, rgb_out, unc_out, nrm_out,
):
    """Render pose ``n`` into slice ``n`` of the outputs (every pixel of every output is written)."""
    n_vert = verts.shape[0]
    n_face = faces.shape[0]
    fx = Ks[n, 0, 0]
    sk = Ks[n, 0, 1]
    cx = Ks[n, 0, 2]
    fy = Ks[n, 1, 1]
    cy = Ks[n, 1, 2]
    r00 = Rs[n, 0, 0]; r01 = Rs[n, 0, 1]; r02 = Rs[n, 0, 2]
    r10 = Rs[n, 1, 0]; r11 = Rs[n, 1, 1]; r12 = Rs[n, 1, 2]
    r20 = Rs[n, 2, 0]; r21 = Rs[n, 2, 1]; r22 = Rs[n, 2, 2]
    t0 = ts[n, 0]; t1 = ts[n, 1]; t2 = ts[n, 2]

    # 1. vertices to pixels: P[i] = (x_pix, y_pix, 1/z, z); 1/z = -1 marks "nearer than znear"
    P = np.empty((n_vert, 4))
    for i in range(n_vert):
        X = r00 * verts[i, 0] + r01 * verts[i, 1] + r02 * verts[i, 2] + t0
        Y = r10 * verts[i, 0] + r11 * verts[i, 1] + r12 * verts[i, 2] + t1
        Z = r20 * verts[i, 0] + r21 * verts[i, 1] + r22 * verts[i, 2] + t2
        if Z > znear:
            iz = 1.0 / Z
            P[i, 0] = (fx * X + sk * Y) * iz + cx
            P[i, 1] = fy * Y * iz + cy
            P[i, 2] = iz
        else:
            P[i, 0] = 0.0
            P[i, 1] = 0.0
            P[i, 2] = -1.0
        P[i, 3] = Z

    # 2. visibility into thread-local (cache-warm) buffers: 1/z and the (reordered) face id
    izb = np.zeros((height, width), np.float32)
    fidl = np.full((height, width), -1, np.int32)
    wmax = float(width - 1)
    hmax = float(height - 1)
    umin = width
    umax = -1
    vmin = height
    vmax = -1
    for f in range(n_face):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        xa = P[a, 0]; ya = P[a, 1]; iza = P[a, 2]
        xb = P[b, 0]; yb = P[b, 1]; izb_ = P[b, 2]
        xc = P[c, 0]; yc = P[c, 1]; izc = P[c, 2]
        area = (xb - xa) * (yc - ya) - (yb - ya) * (xc - xa)
        # culled first: faces are grouped by normal, so this branch is well predicted
        if area * cull > 0.0:
            continue
        xlo = max(np.ceil(min(xa, min(xb, xc))), 0.0)
        xhi = min(np.floor(max(xa, max(xb, xc))), wmax)
        ylo = max(np.ceil(min(ya, min(yb, yc))), 0.0)
        yhi = min(np.floor(max(ya, max(yb, yc))), hmax)
        # one branch for every other reason to skip (near plane, degenerate, no pixel centre)
        if (iza < 0.0) | (izb_ < 0.0) | (izc < 0.0) | (area == 0.0) | (xlo > xhi) | (ylo > yhi):
            continue
        inv_area = 1.0 / area
        u0 = int(xlo)
        u1 = int(xhi)
        v0 = int(ylo)
        v1 = int(yhi)
        umin = min(umin, u0)
        umax = max(umax, u1)
        vmin = min(vmin, v0)
        vmax = max(vmax, v1)
        for v in range(v0, v1 + 1):
            py = float(v)
            for u in range(u0, u1 + 1):
                px = float(u)
                wa = _edge(P, b, c, px, py) * inv_area
                wb = _edge(P, c, a, px, py) * inv_area
                wc = _edge(P, a, b, px, py) * inv_area
                if (wa < 0.0) | (wb < 0.0) | (wc < 0.0):
                    continue
                iz = wa * iza + wb * izb_ + wc * izc
                if iz > izb[v, u]:
                    izb[v, u] = iz
                    fidl[v, u] = f

    # 3. resolve: every output pixel is written once (outputs may be recycled buffers), the maps
    # of the winning face on covered pixels, zeros elsewhere
    fid = fid_out[n]
    dep = depth_out[n]
    msk = mask_out[n]
    # clear the pose's slices at memset speed (they stay in cache), then fill covered pixels
    fid[:, :] = -1
    dep[:, :] = 0.0
    msk[:, :] = False
    if do_rgb:
        rgb_out[n] = 0
    if do_unc:
        unc_out[n] = False
    if do_normals:
        nrm_out[n] = 0.0
    for v in range(vmin, vmax + 1):
        py = float(v)
        for u in range(width):
            f = fidl[v, u]
            if f < 0:
                continue
            fid[v, u] = face_index[f]
            px = float(u)
            a = faces[f, 0]
            b = faces[f, 1]
            c = faces[f, 2]
            area = (P[b, 0] - P[a, 0]) * (P[c, 1] - P[a, 1]) - (P[b, 1] - P[a, 1]) * (P[c, 0] - P[a, 0])
            inv_area = 1.0 / area
            # clamp: the pixel passed the inside test, rounding must not push weights negative
            wa = max(_edge(P, b, c, px, py) * inv_area, 0.0) * P[a, 2]
            wb = max(_edge(P, c, a, px, py) * inv_area, 0.0) * P[b, 2]
            wc = max(_edge(P, a, b, px, py) * inv_area, 0.0) * P[c, 2]
            z = 1.0 / (wa + wb + wc)
            dep[v, u] = z
            msk[v, u] = True
            wa *= z
            wb *= z
            wc *= z
            if do_rgb:
                for k in range(3):
                    val = wa * colors[a, k] + wb * colors[b, k] + wc * colors[c, k] + 0.5
                    rgb_out[n, v, u, k] = np.uint8(min(max(val, 0.0), 255.0))
            if do_unc:
                unc_out[n, v, u] = (wa * unc[a] + wb * unc[b] + wc * unc[c]) >= 0.5
            if do_normals:
                if flat_normals:
                    # object-frame face normal, rotated to the camera frame
                    e1x = verts[b, 0] - verts[a, 0]; e1y = verts[b, 1] - verts[a, 1]; e1z = verts[b, 2] - verts[a, 2]
                    e2x = verts[c, 0] - verts[a, 0]; e2y = verts[c, 1] - verts[a, 1]; e2z = verts[c, 2] - verts[a, 2]
                    ox = e1y * e2z - e1z * e2y
                    oy = e1z * e2x - e1x * e2z
                    oz = e1x * e2y - e1y * e2x
                else:
                    ox = wa * vnormals[a, 0] + wb * vnormals[b, 0] + wc * vnormals[c, 0]
                    oy = wa * vnormals[a, 1] + wb * vnormals[b, 1] + wc * vnormals[c, 1]
                    oz = wa * vnormals[a, 2] + wb * vnormals[b, 2] + wc * vnormals[c, 2]
                nx = r00 * ox + r01 * oy + r02 * oz
                ny = r10 * ox + r11 * oy + r12 * oz
                nz = r20 * ox + r21 * oy + r22 * oz
                norm = np.sqrt(nx * nx + ny * ny + nz * nz)
                if flat_normals:
                    ry = (py - cy) / fy
                    rx = (px - cx - sk * ry) / fx
                    if nx * rx + ny * ry + nz > 0.0:
                        norm = -norm  # face the camera
                elif area > 0.0:
                    norm = -norm  # the inside of a face seen from behind: flip its normal
                if norm != 0.0:
                    nrm_out[n, v, u, 0] = nx / norm
                    nrm_out[n, v, u, 1] = ny / norm
                    nrm_out[n, v, u, 2] = nz / norm
                else:
                    nrm_out[n, v, u, 0] = 0.0
                    nrm_out[n, v, u, 1] = 0.0
                    nrm_out[n, v, u, 2] = 0.0


@nb.njit(parallel=True, cache=True, nogil=True)
def _render_parallel(
    verts, faces, face_index, colors, unc, vnormals, Ks, Rs, ts, height, width, cull, znear,
    flat_normals, do_rgb, do_unc, do_normals,
    depth_out, fid_out, mask_out, rgb_out, unc_out, nrm_out,
):
    for n in nb.prange(Rs.shape[0]):
        _render_one(n, verts, faces, face_index, colors, unc, vnormals, Ks, Rs, ts, height, width, cull,
                    znear, flat_normals, do_rgb, do_unc, do_normals,
                    depth_out, fid_out, mask_out, rgb_out, unc_out, nrm_out)


@nb.njit(cache=True, nogil=True)
def _render_serial(
    verts, faces, face_index, colors, unc, vnormals, Ks, Rs, ts, height, width, cull, znear,
    flat_normals, do_rgb, do_unc, do_normals,
    depth_out, fid_out, mask_out, rgb_out, unc_out, nrm_out,
):
    for n in range(Rs.shape[0]):
        _render_one(n, verts, faces, face_index, colors, unc, vnormals, Ks, Rs, ts, height, width, cull,
                    znear, flat_normals, do_rgb, do_unc, do_normals,
                    depth_out, fid_out, mask_out, rgb_out, unc_out, nrm_out)


# ----------------------------------------------------------------------------------------------
# output buffers


class _Lease:
    """Numpy-visible view of a pooled buffer; when the last array using it dies, it goes back.

    Arrays made from a lease (and every view of them) keep the lease as their ``base``, so the
    buffer returns to the pool only when nothing refers to it any more: no aliasing.
    """

    def __init__(self, pool: "_BufferPool", raw: np.ndarray, shape: tuple[int, ...], dtype) -> None:
        self._pool = pool
        self._raw = raw
        self.__array_interface__ = {
            "shape": tuple(shape), "typestr": np.dtype(dtype).str, "data": (raw.ctypes.data, False), "version": 3,
        }

    def __del__(self) -> None:
        try:
            self._pool.give_back(self._raw)
        except Exception:  # interpreter shutdown
            pass


class _BufferPool:
    """Recycles large output buffers between renders.

    A batch of 504 160x160 renders with every map is about 320 MB; touching that much fresh
    memory (page faults, the kernel zeroing pages) costs more than rasterising it, so released
    buffers are kept (up to ``max_free_bytes``) and handed out again for the next call.
    """

    def __init__(self, max_free_bytes: int = 768 << 20, min_bytes: int = 1 << 20) -> None:
        self.max_free_bytes = max_free_bytes
        self.min_bytes = min_bytes
        self._free: dict[int, list[np.ndarray]] = {}
        self._free_bytes = 0

    def empty(self, shape: tuple[int, ...], dtype) -> np.ndarray:
        """An uninitialised array of ``shape`` and ``dtype``, recycled when possible."""
        dtype = np.dtype(dtype)
        nbytes = int(np.prod(shape)) * dtype.itemsize
        if nbytes < self.min_bytes:
            return np.empty(shape, dtype)
        bucket = self._free.get(nbytes)
        raw = None
        while bucket:
            try:
                raw = bucket.pop()
            except IndexError:  # emptied by another thread
                break
            self._free_bytes -= nbytes
            break
        if raw is None:
            raw = np.empty(nbytes, np.uint8)
        return np.asarray(_Lease(self, raw, shape, dtype))

    def give_back(self, raw: np.ndarray) -> None:
        if self._free_bytes + raw.nbytes > self.max_free_bytes:
            # make room: drop other sizes first (a caller changed batch or crop size)
            for size in list(self._free):
                while self._free.get(size) and self._free_bytes + raw.nbytes > self.max_free_bytes:
                    self._free[size].pop()
                    self._free_bytes -= size
            if self._free_bytes + raw.nbytes > self.max_free_bytes:
                return
        self._free.setdefault(raw.nbytes, []).append(raw)
        self._free_bytes += raw.nbytes

    def clear(self) -> None:
        """Release every kept buffer to the system."""
        self._free.clear()
        self._free_bytes = 0


_POOL = _BufferPool()


# ----------------------------------------------------------------------------------------------
# the backend


def _check_poses(poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim == 2:
        poses = poses[None]
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses: expected shape (N, 4, 4), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses: contains non-finite values")
    return poses


class NumbaRasterizer:
    """Batched CPU rasteriser (numba, one thread per pose). Implements :class:`Rasterizer`.

    Args:
        backface: "auto" (cull on closed consistently oriented meshes, else two-sided),
            "cull" or "none"; see the module docstring.
        normals: "smooth" (interpolated area-weighted vertex normals) or "flat" (face normals).
        znear: faces with a vertex nearer than this (metres) are dropped.
    """

    def __init__(
        self,
        backface: Literal["auto", "cull", "none"] = "auto",
        normals: Literal["smooth", "flat"] = "smooth",
        znear: float = 1e-3,
    ) -> None:
        if backface not in ("auto", "cull", "none"):
            raise ValueError(f"backface: expected 'auto', 'cull' or 'none', got {backface!r}")
        if normals not in ("smooth", "flat"):
            raise ValueError(f"normals: expected 'smooth' or 'flat', got {normals!r}")
        if not znear > 0:
            raise ValueError(f"znear: must be positive, got {znear}")
        self.backface = backface
        self.normals = normals
        self.znear = float(znear)

    def cull_sign(self, mesh: ObjectMesh) -> float:
        """+1: cull clockwise-on-screen faces, -1: cull counter-clockwise ones, 0: two-sided."""
        if self.backface == "none":
            return 0.0
        if self.backface == "cull":
            return 1.0
        return float(prepare_mesh(mesh).closed_sign)

    def render(
        self,
        mesh: ObjectMesh,
        K: np.ndarray,
        poses: np.ndarray,
        height: int,
        width: int,
        maps: tuple[str, ...] = ("rgb", "uncertainty", "normals"),
    ) -> RenderOutput:
        """Render ``mesh`` at every pose.

        Args:
            mesh: the model.
            K: (3, 3) or (N, 3, 3) intrinsics of the output pixels (a crop's K for crops).
            poses: (N, 4, 4) object-to-camera transforms ((4, 4) is taken as N = 1).
            height, width: output size in pixels.
            maps: optional maps to fill besides depth, mask and face ids: any of "rgb",
                "uncertainty", "normals".

        Returns:
            :class:`RenderOutput` with (N, H, W[, 3]) arrays; maps not asked for are None.
        """
        if not isinstance(mesh, ObjectMesh):
            raise TypeError(f"mesh: expected ObjectMesh, got {type(mesh).__name__}")
        poses = _check_poses(poses)
        n = len(poses)
        K = check_intrinsics(K)
        if K.ndim == 2:
            K = np.array(np.broadcast_to(K, (n, 3, 3)))
        if K.shape[0] != n:
            raise ValueError(f"K: {K.shape[0]} intrinsics for {n} poses")
        if abs(np.asarray(K[:, 1, 0])).max(initial=0) > 0 or np.any(K[:, 2] != (0.0, 0.0, 1.0)):
            raise ValueError("K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        height, width = int(height), int(width)
        if height <= 0 or width <= 0:
            raise ValueError(f"height, width: must be positive, got {height} x {width}")
        unknown = set(maps) - set(MAPS)
        if unknown:
            raise ValueError(f"maps: unknown {sorted(unknown)} (known: {MAPS})")
        prep = prepare_mesh(mesh)
        cull = self.cull_sign(mesh)
        do_rgb, do_unc, do_nrm = ("rgb" in maps), ("uncertainty" in maps), ("normals" in maps)

        # recycled buffers (see _BufferPool): fresh pages cost more than the render itself
        shape = (n, height, width)
        depth = _POOL.empty(shape, np.float32)
        fid = _POOL.empty(shape, np.int32)
        mask = _POOL.empty(shape, np.bool_)
        rgb = _POOL.empty(shape + (3,) if do_rgb else (1, 1, 1, 3), np.uint8)
        unc = _POOL.empty(shape if do_unc else (1, 1, 1), np.bool_)
        nrm = _POOL.empty(shape + (3,) if do_nrm else (1, 1, 1, 3), np.float32)
        if n and len(prep.faces):
            # one pose gains nothing from the thread pool (and pays its wake-up)
            kernel = _render_parallel if n > 1 else _render_serial
            # small chunks handed out as threads free up: a thread that the OS pauses (other
            # processes on the same cores) does not hold back half of the batch
            with nb.parallel_chunksize(4):
                kernel(
                    prep.vertices, prep.faces, prep.face_index, prep.colors, prep.uncertainty,
                    prep.vertex_normals, np.ascontiguousarray(K), np.ascontiguousarray(poses[:, :3, :3]),
                    np.ascontiguousarray(poses[:, :3, 3]), height, width, cull, self.znear,
                    self.normals == "flat", do_rgb, do_unc, do_nrm,
                    depth, fid, mask, rgb, unc, nrm,
                )
        else:
            for a in (depth, mask, rgb, unc, nrm):
                a[...] = 0
            fid[...] = -1
        return RenderOutput(
            depth=depth, mask=mask, face_ids=fid,
            rgb=rgb if do_rgb else None,
            uncertainty=unc if do_unc else None,
            normals=nrm if do_nrm else None,
        )
