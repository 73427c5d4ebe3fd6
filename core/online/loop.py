"""The UA-Pose online loop (paper sections 3.3-3.4; SPEC sections 3-4).

Per frame: estimate the pose (registration on frame 0, tracking after), read its seen IoU and
uncertainty rate, offer the frame to the memory pool, and when the completion trigger fires
rebuild the model from the start's fixed views plus a sample of the pool. Every frame's outputs are
written as soon as it is done (``core.run_folder`` layout, SPEC section 9)::

    RUN/poses/NNNNNN.txt   RUN/frames.csv (one flushed row per frame, with its status)
    RUN/model/initial.ply  RUN/model/rebuild_NNN_frameNNNNNN.ply  RUN/model/final.ply (on close)
    RUN/masks/NNNNNN.png   (the mask of each frame whose mask came from a mask source, for inspection)
    RUN/masks.png          (on close: up to 12 of those masks over their frames, core/masks/sheet.py)
    RUN/summary.json       (status running at the start; done / interrupted / failed on close)
    RUN/state.json         (after every frame: what a resumed run continues from)

This is the only per-frame loop of the project: model-based tracking (``uapose run --model MESH``) is
the start mode ``start="model"`` with ``track_only`` (a fully seen model, no pool, no completion).

:class:`OnlineRunner` is driven one frame at a time (``step()``), so a Blender modal timer or a
notebook can run it; ``run()`` loops with a progress bar and turns Ctrl-C or an error into a truthful
summary (the current model is saved); ``close()`` is safe after a cancel. ``existing="resume"``
continues a RUN after its last complete frame and gives the poses an uninterrupted run gives.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..datasets import open_sequence
from ..errors import UserError
from ..io_utils import atomic_write_json, json_safe
from ..mesh import ObjectMesh, load_mesh
from ..run_folder import (FRAME_COLUMNS, RUN_FORMAT, FramesCsvWriter, RunFolderError, claim_run_dir, read_summary,
                          same_sequence, sequence_fingerprint, truncate_frames_csv, write_sequence_description)
from ..sequence import Frame, SequenceError, read_json, read_mask, read_pose, write_mask, write_pose
from .completion import BackgroundBuild, RebuildCancelled, completion_due
from .pool import MemoryPool, PoolEntry
from .sampling import geodesic_sample, uncertainty_aware_sample
from .settings import OnlineSettings, RunSettings

CSV_COLUMNS = FRAME_COLUMNS + ("name", "pose_ms", "rebuild_ms", "triggered", "pool_size", "model_version",
                               "low_confidence", "status", "reason", "ambiguous", "mask_source", "anchored",
                               "relocalized")
"""frames.csv: the RUN layout's columns first, then the loop's own (readers ignore extra columns).

``status``: ``ok``, ``low_confidence`` (the pose failed the uncertainty filters) or ``failed:<reason>``
(``unreadable``, ``no_mask``, ``empty_mask``, ``full_mask``, ``no_depth``, ``pose_engine``); ``reason`` the detail.
``ambiguous`` (1/0): the frame could not tell the pose from a 180-degree flip (``core/pose/flips.py``); such a
usable, confident frame has status ``ambiguous`` (SPEC section 9). ``anchored`` (1/0): keypoint matches to the posed
views replaced the tracked pose (``core/pose/keypoints.py``). ``relocalized`` (1/0): after repeated failures on
the seen surface the frame was registered afresh and that pose kept (``PoseEstimator._maybe_relocalize``).
``mask_source``: where the frame's mask came from (``given``, ``tracker``, ``prior``; ``+collapsed`` when the source's estimate collapsed and was replaced;
``+second_look`` when it was made again with the prior at a refined pose, ``OnlineSettings.second_look_iou``)."""

FULL_MASK_FRACTION = 0.95
"""A mask covering at least this fraction of the image is a failed segmentation, not an object."""

ESTIMATOR_STATE = ("_history", "_low_run", "_next_try", "_since_flip_check", "_ambiguous", "_since_kp")
"""Attributes of ``core.pose.PoseEstimator`` that carry over between frames (saved for ``--resume``)."""

READ_ERRORS = (SequenceError, OSError, ValueError)
"""What reading a damaged frame raises (a corrupt PNG, a missing file, a malformed pose)."""

Builder = Callable[[list, Callable[[float], None] | None], ObjectMesh]
"""``builder(views, progress) -> ObjectMesh``: a model from posed frames; ``progress(fraction)``."""


@dataclass
class FrameRecord:
    """What one step did (also a frames.csv row)."""

    index: int
    name: str
    pose: np.ndarray
    """(4, 4) estimated object-to-camera pose."""
    score: float
    seen_iou: float
    uncertainty_rate: float
    low_confidence: bool
    status: str
    in_pool: bool
    pool_reason: str
    pool_size: int
    triggered: bool
    """A rebuild started on this frame (finished on it unless it runs in the background)."""
    rebuilt: bool
    """A new model became active on this frame."""
    model_version: int
    """Builds behind the model used for the *next* frame (0 = the initial model)."""
    ms: float
    """Wall time of the step without any synchronous rebuild (loading, pose, pool, sampling, writing)."""
    pose_ms: float
    """Pose estimation alone."""
    rebuild_ms: float = 0.0
    """Synchronous rebuild time spent in this step (0 in the background mode)."""
    ambiguous: bool = False
    """A 180-degree flip fits as well and appearance could not tell (``core/pose/flips.py``)."""
    reason: str = ""
    """Why a failed frame failed (empty for a usable frame)."""
    mask_source: str = "given"
    """Where the frame's object mask came from (``given``, ``tracker``, ``prior``, ``+collapsed``, ``+second_look``)."""
    anchored: bool = False
    """Keypoint matches replaced the tracked pose (``core/pose/keypoints.py``)."""
    relocalized: bool = False
    """A fresh registration replaced the tracked pose (``PoseEstimator._maybe_relocalize``)."""

    @classmethod
    def from_row(cls, row: dict, pose: np.ndarray) -> "FrameRecord":
        """A record back from its frames.csv row (a resumed run's earlier frames)."""
        def f(k: str) -> float:
            v = row.get(k, "")
            return float(v) if isinstance(v, (int, float)) else float("nan")

        def b(k: str) -> bool:
            v = row.get(k, 0)
            return bool(int(v)) if isinstance(v, (int, float)) and v == v else False

        return cls(index=int(row["frame"]), name=str(row.get("name", "")), pose=pose, score=f("score"),
                   seen_iou=f("seen_iou"), uncertainty_rate=f("uncertainty_rate"), low_confidence=b("low_confidence"),
                   status=str(row.get("status", "ok")), in_pool=b("in_pool"), pool_reason="",
                   pool_size=int(f("pool_size")) if f("pool_size") == f("pool_size") else 0, triggered=b("triggered"),
                   rebuilt=b("rebuilt"), model_version=int(f("model_version")) if f("model_version") == f("model_version") else 0,
                   ms=f("ms"), pose_ms=f("pose_ms"), rebuild_ms=f("rebuild_ms"), reason=str(row.get("reason", "") or ""),
                   ambiguous=b("ambiguous"), mask_source=str(row.get("mask_source", "given") or "given"),
                   anchored=b("anchored"), relocalized=b("relocalized"))

    def csv_row(self) -> dict:
        return {
            "frame": self.index, "name": self.name, "seen_iou": f"{self.seen_iou:.5f}",
            "uncertainty_rate": f"{self.uncertainty_rate:.5f}", "score": f"{self.score:.5f}",
            "in_pool": int(self.in_pool), "rebuilt": int(self.rebuilt), "ms": f"{self.ms:.2f}",
            "pose_ms": f"{self.pose_ms:.2f}", "rebuild_ms": f"{self.rebuild_ms:.1f}", "triggered": int(self.triggered),
            "pool_size": self.pool_size, "model_version": self.model_version,
            "low_confidence": int(self.low_confidence), "status": self.status, "reason": self.reason,
            "ambiguous": int(self.ambiguous), "mask_source": self.mask_source, "anchored": int(self.anchored),
            "relocalized": int(self.relocalized),
        }


@dataclass
class _Build:
    """One completed model build (for the summary)."""

    version: int
    trigger_frame: int
    applied_frame: int
    pool_frames: list[int]
    n_views: int
    seconds: float
    path: str = ""


# ---------------------------------------------------------------------------------------------- helpers


def first_frame_pose(frame: Frame) -> np.ndarray:
    """(4, 4) pose that defines the object frame of a first-frame start.

    Identity rotation (object axes = frame 0's camera axes) and the origin at the median of the
    masked 3D points, so the model is centred. Raises SequenceError without masked depth.
    """
    from ..camera import backproject

    if frame.mask is None:
        raise SequenceError(f"frame {frame.name}: a first-frame start needs the frame's object mask")
    pts = backproject(frame.depth, frame.K, frame.mask)
    if len(pts) < 10:
        raise SequenceError(f"frame {frame.name}: fewer than 10 masked pixels with depth; cannot start from it")
    T = np.eye(4)
    T[:3, 3] = np.median(pts, axis=0)
    return T


def _result_fields(result) -> tuple[np.ndarray, float, float, float, bool, str]:
    """(pose, score, seen_iou, uncertainty_rate, low_confidence, status) of a PoseResult."""
    def num(name: str) -> float:
        v = getattr(result, name, float("nan"))
        return float("nan") if v is None else float(v)

    pose = np.full((4, 4), np.nan) if result.pose is None else np.asarray(result.pose, dtype=np.float64)
    return (pose, num("score"), num("seen_iou"), num("uncertainty_rate"),
            bool(getattr(result, "low_confidence", False)), str(getattr(result, "status", "ok")))


@dataclass
class StartViews:
    """The posed views a start builds its initial model from (and that every rebuild keeps)."""

    fixed_views: list
    """Frames with known poses kept in every build: the references (start "refs"), else empty."""
    first_view: Frame | None
    """Frame 0 with the pose that defines the object frame (start "first_frame"), else None."""
    T0: np.ndarray | None
    """(4, 4) that pose, else None."""

    @property
    def build_views(self) -> list:
        """What the initial model is built from."""
        return self.fixed_views if self.first_view is None else [self.first_view]


def scale_depth(frame: Frame, factor: float) -> Frame:
    """``frame`` with its depth multiplied by ``factor`` (1 leaves it as read)."""
    if factor != 1.0:
        frame.depth = (frame.depth * np.float32(factor)).astype(np.float32)
    return frame


def depth_factor(settings: OnlineSettings, seq=None) -> float:
    """Factor from the reader's metres to true metres: ``settings.depth_scale`` (metres per stored unit) over the
    unit the reader used (``seq.depth_unit``: the format's own, or the same value when the reader was opened with
    it); 1 without ``depth_scale``."""
    if not settings.depth_scale:
        return 1.0
    return settings.depth_scale / float(getattr(seq, "depth_unit", 0.001))


def start_views(seq, settings: OnlineSettings) -> StartViews:
    """The start's views (SPEC section 1): posed references, or frame 0 with the pose defining the object frame.

    Used by :class:`OnlineRunner` and by the bench (which caches the initial model built from them).
    Depth is scaled by ``settings.depth_scale``. Raises SequenceError when the start's inputs are missing.
    """
    factor = depth_factor(settings, seq)
    if settings.start == "refs":
        refs = seq.refs
        if refs is None:
            raise SequenceError(f"{seq.root / 'refs'}: missing (start 'refs' needs posed references; "
                                "use --first-frame or --model MESH)")
        views = [scale_depth(refs[i], factor) for i in range(len(refs))]
        for i, v in enumerate(views):
            if v.pose is None or v.mask is None:
                raise SequenceError(f"{refs.root}: reference {refs.names[i]} needs a pose (poses/) and a mask (masks/)")
        return StartViews(views, None, None)
    if settings.start == "first_frame":
        f0 = scale_depth(_read_frame(seq, 0), factor)
        T0 = first_frame_pose(f0)
        return StartViews([], Frame(f0.rgb, f0.depth, f0.K, f0.mask, T0.copy(), f0.name), T0)
    return StartViews([], None, None)


def _read_frame(seq, i: int) -> Frame:
    """Frame ``i`` without its ground-truth pose (only ``eval`` reads ground truth)."""
    if hasattr(seq, "frame"):
        try:
            return seq.frame(i, with_pose=False)
        except TypeError:  # a reader whose frame() has no with_pose
            pass
    f = seq[i]
    f.pose = None
    return f


def frame_problem(frame: Frame) -> str:
    """Why a frame's mask cannot be used before the pose engine sees it ("" when it can): "full_mask"."""
    m = frame.mask
    if m is not None and m.size and float(np.count_nonzero(m)) >= FULL_MASK_FRACTION * m.size:
        return "full_mask"
    return ""


def model_builder(model_settings) -> Builder:
    """The default :data:`Builder`: ``core.model.build_model`` with ``model_settings``, returning its mesh.

    ``progress(fraction)`` gets the build's structured progress (``build_model(on_stage=...)``). Augmented
    views of a generated start (``core.generated.augment.AugmentedView``) are weighted by their ``weight``
    and their visibility does not mark vertices seen (only the real frames' does).
    """

    def build(views: list, progress: Callable[[float], None] | None = None) -> ObjectMesh:
        from ..generated.augment import is_augmented
        from ..model.build import build_model

        def stage(name: str, fraction: float) -> None:
            if progress is not None:
                progress(fraction)

        weights = uncertainty_views = None
        if any(is_augmented(v) for v in views):  # a generated start: rendered views supervise, never mark seen
            weights = [float(getattr(v, "weight", 1.0)) for v in views]
            uncertainty_views = [v for v in views if not is_augmented(v)]
        return build_model(views, model_settings, weights=weights, uncertainty_views=uncertainty_views,
                           on_stage=stage).mesh

    return build


def _default_estimator(mesh: ObjectMesh, pose_settings):
    from ..pose import PoseEstimator

    return PoseEstimator(mesh, pose_settings)


def _settings_dict(s) -> dict | None:
    if s is None:
        return None
    return json_safe(dataclasses.asdict(s) if dataclasses.is_dataclass(s) else dict(vars(s)))


def _median(xs: list[float]) -> float | None:
    return float(np.median(xs)) if xs else None


# ---------------------------------------------------------------------------------------------- runner


class BadFrameStop(UserError):
    """A frame could not be used and ``on_bad_frame`` is "stop"."""


class OnlineRunner:
    """UA-Pose over one sequence, one frame per :meth:`step`.

    Args:
        seq_dir: the sequence folder (any format ``core.datasets.open_sequence`` reads), or an
            already opened sequence (e.g. a YCB-Video scene with its object chosen).
        run_dir: the RUN folder to write (SPEC section 9).
        settings: a :class:`~uapose.core.online.settings.RunSettings` (online, pose, model), or the loop's
            :class:`OnlineSettings` alone with ``pose_settings`` / ``model_settings`` beside it.
        pose_settings: ``core.pose.PoseSettings`` (default: its defaults). The ``baseline`` flag
            switches its uncertainty filter off (T_u = 1, T_s = 0).
        model_settings: ``core.model.build.ModelSettings`` for every build (default: its defaults).
        initial_model: an initial model already built for this sequence and start (e.g. shared by
            the variants of a benchmark); None builds it in :meth:`prepare`.
        builder: ``builder(views, progress) -> ObjectMesh`` (default: ``core.model.build_model``).
        estimator_factory: ``factory(mesh, pose_settings)`` with ``register``, ``track``,
            ``set_model`` (default: ``core.pose.PoseEstimator``).
        rasterizer: ``core.raster`` backend for sampling and projected masks (default: auto).
        on_progress: ``on_progress(stage, fraction)`` during builds ("initial model" / "rebuild").
        existing: what to do with a non-empty RUN folder: "refuse" (RunFolderError), "overwrite"
            (remove the previous run's files first) or "resume" (continue after its last complete frame).
        generated_settings: ``core.generated.GeneratedSettings`` of a generated start (in ``RunSettings``).
        tracker_settings: ``core.masks.MaskTrackerSettings`` of the built-in mask tracker (in ``RunSettings``).
        generated_start: a ``core.generated.GeneratedStart`` already prepared for this sequence (the bench
            shares one between the full method and the baseline); None prepares it in :meth:`prepare`.
    """

    def __init__(self, seq_dir, run_dir: str | Path, settings: OnlineSettings | RunSettings | None = None,
                 pose_settings=None, model_settings=None, *, initial_model: ObjectMesh | None = None,
                 builder: Builder | None = None, estimator_factory: Callable | None = None, rasterizer=None,
                 on_progress: Callable[[str, float], None] | None = None, existing: str = "refuse",
                 generated_settings=None, generated_start=None, tracker_settings=None) -> None:
        if isinstance(settings, RunSettings):
            generated_settings, tracker_settings = settings.generated, settings.tracker
            settings, pose_settings, model_settings = settings.online, settings.pose, settings.model
        if generated_settings is None:
            from ..generated.settings import GeneratedSettings

            generated_settings = GeneratedSettings()
        self.generated_settings = generated_settings
        if tracker_settings is None:
            from ..masks.settings import MaskTrackerSettings

            tracker_settings = MaskTrackerSettings()
        self.tracker_settings = tracker_settings
        self._generated_start = generated_start
        self.settings = settings or OnlineSettings()
        # A path, or a sequence already opened by core.datasets.open_sequence (any format).
        self.seq = seq_dir if hasattr(seq_dir, "names") else open_sequence(seq_dir)
        self.run_dir = Path(run_dir)
        if pose_settings is None:
            from ..pose import PoseSettings

            pose_settings = PoseSettings()
        if not self.settings.uncertainty_filter:
            # The uncertainty-agnostic baseline's selection: every hypothesis passes (rate <= 1, seen IoU >= 0).
            pose_settings = dataclasses.replace(pose_settings, t_u=1.0, t_s=0.0)
        self.pose_settings = pose_settings
        if model_settings is None and builder is None:
            from ..model.build import ModelSettings

            model_settings = ModelSettings()
        self.model_settings = model_settings
        self._builder = builder or model_builder(model_settings)
        self._estimator_factory = estimator_factory or _default_estimator
        self._rasterizer = rasterizer
        self.on_progress = on_progress
        self._initial_model = initial_model
        self._depth_factor = depth_factor(self.settings, self.seq)

        n = len(self.seq)
        self.n_frames = min(n, self.settings.max_frames) if self.settings.max_frames else n
        self.pool = MemoryPool(self.settings.t_geo, self.settings.t_conf, self.settings.pool_max,
                               use_filter=not self.settings.no_pool_filter, when_full=self.settings.pool_full)
        self.index = 0
        """Next frame to process."""
        self.model: ObjectMesh | None = None
        self.model_version = 0
        self._model_file = "model/initial.ply"
        self.records: list[FrameRecord] = []
        self.builds: list[_Build] = []
        self.fixed_views: list[Frame] = []
        self._first_view: Frame | None = None
        self.T0: np.ndarray | None = None
        self.estimator = None
        self._prev_pose: np.ndarray | None = None
        self._added_at_build = 0
        self._pending: BackgroundBuild | None = None
        self._pending_t0 = 0.0
        self._csv: FramesCsvWriter | None = None
        self._loader = None
        self._ahead = None
        self._track_start: np.ndarray | None = None  # where this frame's pose step starts after a second look
        self._masks = None  # the mask source (core/masks), made when a frame first needs one
        self._mask_anchor: Frame | None = None
        self._masks_tracking = False
        self.mask_sources: dict[str, int] = {}
        """Frames whose mask came from each source (summary)."""
        self._prepared = False
        self._closed = False
        self.status = "created"
        self.error: str | None = None
        self.resumed_at: list[int] = []
        self.timings: dict = {"initial_build_s": None, "prepare_s": None}
        self._t_start = time.perf_counter()
        # a generated start (SPEC section 6): the augmented views, the T_gen phase
        self._aug_views: list = []
        self._generated_phase = self.settings.start == "generated"
        """Tracking with the generated model (no rebuild) until the rotation from the first pose exceeds T_gen."""
        self._gen_frame: int | None = None
        """The frame the rescale sized the mesh on (its pose starts tracking there)."""
        self._first_pose: np.ndarray | None = None
        self.generated_info: dict | None = None
        self.gen_switch_frame: int | None = None
        self.augmented_kept: list[dict] = []
        """Per build of a generated start: augmented views kept and dropped by the overlap filter."""

        self._claimed = claim_run_dir(self.run_dir, self.seq.root, existing)
        self._resume_state: dict | None = self._check_resume() if self._claimed == "resume" else None

    # ------------------------------------------------------------------ start

    @property
    def n_rebuild(self) -> int:
        return len(self.builds)

    @property
    def rebuild_pending(self) -> bool:
        return self._pending is not None

    @property
    def complete(self) -> bool:
        """Every frame to process is done."""
        return self.index >= self.n_frames

    def _report(self, stage: str) -> Callable[[float], None]:
        def report(fraction: float) -> None:
            if self.on_progress is not None:
                self.on_progress(stage, fraction)

        return report

    def _check_resume(self) -> dict:
        """The saved state of the RUN to resume, after checking it was made from this sequence and these settings."""
        summary = read_summary(self.run_dir)
        ok, why = same_sequence(summary, self.seq)
        if not ok:
            raise RunFolderError(f"{self.run_dir}: cannot resume: the RUN was made from another sequence ({why})")
        state = read_json(self.run_dir / "state.json")
        if state.get("version") != 1 or "next_frame" not in state:
            raise RunFolderError(f"{self.run_dir / 'state.json'}: not a state this version can resume from; use --overwrite")
        # The settings must be the run's own (a resumed run with other settings would not be that run).
        free = {"max_frames", "on_bad_frame", "background_rebuild"}
        recorded = summary.get("settings", {})
        mine = {"online": self.settings.to_dict(), "pose": _settings_dict(self.pose_settings),
                "model": _settings_dict(self.model_settings), "generated": _settings_dict(self.generated_settings),
                "tracker": _settings_dict(self.tracker_settings)}
        diff = []
        for part, values in mine.items():
            rec = recorded.get(part)
            if rec is None or values is None:
                continue
            for k, v in json_safe(values).items():
                if k not in free and k in rec and rec[k] != v:
                    diff.append(f"{part}.{k} (run: {rec[k]!r}, now: {v!r})")
        if diff:
            raise RunFolderError(f"{self.run_dir}: cannot resume with other settings: {', '.join(diff)}; "
                                 "pass the run's own flags, or --overwrite to start again")
        return state

    def _check_units(self, frame0: Frame | None) -> None:
        """Stop with a message naming the likely unit and the flag when depth or model look wrongly scaled."""
        from ..units import check_depth_against_model, check_depth_against_pose, check_depth_median

        s = self.settings
        explicit_depth = bool(s.depth_scale)
        if not explicit_depth:
            if frame0 is not None:  # (a frame 1-4 when frame 0 is unusable)
                check_depth_median(frame0, self._depth_file(frame0), float(getattr(self.seq, "depth_unit", 0.001)))
            for v in self.fixed_views:
                check_depth_median(v, self.seq.root / "refs" / "depth" / f"{v.name}.png")
                check_depth_against_pose(v, self.seq.root / "refs" / "depth" / f"{v.name}.png",
                                         self.seq.root / "refs" / "poses" / f"{v.name}.txt")
        if frame0 is not None and s.start == "model" and not (explicit_depth or s.mesh_scale):
            check_depth_against_model(frame0, self.model, self._depth_file(frame0), s.model_path)

    def _depth_file(self, frame: Frame) -> Path:
        """The depth file of a test frame (error messages), from the reader where it names its files."""
        if hasattr(self.seq, "depth_path") and frame.name in self.seq.names:
            return Path(self.seq.depth_path(self.seq.names.index(frame.name)))
        return self.seq.root / "depth" / f"{frame.name}.png"

    def _first_usable_frame(self, look: int = 5) -> Frame | None:
        """The first of the first ``look`` frames with a readable image and a usable mask (for the units check)."""
        return self._first_usable(look)[1]

    def _first_usable(self, look: int = 5) -> tuple[int | None, Frame | None]:
        """(index, frame) of :meth:`_first_usable_frame`; (None, None) when none is usable."""
        from ..units import masked_depth

        for i in range(min(look, self.n_frames)):
            try:
                f = self._read(i)
            except READ_ERRORS:
                continue  # recorded as failed when it is processed
            if f.mask is not None and not frame_problem(f) and len(masked_depth(f)) >= 30:
                return i, f
        return None, None

    def _prepare_generated(self) -> None:
        """A generated start: reference view, labels, rescale on the first usable frame, augmented views."""
        from ..generated.start import prepare_generated_start

        g = self.generated_settings
        gs = self._generated_start
        if gs is None:
            from ..generated.reference import load_reference
            from ..generated.start import load_generated_mesh

            mesh = load_generated_mesh(g.generated_mesh)
            rgb, mask, source = load_reference(g.reference_image, g.reference_mask or None)
            i0, frame0 = self._first_usable(look=min(self.n_frames, 30))
            if frame0 is None:
                raise SequenceError(f"{self.seq.root}: no usable frame (mask with depth) among the first frames to "
                                    "size the generated mesh on")
            self._check_units(frame0)
            gs = prepare_generated_start(mesh, rgb, mask, frame0, i0, g, self.pose_settings, self._rasterizer,
                                         self.on_progress)
            gs.info["reference_mask_source"] = source
        self.model, self.T0, self._gen_frame = gs.mesh, gs.pose.copy(), gs.frame_index
        self._aug_views = list(gs.views)
        self.generated_info = {**gs.info, "generated_mesh": g.generated_mesh, "reference_image": g.reference_image}

    def _load_start_model(self) -> ObjectMesh:
        from ..units import check_mesh_diameter

        s = self.settings
        mesh = load_mesh(s.model_path)
        if s.mesh_scale:
            mesh = ObjectMesh(mesh.vertices * np.float32(s.mesh_scale), mesh.faces, mesh.colors, mesh.uncertainty)
        else:
            check_mesh_diameter(mesh, s.model_path, "--mesh-scale")
        if s.track_only:
            mesh.uncertainty = np.zeros_like(mesh.uncertainty)  # model-based tracking: every vertex counts as seen
        return mesh

    def prepare(self) -> None:
        """Read the start, build (or take) the initial model, create the RUN folder. Called by the first step."""
        if self._prepared:
            return
        t = time.perf_counter()
        s = self.settings
        (self.run_dir / "poses").mkdir(parents=True, exist_ok=True)
        (self.run_dir / "model").mkdir(parents=True, exist_ok=True)
        # Before the initial model (which takes a while): a viewer can show the camera and images already.
        write_sequence_description(self.run_dir, self.seq)
        start = start_views(self.seq, s)
        self.fixed_views, self._first_view, self.T0 = start.fixed_views, start.first_view, start.T0
        if self._resume_state is not None:
            self._restore(self._resume_state)
        else:
            frame0 = self._first_view or (self._first_usable_frame() if s.start != "generated" else None)
            if s.start == "generated":
                self._prepare_generated()
            elif self._initial_model is not None:
                self.model = self._initial_model
            elif s.start == "model":
                self.model = self._load_start_model()
            if s.start != "generated" and (self.model is not None or s.start != "model"):
                self._check_units(frame0)
            if self.model is None:
                tb = time.perf_counter()
                self.model = self._builder(start.build_views, self._report("initial model"))
                self.timings["initial_build_s"] = time.perf_counter() - tb
            if s.start == "refs" and frame0 is not None and not s.depth_scale:
                # the references' depth agreed with their poses; the test frames' depth must agree with both
                from ..units import check_depth_against_model

                check_depth_against_model(frame0, self.model, self._depth_file(frame0),
                                          f"{self.seq.root / 'refs'} (the model built from the references)",
                                          "the test frames' depth is in another unit than refs/depth; convert one of them")
            self.model.save_ply(self.run_dir / "model" / "initial.ply")
            self.estimator = self._estimator_factory(self.model, self.pose_settings)
            self._give_keypoint_views()
            self._csv = FramesCsvWriter(self.run_dir / "frames.csv", CSV_COLUMNS)
        self._prepared = True
        self.status = "running"
        self.timings["prepare_s"] = time.perf_counter() - t
        self._write_summary()
        if self._resume_state is None:
            self._write_state()

    def _give_keypoint_views(self) -> None:
        """The start's posed views (references, or frame 0 of a first-frame start) and, with ``pool_keypoints``, the
        memory pool's frames to the estimator's keypoint evidence (``core/pose/keypoints.py``). The start's poses
        are given; the pool's are estimates that passed the confidence filter, which carry the object frame
        round to sides the start never saw."""
        views = self.fixed_views or ([self._first_view] if self._first_view is not None else [])
        if self.settings.uses_pool and self.settings.pool_keypoints:
            views = views + [e.frame for e in self.pool.entries]  # frame 0 twice (first view, pool) is one key
        if views and hasattr(self.estimator, "set_keypoint_views"):
            self.estimator.set_keypoint_views(views)

    # ------------------------------------------------------------------ resume

    def _write_state(self) -> None:
        """RUN/state.json: everything the next frame depends on (written after each complete frame)."""
        est = {}
        for name in ESTIMATOR_STATE:
            if hasattr(self.estimator, name):
                v = getattr(self.estimator, name)
                est[name] = [np.asarray(x).tolist() for x in v] if isinstance(v, list) else v
        pool = []
        for e in self.pool.entries:
            mask_file = None
            if not self.seq.has_mask(e.index) and e.frame.mask is not None:
                mask_file = f"state/masks/{e.frame.name}.png"
                if not (self.run_dir / mask_file).is_file():
                    (self.run_dir / "state" / "masks").mkdir(parents=True, exist_ok=True)
                    write_mask(self.run_dir / mask_file, e.frame.mask)
            pool.append({"index": e.index, "seen_iou": e.seen_iou, "pose": np.asarray(e.pose).tolist(), "mask": mask_file})
        state = {
            "version": 1, "next_frame": self.index, "model_version": self.model_version, "model_file": self._model_file,
            "prev_pose": None if self._prev_pose is None else np.asarray(self._prev_pose).tolist(),
            "T0": None if self.T0 is None else np.asarray(self.T0).tolist(),
            "added_at_build": self._added_at_build, "pool": pool,
            "pool_counts": {"n_offered": self.pool.n_offered, "n_added": self.pool.n_added,
                            "n_replaced": self.pool.n_replaced},
            "builds": [dataclasses.asdict(b) for b in self.builds], "estimator": est,
            "generated": None if self.settings.start != "generated" else {
                "phase": self._generated_phase, "frame": self._gen_frame, "switch_frame": self.gen_switch_frame,
                "first_pose": None if self._first_pose is None else np.asarray(self._first_pose).tolist(),
                "info": self.generated_info, "augmented_kept": self.augmented_kept},
            "timings": {"initial_build_s": self.timings.get("initial_build_s")},
        }
        # json.dumps writes floats with repr(): the poses come back bit for bit.
        atomic_write_json(self.run_dir / "state.json", state, indent=None)

    def _restore(self, state: dict) -> None:
        """Continue a RUN from its state.json: the model, the pool, the tracker's memory; drop later outputs."""
        run = self.run_dir
        nxt = int(state["next_frame"])
        model_file = run / state["model_file"]
        if not model_file.is_file():
            raise RunFolderError(f"{model_file}: missing (the model the run had reached); use --overwrite")
        self.model = load_mesh(model_file)
        self._model_file = state["model_file"]
        self.model_version = int(state["model_version"])
        self.builds = [_Build(**b) for b in state.get("builds", [])]
        if state.get("T0") is not None:
            self.T0 = np.asarray(state["T0"], dtype=np.float64)
        self.estimator = self._estimator_factory(self.model, self.pose_settings)
        initial = run / "model" / "initial.ply"
        if initial.is_file() and hasattr(self.estimator, "set_anchor") and state["model_file"] != "model/initial.ply":
            self.estimator.set_anchor(load_mesh(initial))  # the flip test trusts the start's texture only
        for name, v in (state.get("estimator") or {}).items():
            if hasattr(self.estimator, name):
                setattr(self.estimator, name, [np.asarray(x, dtype=np.float64) for x in v] if isinstance(v, list) else v)
        for e in state.get("pool", []):
            f = scale_depth(_read_frame(self.seq, int(e["index"])), self._depth_factor)
            if e.get("mask"):
                f.mask = read_mask(run / e["mask"])
            f.pose = np.asarray(e["pose"], dtype=np.float64)
            self.pool.entries.append(PoolEntry(int(e["index"]), f, float(e["seen_iou"])))
        counts = state.get("pool_counts", {})
        self.pool.n_offered, self.pool.n_added = int(counts.get("n_offered", 0)), int(counts.get("n_added", 0))
        self.pool.n_replaced = int(counts.get("n_replaced", 0))
        self._give_keypoint_views()
        self._added_at_build = int(state.get("added_at_build", 0))
        self._prev_pose = None if state.get("prev_pose") is None else np.asarray(state["prev_pose"], dtype=np.float64)
        gen = state.get("generated")
        if gen:  # the augmented views render again from the initial (rescaled generated) model
            from ..generated.augment import augmented_views

            g = self.generated_settings
            self._generated_phase, self._gen_frame = bool(gen["phase"]), gen["frame"]
            self.gen_switch_frame, self.generated_info = gen.get("switch_frame"), gen.get("info")
            self.augmented_kept = list(gen.get("augmented_kept") or [])
            if gen.get("first_pose") is not None:
                self._first_pose = np.asarray(gen["first_pose"], dtype=np.float64)
            self._aug_views = augmented_views(load_mesh(initial), g.n_augmented, g.augment_size, g.augment_weight,
                                              self._rasterizer)
        self.timings["initial_build_s"] = (state.get("timings") or {}).get("initial_build_s")
        # Outputs of frames after the last complete one (the frame in progress when it stopped) go.
        for name in self.seq.names[nxt:]:
            (run / "poses" / f"{name}.txt").unlink(missing_ok=True)
        for p in (run / "model").glob("rebuild_*.ply"):
            try:
                version = int(p.name.split("_")[1])
            except (IndexError, ValueError):
                continue
            if version > self.model_version:
                p.unlink()
        (run / "model" / "final.ply").unlink(missing_ok=True)
        truncate_frames_csv(run / "frames.csv", nxt)
        from ..run_folder import read_frames_csv

        for row in read_frames_csv(run):
            i = int(row["frame"])
            pose_file = run / "poses" / f"{self.seq.names[i]}.txt"
            pose = read_pose(pose_file) if pose_file.is_file() else np.full((4, 4), np.nan)
            self.records.append(FrameRecord.from_row(row, pose))
        self._csv = FramesCsvWriter(run / "frames.csv", CSV_COLUMNS, append=True)
        self.index = nxt
        self.resumed_at = list(read_summary(run).get("resumed_at", [])) + [nxt]

    # ------------------------------------------------------------------ one frame

    def step(self) -> FrameRecord | None:
        """Process the next frame and write its outputs; None when the sequence is done."""
        if self._closed:
            raise RuntimeError("OnlineRunner.step: the runner is closed")
        self.prepare()
        if self.index >= self.n_frames:
            return None
        s = self.settings
        i = self.index
        t0 = time.perf_counter()
        # when this process began work on frames (bench-speed: start-up = this less the process's start)
        self.timings.setdefault("first_frame_unix", time.time())
        applied = self._poll_background(i)

        try:
            frame = self._load(i)
        except READ_ERRORS as e:
            return self._failed(i, self.seq.names[i], "unreadable", str(e), t0, applied)
        self._track_start = None
        mask_source = self._mask_for(i, frame)
        if frame.mask is None:
            return self._failed(i, frame.name, "no_mask", "no mask file and --masks given", t0, applied)
        problem = frame_problem(frame)
        if problem:
            return self._failed(i, frame.name, problem, f"the mask covers {100 * frame.mask.mean():.0f}% of the image",
                                t0, applied)
        tp = time.perf_counter()
        try:
            if i == 0 and s.start == "first_frame":
                result = self.estimator.track(frame, self.T0)
            elif s.start == "generated" and i == self._gen_frame and self._prev_pose is None:
                result = self.estimator.track(frame, self.T0)  # the rescale's pose of this frame
            elif self._prev_pose is None:
                result = self.estimator.register(frame)
            elif self._track_start is not None:  # the second look's start (_second_look)
                result = self.estimator.track(frame, self._prev_pose, start=self._track_start)
            else:
                result = self.estimator.track(frame, self._prev_pose)
        except (np.linalg.LinAlgError, SystemError, ZeroDivisionError, FloatingPointError) as e:
            # A degenerate observation the numeric kernels cannot solve: a failed frame, not a crashed run.
            return self._failed(i, frame.name, "pose_engine", f"{type(e).__name__}: {e}", t0, applied)
        pose, score, iou, rate, low, status = _result_fields(result)
        ambiguous = bool(getattr(result, "ambiguous", False))
        anchored = bool(getattr(result, "anchored", False))
        relocalized = bool(getattr(result, "relocalized", False))
        if i == 0 and s.start == "first_frame":
            pose = self.T0.copy()  # frame 0 defines the object frame
        pose_ms = (time.perf_counter() - tp) * 1000.0
        has_pose = bool(np.all(np.isfinite(pose)))
        frame_ok = status == "ok" and has_pose
        if has_pose and (frame_ok or self._prev_pose is None):
            self._prev_pose = pose

        joined, reason = False, "off"
        if s.uses_pool:
            # An ambiguous frame still joins: kept out, completion starved exactly when the object turns
            # its unseen side (suite, mustard hand: full 66.6 ADD against the baseline's 94.4; docs/pose.md); the flag stays in frames.csv.
            if frame_ok:
                est = Frame(frame.rgb, frame.depth, frame.K, frame.mask, pose.copy(), frame.name)
                joined, reason = self.pool.offer(i, est, iou, trusted=i == 0 and s.start == "first_frame")
                if joined:
                    self._give_keypoint_views()
            else:
                reason = status
            if i == 0 and s.start == "first_frame" and joined:
                self._added_at_build = self.pool.n_added  # frame 0 is what the initial model was built from

        n_new = self.pool.n_added - self._added_at_build
        triggered = completion_due(s, iou, joined, n_new, frame_ok, pending=self._pending is not None)
        if self._generated_phase:
            triggered = self._generated_switch(i, pose, frame_ok)
        rebuild_ms = 0.0
        if triggered:
            views, used = self._rebuild_views()
            self._added_at_build = self.pool.n_added
            if s.background_rebuild:
                self._pending = BackgroundBuild(self._builder, views, i, used)
                self._pending_t0 = time.perf_counter()
            else:
                tb = time.perf_counter()
                mesh = self._builder(views, self._report("rebuild"))
                secs = time.perf_counter() - tb
                rebuild_ms = secs * 1000.0
                self._apply(mesh, i, i, used, len(views), secs)
                applied = True

        if has_pose:  # no file for a frame without any pose: scoring counts it as a failure
            write_pose(self.run_dir / "poses" / f"{frame.name}.txt", pose)
        total_ms = (time.perf_counter() - t0) * 1000.0 - rebuild_ms
        row_status = ("low_confidence" if low else "ambiguous" if ambiguous else "ok") if frame_ok else f"failed:{status}"
        rec = FrameRecord(index=i, name=frame.name, pose=pose, score=score, seen_iou=iou, uncertainty_rate=rate,
                          low_confidence=low, status=row_status, in_pool=joined, pool_reason=reason,
                          pool_size=len(self.pool), triggered=triggered, rebuilt=applied,
                          model_version=self.model_version, ms=total_ms, pose_ms=pose_ms, rebuild_ms=rebuild_ms,
                          ambiguous=ambiguous, reason="" if frame_ok else status, mask_source=mask_source,
                          anchored=anchored, relocalized=relocalized)
        return self._finish_frame(rec)

    def _finish_frame(self, rec: "FrameRecord") -> "FrameRecord":
        """Write the frame's row and the state after it; stop on a bad frame when told to."""
        self._csv.write(**rec.csv_row())
        self.records.append(rec)
        self.index += 1
        self._write_state()
        if rec.status.startswith("failed:") and self.settings.on_bad_frame == "stop":
            raise BadFrameStop(f"frame {rec.index} ({rec.name}): {rec.status[7:]}"
                               f"{': ' + rec.reason if rec.reason and rec.reason != rec.status[7:] else ''}; "
                               "stopped (--on-bad-frame stop); --resume continues after it")
        return rec

    def _mask_for(self, i: int, frame: Frame) -> str:
        """Give ``frame`` its object mask per ``--masks`` and say where it came from.

        ``given`` keeps the file's mask (None without one). ``track`` / ``auto``: a mask source learns
        the object from the last frame whose mask was given (frame 0 for ``track``) and supplies masks from
        the frame after it on, with the model's projection at the previous pose, and its depth, as the
        prior (never as the mask itself: seen IoU would compare the model with itself).
        """
        mode = self.settings.masks
        if mode == "track" and i > 0:
            frame.mask = None  # only frame 0's mask counts
        if frame.mask is not None or mode == "given":
            if frame.mask is not None and mode != "given":
                self._mask_anchor, self._masks_tracking = frame, False
            return "given"
        if self._mask_anchor is None and i > 0:
            # A resumed run: the source's state was not saved; learn again from frame 0's mask.
            first = self._read(0)
            if first.mask is not None:
                self._mask_anchor, self._masks_tracking = first, False
        if self._mask_anchor is None:
            return "none"
        if not self._masks_tracking:  # a gap in the given masks begins: learn from the last given one
            from ..masks import make_mask_source

            s = self.settings
            self._masks = make_mask_source(s.mask_source, self.tracker_settings, sam2_checkpoint=s.sam2_checkpoint,
                                           sam2_config=s.sam2_config, sam2_device=s.sam2_device)
            self._masks.start(self._mask_anchor, self._mask_anchor.mask)
            self._masks_tracking = True
        prior = None
        if self._prev_pose is not None:
            from ..masks import render_prior

            # The prior at the pose the tracker will start from (constant velocity when it trusts the last
            # step), not the previous frame's: under fast hand motion the object moves several pixels a frame.
            # An estimator from estimator_factory without ``predict`` gets the previous pose, as before.
            predict = getattr(self.estimator, "predict", None)
            at = predict(self._prev_pose) if predict is not None else self._prev_pose
            h, w = frame.depth.shape
            prior = render_prior(self.model, frame.K, at, h, w, self._rasterizer)
        frame.mask, info = self._masks.mask(frame, *(prior or ()))
        second = False
        if prior is not None and frame.mask is not None and not info.collapsed and self.settings.second_look_iou > 0:
            # Only behind a trusted pose: after an untrusted one the refined pose is as doubtful, and a prior there
            # would pull the mask towards it (the mask would confirm the pose).
            knows = getattr(self.estimator, "knows_motion", None)
            last = self.records[-1] if self.records else None
            trusted = last is not None and last.status in ("ok", "ambiguous")
            if knows is not None and trusted and not knows(self._prev_pose):
                frame.mask, info, second = self._second_look(frame, at, prior, info)
        self.mask_sources[info.source] = self.mask_sources.get(info.source, 0) + 1
        if frame.mask is not None:
            (self.run_dir / "masks").mkdir(exist_ok=True)
            write_mask(self.run_dir / "masks" / f"{frame.name}.png", frame.mask)
        return info.source + ("+collapsed" if info.collapsed else "") + ("+second_look" if second else "")

    def _second_look(self, frame: Frame, at: np.ndarray, prior, info):
        """(mask, info, taken): a tracked mask whose prior had no motion prediction behind it (frame 1, or after a
        correction of the pose: the prior sits at the previous pose, a whole motion behind the object), made again.

        The tracking start is refined on the first mask (no state changes); when that pose's silhouette overlaps
        the first prior's by less than ``second_look_iou``, the source makes the mask again with the prior
        there, and the pose step starts from that pose (``self._track_start``). Measured on the suite's soup
        can ``hand``, frame 1 (``docs/masks.md``): mask IoU 0.64-0.66 -> 0.93, the pose 6-10 -> 0.8 degrees off.
        """
        from ..masks import mask_iou, render_prior

        refine, revise = getattr(self.estimator, "refine_from", None), getattr(self._masks, "revise", None)
        if refine is None or revise is None:
            return frame.mask, info, False
        start = refine(frame, at)
        if start is None or not np.all(np.isfinite(start)):
            return frame.mask, info, False
        h, w = frame.depth.shape
        moved = render_prior(self.model, frame.K, start, h, w, self._rasterizer)
        if not moved.mask.any() or mask_iou(moved.mask, prior.mask) >= self.settings.second_look_iou:
            return frame.mask, info, False  # the prior was already where the object is
        first = frame.mask
        mask, again = revise(frame, *moved)
        if again.collapsed or mask is None:  # the first estimate stands (made again: the source's state with it)
            mask, again = revise(frame, *prior)
            return mask if mask is not None else first, again, False
        self._track_start = start
        return mask, again, True

    def _failed(self, i: int, name: str, why: str, detail: str, t0: float, applied: bool) -> "FrameRecord":
        """A frame that cannot be used: recorded as failed; the tracker keeps its previous pose (written when it has one)."""
        held = self._prev_pose
        pose = np.full((4, 4), np.nan) if held is None or why == "unreadable" else held.copy()
        if np.all(np.isfinite(pose)):
            write_pose(self.run_dir / "poses" / f"{name}.txt", pose)
        nan = float("nan")
        rec = FrameRecord(index=i, name=name, pose=pose, score=nan, seen_iou=nan, uncertainty_rate=nan,
                          low_confidence=True, status=f"failed:{why}", in_pool=False, pool_reason=why,
                          pool_size=len(self.pool), triggered=False, rebuilt=applied, model_version=self.model_version,
                          ms=(time.perf_counter() - t0) * 1000.0, pose_ms=0.0, reason=detail.replace("\n", " "))
        return self._finish_frame(rec)

    def _load(self, i: int) -> Frame:
        """Frame ``i``, read ahead in a worker thread (PNG decoding releases the GIL) while ``i - 1`` runs."""
        from concurrent.futures import ThreadPoolExecutor

        ahead = self._ahead
        if i + 1 < self.n_frames:
            if self._loader is None:
                self._loader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="uapose-read")
            self._ahead = (i + 1, self._loader.submit(self._read, i + 1))
        else:
            self._ahead = None
        return ahead[1].result() if ahead is not None and ahead[0] == i else self._read(i)

    def _read(self, i: int) -> Frame:
        return scale_depth(_read_frame(self.seq, i), self._depth_factor)

    def _generated_switch(self, i: int, pose: np.ndarray, frame_ok: bool) -> bool:
        """T_gen (SPEC section 6): True on the frame whose rotation from the first pose exceeds T_gen (the refined
        model is built now); until then the generated model is kept (no rebuild)."""
        if not frame_ok:
            return False
        if self._first_pose is None:
            self._first_pose = pose.copy()
            return False
        from ..se3 import geodesic_angle

        turned = math.degrees(float(geodesic_angle(self._first_pose, pose)))
        if turned <= self.generated_settings.t_gen or not self.settings.completes or len(self.pool) == 0 \
                or self._pending is not None:
            return False
        self._generated_phase = False
        self.gen_switch_frame = i
        return True

    def _rebuild_views(self) -> tuple[list[Frame], list[int]]:
        """The fixed views plus the sampled pool frames (plus the kept augmented views of a generated start);
        and the sampled frames' sequence indices."""
        entries = self.pool.entries
        k = self.settings.k_views
        if self.settings.geodesic_sampling:
            sel = geodesic_sample(self.pool.poses(), k)
        else:
            sel = uncertainty_aware_sample(self.model, entries, k, self._rasterizer, self.settings.sampling_size)
        real = self.fixed_views + [entries[j].frame for j in sel]
        if self._aug_views:
            from ..generated.augment import keep_unseen_views

            kept, overlap = keep_unseen_views(self.model, self._aug_views, real,
                                              self.generated_settings.augment_overlap, self._rasterizer)
            self.augmented_kept.append({"frame": self.index, "kept": len(kept), "dropped": len(self._aug_views) - len(kept),
                                        "overlap": [round(float(x), 3) for x in overlap]})
            real = real + kept
        return real, [entries[j].index for j in sel]

    def _apply(self, mesh: ObjectMesh, trigger_frame: int, applied_frame: int, used: list[int], n_views: int,
               seconds: float) -> None:
        self.model = mesh
        self.model_version += 1
        self.estimator.set_model(mesh)
        b = _Build(self.model_version, trigger_frame, applied_frame, used, n_views, seconds)
        if self.settings.save_rebuilds:
            name = f"rebuild_{self.model_version:03d}_frame{trigger_frame:06d}.ply"
        else:
            name = "current.ply"  # the model a resumed run continues with
        mesh.save_ply(self.run_dir / "model" / name)
        self._model_file = f"model/{name}"
        if self.settings.save_rebuilds:
            b.path = f"model/{name}"
        self.builds.append(b)

    def _poll_background(self, frame_index: int, wait: bool = False) -> bool:
        """Swap in a finished background build; True when a new model became active."""
        p = self._pending
        if p is None or not (wait or p.done()):
            return False
        self._pending = None
        try:
            mesh = p.future.result()
        except RebuildCancelled:
            return False
        except Exception as e:  # a failed rebuild keeps the old model; the run goes on
            print(f"uapose: background rebuild from frame {p.trigger_frame} failed: {e!r}", file=sys.stderr)
            return False
        self._apply(mesh, p.trigger_frame, frame_index, p.used_frames, p.n_views, time.perf_counter() - self._pending_t0)
        return True

    # ------------------------------------------------------------------ whole runs

    def run(self, progress: bool = True) -> dict:
        """Process every remaining frame (progress bar when ``progress`` and on a terminal); returns the summary.

        Ctrl-C closes the run as "interrupted", an exception as "failed" with its message; both save the
        current model and the summary before the exception goes on to the caller.
        """
        from tqdm import tqdm

        bar = tqdm(total=self.n_frames, initial=self.index, desc=f"uapose {self.settings.variant}", unit="frame",
                   disable=None if progress else True, dynamic_ncols=True, file=sys.stderr)
        user_cb = self.on_progress

        def show(stage: str, fraction: float) -> None:
            bar.set_postfix_str(f"{stage} {100 * fraction:3.0f}%", refresh=True)
            if user_cb is not None:
                user_cb(stage, fraction)

        self.on_progress = show
        try:
            while True:
                rec = self.step()
                if rec is None:
                    break
                bar.update(1)
                bar.set_postfix(seen_iou=f"{rec.seen_iou:.2f}", pool=rec.pool_size, rebuilds=self.n_rebuild,
                                refresh=False)
        except KeyboardInterrupt:
            bar.close()
            self.close(wait_for_rebuild=False, status="interrupted", error="interrupted (Ctrl-C)")
            raise
        except BaseException as e:
            bar.close()
            self.close(wait_for_rebuild=False, status="failed", error=f"{type(e).__name__}: {e}")
            raise
        finally:
            bar.close()
            self.on_progress = user_cb
        return self.close()

    def close(self, wait_for_rebuild: bool = True, status: str | None = None, error: str | None = None) -> dict:
        """Finish: write RUN/model/final.ply and RUN/summary.json; safe to call twice or after a cancel.

        A background rebuild still running is awaited and applied when ``wait_for_rebuild`` and the
        sequence is complete; otherwise it is cancelled (it stops at its next progress report).
        ``status`` overrides the outcome ("interrupted" / "failed", with ``error``); by default it is
        "done" when every frame was processed, else "interrupted".
        """
        if self._closed:
            return self.summary()
        complete = self.complete
        try:
            if self._pending is not None:
                if not (wait_for_rebuild and complete):
                    self._pending.cancel()
                self._poll_background(self.index, wait=True)
                if self._prepared:
                    self._write_state()
        finally:
            if self.model is not None and self._prepared:
                self.model.save_ply(self.run_dir / "model" / "final.ply")
            if self._csv is not None:
                self._csv.close()
            if self._loader is not None:
                self._loader.shutdown(wait=True, cancel_futures=True)
            self.status = status or ("done" if complete else "interrupted")
            self.error = error
            self._closed = True
        self._write_mask_sheet()
        return self._write_summary()

    def _write_mask_sheet(self) -> None:
        """RUN/masks.png: up to 12 of the frames whose mask came from a mask source (``core/masks/sheet.py``)."""
        if not self._prepared:
            return
        from ..masks.sheet import write_mask_sheet

        # RUN/masks/ holds exactly the frames whose mask a source made (_mask_for writes no other)
        shown = [(f"{r.name} {r.mask_source}", Path(self.seq.image_path(r.index)), path) for r in self.records
                 if (path := self.run_dir / "masks" / f"{r.name}.png").is_file()]
        if not shown:
            return
        try:
            write_mask_sheet(self.run_dir / "masks.png", shown)
        except OSError as e:  # a picture for the user: the run's results are written either way
            print(f"uapose: RUN/masks.png not written: {e}", file=sys.stderr)

    def __enter__(self) -> "OnlineRunner":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close(wait_for_rebuild=False, status="interrupted", error="interrupted (Ctrl-C)")
        else:
            self.close(wait_for_rebuild=False, status="failed", error=f"{exc_type.__name__}: {exc}")

    # ------------------------------------------------------------------ summary

    def summary(self) -> dict:
        recs = self.records
        track = [r for r in recs if r.index > 0 and not r.triggered and not r.rebuilt
                 and not r.status.startswith("failed:")]
        statuses: dict[str, int] = {}
        for r in recs:
            statuses[r.status] = statuses.get(r.status, 0) + 1
        return {
            "run_format": RUN_FORMAT,
            "seq": str(self.seq.root),
            "seq_format": getattr(self.seq, "format", "spec"),
            "seq_object": getattr(self.seq, "object", None),
            "seq_open": getattr(self.seq, "open_args", None),
            "seq_fingerprint": sequence_fingerprint(self.seq),
            "refs": getattr(getattr(self.seq, "refs", None), "label", None) if self.settings.start == "refs" else None,
            "start": self.settings.start,
            "model_path": self.settings.model_path or None,
            "variant": self.settings.variant if not self.settings.track_only else "track_only",
            "status": self.status,
            "complete": self.status == "done" and self.complete,
            "error": self.error,
            "n_frames": len(recs),
            "n_frames_total": self.n_frames,
            "n_frames_sequence": len(self.seq),
            "n_failed": sum(1 for r in recs if r.status.startswith("failed:")),
            "statuses": statuses,
            "resumed_at": self.resumed_at,
            "n_rebuild": self.n_rebuild,
            "masks": {"mode": self.settings.masks, "source": self.settings.mask_source,
                      "frames": {src: sum(1 for r in recs if r.mask_source.split("+")[0] == src)
                                 for src in sorted({r.mask_source.split("+")[0] for r in recs})},
                      "collapsed": [r.index for r in recs if r.mask_source.endswith("+collapsed")],
                      "second_look": [r.index for r in recs if r.mask_source.endswith("+second_look")]},
            "n_ambiguous": sum(r.ambiguous for r in recs),
            "ambiguous_frames": [r.index for r in recs if r.ambiguous],
            "anchored_frames": [r.index for r in recs if r.anchored],
            "relocalized_frames": [r.index for r in recs if r.relocalized],
            "rebuilds": [dataclasses.asdict(b) for b in self.builds],
            "pool": [e.index for e in self.pool.entries],
            "pool_replaced": self.pool.n_replaced,
            "generated": None if self.settings.start != "generated" else {
                **(self.generated_info or {}), "t_gen_switch_frame": self.gen_switch_frame,
                "augmented_per_build": [{k: v for k, v in a.items() if k != "overlap"} for a in self.augmented_kept]},
            "settings": {"online": self.settings.to_dict(), "pose": _settings_dict(self.pose_settings),
                         "model": _settings_dict(self.model_settings),
                         "tracker": _settings_dict(self.tracker_settings),
                         **({"generated": _settings_dict(self.generated_settings)}
                            if self.settings.start == "generated" else {})},
            "timings": {
                **self.timings,
                "register_ms": recs[0].pose_ms if recs else None,
                "median_frame_ms": _median([r.ms for r in track]),
                "p90_frame_ms": float(np.percentile([r.ms for r in track], 90)) if track else None,
                "median_pose_ms": _median([r.pose_ms for r in track]),
                "median_rebuild_s": _median([b.seconds for b in self.builds]),
                "total_s": time.perf_counter() - self._t_start,
            },
            "machine": {"python": platform.python_version(), "cpu_count": _cpu_count()},
        }

    def _write_summary(self) -> dict:
        s = self.summary()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.run_dir / "summary.json", s)
        return s


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
