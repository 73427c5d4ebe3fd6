"""``uapose ycbv-model --object NAME --out MESH``: a shared YCB scan moved into the YCB-Video object frame.

YCB-Video's poses place its own object models; the shared scans (google_16k frame) differ from them by a
rigid transform per object (``assets/ycb/google16k_to_ycbv_frame.json``). The moved scan, written as a
coloured PLY, is what ``run --model`` and ``eval`` need next to a YCB-Video scene (``docs/data.md``).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--object", required=True, help="YCB object, e.g. 006_mustard_bottle")
    p.add_argument("--out", required=True, type=Path, help="PLY file to write")


def run(args: argparse.Namespace) -> int:
    from ..core.datasets.ycbv import YCBV_CLASSES, class_id, ycbv_model
    from ..core.errors import UserError

    name = YCBV_CLASSES[class_id(args.object) - 1]
    if args.out.is_dir():
        raise UserError(f"--out: {args.out} is a folder; give a .ply file name")
    path = ycbv_model(name, args.out)  # a missing scan: FileNotFoundError, reported by the CLI in one line
    print(f"uapose ycbv-model: wrote {path} ({name} in the YCB-Video frame)")
    return 0
