"""The pose engine: first-frame registration from N_v x N_in hypotheses, and tracking (SPEC section 3).

``register(frame)``: hypotheses -> refine each (``iters_register`` iterations) -> score ->
uncertainty filters (T_u, T_s) -> best, or the unfiltered best flagged ``low_confidence``.
``track(frame, prev_pose)``: the previous pose is the only hypothesis, refined ``iters_track``
times, then measured (seen IoU, uncertainty rate) for the completion logic. Two additions to the
paper's protocol, both settings: a constant-velocity start (``track_velocity``) and, after
``relocalize_after`` frames in a row that fail the filters on the model's seen surface, a fresh
registration that replaces the tracked pose when it passes the filters and scores higher.

A bad frame (no mask, empty mask, no valid depth in the mask) gives a :class:`PoseResult` with
that ``status`` instead of an exception: ``pose`` is None from ``register`` and the previous pose
from ``track``, and the metrics are NaN (unknown, so a ``seen_iou < T`` test stays False).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..mesh import ObjectMesh, simplified
from ..raster import get_rasterizer
from .hypotheses import first_frame_hypotheses
from .observation import FRAME_OK, check_frame, prepare_observation
from .flips import FlipTest, principal_flips, warm_lab_tables
from .keypoints import KeypointViews
from ..camera import crop_intrinsics_batch
from .model_arrays import check_poses, model_arrays
from .refiner import Refiner, RenderCompareRefiner
from .scorer import RenderCompareScorer, Scorer, ScoreDetails
from .selection import Selection, select_pose
from .settings import PoseSettings

MAX_PREDICTED_DEG = 20.0
"""Largest frame-to-frame rotation the constant-velocity prediction extrapolates."""


def predict_pose(before: np.ndarray, prev: np.ndarray, center: np.ndarray, radius: float,
                 velocity: float = 1.0) -> np.ndarray:
    """Constant-velocity prediction: (4, 4) ``prev`` moved on by ``velocity`` times the camera-frame motion
    from (4, 4) ``before`` to ``prev``. ``prev`` itself when ``velocity`` <= 0 or the step is implausible:
    over ``MAX_PREDICTED_DEG``, or moving the object's centre (``center``, (3,) in the object frame) by
    more than ``radius``."""
    if velocity <= 0:
        return prev
    from ..se3 import se3_exp, se3_log

    step = velocity * se3_log(prev @ np.linalg.inv(before))
    c = prev[:3, :3] @ center + prev[:3, 3]
    moved = se3_exp(step)
    shift = moved[:3, :3] @ c + moved[:3, 3] - c  # how far the object centre would move
    if np.degrees(np.linalg.norm(step[3:])) > MAX_PREDICTED_DEG or np.linalg.norm(shift) > radius:
        return prev
    return moved @ prev


@dataclass
class PoseResult:
    """The outcome of registering or tracking one frame."""

    pose: np.ndarray | None
    """(4, 4) object-to-camera estimate; None when registration had nothing to work with."""
    score: float = float("nan")
    """Score of the chosen hypothesis (scorer units; higher is better)."""
    seen_iou: float = float("nan")
    """IoU of the seen part of the rendered model with the observed mask (SPEC section 2)."""
    uncertainty_rate: float = float("nan")
    """Fraction of the rendered model that is unseen (SPEC section 2)."""
    low_confidence: bool = False
    """True when no hypothesis passed the T_u / T_s filters and the unfiltered best was used."""
    status: str = FRAME_OK
    """"ok", or why the frame could not be used: "no_mask", "empty_mask", "no_depth"."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds per stage: hypotheses, refine, score, select, total."""
    n_hypotheses: int = 0
    n_kept: int = 0
    """Hypotheses that passed the uncertainty filters."""
    relocalized: bool = False
    """True when tracking had lost confidence and this pose comes from a fresh registration."""
    ambiguous: bool = False
    """True when the frame cannot decide between the pose and a 180-degree flip of it
    (``core/pose/flips.py``): a flip fits the geometry as well and appearance cannot tell them apart,
    or, with a partial model, the pose's seen texture does not explain the frame's colours. Tracked
    frames inherit the last flip check's verdict."""
    flipped: bool = False
    """True when the flip test replaced the pose by one of its flips."""
    anchored: bool = False
    """True when keypoint matches to the posed start views replaced the pose (``core/pose/keypoints.py``)."""

    @property
    def ok(self) -> bool:
        return self.status == FRAME_OK


def confidence_details(rasterizer, model: ObjectMesh, frame, poses: np.ndarray, size: int,
                       margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Uncertainty rate and seen IoU through ``core.confidence`` (for scorers without ``evaluate``).

    Returns ((N,) uncertainty rate, (N,) seen IoU), measured in crops around each pose.
    """
    from ..confidence import confidence, crop_masks

    m = model_arrays(model)
    Kc = crop_intrinsics_batch(frame.K, poses, m.center, m.radius, size, margin)
    r = rasterizer.render(model, Kc, poses, size, size, maps=("uncertainty",))
    test = crop_masks(frame.mask, frame.K, Kc, size, size)
    return confidence(r, test)


class PoseEstimator:
    """Registration and tracking of one object model.

    Args:
        model: the object model (``core.mesh.ObjectMesh``: vertex colours and uncertainty).
        anchor: the model whose seen surface the flip test trusts (default ``model``): the start's
            model, built from posed references or given. Later models (``set_model``) learnt part
            of their texture from tracked frames, which carry the tracker's own pose belief.
        settings: :class:`PoseSettings` (the paper's protocol by default).
        refiner: used on the first frame (default :class:`RenderCompareRefiner` at ``refine_size``).
        scorer: ranks hypotheses (default :class:`RenderCompareScorer`).
        track_refiner: used when tracking (default: a render-and-compare refiner at
            ``track_size``, or ``refiner`` when one was given).
    """

    def __init__(self, model: ObjectMesh, settings: PoseSettings | None = None, refiner: Refiner | None = None,
                 scorer: Scorer | None = None, track_refiner: Refiner | None = None,
                 anchor: ObjectMesh | None = None) -> None:
        self.settings = settings or PoseSettings()
        s = self.settings
        self._rasterizer = get_rasterizer(s.rasterizer)
        self.refiner: Refiner = refiner or RenderCompareRefiner(s, s.refine_size, self._rasterizer)
        self.track_refiner: Refiner = track_refiner or (
            refiner if refiner is not None else RenderCompareRefiner(s, s.track_size, self._rasterizer))
        self.scorer: Scorer = scorer or RenderCompareScorer(s, self._rasterizer)
        self.model = model
        self._history: list[np.ndarray] = []
        self._flip_test = FlipTest(self._rasterizer, size=128, margin=s.crop_margin, depth_tol=s.score_depth_tol)
        if s.flip_test:
            warm_lab_tables()
        self._since_flip_check = 0
        self._ambiguous = False
        self._low_run = 0
        self._next_try = self.settings.relocalize_after
        self._keypoints: KeypointViews | None = None
        self._since_kp = 0
        self.set_model(model)
        self.set_anchor(anchor if anchor is not None else model)

    def set_model(self, model: ObjectMesh) -> None:
        """Swap the object model (the online loop rebuilds it); later calls use the new one."""
        if not isinstance(model, ObjectMesh):
            raise TypeError(f"model: expected core.mesh.ObjectMesh, got {type(model).__name__}")
        if len(model.faces) == 0:
            raise ValueError("model: has no faces")
        self.model = model
        self._flips = principal_flips(model)

    def set_anchor(self, model: ObjectMesh) -> None:
        """The model whose seen texture alone may overrule a tracked pose in the flip test (see ``__init__``).

        It must be in the same object frame as the models given to ``set_model`` (the online loop's
        rebuilds are: the references' poses fix the frame).
        """
        if not isinstance(model, ObjectMesh):
            raise TypeError(f"anchor: expected core.mesh.ObjectMesh, got {type(model).__name__}")
        self._anchor = model
        self._partial = bool(np.any(model.uncertainty >= 0.5))

    def set_keypoint_views(self, views) -> None:
        """Posed RGB-D views whose SIFT matches give pose evidence independent of the tracked pose.

        ``views``: frames (rgb, depth, K, mask, pose) in the models' object frame, e.g. the references
        of a "refs" start or frame 0 of a "first_frame" start; empty for none. Off with
        ``PoseSettings.keypoints = False``. Called again (the online loop's memory pool changed), it
        computes the features of new views only.
        """
        s = self.settings
        views = list(views)
        if not (views and s.keypoints):
            self._keypoints = None
        elif self._keypoints is None:
            self._keypoints = KeypointViews(views, inlier_dist=s.kp_inlier_dist, min_side=s.kp_side, max_side=s.kp_side)
        else:
            self._keypoints.update(views)  # features of views it already has are kept

    # ------------------------------------------------------------------ helpers

    def _keypoint_fit(self, obs, near: np.ndarray | None = None):
        """(all matches, the matches fitted, fit) of the frame against the keypoint views (those seen from nearest
        ``near``'s viewpoint): the posed views' matches when their fit has enough inliers, else all, the previous
        frame's included; fit None without enough inliers."""
        m = self._keypoints.match(obs, near)
        # The posed views speak first: the previous frame's pose is the tracker's own belief, and its matches
        # (usually the most) would otherwise outvote a posed view that disagrees with a drifted track.
        n = self.settings.kp_min_inliers
        posed = m.posed()
        fit = posed.fit(min_inliers=n)
        return (m, posed, fit) if fit is not None else (m, m, m.fit(min_inliers=n))

    def _remember(self, pose: np.ndarray, low_confidence: bool) -> None:
        """The frame just matched becomes the keypoints' previous-frame view at ``pose``, unless that pose is in doubt."""
        if not self.settings.kp_previous:
            return
        if low_confidence:
            self._keypoints.forget_previous()
        else:
            self._keypoints.remember(pose)

    def _check_keypoints(self, obs, pose: np.ndarray, d: ScoreDetails, i: int, refiner: Refiner, iters: int,
                         matched) -> tuple[np.ndarray, ScoreDetails, int, bool]:
        """Replace ``pose`` (row ``i`` of ``d``) by the keypoint pose, refined, when that explains ``kp_gain`` times
        the matches ``pose`` does and fits the depth about as well. Returns (pose, details, row, replaced)."""
        s = self.settings
        every, m, fit = matched
        if fit is None:
            return pose, d, i, False
        need = max(s.kp_min_inliers, s.kp_gain * max(int(m.support(pose)[0]), 1))
        if fit.n_inliers < need:
            return pose, d, i, False
        Q = self._refine(refiner, obs, fit.pose[None], iters, every.subset(fit.pose))
        if m.support(Q)[0] < need:
            return pose, d, i, False
        geo = self._flip_test.geometry(self.model, obs, np.concatenate([pose[None], Q]))
        if geo[1] < geo[0] - s.flip_geo_tol:
            return pose, d, i, False
        return Q[0].copy(), self._details(obs, Q), 0, True

    def _refine(self, refiner: Refiner, obs, poses: np.ndarray, iters: int, matches=None) -> np.ndarray:
        """``refiner.refine``, with the keypoint term when there are matches and the refiner takes them."""
        if matches is not None and len(matches) and isinstance(refiner, RenderCompareRefiner):
            return refiner.refine(self.model, obs, poses, iters, matches=matches)
        return refiner.refine(self.model, obs, poses, iters)

    def _check_flips(self, obs, pose: np.ndarray, d: ScoreDetails, i: int, refiner: Refiner, iters: int,
                     low_confidence: bool) -> tuple[np.ndarray, ScoreDetails, int, bool, bool]:
        """Test ``pose`` (row ``i`` of details ``d``) against its flips; see ``core/pose/flips.py``.

        Returns (pose, details, row, ambiguous, flipped): the details and row of the chosen pose.
        """
        s = self.settings
        from ..se3 import geodesic_angle

        F = refiner.refine(self.model, obs, pose[None] @ self._flips, iters)
        far = np.degrees(geodesic_angle(F[:, :3, :3], np.repeat(pose[None, :3, :3], len(F), 0))) > 30.0
        # Rivals fit the depth and silhouette about as well, on seen and unseen surface alike; only they are
        # scored and compared further (the others fit worse than the pose, whatever their colours say).
        geo = self._flip_test.geometry(self.model, obs, np.concatenate([pose[None], F]))
        F = F[[k for k in range(len(F)) if far[k] and geo[k + 1] >= geo[0] - s.flip_geo_tol]]
        if not len(F):
            return pose, d, i, self._undecided_alone(obs, pose, False), False
        df = self._details(obs, F)
        # Appearance votes come from the anchor's seen surface only: a rebuilt model's texture on
        # surface first seen in tracked frames was learnt under the tracker's poses, so it agrees
        # with them by construction and cannot vote against them (measured: suite, mustard hand,
        # full method, "corrected" into the flip at frame 50 by its own blurred, dark texture).
        anchor = self._anchor
        if anchor is self.model:
            pose_rate, anchor_rate = d.uncertainty_rate[i], df.uncertainty_rate
        else:
            rates = confidence_details(self._rasterizer, anchor, obs, np.concatenate([pose[None], F]),
                                       s.score_size, s.crop_margin)[0]
            pose_rate, anchor_rate = rates[0], rates[1:]
        # A rival whose visible surface is mostly unseen cannot be checked by appearance.
        checkable = [k for k in range(len(F)) if anchor_rate[k] <= s.t_u]
        unchecked = [k for k in range(len(F)) if k not in checkable]
        passes = ~((df.uncertainty_rate > s.t_u) | (df.seen_iou < s.t_s)) | low_confidence
        best, gain, undecided = None, 0.0, False
        if checkable:
            for k, v in zip(checkable, self._flip_test.compare(anchor, obs, pose, F[checkable])):
                if v.prefers_b(s.flip_min_pixels, s.flip_margin):
                    if passes[k] and v.err_a - v.err_b > gain:
                        best, gain = k, v.err_a - v.err_b
                elif not v.prefers_a(s.flip_min_pixels, s.flip_margin):
                    undecided = True
        if best is not None and pose_rate > s.t_u:
            # The pose shows mostly surface the anchor never saw: the few pixels both show cannot speak
            # for it, and a flip that shows seen surface instead is what a wrong pose looks like
            # (completion's case, as for relocalisation). Measured: suite, full method, mustard hand
            # tracked into the flip at frame 50 (rebuilt model voting), soup can hand at frame 76 (anchor
            # voting on 2-3 % of the pose's pixels).
            best, undecided = None, True
        if best is not None:
            pose, d, i, undecided = F[best].copy(), df, best, False
        if not undecided:
            undecided = self._undecided_alone(obs, pose, bool(unchecked))
        return pose, d, i, undecided, best is not None

    def _undecided_alone(self, obs, pose: np.ndarray, unchecked: bool) -> bool:
        """Whether the flip check leaves ``pose`` in doubt on its own texture's evidence: with a rival that no
        colour vote could check (``unchecked``), or with a partial start model."""
        if not (unchecked or self._partial):
            return False
        s = self.settings
        # A twin may hide in surface the model has never seen (its shape there is a guess): only the
        # pose's own seen texture can speak for it, against one flat colour on the same pixels.
        ratio, t = (x[0] for x in self._flip_test.explained(self._anchor, obs, pose[None]))
        if unchecked:  # a rival nobody can check: the pose needs its texture's support
            return not (ratio >= s.flip_support and t >= 2.0)
        return bool(ratio < -s.flip_support and t < -2.0)  # a partial model: its texture contradicts the frame

    def _details(self, obs, poses: np.ndarray, model: ObjectMesh | None = None) -> ScoreDetails:
        """Scores of (N, 4, 4) ``poses`` against the model, or against ``model`` standing in for it (the
        simplified model that ranks the hypotheses before pruning)."""
        model = self.model if model is None else model
        if isinstance(self.scorer, RenderCompareScorer):
            return self.scorer.evaluate(model, obs, poses)
        score = np.asarray(self.scorer.score(model, obs, poses), dtype=np.float64).reshape(-1)
        if score.size != len(poses):
            raise ValueError(f"scorer.score: returned {score.size} scores for {len(poses)} poses")
        unc, seen = confidence_details(self._rasterizer, model, obs, poses, self.settings.score_size,
                                       self.settings.crop_margin)
        nan = np.full(len(poses), np.nan)
        return ScoreDetails(score, nan, nan, nan, seen, unc, np.zeros(len(poses), np.int64))

    def predict(self, prev: np.ndarray) -> np.ndarray:
        """The tracking start for (4, 4) object-to-camera ``prev``: :func:`predict_pose` from the last two poses
        when ``prev`` is the last pose this estimator tracked confidently, else ``prev`` (once lost,
        extrapolating only flies further away). The online loop renders a tracked frame's mask prior at
        this pose too, so the mask source and the tracker start from the same place."""
        if not self.knows_motion(prev):
            return prev
        return predict_pose(self._history[0], prev, self.model.center, self.model.radius, self.settings.track_velocity)

    def knows_motion(self, prev: np.ndarray) -> bool:
        """Whether :meth:`predict` extrapolates from ``prev`` (the last two poses were tracked confidently), rather
        than returning ``prev`` itself."""
        h = self._history
        return len(h) == 2 and bool(np.allclose(h[1], prev, atol=1e-9))

    def refine_from(self, frame, start: np.ndarray) -> np.ndarray | None:
        """(4, 4): ``start`` refined on ``frame`` as a tracked pose is (the tracking refiner and iterations), with
        no keypoints, flip check or scoring, and no change to the estimator's state; None for a frame
        :meth:`track` would refuse. The loop's second look at a mask made without a motion prediction."""
        s = self.settings
        if self._bad_frame(frame) != FRAME_OK:
            return None
        obs = prepare_observation(frame, s.photo_blur)
        return self.track_refiner.refine(self.model, obs, check_poses(start, "start")[:1], s.iters_track)[0]

    def _bad_frame(self, frame) -> str:
        return check_frame(frame, self.settings.min_valid_pixels)

    # ------------------------------------------------------------------ API

    def register(self, frame) -> PoseResult:
        """First-frame pose from the N_v x N_in hypotheses (see the module docstring).

        Args:
            frame: a ``core.sequence.Frame`` (rgb, depth, K, mask).
        """
        t0 = time.perf_counter()
        s = self.settings
        status = self._bad_frame(frame)
        if status != FRAME_OK:
            return PoseResult(None, status=status, low_confidence=True,
                              timings={"total": time.perf_counter() - t0})
        obs = prepare_observation(frame, s.photo_blur)
        m = model_arrays(self.model)
        self._history = []
        hyps = first_frame_hypotheses(obs.depth, obs.mask, obs.K, m.center, m.radius, s.n_views, s.n_inplane,
                                      s.init_depth_offset)
        if hyps is None:
            return PoseResult(None, status="no_depth", low_confidence=True,
                              timings={"total": time.perf_counter() - t0})
        matched = None
        if self._keypoints is not None:
            matched = self._keypoint_fit(obs)
            if matched[2] is not None:  # the keypoint pose competes as one more hypothesis
                hyps = np.concatenate([matched[2].pose[None], hyps])
        t1 = time.perf_counter()
        n_hyp = len(hyps)
        if s.prune_keep > 0 and s.prune_keep < n_hyp and s.prune_after < s.iters_register:
            # Our speed-up (on by default; changes the paper's 504 x 5 protocol; docs/pose.md): refine all for
            # prune_after iterations on the model simplified to about prune_faces faces, keep the prune_keep
            # best-scoring, refine those further on the full model.
            coarse = simplified(self.model, s.prune_faces) if s.prune_faces else self.model
            P = self.refiner.refine(coarse, obs, hyps, s.prune_after)
            keep = np.argsort(-self._details(obs, P, coarse).score, kind="stable")[: s.prune_keep]
            P = self.refiner.refine(self.model, obs, P[keep], s.iters_register - s.prune_after)
        else:
            P = self.refiner.refine(self.model, obs, hyps, s.iters_register)
        t2 = time.perf_counter()
        d = self._details(obs, P)
        t3 = time.perf_counter()
        sel: Selection = select_pose(d.score, d.seen_iou, d.uncertainty_rate, s.t_u, s.t_s)
        i = sel.index
        t4 = time.perf_counter()
        pose, ambiguous, flipped = P[i].copy(), False, False
        if s.flip_test:
            pose, d, i, ambiguous, flipped = self._check_flips(obs, pose, d, i, self.refiner, s.iters_register,
                                                               sel.low_confidence)
        anchored = False
        if matched is not None:
            pose, d, i, anchored = self._check_keypoints(obs, pose, d, i, self.refiner, s.iters_register, matched)
            if anchored:
                sel = select_pose(d.score[i:i + 1], d.seen_iou[i:i + 1], d.uncertainty_rate[i:i + 1], s.t_u, s.t_s)
                ambiguous = False  # the matches decided what appearance alone could not
            self._remember(pose, sel.low_confidence)
        self._since_flip_check = 0
        self._since_kp = 0
        self._ambiguous = ambiguous
        t5 = time.perf_counter()
        return PoseResult(
            pose=pose, score=float(d.score[i]), seen_iou=float(d.seen_iou[i]),
            uncertainty_rate=float(d.uncertainty_rate[i]), low_confidence=sel.low_confidence, status=FRAME_OK,
            timings={"hypotheses": t1 - t0, "refine": t2 - t1, "score": t3 - t2, "select": t4 - t3,
                     "flips": t5 - t4, "total": t5 - t0},
            n_hypotheses=n_hyp, n_kept=int(sel.kept.sum()), ambiguous=ambiguous, flipped=flipped,
            anchored=anchored)

    def track(self, frame, prev_pose: np.ndarray, start: np.ndarray | None = None) -> PoseResult:
        """Pose of ``frame`` refined from the previous frame's pose (the only hypothesis).

        Args:
            frame: a ``core.sequence.Frame``.
            prev_pose: (4, 4) the previous estimate.
            start: (4, 4) where the refinement begins (default: :meth:`predict` of ``prev_pose``); the
                motion remembered for the next frame's prediction is still from ``prev_pose``.
        """
        t0 = time.perf_counter()
        s = self.settings
        prev = check_poses(prev_pose, "prev_pose")
        if len(prev) != 1:
            raise ValueError(f"prev_pose: expected one (4, 4) pose, got {len(prev)}")
        status = self._bad_frame(frame)
        if status != FRAME_OK:
            return PoseResult(prev[0].copy(), status=status, low_confidence=True,
                              timings={"total": time.perf_counter() - t0})
        obs = prepare_observation(frame, s.photo_blur)
        start = self.predict(prev[0]) if start is None else check_poses(start, "start")[0]
        self._since_kp += 1
        matched, kp = None, None
        if self._keypoints is not None and s.kp_every > 0 and self._since_kp >= s.kp_every:
            matched = self._keypoint_fit(obs, start)
            self._since_kp = 0
            if matched[2] is not None:  # the matches the fit explains (previous frame's too) join the refinement
                kp = matched[0].subset(matched[2].pose)
        t1 = time.perf_counter()
        P = self._refine(self.track_refiner, obs, start[None], s.iters_track, kp)
        t2 = time.perf_counter()
        d = self._details(obs, P)
        t3 = time.perf_counter()
        sel = select_pose(d.score, d.seen_iou, d.uncertainty_rate, s.t_u, s.t_s)
        t4 = time.perf_counter()
        pose, i, flipped = P[0].copy(), 0, False
        ambiguous = self._ambiguous  # a tracked pose inherits the last flip check's verdict
        self._since_flip_check += 1
        due = s.flip_check_every > 0 and (self._since_flip_check >= s.flip_check_every
                                          or not d.seen_iou[0] >= s.t_s)
        if s.flip_test and due:
            pose, d, i, ambiguous, flipped = self._check_flips(obs, pose, d, 0, self.track_refiner, s.iters_track,
                                                               sel.low_confidence)
            self._since_flip_check = 0
            self._ambiguous = ambiguous
            if flipped:
                sel = select_pose(d.score[i:i + 1], d.seen_iou[i:i + 1], d.uncertainty_rate[i:i + 1], s.t_u, s.t_s)
        anchored = False
        if self._keypoints is not None and matched is None and not d.seen_iou[i] >= s.t_s:
            matched = self._keypoint_fit(obs, pose)  # in doubt: the keypoints may know better
            self._since_kp = 0
        if matched is not None:
            pose, d, i, anchored = self._check_keypoints(obs, pose, d, i, self.track_refiner, s.iters_track,
                                                         matched)
            if anchored:
                sel = select_pose(d.score[i:i + 1], d.seen_iou[i:i + 1], d.uncertainty_rate[i:i + 1], s.t_u, s.t_s)
                self._ambiguous = ambiguous = False
            self._remember(pose, sel.low_confidence)
        t5 = time.perf_counter()
        # Remember the motion only when the result is trusted (it feeds the next prediction).
        self._history = [prev[0].copy(), pose.copy()] if not (sel.low_confidence or flipped or anchored) else []
        result = PoseResult(
            pose=pose, score=float(d.score[i]), seen_iou=float(d.seen_iou[i]),
            uncertainty_rate=float(d.uncertainty_rate[i]), low_confidence=sel.low_confidence, status=FRAME_OK,
            timings={"prepare": t1 - t0, "refine": t2 - t1, "score": t3 - t2, "select": t4 - t3,
                     "flips": t5 - t4, "total": t5 - t0},
            n_hypotheses=1, n_kept=int(sel.kept.sum()), ambiguous=ambiguous, flipped=flipped, anchored=anchored)
        return self._maybe_relocalize(frame, result)

    def _maybe_relocalize(self, frame, tracked: PoseResult) -> PoseResult:
        """After ``relocalize_after`` tracked frames in a row that fail on the model's *seen*
        surface, register the frame afresh and keep that pose if it passes the filters and
        outscores the tracked one; on a refusal wait twice as long before the next try (each try
        costs a registration).

        A frame that is low-confidence because most of the rendered model is unseen (uncertainty
        rate > T_u) does not count: the object has turned its unknown side to the camera, which is
        what completion is for. Registering then prefers poses that show the seen side, and on a
        box that is the 180-degree flip (measured: cracker box, robot motion, without completion,
        ADD AUC 47 with such frames counted, against 99 for the tracked poses)."""
        k = self.settings.relocalize_after
        if k <= 0:
            return tracked
        failed_on_seen = tracked.low_confidence and not tracked.uncertainty_rate > self.settings.t_u
        if not failed_on_seen:
            self._low_run, self._next_try = 0, k
            return tracked
        self._low_run += 1
        if self._low_run < self._next_try:
            return tracked
        reg = self.register(frame)
        if reg.ok and not reg.low_confidence and reg.score > tracked.score:
            self._low_run, self._next_try = 0, k
            reg.relocalized = True
            reg.timings["total"] += tracked.timings.get("total", 0.0)
            return reg
        self._next_try *= 2
        self._history = []
        return tracked
