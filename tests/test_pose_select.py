"""Scoring and uncertainty-aware selection: hand-made cases and closed-form ray-cast frames."""

from __future__ import annotations

import numpy as np
import pytest
from test_pose_scenes import TILTED, box_mesh, make_frame, perturb, pose_at

from uapose.core.mesh import ObjectMesh
from uapose.core.pose import PoseEstimator, PoseSettings, RenderCompareScorer, select_pose, uncertainty_filter
from uapose.core.se3 import geodesic_angle, make_transform, so3_exp

# ----------------------------------------------------------------------------- selection rules


def test_filter_keeps_exactly_the_poses_within_both_thresholds():
    seen = np.array([0.9, 0.5, 0.49, 0.9, 0.9, np.nan])
    rate = np.array([0.1, 0.5, 0.0, 0.51, 0.5, 0.0])
    # boundaries: seen IoU == T_s and rate == T_u are kept (only "> T_u" / "< T_s" drop); NaN drops
    assert uncertainty_filter(seen, rate, 0.5, 0.5).tolist() == [True, True, False, False, True, False]


def test_selection_picks_the_best_kept_pose_not_the_best_score():
    scores = np.array([5.0, 1.0, 2.0, 0.5])
    seen = np.array([0.2, 0.8, 0.7, 0.9])  # the top score fails T_s
    rate = np.array([0.0, 0.1, 0.6, 0.0])  # index 2 fails T_u
    sel = select_pose(scores, seen, rate, t_u=0.5, t_s=0.5)
    assert sel.index == 1 and not sel.low_confidence
    assert sel.kept.tolist() == [False, True, False, True]


def test_all_filtered_falls_back_to_the_unfiltered_best_and_says_so():
    scores = np.array([0.3, 0.9, 0.1])
    sel = select_pose(scores, seen_iou=np.array([0.1, 0.2, 0.3]), uncertainty_rate=np.array([0.9, 0.9, 0.9]))
    assert sel.index == 1 and sel.low_confidence and not sel.kept.any()


def test_non_finite_scores_never_win_and_never_crash():
    sel = select_pose(np.array([np.nan, -np.inf, 0.2, np.inf * 0]), np.full(4, 0.9), np.zeros(4))
    assert sel.index == 2
    sel = select_pose(np.full(3, np.nan), np.array([0.1, 0.9, 0.9]), np.zeros(3))
    assert sel.index == 1 and not sel.low_confidence  # a kept pose, even with no usable score
    assert select_pose(np.array([0.5]), np.array([np.nan]), np.array([np.nan])).low_confidence


def test_selection_checks_its_inputs():
    with pytest.raises(ValueError, match="scores"):
        select_pose(np.array([]), np.array([]), np.array([]))
    with pytest.raises(ValueError, match="uncertainty_rate"):
        select_pose(np.ones(3), np.ones(3), np.ones(2))


# ----------------------------------------------------------------------------- the scorer


@pytest.fixture(scope="module")
def scene():
    T = pose_at(TILTED, [0.0, 0.01, 0.5], [0, 0, 0])
    return box_mesh(), make_frame("box", T, background=0.9), T


def _candidates(T: np.ndarray) -> np.ndarray:
    """GT, its two geometric twins (the box's 180-degree symmetries: same depth and silhouette,
    different texture), a 3 cm shift, a 12-degree tilt and a 4 cm depth error."""
    twins = [T @ make_transform(so3_exp(np.array(axis) * np.pi), np.zeros(3)) for axis in ([0, 0, 1], [1, 0, 0])]
    shifted = T.copy()
    shifted[:3, 3] += [0.03, 0.0, 0.0]
    deeper = T.copy()
    deeper[:3, 3] *= (T[2, 3] + 0.04) / T[2, 3]
    return np.stack([twins[0], shifted, T, perturb(T, np.zeros(3), [1, 1, 0], 12.0, [0, 0, 0]), twins[1], deeper])


def test_scorer_picks_the_true_pose_among_geometric_twins(scene):
    mesh, frame, T = scene
    cands = _candidates(T)
    d = RenderCompareScorer(PoseSettings()).evaluate(mesh, frame, cands)
    assert int(np.argmax(d.score)) == 2
    # the twins agree in geometry (depth and mask) as well as the truth does: colour decides
    assert abs(d.depth_fit[0] - d.depth_fit[2]) < 0.05 and abs(d.iou[4] - d.iou[2]) < 0.05
    assert d.color[2] > d.color[0] + 0.3 and d.color[2] > d.color[4] + 0.3
    sel = select_pose(d.score, d.seen_iou, d.uncertainty_rate)
    assert sel.index == 2 and not sel.low_confidence


def test_scorer_metrics_match_core_confidence(scene):
    """Seen IoU / uncertainty rate of the scorer (crop renders, its own kernel) against
    core.confidence on full-frame renders of the same poses (an independent implementation)."""
    from uapose.core.confidence import confidence
    from uapose.core.raster import get_rasterizer

    mesh, frame, T = scene
    half = mesh.vertices[:, 2] > 0.02  # the top of the box unseen
    model = ObjectMesh(mesh.vertices, mesh.faces, mesh.colors, half.astype(np.float32))
    cands = np.stack([T, perturb(T, np.zeros(3), [0, 1, 0], 20.0, [0.01, 0, 0]),
                      perturb(T, np.zeros(3), [1, 0, 0], 90.0, [0, 0, 0])])
    d = RenderCompareScorer(PoseSettings(occlusion_aware=False, score_size=160)).evaluate(model, frame, cands)
    r = get_rasterizer().render(model, frame.K, cands, frame.depth.shape[0], frame.depth.shape[1],
                                maps=("uncertainty",))
    rate, iou = confidence(r, frame.mask)
    assert np.allclose(d.uncertainty_rate, rate, atol=0.03)
    assert np.allclose(d.seen_iou, iou, atol=0.03)
    assert 0.1 < rate[0] < 0.9  # the case is not trivial


def test_occlusion_aware_seen_iou_ignores_hidden_model_parts(scene):
    """An occluder in front of half the object: the literal seen IoU halves, the occlusion-aware
    one sees that the hidden half cannot be in the mask and stays high."""
    mesh, frame, T = scene
    occluded = make_frame("box", T, background=0.9)
    cols = np.nonzero(occluded.mask.any(axis=0))[0]
    cut = (cols[0] + cols[-1]) // 2
    occluded.mask[:, cut:] = False
    occluded.depth[:, cut:] = 0.3  # the occluder, nearer than the box
    lit = RenderCompareScorer(PoseSettings(occlusion_aware=False)).evaluate(mesh, occluded, T[None])
    aware = RenderCompareScorer(PoseSettings()).evaluate(mesh, occluded, T[None])
    assert lit.seen_iou[0] < 0.65
    assert aware.seen_iou[0] > 0.9


# ----------------------------------------------------------------------------- the estimator


def test_register_finds_the_pose_from_504_hypotheses(scene):
    mesh, frame, T = scene
    res = PoseEstimator(mesh, PoseSettings()).register(frame)
    assert res.ok and res.n_hypotheses == 504 and not res.low_confidence
    assert np.degrees(geodesic_angle(res.pose, T)) < 2.0
    assert np.linalg.norm(res.pose[:3, 3] - T[:3, 3]) < 0.003
    assert res.seen_iou > 0.9 and res.uncertainty_rate == 0.0
    assert {"hypotheses", "refine", "score", "select", "total"} <= set(res.timings)


def test_unseen_model_side_is_filtered_and_all_unseen_falls_back(scene):
    mesh, frame, T = scene
    # A model whose visible side (towards the camera at T) is unseen: T now fails T_u, yet it is
    # the only pose that fits, so registration returns it flagged low-confidence.
    from uapose.core.raster import get_rasterizer

    r = get_rasterizer().render(mesh, frame.K, T[None], *frame.depth.shape, maps=())
    facing = np.zeros(len(mesh.vertices), np.float32)
    facing[mesh.faces[np.unique(r.face_ids[r.face_ids >= 0])].ravel()] = 1.0
    unseen_front = ObjectMesh(mesh.vertices, mesh.faces, mesh.colors, facing)
    est = PoseEstimator(unseen_front, PoseSettings(n_views=12, n_inplane=4))
    res = est.track(frame, T)
    assert res.uncertainty_rate > 0.9 and res.low_confidence
    assert np.degrees(geodesic_angle(res.pose, T)) < 1.0
    all_unseen = ObjectMesh(mesh.vertices, mesh.faces, mesh.colors, np.ones(len(mesh.vertices), np.float32))
    est.set_model(all_unseen)
    res = est.register(frame)
    assert res.ok and res.low_confidence and res.n_kept == 0 and res.pose is not None
    assert res.seen_iou == 0.0 and res.uncertainty_rate == 1.0



def test_tracking_relocalizes_after_repeated_low_confidence(scene):
    mesh, frame, T = scene
    lost = perturb(T, np.zeros(3), [0, 1, 0], 40.0, [0.12, 0.0, 0.0])  # far outside any basin
    est = PoseEstimator(mesh, PoseSettings(relocalize_after=2))
    first = est.track(frame, lost)
    assert first.low_confidence and not first.relocalized
    second = est.track(frame, first.pose)
    assert second.relocalized and not second.low_confidence
    assert np.degrees(geodesic_angle(second.pose, T)) < 2.0
    never = PoseEstimator(mesh, PoseSettings(relocalize_after=0))
    r = never.track(frame, lost)
    for _ in range(3):
        r = never.track(frame, r.pose)
        assert not r.relocalized


def test_an_unseen_view_does_not_relocalize(scene):
    """The faces in view are unseen (the model knows only the box's far side): the tracked pose is
    right but low-confidence (uncertainty rate > T_u). A registration finds the 180-degree flip
    that shows the seen side, which passes the filters and, on a box whose sides look alike
    (here colourless; the cracker box's front and back to the scorer), outscores the tracked
    pose. Tracking must keep its pose."""
    mesh, frame, T = scene
    cam = -T[:3, :3].T @ T[:3, 3]  # camera centre in the object frame
    near_side = (mesh.vertices @ cam) > 0
    half = ObjectMesh(mesh.vertices, mesh.faces, np.full_like(mesh.colors, 128), near_side.astype(np.float32))
    flip = PoseEstimator(half, PoseSettings()).register(frame)
    assert not flip.low_confidence and np.degrees(geodesic_angle(flip.pose, T)) > 170  # the trap is there
    est = PoseEstimator(half, PoseSettings(relocalize_after=1))
    r = est.track(frame, T)
    for _ in range(3):
        assert r.low_confidence and r.uncertainty_rate > 0.5 and not r.relocalized
        assert np.degrees(geodesic_angle(r.pose, T)) < 1.0
        r = est.track(frame, r.pose)


@pytest.mark.parametrize("keep", [0, 16])  # the paper's protocol (all 504 refined 5 times), harder pruning than the default 64
def test_pruned_registration_still_finds_the_pose(scene, keep):
    mesh, frame, T = scene
    res = PoseEstimator(mesh, PoseSettings(prune_keep=keep, prune_after=2)).register(frame)
    assert res.ok and res.n_hypotheses == 504
    assert np.degrees(geodesic_angle(res.pose, T)) < 2.0 and np.linalg.norm(res.pose[:3, 3] - T[:3, 3]) < 0.003
