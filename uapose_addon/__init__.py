"""The Blender add-on: panel, operators and settings (imports bpy; torch only inside operators)."""

import bpy  # noqa: F401

classes: tuple = ()


def register() -> None:
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
