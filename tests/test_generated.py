"""The single-image start (SPEC section 6) against independent references.

- the viewpoint search finds the known view of a rendered scan (within 15 deg);
- the rescale recovers a known scale on a synthetic frame rendered from the true-size mesh;
- the 30 % filter drops an augmented view of surface a real frame saw and keeps one of unseen surface;
- T_gen switches at the first frame whose rotation from the first pose exceeds 45 deg (scripted poses);
- bad input: a mesh with no faces, an image without a mask, a mask of another size, a mesh 1000x too large.
"""

import math

import numpy as np
import pytest

from conftest import ycb_mesh_path
from uapose.core.errors import UserError
from uapose.core.mesh import ObjectMesh, load_mesh
from uapose.core.se3 import geodesic_angle, make_transform, so3_exp
from uapose.core.sequence import Frame, write_K, write_frame


def _box(half=(0.04, 0.03, 0.02)) -> ObjectMesh:
    import trimesh

    m = trimesh.creation.box(extents=2 * np.asarray(half)).subdivide().subdivide()
    v = np.asarray(m.vertices)
    colors = np.stack([128 + 127 * np.sign(v[:, 0]), 128 + 127 * np.sign(v[:, 1]), 128 + 127 * np.sign(v[:, 2])], 1)
    return ObjectMesh(v, np.asarray(m.faces), np.clip(colors, 0, 255).astype(np.uint8))


# ------------------------------------------------------------------------------------------ viewpoint


@pytest.mark.parametrize("seed", [0, 1])
def test_viewpoint_search_finds_known_view(seed):
    from uapose.core.generated import find_reference_view
    from uapose.core.raster import get_rasterizer

    mesh = load_mesh(ycb_mesh_path())
    R = so3_exp(np.random.default_rng(seed).normal(size=3))
    K = np.array([[500.0, 0, 159.5], [0, 500.0, 119.5], [0, 0, 1]])
    T = make_transform(R, np.array([0.02, -0.01, 0.6]) - R @ mesh.center)  # a perspective camera, off-centre
    r = get_rasterizer().render(mesh, K, T[None], 240, 320, maps=("rgb",))
    rgb = np.where(r.mask[0][..., None], r.rgb[0], 30).astype(np.uint8)
    vp = find_reference_view(mesh, rgb, r.mask[0])
    assert math.degrees(float(geodesic_angle(vp.rotation, R))) < 15.0


def test_known_view_and_seen_labels():
    from uapose.core.generated import known_view_rotation, reference_uncertainty

    assert np.allclose(known_view_rotation("-z/-y"), np.eye(3))
    R = known_view_rotation("+x/+z")  # camera on +x, object z up in the image: camera z axis = -x
    assert np.allclose(R[2], [-1, 0, 0]) and np.allclose(R[1], [0, 0, -1])
    mesh = _box()
    u = reference_uncertainty(mesh, known_view_rotation("-z/-y"))
    v = mesh.vertices
    front, back = v[:, 2] < -0.0199, v[:, 2] > 0.0199  # the face towards the camera (-z) and the far one
    assert (u[front] == 0).all() and (u[back] == 1).all()


# ------------------------------------------------------------------------------------------ rescale


def _frame_of(mesh: ObjectMesh, T: np.ndarray, size=(120, 160)) -> Frame:
    from uapose.core.raster import get_rasterizer

    h, w = size
    K = np.array([[220.0, 0, (w - 1) / 2], [0, 220.0, (h - 1) / 2], [0, 0, 1]])
    r = get_rasterizer().render(mesh, K, T[None], h, w, maps=("rgb",))
    rgb = np.where(r.mask[0][..., None], r.rgb[0], 40).astype(np.uint8)
    return Frame(rgb, r.depth[0], K, r.mask[0], None, "000000")


def _fast_pose():
    from uapose.core.pose import PoseSettings

    return PoseSettings(n_views=12, n_inplane=6, iters_register=3, refine_size=48, track_size=64, score_size=48,
                        max_points=400, flip_test=False)


def test_coarse_length_is_the_farthest_pair():
    from uapose.core.generated import coarse_length

    # a flat square of depth 0.5 m seen head on: the farthest masked points are the diagonal's ends
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 49.5], [0, 0, 1]])
    mask = np.zeros((100, 100), bool)
    mask[20:60, 30:70] = True
    depth = np.where(mask, 0.5, 0).astype(np.float32)
    L = coarse_length(Frame(np.zeros((100, 100, 3), np.uint8), depth, K, mask, None, "f"))
    assert L == pytest.approx(math.hypot(39, 39) * 0.5 / 100, rel=1e-6)


@pytest.mark.parametrize("wrong", [1.0 / 1.15, 1000.0])
def test_rescale_recovers_known_scale(wrong):
    """The frame shows the true-size box; the mesh given is the box times ``wrong`` (1000: a mesh in millimetres)."""
    from uapose.core.generated import rescale, scaled

    truth = _box()
    R = so3_exp(np.array([0.5, -0.6, 0.3]))
    frame = _frame_of(truth, make_transform(R, np.array([0.0, 0.0, 0.4]) - R @ truth.center))
    given = scaled(truth, wrong)
    res = rescale(given, frame, _fast_pose(), rounds=2)
    assert res.factor * wrong == pytest.approx(1.0, abs=0.05)  # within 5 % of the truth
    assert res.coarse_length < 1.0 and len(res.rounds) == 2


# ------------------------------------------------------------------------------------------ augmented views


def test_augmented_views_render_the_mesh():
    from uapose.core.camera import backproject
    from uapose.core.generated import augmented_views

    mesh = _box()
    views = augmented_views(mesh, n=6, size=64)
    assert len(views) == 6 and all(v.augmented and v.mask.any() for v in views)
    for v in views:  # every depth pixel back-projects onto the box surface
        p = backproject(v.depth, v.K, v.mask)
        x = (p - v.pose[:3, 3]) @ v.pose[:3, :3]  # camera -> object
        assert np.max(np.abs(x), axis=1).max() < 0.0405 and (np.abs(x) > np.array([0.0395, 0.0295, 0.0195])).any(1).mean() > 0.95


def test_overlap_filter_drops_an_already_seen_view():
    from uapose.core.generated import augmented_views, keep_unseen_views
    from uapose.core.se3 import look_at_rotation

    mesh = _box()
    views = augmented_views(mesh, n=24, size=64)
    # a real frame looking at the box from -z: it sees the -z face
    R = look_at_rotation(np.array([[0.0, 0.0, -1.0]]))[0]
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 31.5], [0, 0, 1]])
    T = make_transform(R, np.array([0.0, 0.0, 0.5]))
    real = Frame(np.zeros((64, 64, 3), np.uint8), np.zeros((64, 64), np.float32), K, np.ones((64, 64), bool), T, "r")
    kept, overlap = keep_unseen_views(mesh, views, [real], 0.3)
    dirs = np.stack([-v.pose[:3, :3].T @ v.pose[:3, 3] for v in views])  # camera centres, object frame
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    same = int(np.argmax(-dirs[:, 2]))  # the view closest to the real one
    opposite = int(np.argmax(dirs[:, 2]))
    assert overlap[same] > 0.5 and not any(k is views[same] for k in kept)
    assert overlap[opposite] < 0.15 and any(k is views[opposite] for k in kept)


# ------------------------------------------------------------------------------------------ T_gen in the loop


def _scripted_generated_run(tmp_path, run_name="run", existing="refuse"):
    """A runner over 9 frames turning 10 deg each, with a scripted pose engine (the true poses, seen IoU 0.6)."""
    from types import SimpleNamespace

    from uapose.core.generated import GeneratedSettings, GeneratedStart, augmented_views
    from uapose.core.generated.rescale import RescaleResult
    from uapose.core.online import OnlineRunner, OnlineSettings

    size = 64
    K = np.array([[200.0, 0, (size - 1) / 2], [0, 200.0, (size - 1) / 2], [0, 0, 1]])
    mask = np.zeros((size, size), bool)
    mask[12:52, 12:52] = True
    depth = np.where(mask, 0.5, 0).astype(np.float32)
    seq = tmp_path / "seq"
    degs = [10 * i for i in range(9)]

    def pose(d):
        return make_transform(so3_exp(np.array([0.0, math.radians(d), 0.0])), np.array([0.0, 0.0, 0.5]))

    if not seq.exists():
        seq.mkdir()
        write_K(seq / "cam_K.txt", K)
        for i, d in enumerate(degs):
            write_frame(seq, f"{i:06d}", Frame(np.full((size, size, 3), 90, np.uint8), depth, K, mask, pose(d)))
    mesh = _box()
    mesh.uncertainty = (mesh.vertices[:, 2] > 0).astype(np.float32)
    g = GeneratedSettings(generated_mesh="x.ply", reference_image="x.png", n_augmented=24, augment_size=32)
    views = augmented_views(mesh, n=g.n_augmented, size=g.augment_size)
    gs = GeneratedStart(mesh, pose(0), 0, np.eye(3), RescaleResult(mesh, pose(0), 1.0, 0.1, 0.1, 1.0, 0.9, 0.1, False),
                        views, {"timings": {}})

    class Scripted:
        def __init__(self, m, ps):
            pass

        def _r(self, frame):
            return SimpleNamespace(pose=pose(degs[int(frame.name)]), score=1.0, seen_iou=0.6, uncertainty_rate=0.2,
                                   low_confidence=False, status="ok")

        register = _r

        def track(self, frame, prev):
            return self._r(frame)

        def set_model(self, m):
            pass

    built = []

    def builder(vs, progress=None):
        built.append(vs)
        return mesh

    runner = OnlineRunner(seq, tmp_path / run_name, OnlineSettings(start="generated"), generated_settings=g,
                          generated_start=gs, builder=builder, estimator_factory=Scripted, existing=existing)
    return runner, built, len(degs)


def test_t_gen_switches_at_the_right_frame(tmp_path):
    """Scripted poses turning 10 deg a frame: the first frame past 45 deg from frame 0 is frame 5; no rebuild before."""
    runner, built, n = _scripted_generated_run(tmp_path)
    recs = [runner.step() for _ in range(n)]
    triggered = [r.index for r in recs if r.triggered]
    assert triggered[0] == 5  # 50 deg > 45; seen IoU 0.6 < T_complete would have triggered from frame 1 on
    assert runner.gen_switch_frame == 5
    assert any(getattr(v, "augmented", False) for v in built[0]) and any(not getattr(v, "augmented", False) for v in built[0])
    s = runner.close()
    assert s["start"] == "generated" and s["generated"]["t_gen_switch_frame"] == 5


def test_generated_run_resumes_in_its_phase(tmp_path):
    """Stopped at frame 3 (still tracking with the generated model), resumed: the switch still comes at frame 5,
    with the augmented views rendered again from RUN/model/initial.ply."""
    runner, _, n = _scripted_generated_run(tmp_path)
    for _ in range(3):
        runner.step()
    runner.close(status="interrupted")
    again, built, _ = _scripted_generated_run(tmp_path, existing="resume")
    recs = [again.step() for _ in range(n - 3)]
    assert [r.index for r in recs if r.triggered][0] == 5 and again.gen_switch_frame == 5
    assert sum(getattr(v, "augmented", False) for v in built[0]) >= 1


# ------------------------------------------------------------------------------------------ bad input


def test_mesh_without_faces_is_a_clear_error(tmp_path):
    from uapose.core.generated import load_generated_mesh

    p = tmp_path / "points.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                 "end_header\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(UserError, match="points.ply"):
        load_generated_mesh(p)


def test_reference_mask_checks(tmp_path):
    import cv2

    from uapose.core.generated import load_reference

    img = np.full((40, 50, 3), 230, np.uint8)
    img[10:30, 15:35] = (200, 30, 30)
    cv2.imwrite(str(tmp_path / "img.png"), img[:, :, ::-1])
    rgb, mask, source = load_reference(tmp_path / "img.png")  # plain background: the documented automatic mask
    assert source == "border" and mask[10:30, 15:35].all() and mask.sum() == 400
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((20, 20), np.uint8) + 255)
    with pytest.raises(UserError, match="small.png.*must match"):
        load_reference(tmp_path / "img.png", tmp_path / "small.png")
    cv2.imwrite(str(tmp_path / "flat.png"), np.full((40, 50, 3), 128, np.uint8))
    with pytest.raises(UserError, match="--reference-mask"):  # no object found: asks for a mask
        load_reference(tmp_path / "flat.png")
    rgba = np.concatenate([img, np.zeros((40, 50, 1), np.uint8)], 2)
    rgba[5:15, 5:15, 3] = 255
    cv2.imwrite(str(tmp_path / "rgba.png"), rgba[:, :, [2, 1, 0, 3]])
    _, mask, source = load_reference(tmp_path / "rgba.png")
    assert source == "alpha" and mask.sum() == 100


def test_inflation_generator_lifts_a_disc_to_a_ball():
    from uapose.core.generated import InflationGenerator

    size = 120
    yy, xx = np.mgrid[:size, :size]
    mask = (xx - 59.5) ** 2 + (yy - 59.5) ** 2 <= 40 ** 2
    rgb = np.zeros((size, size, 3), np.uint8)
    rgb[..., 0] = np.where(xx < 60, 255, 0)
    m = InflationGenerator().generate(rgb, mask)
    assert m.is_watertight
    ext = m.vertices.max(0) - m.vertices.min(0)
    assert ext[0] == pytest.approx(80 / size, rel=0.06) and ext[2] == pytest.approx(ext[0], rel=0.1)  # as deep as wide
    c = m.metadata["vertex_colors"]
    left = m.vertices[:, 0] < 0.4
    assert c[left, 0].mean() > 200 and c[~left & (m.vertices[:, 0] > 0.6), 0].mean() < 50  # the image is the texture


def test_cli_start_generated_needs_its_files():
    import argparse

    from uapose.cli import run as run_cli

    p = argparse.ArgumentParser()
    run_cli.add_arguments(p)
    args = p.parse_args(["--seq", "S", "--out", "R", "--start", "generated", "--generated-mesh", "m.glb"])
    with pytest.raises(UserError, match="--reference-image"):
        run_cli.settings_from_args(args)


# ------------------------------------------------------------------------------------------ end to end


def test_run_generated_end_to_end(tmp_path):
    """``uapose run --start generated`` on a tiny rendered sequence, the generated mesh 1000x too large and in
    another frame: the run finishes, sizes the mesh, switches at T_gen and builds from real + augmented views."""
    import json

    from test_online_e2e import _render_sequence
    from uapose.cli import main
    from uapose.core.assets import demo_mesh
    from uapose.core.evaluation import evaluate_run
    from uapose.core.generated import point_diameter
    from uapose.core.generated.simulate import SimulatedSettings, simulate_generated
    from uapose.core.sequence import read_pose

    mesh = load_mesh(demo_mesh())
    seq = tmp_path / "seq"
    _render_sequence(seq, mesh, ref_degs=(-20,), frame_degs=[12 * i for i in range(7)])
    T_ref = read_pose(seq / "refs" / "poses" / "000000.txt")
    cam = -T_ref[:3, :3].T @ T_ref[:3, 3]
    sim = simulate_generated(mesh, cam - mesh.center, SimulatedSettings(seed=3, faces=1500, bulges=0))
    gen = ObjectMesh(sim.mesh.vertices * 1000.0, sim.mesh.faces, sim.mesh.colors)  # "millimetres" of a unit cube
    gen.save_ply(tmp_path / "gen.ply")
    run = tmp_path / "run"
    rc = main(["run", "--seq", str(seq), "--out", str(run), "--quiet", "--start", "generated",
               "--generated-mesh", str(tmp_path / "gen.ply"), "--reference-image", str(seq / "refs" / "rgb" / "000000.png"),
               "--reference-mask", str(seq / "refs" / "masks" / "000000.png"), "--rescale-rounds", "1",
               "--rescale-scales", "5", "--rescale-inplane", "8", "--n-augmented", "8", "--augment-size", "48",
               "--sdf-steps", "60", "--sdf-batch-rays", "512", "--sdf-mc-resolution", "40",
               "--n-views", "12", "--n-inplane", "6", "--iters-register", "3", "--refine-size", "48",
               "--track-size", "64", "--score-size", "48", "--max-points", "400"])
    assert rc == 0
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "done" and s["start"] == "generated"
    g = s["generated"]
    assert g["t_gen_switch_frame"] == 4  # 48 deg from frame 0 > 45
    assert s["n_rebuild"] >= 1 and g["augmented_per_build"][0]["kept"] >= 1
    size_err = point_diameter(load_mesh(run / "model" / "initial.ply").vertices) / point_diameter(mesh.vertices) - 1
    assert abs(size_err) < 0.1  # the 1000x mesh was sized to the object
    ev = evaluate_run(seq, run)
    assert ev["aligned"] and ev["adds_auc"] > 50
