"""Pose estimation: hypotheses, render-and-compare refinement, uncertainty-aware selection, tracking (SPEC section 3).

Entry point: :class:`PoseEstimator` (``register(frame)``, ``track(frame, prev_pose)``,
``set_model(mesh)``) with :class:`PoseSettings`. A learned refiner or scorer plugs in by
implementing :class:`Refiner` / :class:`Scorer`. See ``docs/pose.md``.
"""

from .estimator import PoseEstimator, PoseResult
from .refiner import Refiner, RenderCompareRefiner
from .scorer import RenderCompareScorer, Scorer, ScoreDetails
from .selection import Selection, select_pose, uncertainty_filter
from .settings import PoseSettings

__all__ = [
    "PoseEstimator", "PoseResult", "PoseSettings", "Refiner", "RenderCompareRefiner", "Scorer",
    "RenderCompareScorer", "ScoreDetails", "Selection", "select_pose", "uncertainty_filter",
]
