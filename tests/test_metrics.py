"""ADD, ADD-S, AUC, Chamfer and first-frame alignment against hand-worked values and brute force."""

import numpy as np
import pytest

from uapose.core import metrics, se3


def _pose(R=np.eye(3), t=(0, 0, 0)):
    return se3.make_transform(R, np.asarray(t, float))


def test_add_of_pure_translation_is_its_length(rng):
    pts = rng.normal(size=(500, 3)) * 0.05
    assert metrics.add(_pose(t=(0.003, 0.004, 0)), _pose(), pts) == pytest.approx(0.005)


def test_add_by_hand_for_rotation():
    # Two points at +-1 cm on x, rotated 180 degrees about z: each moves 2 cm.
    pts = np.array([[0.01, 0, 0], [-0.01, 0, 0]])
    Rz = se3.so3_exp(np.array([0, 0, np.pi]))
    assert metrics.add(_pose(Rz), _pose(), pts) == pytest.approx(0.02)
    # ...but the point set maps onto itself, so ADD-S is zero.
    assert metrics.adds(_pose(Rz), _pose(), pts) == pytest.approx(0.0, abs=1e-12)


def test_adds_matches_brute_force(rng):
    pts = rng.normal(size=(300, 3)) * 0.05
    T_est = _pose(se3.random_rotations(1, rng)[0], rng.normal(size=3) * 0.01)
    T_gt = _pose(se3.random_rotations(1, rng)[0], rng.normal(size=3) * 0.01)
    a = pts @ T_est[:3, :3].T + T_est[:3, 3]
    b = pts @ T_gt[:3, :3].T + T_gt[:3, 3]
    brute = np.linalg.norm(b[:, None] - a[None], axis=2).min(axis=1).mean()
    assert metrics.adds(T_est, T_gt, pts) == pytest.approx(brute, rel=1e-12)
    assert metrics.adds(T_est, T_gt, pts) <= metrics.add(T_est, T_gt, pts)


def test_auc_by_hand():
    assert metrics.auc([0.0, 0.0]) == pytest.approx(100.0)
    assert metrics.auc([np.inf, np.nan]) == pytest.approx(0.0)
    assert metrics.auc([0.2]) == pytest.approx(0.0)
    # A step from 0 to 1 at 5 cm on the 1 mm grid: trapezoid area 0.0005 + 0.05 over 0.1.
    assert metrics.auc([0.05]) == pytest.approx(50.5)
    # Half the frames perfect, half failed.
    assert metrics.auc([0.0, np.inf]) == pytest.approx(50.0)


def test_auc_matches_integral_of_uniform_errors(rng):
    # Errors uniform on [0, 0.1]: accuracy(t) = t / 0.1, area -> 50.
    e = np.linspace(0, 0.1, 100001)
    assert metrics.auc(e) == pytest.approx(50.0, abs=0.01)


def test_chamfer_by_hand_and_brute_force(rng):
    grid = np.stack(np.meshgrid(*[np.arange(4) * 0.1] * 3), -1).reshape(-1, 3)
    assert metrics.chamfer_distance_cm(grid + [0.01, 0, 0], grid) == pytest.approx(1.0)
    a, b = rng.normal(size=(200, 3)), rng.normal(size=(150, 3))
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    brute = 0.5 * (d.min(1).mean() + d.min(0).mean()) * 100
    assert metrics.chamfer_distance_cm(a, b) == pytest.approx(brute, rel=1e-12)


def test_first_frame_alignment_recovers_ground_truth(rng):
    gt = [_pose(R, t) for R, t in zip(se3.random_rotations(5, rng), rng.normal(size=(5, 3)))]
    A = _pose(se3.random_rotations(1, rng)[0], rng.normal(size=3))  # unknown object-frame change
    est = [T @ np.linalg.inv(A) for T in gt]  # a perfect tracker in another object frame
    aligned = metrics.align_to_first_frame(est, gt[0])
    for T, G in zip(aligned, gt):
        np.testing.assert_allclose(T, G, atol=1e-9)


def test_sample_surface_lies_on_mesh_and_covers_it():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 1, 2], [0, 1, 3]])  # two unit right triangles, equal area
    p = metrics.sample_surface(v, f, 4000, seed=0)
    on_z0 = np.abs(p[:, 2]) < 1e-12
    on_y0 = np.abs(p[:, 1]) < 1e-12
    assert np.all(on_z0 | on_y0)
    assert 0.45 < on_z0.mean() < 0.55
