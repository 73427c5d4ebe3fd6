"""Blender depth and masks against an independent ray cast (tests/test_render_raycast.py) of the
same meshes at the same poses; icosphere views and overlays through the same reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_render_raycast import raycast_depth  # noqa: E402

from uapose.core.se3 import look_at_rotation, make_transform  # noqa: E402
from uapose.render.assets import load_textured_mesh  # noqa: E402
from uapose.render.passes import render_passes  # noqa: E402
from uapose.render.props import gripper  # noqa: E402
from uapose.render.scene import RenderScene, decode_instances, instance_color  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MUSTARD = REPO / "assets" / "006_mustard_bottle" / "006_mustard_bottle.obj"
W, H = 160, 120


def _boundary(mask: np.ndarray) -> np.ndarray:
    """Pixels within one pixel of a change of ``mask``."""
    import cv2

    m = mask.astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    return cv2.dilate(m, k).astype(bool) & ~cv2.erode(m, k).astype(bool)


def _pose(viewpoint, distance, center, roll=0.0):
    R = look_at_rotation(np.asarray(viewpoint, float)[None])[0]
    c, s = np.cos(roll), np.sin(roll)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ R
    return make_transform(R, np.array([0.01, -0.005, distance]) - R @ center)


@pytest.fixture(scope="module")
def mustard():
    return load_textured_mesh(MUSTARD)


@pytest.mark.parametrize("K", [
    np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]]),
    np.array([[160.0, 0, 72.3], [0, 185.0, 63.8], [0, 0, 1]]),  # fx != fy, off-centre
])
def test_depth_and_mask_match_ray_cast(mustard, K):
    T = _pose([0.4, -1.0, 0.6], 0.45, mustard.center, roll=0.3)
    with RenderScene(K, W, H) as rs:
        rs.add(mustard, "object", instance_id=1)
        rs.set_pose("object", T)
        p = render_passes(rs)
    ref_depth, ref_face = raycast_depth(mustard.vertices, mustard.faces, T, K, W, H)
    ref_mask = ref_face >= 0
    mask = p.mask(1)
    assert ref_mask.sum() > 1000
    # Masks: identical away from the silhouette; at most a handful of silhouette pixels differ.
    diff = mask ^ ref_mask
    assert not np.any(diff & ~_boundary(ref_mask))
    assert diff.sum() <= 0.01 * ref_mask.sum()
    both = mask & ref_mask
    dz = np.abs(p.depth[both] - ref_depth[both])
    assert np.mean(dz < 1e-3) >= 0.99, f"99th percentile |dz| = {np.percentile(dz, 99) * 1000:.3f} mm"
    assert np.all(p.depth[~mask] == 0)
    assert p.rgb.shape == (H, W, 3) and p.rgb.dtype == np.uint8
    # The textured object is not background-coloured where it is.
    assert np.abs(p.rgb[mask].astype(int) - p.rgb[~mask & ~_boundary(mask)].mean(0)).mean() > 10


def test_masks_are_visible_pixels_with_occluder(mustard):
    # Object held by the gripper: the object mask must be exactly its unoccluded pixels.
    import trimesh

    K = np.array([[170.0, 0, 79.5], [0, 170.0, 59.5], [0, 0, 1]])
    grip = gripper(mustard.extent, mustard.center)
    T = _pose([0.2, -1.0, 0.35], 0.5, mustard.center)
    with RenderScene(K, W, H) as rs:
        rs.add(mustard, "object", instance_id=1)
        rs.add(grip, "gripper", instance_id=5)
        rs.set_pose("object", T)
        rs.set_pose("gripper", T)
        p = render_passes(rs, rgb=False)
    both = trimesh.util.concatenate([mustard.to_trimesh(), grip.to_trimesh()])
    labels = np.concatenate([np.full(len(mustard.faces), 1), np.full(len(grip.faces), 5)])
    ref_depth, ref_label = raycast_depth(both.vertices, both.faces, T, K, W, H, ids=labels)
    for k in (1, 5):
        ref = ref_label == k
        got = p.instances == k
        assert ref.sum() > 100
        assert not np.any((got ^ ref) & ~_boundary(ref))
        assert (got ^ ref).sum() <= 0.02 * ref.sum()
    # The gripper hides part of the object: the object mask is smaller than its unoccluded silhouette.
    _, alone = raycast_depth(mustard.vertices, mustard.faces, T, K, W, H)
    assert (p.instances == 1).sum() < (alone >= 0).sum() - 20
    hit = p.instances > 0
    ok = hit & (ref_label > 0)
    assert np.mean(np.abs(p.depth[ok] - ref_depth[ok]) < 1e-3) >= 0.99


def test_instance_colour_code_round_trip():
    rgba = np.array([instance_color(k) for k in range(1, 64)], np.float32)[None]
    # Half-float rounding of the GPU buffer must not change the decoded id.
    noisy = rgba.astype(np.float16).astype(np.float32) + np.float32(0.01)
    np.testing.assert_array_equal(decode_instances(noisy)[0], np.arange(1, 64))
    rgba[..., 3] = 0
    assert np.all(decode_instances(rgba) == 0)


def test_render_views_poses_depth_masks(mustard):
    from uapose.render.views import render_views

    frames = render_views(MUSTARD, n=4, width=96, height=72)
    assert len(frames) == 4
    dirs = []
    for f in frames:
        assert f.rgb.shape == (72, 96, 3) and f.mask.shape == (72, 96) and f.pose.shape == (4, 4)
        depth, face = raycast_depth(mustard.vertices, mustard.faces, f.pose, f.K, 96, 72)
        ref = face >= 0
        assert not np.any((f.mask ^ ref) & ~_boundary(ref))
        ok = f.mask & ref
        assert np.mean(np.abs(f.depth[ok] - depth[ok]) < 1e-3) >= 0.99
        # Each camera looks at the object's bounding-box centre.
        c = f.pose[:3, :3] @ mustard.center + f.pose[:3, 3]
        assert abs(c[0]) < 1e-9 and abs(c[1]) < 1e-9
        dirs.append(-f.pose[:3, :3].T @ f.pose[:3, 3] - mustard.center)
    dirs = np.array(dirs) / np.linalg.norm(dirs, axis=1, keepdims=True)
    assert np.max(dirs @ dirs.T - 2 * np.eye(4)) < 0.9  # distinct viewpoints


def test_overlay_contours_on_silhouette(mustard):
    from uapose.render.overlay import overlay_poses

    K = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
    T = _pose([1.0, -0.3, 0.2], 0.45, mustard.center)
    image = np.zeros((H, W, 3), np.uint8)
    out = overlay_poses(image, MUSTARD, T[None], K, thickness=1)
    drawn = np.all(out == [0, 255, 0], axis=-1)
    _, face = raycast_depth(mustard.vertices, mustard.faces, T, K, W, H)
    ref = face >= 0
    assert drawn.sum() > 30
    assert np.all(_boundary(ref)[drawn] | ref[drawn])  # contour pixels hug the silhouette


def test_smooth_edges_touches_only_silhouettes():
    from uapose.render.passes import smooth_edges

    rgb = np.zeros((20, 30, 3), np.uint8)
    rgb[5:15, 10:20] = 200
    inst = np.zeros((20, 30), np.int16)
    inst[5:15, 10:20] = 1
    out = smooth_edges(rgb, inst)
    np.testing.assert_array_equal(out[7:13, 12:18], 200)  # object interior unchanged
    np.testing.assert_array_equal(out[:3], 0)  # far background unchanged
    assert 0 < out[5, 15, 0] < 200 and 0 < out[4, 15, 0] < 200  # both sides of the edge blended


def test_glb_and_ply_render_like_the_obj(mustard, tmp_path):
    # The same scan as GLB (texture kept) and as a vertex-coloured PLY renders the same geometry,
    # and the GLB the same texture.
    import trimesh

    from uapose.render.assets import load_textured_mesh
    from uapose.render.views import render_views

    tm = trimesh.load(MUSTARD, process=False, force="mesh")
    glb = tmp_path / "mustard.glb"
    tm.export(glb)
    ply = tmp_path / "mustard.ply"
    colored = tm.copy()
    colored.visual = tm.visual.to_color()
    colored.export(ply)
    g = load_textured_mesh(glb)
    assert g.texture is not None and g.uv is not None
    views = {p: render_views(p, n=2, width=80, height=60) for p in (MUSTARD, glb, ply)}
    for p in (glb, ply):
        for a, b in zip(views[MUSTARD], views[p]):
            np.testing.assert_allclose(a.pose, b.pose, atol=1e-6)
            assert (a.mask ^ b.mask).sum() <= 3
    obj_rgb = views[MUSTARD][0].rgb.astype(int)
    m = views[MUSTARD][0].mask
    assert np.abs(views[glb][0].rgb.astype(int) - obj_rgb)[m].mean() < 3
    assert np.abs(views[ply][0].rgb.astype(int) - obj_rgb)[m].mean() < 25  # per-face colours
