"""The Blender add-on: panel, operators and settings (imports bpy; torch only inside operators).

Modules: ``properties`` (``scene.uapose``), ``operators`` (``uapose.*``), ``panels`` (3D View
sidebar tab "UA-Pose"), ``scene`` (the results scene from a RUN folder), ``job`` (a run driven
from a modal timer), ``paths`` (the extension's user folder).
"""

import bpy  # noqa: F401

from . import operators, panels, properties

_modules = (properties, operators, panels)


def register() -> None:
    for m in _modules:
        m.register()


def unregister() -> None:
    for m in reversed(_modules):
        m.unregister()
