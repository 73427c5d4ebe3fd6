"""``uapose batch``: many sequences as tasks give the poses a plain ``uapose run`` gives (the sequential reference),
a rerun does no work, a bad sequence is listed as failed without stopping the others, ``--status`` tells."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_online_e2e import tiny_seq  # noqa: F401  (module fixture: a rasterised 6-frame sequence)
from test_run_cli import FAST

from uapose.cli import main
from uapose.core.sequence import read_pose

COMMON = ["--max-frames", "3", *FAST[:-1]]  # with --start model (below): no SDF build, a cheap task
RUN = [*COMMON, "--threads", "2"]  # torch threads per task: those of the reference run below


def _track(seq) -> list[str]:
    mesh = next((seq / "model").iterdir())
    return ["--start", "model", "--model-path", str(mesh), "--track-only"]


def _poses(run):
    return [read_pose(p) for p in sorted((run / "poses").glob("*.txt"))]


@pytest.mark.parametrize("cluster", ["none", pytest.param("local:2", marks=pytest.mark.slow)])
def test_batch_matches_plain_runs_and_rerun_does_nothing(tiny_seq, tmp_path, cluster, capsys):  # noqa: F811
    pytest.importorskip("distributed")
    second = tmp_path / "second"
    shutil.copytree(tiny_seq, second)
    missing = tmp_path / "missing_seq"
    out = tmp_path / "batch"
    assert main(["batch", "--seqs", str(tiny_seq), str(second), str(missing), "--out", str(out), "--cluster", cluster,
                 *RUN, *_track(tiny_seq)]) == 1  # one sequence cannot be read: listed, the others done
    err = capsys.readouterr().err
    assert "1 task(s) failed" in err and "missing_seq" in err
    results = json.loads((out / "results.json").read_text())
    done = [r for r in results["sequences"] if r["state"] == "done"]
    assert len(done) == 2 and results["n_ran"] == 2
    # Reference: the same settings through `uapose run`, one sequence at a time.
    ref = tmp_path / "ref"
    import torch

    torch.set_num_threads(2)
    assert main(["run", "--seq", str(tiny_seq), "--out", str(ref), *COMMON, *_track(tiny_seq), "--quiet"]) == 0
    for r in done:
        got = _poses(Path(r["run_dir"]))
        want = _poses(ref)
        assert len(got) == len(want) == 3
        for a, b in zip(got, want):
            np.testing.assert_allclose(a, b, atol=1e-9)
        assert r["result"]["n_frames"] == 3 and r["result"]["scored"]
    assert (out / "report.md").is_file() and "| second |" in (out / "report.md").read_text()
    # The same command again: nothing runs; the failed one is tried again (and fails again).
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("poses/*.txt")}
    assert main(["batch", "--seqs", str(tiny_seq), str(second), str(missing), "--out", str(out), "--cluster", "none",
                 *RUN, *_track(tiny_seq)]) == 1
    again = json.loads((out / "results.json").read_text())
    assert again["n_ran"] == 0 and again["n_skipped"] == 2
    assert {p: p.stat().st_mtime_ns for p in out.rglob("poses/*.txt")} == mtimes
    capsys.readouterr()
    assert main(["batch", "--out", str(out), "--status"]) == 0
    status = capsys.readouterr().out
    assert "2 of 3 tasks done, 0 running, 1 failed" in status and "missing_seq" in status
