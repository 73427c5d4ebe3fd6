"""Dataclass settings drive the command line: one field, one flag, its docstring the help.

Fields carry their help as ``field(..., metadata={"help": "..."})``. Booleans that default to
False become ``--flag``, those that default to True ``--flag/--no-flag``; names use dashes on the command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type, prefix: str = "") -> None:
    """Add one ``--name`` option per field of the dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    group = parser.add_argument_group(cls.__name__)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        flag = "--" + prefix + f.name.replace("_", "-")
        help_ = f.metadata.get("help", "")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        kind = hints[f.name]
        origin = typing.get_origin(kind)
        args = typing.get_args(kind)
        optional = origin in (typing.Union, types.UnionType) and type(None) in args
        if optional:
            kind = next(a for a in args if a is not type(None))
            origin = typing.get_origin(kind)
        dest = prefix.replace("-", "_") + f.name
        if kind is bool and not default:
            group.add_argument(flag, dest=dest, action="store_true", help=help_)
        elif kind is bool:
            group.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=default,
                               help=help_)
        elif origin is typing.Literal:
            group.add_argument(flag, dest=dest, choices=list(typing.get_args(kind)), default=default,
                               help=f"{help_} (default: {default})")
        elif origin in (list, tuple):
            group.add_argument(flag, dest=dest, nargs="+", type=typing.get_args(kind)[0], default=default,
                               help=f"{help_} (default: {default})")
        else:
            group.add_argument(flag, dest=dest, type=kind, default=default,
                               help=f"{help_} (default: {default})")


def dataclass_from_args(cls: type[T], args: argparse.Namespace, prefix: str = "") -> T:
    """Build ``cls`` from the options that :func:`add_dataclass_arguments` added."""
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.init:
            values[f.name] = getattr(args, prefix.replace("-", "_") + f.name)
    return cls(**values)  # type: ignore[call-arg]
