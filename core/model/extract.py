"""Mesh extraction: SDF on a grid -> marching cubes (scikit-image) -> main component -> colours.

The SDF is sampled on a ``resolution``^3 node grid over the normalised cube and padded with
one layer of "outside" values, so every surface closes at the latest at the cube boundary
(SPEC: the mesh is closed; unseen parts exist as surface with u = 1). Only the largest
connected component is kept (drops interior bubbles and stray sheets).
"""

from __future__ import annotations

import numpy as np
import torch

from .network import SDFNetwork
from .normalize import Normalization


@torch.no_grad()
def _eval_points(net: SDFNetwork, pts: torch.Tensor, chunk: int) -> torch.Tensor:
    return torch.cat([net.sdf(pts[i:i + chunk]) for i in range(0, len(pts), chunk)]) if len(pts) else torch.zeros(0)


def _grid_points(resolution: int) -> torch.Tensor:
    axis = torch.linspace(-1.0, 1.0, resolution)
    g = torch.meshgrid(axis, axis, axis, indexing="ij")
    return torch.stack([c.reshape(-1) for c in g], 1)


@torch.no_grad()
def sdf_volume(net: SDFNetwork, resolution: int, chunk: int = 1 << 17, coarse_factor: int = 4) -> np.ndarray:
    """(R, R, R) float32 SDF at nodes ``linspace(-1, 1, R)`` along x, y, z (index order i, j, k).

    Coarse to fine: the SDF is evaluated on a grid ``coarse_factor`` times coarser, trilinearly
    upsampled, and evaluated exactly only at the nodes where the upsampled value is within 1.5
    coarse-cell diagonals of zero. Interpolating a distance field (|grad| ~ 1, the eikonal
    term) errs by less than one cell diagonal, so no zero crossing is missed; elsewhere only the
    sign matters to marching cubes. About 4x fewer network evaluations at R = 128.
    """
    if resolution < 8:
        raise ValueError(f"resolution: need at least 8 grid nodes per axis, got {resolution}")
    rc = resolution // coarse_factor if coarse_factor > 1 else resolution
    if rc < 8 or rc >= resolution:
        return _eval_points(net, _grid_points(resolution), chunk).numpy().reshape((resolution,) * 3)
    coarse = _eval_points(net, _grid_points(rc), chunk).reshape(1, 1, rc, rc, rc)
    vol = torch.nn.functional.interpolate(coarse, size=(resolution,) * 3, mode="trilinear",
                                          align_corners=True)[0, 0]
    band = 1.5 * np.sqrt(3.0) * 2.0 / (rc - 1)
    near = torch.nonzero(vol.abs() < band)
    pts = near.float() * (2.0 / (resolution - 1)) - 1.0
    vol[near[:, 0], near[:, 1], near[:, 2]] = _eval_points(net, pts.contiguous(), chunk)
    return vol.numpy().astype(np.float32)


def carve_free_space(volume: np.ndarray, norm: Normalization, views, margin_m: float, mask_margin_px: int = 2,
                     gap_px: int = 6) -> int:
    """Mark grid nodes that some view shows to be empty as outside, in place; returns how many.

    A node is free when it projects into a view onto a pixel where

    - the nearest valid depth reading among the pixel and its 8 neighbours lies more than
      ``margin_m`` behind the node (the camera sees past it), or
    - there is no reading within ``gap_px`` pixels and the pixel lies more than ``mask_margin_px``
      outside the object mask (a ray into the far background, out of the sensor's range: empty
      along its length, as the training's background rays take it). A pixel without a reading
      but with one nearby is a dropout strip (depth sensors lose the pixels along depth jumps, a
      few wide): it takes the nearest reading around it, so the strip along a hand's edge in
      front of the object does not cut a groove through the object behind it.

    With readings this is depth-only: a part the mask missed is not carved (its inside lies behind
    the observed surface), nor an object part that a hand in front of it hides. The training's
    empty-space term only asks SDF >= 0 on sparse samples, and where the SDF's sphere prior
    (``ModelSettings.prior_radius``) fills space it settles at about 0 there, so marching cubes
    found spurious surface: an "unseen" blob where the references saw background (docs/model.md).

    Args:
        volume: (R, R, R) SDF at nodes ``linspace(-1, 1, R)`` (from :func:`sdf_volume`), changed in place.
        norm: the cube's normalisation.
        views: frames with depth (H, W) metres (0 or non-finite: no reading), mask (H, W) bool,
            K (3, 3) and pose (4, 4) object-to-camera.
        margin_m: how far in front of the observed depth a node must lie to count as free (metres).
        mask_margin_px: how far outside the mask a pixel without a reading must be to carve its ray.
        gap_px: a pixel without a reading within this many pixels of one takes the nearest reading.
    """
    import cv2

    r = volume.shape[0]
    step = 2.0 / (r - 1)
    inside = np.flatnonzero(volume.reshape(-1) < step)  # only nodes that could make surface
    if len(inside) == 0:
        return 0
    ijk = np.stack(np.unravel_index(inside, volume.shape), 1)
    pts = norm.to_object(ijk * step - 1.0)  # (M, 3) object-frame metres
    free = np.zeros(len(inside), bool)
    grow = np.ones((2 * mask_margin_px + 1,) * 2, np.uint8)
    for v in views:
        valid = np.isfinite(v.depth) & (v.depth > 0)
        readings = np.where(valid, v.depth, np.inf).astype(np.float32)
        nearest = cv2.erode(readings, np.ones((3, 3), np.uint8))
        gap = ~valid
        bridged = cv2.erode(readings, np.ones((2 * gap_px + 1,) * 2, np.uint8))
        nearest[gap] = bridged[gap]  # dropout strips take the nearest reading around them
        open_ray = ~np.isfinite(nearest) & ~cv2.dilate(np.asarray(v.mask, np.uint8), grow).astype(bool)
        h, w = valid.shape
        K = np.asarray(v.K, np.float64)
        T = np.asarray(v.pose, np.float64)
        pc = pts @ T[:3, :3].T + T[:3, 3]
        z = pc[:, 2]
        ok = z > 1e-6
        uv = np.zeros((len(pc), 2))
        uv[ok] = pc[ok, :2] / z[ok, None] @ K[:2, :2].T + K[:2, 2]
        u = np.round(uv[:, 0]).astype(np.int64)
        vv = np.round(uv[:, 1]).astype(np.int64)
        ok &= (u >= 0) & (u < w) & (vv >= 0) & (vv < h)
        u, vv = u[ok], vv[ok]
        d = nearest[vv, u]
        free[ok] |= (np.isfinite(d) & (z[ok] < d - margin_m)) | open_ray[vv, u]
    flat = volume.reshape(-1)
    idx = inside[free]
    flat[idx] = np.maximum(flat[idx], 0.5 * step)
    return int(len(idx))


def _largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(vertices)
    a = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    b = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n, n))
    n_comp, labels = connected_components(graph, directed=False)
    if n_comp <= 1:
        return vertices, faces
    face_label = labels[faces[:, 0]]
    best = np.bincount(face_label, minlength=n_comp).argmax()
    keep_faces = faces[face_label == best]
    used = np.unique(keep_faces)
    remap = np.full(n, -1, np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[keep_faces]


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed mesh; positive when faces are counter-clockwise seen from outside."""
    tri = vertices[faces].astype(np.float64)
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals (outward for a counter-clockwise mesh)."""
    tri = vertices[faces].astype(np.float64)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros((len(vertices), 3))
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def marching_cubes(volume: np.ndarray, norm: Normalization) -> tuple[np.ndarray, np.ndarray]:
    """Closed zero level set of ``volume`` (from :func:`sdf_volume`) in object-frame metres.

    Returns (V, 3) float32 vertices and (F, 3) int32 counter-clockwise faces of the largest
    component.
    """
    from skimage.measure import marching_cubes as sk_marching_cubes

    r = volume.shape[0]
    padded = np.pad(volume, 1, mode="constant", constant_values=max(float(volume.max()), 1.0))
    if not (padded.min() < 0.0 < padded.max()):
        raise ValueError("SDF has no zero crossing on the grid: training found no surface")
    step = 2.0 / (r - 1)
    verts, faces, _, _ = sk_marching_cubes(padded, level=0.0, spacing=(step, step, step))
    verts = verts - 1.0 - step  # undo the padding: node 1 of the padded grid is x = -1
    verts, faces = _largest_component(verts, faces.astype(np.int64))
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1]
    return norm.to_object(verts).astype(np.float32), np.ascontiguousarray(faces, dtype=np.int32)


@torch.no_grad()
def vertex_colors(net: SDFNetwork, norm: Normalization, vertices: np.ndarray, faces: np.ndarray,
                  chunk: int = 1 << 16) -> np.ndarray:
    """(V, 3) uint8 colour of each vertex from the appearance network.

    The view direction is the inward normal: the colour as seen looking straight at the
    surface (every build view is roughly so for the parts it sees best).
    """
    xn = torch.from_numpy(norm.to_normalized(vertices).astype(np.float32))
    d = torch.from_numpy(-vertex_normals(vertices, faces).astype(np.float32))
    out = np.empty((len(vertices), 3), np.uint8)
    for i in range(0, len(xn), chunk):
        _, f = net.geometry_forward(xn[i:i + chunk].clamp(-1, 1).contiguous())
        c = net.color(f, d[i:i + chunk])
        out[i:i + chunk] = np.clip(np.round(c.numpy() * 255.0), 0, 255).astype(np.uint8)
    return out
