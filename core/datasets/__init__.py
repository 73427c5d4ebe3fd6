"""Sequence readers, one module per on-disk format, behind one entry point.

``open_sequence(path, object=None, format="auto")`` returns a sequence object that every part of the
project reads frames through (``run``, ``eval``, ``scene``, the bench, the add-on). Every reader gives the
same interface as :class:`~uapose.core.sequence.Sequence` (the SPEC section 8 folder):

- ``root`` (Path), ``names`` (frame stems), ``len(seq)``, ``seq[i]`` -> :class:`~uapose.core.sequence.Frame`
  (each frame carries its own ``K``), ``has_mask(i)``, ``has_pose(i)``, ``gt_poses()``, ``image_path(i)``;
- ``K`` (the first frame's intrinsics), ``refs`` (posed references or None), ``model_path`` (ground-truth
  mesh or None), ``meta`` (dict), ``format`` (the format's name), ``object`` (the object's name or None).

Formats: ``spec`` (our folder, ``core/sequence.py``) and ``ycbv`` (YCB-Video's native layout,
``core/datasets/ycbv.py``). ``docs/data.md`` describes each.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..sequence import Frame, Sequence, SequenceError

FORMATS = ("auto", "spec", "ycbv")


def detect_format(path: str | Path) -> str:
    """The format of the folder at ``path`` (a name from :data:`FORMATS`, never "auto")."""
    root = Path(path)
    if not root.is_dir():
        raise SequenceError(f"{root}: not a folder")
    if (root / "rgb").is_dir() or (root / "cam_K.txt").is_file():
        return "spec"
    if any(root.glob("*-meta.mat")):
        return "ycbv"
    raise SequenceError(f"{root}: not a sequence folder of a known format (looked for rgb/ + cam_K.txt, "
                        "or YCB-Video's NNNNNN-color.png / -meta.mat)")


def open_sequence(path: str | Path, object: str | None = None, format: str = "auto"):
    """Open the sequence at ``path``.

    Args:
        path: the sequence folder.
        object: which object to follow, where the format holds several (YCB-Video: a name such as
            ``006_mustard_bottle`` or its class id); ignored by single-object formats.
        format: one of :data:`FORMATS`; "auto" detects it from the folder.
    """
    if format not in FORMATS:
        raise SequenceError(f"--format: expected one of {', '.join(FORMATS)}, got {format!r}")
    fmt = detect_format(path) if format == "auto" else format
    if fmt == "spec":
        return Sequence(path)
    from .ycbv import YcbvSequence

    return YcbvSequence(path, object)


class FrameList:
    """Posed views held in memory (references taken from another sequence), with the interface of
    ``Sequence.refs``: ``root``, ``names``, ``len()``, indexing."""

    def __init__(self, frames: list[Frame], root: str | Path, label: str = "") -> None:
        self.frames = list(frames)
        self.root = Path(root)
        self.names = [f.name for f in self.frames]
        self.label = label
        """How the views were chosen, for the RUN summary (e.g. ``0001:000001,000020``)."""

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> Frame:
        return self.frames[i]


def parse_refs_spec(spec: str) -> tuple[Path, list[str] | None]:
    """``SEQ[:F1,F2,...]`` -> (SEQ, frame stems or indices, None when not given)."""
    path, _, frames = str(spec).partition(":")
    return Path(path), [f.strip() for f in frames.split(",") if f.strip()] or None


def refs_from(spec: str, object: str | None = None, format: str = "auto", n_default: int = 2) -> FrameList:
    """Posed references taken from frames of any readable sequence (``--refs-from SEQ[:FRAMES]``).

    Args:
        spec: ``SEQ`` or ``SEQ:F1,F2`` with frame stems (``000001``) or 0-based indices.
        object: the object in that sequence (``--refs-object``).
        n_default: without frames, this many spread evenly over the sequence (first and last for 2).
    Each chosen frame must have a pose and a mask.
    """
    path, frames = parse_refs_spec(spec)
    seq = open_sequence(path, object=object, format=format)
    if frames is None:
        n = len(seq)
        idx = sorted(set(int(round(k)) for k in np.linspace(0, n - 1, min(n_default, n))))
    else:
        idx = []
        for f in frames:
            if f in seq.names:
                idx.append(seq.names.index(f))
            elif f.lstrip("-").isdigit() and -len(seq) <= int(f) < len(seq):
                idx.append(int(f) % len(seq))
            else:
                raise SequenceError(f"--refs-from: {path} has no frame {f!r} (frames {seq.names[0]}..{seq.names[-1]})")
    views = []
    for i in idx:
        frame = seq[i]
        if frame.pose is None or frame.mask is None or not frame.mask.any():
            raise SequenceError(f"--refs-from: frame {seq.names[i]} of {path} needs a pose and a non-empty mask")
        views.append(frame)
    return FrameList(views, path, label=f"{path}:{','.join(seq.names[i] for i in idx)}")
