"""Small file helpers shared by the RUN folder, the CLI and the benchmarks.

- :func:`json_safe`: a copy that standard JSON can hold (non-finite floats -> None, numpy scalars and
  arrays -> Python numbers and lists, paths -> strings).
- :func:`atomic_write_text` / :func:`atomic_write_json`: write to a temporary file beside the target
  and rename it over the target, so a reader (or an interruption) never sees half a file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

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
