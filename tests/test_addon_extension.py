"""The add-on as a real Blender extension: the built zip installed into a temporary Blender user
folder with Blender's own extension operator, enabled, and used through ``bl_ext.*`` (relative
imports, ``extension_path_user``, no torch at registration)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("bpy")

import test_addon_data as D  # noqa: E402

INSTALL = r'''
import json, sys
import bpy
zip_path, seq, run = sys.argv[1:4]
r = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
assert r == {"FINISHED"}, r
import bl_ext.user_default.uapose as ext
from bl_ext.user_default.uapose.uapose_addon import paths, scene as scene_mod
info = {"registered": hasattr(bpy.types.Scene, "uapose"), "torch_after_register": "torch" in sys.modules,
        "package": paths.ROOT_PACKAGE, "is_extension": paths.is_extension(), "user_dir": str(paths.user_dir("runs")),
        "scene_module": scene_mod.__file__}
pg = bpy.context.scene.uapose
pg.sequence_dir, pg.run_dir = seq, run
info["load_run"] = sorted(bpy.ops.uapose.load_run())
info["models"] = len([o for o in bpy.context.scene.objects if o.get("uapose_role") == "model"])
info["repo_package_used"] = sorted(m for m in sys.modules if m == "uapose" or m.startswith("uapose."))
print("INFO" + json.dumps(info))
'''


def test_zip_installs_and_runs_as_an_extension(tmp_path):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender_user"))
    env.pop("UAPOSE_USER_DIR", None)
    from uapose.uapose_addon.build_extension import build

    (zip_path,) = build(tmp_path / "dist", ["linux-x64"], tmp_path / "stage", None, with_wheels=False)
    seq = D.write_sequence(tmp_path / "seq")
    run = D.write_run(tmp_path / "run", [f"{i:06d}" for i in range(D.N_FRAMES)])
    r = subprocess.run([sys.executable, "-c", INSTALL, str(zip_path), str(seq), str(run)], capture_output=True,
                       text=True, timeout=300, env=env, cwd=tmp_path)
    assert r.returncode == 0 and "INFO" in r.stdout, r.stdout[-3000:] + r.stderr[-3000:]
    info = json.loads(r.stdout.split("INFO", 1)[1])
    assert info["registered"] and not info["torch_after_register"]
    assert info["package"] == "bl_ext.user_default.uapose" and info["is_extension"]
    user = tmp_path / "blender_user"
    assert info["user_dir"] == str(user / "extensions" / ".user" / "user_default" / "uapose" / "runs")
    assert info["scene_module"].startswith(str(user / "extensions" / "user_default" / "uapose"))
    assert info["load_run"] == ["FINISHED"] and info["models"] == 2
    assert info["repo_package_used"] == [], info["repo_package_used"]
