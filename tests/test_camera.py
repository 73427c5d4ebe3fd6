"""Pinhole conventions: pixel centres on integers, planar depth, crops as intrinsics."""

import numpy as np
import pytest

from uapose.core import camera

K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])


def test_principal_point_pixel_centre():
    # A point on the optical axis lands exactly on the principal point (integer pixel centres).
    np.testing.assert_allclose(camera.project(np.array([0.0, 0.0, 1.0]), K), [319.5, 239.5])


def test_backproject_then_project_is_identity(rng):
    depth = rng.uniform(0.3, 1.5, size=(48, 64)).astype(np.float32)
    depth[5, 7] = 0  # no reading: skipped
    pts = camera.backproject(depth, K)
    assert len(pts) == 48 * 64 - 1
    uv = camera.project(pts, K)
    v, u = np.nonzero(depth > 0)
    np.testing.assert_allclose(uv, np.stack([u, v], 1), atol=1e-9)
    np.testing.assert_allclose(pts[:, 2], depth[v, u], rtol=1e-6)  # planar depth is z


def test_backproject_rejects_bad_mask():
    with pytest.raises(ValueError, match="mask"):
        camera.backproject(np.ones((4, 4)), K, mask=np.ones((3, 4), bool))


def test_full_window_is_identity():
    np.testing.assert_allclose(camera.crop_intrinsics(K, camera.full_window(640, 480)), K)


def test_crop_intrinsics_matches_resampled_pixels(rng):
    win = camera.Window(x0=100.0, y0=50.0, w=200.0, h=200.0, out_w=100, out_h=100)
    Kc = camera.crop_intrinsics(K, win)
    p = np.column_stack([rng.uniform(-0.1, 0.1, 20), rng.uniform(-0.1, 0.1, 20), rng.uniform(0.5, 1, 20)])
    uv, uvc = camera.project(p, K), camera.project(p, Kc)
    # Pixel u covers edge coordinates [u - 0.5, u + 0.5] -> scale by 0.5 after shifting the window.
    np.testing.assert_allclose(uvc, (uv + 0.5 - [100, 50]) * 0.5 - 0.5, atol=1e-9)


def test_crop_image_equals_slicing_at_unit_scale(rng):
    img = rng.integers(0, 255, size=(480, 640, 3), dtype=np.uint8)
    win = camera.Window(x0=200.0, y0=100.0, w=160.0, h=120.0, out_w=160, out_h=120)
    np.testing.assert_array_equal(camera.crop_image(img, K, win), img[100:220, 200:360])


def test_object_window_centres_projected_object():
    T = np.eye(4)
    T[:3, 3] = [0.05, -0.02, 0.8]
    win = camera.object_window(K, T, radius=0.1, out_size=160)
    Kc = win.intrinsics(K)
    centre = camera.project(T[:3, 3], Kc)
    np.testing.assert_allclose(centre, [79.5, 79.5], atol=1e-9)  # centre of a 160 px crop
    assert win.w == pytest.approx(2 * 0.1 * 1.4 * 600 / 0.8)
