"""SO(3)/SE(3) helpers against closed forms and brute force."""

import numpy as np

from uapose.core import se3


def test_so3_exp_closed_form_about_z():
    a = 0.7
    R = se3.so3_exp(np.array([0.0, 0.0, a]))
    expected = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    np.testing.assert_allclose(R, expected, atol=1e-12)


def test_so3_log_inverts_exp_including_near_pi(rng):
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi - 1e-3, 150), np.full(25, np.pi - 1e-5), np.full(25, 1e-9)])
    w = axes * angles[:, None]
    w_back = se3.so3_log(se3.so3_exp(w))
    np.testing.assert_allclose(se3.so3_exp(w_back), se3.so3_exp(w), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(w_back, axis=1), angles, atol=1e-6)


def test_se3_exp_log_roundtrip_and_inverse(rng):
    xi = np.concatenate([rng.normal(size=(50, 3)) * 0.3, rng.normal(size=(50, 3))], axis=1)
    T = se3.se3_exp(xi)
    np.testing.assert_allclose(se3.se3_exp(se3.se3_log(T)), T, atol=1e-9)
    np.testing.assert_allclose(T @ se3.inverse(T), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    # Pure translation: the exponential is the translation itself.
    np.testing.assert_allclose(se3.se3_exp(np.array([1.0, 2, 3, 0, 0, 0]))[:3, 3], [1, 2, 3])


def test_geodesic_angle_matches_constructed_rotation(rng):
    R = se3.random_rotations(20, rng)
    angles = rng.uniform(0, np.pi, 20)
    axes = rng.normal(size=(20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R2 = se3.so3_exp(axes * angles[:, None]) @ R
    np.testing.assert_allclose(se3.geodesic_angle(R, R2), angles, atol=1e-6)


def test_random_rotations_are_rotations(rng):
    R = se3.random_rotations(100, rng)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_orthonormalize_gives_nearest_rotation(rng):
    R = se3.random_rotations(10, rng)
    noisy = R + rng.normal(scale=1e-3, size=R.shape)
    Q = se3.orthonormalize(noisy)
    np.testing.assert_allclose(np.linalg.det(Q), 1.0, atol=1e-12)
    assert np.all(se3.geodesic_angle(Q, R) < 5e-3)


def test_icosphere_has_42_uniform_viewpoints():
    v = se3.icosphere_viewpoints(42)
    assert v.shape == (42, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-9)
    cos = v @ v.T
    np.fill_diagonal(cos, -1)
    nearest = np.degrees(np.arccos(cos.max(axis=1)))
    # Subdivided icosahedron: every vertex has a neighbour at 31.7 to 36.0 degrees.
    assert nearest.min() > 30 and nearest.max() < 37
    assert np.abs(v.mean(axis=0)).max() < 1e-9  # symmetric


def test_look_at_points_optical_axis_at_origin(rng):
    c = rng.normal(size=(30, 3))
    c[0] = [0, 0, 2.0]  # along the default up axis
    R = se3.look_at_rotation(c)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # The object origin seen from the camera lies on the optical axis, in front.
    origin_cam = (R @ (-c)[..., None])[..., 0]
    np.testing.assert_allclose(origin_cam[:, :2], 0.0, atol=1e-12)
    assert np.all(origin_cam[:, 2] > 0)
    # The object's +z points up in the image (negative camera y) where it is not along the axis.
    up_cam = R[1:] @ np.array([0, 0, 1.0])
    assert np.all(up_cam[:, 1] <= 1e-12)


def test_rotation_hypotheses_504_distinct_rotations():
    R = se3.rotation_hypotheses(42, 12)
    assert R.shape == (504, 3, 3)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    d = se3.geodesic_angle(R[:, None], R[None])
    np.fill_diagonal(d, np.inf)
    assert d.min() > np.radians(5)
    # In-plane rotations keep the viewing direction of their viewpoint.
    np.testing.assert_allclose(R[:12, 2], np.broadcast_to(R[0, 2], (12, 3)), atol=1e-12)


def _turn_z(deg: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    a = np.radians(deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = t
    return T


def test_constant_velocity_prediction_repeats_the_last_motion_and_refuses_implausible_steps():
    from uapose.core.pose.estimator import predict_pose

    start = _turn_z(10.0, (0.0, 0.0, 0.5))
    step = _turn_z(5.0, (0.004, -0.002, 0.001))  # camera-frame motion of one frame
    prev = step @ start
    np.testing.assert_allclose(predict_pose(start, prev, np.zeros(3), 0.1), step @ step @ start, atol=1e-12)
    half = predict_pose(start, prev, np.zeros(3), 0.1, velocity=0.5)  # half the step: 2.5 degrees on
    assert abs(np.degrees(np.arctan2(half[1, 0], half[0, 0])) - 17.5) < 1e-9
    assert predict_pose(start, prev, np.zeros(3), 0.1, velocity=0.0) is prev
    fast = _turn_z(25.0) @ start  # over MAX_PREDICTED_DEG in one frame: not extrapolated
    assert predict_pose(start, fast, np.zeros(3), 0.1) is fast
    far = _turn_z(0.0, (0.0, 0.0, 0.2)) @ start  # the centre would move twice the radius
    assert predict_pose(start, far, np.zeros(3), 0.1) is far
