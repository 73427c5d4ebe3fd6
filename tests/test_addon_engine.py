"""The add-on's side of the engine: finding it, checking it (missing, too old, too new, not ours), the
RUN format check, and a run followed frame by frame through the modal operator, Esc interrupting it.

The engine here is ``tests/fake_engine.py`` (the hand-made RUN of ``test_addon_data``, written frame by
frame, gated by the test), so what the scene must hold after each frame and after the interrupt is
known exactly; ``tests/test_addon_live.py`` does the same with the real engine.
"""

from __future__ import annotations

import json
import stat
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import test_addon_data as D  # noqa: E402
from test_addon_data import addon  # noqa: E402,F401  (fixture)

FAKE = Path(__file__).with_name("fake_engine.py")


def fake_engine(folder: Path, mode: str = "good", name: str = "uapose") -> Path:
    """An executable ``uapose`` that runs the fake engine in ``mode`` with this Python."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(f'#!/bin/sh\nexec "{sys.executable}" "{FAKE}" {mode} "$@"\n')
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return path


pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="the fake engine is a POSIX shell script")


# ---------------------------------------------------------------- finding and checking

def test_detect_looks_on_path_then_in_the_usual_places(tmp_path, monkeypatch):
    from uapose.uapose_addon import engine

    on_path = fake_engine(tmp_path / "bin")
    monkeypatch.setenv("PATH", str(tmp_path / "bin"))
    monkeypatch.delenv("UAPOSE_ENGINE", raising=False)
    assert engine.detect() == str(on_path)
    # Not on PATH (a GUI Blender on macOS does not get the shell's PATH): a clone's .venv in the home folder.
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert engine.detect() == ""
    clone = fake_engine(tmp_path / "home" / "UA-Pose-for-Blender" / ".venv" / "bin")
    assert engine.detect() == str(clone)
    # The preference wins over $UAPOSE_ENGINE, which wins over detection.
    monkeypatch.setenv("UAPOSE_ENGINE", str(on_path))
    assert engine.resolve("") == str(on_path)
    assert engine.resolve("/somewhere/uapose") == "/somewhere/uapose"
    python = fake_engine(tmp_path / "env" / "bin", name="python3.11")  # an interpreter: run as python -m uapose
    assert engine.command(str(python)) == [str(python), "-m", "uapose"]


@pytest.mark.parametrize("mode, message", [
    ("old", "too old (it has no 'uapose info'); update the engine"),
    ("newer", "writes RUN format 3, this extension reads format 2: update the UA-Pose extension"),
    ("garbage", "is not the UA-Pose engine"),
])
def test_engine_info_says_what_to_update(tmp_path, mode, message):
    from uapose.uapose_addon import engine

    with pytest.raises(engine.EngineError) as e:
        engine.engine_info(str(fake_engine(tmp_path, mode)))
    assert message in str(e.value)


def test_engine_info_of_a_good_and_a_missing_engine(tmp_path):
    from uapose.uapose_addon import engine

    info = engine.engine_info(str(fake_engine(tmp_path)))
    assert (info.version, info.run_format) == ("9.9.9", 2)
    for missing in ("", str(tmp_path / "nothing" / "uapose")):
        with pytest.raises(engine.EngineError) as e:
            engine.engine_info(missing)
        assert "./dev setup" in str(e.value) and "README" in str(e.value)


def test_operators_report_a_missing_or_old_engine_without_a_traceback(addon, tmp_path, monkeypatch):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    pg.sequence_dir = str(D.write_sequence(tmp_path / "seq"))
    monkeypatch.setenv("UAPOSE_ENGINE", str(tmp_path / "missing" / "uapose"))
    with pytest.raises(RuntimeError, match="install the engine first"):
        bpy.ops.uapose.run()
    assert "Traceback" not in pg.status and not pg.running
    with pytest.raises(RuntimeError, match="install the engine first"):
        bpy.ops.uapose.generate_sequence()
    monkeypatch.setenv("UAPOSE_ENGINE", str(fake_engine(tmp_path / "old", "old")))
    with pytest.raises(RuntimeError, match="too old"):
        bpy.ops.uapose.check_engine()
    assert "update the engine" in pg.status
    monkeypatch.setenv("UAPOSE_ENGINE", str(fake_engine(tmp_path / "good")))
    assert bpy.ops.uapose.check_engine() == {"FINISHED"}
    assert pg.status.startswith("uapose 9.9.9 (RUN format 2")


def test_load_run_refuses_a_newer_run_format(addon, tmp_path):
    seq = D.write_sequence(tmp_path / "seq")
    run = D.write_run(tmp_path / "run", [f"{i:06d}" for i in range(D.N_FRAMES)], seq=seq)
    s = json.loads((run / "summary.json").read_text())
    (run / "summary.json").write_text(json.dumps(dict(s, run_format=3)))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    pg.run_dir = str(run)
    with pytest.raises(RuntimeError, match="format 3, written by a newer engine.*update the UA-Pose extension"):
        bpy.ops.uapose.load_run()


# ---------------------------------------------------------------- a run followed through the modal operator

def _keyed_frames(role: str = "estimate") -> list[int]:
    from bpy_extras import anim_utils

    (obj,) = [o for o in bpy.context.scene.objects if o.get("uapose_role") == role]
    ad = obj.animation_data
    if ad is None or ad.action is None:
        return []
    if hasattr(anim_utils, "action_get_channelbag_for_slot"):
        curves = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves
    else:  # Blender < 4.4
        curves = ad.action.fcurves
    frames = {tuple(sorted(int(k.co[0]) for k in fc.keyframe_points)) for fc in curves}
    assert len(frames) == 1, "location and rotation curves disagree"
    return list(frames.pop())


def _models() -> list:
    return sorted((o for o in bpy.context.scene.objects if o.get("uapose_role") == "model"),
                  key=lambda o: o["uapose_model_index"])


def assert_consistent(run: Path, n: int) -> None:
    """Scene == the hand-made values: the same n frames keyed, listed and written; every model file shown."""
    on_disk = sorted(int(p.stem) for p in (run / "poses").glob("*.txt"))
    assert on_disk == list(range(n))
    assert _keyed_frames() == on_disk
    pg = bpy.context.scene.uapose
    assert [r.frame for r in pg.frames] == on_disk
    assert [round(r.seen_iou, 6) for r in pg.frames] == [D.ROWS[i].seen_iou for i in on_disk]
    builds = sorted(p.name for p in (run / "model").glob("*.ply") if p.name != "final.ply")
    assert len(_models()) == len(builds)
    (est,) = [o for o in bpy.context.scene.objects if o.get("uapose_role") == "estimate"]
    cam = bpy.context.scene.camera
    m = lambda M: np.array([[M[i][j] for j in range(4)] for i in range(4)])  # noqa: E731
    for f in on_disk:
        bpy.context.scene.frame_set(f)
        T = np.linalg.inv(m(cam.matrix_world) @ np.diag([1.0, -1, -1, 1])) @ m(est.matrix_world)
        np.testing.assert_allclose(T, D.est_pose(f), atol=2e-6)


class ModalStandIn:
    """The real operator methods bound to a plain object (Blender operators cannot be created from
    Python); ``report`` is recorded."""

    from uapose.uapose_addon.operators import UAPOSE_OT_run as _op

    modal = _op.modal
    cancel = _op.cancel
    _start = _op._start
    _new_job = _op._new_job
    _show = _op._show
    _end = _op._end
    _finished = _op._finished
    _remove_timer = _op._remove_timer

    def __init__(self) -> None:
        self._job, self._timer, self.reports = None, None, []

    def report(self, kind, message) -> None:
        self.reports.append((set(kind), message))


TIMER = SimpleNamespace(type="TIMER", value="NOTHING")


def _tick_until(op, ctx, condition, what: str, limit: float = 120.0):  # a cold first start under load is slow
    t0 = time.perf_counter()
    result = {"RUNNING_MODAL"}
    while not condition() and result == {"RUNNING_MODAL"}:
        result = op.modal(ctx, TIMER)
        assert time.perf_counter() - t0 < limit, f"stuck waiting for {what}"
        time.sleep(0.01)
    return result


def _settings_on_fake_engine(tmp_path, monkeypatch, mode: str = "good"):
    """An empty scene whose settings point at a written sequence and ``tmp_path / "run"``, the fake engine in ``mode``."""
    monkeypatch.setenv("UAPOSE_ENGINE", str(fake_engine(tmp_path / "bin", mode)))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pg = bpy.context.scene.uapose
    pg.sequence_dir, pg.run_dir = str(D.write_sequence(tmp_path / "seq")), str(tmp_path / "run")
    return pg


def _start_modal(tmp_path, monkeypatch, mode: str):
    """A modal run on the fake engine in ``mode`` (its gates folder made): (op, context, settings, RUN, gates)."""
    pg = _settings_on_fake_engine(tmp_path, monkeypatch, mode)
    ctx = bpy.context
    run = tmp_path / "run"
    gates = Path(str(run) + ".gates")
    gates.mkdir()
    op = ModalStandIn()
    op._job = op._start(ctx)  # what invoke() does before Blender's timer events
    op._job.modal_owner = True
    op._timer = ctx.window_manager.event_timer_add(0.1, window=ctx.window)
    return op, ctx, pg, run, gates


def test_modal_run_shows_each_frame_and_escape_interrupts_the_engine(addon, tmp_path, monkeypatch):
    op, ctx, pg, run, gates = _start_modal(tmp_path, monkeypatch, "gated")
    assert pg.running
    _tick_until(op, ctx, lambda: ctx.scene.camera is not None, "the results scene")
    assert _keyed_frames() == []  # the scene is ready before the first frame
    for k in range(1, 4):
        (gates / str(k - 1)).touch()
        _tick_until(op, ctx, lambda: op._job.state.done == k, f"frame {k}")
        assert _keyed_frames() == list(range(k))
        assert len(_models()) == (1 if k <= D.REBUILD_FRAME else 2)  # the rebuild appears on its frame
        assert pg.frames[-1].seen_iou == pytest.approx(D.ROWS[k - 1].seen_iou)
        assert pg.progress == pytest.approx(k / D.N_FRAMES) and f"frame {k}/{D.N_FRAMES}" in pg.status
    assert op.modal(ctx, SimpleNamespace(type="MOUSEMOVE", value="NOTHING")) == {"PASS_THROUGH"}
    # Esc while the engine waits before frame 4: it is interrupted and says so in its summary.
    assert op.modal(ctx, SimpleNamespace(type="ESC", value="PRESS")) == {"PASS_THROUGH"}
    result = _tick_until(op, ctx, lambda: False, "the engine to stop")
    assert result == {"CANCELLED"} and op._timer is None and not pg.running
    assert json.loads((run / "summary.json").read_text())["status"] == "interrupted"
    assert "cancelled: 3/5" in pg.status and op.reports[-1][0] == {"WARNING"}
    assert_consistent(run, 3)
    (argv,) = [json.loads(ln) for ln in Path(str(run) + ".argv").read_text().splitlines()]
    assert argv[:5] == ["run", "--seq", pg.sequence_dir, "--out", str(run)]


def test_a_half_written_sequence_json_is_waited_for(addon, tmp_path, monkeypatch):
    op, ctx, pg, run, gates = _start_modal(tmp_path, monkeypatch, "halfwritten")
    _tick_until(op, ctx, lambda: (run / "sequence.json").is_file(), "the half-written sequence.json")
    for _ in range(5):  # the engine is still writing it: no error, no scene yet
        assert op.modal(ctx, TIMER) == {"RUNNING_MODAL"}
    assert pg.running and ctx.scene.camera is None and op._job.state.error is None
    (gates / "sequence").touch()
    assert _tick_until(op, ctx, lambda: False, "the engine to finish") == {"FINISHED"}
    assert_consistent(run, D.N_FRAMES)


def test_a_run_that_leaves_no_readable_sequence_json_says_so(addon, tmp_path, monkeypatch):
    pg = _settings_on_fake_engine(tmp_path, monkeypatch, "brokenjson")
    with pytest.raises(RuntimeError, match="sequence.json: missing or unreadable"):
        bpy.ops.uapose.run(wait=True)
    assert not pg.running and bpy.context.scene.camera is None


def test_run_with_wait_blocks_until_the_engine_is_done(addon, tmp_path, monkeypatch):
    pg = _settings_on_fake_engine(tmp_path, monkeypatch)
    assert bpy.ops.uapose.run(wait=True) == {"FINISHED"}
    assert not pg.running and pg.progress == 1.0
    assert pg.status == f"UA-Pose done: {D.N_FRAMES}/{D.N_FRAMES} frames in run"
    assert_consistent(tmp_path / "run", D.N_FRAMES)


def test_a_failing_engine_shows_its_own_message(addon, tmp_path, monkeypatch):
    pg = _settings_on_fake_engine(tmp_path, monkeypatch, "fail")
    with pytest.raises(RuntimeError, match="cam_K.txt: missing"):
        bpy.ops.uapose.run(wait=True)
    assert not pg.running and pg.status.startswith("UA-Pose failed after 0 frames: uapose run:")


def test_run_refuses_a_folder_that_holds_a_run(addon, tmp_path, monkeypatch):
    monkeypatch.setenv("UAPOSE_ENGINE", str(fake_engine(tmp_path / "bin")))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    seq = D.write_sequence(tmp_path / "seq")
    run = D.write_run(tmp_path / "run", [f"{i:06d}" for i in range(D.N_FRAMES)], seq=seq)
    pg = bpy.context.scene.uapose
    pg.sequence_dir, pg.run_dir = str(seq), str(run)
    with pytest.raises(RuntimeError, match="already holds a run"):
        bpy.ops.uapose.run()
    assert not pg.running and not Path(str(run) + ".argv").exists()  # the engine was never started
