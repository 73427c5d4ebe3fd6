"""The RUN folder that ``uapose run`` writes and ``uapose eval`` / the add-on read.

::

    RUN/poses/NNNNNN.txt   4x4 object-to-camera per frame (names as SEQ/rgb)
    RUN/frames.csv         frame, seen_iou, uncertainty_rate, score, in_pool, rebuilt, ms
    RUN/model/final.ply    final model (vertex colours + ``uncertainty``); rebuilds beside it
    RUN/summary.json       settings, start mode, n_rebuild, timings
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .sequence import SequenceError, read_json, read_pose

FRAME_COLUMNS = ("frame", "seen_iou", "uncertainty_rate", "score", "in_pool", "rebuilt", "ms")


def read_run_poses(run: str | Path, names: list[str]) -> list[np.ndarray | None]:
    """Poses for the given frame names; None where RUN has no pose file for a frame."""
    folder = Path(run) / "poses"
    if not folder.is_dir():
        raise SequenceError(f"{folder}: missing (a RUN folder holds poses/NNNNNN.txt)")
    return [read_pose(folder / f"{n}.txt") if (folder / f"{n}.txt").is_file() else None for n in names]


def read_summary(run: str | Path) -> dict:
    """RUN/summary.json ({} when absent)."""
    return read_json(Path(run) / "summary.json")


def read_frames_csv(run: str | Path) -> list[dict]:
    """Rows of RUN/frames.csv with numeric values (empty list when absent)."""
    p = Path(run) / "frames.csv"
    if not p.is_file():
        return []
    rows = []
    with p.open(newline="") as f:
        for row in csv.DictReader(f):
            parsed: dict = {}
            for k, v in row.items():
                try:
                    parsed[k] = int(v) if k in ("frame", "in_pool", "rebuilt") else float(v)
                except (TypeError, ValueError):
                    parsed[k] = v
            rows.append(parsed)
    return rows


class FramesCsvWriter:
    """Appends one row per frame and flushes, so a crash keeps every finished frame."""

    def __init__(self, path: str | Path, columns: tuple[str, ...] = FRAME_COLUMNS) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = columns
        self._file = self.path.open("w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=list(columns))
        self._writer.writeheader()
        self._file.flush()

    def write(self, **row) -> None:
        self._writer.writerow({k: row.get(k, "") for k in self.columns})
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "FramesCsvWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
