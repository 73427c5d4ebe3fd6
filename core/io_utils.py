"""Small file helpers shared by the RUN folder, the CLI and the benchmarks.

- :func:`json_safe`: a copy that standard JSON can hold (non-finite floats -> None, numpy scalars and
  arrays -> Python numbers and lists, paths -> strings).
- :func:`atomic_write_text` / :func:`atomic_write_json`: write to a temporary file beside the target
  and rename it over the target, so a reader (or an interruption) never sees half a file.
- :func:`cache_root` and :func:`cached_array`: the user cache (``$XDG_CACHE_HOME/uapose``) and small arrays
  kept there once computed; :func:`replace_atomically` writes such cache entries.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from typing import Callable

import numpy as np


def json_safe(x):
    """JSON-safe copy of ``x``: NaN / inf -> None, numpy scalars / arrays -> Python values, Path -> str."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, Path):
        return str(x)
    return x


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through ``path.tmp`` + rename (readers see the old or the new file, never a part)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
    os.replace(tmp, path)
    return path


def atomic_write_json(path: str | Path, obj, indent: int | None = 1) -> Path:
    """:func:`atomic_write_text` of ``json.dumps(json_safe(obj))``."""
    return atomic_write_text(path, json.dumps(json_safe(obj), indent=indent))


def cache_root() -> Path:
    """``$XDG_CACHE_HOME/uapose`` (default ``~/.cache/uapose``)."""
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "uapose"


def cached_array(name: str, make: Callable[[], np.ndarray]) -> np.ndarray:
    """``make()``, kept as ``cache_root()/arrays/NAME.npy`` after the first call in any process.

    For small pure functions of their name whose library import costs more than the result (an icosphere
    from trimesh: 0.7 s of a command's start-up; docs/speed.md). An unwritable or damaged cache is
    recomputed, never an error.
    """
    path = cache_root() / "arrays" / f"{name}.npy"
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError):
        pass
    value = np.asarray(make())
    try:
        replace_atomically(path, lambda tmp: np.save(tmp, value, allow_pickle=False))
    except OSError:
        pass
    return value


def replace_atomically(path: str | Path, write: Callable[[Path], object]) -> Path:
    """``write(tmp)`` to a file beside ``path`` named for this process, then rename it over ``path``: readers,
    and other processes filling the same cache entry, see the old file or the new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp{path.suffix}")
    write(tmp)
    os.replace(tmp, path)
    return path
