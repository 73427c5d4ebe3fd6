"""``uapose run --seq SEQ --out RUN [options]``: estimate the pose in every frame of a sequence.

Two paths:

- The UA-Pose online loop (default; ``core.online.OnlineRunner``): the model starts from the posed
  references (``--start refs``, the paper's main case), the first frame (``--first-frame``) or a given
  mesh (``--start model --model-path MESH``); poses are filtered by uncertainty, confident frames
  join the memory pool and the model is completed online. ``--baseline``, ``--no-completion``,
  ``--complete-every-insert``, ``--no-pool-filter`` and ``--geodesic-sampling`` select the paper's
  Table 2/4 rows. SDF settings take an ``--sdf-`` prefix (``--sdf-steps 500``).
- The model-based start (``--model MESH``, FoundationPose's setting): the given mesh is taken as a
  fully seen model, frame 0 is registered from the N_v x N_in hypotheses and every later frame is
  tracked from the previous estimate; no pool, no completion.

Both write the RUN folder (``core/run_folder.py``) frame by frame: ``poses/NNNNNN.txt``,
``frames.csv`` (flushed per frame) and, at the end, ``summary.json`` and ``model/final.ply``.

In the model-based path a frame that cannot be used (no mask, empty mask, no depth in the mask)
keeps the previous pose (nothing is written before the first registration succeeds). A frame
without a mask file gets the previous pose's projection checked against depth (SPEC section 5).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core.model.settings import ModelSettings
    from ..core.online.settings import OnlineSettings
    from ..core.pose.settings import PoseSettings
    from ._settings import add_dataclass_arguments

    from ._sequence import add_sequence_arguments

    add_sequence_arguments(p, refs=True)
    p.add_argument("--out", required=True, type=Path, help="RUN folder to write")
    p.add_argument("--model", type=Path, default=None,
                   help="model-based start: this mesh (PLY/OBJ/GLB, metres) as a fully seen model, tracking only")
    p.add_argument("--first-frame", action="store_true", help="start from the first frame's RGB-D (same as --start first_frame)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    add_dataclass_arguments(p, OnlineSettings)
    add_dataclass_arguments(p, PoseSettings)
    add_dataclass_arguments(p, ModelSettings, prefix="sdf-")


def run(args: argparse.Namespace) -> int:
    if args.model is not None:
        return _run_model_based(args)
    return _run_online(args)


def _run_online(args: argparse.Namespace) -> int:
    from ..core.model.settings import ModelSettings
    from ..core.online import OnlineRunner
    from ..core.online.settings import OnlineSettings
    from ..core.pose.settings import PoseSettings
    from ..core.sequence import SequenceError
    from ._settings import dataclass_from_args

    if args.first_frame:
        args.start = "first_frame"
    try:
        from ._sequence import open_from_args

        settings = dataclass_from_args(OnlineSettings, args)
        runner = OnlineRunner(open_from_args(args), args.out, settings, dataclass_from_args(PoseSettings, args),
                              dataclass_from_args(ModelSettings, args, prefix="sdf-"))
        summary = runner.run(progress=not args.quiet)
    except (SequenceError, FileNotFoundError, ValueError) as e:
        print(f"uapose run: {e}")
        return 1
    t = summary.get("timings", {})
    print(f"uapose run: {summary.get('n_frames')} frames, {summary.get('n_rebuild')} rebuilds, "
          f"median frame {t.get('median_frame_ms')} ms; wrote {args.out}")
    return 0


def _run_model_based(args: argparse.Namespace) -> int:
    import numpy as np

    from ..core.mesh import load_mesh
    from ..core.pose import PoseEstimator
    from ..core.pose.settings import PoseSettings
    from ..core.run_folder import FramesCsvWriter
    from ..core.sequence import Sequence, SequenceError, write_pose
    from ._settings import dataclass_from_args

    try:
        from ._sequence import open_from_args

        seq = open_from_args(args)
        model = load_mesh(args.model)
    except (SequenceError, FileNotFoundError, ValueError) as e:
        print(f"uapose run: {e}")
        return 1
    model.uncertainty[:] = 0.0  # model-based start: every vertex counts as seen
    settings = dataclass_from_args(PoseSettings, args)
    est = PoseEstimator(model, settings)
    out: Path = args.out
    (out / "poses").mkdir(parents=True, exist_ok=True)
    n = len(seq) if args.max_frames <= 0 else min(args.max_frames, len(seq))  # OnlineSettings.max_frames
    statuses: dict[str, int] = {}
    n_low = 0
    step_ms: list[float] = []
    register_s = None
    prev = None
    t_start = time.perf_counter()
    with FramesCsvWriter(out / "frames.csv") as csv:
        for i in range(n):
            t0 = time.perf_counter()
            frame = seq[i]
            if frame.mask is None and prev is not None:
                from ..core.online.loop import projected_mask

                frame.mask = projected_mask(model, frame.K, prev, frame.depth)
            result = est.register(frame) if prev is None else est.track(frame, prev)
            if prev is None and result.ok:
                register_s = result.timings.get("total")
            statuses[result.status] = statuses.get(result.status, 0) + 1
            n_low += int(result.low_confidence)
            if result.pose is not None:
                prev = result.pose
                write_pose(out / "poses" / f"{frame.name}.txt", prev)
            ms = (time.perf_counter() - t0) * 1000.0
            if i > 0:
                step_ms.append(ms)
            csv.write(frame=i, seen_iou=f"{result.seen_iou:.4f}", uncertainty_rate=f"{result.uncertainty_rate:.4f}",
                      score=f"{result.score:.4f}", in_pool=0, rebuilt=0, ms=f"{ms:.1f}")
            if not args.quiet and (i % 10 == 0 or i == n - 1 or not result.ok):
                print(f"uapose run: frame {i + 1}/{n} {frame.name}: seen IoU {result.seen_iou:.3f} "
                      f"score {result.score:.3f} {result.status}{' (low confidence)' if result.low_confidence else ''} "
                      f"{ms:.0f} ms", flush=True)
    model.save_ply(out / "model" / "final.ply")
    summary = {
        "start": "model",
        "model": str(args.model),
        "sequence": str(args.seq),
        "n_frames": n,
        "n_rebuild": 0,
        "statuses": statuses,
        "n_low_confidence": n_low,
        "timings": {
            "register_s": register_s,
            "track_ms_median": float(np.median(step_ms)) if step_ms else None,
            "total_s": time.perf_counter() - t_start,
        },
        "settings": vars(settings),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"uapose run: wrote {n} frames to {out}")
    return 0
