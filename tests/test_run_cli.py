"""``uapose run`` drives the online loop from the command line (flags reach the settings)."""

import json

from test_online_e2e import tiny_seq  # noqa: F401  (module fixture: a rasterised 6-frame sequence)

from uapose.cli import main
from uapose.core.evaluation import evaluate_run

FAST = ["--sdf-steps", "60", "--sdf-batch-rays", "1024", "--sdf-mc-resolution", "48", "--n-views", "12",
        "--n-inplane", "6", "--iters-register", "3", "--refine-size", "48", "--track-size", "64",
        "--score-size", "48", "--max-points", "400", "--quiet"]


def test_first_frame_start_from_the_command_line(tiny_seq, tmp_path):  # noqa: F811
    run = tmp_path / "run"
    assert main(["run", "--seq", str(tiny_seq), "--out", str(run), "--first-frame", "--max-frames", "3",
                 "--k-views", "5", *FAST]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["start"] == "first_frame" and summary["n_frames"] == 3
    assert summary["settings"]["online"]["k_views"] == 5 and summary["settings"]["model"]["steps"] == 60
    assert summary["settings"]["pose"]["n_views"] == 12
    assert sorted(p.name for p in (run / "poses").iterdir()) == ["000000.txt", "000001.txt", "000002.txt"]
    ev = evaluate_run(tiny_seq, run)  # aligned through frame 0 because the run says first_frame
    assert ev["aligned"] and ev["per_frame"][0]["add_m"] < 1e-6
    # 6 frames of the sequence, 3 processed: the other 3 count as failures, not skipped.
    assert ev["n_frames"] == 6 and ev["n_missing"] == 3


def test_bad_sequence_is_a_clear_error(tmp_path, capsys):
    assert main(["run", "--seq", str(tmp_path / "nope"), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    assert "nope: not a folder" in capsys.readouterr().err


def test_the_command_runs_blas_and_opencv_on_one_thread_unless_told_otherwise():
    """``uapose`` sets numpy's BLAS and OpenCV to one thread before either is imported (docs/speed.md);
    a user's own setting wins."""
    import os
    import subprocess
    import sys

    probe = "import uapose.cli, cv2, os; print(cv2.getNumThreads(), os.environ['OPENBLAS_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if k not in ("OPENCV_FOR_THREADS_NUM", "OPENBLAS_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "1"]
    env["OPENCV_FOR_THREADS_NUM"] = "2"
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split()[0] == "2"


def test_the_command_ends_at_once_but_keeps_its_output_its_exit_code_and_its_workers(tmp_path):
    """``console_main`` skips Python's teardown (docs/speed.md): piped output must still arrive in full, the
    exit code must be the command's, and a worker thread still running must finish first."""
    import os
    import subprocess
    import sys

    buffered = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # stdout to a pipe: block-buffered
    out = subprocess.run([sys.executable, "-m", "uapose", "info", "--json"], capture_output=True, text=True,
                         env=buffered)
    assert out.returncode == 0 and json.loads(out.stdout)["name"] == "uapose"
    out = subprocess.run([sys.executable, "-m", "uapose", "run", "--seq", str(tmp_path / "nope"), "--out",
                          str(tmp_path / "run"), "--quiet"], capture_output=True, text=True)
    assert out.returncode == 2 and "nope: not a folder" in out.stderr
    flag = tmp_path / "late.txt"
    probe = ("import sys, threading, time, uapose.cli as c\n"
             "def late():\n    time.sleep(0.3); open(sys.argv[1], 'w').write('finished')\n"
             "def main():\n    threading.Thread(target=late).start(); return 3\n"
             "c.main = main\nc.console_main()\n")
    out = subprocess.run([sys.executable, "-c", probe, str(flag)], capture_output=True, text=True)
    assert out.returncode == 3 and flag.read_text() == "finished"
