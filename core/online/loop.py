"""The UA-Pose online loop (paper sections 3.3-3.4; SPEC sections 3-4).

Per frame: estimate the pose (registration on frame 0, tracking after), read its seen IoU and
uncertainty rate, offer the frame to the memory pool, and when the completion trigger fires
rebuild the model from the start's fixed views plus a sample of the pool. Every frame's outputs are
written as soon as it is done (``core.run_folder`` layout)::

    RUN/poses/NNNNNN.txt   RUN/frames.csv (one flushed row per frame)
    RUN/model/initial.ply  RUN/model/rebuild_NNN_frameNNNNNN.ply  RUN/model/final.ply (on close)
    RUN/summary.json       (written at the start, rewritten on close)

:class:`OnlineRunner` is driven one frame at a time (``step()``), so a Blender modal timer or a
notebook can run it; ``run()`` loops with a progress bar; ``close()`` is safe after a cancel.
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..mesh import ObjectMesh, load_mesh
from ..run_folder import FRAME_COLUMNS, FramesCsvWriter
from ..datasets import open_sequence
from ..sequence import Frame, SequenceError, write_pose
from .completion import BackgroundBuild, RebuildCancelled, completion_due
from .pool import MemoryPool
from .sampling import geodesic_sample, uncertainty_aware_sample
from .settings import OnlineSettings

CSV_COLUMNS = FRAME_COLUMNS + ("name", "pose_ms", "rebuild_ms", "triggered", "pool_size", "model_version",
                               "low_confidence", "status", "ambiguous")
"""frames.csv: the RUN layout's columns first, then the loop's own (readers ignore extra columns)."""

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

    def csv_row(self) -> dict:
        return {
            "frame": self.index, "name": self.name, "seen_iou": f"{self.seen_iou:.5f}",
            "uncertainty_rate": f"{self.uncertainty_rate:.5f}", "score": f"{self.score:.5f}",
            "in_pool": int(self.in_pool), "rebuilt": int(self.rebuilt), "ms": f"{self.ms:.2f}",
            "pose_ms": f"{self.pose_ms:.2f}", "rebuild_ms": f"{self.rebuild_ms:.1f}", "triggered": int(self.triggered),
            "pool_size": self.pool_size, "model_version": self.model_version,
            "low_confidence": int(self.low_confidence), "status": self.status, "ambiguous": int(self.ambiguous),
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


def projected_mask(mesh: ObjectMesh, K: np.ndarray, pose: np.ndarray, depth: np.ndarray, rasterizer=None,
                   dilate_px: int = 7, depth_margin: float = 0.03) -> np.ndarray:
    """(H, W) bool object mask for a frame that has none: the model's projection at the previous pose.

    SPEC section 5: where only the first mask exists, later masks come from the tracked model's
    projection checked against depth. The projection is dilated (the object moved a little since)
    and keeps only pixels whose depth lies within ``depth_margin`` of the rendered depth range.
    """
    import cv2

    if rasterizer is None:
        from ..raster import get_rasterizer

        rasterizer = get_rasterizer()
    h, w = depth.shape
    r = rasterizer.render(mesh, K, np.asarray(pose)[None], h, w, maps=())
    m = r.mask[0]
    if not m.any():
        return m
    z = r.depth[0][m]
    k = np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8)
    grown = cv2.dilate(m.astype(np.uint8), k) > 0
    ok = (depth > z.min() - depth_margin) & (depth < z.max() + depth_margin)
    return grown & ok


def _result_fields(result) -> tuple[np.ndarray, float, float, float, bool, str]:
    """(pose, score, seen_iou, uncertainty_rate, low_confidence, status) of a PoseResult."""
    def num(name: str) -> float:
        v = getattr(result, name, float("nan"))
        return float("nan") if v is None else float(v)

    pose = np.full((4, 4), np.nan) if result.pose is None else np.asarray(result.pose, dtype=np.float64)
    return (pose, num("score"), num("seen_iou"), num("uncertainty_rate"),
            bool(getattr(result, "low_confidence", False)), str(getattr(result, "status", "ok")))


def model_builder(model_settings) -> Builder:
    """The default :data:`Builder`: ``core.model.build_model`` with ``model_settings``, returning its mesh."""
    import re

    step_re = re.compile(r"sdf step (\d+)/(\d+)")

    def build(views: list, progress: Callable[[float], None] | None = None) -> ObjectMesh:
        from ..model.build import build_model

        def report(message: str) -> None:
            # build_model reports one line per stage / logged step; pass the training fraction on.
            if progress is None:
                return
            m = step_re.search(str(message))
            if m:
                progress(int(m.group(1)) / max(1, int(m.group(2))))
            elif str(message).startswith("marching cubes"):
                progress(0.95)
            else:
                progress(0.0 if str(message).startswith("normalised") else 1.0)

        return build_model(views, model_settings, progress=report).mesh

    return build


def _default_estimator(mesh: ObjectMesh, pose_settings):
    from ..pose import PoseEstimator

    return PoseEstimator(mesh, pose_settings)


def _settings_dict(s) -> dict | None:
    if s is None:
        return None
    return dataclasses.asdict(s) if dataclasses.is_dataclass(s) else dict(vars(s))


def _median(xs: list[float]) -> float | None:
    return float(np.median(xs)) if xs else None


# ---------------------------------------------------------------------------------------------- runner


class OnlineRunner:
    """UA-Pose over one sequence, one frame per :meth:`step`.

    Args:
        seq_dir: the sequence folder (any format ``core.datasets.open_sequence`` reads), or an
            already opened sequence (e.g. a YCB-Video scene with its object chosen).
        run_dir: the RUN folder to write (created; files of an earlier run there are overwritten).
        settings: loop settings (start, thresholds, variant flags).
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
    """

    def __init__(self, seq_dir, run_dir: str | Path, settings: OnlineSettings | None = None,
                 pose_settings=None, model_settings=None, *, initial_model: ObjectMesh | None = None,
                 builder: Builder | None = None, estimator_factory: Callable | None = None, rasterizer=None,
                 on_progress: Callable[[str, float], None] | None = None) -> None:
        self.settings = settings or OnlineSettings()
        # A path, or a sequence already opened by core.datasets.open_sequence (any format).
        self.seq = seq_dir if hasattr(seq_dir, "names") else open_sequence(seq_dir)
        self.run_dir = Path(run_dir)
        if pose_settings is None:
            from ..pose import PoseSettings

            pose_settings = PoseSettings()
        if not self.settings.uncertainty_filter:
            # FoundationPose-style selection: every hypothesis passes (rate <= 1, seen IoU >= 0).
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

        n = len(self.seq)
        self.n_frames = min(n, self.settings.max_frames) if self.settings.max_frames else n
        self.pool = MemoryPool(self.settings.t_geo, self.settings.t_conf, self.settings.pool_max,
                               use_filter=not self.settings.no_pool_filter)
        self.index = 0
        """Next frame to process."""
        self.model: ObjectMesh | None = None
        self.model_version = 0
        self.records: list[FrameRecord] = []
        self.builds: list[_Build] = []
        self.fixed_views: list[Frame] = []
        self.T0: np.ndarray | None = None
        self.estimator = None
        self._prev_pose: np.ndarray | None = None
        self._added_at_build = 0
        self._pending: BackgroundBuild | None = None
        self._pending_t0 = 0.0
        self._csv: FramesCsvWriter | None = None
        self._loader = None
        self._ahead = None
        self._prepared = False
        self._closed = False
        self.status = "created"
        self.timings: dict = {"initial_build_s": None, "prepare_s": None}
        self._t_start = time.perf_counter()

    # ------------------------------------------------------------------ start

    @property
    def n_rebuild(self) -> int:
        return len(self.builds)

    @property
    def rebuild_pending(self) -> bool:
        return self._pending is not None

    def _report(self, stage: str) -> Callable[[float], None]:
        def report(fraction: float) -> None:
            if self.on_progress is not None:
                self.on_progress(stage, fraction)

        return report

    def prepare(self) -> None:
        """Read the start, build (or take) the initial model, create the RUN folder. Called by the first step."""
        if self._prepared:
            return
        t = time.perf_counter()
        s = self.settings
        (self.run_dir / "poses").mkdir(parents=True, exist_ok=True)
        (self.run_dir / "model").mkdir(parents=True, exist_ok=True)
        if s.start == "refs":
            refs = self.seq.refs
            if refs is None:
                raise SequenceError(f"{self.seq.root / 'refs'}: missing (start 'refs' needs posed references; "
                                    "use start 'first_frame' or 'model')")
            self.fixed_views = [refs[i] for i in range(len(refs))]
            for i, v in enumerate(self.fixed_views):
                if v.pose is None or v.mask is None:
                    raise SequenceError(f"{refs.root}: reference {refs.names[i]} needs a pose (poses/) and a mask (masks/)")
        elif s.start == "first_frame":
            f0 = self.seq[0]
            self.T0 = first_frame_pose(f0)
            self.fixed_views = []
            self._first_view = Frame(f0.rgb, f0.depth, f0.K, f0.mask, self.T0.copy(), f0.name)
        if self._initial_model is not None:
            self.model = self._initial_model
        elif s.start == "model":
            self.model = load_mesh(s.model_path)
        else:
            views = self.fixed_views if s.start == "refs" else [self._first_view]
            tb = time.perf_counter()
            self.model = self._builder(views, self._report("initial model"))
            self.timings["initial_build_s"] = time.perf_counter() - tb
        self.model.save_ply(self.run_dir / "model" / "initial.ply")
        self.estimator = self._estimator_factory(self.model, self.pose_settings)
        self._csv = FramesCsvWriter(self.run_dir / "frames.csv", CSV_COLUMNS)
        self._prepared = True
        self.status = "running"
        self.timings["prepare_s"] = time.perf_counter() - t
        self._write_summary()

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
        applied = self._poll_background(i)

        frame = self._load(i)
        if frame.mask is None and self._prev_pose is not None:
            frame.mask = projected_mask(self.model, frame.K, self._prev_pose, frame.depth, self._rasterizer)
        tp = time.perf_counter()
        if i == 0 and s.start == "first_frame":
            result = self.estimator.track(frame, self.T0)
        elif self._prev_pose is None:
            result = self.estimator.register(frame)
        else:
            result = self.estimator.track(frame, self._prev_pose)
        pose, score, iou, rate, low, status = _result_fields(result)
        ambiguous = bool(getattr(result, "ambiguous", False))
        if i == 0 and s.start == "first_frame":
            pose = self.T0.copy()  # frame 0 defines the object frame
        pose_ms = (time.perf_counter() - tp) * 1000.0
        has_pose = bool(np.all(np.isfinite(pose)))
        frame_ok = status == "ok" and has_pose
        if has_pose and (frame_ok or self._prev_pose is None):
            self._prev_pose = pose

        joined, reason = False, "off"
        if s.uses_pool:
            if frame_ok and ambiguous:
                reason = "ambiguous"  # maybe the flip: a rebuild from it would grow the model wrongly
            elif frame_ok:
                est = Frame(frame.rgb, frame.depth, frame.K, frame.mask, pose.copy(), frame.name)
                joined, reason = self.pool.offer(i, est, iou, trusted=i == 0 and s.start == "first_frame")
            else:
                reason = status
            if i == 0 and s.start == "first_frame" and joined:
                self._added_at_build = self.pool.n_added  # frame 0 is what the initial model was built from

        n_new = self.pool.n_added - self._added_at_build
        triggered = completion_due(s, iou, joined, n_new, frame_ok, pending=self._pending is not None)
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
        rec = FrameRecord(index=i, name=frame.name, pose=pose, score=score, seen_iou=iou, uncertainty_rate=rate,
                          low_confidence=low, status=status, in_pool=joined, pool_reason=reason,
                          pool_size=len(self.pool), triggered=triggered, rebuilt=applied,
                          model_version=self.model_version, ms=total_ms, pose_ms=pose_ms, rebuild_ms=rebuild_ms,
                          ambiguous=ambiguous)
        self._csv.write(**rec.csv_row())
        self.records.append(rec)
        self.index += 1
        return rec

    def _load(self, i: int) -> Frame:
        """Frame ``i``, read ahead in a worker thread (PNG decoding releases the GIL) while ``i - 1`` runs."""
        from concurrent.futures import ThreadPoolExecutor

        ahead = self._ahead
        frame = ahead[1].result() if ahead is not None and ahead[0] == i else self.seq[i]
        if i + 1 < self.n_frames:
            if self._loader is None:
                self._loader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="uapose-read")
            self._ahead = (i + 1, self._loader.submit(self.seq.__getitem__, i + 1))
        else:
            self._ahead = None
        return frame

    def _rebuild_views(self) -> tuple[list[Frame], list[int]]:
        """The fixed views plus the sampled pool frames; and the sampled frames' sequence indices."""
        entries = self.pool.entries
        k = self.settings.k_views
        if self.settings.geodesic_sampling:
            sel = geodesic_sample(self.pool.poses(), k)
        else:
            sel = uncertainty_aware_sample(self.model, entries, k, self._rasterizer, self.settings.sampling_size)
        return self.fixed_views + [entries[j].frame for j in sel], [entries[j].index for j in sel]

    def _apply(self, mesh: ObjectMesh, trigger_frame: int, applied_frame: int, used: list[int], n_views: int,
               seconds: float) -> None:
        self.model = mesh
        self.model_version += 1
        self.estimator.set_model(mesh)
        b = _Build(self.model_version, trigger_frame, applied_frame, used, n_views, seconds)
        if self.settings.save_rebuilds:
            name = f"rebuild_{self.model_version:03d}_frame{trigger_frame:06d}.ply"
            mesh.save_ply(self.run_dir / "model" / name)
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
        """Process every remaining frame (progress bar when ``progress`` and on a terminal); returns the summary."""
        from tqdm import tqdm

        bar = tqdm(total=self.n_frames, initial=self.index, desc=f"uapose {self.settings.variant}", unit="frame",
                   disable=None if progress else True, dynamic_ncols=True)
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
        finally:
            bar.close()
            self.on_progress = user_cb
        return self.close()

    def close(self, wait_for_rebuild: bool = True) -> dict:
        """Finish: write RUN/model/final.ply and RUN/summary.json; safe to call twice or after a cancel.

        A background rebuild still running is awaited and applied when ``wait_for_rebuild`` and the
        sequence is complete; otherwise it is cancelled (it stops at its next progress report).
        """
        if self._closed:
            return self.summary()
        complete = self.index >= self.n_frames
        if self._pending is not None:
            if not (wait_for_rebuild and complete):
                self._pending.cancel()
            self._poll_background(self.index, wait=True)
        if self.model is not None:
            self.model.save_ply(self.run_dir / "model" / "final.ply")
        if self._csv is not None:
            self._csv.close()
        if self._loader is not None:
            self._loader.shutdown(wait=True, cancel_futures=True)
        self.status = "done" if complete else "cancelled"
        self._closed = True
        return self._write_summary()

    def __enter__(self) -> "OnlineRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close(wait_for_rebuild=exc[0] is None)

    # ------------------------------------------------------------------ summary

    def summary(self) -> dict:
        recs = self.records
        track = [r for r in recs if r.index > 0 and not r.triggered and not r.rebuilt]
        return {
            "seq": str(self.seq.root),
            "format": getattr(self.seq, "format", "spec"),
            "object": getattr(self.seq, "object", None),
            "refs": getattr(getattr(self.seq, "refs", None), "label", None) if self.settings.start == "refs" else None,
            "start": self.settings.start,
            "variant": self.settings.variant,
            "status": self.status,
            "n_frames": len(recs),
            "n_frames_total": self.n_frames,
            "n_rebuild": self.n_rebuild,
            "n_ambiguous": sum(r.ambiguous for r in recs),
            "ambiguous_frames": [r.index for r in recs if r.ambiguous],
            "rebuilds": [dataclasses.asdict(b) for b in self.builds],
            "pool": [e.index for e in self.pool.entries],
            "settings": {"online": self.settings.to_dict(), "pose": _settings_dict(self.pose_settings),
                         "model": _settings_dict(self.model_settings)},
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
        tmp = self.run_dir / "summary.json.tmp"
        tmp.write_text(json.dumps(_finite(s), indent=1))
        tmp.replace(self.run_dir / "summary.json")
        return s


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _finite(x):
    """JSON-safe copy: non-finite floats become None, numpy scalars become Python numbers."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    return x
