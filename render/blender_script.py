"""Run any ``uapose`` command inside a Blender install::

    blender -b --python render/blender_script.py -- synth --out /tmp/seq --frames 120 --motion robot

Everything after ``--`` is the ``uapose`` command line (``synth``, ``scene``, ...). The script
works without the package being pip-installed into Blender's Python:

- it imports the repository this file lives in as the package ``uapose`` (whatever the folder is
  called), and
- when the repository has a ``.venv`` made for Python 3.11 (the one ``./dev`` creates), it adds
  that environment's ``site-packages`` *after* Blender's own paths, so trimesh and OpenCV come
  from there while Blender's ``bpy`` and bundled numpy stay first. Without such a venv, install
  the extra packages into Blender's Python
  (``<blender>/5.0/python/bin/python3.11 -m pip install trimesh opencv-python-headless scipy``).

With the PyPI ``bpy`` module the same commands run as ``python -m uapose synth ...``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _add_venv() -> None:
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    site = ROOT / ".venv" / "lib" / version / "site-packages"
    if site.is_dir() and str(site) not in sys.path:
        sys.path.append(str(site))


def _import_package():
    """Import the repository as ``uapose`` (a no-op when it is already importable)."""
    if "uapose" in sys.modules:
        return sys.modules["uapose"]
    try:
        import uapose  # noqa: F401  (pip-installed)

        return sys.modules["uapose"]
    except ImportError:
        pass
    spec = importlib.util.spec_from_file_location("uapose", ROOT / "__init__.py",
                                                  submodule_search_locations=[str(ROOT)])
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import the uapose package from {ROOT}")
    module = importlib.util.module_from_spec(spec)
    sys.modules["uapose"] = module
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    _add_venv()
    _import_package()
    from uapose.cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    code = main()
    if code:
        sys.exit(code)
