"""Measuring a mask source on a sequence: only frame 0's mask given, IoU against the sequence's own masks.

The stand-in prior for a measurement without the pose engine is the ground-truth pose's projection,
perturbed by a rotation of ``deg`` about a random axis through the object centre and a translation of
``mm`` in a random direction per frame (what a tracked pose a few mm / degrees off would project).
"""

from __future__ import annotations

import time
from pathlib import Path
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from ..se3 import so3_exp
from ..sequence import Frame
from .base import MaskSource, mask_iou
from .prior import Prior, render_prior


def perturb_pose(T: np.ndarray, center: np.ndarray, mm: float, deg: float, rng: np.random.Generator) -> np.ndarray:
    """(4, 4) ``T`` rotated by ``deg`` about a random axis through the object point ``center`` (3,) and
    moved ``mm`` millimetres in a random direction (camera frame)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dR = so3_exp(axis * np.deg2rad(deg))
    c = T[:3, :3] @ center + T[:3, 3]
    step = rng.normal(size=3)
    step *= mm / 1000.0 / np.linalg.norm(step)
    out = T.copy()
    out[:3, :3] = dR @ T[:3, :3]
    out[:3, 3] = dR @ (T[:3, 3] - c) + c + step
    return out


def gt_prior_fn(mesh, mm: float, deg: float, seed: int = 0, rasterizer=None) -> Callable[[Frame], Prior | None]:
    """A function frame -> (mask, depth) of ``mesh`` rendered at the frame's perturbed ground-truth pose
    (None when the frame has no pose)."""
    if rasterizer is None:
        from ..raster import get_rasterizer

        rasterizer = get_rasterizer()
    rng = np.random.default_rng(seed)
    center = mesh.center

    def prior(frame: Frame) -> Prior | None:
        if frame.pose is None:
            return None
        T = perturb_pose(frame.pose, center, mm, deg, rng)
        h, w = frame.depth.shape
        return render_prior(mesh, frame.K, T, h, w, rasterizer)

    return prior


def run_prior_fn(run_dir, names: list[str], rasterizer=None) -> Callable[[Frame], Prior | None]:
    """A function frame -> the prior a RUN's loop saw: the run's start model (``RUN/model/initial.ply``)
    rendered where the loop predicted the object (None where the run has no pose before the frame). The
    prediction is the tracker's start (``core.pose.estimator.predict_pose``, the run's ``track_velocity``)
    from the run's two poses before the frame when the frame before was tracked with confidence
    (``frames.csv``: ok, not low-confidence, anchored or relocalised), else the pose of the frame before.
    Replays a mask source on the priors of a real run: a model from two views, with its unseen side guessed,
    at tracked poses (the flip test's replacements are not in ``frames.csv``; after one the replay predicts
    where the loop did not)."""
    from ..mesh import load_mesh
    from ..pose.estimator import predict_pose
    from ..run_folder import read_frames_csv, read_run_poses, read_summary

    if rasterizer is None:
        from ..raster import get_rasterizer

        rasterizer = get_rasterizer()
    run_dir = Path(run_dir)
    model = run_dir / "model" / "initial.ply"
    if not model.is_file():
        raise FileNotFoundError(f"prior run {run_dir}: no start model {model}")
    mesh = load_mesh(model)
    poses = read_run_poses(run_dir, names)
    rows = {str(r.get("name")): r for r in read_frames_csv(run_dir)}
    velocity = float(read_summary(run_dir).get("settings", {}).get("pose", {}).get("track_velocity", 1.0))
    index = {n: i for i, n in enumerate(names)}
    finite = lambda T: T is not None and bool(np.all(np.isfinite(T)))

    def tracked_confidently(i: int) -> bool:
        r = rows.get(names[i])
        return (r is not None and r.get("status") == "ok"
                and not any(int(r.get(k) or 0) for k in ("low_confidence", "anchored", "relocalized")))

    def prior(frame: Frame) -> Prior | None:
        i = index.get(frame.name, 0)
        T = poses[i - 1] if i > 0 else None
        if not finite(T):
            return None
        if i >= 2 and finite(poses[i - 2]) and tracked_confidently(i - 1):
            T = predict_pose(poses[i - 2], T, mesh.center, mesh.radius, velocity)
        h, w = frame.depth.shape
        return render_prior(mesh, frame.K, T, h, w, rasterizer)

    return prior


@dataclass
class TrackResult:
    """Per-frame figures of one source over one sequence (frames 1..N-1)."""

    names: list[str] = field(default_factory=list)
    iou: list[float | None] = field(default_factory=list)
    """IoU against the sequence's mask, None where the sequence has none"""
    ms: list[float] = field(default_factory=list)
    collapsed: list[bool] = field(default_factory=list)

    def summary(self) -> dict:
        ious = np.array([v for v in self.iou if v is not None], dtype=np.float64)
        ms = np.array(self.ms, dtype=np.float64)
        return {
            "frames": len(self.names), "scored_frames": int(ious.size),
            "mean_iou": float(ious.mean()) if ious.size else None,
            "min_iou": float(ious.min()) if ious.size else None,
            "collapses": int(sum(self.collapsed)),
            "median_ms": float(np.median(ms)) if ms.size else None,
            "p90_ms": float(np.percentile(ms, 90)) if ms.size else None,
        }


def track_sequence(frames: Iterable[Frame], source: MaskSource,
                   prior: Callable[[Frame], Prior | None] | None = None, prior_depth: bool = True) -> TrackResult:
    """Run ``source`` over ``frames`` given only the first frame's mask; score every later frame that has a mask.

    ``prior(frame)`` supplies the prior's mask and depth (None: no prior); its time is not counted.
    ``prior_depth`` False passes the mask only.
    """
    it = iter(frames)
    f0 = next(it)
    if f0.mask is None:
        raise ValueError(f"frames: the first frame ({f0.name!r}) has no mask")
    source.start(f0, f0.mask)
    out = TrackResult()
    for f in it:
        p = prior(f) if prior is not None else None
        pm, pd, pu = (None, None, None) if p is None else p
        if not prior_depth:
            pd = pu = None
        truth = f.mask
        given = Frame(f.rgb, f.depth, f.K, None, None, f.name)  # the source must not see the answer
        t = time.perf_counter()
        m, info = source.mask(given, pm, pd, pu)
        out.ms.append((time.perf_counter() - t) * 1000.0)
        out.names.append(f.name)
        out.iou.append(None if truth is None else mask_iou(m, truth))
        out.collapsed.append(bool(info.collapsed))
    return out
