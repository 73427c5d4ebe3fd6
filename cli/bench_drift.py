"""``uapose bench-drift --seq SEQ --model MESH [--frames 10,20,30]``: does the refiner stay at the truth?

Tracking refines from the last pose; a refiner whose optimum is not the true pose walks away from it a little on
every frame, and where the geometry leaves a direction free (a can's turn about its axis) nothing brings it back.
This measures that walk directly: on each chosen frame, start at the ground-truth pose and apply the tracking
refinement ``--repeats`` times (as if the object stood still for that many frames), then report how far the
result lies from the truth: the rotation about the model's long axis (signed, degrees), the whole rotation and
the translation error (mm). With ``--start-offset D`` each frame starts turned by +D and -D degrees about
that axis instead: how well the refiner comes back (a refiner that never moves has no drift, and no basin). Each configuration switches one term off or changes one setting, so the table says
which term pulls (``docs/pose.md``, "What falls short").

Configurations: ``default``, ``no_photo`` (w_photo 0), ``no_sil`` (w_sil 0), ``no_unseen`` (w_unseen 0), plus
any ``--config NAME:key=value,...`` of ``PoseSettings`` fields. Printed as a table; ``--json`` writes it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

BUILT_IN = {"default": {}, "no_photo": {"w_photo": 0.0}, "no_sil": {"w_sil": 0.0}, "no_unseen": {"w_unseen": 0.0}}
"""Configurations every run reports: the defaults and each term of the refiner switched off."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seq", required=True, help="a sequence with ground-truth poses (any readable format)")
    p.add_argument("--object", default=None, help="the object of a multi-object format (YCB-Video, BOP)")
    p.add_argument("--model", required=True, type=Path, help="the model mesh (PLY/OBJ/GLB; vertex 'uncertainty' if partial)")
    p.add_argument("--frames", default="10,20,30", help="comma-separated frame indices (default 10,20,30)")
    p.add_argument("--repeats", type=int, default=5, help="tracking refinements per frame, each from the last (default 5)")
    p.add_argument("--config", action="append", default=[], metavar="NAME:key=value,...",
                   help="an extra configuration of PoseSettings fields, e.g. 'photo3:w_photo=3' (repeatable)")
    p.add_argument("--start-offset", type=float, default=0.0,
                   help="start turned by +- this many degrees about the model's long axis (through its centre), "
                        "both signs reported: can the refiner come back? (default 0: start at the truth)")
    p.add_argument("--json", type=Path, default=None, help="write the table to this JSON file")


def parse_config(spec: str) -> tuple[str, dict]:
    """('name', {field: value}) of ``NAME:key=value,...``; values are cast to the field's type."""
    from ..core.pose.settings import PoseSettings

    name, _, body = spec.partition(":")
    if not name or not body:
        raise SystemExit(f"--config {spec!r}: expected NAME:key=value[,key=value...]")
    defaults = PoseSettings()
    out = {}
    for item in body.split(","):
        key, _, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not hasattr(defaults, key):
            raise SystemExit(f"--config {spec!r}: PoseSettings has no field {key!r}")
        kind = type(getattr(defaults, key))
        out[key] = (value.strip().lower() in ("1", "true", "yes")) if kind is bool else kind(value)
    try:
        PoseSettings(**out)
    except ValueError as e:
        raise SystemExit(f"--config {spec!r}: {e}")
    return name, out


def drift(T: np.ndarray, G: np.ndarray, axis: np.ndarray) -> tuple[float, float, float]:
    """(signed degrees about ``axis`` (3,), whole rotation degrees, translation mm) of pose T (4, 4) against G (4, 4).

    The error rotation is taken in the object frame (G^-1 T), so ``axis`` is an object-frame direction.
    """
    from ..core.se3 import so3_log

    w = np.degrees(so3_log(G[:3, :3].T @ T[:3, :3]))
    return float(w @ axis), float(np.linalg.norm(w)), float(np.linalg.norm(T[:3, 3] - G[:3, 3]) * 1000.0)


def turned(pose: np.ndarray, axis: np.ndarray, center: np.ndarray, degrees: float) -> np.ndarray:
    """(4, 4) ``pose`` with the object turned by ``degrees`` about the object-frame ``axis`` through ``center``."""
    from ..core.se3 import so3_exp

    R = so3_exp(np.radians(degrees) * axis)
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = center - R @ center
    return pose @ M


def long_axis(vertices: np.ndarray) -> np.ndarray:
    """(3,) unit principal axis of largest extent of (V, 3) vertices."""
    v = np.asarray(vertices, np.float64)
    _, _, axes = np.linalg.svd(v - v.mean(0), full_matrices=False)
    return axes[0]


def run(args: argparse.Namespace) -> int:
    from ..core.datasets import open_sequence
    from ..core.mesh import load_mesh
    from ..core.pose.refiner import RenderCompareRefiner
    from ..core.pose.settings import PoseSettings

    seq = open_sequence(args.seq, object=args.object)
    mesh = load_mesh(args.model)
    try:
        frames = [int(f) for f in str(args.frames).split(",") if f.strip()]
    except ValueError:
        raise SystemExit(f"--frames {args.frames!r}: expected comma-separated frame indices")
    bad = [f for f in frames if not 0 <= f < len(seq)]
    if bad:
        raise SystemExit(f"--frames: {bad} outside the sequence's 0..{len(seq) - 1}")
    if args.repeats < 1:
        raise SystemExit(f"--repeats: must be >= 1, got {args.repeats}")
    configs = dict(BUILT_IN)
    configs.update(parse_config(c) for c in args.config)
    axis = long_axis(mesh.vertices)
    loaded = {f: seq.frame(f) for f in frames}
    missing = [f for f, fr in loaded.items() if fr.pose is None]
    if missing:
        raise SystemExit(f"{args.seq}: frames {missing} have no ground-truth pose")
    offsets = [0.0] if args.start_offset == 0 else [args.start_offset, -args.start_offset]
    table: dict = {}
    print(f"bench-drift: {args.seq}, model {args.model}, {args.repeats} tracking refinements from the true pose; "
          f"per frame: degrees about the long axis / whole rotation / mm", flush=True)
    labels = [_label(f, o) for f in frames for o in offsets]
    print(f"{'config':14s} " + " ".join(f"{'frame ' + k:>22s}" for k in labels))
    for name, overrides in configs.items():
        settings = PoseSettings(**overrides)
        refiner = RenderCompareRefiner(settings, crop_size=settings.track_size)
        row = {}
        for f, frame in loaded.items():
            for offset in offsets:
                T = turned(frame.pose, axis, mesh.center, offset)
                for _ in range(args.repeats):
                    T = refiner.refine(mesh, frame, T[None], settings.iters_track)[0]
                about, angle, mm = drift(T, frame.pose, axis)
                row[_label(f, offset)] = {"start_offset_deg": offset, "about_axis_deg": about, "rotation_deg": angle,
                            "translation_mm": mm}
        table[name] = {"settings": overrides, "frames": row}
        print(f"{name:14s} " + " ".join(f"{r['about_axis_deg']:+7.1f} {r['rotation_deg']:5.1f} {r['translation_mm']:6.1f}"
                                         for r in row.values()), flush=True)
        if args.json:  # after every configuration, so a stopped run keeps what it measured
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps({"seq": str(args.seq), "model": str(args.model), "repeats": args.repeats,
                                             "start_offset": args.start_offset, "axis": axis.tolist(),
                                             "configs": table}, indent=1))
    return 0


def _label(frame: int, offset: float) -> str:
    """Column / JSON key of one start: the frame index, with the start offset when there is one."""
    return str(frame) if offset == 0 else f"{frame}{offset:+g}"
