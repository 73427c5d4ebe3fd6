"""``uapose eval --seq SEQ --run RUN [--json OUT]``: ADD / ADD-S AUC and Chamfer distance."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ._sequence import add_sequence_arguments

    add_sequence_arguments(p)
    p.add_argument("--run", required=True, type=Path, help="RUN folder with poses/NNNNNN.txt")
    p.add_argument("--json", type=Path, default=None, help="write the results to this JSON file")
    p.add_argument("--align", choices=["auto", "first-frame", "none"], default="auto",
                   help="align the trajectory to ground truth through frame 0 (auto: when the run started from the first frame)")


def _json_safe(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None  # a failed frame (no pose): standard JSON has no infinity
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_json_safe(v) for v in x]
    return x


def run(args: argparse.Namespace) -> int:
    from ..core.evaluation import evaluate_run
    from ..core.sequence import SequenceError

    try:
        from ._sequence import open_from_args

        r = evaluate_run(open_from_args(args), args.run, align=args.align)
    except (SequenceError, FileNotFoundError, ValueError) as e:
        print(f"uapose eval: {e}")
        return 1
    cd = "n/a" if r["cd_cm"] is None else f"{r['cd_cm']:.3f}"
    nreb = "n/a" if r["n_rebuild"] is None else str(r["n_rebuild"])
    print(f"{'frames':>8} {'missing':>8} {'ADD AUC':>8} {'ADD-S AUC':>10} {'CD (cm)':>8} {'N_rebuild':>10}")
    print(f"{r['n_frames']:>8} {r['n_missing']:>8} {r['add_auc']:>8.2f} {r['adds_auc']:>10.2f} {cd:>8} {nreb:>10}")
    if r["aligned"]:
        print("(trajectory aligned to ground truth through frame 0)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_json_safe(r), indent=1))
        print(f"wrote {args.json}")
    return 0
