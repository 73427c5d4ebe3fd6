"""Issue 13: one run loop, one RUN-folder contract, every bad input a clear message.

Table-driven: each case prepares its inputs (a tiny closed-form box sequence, changed where the case
says), runs the ``uapose`` command line and checks the exit code, the one-line message on stderr (no
traceback) and that nothing written earlier was lost or left stale. The expectations come from the case
itself (which file was broken, which frames exist), never from the code's own output.

The sequence: 8 frames of the ray-cast box of ``test_pose_scenes`` (320 x 240) turning 12 degrees per
frame, masks, ground-truth poses and the box as SEQ/model/; runs use model-based tracking (``--model``,
no SDF build) with a small hypothesis set, so each run takes about a second.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_pose_scenes import TILTED, box_mesh, make_frame, perturb, pose_at

from uapose.cli import main
from uapose.core.mesh import ObjectMesh
from uapose.core.run_folder import read_frames_csv
from uapose.core.sequence import read_depth, write_K, write_frame

N = 8
FAST = ["--n-views", "12", "--n-inplane", "6", "--iters-register", "3", "--refine-size", "48", "--track-size", "64",
        "--score-size", "48", "--max-points", "400", "--quiet"]


def _poses(n: int) -> list[np.ndarray]:
    T = pose_at(TILTED, [0.0, 0.0, 0.5], [0, 0, 0])
    out = []
    for _ in range(n):
        out.append(T)
        T = perturb(T, np.zeros(3), [0.2, 1.0, 0.1], 12.0, [0.002, -0.001, 0.001])
    return out


def write_box_sequence(root: Path, n: int = N) -> Path:
    frame = None
    for i, T in enumerate(_poses(n)):
        frame = make_frame("box", T, background=0.9)
        write_frame(root, f"{i:06d}", frame)
    write_K(root / "cam_K.txt", frame.K)
    box_mesh().save_ply(root / "model" / "box.ply")
    return root


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = tmp_path_factory.mktemp("contract")
    seq = write_box_sequence(root / "seq")
    short = write_box_sequence(root / "short", 4)
    box_mesh().save_ply(root / "box.ply")
    m = box_mesh()
    ObjectMesh(m.vertices * 1000.0, m.faces, m.colors).save_ply(root / "box_mm.ply")  # the same box in millimetres
    (root / "not_a_mesh.obj").write_text("this is not a mesh\n")
    return {"root": root, "seq": seq, "short": short, "box": root / "box.ply", "box_mm": root / "box_mm.ply"}


@pytest.fixture
def ws(base, tmp_path):
    """A writable copy of the sequences for one case."""
    seq = tmp_path / "seq"
    shutil.copytree(base["seq"], seq)
    return {**base, "seq": seq, "tmp": tmp_path}


def cli(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def run_model(ws, out, *extra, seq=None, capsys=None):
    return cli(capsys, "run", "--seq", seq or ws["seq"], "--out", out, "--model", ws["box"], *FAST, *extra)


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes (to check that nothing was lost or changed)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# ------------------------------------------------------------------------------------------ the RUN contract


def case_rerun_into_a_used_run(ws, capsys):
    run = ws["tmp"] / "run"
    assert run_model(ws, run, capsys=capsys)[0] == 0
    before = snapshot(run)
    code, _, err = run_model(ws, run, seq=ws["short"], capsys=capsys)
    assert code == 2 and "not empty" in one_error_line(err) and "--overwrite" in err and str(run) in err
    assert snapshot(run) == before  # refused: the first run is untouched


def case_overwrite_removes_the_previous_run(ws, capsys):
    run = ws["tmp"] / "run"
    assert run_model(ws, run, capsys=capsys)[0] == 0
    (run / "model" / "rebuild_001_frame000005.ply").write_bytes((run / "model" / "final.ply").read_bytes())
    (run / "masks").mkdir()  # as a tracked-mask run leaves them: this run has given masks and writes none
    (run / "masks" / "000006.png").write_bytes(b"stale")
    (run / "masks.png").write_bytes(b"stale")
    (run / "notes.txt").write_text("mine")
    code, _, _ = run_model(ws, run, "--overwrite", seq=ws["short"], capsys=capsys)
    assert code == 0
    assert not (run / "masks").exists() and not (run / "masks.png").exists()
    # the shorter sequence's 4 frames only: no stale pose of frames 4-7, no stale rebuild; the user's file stays
    assert sorted(p.name for p in (run / "poses").iterdir()) == [f"{i:06d}.txt" for i in range(4)]
    assert not (run / "model" / "rebuild_001_frame000005.ply").exists() and (run / "notes.txt").read_text() == "mine"
    assert json.loads((run / "summary.json").read_text())["seq"] == str(ws["short"])
    code, out, _ = cli(capsys, "eval", "--seq", ws["short"], "--run", run)
    assert code == 0 and "complete: yes" in out


def case_run_inside_the_sequence(ws, capsys):
    before = snapshot(ws["seq"])
    for out in (ws["seq"], ws["seq"] / "results"):
        code, _, err = run_model(ws, out, capsys=capsys)
        assert code == 2 and "inside" in one_error_line(err)
    assert snapshot(ws["seq"]) == before  # SEQ/model/ is still the ground truth


def case_run_path_is_a_file(ws, capsys):
    f = ws["tmp"] / "run.txt"
    f.write_text("x")
    code, _, err = run_model(ws, f, capsys=capsys)
    assert code == 2 and "not a folder" in one_error_line(err) and f.read_text() == "x"


def case_overwrite_refuses_a_folder_that_holds_no_run(ws, capsys):
    d = ws["tmp"] / "docs"
    (d / "model").mkdir(parents=True)
    (d / "model" / "precious.ply").write_text("keep")
    code, _, err = run_model(ws, d, "--overwrite", capsys=capsys)
    assert code == 2 and "not a RUN folder" in one_error_line(err)
    assert (d / "model" / "precious.ply").read_text() == "keep"


def case_resume_without_a_run(ws, capsys):
    code, _, err = run_model(ws, ws["tmp"] / "fresh", "--resume", capsys=capsys)
    assert code == 2 and "nothing to resume" in one_error_line(err)


def case_unwritable_run_folder(ws, capsys, monkeypatch):
    # (as root a chmod'ed folder stays writable, so the OS refusal is simulated)
    def refuse(self, *a, **k):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", refuse)
    code, _, err = run_model(ws, ws["tmp"] / "ro" / "run", capsys=capsys)
    assert code == 2 and "ro" in one_error_line(err) and ("permission denied" in err.lower())


def case_eval_json_is_a_folder(ws, capsys):
    run = ws["tmp"] / "run"
    assert run_model(ws, run, capsys=capsys)[0] == 0
    code, _, err = cli(capsys, "eval", "--seq", ws["seq"], "--run", run, "--json", ws["tmp"])
    assert code == 2 and "is a folder" in one_error_line(err)


def case_eval_of_another_sequence(ws, capsys):
    run = ws["tmp"] / "run"
    assert run_model(ws, run, seq=ws["short"], capsys=capsys)[0] == 0
    code, _, err = cli(capsys, "eval", "--seq", ws["seq"], "--run", run)
    assert code == 2 and "another sequence" in one_error_line(err) and "--force" in err
    code, out, err = cli(capsys, "eval", "--seq", ws["seq"], "--run", run, "--force")
    assert code == 0 and "another sequence" in err
    # the 4 frames of the short sequence are the first 4 of the long one: 4 of 8 poses missing
    assert out.splitlines()[1].split()[:2] == ["8", "4"]


def case_interrupted_run_then_resume(ws, capsys, monkeypatch):
    from uapose.core.pose import PoseEstimator

    full = ws["tmp"] / "full"
    assert run_model(ws, full, capsys=capsys)[0] == 0
    real = PoseEstimator.track

    def ctrl_c_at_5(self, frame, prev):
        if frame.name == "000005":
            raise KeyboardInterrupt
        return real(self, frame, prev)

    run = ws["tmp"] / "run"
    monkeypatch.setattr(PoseEstimator, "track", ctrl_c_at_5)
    code, _, err = run_model(ws, run, capsys=capsys)
    assert code == 130 and "--resume" in err
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["n_frames"] == 5 and "Ctrl-C" in s["error"]
    assert (run / "model" / "final.ply").is_file()  # the model is saved
    assert sorted(p.name for p in (run / "poses").iterdir()) == [f"{i:06d}.txt" for i in range(5)]
    code, out, err = cli(capsys, "eval", "--seq", ws["seq"], "--run", run)
    assert code == 0 and "incomplete" in err and "complete: no" in out
    monkeypatch.setattr(PoseEstimator, "track", real)
    code, _, err = run_model(ws, run, "--sdf-steps", "7", "--resume", capsys=capsys)
    assert code == 2 and "other settings" in one_error_line(err) and "model.steps" in err
    assert run_model(ws, run, "--resume", capsys=capsys)[0] == 0
    assert [r["frame"] for r in read_frames_csv(run)] == list(range(N))
    for i in range(N):
        a, b = np.loadtxt(full / "poses" / f"{i:06d}.txt"), np.loadtxt(run / "poses" / f"{i:06d}.txt")
        np.testing.assert_allclose(b, a, atol=1e-6, err_msg=f"frame {i}")
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "done" and s["complete"] and s["resumed_at"] == [5]


def case_stop_on_a_bad_frame(ws, capsys):
    (ws["seq"] / "rgb" / "000003.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    run = ws["tmp"] / "run"
    code, _, err = run_model(ws, run, "--on-bad-frame", "stop", capsys=capsys)
    assert code == 2 and "000003" in one_error_line(err) and "unreadable" in err
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "failed" and s["n_frames"] == 4 and "000003" in s["error"]
    assert sorted(p.name for p in (run / "poses").iterdir()) == [f"{i:06d}.txt" for i in range(3)]
    assert (run / "model" / "final.ply").is_file()


# ------------------------------------------------------------------------------------------ bad frames


def case_bad_frames_are_recorded_and_skipped(ws, capsys):
    from uapose.core.sequence import read_mask, write_depth, write_mask

    seq = ws["seq"]
    write_mask(seq / "masks" / "000000.png", np.ones((240, 320), bool))       # a mask over the whole image
    write_mask(seq / "masks" / "000002.png", np.zeros((240, 320), bool))      # an empty mask
    d = read_depth(seq / "depth" / "000003.png")
    d[read_mask(seq / "masks" / "000003.png")] = 0
    write_depth(seq / "depth" / "000003.png", d)                              # no depth inside the mask
    (seq / "depth" / "000005.png").write_bytes(b"not a png")                  # a corrupt PNG
    (seq / "annotated_poses" / "000001.txt").write_text("nan nan nan nan\n" * 4)  # NaN ground truth: run never reads it
    run = ws["tmp"] / "run"
    code, _, err = run_model(ws, run, capsys=capsys)
    assert code == 0 and "4 frames could not be used" in err, err
    status = [r["status"] for r in read_frames_csv(run)]
    assert status[0] == "failed:full_mask" and status[2] == "failed:empty_mask"
    assert status[3] == "failed:no_depth" and status[5] == "failed:unreadable"
    assert all(not status[i].startswith("failed") for i in (1, 4, 6, 7)), status
    assert not (run / "poses" / "000000.txt").exists()  # nothing to hold before the first registration
    assert not (run / "poses" / "000005.txt").exists()  # an unreadable frame has no pose
    assert json.loads((run / "summary.json").read_text())["n_failed"] == 4
    code, _, err = cli(capsys, "eval", "--seq", seq, "--run", run)
    assert code == 2 and "000001.txt" in one_error_line(err) and "non-finite" in err  # eval reads ground truth


def case_tiff_depth(ws, capsys):
    p = ws["seq"] / "depth" / "000002.png"
    p.rename(p.with_suffix(".tiff"))
    code, _, err = run_model(ws, ws["tmp"] / "run", capsys=capsys)
    assert code == 2 and "000002.tiff" in one_error_line(err) and "unsupported depth format" in err


# ------------------------------------------------------------------------------------------ units


def _rescale_depth(seq: Path, factor: float) -> None:
    import cv2

    for p in sorted((seq / "depth").glob("*.png")):
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float64)
        cv2.imwrite(str(p), np.clip(np.round(raw * factor), 0, 65535).astype(np.uint16))


@pytest.mark.parametrize("factor, unit, flag", [(0.1, "centimetres", "--depth-scale 0.01"),
                                                (0.001, "metres", "--depth-scale 1")])
def test_depth_in_other_units(ws, capsys, factor, unit, flag):
    _rescale_depth(ws["seq"], factor)  # mm -> cm, mm -> m, as uint16
    code, _, err = run_model(ws, ws["tmp"] / "run", capsys=capsys)
    assert code == 2 and unit in one_error_line(err) and flag in err and "000000.png" in err
    # the explicit flag wins: the same depth with its unit runs (into the same RUN: the refused run did no frame)
    code, _, _ = run_model(ws, ws["tmp"] / "run", *flag.split(), capsys=capsys)
    assert code == 0


def case_depth_ten_times_too_large(ws, capsys):
    _rescale_depth(ws["seq"], 10.0)  # 0.1 mm units: 5 m median, plausible alone, 10x the model
    code, _, err = run_model(ws, ws["tmp"] / "run", capsys=capsys)
    assert code == 2 and "--depth-scale" in one_error_line(err) and "differ by" in err
    assert run_model(ws, ws["tmp"] / "run2", "--depth-scale", "0.0001", capsys=capsys)[0] == 0


def case_mesh_in_millimetres(ws, capsys):
    code, _, err = cli(capsys, "run", "--seq", ws["seq"], "--out", ws["tmp"] / "run", "--model", ws["box_mm"], *FAST)
    assert code == 2 and "millimetres" in one_error_line(err) and "--mesh-scale 0.001" in err
    s = json.loads((ws["tmp"] / "run" / "summary.json").read_text())
    assert s["status"] == "failed" and s["n_frames"] == 0 and "millimetres" in s["error"]  # the summary says why
    code, _, _ = cli(capsys, "run", "--seq", ws["seq"], "--out", ws["tmp"] / "run", "--model", ws["box_mm"],
                     "--mesh-scale", "0.001", *FAST)
    assert code == 0  # a run that stopped before its first frame left nothing to lose: no --overwrite needed


def case_not_a_mesh(ws, capsys):
    bad = ws["root"] / "not_a_mesh.obj"
    code, _, err = cli(capsys, "run", "--seq", ws["seq"], "--out", ws["tmp"] / "run", "--model", bad, *FAST)
    assert code == 2 and "not_a_mesh.obj" in one_error_line(err)


def case_already_handled_sequence_errors(ws, capsys):
    # (these were clear before issue 13; now they also go to stderr with exit 2)
    seq = ws["seq"]
    code, _, err = run_model(ws, ws["tmp"] / "r1", seq=ws["tmp"] / "nope", capsys=capsys)
    assert code == 2 and "nope: not a folder" in one_error_line(err)
    code, _, err = cli(capsys, "run", "--seq", seq, "--out", ws["tmp"] / "r2", *FAST)  # start refs without refs/
    assert code == 2 and "refs: missing" in one_error_line(err)
    (seq / "masks" / "000000.png").unlink()
    code, _, err = run_model(ws, ws["tmp"] / "r3", capsys=capsys)
    assert code == 2 and "000000.png: missing" in one_error_line(err) and "first frame" in err
    (seq / "cam_K.txt").unlink()
    code, _, err = run_model(ws, ws["tmp"] / "r4", capsys=capsys)
    assert code == 2 and "cam_K.txt: missing" in one_error_line(err)


# ------------------------------------------------------------------------------------------ other commands


def case_synth_bad_inputs(ws, capsys):
    out = ws["tmp"] / "synth"
    for argv, words in ((["--mesh", ws["tmp"] / "missing.obj"], ["missing.obj", "not found"]),
                        (["--mesh", ws["box"], "--frames", "0"], ["--frames"]),
                        (["--mesh", ws["root"] / "not_a_mesh.obj"], ["not_a_mesh.obj"]),
                        (["--mesh", ws["box_mm"]], ["millimetres", "--mesh-scale 0.001"])):
        code, _, err = cli(capsys, "synth", "--out", out, *argv, "--quiet")
        line = one_error_line(err)
        assert code == 2 and all(w in line for w in words), (argv, err)
    assert not out.exists() or not any(out.iterdir())


def case_scene_and_bench_errors(ws, capsys):
    code, _, err = cli(capsys, "scene", "--run", ws["tmp"] / "nope", "--out", ws["tmp"] / "sc")
    assert code == 2 and "nope" in one_error_line(err)
    code, _, err = cli(capsys, "bench", "--quick", "--objects", "999_no_such_object", "--out", ws["tmp"] / "b",
                       "--cache", ws["tmp"] / "cache")
    assert code == 2 and "999_no_such_object" in one_error_line(err)


CASES = [v for k, v in sorted(globals().items()) if k.startswith("case_")]


@pytest.mark.parametrize("case", CASES, ids=[c.__name__[5:] for c in CASES])
def test_case(case, ws, capsys, monkeypatch):
    import inspect

    kwargs = {"monkeypatch": monkeypatch} if "monkeypatch" in inspect.signature(case).parameters else {}
    case(ws, capsys, **kwargs)


# ------------------------------------------------------------------------------------------ resume with the full loop


class _DeterministicBuilder:
    """A stand-in SDF build: the box, with the vertices on the side no view has seen marked unseen.

    A vertex counts as seen when its outward direction faces some view's camera, so the model after a
    rebuild depends on exactly which frames (and poses) the rebuild got. ``interrupt_on`` raises
    KeyboardInterrupt in that call (a Ctrl-C in the middle of a rebuild)."""

    def __init__(self, interrupt_on: int | None = None):
        self.calls = 0
        self.interrupt_on = interrupt_on

    def __call__(self, views, progress=None):
        self.calls += 1
        if self.calls == self.interrupt_on:
            raise KeyboardInterrupt
        m = box_mesh()
        v = m.vertices.astype(np.float64)
        n = v / np.linalg.norm(v, axis=1, keepdims=True)
        seen = np.zeros(len(v), bool)
        for f in views:
            cam = -f.pose[:3, :3].T @ f.pose[:3, 3]  # camera centre in the object frame
            seen |= ((cam - v) * n).sum(1) > 0
        return ObjectMesh(m.vertices, m.faces, m.colors, (~seen).astype(np.float32))


def _partial_box(path: Path) -> Path:
    m = box_mesh()
    ObjectMesh(m.vertices, m.faces, m.colors, (m.vertices[:, 0] > -0.01).astype(np.float32)).save_ply(path)
    return path


def test_resume_after_ctrl_c_in_a_rebuild_gives_the_uninterrupted_poses(base, tmp_path):
    from uapose.core.online import OnlineRunner
    from uapose.core.online.settings import OnlineSettings, RunSettings
    from uapose.core.pose import PoseSettings

    model = _partial_box(tmp_path / "partial.ply")
    pose = PoseSettings(n_views=12, n_inplane=6, iters_register=3, refine_size=48, track_size=64, score_size=48,
                        max_points=400)
    settings = RunSettings(OnlineSettings(start="model", model_path=str(model), t_complete=0.9, k_views=3,
                                          pool_max=3), pose, None)

    def runner(run, builder, existing="refuse"):
        return OnlineRunner(base["seq"], run, settings, builder=builder, existing=existing)

    full = runner(tmp_path / "full", _DeterministicBuilder()).run(progress=False)
    assert full["n_rebuild"] >= 2 and full["pool_replaced"] >= 1  # rebuilds, and a full pool that kept changing
    second = full["rebuilds"][1]["trigger_frame"]
    cut = runner(tmp_path / "run", _DeterministicBuilder(interrupt_on=2))
    with pytest.raises(KeyboardInterrupt):
        cut.run(progress=False)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["n_frames"] == second  # stopped in the frame of the 2nd rebuild
    assert (tmp_path / "run" / "model" / "final.ply").is_file()
    done = runner(tmp_path / "run", _DeterministicBuilder(), existing="resume").run(progress=False)
    assert done["status"] == "done" and done["n_rebuild"] == full["n_rebuild"] and done["pool"] == full["pool"]
    assert [b["trigger_frame"] for b in done["rebuilds"]] == [b["trigger_frame"] for b in full["rebuilds"]]
    for i in range(N):
        a = np.loadtxt(tmp_path / "full" / "poses" / f"{i:06d}.txt")
        b = np.loadtxt(tmp_path / "run" / "poses" / f"{i:06d}.txt")
        np.testing.assert_allclose(b, a, atol=1e-6, err_msg=f"frame {i}")
    rows_a, rows_b = read_frames_csv(tmp_path / "full"), read_frames_csv(tmp_path / "run")
    assert [(r["frame"], r["status"], r["in_pool"], r["rebuilt"]) for r in rows_b] == \
        [(r["frame"], r["status"], r["in_pool"], r["rebuilt"]) for r in rows_a]
    assert sorted(p.name for p in (tmp_path / "run" / "model").iterdir()) == \
        sorted(p.name for p in (tmp_path / "full" / "model").iterdir())


# ------------------------------------------------------------------------------------------ units, one by one


def test_reference_depth_against_its_pose():
    from uapose.core.units import UnitsError, check_depth_against_pose

    T = pose_at(TILTED, [0.0, 0.0, 0.5], [0, 0, 0])
    f = make_frame("box", T)
    check_depth_against_pose(f, "d.png", "p.txt")  # consistent: fine
    f.depth = f.depth * 10  # 0.1 mm units read as millimetres: 5 m, plausible alone
    with pytest.raises(UnitsError, match=r"0\.1 mm units; pass --depth-scale 0\.0001"):
        check_depth_against_pose(f, "d.png", "p.txt")


def test_mesh_diameter_limits():
    from uapose.core.units import UnitsError, check_mesh_diameter

    m = box_mesh()  # 0.2 m diagonal
    check_mesh_diameter(m, "box.ply")
    for factor, unit in ((1000.0, "millimetres"), (100.0, "centimetres")):
        with pytest.raises(UnitsError, match=unit):
            check_mesh_diameter(ObjectMesh(m.vertices * factor, m.faces), "box.ply")
    with pytest.raises(UnitsError, match="implausible"):
        check_mesh_diameter(ObjectMesh(m.vertices * 0.01, m.faces), "box.ply")  # 2 mm


def test_refs_start_with_test_depth_in_another_unit(ws):
    from uapose.core.online import OnlineRunner, OnlineSettings
    from uapose.core.units import UnitsError

    seq = ws["seq"]
    for i, T in enumerate(_poses(2)):  # references in millimetres, as SPEC says
        write_frame(seq / "refs", f"{i:06d}", make_frame("box", T, background=0.9), pose_dir="poses")
    write_K(seq / "refs" / "cam_K.txt", make_frame("box", _poses(1)[0]).K)
    _rescale_depth(seq, 10.0)  # ... but the test frames in 0.1 mm units
    for p in (seq / "refs" / "depth").glob("*.png"):  # (_rescale_depth only touched SEQ/depth)
        assert read_depth(p).max() < 1.0
    runner = OnlineRunner(seq, ws["tmp"] / "run", OnlineSettings(), builder=lambda views, progress=None: box_mesh())
    with pytest.raises(UnitsError, match="another unit than refs/depth"):
        runner.run(progress=False)
    s = json.loads((ws["tmp"] / "run" / "summary.json").read_text())
    assert s["status"] == "failed" and "UnitsError" in s["error"]


def test_resumed_frames_csv_from_an_older_version_gets_the_new_columns(tmp_path):
    """A run resumed by a version that writes more columns rewrites the old rows under the new header
    (their new columns empty) instead of appending rows that no longer line up with it."""
    import csv

    from uapose.core.run_folder import FramesCsvWriter

    path = tmp_path / "frames.csv"
    path.write_text("frame,seen_iou\n0,0.9\n1,0.8\n")
    with FramesCsvWriter(path, ("frame", "seen_iou", "relocalized"), append=True) as w:
        w.write(frame=2, seen_iou=0.7, relocalized=1)
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["frame"], r["seen_iou"], r["relocalized"]) for r in rows] == [
        ("0", "0.9", ""), ("1", "0.8", ""), ("2", "0.7", "1")]
    with FramesCsvWriter(path, ("frame", "seen_iou", "relocalized"), append=True) as w:  # same columns: appended
        w.write(frame=3, seen_iou=0.6, relocalized=0)
    assert path.read_text().splitlines()[0] == "frame,seen_iou,relocalized" and len(path.read_text().splitlines()) == 5
