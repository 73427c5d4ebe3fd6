"""``uapose bench-speed`` on the tiny rasterised sequence: one repeat of each system as its own process; the JSON has
every figure and they are consistent (the parts fit in the whole run, p95 >= median, ratios where the peer ran)."""

import importlib.util
import json

from test_online_e2e import tiny_seq  # noqa: F401  (module fixture: a rasterised 6-frame sequence)

from uapose.cli import main

FAST = ("--sdf-steps 60 --sdf-batch-rays 512 --sdf-mc-resolution 40 --n-views 12 --n-inplane 6 --iters-register 2 "
        "--refine-size 48 --track-size 64 --score-size 48 --max-points 300")


def test_bench_speed_json(tiny_seq, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "speed.json"
    rc = main(["bench-speed", "--seq", str(tiny_seq), "--repeats", "1", "--no-warmup", "--run-args", FAST,
               "--peer-ransac-iterations", "5000", "--runs", str(tmp_path / "runs"), "--json", str(out)])
    assert rc == 0
    d = json.loads(out.read_text())
    peer = importlib.util.find_spec("open3d") is not None
    systems = ["model", "online"] + (["o3d_model"] if peer else [])
    assert sorted(r["system"] for r in d["runs"]) == sorted(systems)
    assert d["machine"]["cores"] >= 1 and len(d["load_average_start"]) == 3
    for r in d["runs"]:
        assert r["n_frames"] == 6 and r["status"] == "done"
        assert r["startup_s"] > 0 and r["register_s"] > 0 and r["peak_rss_mib"] > 50
        assert r["track_p95_ms"] >= r["track_median_ms"] > 0
        # the parts lie inside the whole process
        assert r["wall_s"] >= r["startup_s"] + (r["initial_build_s"] or 0) + r["frames_s"]
        assert r["frames_s"] >= r["register_s"]
    online = next(r for r in d["runs"] if r["system"] == "online")
    assert online["initial_build_s"] > 0
    assert (online["rebuild_median_s"] is None) == (online["n_rebuild"] == 0)
    model = next(r for r in d["runs"] if r["system"] == "model")
    assert model["initial_build_s"] is None and model["n_rebuild"] == 0
    assert set(d["median"]) == set(systems)
    if peer:
        assert d["ratio_to_peer"]["model"]["wall_s"] > 0
    else:
        assert any("open3d" in n for n in d["notes"]) and d["ratio_to_peer"] == {}
    text = capsys.readouterr().out
    assert "whole run (s)" in text and "peak memory (MiB)" in text


def test_commands_of_the_three_systems(tmp_path):
    from uapose.cli.bench_speed import BenchSpeedSettings, command

    s = BenchSpeedSettings(run_args="--sdf-steps 200")
    seq, run, scan = tmp_path / "seq", tmp_path / "run", tmp_path / "seq" / "model" / "scan.obj"
    model = command("model", seq, run, scan, s, {}, 0)
    assert model[1:4] == ["-m", "uapose", "run"] and model[model.index("--model") + 1] == str(scan)
    online = command("online", seq, run, scan, s, {}, 0)
    assert "--model" not in online and online[-2:] == ["--sdf-steps", "200"]
    # the warm-up: 2 frames, and a short initial model (the last --sdf-steps wins)
    warm = command("online", seq, run, scan, s, {}, 2, warmup=True)
    assert warm[warm.index("--max-frames") + 1] == "2" and warm[-2:] == ["--sdf-steps", "20"]
    peer = command("o3d_model", seq, run, scan, s, {"voxel": 0.005}, 0)
    assert peer[1:4] == ["-m", "uapose.cli.bench_speed", "peer"]
