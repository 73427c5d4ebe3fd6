"""The hybrid object model (core/model): encoding, normalisation, SDF build, mesh, uncertainty, I/O.

References are independent of the code under test: a brute-force torch trilinear grid, torch's
own Adam, analytic spheres and boxes (closed-form ray casting in ``test_model_scenes``), the
tangent-cone visibility of a sphere, trimesh's watertightness check.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from test_model_scenes import (box_normals, box_surface_points, intrinsics, normal_color, poses_around,
                               render_box, render_sphere)
from uapose.core.mesh import ObjectMesh
from uapose.core.metrics import chamfer_distance_cm, sample_surface
from uapose.core.model.build import HybridModel, ModelSettings, build_model
from uapose.core.model.encoding import GridEncoding, SparseGridAdam
from uapose.core.model.normalize import fit_normalization, views_point_cloud
from uapose.core.model.uncertainty import compute_uncertainty
from uapose.core.se3 import icosphere_viewpoints

BOX_CENTER = np.array([0.01, -0.02, 0.05])
BOX_HALF = np.array([0.04, 0.025, 0.015])
# a short build: 150 steps of 1024 rays, marching cubes at 64^3 (voxel 1.6 mm here)
FAST = dict(steps=150, batch_rays=1024, color_rays=512, mc_resolution=64, log_every=1000)


def box_views(n: int = 12, size=(128, 96), f: float = 130.0):
    K = intrinsics(size[0], size[1], f)
    poses = poses_around(BOX_CENTER, icosphere_viewpoints(n), 0.3)
    return [render_box(BOX_CENTER, BOX_HALF, K, T, size[0], size[1], name=f"{i:06d}") for i, T in enumerate(poses)]


@pytest.fixture(scope="module")
def box_model():
    return build_model(box_views(), ModelSettings(**FAST))


# ------------------------------------------------------------------- encoding


def _reference_encoding(x, table, enc):
    """Brute-force trilinear interpolation per level (dense index or Instant-NGP hash)."""
    outs = []
    for lev, r in enumerate(enc.resolutions):
        p = (x * 0.5 + 0.5) * r
        i0 = p.floor().clamp(0, r - 1)
        f = (p - i0).clamp(0, 1)
        i0 = i0.long()
        acc = 0
        for c in range(8):
            o = torch.tensor([c & 1, (c >> 1) & 1, (c >> 2) & 1])
            q = i0 + o
            w = torch.where(o.bool(), f, 1 - f).prod(1)
            if enc.hashed[lev]:
                h = q[:, 0] ^ (q[:, 1] * 2654435761) ^ (q[:, 2] * 805459861)
                idx = enc.offsets[lev] + h % int(enc.sizes[lev])
            else:
                idx = enc.offsets[lev] + q[:, 0] + (r + 1) * (q[:, 1] + (r + 1) * q[:, 2])
            acc = acc + w[:, None] * table[idx]
        outs.append(acc)
    return torch.cat(outs, 1)


@pytest.mark.parametrize("log2_table", [22, 13])  # 13: the three finer levels are hashed
def test_encoding_forward_and_table_gradient_match_brute_force(log2_table):
    gen = torch.Generator().manual_seed(0)
    enc = GridEncoding(4, 16, 128, 2, log2_table, init_scale=0.1, generator=gen)
    assert enc.hashed.tolist() == ([False] * 4 if log2_table == 22 else [False, True, True, True])
    x = torch.rand(3000, 3, generator=gen) * 2.2 - 1.1  # also outside the cube: clamped
    table = enc.table.clone().requires_grad_(True)
    ref = _reference_encoding(x, table, enc)
    out = enc(x)
    assert torch.allclose(out, ref, atol=1e-6)
    g = torch.randn(ref.shape, generator=gen)
    (ref * g).sum().backward()
    (out * g).sum().backward()
    np.testing.assert_allclose(enc.grad, table.grad.numpy(), atol=1e-5)
    # every row with gradient is flagged for the sparse optimiser (corners of weight exactly 0,
    # for points clamped onto the cube's faces, may be flagged too: harmless)
    assert enc._touched[(table.grad != 0).any(1).numpy()].all()
    assert enc.n_touched <= 8 * len(enc.resolutions) * len(x)


def test_sparse_adam_equals_torch_adam_on_touched_rows():
    gen = torch.Generator().manual_seed(1)
    enc = GridEncoding(2, 4, 8, 2, 22, init_scale=0.5, generator=gen)
    dense = torch.nn.Parameter(enc.table.clone())
    ref_opt = torch.optim.Adam([dense], lr=0.01, betas=(0.9, 0.99), eps=1e-15)
    opt = SparseGridAdam(enc, lr=0.01, betas=(0.9, 0.99), eps=1e-15)
    x = torch.rand(50, 3, generator=gen) * 0.5  # the same points each step: same touched rows
    for _ in range(3):
        g = torch.randn(50, enc.out_dim, generator=gen)
        (enc(x) * g).sum().backward()
        ref_opt.zero_grad()
        (_reference_encoding(x, dense, enc) * g).sum().backward()
        ref_opt.step()
        opt.step()
        assert enc.n_touched == 0 and not enc.grad.any()
    assert torch.allclose(enc.table, dense.detach(), atol=1e-6)


def test_padded_geometry_input_is_the_unpadded_network():
    """Omega's input is zero-padded for speed: the network must stay the (encoding + xyz) -> MLP function,
    and the padded weight columns must stay exactly zero through training."""
    from uapose.core.model.network import SDFNetwork

    gen = torch.Generator().manual_seed(2)
    enc = GridEncoding(4, 16, 128, 2, 22, init_scale=0.1, generator=gen)
    net = SDFNetwork(enc, hidden=64, feature_dim=16)
    n_in = enc.out_dim + 3
    assert net.geometry[0].in_features % 8 == 0 and net.n_pad == net.geometry[0].in_features - n_in > 0
    opt = torch.optim.Adam(net.mlp_parameters(), lr=1e-2, fused=True)  # the optimiser train_sdf uses
    x = torch.rand(300, 3, generator=gen) * 2 - 1
    for _ in range(3):
        sdf, feat = net.geometry_forward(x)
        (sdf.square().mean() + feat.square().mean()).backward()
        opt.step()
        opt.zero_grad()
    first, second = net.geometry[0], net.geometry[2]
    assert torch.count_nonzero(first.weight[:, n_in:]) == 0
    # the same function written out with the unpadded weights
    with torch.no_grad():
        h = torch.relu(torch.cat([enc(x), x], 1) @ first.weight[:, :n_in].T + first.bias) @ second.weight.T + second.bias
        sdf, feat = net.geometry_forward(x)
        assert torch.allclose(sdf, h[:, 0] + x.norm(dim=1) - net.prior_radius, atol=1e-5)
        assert torch.allclose(feat, h[:, 1:], atol=1e-5)


# ------------------------------------------------------------------- normalisation


def test_normalization_recovers_sphere_despite_stray_points():
    center, r = np.array([0.1, -0.05, 0.3]), 0.04
    K = intrinsics(160, 120, 160.0)
    views = [render_sphere(center, r, K, T, 160, 120) for T in poses_around(center, icosphere_viewpoints(12), 0.3)]
    # a few stray mask pixels: far background readings inside the mask of two views
    for v in views[:2]:
        v.mask[2, 2:6] = True
        v.depth[2, 2:6] = 1.5
    pts = views_point_cloud(views)
    norm = fit_normalization(pts, margin=0.25)
    assert np.linalg.norm(norm.center - center) < 1e-3
    assert abs(norm.half_size_m / (r * 1.25) - 1) < 0.03
    # the sphere lands at radius 1 / 1.25 of the cube
    on = norm.to_normalized(pts[np.abs(np.linalg.norm(pts - center, axis=1) - r) < 1e-4])
    np.testing.assert_allclose(np.linalg.norm(on, axis=1), 0.8, atol=0.02)


def test_normalization_keeps_every_large_part_of_a_view():
    """One view of two boxes 3 cm apart in depth (a drill's barrel in front of its handle: the join
    is hidden), plus a few strays: the cube holds both boxes, not only the larger one."""
    K = intrinsics(160, 120, 160.0)
    T = poses_around(np.zeros(3), np.array([[0.0, 0.0, -1.0]]), 0.4)[0]
    front_c, front_h = np.array([0.02, 0.0, 0.0]), np.array([0.04, 0.015, 0.015])
    back_c, back_h = np.array([-0.03, 0.0, 0.05]), np.array([0.02, 0.02, 0.02])
    front = render_box(front_c, front_h, K, T, 160, 120)
    back = render_box(back_c, back_h, K, T, 160, 120)
    view = front
    take_back = back.mask & (~front.mask | (back.depth < front.depth))
    view.depth = np.where(take_back, back.depth, front.depth).astype(np.float32)
    view.mask = front.mask | back.mask
    view.mask[2, 2:6] = True
    view.depth[2, 2:6] = 1.5  # strays
    assert 0.05 < take_back.sum() / view.mask.sum() < 0.5  # the back box is the smaller part
    pts = views_point_cloud([view])
    norm = fit_normalization(pts, margin=0.0)
    lo = np.minimum(front_c - front_h, back_c - back_h)
    hi = np.maximum(front_c + front_h, back_c + back_h)
    # the seen faces span x and y of both boxes; in depth the view sees only their front faces
    assert norm.to_object(np.array([[-1.0, -1.0, -1.0]]))[0, 0] < lo[0] + 0.003
    assert norm.to_object(np.array([[1.0, 1.0, 1.0]]))[0, 0] > hi[0] - 0.003
    assert norm.half_size_m < 0.1  # the strays at 1.5 m are not in the box


# ------------------------------------------------------------------- build


def test_build_recovers_box_geometry_and_colours(box_model):
    mesh = box_model.mesh
    gt = box_surface_points(BOX_CENTER, BOX_HALF, 20000)
    pred = sample_surface(mesh.vertices, mesh.faces, 20000)
    cd = chamfer_distance_cm(pred, gt)
    # Bound 0.1 cm: one marching-cubes voxel here is 0.16 cm; a sound SDF puts the zero level
    # within a fraction of a voxel of the faces, and only the 12 edges/8 corners get rounded.
    assert cd < 0.1, f"Chamfer distance {cd:.3f} cm"
    np.testing.assert_allclose(mesh.vertices.min(0), BOX_CENTER - BOX_HALF, atol=2e-3)
    np.testing.assert_allclose(mesh.vertices.max(0), BOX_CENTER + BOX_HALF, atol=2e-3)
    # colours: each face has the colour of its normal (0.5 + 0.35 n); compare away from edges
    q = np.abs((mesh.vertices - BOX_CENTER) / BOX_HALF)
    interior = np.sort(q, 1)[:, 1] < 0.8  # the two smaller coordinates well inside the face
    expected = normal_color(box_normals(mesh.vertices[interior], BOX_CENTER, BOX_HALF)).astype(float)
    err = np.abs(mesh.colors[interior].astype(float) - expected).mean()
    assert err < 20, f"mean colour error {err:.1f} / 255"
    # the fully surrounded box is seen almost everywhere
    assert mesh.seen_fraction > 0.95


def test_mesh_is_watertight_and_outward(box_model):
    tm = trimesh.Trimesh(box_model.mesh.vertices, box_model.mesh.faces, process=True)
    assert tm.is_watertight
    assert tm.is_winding_consistent
    assert tm.volume > 0  # counter-clockwise seen from outside
    assert abs(tm.volume / np.prod(2 * BOX_HALF) - 1) < 0.1


def test_stats_report_the_build_time_split(box_model):
    st = box_model.stats
    for key in ("sdf_s", "mc_s", "colors_s", "uncertainty_s", "total_s", "n_vertices"):
        assert key in st
    assert st["total_s"] >= st["sdf_s"] + st["mc_s"]
    assert st["n_vertices"] == len(box_model.mesh.vertices)


def test_save_load_round_trip(box_model, tmp_path):
    box_model.save(tmp_path / "m")
    loaded = HybridModel.load(tmp_path / "m")
    a, b = box_model.mesh, loaded.mesh
    np.testing.assert_allclose(b.vertices, a.vertices, atol=1e-6)
    assert np.array_equal(b.faces, a.faces)
    assert np.array_equal(b.colors, a.colors)
    assert np.array_equal(b.uncertainty, a.uncertainty)
    np.testing.assert_allclose(loaded.normalization.center, box_model.normalization.center)
    assert loaded.settings == box_model.settings
    assert len(loaded.view_info) == len(box_model.view_info)
    # the PLY is a standard one: trimesh reads the colours and the uncertainty property
    tm = trimesh.load(tmp_path / "m" / "model.ply", process=False)
    assert np.array_equal(np.asarray(tm.visual.vertex_colors)[:, :3], a.colors)
    raw = tm.metadata["_ply_raw"]["vertex"]["data"]
    assert np.array_equal(np.asarray(raw["uncertainty"], np.float32), a.uncertainty)
    json.loads((tmp_path / "m" / "model.json").read_text())


def test_build_is_deterministic_under_a_seed():
    views = box_views(6, size=(96, 72), f=100.0)
    s = dict(steps=25, batch_rays=512, color_rays=256, mc_resolution=32, log_every=1000)
    a = build_model(views, ModelSettings(**s, seed=3)).mesh
    b = build_model(views, ModelSettings(**s, seed=3)).mesh
    c = build_model(views, ModelSettings(**s, seed=4)).mesh
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.colors, b.colors)
    assert not (len(a.vertices) == len(c.vertices) and np.array_equal(a.vertices, c.vertices))


def test_build_rejects_views_without_mask():
    views = box_views(2, size=(64, 48), f=60.0)
    views[1].mask = None
    with pytest.raises(ValueError, match=r"views\[1\]: missing mask"):
        build_model(views, ModelSettings(steps=1))


# ------------------------------------------------------------------- uncertainty


def test_uncertainty_front_view_of_sphere_matches_tangent_cone():
    center, r, dist = np.array([0.0, 0.0, 0.0]), 0.05, 0.3
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    mesh = ObjectMesh(sphere.vertices + center, sphere.faces)
    K = intrinsics(200, 200, 250.0)
    cam_dir = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    pose = poses_around(center, cam_dir[None], dist)[0]
    view = render_sphere(center, r, K, pose, 200, 200)
    u = compute_uncertainty(mesh, [view])
    # closed form: a sphere point p is visible from camera C iff (p - c).(C - c) > r^2,
    # i.e. cos(angle to the camera direction) > r / dist. Leave a 5-degree band at the rim
    # (4 mm of surface here): at grazing incidence a pixel spans several mm of surface depth.
    cos_a = (mesh.vertices - center) @ cam_dir / r
    rim = r / dist
    front = cos_a > np.cos(np.arccos(rim) - np.radians(5))
    back = cos_a < np.cos(np.arccos(rim) + np.radians(5))
    assert np.all(u[front] == 0)
    assert np.all(u[back] == 1)
    # a mask covering only the left half of the image: right-half vertices become unseen
    half = view.mask.copy()
    half[:, 100:] = False
    view.mask = half
    u2 = compute_uncertainty(mesh, [view])
    uv = (mesh.vertices @ pose[:3, :3].T + pose[:3, 3])
    col = K[0, 0] * uv[:, 0] / uv[:, 2] + K[0, 2]
    assert np.all(u2[front & (col > 102)] == 1)
    assert np.all(u2[front & (col < 97)] == 0)


def test_saved_ply_reads_in_blender_with_uncertainty(box_model, tmp_path):
    bpy = pytest.importorskip("bpy")
    import dataclasses

    m = box_model.mesh
    pattern = (m.vertices[:, 0] > BOX_CENTER[0]).astype(np.float32)  # half seen, half unseen
    model = dataclasses.replace(box_model, mesh=ObjectMesh(m.vertices, m.faces, m.colors, pattern))
    path = model.save(tmp_path / "m") / "model.ply"
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.ply_import(filepath=str(path))
    me = bpy.context.selected_objects[0].data
    assert len(me.vertices) == len(box_model.mesh.vertices)
    attr = me.attributes["uncertainty"]
    assert attr.domain == "POINT" and attr.data_type == "FLOAT"
    values = np.zeros(len(me.vertices), np.float32)
    attr.data.foreach_get("value", values)
    assert np.array_equal(values, pattern)
    assert any(a.data_type in ("FLOAT_COLOR", "BYTE_COLOR") for a in me.attributes)


# ------------------------------------------------------------------- free-space carving


def _carving_scene(hand: bool = False):
    """A box seen from one side by two views with a wall 0.5 m behind it, and the sphere prior's SDF
    |x| - 0.7 on a 64^3 grid around it: everything unobserved is inside, as in an untrained build."""
    from uapose.core.model.normalize import Normalization

    K = intrinsics(128, 96, 130.0)
    poses = poses_around(BOX_CENTER, np.array([[0.2, -0.3, 1.0], [-0.4, -0.2, 1.0]]), 0.3)
    views = []
    for i, T in enumerate(poses):
        f = render_box(BOX_CENTER, BOX_HALF, K, T, 128, 96, name=f"{i:06d}")
        depth = np.where(f.mask, f.depth, 0.8).astype(np.float32)  # the wall: a reading outside the mask
        mask = f.mask.copy()
        if hand:  # a hand in front of the box's centre, left out of the mask as a segmenter would,
            # with the strip of lost readings a depth sensor leaves along its edge
            depth[37:59, 53:75] = 0
            depth[40:56, 56:72] = 0.15
            mask[37:59, 53:75] = False
        depth[0:4, :] = 0  # a few pixels without a reading
        f.depth, f.mask = depth, mask
        views.append(f)
    norm = Normalization(np.asarray(BOX_CENTER, np.float64), 1.0 / 0.08)
    axis = np.linspace(-1, 1, 64)
    g = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1)
    volume = (np.linalg.norm(g, axis=-1) - 0.7).astype(np.float32)
    return views, norm, volume, K


def test_free_space_carving_keeps_the_silhouette_and_the_unseen_back():
    from uapose.core.model.extract import carve_free_space, marching_cubes
    from uapose.core.raster import get_rasterizer

    import cv2

    views, norm, volume, K = _carving_scene()
    raster = get_rasterizer()
    sphere = ObjectMesh(*marching_cubes(volume.copy(), norm))
    carved = carve_free_space(volume, norm, views, margin_m=0.01)
    assert carved > 0
    mesh = ObjectMesh(*marching_cubes(volume, norm))
    for v in views:
        box = v.mask
        near_box = cv2.dilate(box.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        inner_box = cv2.erode(box.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        before = raster.render(sphere, K, v.pose[None], 96, 128, maps=()).mask[0]
        after = raster.render(mesh, K, v.pose[None], 96, 128, maps=()).mask[0]
        assert (before & ~near_box).sum() > 0.5 * box.sum()  # without carving the prior's blob sticks out a lot
        assert (after & ~near_box).sum() == 0           # carved: nothing where the view saw the wall
        assert after[inner_box].all()                    # the box itself is not carved away
    # the side no view saw stays closed by the prior: the mesh reaches well behind the box's back face
    cam_dir = -np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])  # from the first camera into the box
    depth_along = (mesh.vertices - BOX_CENTER) @ cam_dir
    box_extent = np.abs(cam_dir) @ BOX_HALF
    assert depth_along.max() > box_extent + 0.01


def test_free_space_carving_does_not_cut_what_a_hand_hides():
    from uapose.core.model.extract import carve_free_space, marching_cubes
    from uapose.core.raster import get_rasterizer

    views, norm, volume, K = _carving_scene(hand=True)
    carve_free_space(volume, norm, views, margin_m=0.01)
    mesh = ObjectMesh(*marching_cubes(volume, norm))
    after = get_rasterizer().render(mesh, K, views[0].pose[None], 96, 128, maps=()).mask[0]
    # the box behind the hand and its dropout strip (outside the mask, but the hand's depth is in front of it)
    # is still there
    assert after[38:58, 54:74].all()
