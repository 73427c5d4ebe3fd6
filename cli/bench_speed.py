"""``uapose bench-speed [--json OUT]``: whole runs side by side, ours against the Open3D model peer.

One synthetic sequence (default: 120 frames, 640x480, the mustard bottle, ``robot`` motion, rendered once with
``uapose synth`` and cached like the development suite's, ``cli/bench.py``), and three systems, each run as a
separate process, in alternation, ``--repeats`` times:

- ``model``: ``uapose run --model <the sequence's full scan>`` (model-based tracking);
- ``online``: ``uapose run`` from the 2 posed references (initial model, tracking, online completion);
- ``o3d_model``: the Open3D peer (``core/peers.py``: FPFH + RANSAC, point-to-plane ICP) with the same scan;
  skipped with a note when open3d is not installed.

Per run, from the run's own records (``RUN/frames.csv``, ``RUN/summary.json``) and the process's resource use:

- ``startup_s``: from starting the process to the first frame's work, less the initial model build;
- ``initial_build_s``: the online run's model from the references;
- ``register_s``: frame 0 (load, registration, writing; the ``ms`` column);
- ``track_median_ms`` / ``track_p95_ms``: the later frames (``ms``: everything a frame costs but a rebuild);
- ``rebuild_median_s``, ``n_rebuild``: the online run's synchronous rebuilds;
- ``frames_s``: all frames and rebuilds summed; ``wall_s``: the whole process; ``peak_rss_mib``: its peak
  resident memory (``wait4``'s ``ru_maxrss``).

Reported: the medians over the repeats per system, our/peer ratios, the machine and its load average
(``docs/speed.md``). A short untimed run of each system first (``--warmup``; 2 frames, the online one with a 20-step initial model) fills
the numba and file caches.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

SYSTEMS = ("model", "online", "o3d_model")
LABELS = {"model": "ours: run --model", "online": "ours: online (2 refs)", "o3d_model": "Open3D peer (model)"}
PACKAGE = __name__.rsplit(".", 2)[0]
"""The top-level package (``uapose``): what the child processes run with ``python -m``."""

METRICS = (  # (key, label, unit scale for the table, format)
    ("startup_s", "start-up (s)", 1.0, ".2f"),
    ("initial_build_s", "initial model (s)", 1.0, ".1f"),
    ("register_s", "registration, frame 0 (s)", 1.0, ".2f"),
    ("track_median_ms", "tracked frame, median (ms)", 1.0, ".1f"),
    ("track_p95_ms", "tracked frame, p95 (ms)", 1.0, ".1f"),
    ("rebuild_median_s", "rebuild, median (s)", 1.0, ".1f"),
    ("n_rebuild", "rebuilds", 1.0, ".0f"),
    ("wall_s", "whole run (s)", 1.0, ".1f"),
    ("peak_rss_mib", "peak memory (MiB)", 1.0, ".0f"),
)


@dataclass
class BenchSpeedSettings:
    """What ``bench-speed`` runs and how often."""

    frames: int = field(default=120, metadata={"help": "frames of the rendered sequence"})
    width: int = field(default=640, metadata={"help": "image width of the rendered sequence"})
    height: int = field(default=480, metadata={"help": "image height of the rendered sequence"})
    object: str = field(default="006_mustard_bottle", metadata={"help": "YCB scan of the rendered sequence"})
    motion: str = field(default="robot", metadata={"help": "motion of the rendered sequence (robot, hand, static)"})
    seq: str = field(default="", metadata={
        "help": "time on this sequence folder instead (SPEC layout with model/ and refs/); nothing is rendered"})
    repeats: int = field(default=3, metadata={"help": "timed runs of each system, in alternation"})
    systems: list[str] = field(default_factory=lambda: list(SYSTEMS), metadata={
        "help": "systems to time: model (run --model), online (run from 2 references), o3d_model (the Open3D peer)"})
    warmup: bool = field(default=True, metadata={
        "help": "one untimed 2-frame run of each system first (compiles or loads the numba caches, warms the file cache)"})
    run_args: str = field(default="", metadata={
        "help": "extra arguments of both our runs, one string (e.g. '--sdf-steps 200')"})
    max_frames: int = field(default=0, metadata={"help": "every run processes at most this many frames (0 = all)"})
    cache: str = field(default="", metadata={"help": "sequence cache (default: <repo>/.cache/bench, shared with bench)"})
    runs: str = field(default="", metadata={"help": "keep the RUN folders here (default: a temporary folder, removed)"})


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core.peers import PeerSettings
    from ._settings import add_dataclass_arguments

    add_dataclass_arguments(p, BenchSpeedSettings)
    add_dataclass_arguments(p, PeerSettings, prefix="peer-")
    p.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")


# ------------------------------------------------------------------------------------------ the sequence


def bench_sequence(s: BenchSpeedSettings) -> Path:
    """``--seq``, or the rendered sequence (cached under the suite's content key, seed as in the suite)."""
    if s.seq:
        return Path(s.seq)
    from ..core.assets import REPO_ROOT, ycb_mesh
    from .bench import BenchSettings, ensure_sequence, suite

    spec = suite([s.object], [s.motion])[0]
    bench = BenchSettings(frames=s.frames, width=s.width, height=s.height)
    cache = Path(s.cache) if s.cache else REPO_ROOT / ".cache" / "bench"
    args = (ycb_mesh(spec.obj), spec.motion, spec.seed, bench, cache.resolve(), spec.name)
    # Rendered in a child process: Linux keeps the parent's peak RSS at fork in every child's ru_maxrss, so a
    # parent grown by Blender (about 1 GiB) would be every timed run's "peak memory".
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(ensure_sequence, *args).result()


# ------------------------------------------------------------------------------------------ one run


WARMUP_SDF_STEPS = 20
"""The online warm-up's initial model: a few steps compile and load the same kernels as 500."""


def command(system: str, seq: Path, run_dir: Path, model: Path | None, s: BenchSpeedSettings, peer: dict,
            max_frames: int, warmup: bool = False) -> list[str]:
    """The child process's command line (``warmup``: the short untimed run)."""
    py = [sys.executable]
    if system == "o3d_model":
        return py + ["-m", f"{PACKAGE}.cli.bench_speed", "peer", str(seq), str(run_dir), json.dumps(peer),
                     str(max_frames)]
    cmd = py + ["-m", PACKAGE, "run", "--seq", str(seq), "--out", str(run_dir), "--overwrite", "--quiet"]
    if system == "model":
        cmd += ["--model", str(model)]
    if max_frames:
        cmd += ["--max-frames", str(max_frames)]
    cmd += shlex.split(s.run_args)
    if warmup and system == "online":
        cmd += ["--sdf-steps", str(WARMUP_SDF_STEPS)]  # the last --sdf-steps wins
    return cmd


def timed_process(cmd: list[str]) -> tuple[float, float, int, float, str]:
    """Run ``cmd``: (start time.time(), wall seconds, exit code, peak RSS in MiB, stderr tail)."""
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    err = tempfile.TemporaryFile()
    t0 = time.time()
    p0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env)
    if hasattr(os, "wait4"):
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        # Linux: KiB; macOS: bytes
        rss = usage.ru_maxrss / (1 << 20) if sys.platform == "darwin" else usage.ru_maxrss / 1024
    else:  # pragma: no cover - Windows
        proc.wait()
        rss = float("nan")
    wall = time.perf_counter() - p0
    err.seek(0)
    tail = err.read().decode(errors="replace")[-2000:]
    err.close()
    return t0, wall, int(proc.returncode), float(rss), tail


def _f(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _median(xs: list[float]) -> float | None:
    import numpy as np

    xs = [x for x in xs if x == x]
    return float(np.median(xs)) if xs else None


def _p95(xs: list[float]) -> float | None:
    import numpy as np

    xs = [x for x in xs if x == x]
    return float(np.percentile(xs, 95)) if xs else None


def run_figures(system: str, run_dir: Path, t_launch: float, wall: float, rss: float) -> dict:
    """The figures of one finished run from its frames.csv and summary.json (see the module docstring)."""
    from ..core.run_folder import read_frames_csv, read_summary

    summary = read_summary(run_dir)
    rows = read_frames_csv(run_dir)
    t = summary.get("timings") or {}
    ms = [_f(r.get("ms")) for r in rows]
    rebuild_ms = [_f(r.get("rebuild_ms")) for r in rows if _f(r.get("rebuild_ms")) > 0]
    build = t.get("initial_build_s") or 0.0
    first = t.get("first_frame_unix")
    track = ms[1:]
    if system == "o3d_model":  # the peer's re-registrations are not tracked frames
        track = [m for r, m in zip(rows[1:], ms[1:]) if str(r.get("registered", "0")) in ("0", "0.0")]
    return {
        "system": system,
        "n_frames": len(rows),
        "startup_s": (first - t_launch - build) if first is not None else None,
        "initial_build_s": t.get("initial_build_s"),
        "register_s": ms[0] / 1000.0 if ms else None,
        "register_pose_ms": t.get("register_ms"),
        "track_median_ms": _median(track),
        "track_p95_ms": _p95(track),
        "rebuild_median_s": (_median(rebuild_ms) or 0.0) / 1000.0 if rebuild_ms else None,
        "n_rebuild": summary.get("n_rebuild", 0),
        "frames_s": (sum(m for m in ms if m == m) + sum(rebuild_ms)) / 1000.0,
        "wall_s": wall,
        "peak_rss_mib": rss,
        "status": summary.get("status"),
    }


def machine_info() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": cpu, "cores": cores, "platform": platform.platform(), "python": platform.python_version()}


def load_average() -> list[float] | None:
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


# ------------------------------------------------------------------------------------------ aggregate


def aggregate(runs: list[dict], systems: list[str]) -> dict:
    """{system: {metric: median over its runs}} and the our/peer ratios {system: {metric: ratio}}."""
    med: dict = {}
    for sy in systems:
        rs = [r for r in runs if r["system"] == sy]
        if rs:
            med[sy] = {k: _median([r[k] for r in rs if r.get(k) is not None]) for k, *_ in METRICS + (("frames_s",),)}
            med[sy]["n_runs"] = len(rs)
    ratios: dict = {}
    peer = med.get("o3d_model")
    for sy in ("model", "online"):
        if sy in med and peer:
            ratios[sy] = {k: (med[sy][k] / peer[k]) if med[sy].get(k) and peer.get(k) else None
                          for k in ("startup_s", "register_s", "track_median_ms", "track_p95_ms", "wall_s", "peak_rss_mib")}
    return {"median": med, "ratio_to_peer": ratios}


def table(agg: dict, systems: list[str]) -> str:
    med, ratios = agg["median"], agg["ratio_to_peer"]
    shown = [sy for sy in systems if sy in med]
    rcols = [sy for sy in ("model", "online") if sy in ratios]
    head = ["step"] + [LABELS[sy] for sy in shown] + [f"{sy} / peer" for sy in rcols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, label, _, fmt in METRICS:
        cells = [label]
        for sy in shown:
            v = med[sy].get(key)
            cells.append("-" if v is None else format(v, fmt))
        for sy in rcols:
            v = ratios[sy].get(key)
            cells.append("-" if v is None else f"{v:.2f}x")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------ CLI


def run(args: argparse.Namespace) -> int:
    import importlib.util
    import shutil

    from ..core.datasets import open_sequence
    from ..core.errors import UserError
    from ..core.peers import PeerSettings
    from ._settings import dataclass_from_args

    s = dataclass_from_args(BenchSpeedSettings, args)
    peer = asdict(dataclass_from_args(PeerSettings, args, prefix="peer-"))
    unknown = [x for x in s.systems if x not in SYSTEMS]
    if unknown:
        raise UserError(f"--systems: unknown {unknown}; choose from {list(SYSTEMS)}")
    if s.repeats < 1:
        raise UserError("--repeats: must be >= 1")
    systems = [x for x in SYSTEMS if x in s.systems]
    notes = []
    if "o3d_model" in systems and importlib.util.find_spec("open3d") is None:
        systems.remove("o3d_model")
        notes.append("o3d_model skipped: open3d is not installed (pip install 'uapose[peers]'); no ratios")
        print(f"bench-speed: {notes[-1]}", flush=True)
    seq = bench_sequence(s)
    sq = open_sequence(seq)
    model = sq.model_path
    if model is None and ("model" in systems or "o3d_model" in systems):
        raise UserError(f"{seq / 'model'}: missing (run --model and the peer track the full scan)")
    runs_root = Path(s.runs) if s.runs else Path(tempfile.mkdtemp(prefix="uapose-bench-speed-"))
    runs_root.mkdir(parents=True, exist_ok=True)
    out = {"settings": asdict(s), "peer_settings": peer, "sequence": str(seq), "n_frames_sequence": len(sq),
           "machine": machine_info(), "load_average_start": load_average(), "notes": notes, "runs": []}
    print(f"bench-speed: {seq} ({len(sq)} frames), systems {', '.join(systems)}, {s.repeats} repeats; "
          f"load average {out['load_average_start']}", flush=True)
    try:
        if s.warmup:
            for sy in systems:
                d = runs_root / f"warmup-{sy}"
                _, wall, rc, _, tail = timed_process(command(sy, seq, d, model, s, peer, 2, warmup=True))
                if rc != 0:
                    raise RuntimeError(f"bench-speed: the warm-up run of {sy} failed (exit {rc}):\n{tail}")
                print(f"bench-speed: warm-up {sy}: {wall:.1f} s", flush=True)
        for rep in range(s.repeats):
            for sy in systems:
                d = runs_root / f"{sy}-{rep}"
                load = load_average()
                t0, wall, rc, rss, tail = timed_process(command(sy, seq, d, model, s, peer, s.max_frames))
                if rc != 0:
                    raise RuntimeError(f"bench-speed: {sy} run {rep + 1} failed (exit {rc}):\n{tail}")
                fig = {**run_figures(sy, d, t0, wall, rss), "repeat": rep, "load_average": load}
                out["runs"].append(fig)
                print(f"bench-speed: {sy} run {rep + 1}/{s.repeats}: whole {wall:.1f} s, start-up "
                      f"{_fmt(fig['startup_s'], '.2f')} s, frame 0 {_fmt(fig['register_s'], '.2f')} s, "
                      f"median frame {_fmt(fig['track_median_ms'], '.1f')} ms, {rss:.0f} MiB", flush=True)
                if args.json is not None:
                    _write(args.json, out, systems)
    finally:
        if not s.runs:
            shutil.rmtree(runs_root, ignore_errors=True)
    out["load_average_end"] = load_average()
    agg = _write(args.json, out, systems) if args.json is not None else aggregate(out["runs"], systems)
    print()
    print(table(agg, systems))
    print(f"\nload average: start {out['load_average_start']}, end {out['load_average_end']}; "
          f"{out['machine']['cores']} cores, {out['machine']['cpu']}")
    for n in notes:
        print(f"note: {n}")
    return 0


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _write(path: Path, out: dict, systems: list[str]) -> dict:
    from ..core.io_utils import atomic_write_json

    agg = aggregate(out["runs"], systems)
    out.update(agg)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, out)
    return agg


def peer_main(argv: list[str]) -> int:
    """The peer's child process: ``python -m uapose.cli.bench_speed peer SEQ RUN SETTINGS_JSON MAX_FRAMES``."""
    from ..core.peers import PeerSettings, run_peer

    seq, run_dir, settings, max_frames = argv[0], argv[1], json.loads(argv[2]), int(argv[3])
    summary = run_peer("o3d_model", seq, run_dir, PeerSettings(**settings), max_frames=max_frames)
    return 0 if summary["status"] == "done" else 1


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "peer":
        sys.exit(peer_main(sys.argv[2:]))
    sys.exit("usage: python -m uapose.cli.bench_speed peer SEQ RUN SETTINGS_JSON MAX_FRAMES (use uapose bench-speed)")
