"""``uapose synth``: render a synthetic RGB-D test sequence with Blender (see docs/synth.md)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..render.synth import SynthSettings
    from ._settings import add_dataclass_arguments

    add_dataclass_arguments(parser, SynthSettings)


def run(args: argparse.Namespace) -> int:
    from ..render.synth import SynthSettings, synthesize
    from ._settings import dataclass_from_args

    synthesize(dataclass_from_args(SynthSettings, args))
    return 0
