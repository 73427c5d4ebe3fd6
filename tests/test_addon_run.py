"""Running from the add-on: the run job (worker thread and timer steps), the modal operator's
cancel path, and the real ``uapose.generate_sequence`` -> ``uapose.run`` chain on a tiny sequence.

The job tests drive a scripted runner that writes the hand-made RUN folder of ``test_addon_data``
one frame per ``step()``, gated by the test, so what must be in the scene after each frame (and
after a cancel) is known exactly.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import test_addon_data as D  # noqa: E402
from test_addon_data import addon  # noqa: E402,F401  (fixture)

import uapose  # noqa: E402
from uapose.core.run_folder import FramesCsvWriter  # noqa: E402
from uapose.core.sequence import write_pose  # noqa: E402


class ScriptedRunner:
    """Writes frame i of the hand-made run on the i-th ``step()`` (after the gate opens)."""

    def __init__(self, seq: Path, run: Path, gated: bool) -> None:
        self.seq, self.run = seq, run
        self.names = [f"{i:06d}" for i in range(D.N_FRAMES)]
        self.n_frames = D.N_FRAMES
        self.index = 0
        self.gate = threading.Semaphore(0) if gated else None
        self.closed_with = None
        self.csv = None
        self.entered = 0

    def step(self):
        self.entered += 1
        if self.gate is not None:
            assert self.gate.acquire(timeout=20), "test never opened the gate"
        if self.index == 0:
            (self.run / "poses").mkdir(parents=True)
            D.model_mesh(0).save_ply(self.run / "model" / "initial.ply")
            self.csv = FramesCsvWriter(self.run / "frames.csv")
        i = self.index
        if i >= self.n_frames:
            return None
        if i == D.REBUILD_FRAME:
            D.model_mesh(1).save_ply(self.run / "model" / f"rebuild_001_frame{i:06d}.ply")
        write_pose(self.run / "poses" / f"{self.names[i]}.txt", D.est_pose(i))
        r = D.ROWS[i]
        self.csv.write(frame=i, seen_iou=r.seen_iou, uncertainty_rate=r.uncertainty_rate, score=r.score,
                       in_pool=r.in_pool, rebuilt=r.rebuilt, ms=1.0)
        self.index += 1
        return SimpleNamespace(index=i, seen_iou=r.seen_iou)

    def close(self, wait_for_rebuild: bool = True):
        self.closed_with = wait_for_rebuild
        if self.csv is not None:
            self.csv.close()
        D.model_mesh(1 if self.index > D.REBUILD_FRAME else 0).save_ply(self.run / "model" / "final.ply")
        status = "done" if self.index >= self.n_frames else "cancelled"
        (self.run / "summary.json").write_text(json.dumps({"status": status, "n_frames": self.index}))
        return {}


@pytest.fixture
def job_setup(addon, tmp_path):
    from uapose.uapose_addon.job import RunJob

    bpy.ops.wm.read_factory_settings(use_empty=True)
    seq = D.write_sequence(tmp_path / "seq")
    run = tmp_path / "run"
    runners = []

    def make(threaded: bool, gated: bool):
        def factory(on_progress):
            runners.append(ScriptedRunner(seq, run, gated))
            return runners[-1]

        return RunJob(bpy.context.scene, seq, run, factory, threaded=threaded)

    return SimpleNamespace(make=make, seq=seq, run=run, runners=runners)


def _keyed_frames(role: str = "estimate") -> list[int]:
    from bpy_extras import anim_utils

    (obj,) = [o for o in bpy.context.scene.objects if o.get("uapose_role") == role]
    ad = obj.animation_data
    if ad is None or ad.action is None:
        return []
    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    frames = {tuple(sorted(int(k.co[0]) for k in fc.keyframe_points)) for fc in bag.fcurves}
    assert len(frames) == 1, "location and rotation curves disagree"
    return list(frames.pop())


def _models() -> list:
    return sorted((o for o in bpy.context.scene.objects if o.get("uapose_role") == "model"),
                  key=lambda o: o["uapose_model_index"])


def assert_consistent(run: Path, n: int) -> None:
    """Scene == RUN folder: the same n frames keyed, listed and written; every model file shown."""
    on_disk = sorted(int(p.stem) for p in (run / "poses").glob("*.txt"))
    assert on_disk == list(range(n))
    assert _keyed_frames() == on_disk
    pg = bpy.context.scene.uapose
    assert [r.frame for r in pg.frames] == on_disk
    builds = sorted(p.name for p in (run / "model").glob("*.ply") if p.name != "final.ply")
    shown = [o.name for o in _models()]
    assert len(shown) == len(builds)
    (est,) = [o for o in bpy.context.scene.objects if o.get("uapose_role") == "estimate"]
    cam = bpy.context.scene.camera
    for f in on_disk:
        bpy.context.scene.frame_set(f)
        m = lambda M: np.array([[M[i][j] for j in range(4)] for i in range(4)])  # noqa: E731
        T = np.linalg.inv(m(cam.matrix_world) @ np.diag([1.0, -1, -1, 1])) @ m(est.matrix_world)
        np.testing.assert_allclose(T, D.est_pose(f), atol=2e-6)


def _wait_entered(runner, n: int) -> None:
    """Until the worker thread is inside its n-th ``step()`` (blocked on the gate)."""
    import time

    t0 = time.perf_counter()
    while runner.entered < n:
        assert time.perf_counter() - t0 < 20, f"worker never entered step {n}"
        time.sleep(0.002)


def _wait(job, done: int) -> None:
    import time

    t0 = time.perf_counter()
    while job.state.done < done:
        job.poll()
        assert time.perf_counter() - t0 < 20, f"stuck at {job.state.done} frames"
        time.sleep(0.005)


def test_worker_thread_results_flow_in_frame_by_frame(job_setup):
    job = job_setup.make(threaded=True, gated=True)
    job.start()
    runner = job_setup.runners[0]
    assert _keyed_frames() == [] and bpy.context.scene.camera is not None  # scene ready before any frame
    for k in range(1, D.N_FRAMES + 1):
        runner.gate.release()
        _wait(job, k)
        assert _keyed_frames() == list(range(k))
        assert len(_models()) == (1 if k <= D.REBUILD_FRAME else 2)  # the rebuild appears on its frame
        assert bpy.context.scene.uapose.frames[-1].seen_iou == pytest.approx(D.ROWS[k - 1].seen_iou)
    runner.gate.release()  # the step that returns None
    while not job.poll():
        pass
    state = job.finish()
    assert not state.cancelled and state.done == D.N_FRAMES and runner.closed_with is True
    assert_consistent(job_setup.run, D.N_FRAMES)


def test_cancel_keeps_what_was_done(job_setup):
    job = job_setup.make(threaded=True, gated=True)
    job.start()
    runner = job_setup.runners[0]
    for _ in range(3):
        runner.gate.release()
    _wait(job, 3)
    _wait_entered(runner, 4)
    # The worker is now inside step 4, waiting: cancel, let that frame finish, nothing after it.
    job.cancel()
    runner.gate.release()
    while not job.poll():
        pass
    state = job.finish()
    assert state.cancelled and state.done == 4 and runner.closed_with is False
    assert runner.index == 4  # no step after the cancel
    assert_consistent(job_setup.run, 4)
    assert json.loads((job_setup.run / "summary.json").read_text())["status"] == "cancelled"


def test_timer_steps_without_a_thread(job_setup):
    job = job_setup.make(threaded=False, gated=False)
    job.start()
    assert not job.poll() and job.state.done == 1 and _keyed_frames() == [0]
    assert not job.poll() and job.state.done == 2
    job.cancel()
    assert job.poll()
    job.finish()
    assert_consistent(job_setup.run, 2)


class ModalStandIn:
    """The real operator methods bound to a plain object (Blender operators cannot be created
    from Python); ``report`` is recorded."""

    from uapose.uapose_addon.operators import UAPOSE_OT_run as _op

    modal = _op.modal
    cancel = _op.cancel
    _start = _op._start
    _new_job = _op._new_job
    _show = _op._show
    _end = _op._end
    _remove_timer = _op._remove_timer

    def __init__(self, job=None, timer=None) -> None:
        self._job, self._timer, self.reports = job, timer, []

    def report(self, kind, message) -> None:
        self.reports.append((set(kind), message))


def test_modal_operator_escape_cancels_and_cleans_up(job_setup):
    ctx = bpy.context
    pg = ctx.scene.uapose
    job = job_setup.make(threaded=True, gated=True)
    pg.running = True
    job.start()
    wm = ctx.window_manager
    op = ModalStandIn(job, wm.event_timer_add(0.1, window=ctx.window))
    timer = SimpleNamespace(type="TIMER", value="NOTHING")
    runner = job_setup.runners[0]
    assert op.modal(ctx, timer) == {"RUNNING_MODAL"}
    assert op.modal(ctx, SimpleNamespace(type="MOUSEMOVE", value="NOTHING")) == {"PASS_THROUGH"}
    runner.gate.release()
    runner.gate.release()
    while job.state.done < 2:
        assert op.modal(ctx, timer) == {"RUNNING_MODAL"}
    assert pg.progress == pytest.approx(2 / D.N_FRAMES) and "frame 2/5" in pg.status
    _wait_entered(runner, 3)  # the worker is inside the third frame when Esc comes
    op.modal(ctx, SimpleNamespace(type="ESC", value="PRESS"))
    assert job.state.cancelled
    runner.gate.release()  # the frame in progress finishes
    result = None
    for _ in range(2000):
        result = op.modal(ctx, timer)
        if result != {"RUNNING_MODAL"}:
            break
    assert result == {"CANCELLED"} and op._timer is None and not pg.running
    assert "cancelled" in pg.status and op.reports[-1][0] == {"WARNING"}
    assert_consistent(job_setup.run, 3)


def test_run_operator_execute_runs_to_the_end(addon, tmp_path, monkeypatch):
    from uapose.uapose_addon import operators

    made = []

    def factory_for(pg, seq, run):
        def factory(on_progress):
            made.append(ScriptedRunner(seq, run, gated=False))
            return made[-1]

        return factory

    monkeypatch.setattr(operators, "_make_runner_factory", factory_for)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    seq = D.write_sequence(tmp_path / "seq")
    pg = bpy.context.scene.uapose
    pg.sequence_dir, pg.run_dir = str(seq), str(tmp_path / "run")
    assert bpy.ops.uapose.run() == {"FINISHED"}
    assert made[0].closed_with is True and not pg.running and pg.progress == 1.0
    assert pg.status == f"UA-Pose done: {D.N_FRAMES}/{D.N_FRAMES} frames in run"
    assert_consistent(tmp_path / "run", D.N_FRAMES)


def test_run_refuses_a_folder_that_holds_a_run(addon, tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    seq = D.write_sequence(tmp_path / "seq")
    run = D.write_run(tmp_path / "run", [f"{i:06d}" for i in range(D.N_FRAMES)])
    pg = bpy.context.scene.uapose
    pg.sequence_dir, pg.run_dir = str(seq), str(run)
    with pytest.raises(RuntimeError, match="already holds a run"):
        bpy.ops.uapose.run()
    assert not pg.running


# ---------------------------------------------------------------- the real method

@pytest.fixture(scope="module")
def generated(addon, tmp_path_factory):
    """``uapose.generate_sequence``: 3 frames of the bundled mustard bottle, 96 x 72, 2 references."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    pg.gen_out = str(tmp_path_factory.mktemp("gen") / "seq")
    pg.gen_frames, pg.gen_width, pg.gen_height, pg.gen_refs = 3, 96, 72, 2
    pg.gen_distractors, pg.gen_occluder, pg.gen_noise = 0, False, "none"
    assert bpy.ops.uapose.generate_sequence() == {"FINISHED"}
    return Path(pg.sequence_dir)


def test_generate_sequence_writes_and_selects_a_sequence(generated):
    from uapose.core.sequence import Sequence

    s = Sequence(generated)
    assert len(s) == 3 and s.refs is not None and len(s.refs) == 2
    f = s[1]
    assert f.rgb.shape == (72, 96, 3) and f.mask.sum() > 20 and f.pose is not None
    meta = json.loads((generated / "meta.json").read_text())
    assert meta  # the generator's settings
    assert bpy.context.scene.uapose.sequence_dir == str(generated)


def test_run_operator_with_the_real_method(generated, tmp_path, monkeypatch):
    import dataclasses

    from uapose.core.mesh import load_mesh
    from uapose.render.camera import camera_intrinsics
    from uapose.core.sequence import read_K
    from uapose.uapose_addon import operators

    real = operators.method_settings

    def tiny(pg):  # a small SDF so the whole method runs in seconds (the panel's steps are kept)
        s = real(pg)
        s["model"] = dataclasses.replace(s["model"], batch_rays=256, log2_table_size=14, n_eikonal_band=128,
                                         n_eikonal_uniform=64, finest_resolution=32)
        return s

    monkeypatch.setattr(operators, "method_settings", tiny)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ctx = bpy.context
    pg = ctx.scene.uapose
    pg.sequence_dir, pg.run_dir = str(generated), str(tmp_path / "run")
    pg.sdf_steps, pg.mc_resolution = 8, 24
    pg.n_views, pg.n_inplane, pg.iters_register, pg.iters_track = 6, 2, 1, 1
    # What invoke() does, then Blender's timer events: the real method in the worker thread.
    op = ModalStandIn()
    op._job = op._start(ctx, threaded=True)
    op._timer = ctx.window_manager.event_timer_add(0.1, window=ctx.window)
    assert op._job.threaded and pg.running
    timer = SimpleNamespace(type="TIMER", value="NOTHING")
    import time

    t0 = time.perf_counter()
    result = {"RUNNING_MODAL"}
    while result == {"RUNNING_MODAL"}:
        time.sleep(0.02)
        result = op.modal(ctx, timer)
        assert time.perf_counter() - t0 < 240
    assert result == {"FINISHED"}, op.reports
    run = tmp_path / "run"
    posed = sorted(int(p.stem) for p in (run / "poses").glob("*.txt"))  # a frame can end without a pose
    assert 0 in posed and _keyed_frames() == posed
    assert [r.frame for r in pg.frames] == [0, 1, 2]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "done" and summary["settings"]["model"]["steps"] == 8
    models = _models()
    assert models and len(models) == 1 + summary["n_rebuild"]
    final = load_mesh(run / "model" / "final.ply")
    last = models[-1].data
    assert len(last.vertices) == len(final.vertices) and "uncertainty" in last.attributes
    u = np.zeros(len(last.vertices), np.float32)
    last.attributes["uncertainty"].data.foreach_get("value", u)
    np.testing.assert_array_equal(u, final.uncertainty)
    K, w, h = camera_intrinsics(bpy.context.scene, bpy.context.scene.camera)
    np.testing.assert_allclose(K, read_K(generated / "cam_K.txt"), atol=1e-4)
    assert (w, h) == (96, 72) and not pg.running and "done: 3/3" in pg.status
