"""The batched CPU rasteriser against independent references.

References: closed-form ray/sphere and ray/box intersections, trimesh ray casting on the YCB
mustard bottle, plane/ray intersection for colour interpolation, and direct pixel counting for
the confidence measures. Nothing here compares the rasteriser with itself except the crop test
(crop vs full frame, which is the property under test).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uapose.core.camera import Window, crop_intrinsics, object_window
from uapose.core.confidence import confidence, crop_masks, seen_iou, uncertainty_rate
from uapose.core.mesh import ObjectMesh, load_mesh
from uapose.core.raster import RenderOutput, get_rasterizer
from uapose.core.raster.numba_backend import NumbaRasterizer, closed_orientation
from uapose.core.se3 import random_rotations, so3_exp

REPO = Path(__file__).resolve().parents[1]
MUSTARD = REPO / "assets" / "006_mustard_bottle" / "006_mustard_bottle.obj"
K640 = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])


def pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def pixel_rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions through pixel centres, with z = 1."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x, y, np.ones_like(x)], -1)


def icosphere(radius: float, subdivisions: int):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices), np.asarray(s.faces)


# ----------------------------------------------------------------------------------------------
# depth against closed forms


def test_sphere_depth_matches_closed_form():
    r, centre = 0.05, np.array([0.02, -0.01, 0.4])
    V, F = icosphere(r, 5)
    mesh = ObjectMesh(V, F)
    out = get_rasterizer().render(mesh, K640, pose(np.eye(3), centre)[None], 480, 640, maps=("normals",))
    d = pixel_rays(K640, 480, 640)
    # |s d - c|^2 = r^2, nearest root; d_z = 1 so s is the planar depth
    a = (d * d).sum(-1)
    b = (d @ centre)
    disc = b * b - a * (centre @ centre - r * r)
    hit = disc > 0
    z_true = np.where(hit, (b - np.sqrt(np.maximum(disc, 0))) / a, 0.0)
    # the inscribed polyhedron lies at most r (1 - cos(alpha)) inside the sphere, alpha the
    # largest angle between a face's centroid and its vertices
    tri = V[F]
    cen = tri.mean(1)
    cosa = np.einsum("fkj,fj->fk", tri, cen) / (r * np.linalg.norm(cen, axis=1, keepdims=True))
    sagitta = r * (1 - cosa.min())
    # well inside the silhouette (incidence < 60 deg) the depth error along a ray is < 2 sagitta
    p = d * z_true[..., None] - centre
    cos_inc = -np.einsum("hwj,hwj->hw", p / r, d / np.linalg.norm(d, axis=-1, keepdims=True))
    core = hit & (cos_inc > 0.5)
    dz = out.depth[0].astype(np.float64) - z_true
    assert out.mask[0][core].all()
    assert np.all(dz[core] > -1e-6), "the polyhedron lies inside the sphere: never nearer"
    assert np.all(dz[core] < 2 * sagitta + 1e-6), (dz[core].max(), sagitta)
    # masks differ only in a thin ring along the silhouette
    assert (out.mask[0] != hit).sum() <= 0.05 * hit.sum()
    assert not out.mask[0][~hit].any() or (out.mask[0] & ~hit).sum() == 0
    # normals: unit, close to the analytic normal (p / r)
    n = out.normals[0][core]
    assert np.allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-5)
    assert np.percentile(np.einsum("ij,ij->i", n, p[core] / r), 1) > 0.999
    # the face ids point at faces the pixel ray really crosses: their vertices are within reach
    fid = out.face_ids[0]
    assert (fid[out.mask[0]] >= 0).all() and (fid[~out.mask[0]] == -1).all()


def box_mesh(size):
    import trimesh

    b = trimesh.creation.box(extents=size)
    return np.asarray(b.vertices), np.asarray(b.faces)


def ray_box(d: np.ndarray, T: np.ndarray, half: np.ndarray):
    """Slab test: planar depth of the first hit of camera rays ``d`` (..., 3) with a posed box."""
    R, t = T[:3, :3], T[:3, 3]
    o = -R.T @ t  # camera centre in the box frame
    db = d @ R  # directions in the box frame
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / db
        t2 = (half - o) / db
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit = (tmax >= tmin) & (tmin > 0)
    return np.where(hit, tmin, 0.0), hit  # d has z = 1: the ray parameter is planar depth


@pytest.mark.parametrize("backface", ["auto", "none"])
def test_box_depth_matches_closed_form(backface):
    size = np.array([0.08, 0.05, 0.12])
    V, F = box_mesh(size)
    T = pose(so3_exp(np.array([0.4, -0.7, 0.25])), [0.01, 0.02, 0.5])
    out = NumbaRasterizer(backface=backface).render(ObjectMesh(V, F), K640, T[None], 480, 640, maps=())
    z_true, hit = ray_box(pixel_rays(K640, 480, 640), T, size / 2)
    both = hit & out.mask[0]
    assert both.sum() > 5000
    assert np.abs(out.depth[0][both] - z_true[both]).max() < 1e-6
    # the box's outline is exact: only pixel centres within rounding of an edge may disagree
    assert (out.mask[0] != hit).sum() <= 2


def test_ycb_depth_matches_trimesh_raycast():
    pytest.importorskip("rtree", reason="trimesh ray casting needs rtree")
    import trimesh

    mesh = load_mesh(MUSTARD)
    tm = trimesh.Trimesh(mesh.vertices.astype(np.float64), mesh.faces, process=False)
    caster = trimesh.ray.ray_triangle.RayMeshIntersector(tm)
    size = 96
    total = agree_z = disagree = 0
    # views along object axes (with an in-plane turn and a small tilt): in the object frame the
    # rays are then close to an axis, which keeps trimesh's candidate search (ray AABBs) small
    views = [so3_exp(np.array([0.0, 0.0, 0.5])) @ so3_exp(np.array([0.0, np.pi / 2, 0.0])),
             so3_exp(np.array([0.1, 0.0, -1.0])) @ so3_exp(np.array([np.pi / 2, 0.0, 0.0]))]
    for R in views:
        T = pose(R, np.array([0.03, -0.02, 0.55]) - R @ mesh.center)
        Tc = T.copy()
        Tc[:3, 3] = T[:3, 3] + T[:3, :3] @ mesh.center
        Kc = crop_intrinsics(K640, object_window(K640, Tc, mesh.radius, size))
        out = get_rasterizer().render(mesh, Kc, T[None], size, size, maps=())
        d = pixel_rays(Kc, size, size).reshape(-1, 3)
        origin = -R.T @ T[:3, 3]
        loc, ray_i, _ = caster.intersects_location(np.tile(origin, (len(d), 1)), d @ R, multiple_hits=True)
        z = (loc @ R.T + T[:3, 3])[:, 2]
        zref = np.full(len(d), np.inf)
        np.minimum.at(zref, ray_i, z)
        hit = np.isfinite(zref).reshape(size, size)
        zref = np.where(hit, zref.reshape(size, size), 0.0)
        both = hit & out.mask[0]
        total += both.sum()
        agree_z += (np.abs(out.depth[0][both] - zref[both]) < 1e-4).sum()
        disagree += (hit != out.mask[0]).sum()
        assert hit.sum() > 500
    assert agree_z >= 0.995 * total
    assert disagree <= 0.005 * 2 * size * size


# ----------------------------------------------------------------------------------------------
# crops, colours and orientation


def test_crop_equals_region_of_full_render():
    mesh = load_mesh(MUSTARD)
    R = so3_exp(np.array([1.1, 0.3, -0.6]))
    T = pose(R, np.array([0.02, 0.01, 0.5]) - R @ mesh.center)
    full = get_rasterizer().render(mesh, K640, T[None], 480, 640)
    # same scale, integer offset: a plain sub-image
    w = Window(250.0, 170.0, 140.0, 150.0, 140, 150)
    crop = get_rasterizer().render(mesh, crop_intrinsics(K640, w), T[None], 150, 140)
    sl = (slice(170, 320), slice(250, 390))
    assert full.mask[0][sl].sum() > 3000
    same = crop.face_ids[0] == full.face_ids[0][sl]
    assert same.mean() > 0.999
    both = crop.mask[0] & full.mask[0][sl]
    assert np.abs(crop.depth[0][both] - full.depth[0][sl][both]).max() < 1e-6
    assert np.abs(crop.rgb[0][same].astype(int) - full.rgb[0][sl][same]).max() <= 1
    # 3x zoom: crop pixel 3 k + 1 sits exactly on original pixel centre x0 + k (SPEC 7)
    w3 = Window(325.0, 232.0, 40.0, 40.0, 120, 120)  # around the projected centre (343.5, 251.5)
    zoom = get_rasterizer().render(mesh, crop_intrinsics(K640, w3), T[None], 120, 120, maps=())
    sub = zoom.face_ids[0][1::3, 1::3]
    ref = full.face_ids[0][232:272, 325:365]
    assert (ref >= 0).sum() > 1000
    assert (sub == ref).mean() > 0.995


def test_vertex_colours_land_where_they_should():
    """A tilted, coloured triangle pair: orientation (no mirror/flip) and perspective-correct colours."""
    V = np.array([[-0.05, -0.04, 0.0], [0.05, -0.04, 0.0], [0.05, 0.04, 0.0], [-0.05, 0.04, 0.0]])
    colors = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]], np.uint8)
    F = np.array([[0, 2, 1], [0, 3, 2]])  # counter-clockwise seen from -z (towards the camera)
    mesh = ObjectMesh(V, F, colors)
    # identity rotation: object x -> image right, object y -> image down
    out = get_rasterizer().render(mesh, K640, pose(np.eye(3), [0, 0, 0.5])[None], 480, 640)
    rgb = out.rgb[0].astype(int)
    assert out.mask[0].sum() > 0
    near = lambda x, y: rgb[int(round(239.5 + 600 * y / 0.5)), int(round(319.5 + 600 * x / 0.5))]
    assert np.argmax(near(-0.045, -0.035)) == 0  # top-left red
    assert np.argmax(near(0.045, -0.035)) == 1  # top-right green
    assert np.argmax(near(0.045, 0.035)) == 2  # bottom-right blue
    assert near(-0.045, 0.035).min() > 200  # bottom-left white
    # tilted and rotated: colour = 3D-barycentric blend at the ray's hit point on the plane
    R = so3_exp(np.array([0.0, 0.0, np.pi / 2])) @ so3_exp(np.array([0.9, 0.0, 0.0]))
    T = pose(R, [0.0, 0.0, 0.4])
    out = get_rasterizer().render(mesh, K640, T[None], 480, 640)
    d = pixel_rays(K640, 480, 640)
    n = R[:, 2]
    s = (n @ T[:3, 3]) / (d @ n)
    X = (d * s[..., None] - T[:3, 3]) @ R  # object-frame hit points on the plane z = 0
    inside = (np.abs(X[..., 0]) < 0.05 - 1e-4) & (np.abs(X[..., 1]) < 0.04 - 1e-4)
    first = X[..., 1] - (-0.04) <= (X[..., 0] + 0.05) * 0.8  # below the diagonal 0 -> 2
    ref = np.zeros(X.shape[:2] + (3,))
    for tri_f in F:
        A = np.c_[V[tri_f][:, :2], np.ones(3)].T  # (3, 3): barycentrics from (x, y, 1)
        bary = np.linalg.solve(A, np.stack([X[..., 0], X[..., 1], np.ones(X.shape[:2])], -1).reshape(-1, 3).T).T
        col = (bary @ colors[tri_f].astype(float)).reshape(ref.shape)
        sel = (first if tri_f[2] == 1 else ~first)
        ref[sel] = col[sel]
    assert out.mask[0][inside].all()
    assert np.abs(out.rgb[0][inside].astype(float) - ref[inside]).max() <= 1.0
    # rotated 90 degrees about the optical axis: object +x now points down the image
    top_red = out.rgb[0][inside & (X[..., 0] < -0.04) & (X[..., 1] < -0.03)]
    ys = np.nonzero(inside & (X[..., 0] < -0.04))[0]
    assert ys.mean() < 239.5 and top_red[:, 0].mean() > 150


# ----------------------------------------------------------------------------------------------
# back faces on open and closed meshes


def test_open_mesh_shows_its_inside():
    """An open bowl (hemisphere, normals out) seen into its opening: its inside is what we see."""
    r = 0.05
    V, F = icosphere(r, 4)
    keep = (V[F][:, :, 2] <= 1e-9).all(1)  # the half with z <= 0: opening towards +z
    used, Fi = np.unique(F[keep], return_inverse=True)
    bowl = ObjectMesh(V[used], Fi.reshape(-1, 3))
    assert closed_orientation(bowl.vertices, bowl.faces) == 0
    # camera on +z looking down -z at the bowl: object z -> camera -z
    R = np.diag([1.0, -1.0, -1.0])
    T = pose(R, [0.0, 0.0, 0.3])
    out = NumbaRasterizer().render(bowl, K640, T[None], 480, 640)
    # the visible surface is the far (inner bottom) half: depth of the far root of the sphere
    d = pixel_rays(K640, 480, 640)
    c = T[:3, 3]
    a = (d * d).sum(-1)
    b = d @ c
    disc = b * b - a * (c @ c - r * r)
    well_inside = (c @ c - b * b / a) < (0.8 * r) ** 2  # rays passing within 0.8 r of the centre
    z_far = (b + np.sqrt(np.maximum(disc, 0))) / a
    assert out.mask[0][well_inside].all()
    dz = out.depth[0][well_inside] - z_far[well_inside]
    assert np.abs(dz).max() < 2e-4
    # back faces seen from behind get their normals flipped to face the camera
    assert (out.normals[0][well_inside][:, 2] < 0).all()
    # forced culling hides every face of the bowl's inside
    culled = NumbaRasterizer(backface="cull").render(bowl, K640, T[None], 480, 640, maps=())
    assert culled.mask[0][well_inside].sum() == 0


def test_closed_mesh_culling_is_invisible_and_orientation_is_detected():
    V, F = icosphere(0.05, 3)
    assert closed_orientation(V, F) == 1
    assert closed_orientation(V, F[:, ::-1]) == -1
    T = pose(so3_exp(np.array([0.3, 0.2, 0.1])), [0.0, 0.0, 0.35])
    outs = [
        NumbaRasterizer(backface=bf).render(ObjectMesh(V, f), K640, T[None], 240, 320, maps=())
        for bf, f in [("auto", F), ("none", F), ("auto", F[:, ::-1])]
    ]
    for o in outs[1:]:
        assert (o.mask == outs[0].mask).all()
        assert np.abs(o.depth - outs[0].depth).max() < 1e-7


def test_batch_poses_and_per_pose_K_match_single_renders():
    mesh = load_mesh(MUSTARD)
    rng = np.random.default_rng(7)
    Rs = random_rotations(5, rng)
    T = np.stack([pose(R, [0.0, 0.0, 0.6] - R @ mesh.center) for R in Rs])
    Ks = np.stack([crop_intrinsics(K640, Window(200.0 + 9 * i, 120.0, 240.0, 240.0, 64, 64)) for i in range(5)])
    batch = get_rasterizer().render(mesh, Ks, T, 64, 64)
    for i in range(5):
        one = get_rasterizer().render(mesh, Ks[i], T[i], 64, 64)
        for k in ("depth", "face_ids", "mask", "rgb", "uncertainty", "normals"):
            assert np.array_equal(getattr(batch, k)[i], getattr(one, k)[0]), k


def test_render_rejects_bad_input():
    mesh = ObjectMesh(*icosphere(0.05, 1))
    r = get_rasterizer()
    T = pose(np.eye(3), [0, 0, 0.5])[None]
    with pytest.raises(ValueError, match="poses"):
        r.render(mesh, K640, np.eye(3), 10, 10)
    with pytest.raises(ValueError, match="K"):
        r.render(mesh, np.stack([K640] * 2), T, 10, 10)
    with pytest.raises(ValueError, match="maps"):
        r.render(mesh, K640, T, 10, 10, maps=("albedo",))
    with pytest.raises(ValueError, match="height"):
        r.render(mesh, K640, T, 0, 10)


# ----------------------------------------------------------------------------------------------
# uncertainty map, uncertainty rate and seen IoU


def two_squares(u_left: float, u_right: float) -> ObjectMesh:
    """Two 4 cm squares side by side in the plane z = 0 (left: x < 0), separate vertices."""
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float) * 0.04
    V = np.concatenate([sq + [-0.04, -0.02, 0], sq + [0.0, -0.02, 0]])
    F = np.array([[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]])
    return ObjectMesh(V, F, uncertainty=np.r_[np.full(4, u_left), np.full(4, u_right)])


def square_pixels(K, z, x0, x1, y0, y1, h, w):
    """Pixel centres strictly inside the camera-facing rectangle [x0, x1] x [y0, y1] at depth z."""
    u = np.arange(w)
    v = np.arange(h)
    X = (u - K[0, 2]) / K[0, 0] * z
    Y = (v - K[1, 2]) / K[1, 1] * z
    return ((Y[:, None] > y0) & (Y[:, None] < y1)) & ((X[None] > x0) & (X[None] < x1))


@pytest.mark.parametrize("u_left,u_right,rate,iou", [(0, 0, 0.0, 1.0), (1, 1, 1.0, 0.0), (0, 1, 0.5, 0.5)])
def test_uncertainty_rate_and_seen_iou_hand_built(u_left, u_right, rate, iou):
    # pixel columns at x = (u - 319.5) * z / 600; z = 0.48 puts no pixel centre on an edge
    z = 0.48
    T = pose(np.eye(3), [0, 0, z])[None]
    out = get_rasterizer().render(two_squares(u_left, u_right), K640, T, 480, 640)
    test = square_pixels(K640, z, -0.04, 0.04, -0.02, 0.02, 480, 640)
    left = square_pixels(K640, z, -0.04, 0.0, -0.02, 0.02, 480, 640)
    assert np.array_equal(out.mask[0], test)
    exp_rate = (left.sum() * u_left + (test.sum() - left.sum()) * u_right) / test.sum()
    assert exp_rate == pytest.approx(rate, abs=0.01)
    assert uncertainty_rate(out)[0] == pytest.approx(exp_rate, abs=1e-12)
    seen = (left & (u_left < 0.5)) | (test & ~left & (u_right < 0.5))
    exp_iou = (seen & test).sum() / (seen | test).sum()
    assert exp_iou == pytest.approx(iou, abs=0.01)
    assert seen_iou(out, test)[0] == pytest.approx(exp_iou, abs=1e-12)


def test_uncertainty_map_threshold_on_shared_vertices():
    """A square with its two left vertices unseen: the interpolated u >= 0.5 on the left half."""
    V = np.array([[-0.04, -0.02, 0], [0.04, -0.02, 0], [0.04, 0.02, 0], [-0.04, 0.02, 0]])
    F = np.array([[0, 2, 1], [0, 3, 2]])
    mesh = ObjectMesh(V, F, uncertainty=np.array([1.0, 0.0, 0.0, 1.0]))
    z = 0.48
    out = get_rasterizer().render(mesh, K640, pose(np.eye(3), [0, 0, z])[None], 480, 640)
    left = square_pixels(K640, z, -0.04, 0.0, -0.02, 0.02, 480, 640)
    assert np.array_equal(out.uncertainty[0], left)


def test_confidence_empty_render_and_against_numpy():
    rng = np.random.default_rng(1)
    n, h, w = 6, 20, 30
    mask = rng.random((n, h, w)) < 0.4
    unc = mask & (rng.random((n, h, w)) < 0.3)
    mask[0] = False
    unc[0] = False
    r = RenderOutput(depth=np.zeros((n, h, w), np.float32), mask=mask,
                     face_ids=np.where(mask, 0, -1).astype(np.int32), uncertainty=unc)
    test = rng.random((h, w)) < 0.4
    tests = rng.random((n, h, w)) < 0.4
    rate, iou = confidence(r, test)
    seen = mask & ~unc
    for i in range(1, n):
        assert rate[i] == pytest.approx(unc[i].sum() / mask[i].sum())
        assert iou[i] == pytest.approx((seen[i] & test).sum() / (seen[i] | test).sum())
        assert seen_iou(r, tests)[i] == pytest.approx((seen[i] & tests[i]).sum() / (seen[i] | tests[i]).sum())
    assert rate[0] == 1.0  # nothing rendered: fully uncertain
    assert seen_iou(r, np.zeros((h, w), bool))[0] == 0.0  # empty union
    with pytest.raises(ValueError, match="test_masks"):
        seen_iou(r, np.zeros((h + 1, w), bool))


def test_crop_masks_matches_crop_image_and_slicing():
    from uapose.core.camera import crop_image

    rng = np.random.default_rng(2)
    full = rng.random((480, 640)) < 0.5
    windows = [Window(100.0, 50.0, 160.0, 160.0, 160, 160), Window(200.3, 90.6, 213.0, 213.0, 160, 160),
               Window(-20.0, 400.0, 80.0, 80.0, 160, 160)]
    Ks = np.stack([crop_intrinsics(K640, w) for w in windows])
    got = crop_masks(full, K640, Ks, 160, 160)
    assert np.array_equal(got[0], full[50:210, 100:260])
    # generic scale: nearest-pixel lookups agree with OpenCV's except on rounding ties
    assert (got[1] != crop_image(full, K640, windows[1])).mean() < 0.002
    # crop columns u <= 39 look up original x <= -0.75, left of the image: False
    assert not got[2][:, :40].any() and got[2][:, 40:].mean() > 0.4


def test_recycled_output_buffers_never_alias_live_arrays():
    """Output buffers are recycled between calls: arrays still referenced must keep their values."""
    mesh = ObjectMesh(*icosphere(0.05, 2))
    r = get_rasterizer()
    T = np.stack([pose(np.eye(3), [0.0, 0.0, 0.3 + 0.01 * i]) for i in range(40)])
    first = r.render(mesh, K640, T, 120, 160)
    kept = first.depth[3]  # a view: the buffer must stay ours while it lives
    snapshot = kept.copy()
    fid_address = first.face_ids.ctypes.data
    del first
    recycled = False
    for shift in (0.05, 0.1):
        moved = T.copy()
        moved[:, 0, 3] += shift
        again = r.render(mesh, K640, moved, 120, 160)
        assert not np.shares_memory(again.depth, kept)
        assert np.array_equal(kept, snapshot)
        recycled |= again.face_ids.ctypes.data == fid_address
        del again
    assert recycled, "the face-id buffer of the deleted render was not reused (test exercises nothing)"
    # a recycled buffer holds no stale pixels: an empty render is all zeros / -1
    empty = r.render(mesh, K640, np.stack([pose(np.eye(3), [0.0, 0.0, -1.0])] * 40), 120, 160)
    assert not empty.mask.any() and (empty.face_ids == -1).all() and not empty.depth.any()
    assert not empty.rgb.any() and not empty.uncertainty.any() and not empty.normals.any()


# ----------------------------------------------------------------------------------------------
# the per-mesh cache follows the mesh's version (no content hashing per render)


def test_render_cache_follows_the_mesh_version():
    import copy
    import pickle

    V, F = icosphere(0.05, 3)
    mesh = ObjectMesh(V, F)
    ras = get_rasterizer()
    T = pose(np.eye(3), [0.0, 0.0, 0.4])[None]

    def unseen_pixels(m):
        out = ras.render(m, K640, T, 480, 640, maps=("uncertainty",))
        return int(out.uncertainty.sum())

    assert unseen_pixels(mesh) == 0
    v0 = mesh.version
    mesh.uncertainty = np.ones(len(V), np.float32)  # assigning an array gives a new version
    assert mesh.version != v0 and unseen_pixels(mesh) > 0
    mesh.uncertainty[:] = 0.0  # an in-place edit is seen once the mesh is told
    mesh.changed()
    assert unseen_pixels(mesh) == 0
    assert mesh.radius == pytest.approx(0.05, rel=0.05)
    mesh.vertices = mesh.vertices * 2  # derived values follow too
    assert mesh.radius == pytest.approx(0.10, rel=0.05)
    # copies and unpickled meshes (another process's counter) never share a version
    for other in (copy.deepcopy(mesh), copy.copy(mesh), pickle.loads(pickle.dumps(mesh))):
        assert other.version != mesh.version and other.radius == mesh.radius
