"""Blender camera <-> OpenCV: intrinsics round trip and the axis conversion, checked against
Blender's own projection (``bpy_extras.object_utils.world_to_camera_view``)."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from uapose.core.se3 import make_transform, so3_exp  # noqa: E402
from uapose.render.camera import (  # noqa: E402
    BLENDER_FROM_OPENCV, camera_intrinsics, camera_to_world, object_to_camera, place_object,
    set_camera_intrinsics, set_camera_to_world)


@pytest.fixture()
def scene_and_camera():
    scene = bpy.data.scenes.new("test_camera")
    cam = bpy.data.objects.new("test_camera", bpy.data.cameras.new("test_camera"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    yield scene, cam
    data = cam.data
    bpy.data.objects.remove(cam)
    bpy.data.cameras.remove(data)
    bpy.data.scenes.remove(scene)


@pytest.mark.parametrize("K, W, H", [
    (np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]), 640, 480),
    (np.array([[512.0, 0, 300.25], [0, 512.0, 250.75], [0, 0, 1]]), 640, 480),
    (np.array([[256.0, 0, 70.5], [0, 320.0, 64.5], [0, 0, 1]]), 160, 120),
    (np.array([[400.0, 0, 100.0], [0, 320.0, 70.0], [0, 0, 1]]), 200, 150),
])
def test_intrinsics_round_trip_exact(scene_and_camera, K, W, H):
    scene, cam = scene_and_camera
    set_camera_intrinsics(scene, cam, K, W, H)
    K2, W2, H2 = camera_intrinsics(scene, cam)
    assert (W2, H2) == (W, H)
    np.testing.assert_array_equal(K2, K)


def test_intrinsics_round_trip_arbitrary(scene_and_camera):
    # A real calibration (YCB-Video's) comes back bit for bit.
    scene, cam = scene_and_camera
    K = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]])
    set_camera_intrinsics(scene, cam, K, 640, 480)
    K2, W2, H2 = camera_intrinsics(scene, cam)
    np.testing.assert_array_equal(K2, K)
    assert (W2, H2) == (640, 480)


def test_intrinsics_follow_blender_edits(scene_and_camera):
    # Blender's own parameters win once someone edits them (the float64 copy is then stale).
    scene, cam = scene_and_camera
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    set_camera_intrinsics(scene, cam, K, 640, 480)
    cam.data.lens = cam.data.lens * 2  # fx doubles
    cam.data.shift_x = 0.0625  # cx = 319.5 - 0.0625 * 640 = 279.5
    K2, _, _ = camera_intrinsics(scene, cam)
    np.testing.assert_allclose(K2, [[1200.0, 0, 279.5], [0, 1200.0, 239.5], [0, 0, 1]], atol=1e-4)
    scene.render.resolution_x = 320  # fx = lens * 320 / 36
    K3, W3, _ = camera_intrinsics(scene, cam)
    assert W3 == 320 and abs(K3[0, 0] - 600.0) < 1e-3


def test_bad_intrinsics_rejected(scene_and_camera):
    scene, cam = scene_and_camera
    with pytest.raises(ValueError, match="K"):
        set_camera_intrinsics(scene, cam, np.eye(2), 10, 10)
    with pytest.raises(ValueError, match="skew"):
        set_camera_intrinsics(scene, cam, np.array([[100.0, 1.0, 5], [0, 100, 5], [0, 0, 1]]), 10, 10)


@pytest.mark.parametrize("K", [
    np.array([[500.0, 0, 300.3], [0, 500.0, 250.7], [0, 0, 1]]),
    np.array([[480.0, 0, 330.0], [0, 520.0, 230.0], [0, 0, 1]]),
])
def test_projection_matches_blender(scene_and_camera, K):
    # A point at OpenCV camera coordinates p must land where Blender's own camera model puts it.
    from bpy_extras.object_utils import world_to_camera_view
    import mathutils

    scene, cam = scene_and_camera
    W, H = 640, 480
    set_camera_intrinsics(scene, cam, K, W, H)
    T_cam = make_transform(so3_exp(np.array([0.3, -0.5, 1.1])), np.array([0.2, -0.4, 1.5]))
    set_camera_to_world(cam, T_cam)
    np.testing.assert_allclose(camera_to_world(cam), T_cam, atol=1e-6)
    bpy.context.view_layer.update()
    rng = np.random.default_rng(0)
    p_cam = np.stack([rng.uniform(-0.2, 0.2, 20), rng.uniform(-0.15, 0.15, 20), rng.uniform(0.5, 2.0, 20)], 1)
    p_world = p_cam @ T_cam[:3, :3].T + T_cam[:3, 3]
    for pc, pw in zip(p_cam, p_world):
        ndc = world_to_camera_view(scene, cam, mathutils.Vector(pw))
        # Blender: (0, 0) is the bottom-left corner of the frame, (1, 1) the top right; z = depth.
        u_bl = ndc.x * W - 0.5
        v_bl = (1.0 - ndc.y) * H - 0.5
        u = K[0, 0] * pc[0] / pc[2] + K[0, 2]
        v = K[1, 1] * pc[1] / pc[2] + K[1, 2]
        assert abs(u_bl - u) < 1e-3 and abs(v_bl - v) < 1e-3
        assert abs(ndc.z - pc[2]) < 1e-5


def test_place_object_round_trip(scene_and_camera):
    scene, cam = scene_and_camera
    ob = bpy.data.objects.new("test_empty", None)
    scene.collection.objects.link(ob)
    try:
        set_camera_to_world(cam, make_transform(so3_exp(np.array([1.0, 0.2, -0.3])), np.array([1.0, 2.0, 3.0])))
        T = make_transform(so3_exp(np.array([-0.4, 0.9, 0.1])), np.array([0.05, -0.02, 0.6]))
        place_object(ob, T, cam)
        np.testing.assert_allclose(object_to_camera(ob, cam), T, atol=1e-6)
        # The object's origin sits 0.6 m in front of the camera: along Blender's camera -Z.
        M = np.array(cam.matrix_world)
        origin_in_blender_cam = np.linalg.inv(M) @ np.array([*ob.matrix_world.translation, 1.0])
        np.testing.assert_allclose(origin_in_blender_cam[:3], BLENDER_FROM_OPENCV[:3, :3] @ T[:3, 3], atol=1e-6)
    finally:
        bpy.data.objects.remove(ob)
