"""Pose and shape metrics (SPEC section 7; FoundationPose / PoseCNN protocol).

- ADD: mean ||T_est x - T_gt x|| over model points.
- ADD-S: mean over ground-truth-posed points of the distance to the nearest estimated-posed point.
- AUC: area under the accuracy-threshold curve, thresholds 0 to 0.1 m on a 1 mm grid (trapezoid),
  divided by 0.1, times 100.
- Chamfer distance: 0.5 (mean NN pred->gt + mean NN gt->pred), in centimetres.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .camera import transform_points
from .se3 import inverse

AUC_MAX_THRESHOLD_M = 0.1
AUC_STEP_M = 0.001


def _check_pose(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name}: expected a (4, 4) pose, got {T.shape}")
    return T


def add(T_est: np.ndarray, T_gt: np.ndarray, points: np.ndarray) -> float:
    """ADD (metres) of one pose; ``points`` (M, 3) in the object frame. Infinite for a non-finite pose."""
    T_est, T_gt = _check_pose(T_est, "T_est"), _check_pose(T_gt, "T_gt")
    if not np.all(np.isfinite(T_est)):
        return float("inf")
    return float(np.linalg.norm(transform_points(T_est, points) - transform_points(T_gt, points), axis=1).mean())


def adds(T_est: np.ndarray, T_gt: np.ndarray, points: np.ndarray) -> float:
    """ADD-S (metres): mean distance from each GT-posed point to the nearest estimated-posed point."""
    T_est, T_gt = _check_pose(T_est, "T_est"), _check_pose(T_gt, "T_gt")
    if not np.all(np.isfinite(T_est)):
        return float("inf")
    dist, _ = cKDTree(transform_points(T_est, points)).query(transform_points(T_gt, points), k=1)
    return float(dist.mean())


def auc(errors_m: np.ndarray, max_threshold: float = AUC_MAX_THRESHOLD_M, step: float = AUC_STEP_M) -> float:
    """AUC (0-100) of the accuracy-threshold curve for errors in metres (inf counts as a failure)."""
    e = np.asarray(errors_m, dtype=np.float64).reshape(-1)
    if e.size == 0:
        raise ValueError("auc: no errors given")
    e = np.where(np.isnan(e), np.inf, e)
    n_steps = int(round(max_threshold / step))
    thresholds = np.linspace(0.0, max_threshold, n_steps + 1)
    accuracy = (e[None, :] <= thresholds[:, None]).mean(axis=1)
    return float(np.trapezoid(accuracy, thresholds) / max_threshold * 100.0) if hasattr(np, "trapezoid") \
        else float(np.trapz(accuracy, thresholds) / max_threshold * 100.0)


def chamfer_distance_cm(pred_points: np.ndarray, gt_points: np.ndarray) -> float:
    """Symmetric Chamfer distance in centimetres between two (M, 3) / (K, 3) point sets in metres."""
    p = np.asarray(pred_points, dtype=np.float64)
    g = np.asarray(gt_points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"pred_points: expected non-empty (M, 3), got {p.shape}")
    if g.ndim != 2 or g.shape[1] != 3 or len(g) == 0:
        raise ValueError(f"gt_points: expected non-empty (K, 3), got {g.shape}")
    d_pg, _ = cKDTree(g).query(p, k=1)
    d_gp, _ = cKDTree(p).query(g, k=1)
    return float(0.5 * (d_pg.mean() + d_gp.mean()) * 100.0)


def align_to_first_frame(poses_est: list[np.ndarray], T_gt0: np.ndarray) -> list[np.ndarray]:
    """Express a trajectory whose object frame was set by frame 0 in the ground-truth object frame.

    With an estimated object frame ``o'`` (frame 0 defines it) and the true one ``o``, the fixed
    change of frame is ``A = inv(T_est0) @ T_gt0`` (o -> o'), so each estimate becomes
    ``T_est_i @ A``; frame 0 then equals ground truth exactly.
    """
    T0 = _check_pose(poses_est[0], "poses_est[0]")
    A = inverse(T0) @ _check_pose(T_gt0, "T_gt0")
    return [np.asarray(T, dtype=np.float64) @ A for T in poses_est]


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points uniformly on a triangle mesh's surface (area-weighted), deterministic."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        raise ValueError("sample_surface: mesh has zero area")
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    return a[:, None] * tri[idx, 0] + b[:, None] * tri[idx, 1] + c[:, None] * tri[idx, 2]
