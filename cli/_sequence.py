"""The sequence arguments every command that reads a sequence shares: ``--seq``, ``--object``, ``--format``
and, for runs, ``--refs-from`` / ``--refs-object`` (``core/datasets``, ``docs/data.md``)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_sequence_arguments(p: argparse.ArgumentParser, refs: bool = False, required: bool = True) -> None:
    from ..core.datasets import FORMATS

    p.add_argument("--seq", required=required, type=Path,
                   help="sequence folder: our SPEC layout, or a dataset's own (YCB-Video scene; see --format)")
    p.add_argument("--object", default=None,
                   help="the object to follow where the sequence shows several (YCB-Video: e.g. 006_mustard_bottle or its class id)")
    p.add_argument("--format", default="auto", choices=FORMATS, help="sequence layout (default: detected from the folder)")
    if refs:
        p.add_argument("--refs-from", default=None, metavar="SEQ[:FRAMES]",
                       help="take the posed references from frames of another sequence (any readable format), e.g. "
                            "ycbv_real/0001:000001,000020 (default frames: the first and the last)")
        p.add_argument("--refs-object", default=None,
                       help="the object in the --refs-from sequence (default: --object)")


def open_from_args(args: argparse.Namespace):
    """The sequence named by the arguments, with ``--refs-from`` references attached when given."""
    from ..core.datasets import open_sequence, refs_from

    seq = open_sequence(args.seq, object=args.object, format=args.format)
    spec = getattr(args, "refs_from", None)
    if spec:
        seq.refs = refs_from(spec, object=args.refs_object or args.object)
    return seq
