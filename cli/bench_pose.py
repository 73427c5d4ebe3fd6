"""``uapose bench-pose [--json OUT]``: first-frame registration and tracking on synthetic YCB sequences.

Per object of the four YCB scans (the full ground-truth scan as the model, all seen, so this
measures the pose engine alone), on ``uapose synth`` sequences (``robot`` and ``hand``, cached
under ``.cache/bench_pose/``):

- ``reg_success``: fraction of ``--reg-frames`` frames, drawn at random from both sequences,
  registered from the N_v x N_in hypotheses with rotation error < 5 deg and translation error
  < 1 cm (the pose translation, i.e. the model origin);
- ``adds_auc`` / ``add_auc``: tracking each whole sequence from a registration of its frame 0,
  frames of both sequences pooled (AUC 0-10 cm, SPEC section 7);
- ``register_s`` / ``track_s``: median seconds of one registration / one tracking step.

Results are printed per object as they come and written to ``--json`` after every object.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

SEQUENCE_SEED = 1000
"""Sequence seeds: SEQUENCE_SEED + 10 * object index + motion index (fixed, so caches are reused)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core.pose.settings import PoseSettings
    from ._settings import add_dataclass_arguments

    p.add_argument("--json", type=Path, default=None, help="write the results to this JSON file")
    p.add_argument("--objects", nargs="+", default=None,
                   help="YCB object names (default: the four shared scans)")
    p.add_argument("--motions", nargs="+", default=["robot", "hand"], choices=["robot", "hand", "static"],
                   help="sequence motions (default: robot hand)")
    p.add_argument("--frames", type=int, default=120, help="frames per sequence (default 120)")
    p.add_argument("--reg-frames", type=int, default=40, help="registration frames per object (default 40)")
    p.add_argument("--track-frames", type=int, default=0,
                   help="track only the first N frames of each sequence (0 = all)")
    p.add_argument("--no-track", action="store_true", help="registration only")
    p.add_argument("--no-register", action="store_true", help="tracking only")
    p.add_argument("--seed", type=int, default=0, help="seed of the registration frame draw")
    p.add_argument("--cache", type=Path, default=None, help="sequence cache folder (default <repo>/.cache/bench_pose)")
    p.add_argument("--generate-only", action="store_true", help="only make (or check) the cached sequences")
    add_dataclass_arguments(p, PoseSettings)


def sequence_path(cache: Path, obj: str, motion: str, frames: int) -> Path:
    return cache / f"{obj}_{motion}_f{frames}"


def ensure_sequence(cache: Path, obj: str, obj_index: int, motion: str, motion_index: int, frames: int) -> Path:
    """The cached ``uapose synth`` sequence of ``obj`` / ``motion``, rendered (Blender) when missing."""
    from ..core.assets import ycb_mesh

    out = sequence_path(cache, obj, motion, frames)
    meta = out / "meta.json"
    if meta.is_file() and len(list((out / "rgb").glob("*.png"))) == frames:
        return out
    from ..render.synth import SynthSettings, synthesize

    import shutil

    print(f"bench-pose: rendering {out.name} ({frames} frames, Blender; cached for later runs)", flush=True)
    # Render into a side folder and rename when complete, so an interrupted run never leaves a
    # half-written sequence that a later run would take for a finished one.
    part = out.with_name(out.name + ".partial")
    shutil.rmtree(part, ignore_errors=True)
    synthesize(SynthSettings(out=str(part), mesh=str(ycb_mesh(obj)), frames=frames, motion=motion,
                             seed=SEQUENCE_SEED + 10 * obj_index + motion_index, quiet=True))
    shutil.rmtree(out, ignore_errors=True)
    part.rename(out)
    return out


def pose_errors(T: np.ndarray | None, T_gt: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres); infinite for a missing pose."""
    from ..core.se3 import geodesic_angle

    if T is None or not np.all(np.isfinite(T)):
        return float("inf"), float("inf")
    return float(np.degrees(geodesic_angle(T, T_gt))), float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3]))


def bench_registration(est, seqs: list, n: int, rng: np.random.Generator) -> dict:
    picks = [(int(rng.integers(len(seqs))), None) for _ in range(n)]
    picks = [(k, int(rng.integers(len(seqs[k])))) for k, _ in picks]
    errs, times, lows = [], [], 0
    for j, (k, i) in enumerate(picks):
        f = seqs[k][i]
        r = est.register(f)
        re, te = pose_errors(r.pose, f.pose)
        errs.append((re, te))
        times.append(r.timings.get("total", float("nan")))
        lows += int(r.low_confidence)
        ok = re < 5.0 and te < 0.01
        print(f"  register {j + 1:2d}/{n} {seqs[k].root.name}[{i:3d}]: {re:7.2f} deg {te * 100:6.2f} cm "
              f"{'ok' if ok else 'FAIL'} ({times[-1]:.2f} s, seen IoU {r.seen_iou:.2f}, {r.status})", flush=True)
    e = np.array(errs)
    return {
        "reg_success": float(np.mean((e[:, 0] < 5.0) & (e[:, 1] < 0.01))),
        "register_s": float(np.median(times)),
        "reg_rot_median_deg": float(np.median(e[:, 0])),
        "reg_trans_median_cm": float(np.median(e[:, 1]) * 100),
        "reg_low_confidence": lows,
        "reg_frames": [{"seq": seqs[k].root.name, "frame": i, "rot_deg": a, "trans_m": b}
                       for (k, i), (a, b) in zip(picks, errs)],
    }


def bench_tracking(est, seq, points: np.ndarray, limit: int) -> dict:
    from ..core.metrics import add, adds

    n = len(seq) if limit <= 0 else min(limit, len(seq))
    f0 = seq[0]
    r = est.register(f0)
    T = r.pose
    add_e, adds_e, times = [], [], []
    for i in range(n):
        f = seq[i] if i else f0
        if i:
            r = est.track(f, T)
            T = r.pose
            times.append(r.timings.get("total", float("nan")))
        add_e.append(add(T, f.pose, points) if T is not None else float("inf"))
        adds_e.append(adds(T, f.pose, points) if T is not None else float("inf"))
        if i % 20 == 0 or i == n - 1:
            print(f"  track {seq.root.name}[{i:3d}]: ADD {add_e[-1] * 1000:6.1f} mm ADD-S {adds_e[-1] * 1000:6.1f} mm "
                  f"seen IoU {r.seen_iou:.2f}", flush=True)
    return {"add": add_e, "adds": adds_e, "track_s": times}


def run(args: argparse.Namespace) -> int:
    from ..core.assets import REPO_ROOT, YCB_OBJECTS
    from ..core.mesh import load_mesh
    from ..core.metrics import auc
    from ..core.pose import PoseEstimator
    from ..core.pose.settings import PoseSettings
    from ..core.sequence import Sequence
    from ._settings import dataclass_from_args

    settings = dataclass_from_args(PoseSettings, args)
    objects = args.objects or list(YCB_OBJECTS)
    cache = args.cache or (REPO_ROOT / ".cache" / "bench_pose")
    cache.mkdir(parents=True, exist_ok=True)
    results: dict = {"settings": vars(settings), "frames": args.frames, "motions": args.motions, "objects": {}}
    for oi, obj in enumerate(objects):
        oidx = YCB_OBJECTS.index(obj) if obj in YCB_OBJECTS else oi
        paths = [ensure_sequence(cache, obj, oidx, m, mi, args.frames)
                 for mi, m in enumerate(args.motions)]
        if args.generate_only:
            continue
        seqs = [Sequence(p) for p in paths]
        model = load_mesh(seqs[0].model_path)
        est = PoseEstimator(model, settings)
        points = model.vertices.astype(np.float64)
        print(f"bench-pose: {obj} ({len(model.faces)} faces)", flush=True)
        # Warm-up: numba compiles (or loads its cache) on the first calls; keep it out of the medians.
        t0 = time.perf_counter()
        est.track(seqs[0][0], seqs[0][0].pose)
        est.register(seqs[0][0])
        print(f"  warm-up {time.perf_counter() - t0:.1f} s", flush=True)
        row: dict = {}
        if not args.no_register:
            row.update(bench_registration(est, seqs, args.reg_frames, np.random.default_rng(args.seed + oidx)))
        if not args.no_track:
            add_e, adds_e, times, per_seq = [], [], [], {}
            for s in seqs:
                t = bench_tracking(est, s, points, args.track_frames)
                add_e += t["add"]
                adds_e += t["adds"]
                times += t["track_s"]
                per_seq[s.root.name] = {"add_auc": auc(np.array(t["add"])), "adds_auc": auc(np.array(t["adds"]))}
            row.update({"adds_auc": auc(np.array(adds_e)), "add_auc": auc(np.array(add_e)),
                        "track_s": float(np.median(times)) if times else None, "per_sequence": per_seq})
        results["objects"][obj] = row
        _print_table(results["objects"])
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(results, indent=1, default=float))
    if args.json and not args.generate_only:
        print(f"wrote {args.json}")
    return 0


def _print_table(rows: dict) -> None:
    def fmt(v, spec):
        return format(v, spec) if isinstance(v, (int, float)) else "n/a"

    print(f"{'object':<22} {'reg_success':>11} {'ADD-S AUC':>10} {'ADD AUC':>8} {'register s':>10} {'track ms':>9}")
    for name, r in rows.items():
        track_ms = r["track_s"] * 1000 if isinstance(r.get("track_s"), float) else None
        print(f"{name:<22} {fmt(r.get('reg_success'), '11.3f')} {fmt(r.get('adds_auc'), '10.2f')} "
              f"{fmt(r.get('add_auc'), '8.2f')} {fmt(r.get('register_s'), '10.2f')} {fmt(track_ms, '9.1f')}", flush=True)
