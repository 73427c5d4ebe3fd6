"""Where the data lives: the bundled assets and the shared YCB scans.

The shared folder sits beside the repository (``../shared``) on the team's machines and in CI;
``UAPOSE_SHARED`` overrides it.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
YCB_OBJECTS = ("003_cracker_box", "005_tomato_soup_can", "006_mustard_bottle", "035_power_drill")


def shared_dir() -> Path:
    """The shared folder (``$UAPOSE_SHARED`` or ``<repo>/../shared``)."""
    return Path(os.environ.get("UAPOSE_SHARED", REPO_ROOT.parent / "shared"))


def ycb_dir() -> Path:
    """The shared YCB scans (``<shared>/assets/ycb``; one folder per object)."""
    return shared_dir() / "assets" / "ycb"


def ycb_name(name: str) -> str:
    """The shared scan's folder name for ``name``, given with or without its YCB number
    (``tomato_soup_can`` -> ``005_tomato_soup_can``); ``name`` itself when no scan matches."""
    if (ycb_dir() / name).is_dir() or not ycb_dir().is_dir():
        return name
    hits = sorted(p.name for p in ycb_dir().iterdir() if p.is_dir() and p.name.split("_", 1)[-1] == name)
    return hits[0] if len(hits) == 1 else name


def ycb_mesh(name: str) -> Path:
    """Path of a shared YCB scan's OBJ, e.g. ``ycb_mesh("006_mustard_bottle")``; clear error if absent."""
    path = ycb_dir() / name / f"{name}.obj"
    if not path.is_file():
        raise FileNotFoundError(
            f"YCB scan {name!r} not found at {path} (set UAPOSE_SHARED to the folder holding assets/ycb)")
    return path


def demo_mesh() -> Path:
    """The bundled mustard bottle (1024 px texture) used by ``uapose demo``."""
    return REPO_ROOT / "assets" / "006_mustard_bottle" / "006_mustard_bottle.obj"
