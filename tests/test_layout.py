"""The tree is one package and one Blender extension; core/ stays free of bpy, the add-on of torch."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import REPO


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)


def test_core_never_imports_bpy():
    code = (
        "import importlib, pkgutil, sys\n"
        "import uapose.core as core\n"
        "for m in pkgutil.walk_packages(core.__path__, 'uapose.core.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = [n for n in sys.modules if n == 'bpy' or n.startswith('bpy.')]\n"
        "print('MODULES', len([n for n in sys.modules if n.startswith('uapose.core')]))\n"
        "assert not bad, bad\n"
    )
    r = _python(code)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout.split("MODULES")[1]) >= 8  # the walk really imported core's modules


def test_addon_registers_without_torch():
    code = (
        "import sys, bpy, uapose\n"
        "uapose.register()\n"
        "assert 'torch' not in sys.modules, 'torch imported at register time'\n"
        "uapose.unregister()\n"
        "print('ok')\n"
    )
    r = _python(code)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr


def _blender_ext() -> Path:
    import importlib.util

    # The bpy wheel bundles Blender's own extension tool; find it without importing bpy.
    root = Path(importlib.util.find_spec("bpy").origin).parent
    found = list(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        pytest.fail(f"blender_ext.py not found under {root}")
    return found[0]


def test_extension_validates():
    r = subprocess.run([sys.executable, str(_blender_ext()), "validate", str(REPO)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_extension_builds_without_dev_files(tmp_path):
    r = subprocess.run([sys.executable, str(_blender_ext()), "build", "--source-dir", str(REPO),
                        "--output-dir", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    zips = list(tmp_path.glob("*.zip"))
    assert len(zips) == 1
    names = zipfile.ZipFile(zips[0]).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert any(n.startswith("core/") for n in names)
    leaked = [n for n in names if n.startswith(("tests/", ".git/", ".venv/", ".ci/", "bench/")) or "__pycache__" in n]
    assert not leaked, leaked[:10]
