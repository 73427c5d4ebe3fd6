"""Object models as the datasets ship them, moved into metres and the poses' object frame, cached.

Every reader's ``model_path`` is a mesh in metres in the frame its poses use (what ``eval`` scores ADD with).
A dataset's model is often in another unit (BOP: millimetres) or frame (the shared YCB scans against
YCB-Video's models): :func:`cached_model` writes the moved copy once, under the user cache
(``$XDG_CACHE_HOME/uapose/...``), and reuses it while it is newer than its source.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UserError
from ..io_utils import cache_root


def cached_model(src: str | Path, transform: np.ndarray, cache_name: str, out: str | Path | None = None,
                 why: str = "", flag: str = "--mesh-scale") -> Path:
    """``src`` with its vertices moved by ``transform``, as a coloured PLY.

    Args:
        src: the dataset's mesh (PLY, OBJ, ...).
        transform: (4, 4) x_out = A x_src; its linear part may scale (0.001 for a mesh in millimetres).
        cache_name: the file under :func:`cache_root` (e.g. ``bop_models/1a2b/obj_000005.ply``), unless ``out``.
        why: what sets the scale, for the units error (e.g. "BOP models are millimetres").
    Raises:
        FileNotFoundError: ``src`` is absent. UnitsError: the moved mesh's diameter is implausible.
    """
    from ..mesh import load_mesh
    from ..units import check_mesh_diameter

    src = Path(src)
    if not src.is_file():
        raise FileNotFoundError(f"{src}: missing (the object model)")
    A = np.asarray(transform, dtype=np.float64)
    if out is None:
        out = cache_root() / cache_name
        if out.is_file() and out.stat().st_mtime >= src.stat().st_mtime:
            return out  # written before from the same file
    out = Path(out)
    try:
        mesh = load_mesh(src)
    except (ValueError, KeyError, IndexError, AttributeError, TypeError) as e:
        raise UserError(f"{src}: cannot read a triangle mesh ({type(e).__name__}: {e})") from None
    scale = float(np.cbrt(abs(np.linalg.det(A[:3, :3]))))
    check_mesh_diameter(mesh, src, flag, scale=scale, why=why)
    mesh.vertices = (mesh.vertices.astype(np.float64) @ A[:3, :3].T + A[:3, 3]).astype(np.float32)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.ply")
    mesh.save_ply(tmp)
    tmp.replace(out)
    return out


def scaled(scale: float) -> np.ndarray:
    """(4, 4) uniform scaling by ``scale`` (metres per model unit)."""
    A = np.eye(4)
    A[:3, :3] *= scale
    return A


def source_key(path: str | Path) -> str:
    """A short key of a file's absolute path (models of different datasets share names like ``obj_000001``)."""
    import hashlib

    return hashlib.sha1(str(Path(path).resolve()).encode()).hexdigest()[:10]


def object_model(given: Path | None, scale: float, ycb_name: str | None) -> Path | None:
    """A user's mesh (``--model-path``, ``scale`` metres per unit), else the shared YCB scan of ``ycb_name`` moved
    into the YCB-Video frame; None when there is neither (formats whose poses use YCB-Video's models)."""
    from .ycbv import ycbv_model

    if given is not None:
        return cached_model(given, scaled(scale), f"models/{source_key(given)}/{Path(given).stem}.ply")
    if ycb_name is None:
        return None
    try:
        return ycbv_model(ycb_name)
    except FileNotFoundError:
        return None
