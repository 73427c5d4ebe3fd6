"""Depth sensor noise for synthetic frames: a structured-light (Kinect v1-like) model.

Applied to exact planar depth, in this order (parameters in :class:`KinectNoise`, all written to
``meta.json``):

1. **lateral noise**: each pixel within 2 pixels of a depth edge reads the depth of a neighbour
   displaced by N(0, sigma_lateral) pixels (nearest neighbour), which frays depth edges;
2. **missing readings at depth edges**: where the clean depth jumps by more than
   ``edge_jump`` within a 3 x 3 neighbourhood, a reading is dropped with probability ``edge_drop``;
3. **missing readings at grazing angles**: where the surface normal (from the clean depth's
   gradient) is more than ``grazing_deg`` away from the viewing ray;
4. **axial noise**: Gaussian, sigma(z) = sigma_0 + sigma_2 (z - z_0)^2 (Nguyen, Izadi and
   Lovell, 3DIMPVT 2012: 1.2 mm + 1.9 mm/m^2 (z - 0.4 m)^2);
5. **quantisation** in disparity: d = f b / z rounded to 1/``subpixel`` pixel (f = fx, baseline
   b), then z = f b / d;
6. **holes**: a Poisson number (mean ``holes``) of elliptic blobs of missing readings, radii up to
   ``hole_radius`` pixels at 640 pixels width (scaled with the width);
7. readings outside [``min_range``, ``max_range``] are dropped.

``none`` leaves the depth exact (the files then hold it rounded to whole millimetres).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class KinectNoise:
    """Parameters of the Kinect-like depth noise (see the module docstring for the model)."""

    sigma_0: float = 0.0012
    sigma_2: float = 0.0019
    z_0: float = 0.4
    sigma_lateral: float = 0.5
    edge_jump: float = 0.02
    edge_drop: float = 0.7
    grazing_deg: float = 78.0
    baseline: float = 0.075
    subpixel: float = 8.0
    holes: float = 2.0
    hole_radius: float = 6.0
    min_range: float = 0.2
    max_range: float = 5.0

    def to_dict(self) -> dict:
        return {"model": "kinect", **dataclasses.asdict(self)}


def grazing_mask(depth: np.ndarray, K: np.ndarray, max_deg: float) -> np.ndarray:
    """(H, W) bool: pixels whose surface normal is more than ``max_deg`` from the viewing ray.

    Normals from central differences of the back-projected points (float32, component-wise; the
    angle test is done on squared cosines, no trigonometry per pixel). Pixels without a defined
    normal are not marked.
    """
    h, w = depth.shape
    z = depth.astype(np.float32)
    xs = ((np.arange(w, dtype=np.float32) - np.float32(K[0, 2])) / np.float32(K[0, 0]))[None, :]
    ys = ((np.arange(h, dtype=np.float32) - np.float32(K[1, 2])) / np.float32(K[1, 1]))[:, None]
    X, Y = xs * z, ys * z

    def grad(a: np.ndarray, axis: int) -> np.ndarray:
        g = np.zeros_like(a)
        if axis == 1:
            np.subtract(a[:, 2:], a[:, :-2], out=g[:, 1:-1])
        else:
            np.subtract(a[2:], a[:-2], out=g[1:-1])
        return g

    ux, uy, uz = grad(X, 1), grad(Y, 1), grad(z, 1)
    vx, vy, vz = grad(X, 0), grad(Y, 0), grad(z, 0)
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    dot = nx * X + ny * Y + nz * z
    n2 = (nx * nx + ny * ny + nz * nz) * (X * X + Y * Y + z * z)
    c2 = np.float32(np.cos(np.deg2rad(max_deg)) ** 2)
    return (n2 > 0) & (dot * dot < c2 * n2)


def apply_kinect_noise(depth: np.ndarray, K: np.ndarray, rng: np.random.Generator,
                       params: KinectNoise = KinectNoise()) -> np.ndarray:
    """Noisy copy of ``depth`` (H, W) float32 metres (0 = no reading); ``K`` (3, 3).

    Deterministic for a given ``rng`` state.
    """
    import cv2

    d = np.asarray(depth, np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth: expected (H, W), got {d.shape}")
    h, w = d.shape
    valid = d > 0
    kernel = np.ones((3, 3), np.uint8)
    far = np.where(valid, d, np.float32(params.max_range * 2))  # background counts as far away
    jump = cv2.dilate(far, kernel) - cv2.erode(far, kernel)
    edge = jump > params.edge_jump
    # 1. lateral noise: read a jittered neighbour (nearest). Only a pixel near a depth edge can
    #    read a noticeably different depth, so only those draw offsets (the rest would read
    #    their smooth neighbourhood, an effect far below the axial noise).
    out = d.copy()
    band = cv2.dilate(edge.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    if params.sigma_lateral > 0 and band.any():
        vv, uu = np.nonzero(band)
        du = np.rint(params.sigma_lateral * rng.standard_normal(len(uu), dtype=np.float32)).astype(np.int64)
        dv = np.rint(params.sigma_lateral * rng.standard_normal(len(vv), dtype=np.float32)).astype(np.int64)
        out[vv, uu] = d[np.clip(vv + dv, 0, h - 1), np.clip(uu + du, 0, w - 1)]
    # 2. depth edges (on the clean depth).
    drop = edge & (rng.random((h, w), dtype=np.float32) < params.edge_drop)
    # 3. grazing angles.
    drop |= valid & grazing_mask(d, K, params.grazing_deg) & ~edge
    # 4. axial noise.
    z = out.copy()
    has = out > 0
    zs = z[has]
    sigma = np.float32(params.sigma_0) + np.float32(params.sigma_2) * (zs - np.float32(params.z_0)) ** 2
    z[has] = zs + rng.standard_normal(len(zs), dtype=np.float32) * sigma
    # 5. disparity quantisation.
    fb = np.float32(K[0, 0] * params.baseline)
    sub = np.float32(params.subpixel)
    with np.errstate(divide="ignore", invalid="ignore"):
        disp = np.round(fb / z * sub) / sub
        z = np.where(disp > 0, fb / disp, np.float32(0.0))
    # 6. holes.
    holes = np.zeros((h, w), np.uint8)
    scale = w / 640.0
    for _ in range(rng.poisson(params.holes)):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        ax = rng.uniform(1.0, params.hole_radius) * scale
        ay = rng.uniform(1.0, params.hole_radius) * scale
        cv2.ellipse(holes, (int(cx), int(cy)), (max(1, int(round(ax))), max(1, int(round(ay)))),
                    float(rng.uniform(0, 180)), 0, 360, 1, -1)
    drop |= holes > 0
    # 7. range.
    keep = (out > 0) & ~drop & (z >= params.min_range) & (z <= params.max_range) & np.isfinite(z)
    return np.where(keep, z, 0.0).astype(np.float32)
