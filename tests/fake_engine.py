"""A stand-in ``uapose`` engine for the add-on tests (run as ``python fake_engine.py MODE ARGS...``).

MODE: ``good`` / ``old`` / ``newer`` / ``garbage`` / ``fail`` (how ``info`` and ``run`` answer) and
``gated`` (``good``, but ``run`` writes frame i only once the file ``RUN.gates/i`` exists) and ``halfwritten``
(``good``, but ``run`` first leaves a half-written sequence.json until ``RUN.gates/sequence`` exists, as a file
system without atomic renames would show it) and ``brokenjson`` (``good``, but the sequence.json it leaves is
half-written). ``run``
writes the hand-made RUN folder of ``test_addon_data`` frame by frame, in the engine's order (sequence.json,
summary running, then per frame: pose, models, the frames.csv row), and on SIGINT marks the summary
interrupted and exits 130, as ``uapose run`` does. Every argv is appended to ``RUN.argv``.
"""

import json
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import test_addon_data as D  # noqa: E402

mode, args = sys.argv[1], sys.argv[2:]


def opt(name: str) -> str:
    return args[args.index(name) + 1]


def summary(run: Path, status: str, n: int, rebuilds: list) -> None:
    tmp = run / "summary.json.tmp"
    tmp.write_text(json.dumps({"run_format": D.RUN_FORMAT, "status": status, "n_frames": n,
                               "n_frames_total": D.N_FRAMES, "rebuilds": rebuilds, "n_rebuild": len(rebuilds)}))
    tmp.replace(run / "summary.json")


if args[:1] == ["info"]:
    if mode == "old":
        print("usage: uapose [-h] COMMAND ...\nuapose: error: argument COMMAND: invalid choice: 'info' "
              "(choose from 'demo', 'synth', 'run')", file=sys.stderr)
        sys.exit(2)
    if mode == "garbage":
        print("hello")
        sys.exit(0)
    print(json.dumps({"name": "uapose", "version": "9.9.9", "run_format": 3 if mode == "newer" else D.RUN_FORMAT,
                      "python": "3.11.0"}))
    sys.exit(0)

if args[:1] == ["run"]:
    seq, run = Path(opt("--seq")), Path(opt("--out"))
    with open(str(run) + ".argv", "a") as f:
        f.write(json.dumps(args) + "\n")
    if mode == "fail":
        print(f"uapose run: {seq / 'cam_K.txt'}: missing (the 3x3 camera intrinsics)", file=sys.stderr)
        sys.exit(2)
    run.mkdir(parents=True, exist_ok=True)
    text = json.dumps(D.sequence_description(seq))
    if mode == "halfwritten":
        (run / "sequence.json").write_text(text[:len(text) // 2])
        while not (Path(str(run) + ".gates") / "sequence").exists():
            time.sleep(0.01)
    tmp = run / "sequence.json.tmp"  # atomically, as the engine writes it (core/run_folder.py)
    tmp.write_text(text if mode != "brokenjson" else text[:len(text) // 2])
    tmp.replace(run / "sequence.json")
    summary(run, "running", 0, [])
    names = [f"{i:06d}" for i in range(D.N_FRAMES)]
    rebuilds: list = []
    i = 0
    signal.signal(signal.SIGINT, signal.default_int_handler)  # as the real engine (cli/__init__.py)
    try:
        D.write_ply(run / "model" / "initial.ply", D.model_mesh(0))
        for i in range(D.N_FRAMES):
            if mode == "gated":
                gate = Path(str(run) + ".gates") / str(i)
                while not gate.exists():
                    time.sleep(0.01)
            D.write_matrix(run / "poses" / f"{names[i]}.txt", D.est_pose(i))
            if i == D.REBUILD_FRAME:
                name = f"rebuild_001_frame{i:06d}.ply"
                D.write_ply(run / "model" / name, D.model_mesh(1))
                rebuilds.append({"version": 1, "applied_frame": i, "path": f"model/{name}"})
            D.write_row(run / "frames.csv", i)
        i = D.N_FRAMES
    except KeyboardInterrupt:
        summary(run, "interrupted", i, rebuilds)
        print(f"uapose run: interrupted after {i} of {D.N_FRAMES} frames", file=sys.stderr)
        sys.exit(130)
    summary(run, "done", D.N_FRAMES, rebuilds)
    sys.exit(0)

print(f"fake engine: {args[:1]} not faked", file=sys.stderr)
sys.exit(2)
