"""``uapose run --model``: the RUN folder, frame by frame, on a closed-form ray-cast sequence."""

from __future__ import annotations

import json

import numpy as np
from test_pose_scenes import TILTED, box_mesh, make_frame, perturb, pose_at

from uapose.cli import main
from uapose.core.run_folder import FRAME_COLUMNS, read_frames_csv, read_run_poses
from uapose.core.se3 import geodesic_angle
from uapose.core.sequence import write_K, write_frame


def _make_sequence(root, n: int = 5):
    T = pose_at(TILTED, [0.0, 0.0, 0.5], [0, 0, 0])
    poses = []
    for i in range(n):
        poses.append(T)
        frame = make_frame("box", T, background=0.9)
        if i == 3:
            frame.mask[:] = False  # a frame whose segmentation failed
        write_frame(root, f"{i:06d}", frame)
        T = perturb(T, np.zeros(3), [0.2, 1.0, 0.1], 4.0, [0.004, -0.002, 0.003])
    write_K(root / "cam_K.txt", frame.K)
    return poses


def test_run_with_a_model_writes_the_run_folder(tmp_path):
    seq, run = tmp_path / "seq", tmp_path / "run"
    gt = _make_sequence(seq)
    box_mesh().save_ply(tmp_path / "box.ply")
    assert main(["run", "--seq", str(seq), "--out", str(run), "--model", str(tmp_path / "box.ply"), "--quiet"]) == 0
    names = [f"{i:06d}" for i in range(len(gt))]
    poses = read_run_poses(run, names)
    assert all(p is not None for p in poses)
    for i, (p, t) in enumerate(zip(poses, gt)):
        if i == 3:  # empty mask: the previous pose is kept
            assert np.allclose(p, poses[2])
            continue
        assert np.degrees(geodesic_angle(p, t)) < 2.0 and np.linalg.norm(p[:3, 3] - t[:3, 3]) < 0.005, i
    rows = read_frames_csv(run)
    assert [r["frame"] for r in rows] == list(range(len(gt)))
    assert set(FRAME_COLUMNS) <= set(rows[0])  # the same frames.csv as every other start (one loop)
    assert rows[0]["seen_iou"] > 0.9 and rows[0]["in_pool"] == 0 and rows[0]["rebuilt"] == 0
    assert [r["status"] for r in rows] == ["ok", "ok", "ok", "failed:empty_mask", "ok"]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["start"] == "model" and summary["n_rebuild"] == 0 and summary["n_frames"] == len(gt)
    assert summary["status"] == "done" and summary["pool"] == [] and summary["settings"]["online"]["track_only"]
    assert summary["seq"] == str(seq)  # what `uapose scene` looks the sequence up by
    assert summary["statuses"] == {"ok": len(gt) - 1, "failed:empty_mask": 1}
    assert (run / "model" / "final.ply").is_file()


def test_run_reports_a_bad_sequence_folder(tmp_path, capsys):
    assert main(["run", "--seq", str(tmp_path / "missing"), "--out", str(tmp_path / "run"),
                 "--model", str(tmp_path / "none.ply")]) == 2
    assert "missing" in capsys.readouterr().err
