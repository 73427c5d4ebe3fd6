"""Rays for SDF training: which pixels, their rays in the normalised frame, and where to sample.

Pixels:
- foreground: inside the object mask with a valid depth reading whose point lies inside the
  normalised cube (colour + near-surface + free-space supervision);
- background: outside the mask, inside the projection of the normalised cube (free space along
  the ray up to the truncation in front of the pixel's depth reading, or along the whole in-cube
  segment where it has none: this is what carves the silhouette, visual-hull style; the depth
  limit keeps a hand or gripper in front of the object from carving the object behind it). Half of the background
  rays come from a ring of ``ring_px`` pixels around the mask: far from the silhouette the free
  space is learnt within a few steps and further rays there carry no gradient, while the
  silhouette itself needs many rays to be sharp.

Rays are parametrised by planar camera depth ``t``: with ``d = R^T K^-1 (u, v, 1)`` (z-component
1 in the camera), the point ``o + t d`` lies at depth ``t``, so the observed depth is directly a
ray parameter; along-ray metric distance is ``dt * |d|``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .normalize import Normalization


@dataclass
class RayBank:
    """Every usable pixel of the build views, and per-view camera data (normalised frame)."""

    cam_origin: torch.Tensor
    """(V, 3) camera centres, normalised."""
    cam_rot: torch.Tensor
    """(V, 3, 3) R^T K^-1 * scale: pixel (u, v, 1) -> normalised ray direction per unit depth."""
    view_weight: torch.Tensor
    """(V,) per-view loss weight."""
    fg_view: torch.Tensor
    """(Nf,) int64 view of each foreground pixel."""
    fg_uv: torch.Tensor
    """(Nf, 2) float32 pixel coordinates."""
    fg_depth: torch.Tensor
    """(Nf,) float32 observed planar depth (metres)."""
    fg_rgb: torch.Tensor
    """(Nf, 3) float32 colour in [0, 1]."""
    bg_view: torch.Tensor
    """(Nb,) int64."""
    bg_uv: torch.Tensor
    """(Nb, 2) float32."""
    bg_depth: torch.Tensor
    """(Nb,) float32 observed planar depth (metres), 0 where the pixel has no reading."""
    bg_ring: torch.Tensor
    """(Nr,) int64 indices into the background pixels that lie in the ring around the mask."""


@dataclass
class RayBatch:
    """B rays in the normalised frame."""

    origin: torch.Tensor
    """(B, 3)."""
    direction: torch.Tensor
    """(B, 3) normalised displacement per metre of planar depth (not unit length)."""
    t_near: torch.Tensor
    """(B,) entry into the cube (planar depth, metres)."""
    t_far: torch.Tensor
    """(B,) exit from the cube; t_far <= t_near when the ray misses it."""
    depth: torch.Tensor
    """(B,) observed planar depth (metres); 0 for a background ray whose pixel has no reading."""
    rgb: torch.Tensor
    """(B, 3) observed colour (foreground rays; 0 for background)."""
    weight: torch.Tensor
    """(B,) loss weight (the view's)."""
    n_fg: int
    """The first n_fg rays are foreground."""


def _cube_pixel_box(K: np.ndarray, pose: np.ndarray, norm: Normalization, h: int, w: int) -> tuple[int, int, int, int]:
    """Pixel bounds (u0, v0, u1, v1), inclusive-exclusive, of the normalised cube's projection."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64)
    pts = norm.to_object(corners) @ pose[:3, :3].T + pose[:3, 3]
    if np.any(pts[:, 2] <= 1e-6):  # camera inside or behind the cube: use the whole image
        return 0, 0, w, h
    uv = pts[:, :2] / pts[:, 2:3] * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
    u0, v0 = np.floor(uv.min(0)).astype(int)
    u1, v1 = np.ceil(uv.max(0)).astype(int) + 1
    return max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)


def make_ray_bank(views, norm: Normalization, weights: list[float] | None = None, ring_px: int = 12) -> RayBank:
    """Collect the foreground / background pixels of every view (see module docstring)."""
    import cv2

    if weights is None:
        weights = [1.0] * len(views)
    if len(weights) != len(views):
        raise ValueError(f"weights: {len(weights)} values for {len(views)} views")
    origins, rots = [], []
    fg_view, fg_uv, fg_depth, fg_rgb, bg_view, bg_uv, bg_depth, bg_ring = [], [], [], [], [], [], [], []
    n_bg = 0
    for i, v in enumerate(views):
        h, w = v.depth.shape
        if v.rgb.shape[:2] != (h, w) or v.mask.shape != (h, w):
            raise ValueError(f"views[{i}]: rgb {v.rgb.shape}, depth {v.depth.shape} and mask {v.mask.shape} differ")
        K = np.asarray(v.K, np.float64)
        T = np.asarray(v.pose, np.float64)
        R, t = T[:3, :3], T[:3, 3]
        origins.append(norm.to_normalized(-R.T @ t))
        rots.append(R.T @ np.linalg.inv(K) * norm.scale)
        valid = np.isfinite(v.depth) & (v.depth > 0)
        vv, uu = np.nonzero(v.mask & valid)
        # drop mask pixels whose depth lands outside the cube: mask bleeding onto the background
        # (the normalisation already ignored those points as strays)
        z = v.depth[vv, uu].astype(np.float64)
        pn = origins[-1] + (np.stack([uu, vv, np.ones_like(uu)], 1) * z[:, None]) @ rots[-1].T
        inside = np.all(np.abs(pn) <= 1.0, axis=1)
        vv, uu = vv[inside], uu[inside]
        fg_view.append(np.full(len(uu), i))
        fg_uv.append(np.stack([uu, vv], 1))
        fg_depth.append(v.depth[vv, uu])
        fg_rgb.append(v.rgb[vv, uu].astype(np.float32) / 255.0)
        u0, v0, u1, v1 = _cube_pixel_box(K, T, norm, h, w)
        box = np.zeros((h, w), bool)
        box[v0:v1, u0:u1] = True
        bg = box & ~v.mask
        vv, uu = np.nonzero(bg)
        bg_view.append(np.full(len(uu), i))
        bg_uv.append(np.stack([uu, vv], 1))
        bg_depth.append(np.where(valid[vv, uu], v.depth[vv, uu], 0.0))
        # distance (pixels) of each background pixel to the mask
        dist = cv2.distanceTransform((~v.mask).astype(np.uint8), cv2.DIST_L2, 3)
        bg_ring.append(n_bg + np.flatnonzero(dist[vv, uu] <= ring_px))
        n_bg += len(uu)
    n_fg = sum(len(a) for a in fg_view)
    if n_fg == 0:
        raise ValueError("views: no foreground pixel (mask with valid depth) in any view")

    def cat(arrs, dtype):
        return torch.from_numpy(np.concatenate(arrs, 0).astype(dtype))

    return RayBank(
        cam_origin=torch.from_numpy(np.stack(origins).astype(np.float32)),
        cam_rot=torch.from_numpy(np.stack(rots).astype(np.float32)),
        view_weight=torch.tensor(weights, dtype=torch.float32),
        fg_view=cat(fg_view, np.int64), fg_uv=cat(fg_uv, np.float32),
        fg_depth=cat(fg_depth, np.float32), fg_rgb=cat(fg_rgb, np.float32),
        bg_view=cat(bg_view, np.int64), bg_uv=cat(bg_uv, np.float32), bg_depth=cat(bg_depth, np.float32),
        bg_ring=cat(bg_ring, np.int64))


def cube_interval(origin: torch.Tensor, direction: torch.Tensor, bound: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Slab test: ray parameters (B,), (B,) where o + t d enters / leaves [-bound, bound]^3 (t >= 0)."""
    inv = 1.0 / torch.where(direction.abs() < 1e-12, torch.full_like(direction, 1e-12), direction)
    t0 = (-bound - origin) * inv
    t1 = (bound - origin) * inv
    t_near = torch.minimum(t0, t1).amax(1).clamp_min(0.0)
    t_far = torch.maximum(t0, t1).amin(1)
    return t_near, t_far


def _rays(bank: RayBank, view: torch.Tensor, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    pix = torch.cat([uv, torch.ones(len(uv), 1)], 1)
    direction = torch.einsum("bij,bj->bi", bank.cam_rot[view], pix)
    return bank.cam_origin[view], direction


def sample_rays(bank: RayBank, n_fg: int, n_bg: int, generator: torch.Generator,
                ring_fraction: float = 0.5) -> RayBatch:
    """Draw ``n_fg`` foreground rays uniformly over all object pixels of all views, and ``n_bg``
    background rays: ``ring_fraction`` of them from the ring around the masks, the rest uniformly."""
    fi = torch.randint(len(bank.fg_view), (n_fg,), generator=generator)
    if len(bank.bg_view) == 0:
        n_bg = 0
    n_ring = int(round(n_bg * ring_fraction)) if len(bank.bg_ring) else 0
    bi = torch.cat([
        bank.bg_ring[torch.randint(max(len(bank.bg_ring), 1), (n_ring,), generator=generator)],
        torch.randint(max(len(bank.bg_view), 1), (n_bg - n_ring,), generator=generator)])
    view = torch.cat([bank.fg_view[fi], bank.bg_view[bi]])
    uv = torch.cat([bank.fg_uv[fi], bank.bg_uv[bi]])
    # jitter inside the pixel for background rays only: foreground rays must hit their depth
    if n_bg:
        uv[n_fg:] += torch.rand(n_bg, 2, generator=generator) - 0.5
    origin, direction = _rays(bank, view, uv)
    t_near, t_far = cube_interval(origin, direction)
    depth = torch.cat([bank.fg_depth[fi], bank.bg_depth[bi]])
    rgb = torch.cat([bank.fg_rgb[fi], torch.zeros(n_bg, 3)])
    return RayBatch(origin, direction, t_near, t_far, depth, rgb, bank.view_weight[view], n_fg)
