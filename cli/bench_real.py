"""``uapose bench-real --data DIR [--json OUT]``: pose estimation on real YCB-Video frames.

For every scene folder under ``--data`` (YCB-Video's own layout) and every object in it that has a
shared YCB scan (moved into the YCB-Video frame, ``core.datasets.ycbv.ycbv_model``), two cases:

- ``model_based``: the full textured scan as a fully seen model; frame 0 registered from the
  N_v x N_in hypotheses, later frames tracked; no pool, no completion (FoundationPose's setting).
- ``model_free``: the UA-Pose online loop (full method) from 2 posed references. They come from
  another scene showing the object when its viewpoint there is within ``--max-ref-angle`` of this
  scene's first frame (``refs`` = ``"other:ANGLE"``, the smaller angle of the two references),
  else from the first and last frames of the same scene (``refs`` = ``"same"``).

``--masks track`` gives every case only frame 0's label mask, the later masks from the built-in tracker
(``core/masks/``; a user with one clicked mask on a real video); the cases then also report ``mask_iou``, the
mean IoU of the tracked masks with the labels. YCB-Video's labels are renders of the annotated poses, so they
carry the annotation's error too: a mask that follows the real outline can lower ADD while fitting the frame
better (``depth_fit_mm``).

Per case: ``add_auc``, ``adds_auc`` (0-10 cm, SPEC section 7), ``register_s`` (frame 0),
``track_ms`` (median tracked frame, rebuild frames excluded), ``n_ambiguous`` (frames flagged
ambiguous), ``refs``; model-based cases also ``depth_fit_mm`` / ``gt_depth_fit_mm``: the median
|rendered - observed| depth of the scan at the estimate and at the annotated pose, and ``colour_votes``: on how many
frames the frame's colours side with the estimate or the annotation (:func:`annotation_check`) (real annotations
are not exact: where the estimate fits the sensor better than the annotation, ADD measures the latter). Printed as each case ends and written to ``--json`` after every case; RUN
folders go under ``--out`` (default a temporary folder).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core.masks.settings import MaskTrackerSettings
    from ..core.model.settings import ModelSettings
    from ..core.pose.settings import PoseSettings
    from ._settings import add_dataclass_arguments

    p.add_argument("--data", required=True, type=Path, help="folder of YCB-Video scene folders (e.g. ../shared/data/ycbv_real)")
    p.add_argument("--json", type=Path, default=None, help="write the results to this JSON file (after every case)")
    p.add_argument("--out", type=Path, default=None, help="keep the RUN folders here (default: a temporary folder)")
    p.add_argument("--objects", nargs="+", default=None, help="only these objects (default: every one with a scan)")
    p.add_argument("--cases", nargs="+", default=["model_based", "model_free"], choices=["model_based", "model_free"])
    p.add_argument("--max-ref-angle", type=float, default=95.0,
                   help="largest viewpoint angle (degrees) between another scene's references and this scene's frame 0")
    p.add_argument("--masks", choices=["given", "track"], default="given",
                   help="given: the label masks of every frame; track: only frame 0's, later ones from the mask tracker")
    add_dataclass_arguments(p, PoseSettings)
    add_dataclass_arguments(p, ModelSettings, prefix="sdf-")
    add_dataclass_arguments(p, MaskTrackerSettings, prefix="tracker-")


def viewpoint(T: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(3,) unit direction from the object centre to the camera, in the object frame, for pose T (4, 4)."""
    cam = -T[:3, :3].T @ T[:3, 3]
    d = cam - center
    return d / np.linalg.norm(d)


def viewpoint_angle(T1: np.ndarray, T2: np.ndarray, center: np.ndarray) -> float:
    """Degrees between the viewing directions of two poses of the same object."""
    c = float(np.clip(viewpoint(T1, center) @ viewpoint(T2, center), -1.0, 1.0))
    return float(np.degrees(np.arccos(c)))


def scenes(data: Path) -> list[Path]:
    from ..core.datasets import detect_format

    out = []
    for p in sorted(data.iterdir()):
        if p.is_dir():
            try:
                if detect_format(p) == "ycbv":
                    out.append(p)
            except Exception:
                continue
    return out


def choose_refs(scene: Path, others: list[Path], obj: str, center: np.ndarray, max_angle: float):
    """(FrameList, label) of the 2 references for ``obj`` in ``scene`` (see the module docstring)."""
    from ..core.datasets import FrameList
    from ..core.datasets.ycbv import YcbvSequence
    from ..core.sequence import SequenceError

    test = YcbvSequence(scene, obj)
    T0 = test[0].pose
    best = None
    for other in others:
        try:
            seq = YcbvSequence(other, obj)
        except SequenceError:
            continue  # the object is not in that scene
        views = [seq[0], seq[len(seq) - 1]]
        if any(v.pose is None or v.mask is None or not v.mask.any() for v in views):
            continue
        angle = min(viewpoint_angle(v.pose, T0, center) for v in views)
        if angle <= max_angle and (best is None or angle < best[1]):
            best = (FrameList(views, other, label=f"{other}:{views[0].name},{views[1].name}"), angle)
    if best is not None:
        return best[0], f"other:{best[1]:.0f}"
    views = [test[0], test[len(test) - 1]]
    return FrameList(views, scene, label=f"{scene}:{views[0].name},{views[1].name}"), "same"


def _case(seq, run_dir: Path, online, pose_settings, model_settings, tracker_settings=None) -> dict:
    from ..core.evaluation import evaluate_run
    from ..core.online import OnlineRunner

    runner = OnlineRunner(seq, run_dir, online, pose_settings, model_settings, existing="overwrite",
                          tracker_settings=tracker_settings)
    summary = runner.run(progress=False)
    r = evaluate_run(seq, run_dir)
    t = summary.get("timings", {})
    out = {
        "add_auc": r["add_auc"], "adds_auc": r["adds_auc"], "cd_cm": r["cd_cm"],
        "register_s": (t.get("register_ms") or 0.0) / 1000.0, "track_ms": t.get("median_frame_ms"),
        "n_ambiguous": summary.get("n_ambiguous", 0), "n_rebuild": summary.get("n_rebuild", 0),
        "n_frames": r["n_frames"],
    }
    if online.start == "model":
        out.update(annotation_check(seq, run_dir, online.model_path, pose_settings))
    if online.masks == "track":
        out["mask_iou"] = tracked_mask_iou(seq, run_dir)
    return out


def tracked_mask_iou(seq, run_dir: Path) -> float | None:
    """Mean IoU of the masks the run tracked (``RUN/masks/``) with the sequence's own masks on the same frames."""
    from ..core.masks.base import mask_iou
    from ..core.sequence import read_mask

    ious = []
    for i, name in enumerate(seq.names):
        used = run_dir / "masks" / f"{name}.png"
        truth = seq.frame(i).mask if used.is_file() else None
        if truth is not None:
            ious.append(mask_iou(read_mask(used), truth))
    return float(np.mean(ious)) if ious else None


def annotation_check(seq, run_dir: Path, model_path: str, pose_settings=None) -> dict:
    """Does the frame side with the estimate or with the annotation? Per frame, both poses of the scan:

    - ``depth_fit_mm`` / ``gt_depth_fit_mm``: median over frames of each pose's depth fit
      (``core.evaluation.depth_fit_mm``);
    - ``colour_votes``: on frames where the two poses differ (over 1 degree or 2 mm), the flip test's two colour
      votes (``core.pose.flips.FlipTest.compare``: white-balanced a*b* and fitted colour, on the pixels where the
      two renders differ) counted as frames for the ``estimate``, for the ``annotation``, or ``undecided``.

    So a case whose ADD is limited by the annotation rather than the estimate shows it (real annotations are not
    exact)."""
    from ..core.evaluation import depth_fit_mm
    from ..core.mesh import load_mesh
    from ..core.pose.flips import FlipTest
    from ..core.pose.settings import PoseSettings
    from ..core.raster import get_rasterizer
    from ..core.se3 import geodesic_angle

    s = pose_settings or PoseSettings()
    mesh = load_mesh(model_path)
    test = FlipTest(get_rasterizer(s.rasterizer))
    est, gt = [], []
    votes = {"estimate": 0, "annotation": 0, "undecided": 0}
    for i, name in enumerate(seq.names):
        pose_file = run_dir / "poses" / f"{name}.txt"
        frame = seq.frame(i)
        if not pose_file.is_file() or frame.pose is None or frame.mask is None:
            continue
        T = np.loadtxt(pose_file)
        fit = depth_fit_mm(mesh, frame, np.stack([T, frame.pose]))
        est.append(fit[0])
        gt.append(fit[1])
        apart = (np.degrees(geodesic_angle(T[None, :3, :3], frame.pose[None, :3, :3]))[0] > 1.0
                 or np.linalg.norm(T[:3, 3] - frame.pose[:3, 3]) > 0.002)
        if apart:
            cast = test.compare(mesh, frame, T, frame.pose[None])[0].votes(s.flip_min_pixels, s.flip_margin)
            # outright only, both ways: a split or an abstention is undecided
            side = ("estimate" if 1 in cast and -1 not in cast else
                    "annotation" if -1 in cast and 1 not in cast else "undecided")
            votes[side] += 1
    med = (lambda xs: float(np.nanmedian(xs)) if xs and np.isfinite(xs).any() else None)
    return {"depth_fit_mm": med(est), "gt_depth_fit_mm": med(gt), "colour_votes": votes}


def run(args: argparse.Namespace) -> int:
    from ..core.datasets.ycbv import YCBV_CLASSES, YcbvSequence, read_meta, ycbv_model
    from ..core.mesh import load_mesh
    from ..core.masks.settings import MaskTrackerSettings
    from ..core.model.settings import ModelSettings
    from ..core.online.settings import OnlineSettings
    from ..core.pose.settings import PoseSettings
    from ..core.sequence import SequenceError
    from ._settings import dataclass_from_args

    from ..core.errors import UserError

    if not args.data.is_dir():
        raise UserError(f"--data: {args.data} is not a folder")
    all_scenes = scenes(args.data)
    if not all_scenes:
        raise UserError(f"--data: {args.data} holds no YCB-Video scene folders (NNNNNN-meta.mat files)")
    pose_settings = dataclass_from_args(PoseSettings, args)
    model_settings = dataclass_from_args(ModelSettings, args, prefix="sdf-")
    tracker_settings = dataclass_from_args(MaskTrackerSettings, args, prefix="tracker-")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="uapose_bench_real_"))
    results: dict[str, dict] = {}
    t_start = time.perf_counter()
    print(f"{'case':<46} {'ADD':>6} {'ADD-S':>6} {'reg s':>6} {'trk ms':>7} {'amb':>4}  refs")
    for scene in all_scenes:
        first = sorted(scene.glob("*-meta.mat"))[0]
        objects = [YCBV_CLASSES[c - 1] for c in read_meta(first)["cls"] if 1 <= c <= len(YCBV_CLASSES)]
        for obj in objects:
            if args.objects and obj not in args.objects:
                continue
            try:
                model_path = ycbv_model(obj)
            except FileNotFoundError:
                continue  # no scan of this object
            center = load_mesh(model_path).center
            for case in args.cases:
                key = f"{scene.name}/{obj}/{case}"
                try:
                    seq = YcbvSequence(scene, obj)
                    run_dir = out / scene.name / obj / case
                    if case == "model_based":
                        online = OnlineSettings(start="model", model_path=str(model_path), track_only=True,
                                                masks=args.masks)
                        refs = "none"
                    else:
                        seq.refs, refs = choose_refs(scene, [s for s in all_scenes if s != scene], obj, center,
                                                     args.max_ref_angle)
                        online = OnlineSettings(start="refs", masks=args.masks)
                    r = _case(seq, run_dir, online, pose_settings, model_settings, tracker_settings)
                    r["refs"] = refs
                except SequenceError as e:
                    r = {"error": str(e)}
                results[key] = r
                if "error" in r:
                    print(f"{key:<46} error: {r['error']}")
                else:
                    fit = (f"  depth fit {r['depth_fit_mm']:.2f} mm (annotation {r['gt_depth_fit_mm']:.2f} mm)"
                           if r.get("depth_fit_mm") is not None and r.get("gt_depth_fit_mm") is not None else "")
                    if r.get("mask_iou") is not None:
                        fit += f", tracked masks IoU {r['mask_iou']:.3f} with the labels"
                    if r.get("colour_votes"):
                        cv = r["colour_votes"]
                        fit += (f", colours side with the estimate / annotation / neither on {cv['estimate']} / "
                                f"{cv['annotation']} / {cv['undecided']} frames")
                    print(f"{key:<46} {r['add_auc']:>6.2f} {r['adds_auc']:>6.2f} {r['register_s']:>6.2f} "
                          f"{(r['track_ms'] or float('nan')):>7.1f} {r['n_ambiguous']:>4}  {r['refs']}{fit}", flush=True)
                if args.json:
                    args.json.parent.mkdir(parents=True, exist_ok=True)
                    args.json.write_text(json.dumps(results, indent=1))
    for case in args.cases:
        rows = [r for k, r in results.items() if k.endswith(case) and "error" not in r]
        if rows:
            print(f"{case}: mean ADD {np.mean([r['add_auc'] for r in rows]):.2f}  ADD-S "
                  f"{np.mean([r['adds_auc'] for r in rows]):.2f}  min ADD {min(r['add_auc'] for r in rows):.2f} "
                  f"over {len(rows)} cases")
    print(f"bench-real: {time.perf_counter() - t_start:.0f} s; RUN folders in {out}")
    return 0
