"""Bad frames give typed results; hypotheses follow the paper's recipe (closed-form checks)."""

from __future__ import annotations

import numpy as np
import pytest
from test_pose_scenes import TILTED, box_mesh, make_frame, pose_at

from uapose.core.pose import PoseEstimator, PoseSettings
from uapose.core.pose.hypotheses import first_frame_hypotheses, initial_center, robust_median_depth
from uapose.core.pose.observation import check_frame, prepare_observation
from uapose.core.se3 import geodesic_angle, rotation_hypotheses
from uapose.core.sequence import Frame


@pytest.fixture(scope="module")
def est_and_frame():
    T = pose_at(TILTED, [0.0, 0.0, 0.5], [0, 0, 0])
    return PoseEstimator(box_mesh(), PoseSettings(n_views=12, n_inplane=2, iters_register=1)), make_frame("box", T), T


def _copy(f: Frame, **kw) -> Frame:
    d = dict(rgb=f.rgb.copy(), depth=f.depth.copy(), K=f.K.copy(), mask=None if f.mask is None else f.mask.copy(),
             pose=f.pose, name=f.name)
    d.update(kw)
    return Frame(**d)


@pytest.mark.parametrize("case, status", [
    ("empty_mask", "empty_mask"), ("no_mask", "no_mask"), ("zero_depth", "no_depth"), ("nan_depth", "no_depth"),
    ("depth_outside_mask_only", "no_depth"),
])
def test_bad_frames_give_a_status_not_an_exception(est_and_frame, case, status):
    est, frame, T = est_and_frame
    if case == "empty_mask":
        bad = _copy(frame, mask=np.zeros_like(frame.mask))
    elif case == "no_mask":
        bad = _copy(frame, mask=None)
    elif case == "zero_depth":
        bad = _copy(frame, depth=np.zeros_like(frame.depth))
    elif case == "nan_depth":
        bad = _copy(frame, depth=np.where(frame.mask, np.nan, 0.9).astype(np.float32))
    else:
        bad = _copy(frame, depth=np.where(frame.mask, 0.0, 0.9).astype(np.float32))
    assert check_frame(bad) == status
    reg = est.register(bad)
    assert reg.status == status and not reg.ok and reg.pose is None and reg.low_confidence
    assert np.isnan(reg.seen_iou) and np.isnan(reg.score)
    trk = est.track(bad, T)
    assert trk.status == status and np.array_equal(trk.pose, T) and trk.low_confidence
    assert not (trk.seen_iou < 0.7)  # unknown, so a completion trigger "seen IoU < T" stays off


def test_malformed_frames_raise_naming_the_field(est_and_frame):
    est, frame, T = est_and_frame
    with pytest.raises(ValueError, match="frame.rgb"):
        est.register(_copy(frame, rgb=frame.rgb[:-1]))
    with pytest.raises(ValueError, match="frame.mask"):
        est.register(_copy(frame, mask=frame.mask[:, :-2]))
    with pytest.raises(ValueError, match="frame.K"):
        est.register(_copy(frame, K=np.eye(3) * -1))
    with pytest.raises(ValueError, match="prev_pose"):
        est.track(frame, np.eye(3))
    with pytest.raises(TypeError, match="ObjectMesh"):
        est.set_model("mesh.ply")


def test_a_few_valid_pixels_are_enough(est_and_frame):
    est, frame, T = est_and_frame
    sparse = _copy(frame)
    keep = np.zeros_like(frame.mask)
    v, u = np.nonzero(frame.mask)
    keep[v[::40], u[::40]] = True  # about 2.5 % of the mask pixels keep their depth
    sparse.depth = np.where(keep | ~frame.mask, frame.depth, 0.0).astype(np.float32)
    assert check_frame(sparse) == "ok"
    res = est.track(sparse, T)
    assert res.ok and np.all(np.isfinite(res.pose))


# ----------------------------------------------------------------------------- hypotheses


def test_robust_median_depth_drops_background_leaking_into_the_mask():
    depth = np.full((10, 10), 0.5, np.float32)
    depth[:, 7:] = 2.0  # 30 % of the mask sees the wall behind
    depth[0, 0] = 0.0
    mask = np.ones((10, 10), bool)
    assert robust_median_depth(depth, mask) == pytest.approx(0.5)
    assert robust_median_depth(np.zeros((4, 4)), np.ones((4, 4), bool)) is None


def test_initial_center_is_on_the_mask_centroid_ray():
    K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])
    depth = np.full((120, 160), 0.8, np.float32)
    mask = np.zeros((120, 160), bool)
    mask[20:41, 100:131] = True  # centroid (u, v) = (115, 30)
    c = initial_center(depth, mask, K, radius=0.05)
    assert np.allclose(c, [(115 - 80) * 0.8 / 500, (30 - 60) * 0.8 / 500, 0.8])
    c2 = initial_center(depth, mask, K, radius=0.05, depth_offset=1.0)
    assert c2[2] == pytest.approx(0.85) and c2[0] / c2[2] == pytest.approx(c[0] / c[2])


def test_hypotheses_are_the_504_rotations_about_the_centre(est_and_frame):
    _, frame, T = est_and_frame
    center_obj = np.array([0.01, -0.02, 0.03])
    H = first_frame_hypotheses(frame.depth, frame.mask, frame.K, center_obj, radius=0.1)
    assert H.shape == (504, 4, 4)
    R = rotation_hypotheses(42, 12)
    assert np.allclose(H[:, :3, :3], R)
    c = initial_center(frame.depth, frame.mask, frame.K, radius=0.1)
    assert np.allclose(H[:, :3, :3] @ center_obj + H[:, :3, 3], c)  # every hypothesis centred on it
    # The rotations cover SO(3): any rotation is within 30 degrees of one of them (measured
    # bound for 42 x 12 look-at hypotheses; a random rotation is 120 degrees from a fixed one on average).
    rng = np.random.default_rng(5)
    from uapose.core.se3 import random_rotations

    Q = random_rotations(200, rng)
    nearest = np.degrees(geodesic_angle(Q[:, None], R[None])).min(axis=1)
    assert nearest.max() < 30.0


def test_prepare_observation_maps(est_and_frame):
    _, frame, _ = est_and_frame
    obs = prepare_observation(frame)
    y0, y1, x0, x1 = obs.roi
    assert obs.sdf.shape == (y1 - y0, x1 - x0)
    inside = obs.mask[y0:y1, x0:x1]
    assert np.all(obs.sdf[inside] < 0) and np.all(obs.sdf[~inside] > 0)
    # against an exact Euclidean distance transform (scipy), up to OpenCV's 5x5 approximation
    from scipy.ndimage import distance_transform_edt

    exact = np.where(inside, 0.5 - distance_transform_edt(inside), distance_transform_edt(~inside) - 0.5)
    assert np.all(np.abs(obs.sdf - exact) <= 0.03 * np.abs(exact) + 0.1)
    assert prepare_observation(obs) is obs
