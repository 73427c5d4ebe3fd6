"""The memory pool P (paper section 3.3, "Memory Pool"; SPEC section 3).

The first frame joins when its seen IoU exceeds T_conf (the paper: always; a registration that
failed the uncertainty filters would teach the next rebuild a wrong view, so here it waits for the
first confident frame), or always when its pose is exact (a first-frame start defines the object
frame with it). A later frame joins when

- its rotational geodesic distance to the *last frame added* exceeds T_geo (viewpoint novelty), and
- its seen IoU exceeds T_conf (the image-filtering strategy; off in the ``no_pool_filter`` ablation), and
- the pool holds fewer than ``pool_max`` frames.

When the pool is full (``when_full="replace"``, the default), a frame that passes the other two tests
replaces the entry whose viewpoint is closest to another entry's, provided the newcomer lies farther
from the remaining entries than that entry did (the pool's viewpoints spread out, never bunch up); the
first frame is never replaced. So completion goes on over sequences far longer than 30 frames (not in
the paper, whose sequences are short; ``when_full="keep"`` keeps the first 30 frames).

Each entry keeps the frame (RGB-D, mask, K) with its *estimated* pose, which is what a rebuild trains on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..se3 import geodesic_angle


@dataclass
class PoolEntry:
    """One pooled frame."""

    index: int
    """Frame index in the sequence."""
    frame: object
    """A ``core.sequence.Frame`` whose ``pose`` is the estimated (4, 4) object-to-camera pose."""
    seen_iou: float
    """Seen IoU of the estimate when the frame joined."""

    @property
    def pose(self) -> np.ndarray:
        return self.frame.pose  # type: ignore[attr-defined]


def admission(pool_size: int, last_pose: np.ndarray | None, pose: np.ndarray, seen_iou: float, t_geo_deg: float,
              t_conf: float, pool_max: int, use_filter: bool = True, trusted: bool = False) -> tuple[bool, str]:
    """Whether a frame joins the pool, and why (or why not).

    Args:
        pool_size: frames in the pool now.
        last_pose: (4, 4) pose of the last frame added, None for an empty pool.
        pose: (4, 4) estimated pose of the candidate.
        seen_iou: its seen IoU (NaN fails the filter).
        t_geo_deg, t_conf, pool_max: the thresholds T_geo (degrees), T_conf and the pool size limit.
        use_filter: apply the T_conf filter (False: the ``no_pool_filter`` ablation).
        trusted: the pose is exact, not an estimate (frame 0 of a first-frame start): no T_conf test.

    Returns:
        (joins, reason) with reason one of "first", "added", "full", "close_view", "low_confidence", "no_pose".
    """
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"pose: expected (4, 4), got {pose.shape}")
    if not np.all(np.isfinite(pose)):
        return False, "no_pose"
    confident = trusted or not use_filter or seen_iou > t_conf  # written so that NaN fails
    if last_pose is None or pool_size == 0:
        return (True, "first") if confident else (False, "low_confidence")
    if pool_size >= pool_max:
        return False, "full"
    if math.degrees(float(geodesic_angle(last_pose, pose))) <= t_geo_deg:
        return False, "close_view"
    if not confident:
        return False, "low_confidence"
    return True, "added"


def replacement(poses: np.ndarray, pose: np.ndarray) -> int | None:
    """Which entry a new frame replaces in a full pool, or None when it would not spread the viewpoints.

    Args:
        poses: (N, 4, 4) poses of the pool's entries (entry 0, the first frame, is never replaced).
        pose: (4, 4) the newcomer's pose.

    Returns:
        the index j (>= 1) of the entry whose rotation is closest to another entry's, when the newcomer's
        rotation is farther from every other entry (j excluded) than j was from its nearest; else None.
    """
    n = len(poses)
    if n < 2:
        return None
    R = np.asarray(poses, dtype=np.float64)[:, :3, :3]
    D = geodesic_angle(R[:, None], R[None])
    np.fill_diagonal(D, np.inf)
    nn = D.min(axis=1)
    nn[0] = np.inf  # keep the first frame
    j = int(np.argmin(nn))
    d_new = np.array(geodesic_angle(R, np.asarray(pose, dtype=np.float64)[None]), dtype=np.float64)
    d_new[j] = np.inf
    return j if float(d_new.min()) > float(nn[j]) else None


class MemoryPool:
    """The pool P: at most ``pool_max`` frames, admitted by :func:`admission`; see the module docstring for a full pool."""

    def __init__(self, t_geo_deg: float = 10.0, t_conf: float = 0.5, pool_max: int = 30, use_filter: bool = True,
                 when_full: str = "keep") -> None:
        if when_full not in ("keep", "replace"):
            raise ValueError(f"when_full: expected 'keep' or 'replace', got {when_full!r}")
        self.t_geo_deg = float(t_geo_deg)
        self.t_conf = float(t_conf)
        self.pool_max = int(pool_max)
        self.use_filter = bool(use_filter)
        self.when_full = when_full
        self.entries: list[PoolEntry] = []
        self.n_offered = 0
        self.n_added = 0
        """Frames added so far, replacements included (a counter that the rebuild trigger compares against)."""
        self.n_replaced = 0

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def last(self) -> PoolEntry | None:
        return self.entries[-1] if self.entries else None

    def offer(self, index: int, frame, seen_iou: float, trusted: bool = False) -> tuple[bool, str]:
        """Offer a frame (its ``pose`` = the estimate, or exact when ``trusted``); add it when
        :func:`admission` says so."""
        self.n_offered += 1
        last = self.last
        joins, reason = admission(len(self.entries), None if last is None else last.pose, frame.pose, seen_iou,
                                  self.t_geo_deg, self.t_conf, self.pool_max, self.use_filter, trusted)
        if reason == "full" and self.when_full == "replace":
            would, _ = admission(len(self.entries), last.pose, frame.pose, seen_iou, self.t_geo_deg, self.t_conf,
                                 len(self.entries) + 1, self.use_filter, trusted)
            j = replacement(self.poses(), frame.pose) if would else None
            if j is not None:
                del self.entries[j]
                self.entries.append(PoolEntry(index=int(index), frame=frame, seen_iou=float(seen_iou)))
                self.n_added += 1
                self.n_replaced += 1
                return True, "replaced"
        if joins:
            self.entries.append(PoolEntry(index=int(index), frame=frame, seen_iou=float(seen_iou)))
            self.n_added += 1
        return joins, reason

    def poses(self) -> np.ndarray:
        """(|P|, 4, 4) estimated poses in insertion order."""
        return np.stack([e.pose for e in self.entries]) if self.entries else np.zeros((0, 4, 4))
