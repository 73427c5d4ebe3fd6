"""``render.synth``: folder layout, determinism, ground truth against a ray cast, reference
coverage; the motions and the noise model against closed forms (no Blender)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from test_render_raycast import raycast_depth

from uapose.core.se3 import geodesic_angle, so3_log
from uapose.render import motion
from uapose.render.noise import KinectNoise, apply_kinect_noise

REPO = Path(__file__).resolve().parents[1]
MUSTARD = REPO / "assets" / "006_mustard_bottle" / "006_mustard_bottle.obj"
YCB = REPO.parent / "shared" / "assets" / "ycb"


def _settings(out, **kw):
    from uapose.render.synth import SynthSettings

    base = dict(out=str(out), mesh=str(MUSTARD), frames=4, refs=2, width=160, height=120, distractors=1,
                quiet=True, max_texture=256)
    base.update(kw)
    return SynthSettings(**base)


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def clean_seq(tmp_path_factory):
    """A robot sequence with exact depth (noise none)."""
    pytest.importorskip("bpy")
    from uapose.render.synth import synthesize

    return synthesize(_settings(tmp_path_factory.mktemp("clean") / "seq", noise="none", frames=3, seed=3))


@pytest.fixture(scope="module")
def noisy_pair(tmp_path_factory):
    """The same hand sequence (Kinect noise) rendered twice."""
    pytest.importorskip("bpy")
    from uapose.render.synth import synthesize

    a = synthesize(_settings(tmp_path_factory.mktemp("a") / "seq", motion="hand", seed=7))
    b = synthesize(_settings(tmp_path_factory.mktemp("b") / "seq", motion="hand", seed=7))
    return a, b


def test_folder_layout(clean_seq):
    from uapose.core.sequence import Sequence

    root = clean_seq
    for sub in ("rgb", "depth", "masks", "annotated_poses"):
        assert sorted(p.name for p in (root / sub).iterdir()) == \
            [f"{i:06d}{'.txt' if sub == 'annotated_poses' else '.png'}" for i in range(3)]
    for sub in ("rgb", "depth", "masks", "poses"):
        assert len(list((root / "refs" / sub).iterdir())) == 2
    assert (root / "cam_K.txt").is_file() and (root / "refs" / "cam_K.txt").is_file()
    model = root / "model"
    assert {"006_mustard_bottle.obj", "006_mustard_bottle.mtl", "texture_map.png", "ATTRIBUTION.txt"} <= \
        {p.name for p in model.iterdir()}
    assert "Calli" in (model / "ATTRIBUTION.txt").read_text()
    meta = json.loads((root / "meta.json").read_text())
    for key in ("mesh", "seed", "motion", "noise", "renderer"):
        assert key in meta
    assert meta["seed"] == 3 and meta["motion"]["type"] == "robot" and meta["noise"]["model"] == "none"
    seq = Sequence(root)
    assert len(seq) == 3 and seq.refs is not None and len(seq.refs) == 2
    assert seq.model_path is not None and seq.model_path.name == "006_mustard_bottle.obj"
    f = seq[0]
    assert f.rgb.shape == (120, 160, 3) and f.mask is not None and f.mask.any() and f.pose is not None
    np.testing.assert_allclose(seq.K, [[153.6, 0, 79.5], [0, 153.6, 59.5], [0, 0, 1]])


def test_written_ground_truth_matches_ray_cast(clean_seq):
    # Depth files at the GT pose agree with a ray cast of the mesh (mm rounding on disk), and the
    # masks hold object pixels only (occluders removed, never pixels off the object).
    from uapose.core.sequence import Sequence
    from uapose.render.assets import load_textured_mesh

    mesh = load_textured_mesh(MUSTARD)
    seq = Sequence(clean_seq)
    for view in list(seq) + list(seq.refs):
        d, face = raycast_depth(mesh.vertices, mesh.faces, view.pose, view.K, 160, 120)
        ref = face >= 0
        import cv2

        near = cv2.dilate(ref.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        assert view.mask.sum() > 50
        assert not np.any(view.mask & ~near)
        ok = view.mask & ref
        assert np.mean(np.abs(view.depth[ok] - d[ok]) < 1.5e-3) >= 0.99


def test_byte_identical_for_same_seed(noisy_pair):
    a, b = noisy_pair
    ha, hb = _hashes(a), _hashes(b)
    assert len(ha) > 20
    assert ha == hb
    # ... with the default real-camera appearance (seeded light, camera and RGB noise draws).
    assert json.loads((a / "meta.json").read_text())["appearance"]["mode"] == "real"


def test_different_seed_differs(noisy_pair, tmp_path):
    from uapose.render.synth import synthesize

    c = synthesize(_settings(tmp_path / "seq", motion="hand", seed=8, frames=1, refs=0))
    a = noisy_pair[0]
    assert (a / "rgb" / "000000.png").read_bytes() != (c / "rgb" / "000000.png").read_bytes()


def _visible_faces(mesh, T, width=240, height=240):
    """Faces hit by a ray cast through a camera at pose T zoomed on the object, weighted by area."""
    c = T[:3, :3] @ mesh.center + T[:3, 3]  # object centre in the camera frame
    f = 0.8 * width * c[2] / (2 * mesh.radius)  # the bounding sphere spans 80 % of the image
    cx = (width - 1) / 2 - f * c[0] / c[2]  # the centre projects to the image centre
    cy = (height - 1) / 2 - f * c[1] / c[2]
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    _, face = raycast_depth(mesh.vertices, mesh.faces, T, K, width, height)
    seen = np.zeros(len(mesh.faces), bool)
    seen[face[face >= 0]] = True
    return seen


def test_references_cover_first_frame_not_back(clean_seq):
    from uapose.core.sequence import Sequence
    from uapose.render.assets import load_textured_mesh

    mesh = load_textured_mesh(MUSTARD)
    tm = mesh.to_trimesh()
    area = tm.area_faces
    seq = Sequence(clean_seq)
    T0 = seq[0].pose
    first = _visible_faces(mesh, T0)
    # The back: the view from the opposite side of the object centre.
    c = mesh.center
    flip = np.diag([-1.0, 1.0, -1.0])  # 180 degrees about the camera's y axis
    R_back = flip @ T0[:3, :3]
    dist = np.linalg.norm(T0[:3, :3] @ c + T0[:3, 3])
    T_back = np.eye(4)
    T_back[:3, :3] = R_back
    T_back[:3, 3] = np.array([0, 0, dist]) - R_back @ c
    back = _visible_faces(mesh, T_back) & ~first
    refs = np.zeros(len(mesh.faces), bool)
    for r in seq.refs:
        refs |= _visible_faces(mesh, r.pose)
        # Each reference is a narrow step away from frame 0's viewpoint.
        assert np.rad2deg(geodesic_angle(r.pose, T0)) < 35
    coverage = area[first & refs].sum() / area[first].sum()
    back_seen = area[back & refs].sum() / area[back].sum()
    print(f"coverage {coverage:.3f} back seen {back_seen:.3f}")
    assert coverage > 0.9, coverage
    assert back_seen < 0.25, back_seen


# ------------------------------------------------------------------ motions (no Blender)

def test_robot_turns_half_a_turn_about_changing_axes():
    center = np.array([0.0, 0.0, 0.1])
    traj = motion.robot(120, center, np.random.default_rng(0))
    travel, from_first = motion.rotation_travel(traj.obj2cam)
    assert travel >= 180 and from_first >= 120
    R = traj.obj2world[:, :3, :3]
    steps = so3_log(R[1:] @ np.swapaxes(R[:-1], 1, 2))
    axes = steps / np.linalg.norm(steps, axis=1, keepdims=True)
    spread = np.rad2deg(np.arccos(np.clip(axes @ axes.T, -1, 1))).max()
    assert spread > 40  # the rotation axis changes over the sequence
    # The object's centre stays in front of the camera and near the image centre.
    cc = np.einsum("nij,j->ni", traj.obj2cam[:, :3, :3], center) + traj.obj2cam[:, :3, 3]
    assert np.all(cc[:, 2] > 0.3) and np.all(np.abs(cc[:, :2] / cc[:, 2:3]) < 0.25)


def test_hand_is_faster_and_less_regular_than_robot():
    center = np.zeros(3)
    rob = motion.robot(120, center, np.random.default_rng(1))
    hnd = motion.hand(120, center, np.random.default_rng(1))
    step_r = geodesic_angle(rob.obj2cam[1:], rob.obj2cam[:-1])
    step_h = geodesic_angle(hnd.obj2cam[1:], hnd.obj2cam[:-1])
    assert step_h.mean() > 1.3 * step_r.mean()
    assert np.std(np.diff(step_h)) > np.std(np.diff(step_r))


def test_static_keeps_object_still_and_moves_camera():
    traj = motion.static(30, np.array([0.0, 0.0, 0.1]), np.random.default_rng(2), base_z=0.0)
    assert np.allclose(traj.obj2world, traj.obj2world[0])
    eye = traj.cam2world[:, :3, 3]
    assert np.linalg.norm(eye[-1] - eye[0]) > 0.3
    # Every camera looks at the object: its centre projects near the principal point.
    c = traj.obj2cam[:, :3, :3] @ np.array([0.0, 0.0, 0.1]) + traj.obj2cam[:, :3, 3]
    assert np.all(np.abs(c[:, :2] / c[:, 2:3]) < 0.05)


# ------------------------------------------------------------------ noise (no Blender)

def test_kinect_noise_statistics_on_a_plane():
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    z0 = 0.8
    depth = np.full((480, 640), z0, np.float32)
    p = KinectNoise(holes=0.0)
    noisy = apply_kinect_noise(depth, K, np.random.default_rng(0), p)
    valid = noisy > 0
    assert valid.mean() > 0.98  # a fronto-parallel plane: no edges, no grazing angles
    sigma = p.sigma_0 + p.sigma_2 * (z0 - p.z_0) ** 2
    step = z0**2 / (K[0, 0] * p.baseline * p.subpixel)  # disparity step in depth
    expected = np.sqrt(sigma**2 + step**2 / 12)  # Gaussian plus quantisation (Sheppard)
    err = noisy[valid] - z0
    assert abs(err.mean()) < 0.2 * expected
    assert 0.85 * expected < err.std() < 1.15 * expected
    # Quantised: the readings take few distinct values, a disparity step apart.
    levels = np.unique(np.round(K[0, 0] * p.baseline / noisy[valid] * p.subpixel, 6))
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-3)


def test_kinect_noise_drops_edges_grazing_and_holes():
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    depth = np.full((240, 320), 1.5, np.float32)  # a far wall
    depth[60:180, 80:240] = 0.6  # a box face in front of it
    noisy = apply_kinect_noise(depth, K, np.random.default_rng(1), KinectNoise(holes=0.0, sigma_lateral=0.0))
    edge = np.zeros_like(depth, bool)
    edge[59:61, 80:240] = True
    assert (noisy[edge] == 0).mean() > 0.5  # depth edges lose readings
    assert (noisy[90:150, 110:210] == 0).mean() == 0  # flat interiors keep them
    # A ramp whose depth grows 0.03 m per pixel at z ~ 1 m: ~84 degrees between normal and ray.
    u = np.arange(320)
    ramp = depth.copy()
    ramp[200:230] = (1.0 + (u - 160) * 0.03)[None]
    no_edges = KinectNoise(holes=0.0, sigma_lateral=0.0, edge_jump=10.0)
    noisy = apply_kinect_noise(ramp, K, np.random.default_rng(2), no_edges)
    assert (noisy[205:225, 150:170] == 0).mean() > 0.95
    assert (noisy[90:150, 110:210] == 0).mean() == 0
    holes = apply_kinect_noise(depth, K, np.random.default_rng(3), KinectNoise(holes=40.0, sigma_lateral=0.0))
    assert 0.0 < (holes[90:150, 110:210] == 0).mean() < 0.5  # holes punched, most of the face kept


def test_noise_is_seeded():
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    depth = np.random.default_rng(0).uniform(0.5, 1.0, (60, 80)).astype(np.float32)
    a = apply_kinect_noise(depth, K, np.random.default_rng(5))
    b = apply_kinect_noise(depth, K, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
