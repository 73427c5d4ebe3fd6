"""Hand-made inputs for the add-on tests: a tiny sequence folder and a RUN folder.

Written with the project's own writers (core.sequence, core.mesh, core.run_folder) from values
chosen here, so the tests can compare what the scene shows against these values directly.
(No tests in this module; the other test_addon* modules import it.)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from uapose.core.mesh import ObjectMesh
from uapose.core.run_folder import FramesCsvWriter
from uapose.core.se3 import make_transform, so3_exp
from uapose.core.sequence import Frame, write_frame, write_K, write_pose

W, H = 64, 48
K = np.array([[70.0, 0.0, 30.25], [0.0, 70.0, 25.75], [0.0, 0.0, 1.0]])  # off-centre principal point
N_FRAMES = 5


def gt_pose(i: int) -> np.ndarray:
    """(4, 4) object-to-camera pose of frame i: 12 degrees per frame about the object's z."""
    R = so3_exp(np.array([0.0, 0.0, np.deg2rad(12.0 * i)])) @ so3_exp(np.array([np.deg2rad(-70.0), 0.0, 0.0]))
    return make_transform(R, np.array([0.01, -0.005, 0.45]))


def est_pose(i: int) -> np.ndarray:
    """The 'estimated' pose: ground truth with a small, frame-dependent error."""
    dR = so3_exp(np.array([0.01, -0.02, 0.015]) * (i + 1))
    T = gt_pose(i).copy()
    T[:3, :3] = T[:3, :3] @ dR
    T[:3, 3] += np.array([0.002, -0.001, 0.003]) * (i + 1)
    return T


def sphere(subdivisions: int = 2, radius: float = 0.04):
    import trimesh

    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)


def model_mesh(version: int) -> ObjectMesh:
    """A sphere whose seen part grows with the version: seen where z > threshold."""
    s = sphere()
    v = np.asarray(s.vertices)
    colors = np.clip(np.round((v / 0.04 * 0.5 + 0.5) * 255), 0, 255).astype(np.uint8)  # colour = position
    threshold = 0.0 if version == 0 else -0.03
    unc = (v[:, 2] <= threshold).astype(np.float32)
    return ObjectMesh(v, np.asarray(s.faces), colors, unc)


def write_sequence(root: Path, n: int = N_FRAMES, with_poses: bool = True, with_model: bool = True) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    write_K(root / "cam_K.txt", K)
    yy, xx = np.mgrid[:H, :W]
    for i in range(n):
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[..., 0] = 40 * i  # frame i's red channel encodes i: the background test reads it
        rgb[..., 1] = xx * 4
        rgb[..., 2] = yy * 5
        mask = (xx - 32) ** 2 + (yy - 24) ** 2 < 100
        depth = np.where(mask, 0.45, 0.0).astype(np.float32)
        write_frame(root, f"{i:06d}", Frame(rgb, depth, K, mask, gt_pose(i) if with_poses else None))
    if with_model:
        (root / "model").mkdir(exist_ok=True)
        sphere(1, 0.04).export(root / "model" / "gt.ply")
    (root / "meta.json").write_text(json.dumps({"generator": "tests/test_addon_data.py"}))
    return root


@dataclass
class Row:
    seen_iou: float
    uncertainty_rate: float
    score: float
    in_pool: int
    rebuilt: int


ROWS = [Row(0.91, 0.05, 0.8, 1, 0), Row(0.84, 0.12, 0.75, 0, 0), Row(0.62, 0.31, 0.7, 1, 1),
        Row(0.88, 0.09, 0.77, 0, 0), Row(0.9, 0.07, 0.79, 1, 0)]
REBUILD_FRAME = 2


def write_run(root: Path, names: list[str], n: int | None = None) -> Path:
    """A finished RUN folder: poses of frames < n, frames.csv, initial model, one rebuild at frame 2."""
    n = len(names) if n is None else n
    (root / "poses").mkdir(parents=True, exist_ok=True)
    with FramesCsvWriter(root / "frames.csv") as csv:
        for i in range(n):
            write_pose(root / "poses" / f"{names[i]}.txt", est_pose(i))
            r = ROWS[i]
            csv.write(frame=i, seen_iou=r.seen_iou, uncertainty_rate=r.uncertainty_rate, score=r.score,
                      in_pool=r.in_pool, rebuilt=r.rebuilt, ms=12.5)
    model_mesh(0).save_ply(root / "model" / "initial.ply")
    rebuilds = []
    if n > REBUILD_FRAME:
        name = f"rebuild_001_frame{REBUILD_FRAME:06d}.ply"
        model_mesh(1).save_ply(root / "model" / name)
        rebuilds.append({"version": 1, "trigger_frame": REBUILD_FRAME, "applied_frame": REBUILD_FRAME,
                         "path": f"model/{name}"})
    model_mesh(1 if rebuilds else 0).save_ply(root / "model" / "final.ply")
    (root / "summary.json").write_text(json.dumps({"n_rebuild": len(rebuilds), "rebuilds": rebuilds,
                                                   "status": "done", "n_frames": n}))
    return root


@pytest.fixture(scope="module")
def addon(tmp_path_factory):
    """The add-on registered in this process (once, whoever registered it first), an empty file,
    and the add-on's user folder in a temporary place; unregistered afterwards."""
    import os

    import bpy

    import uapose

    old = os.environ.get("UAPOSE_USER_DIR")
    os.environ["UAPOSE_USER_DIR"] = str(tmp_path_factory.mktemp("user"))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if not hasattr(bpy.types.Scene, "uapose"):
        uapose.register()
    yield
    if hasattr(bpy.types.Scene, "uapose"):
        uapose.unregister()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if old is None:
        os.environ.pop("UAPOSE_USER_DIR", None)
    else:
        os.environ["UAPOSE_USER_DIR"] = old
