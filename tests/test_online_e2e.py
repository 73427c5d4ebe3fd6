"""The online loop end to end with the real pieces: the rasteriser, the pose engine and the SDF builder.

A tiny sequence (96 x 96, 2 references, 6 frames) is rendered from the bundled mustard bottle by
our own rasteriser (no Blender needed), the object turning about its axis. Checked against the
ground truth the sequence was made from: the poses stay accurate, the rebuilt model stays in the
references' object frame (Chamfer distance to the true mesh), completion grows the seen surface,
and every frame's outputs are on disk.
"""

import csv
import json
import math

import numpy as np
import pytest

from uapose.core.assets import demo_mesh
from uapose.core.evaluation import evaluate_run
from uapose.core.mesh import load_mesh
from uapose.core.online import OnlineRunner, OnlineSettings
from uapose.core.se3 import make_transform, so3_exp
from uapose.core.sequence import Frame, write_K, write_frame

SIZE = 96
K = np.array([[150.0, 0, (SIZE - 1) / 2], [0, 150.0, (SIZE - 1) / 2], [0, 0, 1]])
R_BASE = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # object z (up) -> image up, object -y faces the camera


def _pose(mesh, deg):
    R = R_BASE @ so3_exp(np.array([0, 0, math.radians(deg)]))
    return make_transform(R, np.array([0, 0, 0.5]) - R @ mesh.center)


def _render_sequence(root, mesh, ref_degs, frame_degs, frame_shifts=None):
    """References and frames of ``mesh`` turned by the given degrees; ``frame_shifts``: (3,) metres added to each
    frame's translation (camera frame)."""
    from uapose.core.raster import get_rasterizer

    ras = get_rasterizer()
    root.mkdir(parents=True)
    write_K(root / "cam_K.txt", K)
    (root / "refs").mkdir()
    write_K(root / "refs" / "cam_K.txt", K)
    (root / "model").mkdir()
    mesh.save_ply(root / "model" / "gt.ply")
    for folder, degs, pose_dir in ((root / "refs", ref_degs, "poses"), (root, frame_degs, "annotated_poses")):
        poses = np.stack([_pose(mesh, d) for d in degs])
        if pose_dir == "annotated_poses" and frame_shifts is not None:
            poses[:, :3, 3] += np.asarray(frame_shifts, dtype=np.float64)
        r = ras.render(mesh, K, poses, SIZE, SIZE, maps=("rgb",))
        bg = np.full((SIZE, SIZE, 3), 40, np.uint8)
        for i in range(len(degs)):
            rgb = np.where(r.mask[i][..., None], r.rgb[i], bg)
            write_frame(folder, f"{i:06d}", Frame(rgb, r.depth[i], K, r.mask[i], poses[i]), pose_dir=pose_dir)


@pytest.fixture(scope="module")
def tiny_seq(tmp_path_factory):
    mesh = load_mesh(demo_mesh())
    root = tmp_path_factory.mktemp("e2e") / "seq"
    _render_sequence(root, mesh, ref_degs=(-15, 15), frame_degs=[0, 15, 30, 45, 60, 75])
    return root


def _fast_settings():
    from uapose.core.model.build import ModelSettings
    from uapose.core.pose import PoseSettings

    model = ModelSettings(steps=100, batch_rays=1024, mc_resolution=56)
    pose = PoseSettings(n_views=12, n_inplane=6, iters_register=3, refine_size=48, track_size=64, score_size=48,
                        max_points=400)
    return model, pose


def test_end_to_end_full_method(tiny_seq, tmp_path):
    model, pose = _fast_settings()
    run = tmp_path / "run"
    # T_complete = 0.9 (paper: 0.7) and T_geo = 10 deg so that a 6-frame sequence completes at least once.
    runner = OnlineRunner(tiny_seq, run, OnlineSettings(t_complete=0.9, k_views=3), pose, model)
    for k in range(3):
        rec = runner.step()
        assert rec.index == k and (run / "poses" / f"{k:06d}.txt").is_file()
        with open(run / "frames.csv", newline="") as f:
            assert len(list(csv.DictReader(f))) == k + 1
    summary = runner.run(progress=False)
    assert summary["status"] == "done" and summary["n_frames"] == 6
    assert summary["n_rebuild"] >= 1

    ev = evaluate_run(tiny_seq, run)
    errs_cm = [f["add_m"] * 100 for f in ev["per_frame"]]
    # tracking stays on the object (20 cm tall; 96 px images, ~3 mm per pixel; a flipped pose is > 10 cm off)
    assert max(errs_cm) < 2.5, errs_cm

    initial = load_mesh(run / "model" / "initial.ply")
    final = load_mesh(run / "model" / "final.ply")
    # completion: frames up to 75 deg away from the references reveal surface they never saw
    # (measured: 0.52 -> 0.57 with the default w_unseen = 0.1, 0.52 -> 0.59 with w_unseen = 1)
    assert final.seen_fraction > initial.seen_fraction + 0.03, (initial.seen_fraction, final.seen_fraction)
    # the object frame did not move: the final model lies on the true mesh, in the references' frame
    assert ev["cd_cm"] is not None and ev["cd_cm"] < 1.0, ev["cd_cm"]
    s = json.loads((run / "summary.json").read_text())
    assert s["rebuilds"][0]["path"].startswith("model/rebuild_001_frame")
