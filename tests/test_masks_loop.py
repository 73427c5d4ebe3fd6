"""Masks after frame 0 in the online loop (``--masks given|track|auto``), on a sequence rendered by our rasteriser.

Checked against the ground truth the sequence was made from: the tracked masks follow the true masks, the
loop says which source each frame used, and seen IoU with a tracked mask still tells a wrong pose from the
true one (the filters keep their meaning, which a mask taken from the model's own projection would not).
"""

import csv

import numpy as np
import pytest
from test_online_e2e import _fast_settings, _render_sequence

from uapose.core.assets import demo_mesh
from uapose.core.mesh import load_mesh
from uapose.core.online import OnlineRunner, OnlineSettings
from uapose.core.sequence import read_mask


@pytest.fixture(scope="module")
def first_mask_only(tmp_path_factory):
    mesh = load_mesh(demo_mesh())
    root = tmp_path_factory.mktemp("masks") / "seq"
    _render_sequence(root, mesh, ref_degs=(-15, 15), frame_degs=[0, 8, 16, 24, 32, 40])
    truth = {p.stem: read_mask(p) for p in sorted((root / "masks").glob("*.png"))}
    for p in sorted((root / "masks").glob("*.png"))[1:]:
        p.unlink()
    return root, truth, mesh


def _rows(run):
    with open(run / "frames.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_auto_tracks_the_missing_masks_and_says_so(first_mask_only, tmp_path):
    root, truth, _ = first_mask_only
    model, pose = _fast_settings()
    run = tmp_path / "run"
    runner = OnlineRunner(root, run, OnlineSettings(no_completion=True), pose, model)
    summary = runner.run(progress=False)
    rows = _rows(run)
    assert [r["mask_source"] for r in rows] == ["given"] + ["tracker"] * 5
    assert summary["masks"]["frames"] == {"given": 1, "tracker": 5} and summary["masks"]["mode"] == "auto"
    assert all(r["status"] in ("ok", "ambiguous", "low_confidence") for r in rows)


def test_given_fails_frames_without_a_mask(first_mask_only, tmp_path):
    root, _, _ = first_mask_only
    model, pose = _fast_settings()
    runner = OnlineRunner(root, tmp_path / "run", OnlineSettings(masks="given", no_completion=True), pose, model)
    runner.run(progress=False)
    rows = _rows(tmp_path / "run")
    assert rows[0]["status"] != "failed:no_mask"
    assert [r["status"] for r in rows[1:]] == ["failed:no_mask"] * 5


def test_tracked_masks_follow_the_truth_and_keep_seen_iou_meaningful(first_mask_only):
    from uapose.core.confidence import seen_iou
    from uapose.core.masks import ImageMaskTracker, render_prior
    from uapose.core.raster import get_rasterizer
    from uapose.core.sequence import Sequence

    root, truth, mesh = first_mask_only
    seq = Sequence(root)
    ras = get_rasterizer()
    tracker = ImageMaskTracker()
    f0 = seq[0]
    tracker.start(f0, f0.mask)
    for i in range(1, len(seq)):
        f = seq[i]
        prev = seq.gt_poses()[i - 1]
        mask, _ = tracker.mask(f, *render_prior(mesh, f.K, prev, *f.depth.shape, ras))
        t = truth[seq.names[i]]
        assert (mask & t).sum() / (mask | t).sum() > 0.8
        true_pose = seq.gt_poses()[i]
        wrong = true_pose.copy()
        wrong[:3, 3] += [0.03, 0.0, 0.0]  # 3 cm off: about half the bottle's width
        r = ras.render(mesh, f.K, np.stack([true_pose, wrong]), *f.depth.shape, maps=("uncertainty",))
        iou = seen_iou(r, np.stack([mask, mask]))
        assert iou[0] > 0.75 and iou[1] < 0.6 and iou[0] - iou[1] > 0.2


def test_the_mask_prior_is_rendered_where_the_object_is_predicted_to_be(first_mask_only, tmp_path, monkeypatch):
    """Frames turn 8 degrees each at a constant rate: the prior's pose (the tracker's constant-velocity
    start) is nearer the frame's true pose than the previous frame's true pose is."""
    import uapose.core.masks as masks
    from uapose.core.se3 import geodesic_angle
    from uapose.core.sequence import Sequence

    root, _, _ = first_mask_only
    used = []
    real = masks.render_prior

    def spy(mesh, K, pose, *args, **kwargs):
        used.append(np.array(pose, dtype=np.float64))
        return real(mesh, K, pose, *args, **kwargs)

    monkeypatch.setattr(masks, "render_prior", spy)
    model, pose = _fast_settings()
    # (no second look: it renders a second prior on frames without a motion prediction, test below)
    OnlineRunner(root, tmp_path / "run", OnlineSettings(masks="track", no_completion=True, second_look_iou=0.0), pose,
                 model).run(progress=False)
    gt = Sequence(root).gt_poses()
    assert len(used) == len(gt) - 1  # one prior per tracked frame
    deg = lambda a, b: float(np.degrees(geodesic_angle(a[None, :3, :3], b[None, :3, :3]))[0])
    # From frame 3 on the last two poses give a velocity (frame 1's start is frame 0's pose, alone).
    for i in range(3, len(gt)):
        assert deg(used[i - 1], gt[i]) < 0.5 * deg(gt[i - 1], gt[i]), i


def test_the_runs_tracker_settings_reach_the_tracker(first_mask_only, tmp_path):
    """``uapose run --tracker-collapse-ratio R`` is the tracker's: with R just above 1 every area change in one
    frame counts as a collapse (the default 3 lets the same frames pass, test above), and the summary records it."""
    import argparse
    import json

    from uapose.cli import run as run_cli
    from uapose.core.errors import UserError

    root, _, _ = first_mask_only
    parser = argparse.ArgumentParser()
    run_cli.add_arguments(parser)
    args = parser.parse_args(["--seq", str(root), "--out", str(tmp_path / "run"), "--no-completion",
                              "--tracker-collapse-ratio", "1.0001"])
    settings = run_cli.settings_from_args(args)
    assert settings.tracker.collapse_ratio == 1.0001
    model, pose = _fast_settings()
    settings.model, settings.pose = model, pose
    OnlineRunner(root, tmp_path / "run", settings).run(progress=False)
    rows = _rows(tmp_path / "run")
    assert [r["mask_source"] for r in rows[1:]] == ["tracker+collapsed"] * 5
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["settings"]["tracker"]["collapse_ratio"] == 1.0001
    bad = parser.parse_args(["--seq", str(root), "--out", str(tmp_path / "bad"), "--tracker-collapse-ratio", "0.5"])
    with pytest.raises(UserError, match="collapse_ratio"):
        run_cli.settings_from_args(bad)


def test_revise_equals_a_first_call_with_the_other_prior(first_mask_only):
    """``ImageMaskTracker.revise`` = the frame's mask as if ``mask`` had been given the second prior: the same mask
    as a fresh tracker's, and the same state after it (the next frame's mask agrees too)."""
    from uapose.core.masks import ImageMaskTracker, render_prior
    from uapose.core.raster import get_rasterizer
    from uapose.core.sequence import Sequence

    root, _, mesh = first_mask_only
    seq, ras = Sequence(root), get_rasterizer()
    gt = seq.gt_poses()
    f0, f1, f2 = seq[0], seq[1], seq[2]
    off = gt[0].copy()
    off[:3, 3] += [0.02, 0.0, 0.0]
    a, b = ImageMaskTracker(), ImageMaskTracker()
    with pytest.raises(RuntimeError, match="revise"):
        a.revise(f1)
    a.start(f0, f0.mask)
    b.start(f0, f0.mask)
    a.mask(f1, *render_prior(mesh, f1.K, off, *f1.depth.shape, ras))
    at = render_prior(mesh, f1.K, gt[1], *f1.depth.shape, ras)
    revised, _ = a.revise(f1, *at)
    fresh, _ = b.mask(f1, *at)
    assert np.array_equal(revised, fresh)
    nxt = render_prior(mesh, f2.K, gt[2], *f2.depth.shape, ras)
    assert np.array_equal(a.mask(f2, *nxt)[0], b.mask(f2, *nxt)[0])


def _shifted_sequence(root, n=4, step=0.05):
    from test_online_e2e import _render_sequence

    mesh = load_mesh(demo_mesh())
    _render_sequence(root, mesh, ref_degs=(-15, 15), frame_degs=[0] * n,
                     frame_shifts=[[step * k, 0.0, 0.0] for k in range(n)])
    for p in sorted((root / "masks").glob("*.png"))[1:]:
        p.unlink()


def test_second_look_where_no_motion_is_known(tmp_path):
    """Frame 1 has no motion prediction: its prior sits at frame 0's pose while the object moved 5 cm (about 15 px
    here). The second look refines the pose on the first mask, makes the mask again there and starts the pose
    step from that pose: frame 1's pose is nearer the truth than without it. Later frames have a prediction
    (constant velocity) and get no second look."""
    import json

    from uapose.core.sequence import Sequence

    root = tmp_path / "seq"
    _shifted_sequence(root)
    gt = Sequence(root).gt_poses()
    errors = {}
    for iou in (0.0, 0.9):
        model, pose = _fast_settings()
        run = tmp_path / f"run{iou}"
        OnlineRunner(root, run, OnlineSettings(masks="track", no_completion=True, second_look_iou=iou), pose,
                     model).run(progress=False)
        rows = _rows(run)
        looks = [r["mask_source"].endswith("+second_look") for r in rows]
        assert looks == ([False, True, False, False] if iou else [False] * 4)
        assert json.loads((run / "summary.json").read_text())["masks"]["second_look"] == ([1] if iou else [])
        p1 = np.loadtxt(run / "poses" / f"{rows[1]['name']}.txt")
        errors[iou] = float(np.linalg.norm(p1[:3, 3] - gt[1][:3, 3]))
    assert errors[0.9] < 0.7 * errors[0.0], errors


def test_no_second_look_behind_an_untrusted_pose(tmp_path):
    """After a low-confidence frame the estimator knows no motion either, but its pose is in doubt: a prior at a
    pose refined from it would pull the mask towards that pose, so the loop takes no second look there."""
    import dataclasses

    from uapose.core.pose import PoseEstimator

    class UntrustedFrame2(PoseEstimator):
        def track(self, frame, prev_pose, start=None):
            result = super().track(frame, prev_pose, start)
            if frame.name == "000002":
                self._history = []  # as after any untrusted frame: no motion to predict from
                result = dataclasses.replace(result, low_confidence=True)
            return result

    root = tmp_path / "seq"
    _shifted_sequence(root, n=5)
    model, pose = _fast_settings()
    OnlineRunner(root, tmp_path / "run", OnlineSettings(masks="track", no_completion=True), pose, model,
                 estimator_factory=lambda mesh, ps: UntrustedFrame2(mesh, ps)).run(progress=False)
    rows = _rows(tmp_path / "run")
    assert [r["status"] for r in rows][2] == "low_confidence"
    assert [r["mask_source"].endswith("+second_look") for r in rows] == [False, True, False, False, False]
