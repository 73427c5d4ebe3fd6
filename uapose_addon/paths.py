"""Where the add-on writes: Blender's per-extension user folder, with a fallback.

Installed as an extension (package ``bl_ext.<repo>.uapose``), data goes under
``bpy.utils.extension_path_user(<package>)`` (kept across upgrades, always writable). Run from
the repository (the PyPI ``bpy`` module, ``blender -b --python``), that function refuses a
package outside ``bl_ext``; then ``$UAPOSE_USER_DIR`` or ``~/.cache/uapose`` is used.
"""

from __future__ import annotations

import os
from pathlib import Path

ROOT_PACKAGE = __package__.rpartition(".")[0] if __package__ and "." in __package__ else (__package__ or "uapose")
"""The extension's package (``bl_ext.user_default.uapose`` when installed, ``uapose`` from the repo)."""


def is_extension() -> bool:
    return ROOT_PACKAGE.startswith("bl_ext.")


def user_dir(*parts: str, create: bool = True) -> Path:
    """A writable folder for the add-on's data (runs, generated sequences, exported meshes)."""
    sub = os.path.join(*parts) if parts else ""
    if is_extension():
        import bpy

        path = Path(bpy.utils.extension_path_user(ROOT_PACKAGE, path=sub, create=create))
    else:
        base = Path(os.environ.get("UAPOSE_USER_DIR") or Path.home() / ".cache" / "uapose")
        path = base / sub if sub else base
        if create:
            path.mkdir(parents=True, exist_ok=True)
    return path
