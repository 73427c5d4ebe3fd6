"""Uncertainty-aware pose selection (SPEC section 3; paper section 3.3, "Pose Selection").

A refined hypothesis is dropped when its uncertainty rate exceeds T_u or its seen IoU is below
T_s; the best-scoring of the rest wins. When every hypothesis is dropped the unfiltered best is
returned and flagged low-confidence: selection never fails and never returns nothing. Non-finite
scores or metrics count as the worst possible value, never as a crash.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Selection:
    """Which hypothesis was chosen and how."""

    index: int
    """Index of the chosen hypothesis."""
    low_confidence: bool
    """True when every hypothesis failed the uncertainty filters (fallback to the unfiltered best)."""
    kept: np.ndarray
    """(N,) bool hypotheses that passed the filters."""


def _as_1d(x, name: str, n: int | None = None) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).reshape(-1) if np.ndim(x) else np.asarray([x], dtype=np.float64)
    if n is not None and a.size != n:
        raise ValueError(f"{name}: expected {n} values, got {a.size}")
    return a


def uncertainty_filter(seen_iou: np.ndarray, uncertainty_rate: np.ndarray, t_u: float = 0.5,
                       t_s: float = 0.5) -> np.ndarray:
    """(N,) bool: keep where uncertainty_rate <= T_u and seen_iou >= T_s (NaN fails both)."""
    s = _as_1d(seen_iou, "seen_iou")
    u = _as_1d(uncertainty_rate, "uncertainty_rate", s.size)
    with np.errstate(invalid="ignore"):
        return (u <= t_u) & (s >= t_s)


def select_pose(scores: np.ndarray, seen_iou: np.ndarray, uncertainty_rate: np.ndarray,
                t_u: float = 0.5, t_s: float = 0.5) -> Selection:
    """Pick the best-scoring hypothesis that passes the uncertainty filters (or the fallback).

    Args:
        scores: (N,) higher is better.
        seen_iou, uncertainty_rate: (N,) per hypothesis (SPEC section 2).
        t_u, t_s: the thresholds T_u and T_s.
    """
    sc = _as_1d(scores, "scores")
    if sc.size == 0:
        raise ValueError("scores: no hypotheses to select from")
    kept = uncertainty_filter(seen_iou, uncertainty_rate, t_u, t_s)
    if kept.size != sc.size:
        raise ValueError(f"seen_iou: expected {sc.size} values, got {kept.size}")
    ranked = np.where(np.isfinite(sc), sc, -np.inf)
    if kept.any():
        idx = np.flatnonzero(kept)
        return Selection(int(idx[np.argmax(ranked[idx])]), False, kept)
    return Selection(int(np.argmax(ranked)), True, kept)
