"""Sequence readers, one module per on-disk format, behind one entry point.

``open_sequence(path, object=None, format="auto")`` returns a sequence object that every part of the
project reads frames through (``run``, ``eval``, ``scene``, the bench, the add-on). Every reader gives the
same interface as :class:`~uapose.core.sequence.Sequence` (the SPEC section 8 folder):

- ``root`` (Path), ``names`` (frame stems), ``len(seq)``, ``seq[i]`` -> :class:`~uapose.core.sequence.Frame`
  (each frame carries its own ``K``), ``has_mask(i)``, ``has_pose(i)``, ``gt_poses()``;
- ``K`` (the first frame's intrinsics), ``refs`` (posed references or None), ``model_path`` (ground-truth
  mesh or None), ``meta`` (dict), ``format`` (the format's name), ``object`` (the object's name or None).

Formats: ``spec`` (our folder, ``core/sequence.py``) and ``ycbv`` (YCB-Video's native layout,
``core/datasets/ycbv.py``). ``docs/data.md`` describes each.
"""

from __future__ import annotations

from pathlib import Path

from ..sequence import Sequence, SequenceError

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
