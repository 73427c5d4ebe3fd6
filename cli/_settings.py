"""Dataclass settings drive the command line: one field, one flag, its docstring the help.

Fields carry their help as ``field(..., metadata={"help": "..."})``. Booleans that default to
False become ``--flag``, those that default to True ``--flag/--no-flag``; names use dashes on the command line.

A nested settings class (``core.online.settings.RunSettings``: its ``field_classes()`` names the dataclass
of each field) adds each part's flags with the prefix in the field's metadata (``"prefix": "sdf-"``) and
renames the flags listed in ``"renames"`` ({field: flag name without dashes}).
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def _parts(cls: type) -> dict | None:
    classes = getattr(cls, "field_classes", None)
    return classes() if callable(classes) else None


def _dest(prefix: str, name: str, renames: dict) -> str:
    return renames[name].replace("-", "_") if name in renames else prefix.replace("-", "_") + name


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type, prefix: str = "",
                            renames: dict[str, str] | None = None) -> None:
    """Add one ``--name`` option per field of the dataclass ``cls`` (recursing into a nested settings class)."""
    parts = _parts(cls)
    if parts is not None:
        for f in dataclasses.fields(cls):
            add_dataclass_arguments(parser, parts[f.name], f.metadata.get("prefix", ""), f.metadata.get("renames", {}))
        return
    renames = renames or {}
    hints = typing.get_type_hints(cls)
    group = parser.add_argument_group(cls.__name__)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        flag = "--" + (renames[f.name] if f.name in renames else prefix + f.name.replace("_", "-"))
        help_ = f.metadata.get("help", "")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        kind = hints[f.name]
        origin = typing.get_origin(kind)
        args = typing.get_args(kind)
        optional = origin in (typing.Union, types.UnionType) and type(None) in args
        if optional:
            kind = next(a for a in args if a is not type(None))
            origin = typing.get_origin(kind)
        dest = _dest(prefix, f.name, renames)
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


def dataclass_from_args(cls: type[T], args: argparse.Namespace, prefix: str = "",
                        renames: dict[str, str] | None = None) -> T:
    """Build ``cls`` from the options that :func:`add_dataclass_arguments` added (nested classes too).

    A settings class's own validation (``__post_init__``) raising ``ValueError`` becomes a
    :class:`~uapose.core.errors.UserError` naming the flag's settings (the CLI prints it in one line).
    """
    from ..core.errors import UserError

    parts = _parts(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if parts is not None:
            values[f.name] = dataclass_from_args(parts[f.name], args, f.metadata.get("prefix", ""),
                                                 f.metadata.get("renames", {}))
        else:
            values[f.name] = getattr(args, _dest(prefix, f.name, renames or {}))
    try:
        return cls(**values)  # type: ignore[call-arg]
    except ValueError as e:
        raise UserError(str(e)) from None
