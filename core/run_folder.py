"""The RUN folder that ``uapose run`` writes and ``uapose eval`` / the add-on read (SPEC section 9).

::

    RUN/poses/NNNNNN.txt   4x4 object-to-camera per frame (names as SEQ/rgb), each written atomically
    RUN/frames.csv         one row per processed frame: status (ok / low_confidence / failed:reason), seen_iou, ...
    RUN/model/initial.ply, rebuild_NNN_frameNNNNNN.ply, final.ply (vertex colours + ``uncertainty``)
    RUN/summary.json       run_format, sequence, start, settings, status (running / done / interrupted / failed), frames done, error
    RUN/sequence.json      what a viewer needs of the sequence (K, image files, ground truth): written before the first frame
    RUN/state.json         the loop's state after the last complete frame (what ``--resume`` continues from)
    RUN/state/             masks of pooled frames that had no mask file (projected masks), for ``--resume``
    RUN/masks/NNNNNN.png   the mask of each frame whose mask came from a mask source (``--masks track|auto``)
    RUN/masks.png          a contact sheet of up to 12 of those masks over their frames, on close

The contract: a RUN belongs to one run of one sequence. :func:`claim_run_dir` refuses a non-empty
folder unless told to overwrite it (only a RUN's own files are removed) or to resume it, and refuses a
RUN equal to or inside the sequence folder.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .sequence import SequenceError, read_json, read_pose

RUN_FORMAT = 2
"""Version of the RUN folder layout, written as ``run_format`` in summary.json and read by the Blender add-on
(``uapose_addon/run_folder.py`` keeps the same number; ``tests/test_addon_protocol.py`` checks they agree).
Format 1 (no ``run_format`` key) had no sequence.json. Bump it whenever a reader of the old layout would
misread the new one."""
SEQUENCE_JSON = "sequence.json"

FRAME_COLUMNS = ("frame", "seen_iou", "uncertainty_rate", "score", "in_pool", "rebuilt", "ms")
RUN_ENTRIES = ("poses", "model", "frames.csv", "summary.json", "state.json", "state", SEQUENCE_JSON, "masks", "masks.png",
               "frames.csv.tmp", "summary.json.tmp", "state.json.tmp", SEQUENCE_JSON + ".tmp")
"""What a run writes into its RUN folder (``--overwrite`` removes exactly these)."""
EXISTING_MODES = ("refuse", "overwrite", "resume")


class RunFolderError(SequenceError):
    """A RUN folder that cannot be used as asked; the message names the folder and the way out."""


def _inside(child: Path, parent: Path) -> bool:
    child, parent = child.resolve(), parent.resolve()
    return child == parent or parent in child.parents


def claim_run_dir(run: str | Path, seq_root: str | Path | None, existing: str = "refuse") -> str:
    """Check (and with ``existing="overwrite"`` clear) the RUN folder before a run writes into it.

    Args:
        run: the RUN folder.
        seq_root: the sequence folder the run reads (a RUN equal to or inside it is refused).
        existing: "refuse" (a non-empty RUN is an error), "overwrite" (remove the previous run's files
            first; a folder that holds no run is never emptied) or "resume" (needs RUN/state.json).

    Returns:
        "new" (empty or absent folder), "overwritten" or "resume".
    Raises:
        RunFolderError naming the folder and the flag that helps.
    """
    import shutil

    run = Path(run)
    if existing not in EXISTING_MODES:
        raise ValueError(f"existing: expected one of {EXISTING_MODES}, got {existing!r}")
    if seq_root is not None and _inside(run, Path(seq_root)):
        raise RunFolderError(f"{run}: the RUN folder is the sequence folder {seq_root} or inside it "
                             "(its model/ would be taken as ground truth); choose a folder outside the sequence")
    if run.exists() and not run.is_dir():
        raise RunFolderError(f"{run}: exists and is not a folder; choose a folder for the RUN")
    entries = sorted(p.name for p in run.iterdir()) if run.is_dir() else []
    if existing == "resume":
        if not (run / "state.json").is_file():
            raise RunFolderError(f"{run}: nothing to resume (no state.json: not a run, or one from before resume "
                                 "existed); use --overwrite to start again")
        _check_writable(run)
        return "resume"
    if not entries:
        _check_writable(run)
        return "new"
    summary = read_summary(run) if (run / "summary.json").is_file() else {}
    nothing_done = (summary.get("status") in ("created", "failed", "interrupted")  # not "running": maybe another process
                    and not summary.get("n_frames") and not any((run / "poses").glob("*.txt")))
    if existing == "refuse" and nothing_done and set(entries) <= set(RUN_ENTRIES):
        existing = "overwrite"  # a run that stopped before its first frame: nothing to lose
    if existing == "refuse":
        what = read_summary(run).get("status") if (run / "summary.json").is_file() else None
        held = f"a {what} run" if what else f"{len(entries)} entries ({', '.join(entries[:3])}{', ...' if len(entries) > 3 else ''})"
        raise RunFolderError(f"{run}: not empty (holds {held}); pass --overwrite to replace the previous run, "
                             "--resume to continue it, or choose another --out")
    ours = [e for e in entries if e in RUN_ENTRIES]
    if not any(e in ("summary.json", "frames.csv", "poses", "state.json") for e in entries):
        raise RunFolderError(f"{run}: not empty and not a RUN folder (no summary.json, frames.csv or poses/); "
                             "--overwrite only replaces a previous run; choose an empty or new folder")
    _check_writable(run)
    for e in ours:
        p = run / e
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()
    return "overwritten"


def _check_writable(run: Path) -> None:
    """Create ``run`` and check that files can be written in it (RunFolderError otherwise)."""
    import os

    try:
        run.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunFolderError(f"{run}: cannot create the RUN folder ({e.strerror or e})") from None
    if not os.access(run, os.W_OK | os.X_OK):
        raise RunFolderError(f"{run}: not writable; choose a folder you can write to")


def sequence_fingerprint(seq) -> dict:
    """What identifies a sequence independently of where it lies: frame count, first/last names, K,
    and a hash of the first RGB file (a copied or moved sequence keeps it; another sequence does not)."""
    import hashlib

    names = list(seq.names)
    h = hashlib.sha1()
    h.update(np.asarray(seq.K, dtype=np.float64).round(6).tobytes())
    try:  # every reader names its colour files (core/datasets)
        first = Path(seq.image_path(0))
    except Exception:
        first = None
    if first is not None and not first.is_file():
        first = None
    if first is not None:
        h.update(first.read_bytes())
    return {"n_frames": len(names), "first": names[0], "last": names[-1], "object": getattr(seq, "object", None),
            "sha1": h.hexdigest()[:16]}


def describe_sequence(seq) -> dict:
    """RUN/sequence.json: the sequence as the add-on shows it, so that it never reads a dataset layout itself.

    Image and model paths are relative to ``root`` where they lie inside it (a moved sequence is found
    again from a new root), absolute otherwise. ``gt_poses`` holds one 4x4 object-to-camera list per
    frame, or null where the frame has none.
    """
    import os

    root = Path(seq.root).resolve()

    def rel(p) -> str:
        p = Path(p).resolve()
        return Path(os.path.relpath(p, root)).as_posix() if root in p.parents else str(p)

    gt = _shown_gt_poses(seq)
    model = getattr(seq, "model_path", None)
    return {
        "run_format": RUN_FORMAT,
        "root": str(root),
        "object": getattr(seq, "object", None),
        "K": np.asarray(seq.K, dtype=np.float64).tolist(),
        "names": list(seq.names),
        "images": [rel(seq.image_path(i)) for i in range(len(seq))],
        "gt_poses": [None if T is None else np.asarray(T, dtype=np.float64).tolist() for T in gt],
        "model": rel(model) if model is not None else None,
    }


def _shown_gt_poses(seq) -> list:
    """The ground-truth poses to show, None where a pose file is unreadable (the run itself reports such a
    frame; a viewer just shows no ground truth there)."""
    try:
        return seq.gt_poses() if hasattr(seq, "gt_poses") else [None] * len(seq)
    except SequenceError:
        pass
    pose_dir = getattr(seq, "pose_dir", None)  # the SPEC layout: read frame by frame
    out = []
    for i, name in enumerate(seq.names):
        try:
            out.append(read_pose(pose_dir / f"{name}.txt") if pose_dir is not None and seq.has_pose(i) else None)
        except SequenceError:
            out.append(None)
    return out


def write_sequence_description(run: str | Path, seq) -> Path:
    """Write RUN/sequence.json (:func:`describe_sequence`) atomically."""
    from .io_utils import atomic_write_json

    return atomic_write_json(Path(run) / SEQUENCE_JSON, describe_sequence(seq), indent=None)


def same_sequence(summary: dict, seq) -> tuple[bool, str]:
    """Whether a RUN's summary was made from ``seq``, and what differs when not.

    The fingerprint decides when the summary has one (a moved sequence still matches); otherwise the
    recorded path ("seq", or "sequence" in older RUNs).
    """
    recorded = summary.get("seq") or summary.get("sequence")
    fp = summary.get("seq_fingerprint")
    if fp:
        mine = sequence_fingerprint(seq)
        diff = [k for k in ("n_frames", "first", "last", "object", "sha1") if fp.get(k) != mine.get(k)]
        if diff:
            return False, f"recorded sequence {recorded} differs in {', '.join(diff)}"
        return True, ""
    if recorded and Path(recorded).resolve() != Path(seq.root).resolve():
        return False, f"recorded sequence {recorded}"
    return True, ""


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
                    if k in ("status", "name", "reason", "mask_source"):
                        parsed[k] = v
                    else:
                        parsed[k] = int(v) if k in ("frame", "in_pool", "rebuilt") else float(v)
                except (TypeError, ValueError):
                    parsed[k] = v
            rows.append(parsed)
    return rows


def truncate_frames_csv(path: str | Path, keep_below: int) -> int:
    """Drop the rows of frames.csv whose ``frame`` is >= ``keep_below`` (a resumed run redoes them); returns rows kept."""
    path = Path(path)
    if not path.is_file():
        return 0
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return 0
    header, body = rows[0], rows[1:]
    col = header.index("frame") if "frame" in header else 0
    kept = [r for r in body if r and r[col].isdigit() and int(r[col]) < keep_below]
    from .io_utils import atomic_write_text
    import io

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(kept)
    atomic_write_text(path, buf.getvalue())
    return len(kept)


class FramesCsvWriter:
    """Appends one row per frame and flushes, so a crash keeps every finished frame.

    ``append=True`` continues an existing file (a resumed run); one written with other columns (by an
    older version) is first rewritten with these, its rows' missing columns left empty.
    """

    def __init__(self, path: str | Path, columns: tuple[str, ...] = FRAME_COLUMNS, append: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = columns
        resume = append and self.path.is_file() and self.path.stat().st_size > 0
        if resume:
            self._match_columns()
        self._file = self.path.open("a" if resume else "w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=list(columns))
        if not resume:
            self._writer.writeheader()
        self._file.flush()

    def _match_columns(self) -> None:
        with self.path.open(newline="") as f:
            header = next(csv.reader(f), None)
            f.seek(0)
            rows = list(csv.DictReader(f))
        if header == list(self.columns):
            return
        from .io_utils import atomic_write_text
        import io

        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(self.columns))
        w.writeheader()
        w.writerows({k: r.get(k) or "" for k in self.columns} for r in rows)
        atomic_write_text(self.path, buf.getvalue())

    def write(self, **row) -> None:
        self._writer.writerow({k: row.get(k, "") for k in self.columns})
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "FramesCsvWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
