"""The Blender add-on in background mode (PyPI bpy 5.0.1 on Python 3.11 and 5.3.1 on 3.13): registration,
Load Run, the results scene, the uncertainty toggle, the panels and the engine command line of the settings.

References are independent of the add-on's code: poses and values come from the hand-made
folders of ``test_addon_data``; the camera is checked by projecting with K and comparing with
Blender's own ``world_to_camera_view``; panel calls are checked against the real ``UILayout``
RNA signatures.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import test_addon_data as D  # noqa: E402
from test_addon_data import addon  # noqa: E402,F401  (fixture)

import uapose  # noqa: E402


def _mat(m) -> np.ndarray:
    return np.array([[m[i][j] for j in range(4)] for i in range(4)])


CV_FROM_BLENDER = np.diag([1.0, -1.0, -1.0, 1.0])


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("addon")
    seq = D.write_sequence(root / "seq")
    names = [f"{i:06d}" for i in range(D.N_FRAMES)]
    run = D.write_run(root / "run", names, seq=seq)
    return SimpleNamespace(seq=seq, run=run, names=names, root=root)


@pytest.fixture
def loaded(addon, folders):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    pg.sequence_dir, pg.run_dir = str(folders.seq), str(folders.run)
    assert bpy.ops.uapose.load_run() == {"FINISHED"}
    return bpy.context.scene


def _role(role: str) -> list:
    return sorted((o for o in bpy.context.scene.objects if o.get("uapose_role") == role), key=lambda o: o.name)


def _fcurves(obj):
    from bpy_extras import anim_utils

    ad = obj.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    return list(bag.fcurves)


# ---------------------------------------------------------------- registration

OPERATOR_IDS = ["generate_sequence", "run", "cancel", "load_run", "toggle_uncertainty", "check_engine"]


def _registered_operators() -> list[str]:
    out = []
    for name in OPERATOR_IDS:
        try:
            getattr(bpy.ops.uapose, name).get_rna_type()
            out.append(name)
        except KeyError:
            pass
    return out


def test_register_unregister_twice(addon):
    # (tests/test_layout.py checks, in a fresh interpreter, that registering imports no torch.)
    assert _registered_operators() == OPERATOR_IDS
    for _ in range(2):
        uapose.unregister()
        assert _registered_operators() == [] and not hasattr(bpy.types.Scene, "uapose")
        assert not hasattr(bpy.types, "UAPOSE_PT_main") and not hasattr(bpy.types, "UAPOSE_PG_settings")
        uapose.register()
        assert _registered_operators() == OPERATOR_IDS
        assert hasattr(bpy.types, "UAPOSE_PT_main") and hasattr(bpy.types, "UAPOSE_PT_results")
        assert bpy.context.scene.uapose.t_complete == pytest.approx(0.7)


# ---------------------------------------------------------------- load run: the scene

def test_load_run_keys_one_pose_per_frame(loaded, folders):
    (est,) = _role("estimate")
    curves = _fcurves(est)
    assert {fc.data_path for fc in curves} == {"location", "rotation_quaternion"}
    for fc in curves:
        assert sorted(int(k.co[0]) for k in fc.keyframe_points) == list(range(D.N_FRAMES))
    (cam,) = _role("camera")
    for f in range(D.N_FRAMES):
        loaded.frame_set(f)
        # Object-to-OpenCV-camera from Blender's evaluated matrices vs the pose file's values.
        T = np.linalg.inv(_mat(cam.matrix_world) @ CV_FROM_BLENDER) @ _mat(est.matrix_world)
        np.testing.assert_allclose(T, D.est_pose(f), atol=2e-6)


def test_ground_truth_object_follows_annotated_poses(loaded):
    (gt,) = _role("ground_truth")
    (cam,) = _role("camera")
    (gt_mesh,) = _role("gt_mesh")
    assert gt_mesh.parent == gt and gt_mesh.display_type == "WIRE"
    assert len(gt_mesh.data.vertices) == len(D.sphere(1, 0.04).vertices)  # SEQ/model/gt.ply
    for f in (0, 3):
        loaded.frame_set(f)
        T = np.linalg.inv(_mat(cam.matrix_world) @ CV_FROM_BLENDER) @ _mat(gt.matrix_world)
        np.testing.assert_allclose(T, D.gt_pose(f), atol=2e-6)


def test_camera_matches_cam_K(loaded, folders):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from uapose.uapose_addon.camera import camera_intrinsics

    (cam,) = _role("camera")
    assert loaded.camera == cam
    K_file = np.loadtxt(folders.seq / "cam_K.txt")
    K, w, h = camera_intrinsics(loaded, cam)
    assert (w, h) == (D.W, D.H)
    np.testing.assert_allclose(K, K_file, atol=1e-4)
    # Independent of camera_intrinsics: Blender's own projection of points in front of the camera.
    rng = np.random.default_rng(1)
    cam_world = _mat(cam.matrix_world) @ CV_FROM_BLENDER
    for _ in range(20):
        p_cv = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.15, 0.15), rng.uniform(0.3, 1.0)])
        uv = K_file @ p_cv
        u, v = uv[:2] / uv[2]
        p_world = (cam_world @ np.append(p_cv, 1.0))[:3]
        ndc = world_to_camera_view(loaded, cam, Vector(p_world))
        # Blender: (0, 0) = bottom-left corner of the frame; OpenCV pixel centres on integers.
        u_b, v_b = ndc.x * D.W - 0.5, (1.0 - ndc.y) * D.H - 0.5
        assert abs(u_b - u) < 1e-3 and abs(v_b - v) < 1e-3, (u, v, u_b, v_b)


def test_background_is_the_test_image_sequence(loaded, folders):
    (cam,) = _role("camera")
    assert cam.data.show_background_images
    (bg,) = cam.data.background_images
    img = bg.image
    assert img.source == "SEQUENCE"
    assert Path(bpy.path.abspath(img.filepath)).resolve() == (folders.seq / "rgb" / "000000.png").resolve()
    assert tuple(img.size) == (D.W, D.H)
    for f in range(D.N_FRAMES):
        loaded.frame_set(f)
        assert bg.image_user.frame_current == f  # file number shown at Blender frame f: rgb/00000f.png


def test_models_have_colours_uncertainty_and_frame_visibility(loaded):
    models = _role("model")
    assert len(models) == 2
    expected = [D.model_mesh(0), D.model_mesh(1)]
    (est,) = _role("estimate")
    for obj, m in zip(models, expected):
        me = obj.data
        assert obj.parent == est
        assert len(me.vertices) == len(m.vertices) and len(me.polygons) == len(m.faces)
        co = np.zeros(len(me.vertices) * 3, np.float32)
        me.vertices.foreach_get("co", co)
        np.testing.assert_allclose(co.reshape(-1, 3), m.vertices, atol=1e-6)
        u = np.zeros(len(me.vertices), np.float32)
        me.attributes["uncertainty"].data.foreach_get("value", u)
        np.testing.assert_array_equal(u, m.uncertainty)
        assert me.attributes["uncertainty"].domain == "POINT"
        col = np.zeros(len(me.vertices) * 4, np.float32)
        me.color_attributes["Col"].data.foreach_get("color_srgb", col)
        np.testing.assert_array_equal(np.round(col.reshape(-1, 4)[:, :3] * 255).astype(np.uint8), m.colors)
        me.color_attributes["uncertainty_rgb"].data.foreach_get("color_srgb", col)
        rgb = col.reshape(-1, 4)[:, :3]
        seen = m.uncertainty < 0.5
        assert seen.any() and (~seen).any()
        # Seen: red (R well above G and B); unseen: grey (R = G = B).
        assert np.all(rgb[seen, 0] > rgb[seen, 1] + 0.3) and np.all(np.abs(rgb[seen, 1] - rgb[seen, 2]) < 1e-6)
        assert np.all(np.ptp(rgb[~seen], axis=1) < 1e-6)
    for f in range(D.N_FRAMES):
        loaded.frame_set(f)
        shown = [not o.hide_viewport for o in models]
        assert shown == ([True, False] if f < D.REBUILD_FRAME else [False, True]), (f, shown)
        assert [not o.hide_render for o in models] == shown


def test_frame_rows_reach_the_panel_state(loaded):
    pg = loaded.uapose
    assert len(pg.frames) == D.N_FRAMES
    for f, r in enumerate(D.ROWS):
        row = pg.frame_row(f)
        assert row.frame == f
        assert row.seen_iou == pytest.approx(r.seen_iou, abs=1e-6)
        assert row.uncertainty_rate == pytest.approx(r.uncertainty_rate, abs=1e-6)
        assert row.score == pytest.approx(r.score, abs=1e-6)
        assert row.in_pool == bool(r.in_pool) and row.rebuilt == bool(r.rebuilt)
    assert pg.frame_row(D.N_FRAMES) is None


def test_load_run_twice_replaces_the_results(loaded, folders):
    n_objects = len(bpy.data.objects)
    n_meshes = len(bpy.data.meshes)
    assert bpy.ops.uapose.load_run() == {"FINISHED"}
    assert len(bpy.data.objects) == n_objects and len(bpy.data.meshes) == n_meshes
    assert len(loaded.uapose.frames) == D.N_FRAMES


def test_load_run_partial_run_and_no_ground_truth(addon, folders, tmp_path):
    seq = D.write_sequence(tmp_path / "seq", with_poses=False, with_model=False)
    run = D.write_run(tmp_path / "run", folders.names, n=2,  # stopped after frame 1
                      description=D.sequence_description(seq, with_poses=False, with_model=False))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    pg.sequence_dir, pg.run_dir = str(seq), str(run)
    assert bpy.ops.uapose.load_run() == {"FINISHED"}
    (est,) = _role("estimate")
    for fc in _fcurves(est):
        assert len(fc.keyframe_points) == 2
    assert _role("ground_truth") == [] and len(_role("model")) == 1
    assert bpy.context.scene.frame_end == D.N_FRAMES - 1


def test_load_run_errors_name_the_folder(addon, folders, tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    pg.sequence_dir, pg.run_dir = str(folders.seq), str(tmp_path / "nothing")
    with pytest.raises(RuntimeError, match="nothing"):
        bpy.ops.uapose.load_run()
    assert "not a RUN folder" in pg.status
    pg.sequence_dir = str(tmp_path / "nowhere")
    pg.run_dir = str(folders.run)
    with pytest.raises(RuntimeError, match="nowhere"):
        bpy.ops.uapose.load_run()
    # A RUN without sequence.json whose summary has no format number: format 1, from an older engine.
    old = D.write_run(tmp_path / "old", folders.names)
    (old / "summary.json").write_text('{"status": "done"}')
    pg.sequence_dir, pg.run_dir = "", str(old)
    with pytest.raises(RuntimeError, match="format 1, written by an older engine"):
        bpy.ops.uapose.load_run()
    assert "update the engine" in pg.status and "Traceback" not in pg.status


def test_load_run_finds_a_moved_sequence(addon, folders, tmp_path):
    import shutil

    moved = tmp_path / "moved"
    shutil.copytree(folders.seq, moved)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    pg.sequence_dir, pg.run_dir = str(moved), str(folders.run)
    assert bpy.ops.uapose.load_run() == {"FINISHED"}
    (cam,) = _role("camera")
    (bg,) = cam.data.background_images
    assert Path(bpy.path.abspath(bg.image.filepath)).resolve() == (moved / "rgb" / "000000.png").resolve()


# ---------------------------------------------------------------- the toggle

def _shows(attr: str) -> bool:
    return all(o.data.color_attributes.active_color_name == attr for o in _role("model"))


def test_toggle_uncertainty_switches_colours_and_material(loaded):
    mat = bpy.data.materials["UA-Pose Model"]
    value = mat.node_tree.nodes["Show uncertainty"].outputs[0]
    assert _shows("Col") and value.default_value == 0.0
    assert bpy.ops.uapose.toggle_uncertainty() == {"FINISHED"}
    assert loaded.uapose.show_uncertainty and _shows("uncertainty_rgb") and value.default_value == 1.0
    assert loaded.display.shading.color_type == "VERTEX"
    assert all(o.data.materials[0] == mat for o in _role("model"))
    assert bpy.ops.uapose.toggle_uncertainty() == {"FINISHED"}
    assert not loaded.uapose.show_uncertainty and _shows("Col") and value.default_value == 0.0


def test_ground_truth_visibility_toggle(loaded):
    loaded.uapose.show_ground_truth = False
    assert all(o.hide_viewport for o in _role("ground_truth") + _role("gt_mesh"))
    loaded.uapose.show_ground_truth = True
    assert not any(o.hide_viewport for o in _role("ground_truth") + _role("gt_mesh"))


# ---------------------------------------------------------------- panels

class RecordingLayout:
    """Stands in for ``bpy.types.UILayout``: records calls, and rejects any call or attribute that
    the real UILayout does not have (names, keyword arguments, icons, properties, operators)."""

    _rna = None

    def __init__(self, calls: list) -> None:
        object.__setattr__(self, "calls", calls)

    def __setattr__(self, name, value):
        assert name in bpy.types.UILayout.bl_rna.properties, f"UILayout has no attribute {name!r}"
        object.__setattr__(self, name, value)

    def __getattr__(self, name):
        fn = bpy.types.UILayout.bl_rna.functions.get(name)
        assert fn is not None, f"UILayout has no function {name!r}"
        inputs = [p for p in fn.parameters if not p.is_output]

        def call(*args, **kwargs):
            names = [p.identifier for p in inputs]
            assert len(args) <= len(names), f"{name}: too many positional arguments"
            given = dict(zip(names, args)) | kwargs
            for k in kwargs:
                assert k in names, f"UILayout.{name} has no argument {k!r}"
            for p in inputs:
                if p.is_required:
                    assert p.identifier in given, f"UILayout.{name}: missing {p.identifier!r}"
            if "icon" in given:
                assert given["icon"] in fn.parameters["icon"].enum_items.keys(), f"unknown icon {given['icon']!r}"
            if name == "prop":
                assert given["property"] in given["data"].bl_rna.properties, f"no property {given['property']!r}"
            if name in ("operator", "operator_menu_enum"):
                mod, op = given["operator"].split(".")
                getattr(getattr(bpy.ops, mod), op).get_rna_type()  # KeyError when not registered
            self.calls.append((name, given))
            if name in ("row", "column", "box", "split", "column_flow", "grid_flow"):
                return RecordingLayout(self.calls)
            return SimpleNamespace()

        return call


def _draw(panel_cls, context=None) -> list:
    calls: list = []
    panel_cls.draw(SimpleNamespace(layout=RecordingLayout(calls)), context or bpy.context)
    return calls


def _labels(calls) -> list[str]:
    return [c[1].get("text", "") for c in calls if c[0] == "label"]


def _props(calls) -> list[str]:
    return [c[1]["property"] for c in calls if c[0] == "prop"]


def test_panels_draw_against_real_ui_signatures(loaded):
    from uapose.uapose_addon import panels
    from uapose.uapose_addon.properties import GENERATE_PROPERTIES, METHOD_GROUPS

    for cls in panels.classes:
        assert issubclass(cls, bpy.types.Panel) and cls.bl_space_type == "VIEW_3D" and cls.bl_category == "UA-Pose"
        _draw(cls)
    seq = _draw(panels.UAPOSE_PT_sequence)
    assert {c[1]["operator"] for c in seq if c[0] == "operator"} == {"uapose.run", "uapose.load_run"}
    assert _props(seq)[:3] == ["sequence_dir", "run_dir", "start"]
    method = _props(_draw(panels.UAPOSE_PT_method))
    assert method == [n for _, names in METHOD_GROUPS for n in names] + ["extra_args"]
    gen = _draw(panels.UAPOSE_PT_generate)
    assert set(_props(gen)) == {"gen_source", *GENERATE_PROPERTIES}
    assert [c[1]["operator"] for c in gen if c[0] == "operator"] == ["uapose.generate_sequence"]


def test_results_panel_shows_the_current_frame(loaded):
    from uapose.uapose_addon import panels

    loaded.frame_set(3)
    labels = _labels(_draw(panels.UAPOSE_PT_results))
    assert "Frame 3" in labels
    assert f"Seen IoU: {D.ROWS[3].seen_iou:.3f}" in labels
    assert f"Uncertainty rate: {D.ROWS[3].uncertainty_rate:.3f}" in labels
    assert any(t.startswith("Model: UA-Pose Model 01") for t in labels)  # the rebuild from frame 2 on
    loaded.frame_set(1)
    labels = _labels(_draw(panels.UAPOSE_PT_results))
    assert f"Seen IoU: {D.ROWS[1].seen_iou:.3f}" in labels
    assert any(t.startswith("Model: UA-Pose Model 00") for t in labels)
    loaded.uapose.show_uncertainty = True
    calls = _draw(panels.UAPOSE_PT_results)
    toggle = next(c for c in calls if c[0] == "operator")
    assert toggle[1]["operator"] == "uapose.toggle_uncertainty" and toggle[1]["depress"] is True
    assert "Red = seen, grey = unseen" in _labels(calls)
    loaded.uapose.show_uncertainty = False


def test_main_panel_shows_progress_while_running(loaded):
    from uapose.uapose_addon import panels

    pg = loaded.uapose
    pg.running, pg.progress, pg.status = True, 0.4, "UA-Pose: frame 2/5"
    try:
        calls = _draw(panels.UAPOSE_PT_main)
        (bar,) = [c for c in calls if c[0] == "progress"]
        assert bar[1]["factor"] == pytest.approx(0.4) and bar[1]["text"] == "UA-Pose: frame 2/5"
        assert [c[1]["operator"] for c in calls if c[0] == "operator"] == ["uapose.cancel"]
    finally:
        pg.running = False
    assert not any(c[0] == "progress" for c in _draw(panels.UAPOSE_PT_main))


def test_recording_layout_rejects_what_uilayout_lacks(loaded):
    calls: list = []
    lay = RecordingLayout(calls)
    with pytest.raises(AssertionError):
        lay.prop(loaded.uapose, "no_such_property")
    with pytest.raises(AssertionError):
        lay.label(text="x", icon="NO_SUCH_ICON")
    with pytest.raises(AssertionError):
        lay.no_such_function()
    with pytest.raises(KeyError):
        lay.operator("uapose.no_such_operator")


# ---------------------------------------------------------------- settings that reach the engine

PAPER_DEFAULTS = {"n_views": 42, "n_inplane": 12, "iters_register": 5, "iters_track": 2, "t_u": 0.5, "t_s": 0.5,
                  "pool_max": 30, "t_geo": 10.0, "t_conf": 0.5, "t_complete": 0.7, "k_views": 12, "sdf_steps": 500}
FLAGS = {"sdf_steps": "--sdf-steps", "mc_resolution": "--sdf-mc-resolution"}


def _options(args: list[str]) -> dict:
    """``--flag value`` / ``--switch`` pairs of an argv (a switch maps to True)."""
    out, i = {}, 0
    while i < len(args):
        assert args[i].startswith("--"), args[i]
        if i + 1 < len(args) and not args[i + 1].startswith("--"):
            out[args[i]] = args[i + 1]
            i += 2
        else:
            out[args[i]] = True
            i += 1
    return out


def test_run_command_carries_the_papers_defaults_and_changes(addon, tmp_path):
    # (tests/test_addon_protocol.py parses the same argv with the engine's own parser.)
    from uapose.uapose_addon.commands import run_args
    from uapose.uapose_addon.properties import METHOD_GROUPS

    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    args = run_args(pg, tmp_path / "seq", tmp_path / "run")
    assert args[0] == "run"
    opts = _options(args[1:])
    assert opts["--seq"] == str(tmp_path / "seq") and opts["--out"] == str(tmp_path / "run")
    assert opts["--start"] == "refs" and "--max-frames" not in opts
    for name, value in PAPER_DEFAULTS.items():
        flag = FLAGS.get(name, "--" + name.replace("_", "-"))
        assert float(opts[flag]) == value, name  # "0.5", not float32's 0.4999999
    switches = [n for _, names in METHOD_GROUPS for n in names if isinstance(getattr(pg, n), bool)]
    assert switches and not any(FLAGS.get(n, "--" + n.replace("_", "-")) in opts for n in switches)
    pg.t_complete, pg.k_views, pg.sdf_steps, pg.no_completion, pg.mc_resolution = 0.55, 7, 40, True, 24
    pg.start, pg.max_frames, pg.extra_args = "first_frame", 3, "--sdf-batch-rays 256 --quiet"
    opts = _options(run_args(pg, tmp_path / "seq", tmp_path / "run")[1:])
    assert opts["--t-complete"] == "0.55" and opts["--k-views"] == "7" and opts["--sdf-steps"] == "40"
    assert opts["--no-completion"] is True and opts["--sdf-mc-resolution"] == "24"
    assert opts["--start"] == "first_frame" and opts["--max-frames"] == "3"
    assert opts["--sdf-batch-rays"] == "256" and opts["--quiet"] is True
    pg.start = "model"
    with pytest.raises(ValueError, match="Given mesh"):
        run_args(pg, tmp_path / "seq", tmp_path / "run")


def test_generated_mesh_start_takes_the_reference_image(addon, tmp_path):
    from uapose.uapose_addon.commands import run_args

    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    pg.start = "generated"
    pg.generated_mesh = str(tmp_path / "gen.glb")
    with pytest.raises(ValueError, match="--reference-image"):  # the operators report it in the panel's status
        run_args(pg, tmp_path / "seq", tmp_path / "run")
    pg.reference_image, pg.reference_mask = str(tmp_path / "photo.png"), str(tmp_path / "photo_mask.png")
    args = run_args(pg, tmp_path / "seq", tmp_path / "run")
    i = args.index("--start")
    assert args[i + 1] == "generated"
    for flag, value in (("--generated-mesh", "gen.glb"), ("--reference-image", "photo.png"),
                        ("--reference-mask", "photo_mask.png")):
        assert args[args.index(flag) + 1] == str(tmp_path / value)


def test_user_dir_fallback_outside_an_extension(addon, tmp_path, monkeypatch):
    from uapose.uapose_addon import paths

    assert not paths.is_extension() and paths.ADDON_PACKAGE == "uapose.uapose_addon"
    monkeypatch.setenv("UAPOSE_USER_DIR", str(tmp_path / "u"))
    p = paths.user_dir("runs")
    assert p == tmp_path / "u" / "runs" and p.is_dir()


def test_selected_object_is_exported_in_its_own_frame(addon, tmp_path, monkeypatch):
    from uapose.uapose_addon.operators import _export_active_object

    monkeypatch.setenv("UAPOSE_USER_DIR", str(tmp_path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_cube_add(size=0.1, location=(1.0, 2.0, 3.0), rotation=(0.3, 0.2, 0.1))
    obj = bpy.context.active_object
    obj.name = "Box"
    obj.scale = (1.0, 2.0, 1.0)  # set from a script: matrix_world is stale until an update
    basis = _mat(obj.matrix_basis)
    path = _export_active_object(bpy.context)
    assert path == tmp_path / "meshes" / "Box" / "Box.obj"
    written = np.array([[float(x) for x in ln.split()[1:4]] for ln in path.read_text().splitlines()
                        if ln.startswith("v ")])
    local = np.array([v.co[:] for v in obj.data.vertices]) * np.array([1.0, 2.0, 1.0])
    # The same corners as the object's own (scaled) vertices, not its world placement.
    dist = np.linalg.norm(written[:, None] - local[None], axis=-1)
    assert dist.min(1).max() < 1e-5 and dist.min(0).max() < 1e-5
    np.testing.assert_allclose(_mat(obj.matrix_basis), basis, atol=1e-6)  # placement restored
    assert tuple(obj.scale) == pytest.approx((1.0, 2.0, 1.0))
    assert obj.select_get()
