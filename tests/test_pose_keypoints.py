"""Keypoint evidence (core/pose/keypoints.py): a closed-form ray-cast can with a printed label.

The can is its own geometric twin under any turn about its axis: depth and silhouette cannot tell how
far it has turned, only the label can. The reference view and the test frame are ray-cast in closed
form at known poses, so the poses the keypoints recover are checked against the truth.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_pose_scenes import CYL_H, CYL_R, H, K, W, cylinder_mesh, pose_at, raycast_cylinder

from uapose.core.mesh import ObjectMesh
from uapose.core.pose import PoseEstimator, PoseSettings
from uapose.core.pose.keypoints import KeypointMatches, KeypointViews
from uapose.core.se3 import geodesic_angle, so3_exp
from uapose.core.sequence import Frame

CENTRE = np.array([0.0, 0.0, CYL_H / 2])
UPRIGHT = so3_exp(np.array([-np.pi / 2 + 0.35, 0.0, 0.0]))  # axis roughly up in the image, tilted to show the top


def label(p: np.ndarray) -> np.ndarray:
    """(M, 3) uint8: a label of random coloured discs (2-7 mm) on grey around the can; the caps are plain grey."""
    rng = np.random.default_rng(7)
    n = 160
    centres = np.stack([rng.uniform(0, 2 * np.pi * CYL_R, n), rng.uniform(0, CYL_H, n)], 1)
    radii, colours = rng.uniform(0.002, 0.007, n), rng.integers(10, 246, (n, 3))
    arc = (np.arctan2(p[:, 1], p[:, 0]) + np.pi) * CYL_R
    out = np.full((len(p), 3), 128, np.uint8)
    circumference = 2 * np.pi * CYL_R
    for c, r, col in zip(centres, radii, colours):
        da = np.abs(arc - c[0])
        da = np.minimum(da, circumference - da)  # the label wraps round
        out[np.hypot(da, p[:, 2] - c[1]) < r] = col
    out[np.hypot(p[:, 0], p[:, 1]) < CYL_R * 0.999] = 128
    return out


def can_frame(turn_deg: float, shift=(0.0, 0.0)) -> Frame:
    """The can turned by ``turn_deg`` about its own axis, 0.25 m in front of the camera."""
    R = UPRIGHT @ so3_exp(np.array([0.0, 0.0, np.radians(turn_deg)]))
    T = pose_at(R, [shift[0], shift[1], 0.25], CENTRE)
    depth, p = raycast_cylinder(T)
    mask = depth > 0
    rgb = np.full((H, W, 3), 60, np.uint8)
    rgb[mask] = label(p[mask])
    return Frame(rgb, depth.astype(np.float32), K.copy(), mask, T, "f")


def labelled_can() -> ObjectMesh:
    mesh = cylinder_mesh(n_theta=192, n_z=16)
    return ObjectMesh(mesh.vertices, mesh.faces, label(mesh.vertices))


def angle(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees(geodesic_angle(A[None, :3, :3], B[None, :3, :3]))[0])


def test_kabsch_fit_recovers_a_known_rigid_motion_with_outliers(rng):
    X = rng.uniform(-0.05, 0.05, (60, 3))
    T = pose_at(so3_exp(np.array([0.3, -0.5, 1.1])), [0.02, -0.01, 0.5], [0, 0, 0])
    Y = X @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.001, X.shape)
    Y[:20] = rng.uniform(-0.1, 0.1, (20, 3)) + [0, 0, 0.5]  # a third of the matches are wrong
    fit = KeypointMatches(X, Y, 0.005).fit()
    assert fit is not None and 38 <= fit.n_inliers <= 42
    # 1 mm noise on a 10 cm cloud of 40 inliers: a few tenths of a degree
    assert angle(fit.pose, T) < 1.0 and np.linalg.norm(fit.pose[:3, 3] - T[:3, 3]) < 0.002


def test_too_few_matches_give_no_fit(rng):
    X = rng.uniform(-0.05, 0.05, (5, 3))
    assert KeypointMatches(X, X, 0.005).fit(min_inliers=8) is None


def test_matches_to_a_posed_view_recover_a_turn_about_the_can_axis():
    ref, test = can_frame(0.0), can_frame(25.0, shift=(0.01, -0.005))
    views = KeypointViews([ref])
    m = views.match(test)
    fit = m.fit()
    assert fit is not None and fit.n_inliers >= 15
    assert angle(fit.pose, test.pose) < 2.0
    assert np.linalg.norm(fit.pose[:3, 3] - test.pose[:3, 3]) < 0.004
    # the true pose explains the matches, the reference's pose (the can not turned) does not
    assert m.support(test.pose)[0] >= 3 * max(1, m.support(ref.pose)[0])


def test_a_view_without_pose_is_refused():
    f = can_frame(0.0)
    with pytest.raises(ValueError, match="views\\[0\\]"):
        KeypointViews([Frame(f.rgb, f.depth, f.K, f.mask, None, "r")])


def test_tracking_from_a_pose_turned_about_the_axis_is_brought_back_by_the_keypoints():
    """Depth and silhouette fit a can turned 30 degrees about its axis perfectly; the local refiner
    stays there. With the reference view's keypoints the tracker returns to the true turn."""
    mesh = labelled_can()
    ref, test = can_frame(0.0), can_frame(20.0)
    wrong = test.pose @ np.block([[so3_exp(np.array([0, 0, np.radians(-30.0)])), np.zeros((3, 1))],
                                  [np.zeros((1, 3)), np.ones((1, 1))]])
    settings = PoseSettings(flip_test=False, relocalize_after=0, track_velocity=0.0, kp_every=1)
    plain = PoseEstimator(mesh, dataclasses.replace(settings, keypoints=False))
    stays = plain.track(test, wrong)
    assert angle(stays.pose, test.pose) > 10.0  # what the keypoints are for
    est = PoseEstimator(mesh, settings)
    est.set_keypoint_views([ref])
    res = est.track(test, wrong)
    assert res.anchored
    assert angle(res.pose, test.pose) < 3.0
    # and a pose that is already right is left alone
    again = est.track(test, test.pose)
    assert not again.anchored and angle(again.pose, test.pose) < 1.0


def test_ransac_triples_are_distinct_and_uniform_over_ordered_triples():
    from uapose.core.pose.keypoints import distinct_triples

    T = distinct_triples(5, 120_000, np.random.default_rng(3))
    assert T.shape == (120_000, 3) and T.min() >= 0 and T.max() <= 4
    assert np.all((T[:, 0] != T[:, 1]) & (T[:, 1] != T[:, 2]) & (T[:, 0] != T[:, 2]))
    counts = np.bincount(T[:, 0] * 25 + T[:, 1] * 5 + T[:, 2], minlength=125)
    seen = counts[counts > 0]
    assert len(seen) == 5 * 4 * 3  # every ordered triple of distinct indices occurs ...
    expected = 120_000 / 60
    assert np.abs(seen - expected).max() < 5 * np.sqrt(expected)  # ... equally often (binomial, 5 sigma)
    with pytest.raises(ValueError, match="n >= 3"):
        distinct_triples(2, 4, np.random.default_rng(0))
