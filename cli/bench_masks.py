"""``uapose bench-masks --seq SEQ [SEQ ...] [--json OUT]``: a mask source over sequences given only frame 0's mask.

Per sequence: mean / min IoU of frames 1..N-1 against the sequence's own masks (frames without a mask
file are not scored), the number of collapses, median / p90 milliseconds per frame. The prior is the
ground-truth pose's projection perturbed by ``--perturb-mm`` / ``--perturb-deg`` per frame (``--prior gt``,
needs ``annotated_poses/`` and ``model/``), what a run's loop saw (``--prior run --prior-run RUN ...``: its start
model where its loop predicted the object: the constant-velocity step from its two previous poses) or
none. See docs/masks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from ._settings import add_dataclass_arguments, dataclass_from_args


@dataclass
class BenchMasksSettings:
    """What ``bench-masks`` measures."""

    seq: list[str] = field(default_factory=list, metadata={"help": "sequence folders (SPEC layout or a dataset's, see --format)"})
    source: Literal["tracker", "prior"] = field(default="tracker", metadata={"help": "mask source: tracker (ImageMaskTracker) or prior (projection + depth)"})
    prior: Literal["gt", "run", "none"] = field(default="gt", metadata={"help": "prior passed to the source: gt = perturbed ground-truth projection, run = what a RUN's loop saw (--prior-run), none"})
    prior_run: list[str] = field(default_factory=list, metadata={"help": "--prior run: one RUN folder per --seq (its start model where its loop predicted the object)"})
    perturb_mm: float = field(default=5.0, metadata={"help": "translation error of the stand-in prior's pose (mm)"})
    perturb_deg: float = field(default=3.0, metadata={"help": "rotation error of the stand-in prior's pose (deg)"})
    prior_depth: bool = field(default=True, metadata={"help": "pass the prior's rendered depth too (occluders in front of the object)"})
    frames: int = field(default=0, metadata={"help": "use only the first N frames of each sequence (0 = all)"})
    object: str = field(default="", metadata={"help": "object to follow in multi-object formats (YCB-Video)"})
    format: str = field(default="auto", metadata={"help": "sequence format (auto, spec, ycbv, ...)"})
    seed: int = field(default=0, metadata={"help": "seed of the prior's perturbations"})


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core.masks import MaskTrackerSettings

    add_dataclass_arguments(p, BenchMasksSettings)
    add_dataclass_arguments(p, MaskTrackerSettings, prefix="tracker-")
    p.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")


def bench_one(path: str, s: BenchMasksSettings, tracker_settings, prior_run: str | None = None) -> dict:
    """Figures of one sequence (``TrackResult.summary`` plus the sequence's path); ``prior_run``: the RUN folder
    of ``--prior run`` for this sequence."""
    from ..core.datasets import open_sequence
    from ..core.masks import make_mask_source
    from ..core.masks.evaluate import gt_prior_fn, run_prior_fn, track_sequence
    from ..core.mesh import load_mesh

    seq = open_sequence(path, object=s.object or None, format=s.format)
    n = len(seq) if s.frames <= 0 else min(s.frames, len(seq))
    prior = None
    if s.prior == "gt":
        model = getattr(seq, "model_path", None)
        if model is None:
            raise SystemExit(f"bench-masks: {path}: --prior gt needs the ground-truth mesh (model/); use --prior none")
        prior = gt_prior_fn(load_mesh(model), s.perturb_mm, s.perturb_deg, s.seed)
    elif s.prior == "run":
        prior = run_prior_fn(prior_run, list(seq.names))
    source = make_mask_source(s.source, tracker_settings)
    res = track_sequence((seq[i] for i in range(n)), source, prior, s.prior_depth)
    return {"seq": str(path), **res.summary()}


def run(args: argparse.Namespace) -> int:
    from ..core.masks import MaskTrackerSettings

    s = dataclass_from_args(BenchMasksSettings, args)
    if not s.seq:
        raise SystemExit("bench-masks: --seq: give at least one sequence folder")
    if s.prior == "run" and len(s.prior_run) != len(s.seq):
        raise SystemExit(f"bench-masks: --prior-run: give one RUN folder per --seq ({len(s.seq)}), got {len(s.prior_run)}")
    ts = dataclass_from_args(MaskTrackerSettings, args, prefix="tracker-")
    rows = []
    print(f"{'sequence':50s} {'mean IoU':>9s} {'min IoU':>8s} {'collapses':>9s} {'median ms':>9s} {'p90 ms':>7s}")
    for k, path in enumerate(s.seq):  # by position: one sequence may be listed once per run to compare
        r = bench_one(path, s, ts, s.prior_run[k] if s.prior == "run" else None)
        rows.append(r)
        f = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
        print(f"{Path(path).name[:50]:50s} {f(r['mean_iou'], '9.3f')} {f(r['min_iou'], '8.3f')} {r['collapses']:9d} "
              f"{f(r['median_ms'], '9.1f')} {f(r['p90_ms'], '7.1f')}", flush=True)
    out = {"settings": {k: getattr(s, k) for k in s.__dataclass_fields__},
           "tracker": {k: getattr(ts, k) for k in ts.__dataclass_fields__} if s.source == "tracker" else None,
           "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                       "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
           "sequences": rows}
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0
