"""``uapose bench --out DIR [--quick] [--cluster local:N|tcp://HOST:8786]``: the development suite.

The suite: the four shared YCB scans x motions ``robot`` and ``hand``, 2 posed references, Kinect-like
depth noise, one fixed seed per sequence. Every piece runs as a task of ``core.batch`` on a Dask cluster
(``docs/batch.md``; ``--cluster none`` runs them here, one after another): per sequence a render task
(``uapose synth``, cached under a content key in ``--cache``, default ``.cache/bench``) and an initial-model
task (built from the references, cached as PLY; every variant starts from it), then one task per
(sequence, variant): our variants (``full``, the uncertainty-agnostic ``baseline``, the Table 4 ablations) and
the Open3D peers (``o3d_model``, ``o3d_tsdf``: ``core/peers.py``, when open3d is installed), each scored with
``core.evaluation.evaluate_run``. Each task's result is ``DIR/tasks/<key>.json`` with the key made from the
sequence's content key and the settings: a rerun skips finished tasks (``--force`` reruns them), ``--status``
says where the suite stands.

Written as the suite goes (after every run) and at the end::

    DIR/results.json   per variant: mean add_auc, adds_auc, cd_cm, n_rebuild (+ per sequence, timings, tasks)
    DIR/report.md      ours, the baseline and the peers; ablations; per sequence; timings; plots; the tasks
                       with their time and worker; failed tasks; the paper's figures in a table of their own
    DIR/adds_curves.png, DIR/add_curves.png   ADD-S / ADD accuracy-threshold curves per variant
    DIR/timeline_<sequence>.png              per-frame ADD error and seen IoU, rebuilds marked
    DIR/runs/<sequence>/<variant>-<key>/     the RUN folders

``--quick``: the mustard bottle and the soup can, ``robot`` only, ``full`` and ``baseline`` (and the peers).

``--masks`` (``docs/masks.md``): ``given`` (every frame's rendered mask, as before), ``first`` (only frame
0's mask; the runs track the rest with the mask source, ``--masks track``) or ``segmenter`` (a copy of each
sequence with segmenter-like masks, ``render/mask_noise.py``, run with ``--masks auto`` so lost frames are
tracked). With ``first`` and ``segmenter`` every run also reports the mean IoU of the masks it used against
the rendered ground truth (``mask_iou``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

VARIANTS = ("full", "baseline", "no_completion", "complete_every_insert", "no_pool_filter", "geodesic_sampling")
QUICK_OBJECTS = ("006_mustard_bottle", "005_tomato_soup_can")
MOTIONS = ("robot", "hand")
MASK_MODES = ("given", "first", "segmenter")
RUN_MASKS = {"given": "given", "first": "track", "segmenter": "auto"}
"""The run's ``--masks`` for each bench mask mode."""

PEERS = ("o3d_model", "o3d_tsdf")
"""Open3D peers (``core/peers.py``, the optional extra ``uapose[peers]``): what a user would try instead."""
MAIN_TABLE = ("full", "baseline")
"""The variants of the main table: their tasks run before the ablations' and the peers'."""

# The paper's figures: FoundationPose's networks and UA-Pose on real YCBInEOAT, on an RTX 3090 (Tables 2 and 4).
# A table of their own in the report: they were measured on other data with other networks, never beside ours.
PAPER = {
    "full": {"add_auc": 89.99, "adds_auc": 94.35, "cd_cm": 0.57, "n_rebuild": 58},
    "foundationpose": {"add_auc": 68.52, "adds_auc": 84.80, "cd_cm": 0.60, "n_rebuild": None},
    "no_completion": {"add_auc": 68.52, "adds_auc": 84.80, "cd_cm": 0.60, "n_rebuild": None},
    "complete_every_insert": {"add_auc": 85.83, "adds_auc": 92.39, "cd_cm": 0.72, "n_rebuild": 181},
    "no_pool_filter": {"add_auc": 87.70, "adds_auc": 93.37, "cd_cm": 0.71, "n_rebuild": 87},
    "geodesic_sampling": {"add_auc": 87.88, "adds_auc": 93.39, "cd_cm": 0.68, "n_rebuild": 59},
}
PAPER_LABEL = "paper, real YCBInEOAT, RTX 3090"
PAPER_ROWS = (("foundationpose", "FoundationPose (its networks), Table 2"), ("full", "UA-Pose, Table 2 / 4"),
              ("no_completion", "w/o object completion, Table 4"),
              ("complete_every_insert", "w/o uncertainty-aware object completion, Table 4"),
              ("no_pool_filter", "w/o image-filtering strategy, Table 4"),
              ("geodesic_sampling", "w/o uncertainty-aware sampling, Table 4"))
TABLE4_ROWS = (("no_completion", "w/o object completion"),
               ("complete_every_insert", "w/o uncertainty-aware object completion"),
               ("no_pool_filter", "w/o image-filtering strategy"),
               ("geodesic_sampling", "w/o uncertainty-aware sampling"),
               ("full", "Ours (full)"))
BASELINE_LABEL = "uncertainty-agnostic baseline: the same engine, no uncertainty filters, no completion"
MAIN_ROWS = (("baseline", BASELINE_LABEL, "2 references", "No"), ("full", "Ours (UA-Pose)", "2 references", "Yes"),
             ("o3d_tsdf", "Open3D peer: TSDF fusion of the references + point-to-plane ICP", "2 references", "No"),
             ("o3d_model", "Open3D peer: FPFH + RANSAC registration, point-to-plane ICP tracking", "full scan", "-"))
"""(variant, label, input, completion) of the main table: ours, the baseline and the peers on the same sequences."""


@dataclass
class BenchSettings:
    """What the development suite renders and how it runs (the method's own settings are the defaults)."""

    frames: int = field(default=90, metadata={"help": "test frames per sequence"})
    width: int = field(default=640, metadata={"help": "image width of the rendered sequences"})
    height: int = field(default=480, metadata={"help": "image height of the rendered sequences"})
    refs: int = field(default=2, metadata={"help": "posed references per sequence (the paper: 2)"})
    robot_turn: float = field(default=270.0, metadata={"help": "robot motion: total rotation over the sequence (deg)"})
    hand_turn: float = field(default=270.0, metadata={"help": "hand motion: synth 'turn' (mean deg per frame = turn / 60)"})
    model_steps: int = field(default=500, metadata={
        "help": "SDF training steps per build (paper: 500; 200 halves the suite's time but its rebuilt models drift: cracker box hand ADD 75.5 vs 98.7)"})
    model_mc_resolution: int = field(default=96, metadata={"help": "marching-cubes resolution per build"})
    model_batch_rays: int = field(default=2048, metadata={"help": "rays per SDF step (paper: 2048)"})
    model_seed: int = field(default=0, metadata={
        "help": "seed of every SDF build (network init, ray sampling): another seed is another realisation of the same suite"})
    threads: int = field(default=2, metadata={"help": "torch threads (the machine's cores; others share them)"})


@dataclass(frozen=True)
class SeqSpec:
    obj: str
    motion: str
    seed: int

    @property
    def name(self) -> str:
        short = self.obj.split("_", 1)[1] if "_" in self.obj else self.obj
        return f"{short}_{self.motion}"


def suite(objects: list[str], motions: list[str]) -> list[SeqSpec]:
    """The fixed sequences: one seed per (object, motion), independent of which subset is run."""
    from ..core.assets import YCB_OBJECTS

    specs = []
    for obj in objects:
        base = YCB_OBJECTS.index(obj) if obj in YCB_OBJECTS else int(hashlib.sha1(obj.encode()).hexdigest()[:4], 16)
        for motion in motions:
            specs.append(SeqSpec(obj, motion, seed=100 + 10 * base + MOTIONS.index(motion)))
    return specs


def _digest(d: dict) -> str:
    return hashlib.sha1(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:10]


# ------------------------------------------------------------------------------------------ caching


def sequence_settings(mesh_path: Path, motion: str, seed: int, bench: BenchSettings, frames: int | None = None,
                      distractors: int = 3):
    """The ``uapose synth`` settings of one bench sequence and their content key (the cache folder's suffix)."""
    from ..render.synth import SynthSettings

    s = SynthSettings(out="", mesh=str(mesh_path), frames=frames or bench.frames, motion=motion, refs=bench.refs,
                      seed=seed, width=bench.width, height=bench.height, noise="kinect", distractors=distractors,
                      turn=bench.robot_turn if motion == "robot" else bench.hand_turn, quiet=True)
    # Fields added later are left out at their defaults, so that caches from before they existed stay valid.
    later = {"mesh_scale": 0.0, "mask_noise": "none"}
    key = _digest({k: v for k, v in dataclasses.asdict(s).items()
                   if k not in ("out", "quiet") and not (k in later and v == later[k])})
    return s, key


def ensure_sequence(mesh_path: Path, motion: str, seed: int, bench: BenchSettings, cache: Path, name: str,
                    frames: int | None = None, distractors: int = 3) -> Path:
    """The rendered sequence for these settings, from the cache or rendered now (``uapose synth``)."""
    from ..render.synth import synthesize

    s, key = sequence_settings(mesh_path, motion, seed, bench, frames, distractors)
    out = cache / "seq" / f"{name}-{key}"
    if (out / ".complete").is_file():
        return out
    print(f"bench: rendering {name} ({s.frames} frames, {s.width}x{s.height}, seed {seed}) -> {out}", flush=True)
    t = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    with _stdout_to(cache / "seq" / f"{name}-{key}.log"):  # Blender prints a line per render pass
        synthesize(dataclasses.replace(s, out=str(out)))
    (out / ".complete").write_text(f"{time.perf_counter() - t:.1f} s\n")
    return out


class _stdout_to:
    """Send the process's stdout (file descriptor 1, where Blender's C code writes) to a file."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self):
        import os

        sys.stdout.flush()
        self._saved = os.dup(1)
        self._file = open(self.path, "w")
        os.dup2(self._file.fileno(), 1)
        return self

    def __exit__(self, *exc) -> None:
        import os

        sys.stdout.flush()
        os.dup2(self._saved, 1)
        os.close(self._saved)
        self._file.close()


def segmenter_copy(seq: Path, seed: int) -> Path:
    """``seq`` with segmenter-like test masks (``render/mask_noise.py``), made once beside it in the cache."""
    from ..render.mask_noise import corrupt_sequence_masks

    out = seq.parent / f"{seq.name}-segmenter"
    if not (out / ".complete").is_file():
        if out.exists():
            import shutil

            shutil.rmtree(out)
        corrupt_sequence_masks(seq, out, seed)
        # Replaced, not written into: the copy hard-links the original's files, .complete among them.
        from ..core.io_utils import atomic_write_text

        atomic_write_text(out / ".complete", "segmenter masks\n")
    return out


def model_settings_for(bench: BenchSettings):
    from ..core.model.build import ModelSettings

    return ModelSettings(steps=bench.model_steps, mc_resolution=bench.model_mc_resolution,
                         batch_rays=bench.model_batch_rays, seed=bench.model_seed)


def initial_model_path(seq_name: str, model_settings, cache: Path, start: str = "refs") -> Path:
    """Where :func:`initial_model` caches the start model of the sequence folder named ``seq_name``."""
    key = _digest({"seq": seq_name, "start": start, "model": dataclasses.asdict(model_settings)})
    return cache / "models" / f"{seq_name}-{start}-{key}.ply"


def initial_model(seq: Path, model_settings, cache: Path, start: str = "refs"):
    """The model a ``start`` run begins with, built once per sequence and cached as PLY."""
    from ..core.datasets import open_sequence
    from ..core.io_utils import replace_atomically
    from ..core.mesh import load_mesh
    from ..core.online.loop import model_builder, start_views
    from ..core.online.settings import OnlineSettings

    path = initial_model_path(seq.name, model_settings, cache, start)
    if path.is_file():
        return load_mesh(path), None
    views = start_views(open_sequence(seq), OnlineSettings(start=start)).build_views  # what OnlineRunner builds from
    t = time.perf_counter()
    mesh = model_builder(model_settings)(views, None)
    secs = time.perf_counter() - t
    replace_atomically(path, mesh.save_ply)  # two processes building the same model never leave half a file
    return mesh, secs


# ------------------------------------------------------------------------------------------ one run


def variant_run_settings(variant: str, model_settings, pose_settings=None, generated=None, tracker=None, **online):
    """The :class:`RunSettings` of one bench variant (what :func:`run_variant` runs and the task key names);
    ``generated``: the ``GeneratedSettings`` of a single-image start; ``tracker``: the mask tracker's
    ``MaskTrackerSettings`` (default: its defaults)."""
    from ..core.online import variant_settings
    from ..core.online.settings import RunSettings
    from ..core.pose.settings import PoseSettings

    parts = {"online": variant_settings(variant, **online), "pose": pose_settings or PoseSettings(),
             "model": model_settings}
    if generated is not None:
        parts["generated"] = generated
    if tracker is not None:
        parts["tracker"] = tracker
    return RunSettings(**parts)


def run_variant(seq: Path, run_dir: Path, variant: str, mesh, model_settings, pose_settings=None,
                progress: bool = False, truth_masks: Path | None = None, generated=None, generated_start=None,
                tracker=None, **online) -> dict:
    """Run one variant over one sequence (initial model given) and score it.

    ``run_dir`` is the bench's own folder for this run: a previous run there is replaced. With
    ``truth_masks`` (the sequence with the true masks) the result has ``mask_iou`` too. A generated start
    passes its ``GeneratedSettings`` (``generated``) and the prepared ``GeneratedStart`` instead of ``mesh``;
    ``tracker``: the mask tracker's settings (``MaskTrackerSettings``) for frames without a mask.
    """
    from ..core.online import OnlineRunner

    settings = variant_run_settings(variant, model_settings, pose_settings, generated=generated, tracker=tracker,
                                    **online)
    runner = OnlineRunner(seq, run_dir, settings, initial_model=mesh, existing="overwrite",
                          generated_start=generated_start)
    t = time.perf_counter()
    summary = runner.run(progress=progress)
    out = score_run(seq, run_dir, summary, time.perf_counter() - t)
    if truth_masks is not None:
        out.update(used_mask_iou(seq, run_dir, truth_masks))
    return out


def score_run(seq: Path, run_dir: Path, summary: dict, wall: float) -> dict:
    """The bench's result of one finished RUN (ours or a peer's): AUCs, CD, rebuilds, timings, per-frame errors."""
    from ..core.evaluation import evaluate_run

    ev = evaluate_run(seq, run_dir)
    return {
        "add_auc": ev["add_auc"], "adds_auc": ev["adds_auc"], "cd_cm": ev["cd_cm"], "n_rebuild": summary["n_rebuild"],
        "n_frames": ev["n_frames"], "wall_s": wall, "timings": summary["timings"],
        "rebuild_frames": [b["applied_frame"] for b in summary["rebuilds"]],
        "per_frame_add_m": [f["add_m"] for f in ev["per_frame"]],
        "per_frame_adds_m": [f["adds_m"] for f in ev["per_frame"]],
    }


def used_mask_iou(seq: Path, run_dir: Path, truth: Path) -> dict:
    """Mean IoU of the masks a run used after frame 0 (tracked ones from ``RUN/masks/``, else the
    sequence's own) against the ground-truth masks in ``truth`` (a SPEC sequence folder)."""
    from ..core.masks.base import mask_iou
    from ..core.sequence import read_mask

    ious = []
    for gt in sorted((truth / "masks").glob("*.png"))[1:]:
        used = run_dir / "masks" / gt.name
        if not used.is_file():
            used = seq / "masks" / gt.name
        if used.is_file():
            ious.append(mask_iou(read_mask(used), read_mask(gt)))
    return {"mask_iou": _mean(ious), "n_tracked_masks": len(list((run_dir / "masks").glob("*.png")))}


# ------------------------------------------------------------------------------------------ results


def _mean(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


def aggregate(per_run: dict) -> dict:
    """``per_run[variant][sequence] -> run dict`` -> per variant means (and totals for n_rebuild)."""
    import numpy as np

    out = {}
    for v, seqs in per_run.items():
        runs = list(seqs.values())
        frame_ms = [r["timings"].get("median_frame_ms") for r in runs]
        rebuild_s = [r["timings"].get("median_rebuild_s") for r in runs]
        out[v] = {
            "add_auc": _mean([r["add_auc"] for r in runs]),
            "adds_auc": _mean([r["adds_auc"] for r in runs]),
            "cd_cm": _mean([r["cd_cm"] for r in runs]),
            "n_rebuild": int(sum(r["n_rebuild"] for r in runs)),
            "n_sequences": len(runs),
            "median_frame_ms": float(np.median([x for x in frame_ms if x is not None])) if any(frame_ms) else None,
            "median_rebuild_s": float(np.median([x for x in rebuild_s if x is not None]))
            if any(x is not None for x in rebuild_s) else None,
            "mask_iou": _mean([r.get("mask_iou") for r in runs]),
            "per_sequence": {name: {k: r.get(k) for k in ("add_auc", "adds_auc", "cd_cm", "n_rebuild", "wall_s",
                                                           "mask_iou")}
                             for name, r in seqs.items()},
        }
    return out


def _f(x, nd=2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def non_default_tracker(tracker: dict) -> dict:
    """{field: value} of the mask tracker settings in ``tracker`` (a ``MaskTrackerSettings`` dict) that differ
    from the defaults."""
    from ..core.masks.settings import MaskTrackerSettings

    default = dataclasses.asdict(MaskTrackerSettings())
    return {k: v for k, v in tracker.items() if k in default and default[k] != v}


def results_markdown(results: dict) -> str:
    """The report a person reads (``DIR/report.md``): main and ablation tables, per sequence, the paper's own
    figures in a table of their own, plots, timings and which worker ran which task."""
    agg = results["variants"]
    lines = [f"# UA-Pose development suite{' (quick)' if results.get('quick') else ''}", "",
             f"{len(results['sequences'])} sequences: {', '.join(results['sequences'])}; "
             f"{results['bench']['frames']} frames each, {results['bench']['refs']} references, Kinect-like noise. "
             "AUC of ADD / ADD-S over 0-10 cm (x100), CD in cm; N_rebuild summed over the sequences. "
             "Every row below ran here, on these sequences; the paper's figures are in their own table at the end.", ""]
    seed = results["bench"].get("model_seed", 0)
    if seed:
        lines += [f"SDF seed (`--model-seed`): **{seed}**: another realisation of the seed-0 suite on the same sequences.", ""]
    masks = results.get("masks", "given")
    changed = non_default_tracker(results.get("tracker") or {})
    if changed and masks != "given":
        lines += ["Mask tracker settings changed from their defaults: "
                  + ", ".join(f"`--tracker-{k.replace('_', '-')} {v}`" for k, v in changed.items()) + ".", ""]
    if masks != "given":
        lines += [f"Masks: **{masks}** ({'only frame 0 given, the rest tracked' if masks == 'first' else 'segmenter-like, lost frames tracked'}); "
                  "mask IoU = mean IoU of the masks the runs used after frame 0 against the rendered ground truth.", ""]
    if any(v in agg for v, *_ in MAIN_ROWS):
        lines += ["## Ours, the uncertainty-agnostic baseline and the Open3D peers", "",
                  "| method | input | comp. | ADD | ADD-S | CD | N_rebuild |", "|---|---|---|---|---|---|---|"]
        for v, label, inp, comp in MAIN_ROWS:
            if v in agg:
                a = agg[v]
                cd = "- (given the scan)" if v == "o3d_model" else _f(a["cd_cm"], 3)
                lines.append(f"| {label} | {inp} | {comp} | {_f(a['add_auc'])} | {_f(a['adds_auc'])} | {cd} | "
                             f"{a['n_rebuild'] if v == 'full' else '-'} |")
        lines += ["", "The baseline is our engine with T_u = 1, T_s = 0 (every hypothesis passes), no pool and no "
                  "completion, from the same initial model; it is not FoundationPose (whose networks are not here).", ""]
    if any(v in agg for v, _ in TABLE4_ROWS if v != "full"):
        lines += ["## Ablations (Table 4 layout)", "", "| variant | ADD | ADD-S | CD | N_rebuild |", "|---|---|---|---|---|"]
        for v, label in TABLE4_ROWS:
            if v in agg:
                a = agg[v]
                nr = "-" if v == "no_completion" else str(a["n_rebuild"])
                lines.append(f"| {label} (`{v}`) | {_f(a['add_auc'])} | {_f(a['adds_auc'])} | {_f(a['cd_cm'], 3)} | {nr} |")
        lines.append("")
    iou = masks != "given"
    lines += ["## Per sequence", "", "| sequence | variant | ADD | ADD-S | CD | N_rebuild | wall (s) |"
              + (" mask IoU |" if iou else ""), "|---|---|---|---|---|---|---|" + ("---|" if iou else "")]
    for name in results["sequences"]:
        for v in agg:
            r = agg[v]["per_sequence"].get(name)
            if r:
                lines.append(f"| {name} | {v} | {_f(r['add_auc'])} | {_f(r['adds_auc'])} | {_f(r['cd_cm'], 3)} | "
                             f"{r['n_rebuild']} | {_f(r['wall_s'], 0)} |" + (f" {_f(r.get('mask_iou'), 3)} |" if iou else ""))
    lines += ["", "## Timings per frame", "", "| variant | median frame (ms, no rebuild) | median rebuild (s) |", "|---|---|---|"]
    for v, a in agg.items():
        lines.append(f"| {v} | {_f(a['median_frame_ms'], 1)} | {_f(a['median_rebuild_s'], 1)} |")
    plots = results.get("plots") or []
    if plots:
        lines += ["", "## Plots", ""] + [f"![{Path(p).stem}]({p})" for p in plots]
    tasks = results.get("tasks") or []
    if tasks:
        lines += ["", "## Tasks: time and worker", "",
                  f"Cluster: `{results.get('cluster')}`; wall time of the whole command {_f(results.get('total_s'), 0)} s. "
                  "Tasks finished by an earlier command are marked *(earlier)*.", ""]
        codes = sorted({t.get("code") or "unknown" for t in tasks})
        if len(codes) > 1:  # keys name inputs and settings, not code: say when the table mixes code versions
            lines += [f"**These results come from {len(codes)} code versions** ({', '.join(codes)}): rerun with "
                      "`--force` (or into a new `--out`) for a table from one.", ""]
        lines += ["| task | kind | worker | host | wall (s) | peak RSS (MB) |", "|---|---|---|---|---|---|"]
        for t in tasks:
            lines.append(f"| {t['label']}{' *(earlier)*' if t.get('earlier') else ''} | {t['kind']} | {t['worker']} | "
                         f"{t['host']} | {_f(t['wall_s'], 1)} | {_f(t.get('peak_rss_mb'), 0)} |")
    est = results.get("estimate") or []
    if est:
        lines += ["", "## Estimated time for 100 such sequences", "",
                  f"From the recorded time of every task ({_f(est[0]['per_unit_s'], 0)} s of task time per sequence, "
                  f"{results.get('n_skipped', 0)} of the tasks finished by earlier commands; a render or model found in "
                  "the cache counts the seconds it took to find; measured on a shared machine, so the figures lean high): "
                  "max(100 x that / N, the longest task).",
                  "", "| workers (2 cores each) | hours |", "|---|---|"]
        lines += [f"| {e['workers']} | {_f(e['hours'], 1)} |" for e in est]
    failed = results.get("failed") or {}
    if failed:
        lines += ["", "## Failed tasks", ""] + [f"- {f['label']}: {f['error']}" for f in failed.values()]
    lines += ["", f"## The paper's figures ({PAPER_LABEL})", "",
              "Measured by the authors with FoundationPose's refiner and selector networks on real YCBInEOAT videos, "
              "on an RTX 3090 GPU: other data, other networks, other hardware. Not comparable row by row with the tables above.",
              "", "| row | ADD | ADD-S | CD | N_rebuild |", "|---|---|---|---|---|"]
    for v, label in PAPER_ROWS:
        p = PAPER[v]
        lines.append(f"| {label} | {p['add_auc']} | {p['adds_auc']} | {p['cd_cm']} | {p['n_rebuild'] or '-'} |")
    m = results["machine"]
    lines += ["", f"Machine: {m['cpu_count']} CPU cores, Python {m['python']}; shared with other jobs while measured "
              "unless stated otherwise. Sequences and initial models come from the cache when present "
              f"(initial model builds this time: {results.get('initial_build_s') or 'cached'}).", ""]
    return "\n".join(lines)


def write_results(out: Path, results: dict) -> None:
    """``out/results.json`` and ``out/report.md``, each written atomically."""
    from ..core.io_utils import atomic_write_json, atomic_write_text

    atomic_write_json(out / "results.json", results)
    atomic_write_text(out / "report.md", results_markdown(results))


# ------------------------------------------------------------------------------------------ plots


def _colors() -> dict:
    return {"full": "tab:red", "baseline": "tab:blue", "no_completion": "tab:cyan", "complete_every_insert": "tab:orange",
            "no_pool_filter": "tab:purple", "geodesic_sampling": "tab:green", "o3d_model": "tab:brown",
            "o3d_tsdf": "tab:gray"}


def plot_adds_curves(per_run: dict, path: Path, metric: str = "adds") -> Path:
    """ADD-S (``metric="adds"``) or ADD (``"add"``) accuracy-threshold curves (0-10 cm) per variant, over every
    scored frame of every sequence."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..core.metrics import auc

    name = {"adds": "ADD-S", "add": "ADD"}[metric]
    th = np.linspace(0, 0.1, 101)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for v, seqs in per_run.items():
        e = np.concatenate([np.asarray(r[f"per_frame_{metric}_m"], float) for r in seqs.values()])
        e = np.where(np.isnan(e), np.inf, e)
        acc = (e[None] <= th[:, None]).mean(1)
        ax.plot(th * 100, acc * 100, label=f"{v} (AUC {auc(e):.1f})", color=_colors().get(v))
    ax.set_xlabel(f"{name} threshold (cm)")
    ax.set_ylabel("accuracy (%)")
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"{name} accuracy-threshold curves")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_all(per_run: dict, run_dirs: dict, out: Path) -> list[str]:
    """ADD-S and ADD curves over ``per_run[variant][sequence]`` and one timeline per sequence of ``run_dirs``
    ({sequence: {variant: RUN folder}}); the file names written in ``out``."""
    if not per_run:
        return []
    plots = [plot_adds_curves(per_run, out / "adds_curves.png").name,
             plot_adds_curves(per_run, out / "add_curves.png", metric="add").name]
    for name, dirs in run_dirs.items():
        if dirs:
            runs = {v: per_run[v][name] for v in dirs}
            plots.append(plot_timeline(name, runs, dirs, out / f"timeline_{name}.png").name)
    return plots


def plot_timeline(name: str, runs: dict, run_dirs: dict, path: Path) -> Path:
    """Per-frame ADD error and seen IoU over time for each variant of one sequence; rebuilds marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..core.run_folder import read_frames_csv

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    styles = ["-", "--", "-.", ":", (0, (5, 1)), (0, (3, 1, 1, 1))]
    for k, (v, r) in enumerate(runs.items()):
        c, ls = _colors().get(v), styles[k % len(styles)]
        e = np.asarray(r["per_frame_add_m"], float) * 100
        a1.plot(np.arange(len(e)), np.minimum(e, 10), color=c, ls=ls, label=v, lw=1.3)
        rows = [row for row in read_frames_csv(run_dirs[v]) if "seen_iou" in row]  # the peers have no seen IoU
        if rows:
            a2.plot([row["frame"] for row in rows], [row["seen_iou"] for row in rows], color=c, ls=ls, lw=1.3)
    # Rebuilds of the full method only (the ablations' would hide the curves): ticks on both panels.
    marked = "full" if "full" in runs else next(iter(runs))
    for k, fr in enumerate(runs[marked]["rebuild_frames"]):
        for ax in (a1, a2):
            ax.axvline(fr, color=_colors().get(marked), ls=(0, (2, 2)), lw=0.7, alpha=0.6,
                       label=f"{marked}: model rebuilt" if (k == 0 and ax is a1) else None)
    a2.axhline(0.7, color="k", ls=":", lw=0.8, label="T_complete")
    a2.axhline(0.5, color="grey", ls=":", lw=0.8, label="T_conf")
    a1.set_ylabel("ADD error (cm, clipped at 10)")
    a2.set_ylabel("seen IoU")
    a2.set_xlabel("frame")
    a2.set_ylim(0, 1)
    a1.legend(fontsize=7, ncol=3)
    a2.legend(fontsize=7, loc="lower left")
    a1.set_title(f"{name}: per-frame ADD error and seen IoU")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------ tasks


def render_task(obj: str, motion: str, seed: int, bench: dict, cache: str, name: str) -> dict:
    """Task: the rendered sequence (``uapose synth``, cached)."""
    from ..core.assets import ycb_mesh

    seq = ensure_sequence(ycb_mesh(obj), motion, seed, BenchSettings(**bench), Path(cache), name)
    return {"seq": str(seq)}


def model_task(rendered: dict, bench: dict, cache: str, masks: str, seed: int) -> dict:
    """Task: the initial model from the references (cached PLY), and the segmenter-mask copy with ``masks=segmenter``."""
    seq = Path(rendered["seq"])
    ms = model_settings_for(BenchSettings(**bench))
    _, secs = initial_model(seq, ms, Path(cache))  # the references keep exact masks in every mode
    run_seq = segmenter_copy(seq, seed) if masks == "segmenter" else seq
    return {"seq": str(seq), "run_seq": str(run_seq), "model": str(initial_model_path(seq.name, ms, Path(cache))),
            "build_s": secs}


def variant_task(prepared: dict, run_dir: str, variant: str, bench: dict, masks: str, background_rebuild: bool,
                 peer: dict | None = None, tracker: dict | None = None) -> dict:
    """Task: one variant (ours or a peer, with its ``PeerSettings`` as a dict) over one sequence, scored;
    ``tracker``: the mask tracker's ``MaskTrackerSettings`` as a dict (default: its defaults)."""
    from ..core.masks.settings import MaskTrackerSettings
    from ..core.mesh import load_mesh

    truth = Path(prepared["seq"]) if masks != "given" else None
    seq = Path(prepared["run_seq"])
    if variant in PEERS:
        from ..core.peers import PeerSettings, run_peer

        t = time.perf_counter()
        summary = run_peer(variant, seq, Path(run_dir), PeerSettings(**(peer or {})))
        out = score_run(seq, Path(run_dir), summary, time.perf_counter() - t)
        if truth is not None:
            out.update(used_mask_iou(seq, Path(run_dir), truth))
        return out
    mesh = load_mesh(prepared["model"])
    return run_variant(seq, Path(run_dir), variant, mesh, model_settings_for(BenchSettings(**bench)), truth_masks=truth,
                       tracker=MaskTrackerSettings(**(tracker or {})), background_rebuild=background_rebuild,
                       masks=RUN_MASKS[masks])


@dataclass
class BenchPlan:
    """The suite's tasks and where each (sequence, variant) result will be."""

    tasks: list
    runs: dict
    """{(sequence name, variant): (task key, RUN folder)}."""
    sequences: list


def render_task_of(spec: SeqSpec, bench: BenchSettings, cache: Path):
    """(the render task of one suite sequence, its cache name ``<sequence>-<content key>``)."""
    from ..core.assets import ycb_mesh
    from ..core.batch import Task

    _, seq_key = sequence_settings(ycb_mesh(spec.obj), spec.motion, spec.seed, bench)
    seq_name = f"{spec.name}-{seq_key}"
    return Task(f"render/{seq_name}", f"{spec.name} / render", "render", render_task,
                {"obj": spec.obj, "motion": spec.motion, "seed": spec.seed, "bench": dataclasses.asdict(bench),
                 "cache": str(cache), "name": spec.name}, threads=bench.threads, priority=2), seq_name


def plan(specs: list[SeqSpec], variants: list[str], bench: BenchSettings, cache: Path, out: Path, masks: str,
         background_rebuild: bool, peer_settings=None, tracker_settings=None) -> BenchPlan:
    """One render and one model task per sequence, one task per (sequence, variant), keyed by content and settings
    (``tracker_settings``: the mask tracker's ``MaskTrackerSettings`` for ``masks`` first / segmenter)."""
    from ..core.batch import Task
    from ..core.masks.settings import MaskTrackerSettings
    from ..core.peers import PEER_VERSION, PeerSettings

    tasks, runs = [], {}
    bench_d = dataclasses.asdict(bench)
    peer_d = dataclasses.asdict(peer_settings or PeerSettings())
    tracker = tracker_settings or MaskTrackerSettings()
    tracker_d = dataclasses.asdict(tracker)
    ms = model_settings_for(bench)
    for spec in specs:
        render, seq_name = render_task_of(spec, bench, cache)
        render_key = render.key
        model_path = initial_model_path(seq_name, ms, cache)
        model_key = f"model/{model_path.stem}" + ("-segmenter" if masks == "segmenter" else "")
        tasks.append(render)
        tasks.append(Task(model_key, f"{spec.name} / initial model", "model", model_task,
                          {"bench": bench_d, "cache": str(cache), "masks": masks, "seed": spec.seed},
                          deps={"rendered": render_key}, threads=bench.threads, priority=2))
        for v in variants:
            what = ({"peer": v, "version": PEER_VERSION, "settings": peer_d} if v in PEERS else
                    variant_run_settings(v, ms, tracker=tracker, background_rebuild=background_rebuild,
                                         masks=RUN_MASKS[masks]).to_dict())
            key = _digest({"seq": seq_name, "model": None if v in PEERS else model_path.name, "run": what,
                           "masks": masks, "threads": bench.threads})  # the peers build their own models
            run_dir = out / "runs" / spec.name / f"{v}-{key}"
            tkey = f"run/{spec.name}/{v}-{key}"
            runs[(spec.name, v)] = (tkey, run_dir)
            tasks.append(Task(tkey, f"{spec.name} / {v}", "peer" if v in PEERS else "run", variant_task,
                              {"run_dir": str(run_dir), "variant": v, "bench": bench_d, "masks": masks,
                               "background_rebuild": background_rebuild,
                               **({"peer": peer_d} if v in PEERS else {"tracker": tracker_d})},
                              deps={"prepared": model_key},
                              threads=bench.threads, priority=1 if v in MAIN_TABLE else 0))
    return BenchPlan(tasks, runs, [s.name for s in specs])


# ------------------------------------------------------------------------------------------ CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core.batch import ClusterSettings
    from ..core.masks.settings import MaskTrackerSettings
    from ..core.peers import PeerSettings
    from ._settings import add_dataclass_arguments

    p.add_argument("--out", required=True, type=Path,
                   help="results folder (report.md, results.json, plots, runs/, tasks/); a rerun skips finished tasks")
    p.add_argument("--quick", action="store_true",
                   help="mustard bottle + soup can, robot motion, full + baseline (+ the Open3D peers when installed)")
    p.add_argument("--objects", nargs="+", default=None, help="YCB scans, with or without their number (003_cracker_box or cracker_box; default: the four shared scans)")
    p.add_argument("--motions", nargs="+", choices=MOTIONS, default=None, help="motions (default: robot hand)")
    p.add_argument("--variants", nargs="+", choices=VARIANTS + PEERS, default=None,
                   help="variants and peers (default: all six, and the two Open3D peers when open3d is installed)")
    p.add_argument("--no-peers", action="store_true", help="leave the Open3D peers out of the default variants")
    p.add_argument("--cache", type=Path, default=None, help="sequence and initial-model cache (default: <repo>/.cache/bench)")
    p.add_argument("--background-rebuild", action="store_true",
                   help="rebuild in a background thread (tracking goes on with the old model)")
    p.add_argument("--start", choices=("refs", "generated"), default="refs",
                   help="refs: the suite from 2 posed references (Tables 2 and 4); generated: the single-image start "
                        "(full and baseline per generator, one task per sequence and generator, cli/bench_generated.py)")
    p.add_argument("--generators", nargs="+", choices=("simulated", "inflation"), default=None,
                   help="--start generated: which generators (default: both)")
    p.add_argument("--masks", choices=MASK_MODES, default="given",
                   help="test-frame masks: every frame's rendered mask (given), frame 0's only, the rest tracked "
                        "(first), or segmenter-like masks with lost frames tracked (segmenter)")
    p.add_argument("--status", action="store_true", help="only print where the run in --out stands (done / running where / failed / not started)")
    add_dataclass_arguments(p, BenchSettings)
    add_dataclass_arguments(p, ClusterSettings)
    add_dataclass_arguments(p, PeerSettings, prefix="peer-")
    add_dataclass_arguments(p, MaskTrackerSettings, prefix="tracker-")


def default_variants(quick: bool, peers: bool) -> list[str]:
    """``--quick``: full + baseline; else all six; plus the Open3D peers when wanted and installed."""
    import importlib.util

    ours = ["full", "baseline"] if quick else list(VARIANTS)
    return ours + (list(PEERS) if peers and importlib.util.find_spec("open3d") is not None else [])


def collect(bp: BenchPlan, records: dict) -> dict:
    """``per_run[variant][sequence] -> result`` of the finished runs (in plan order)."""
    per_run: dict = {}
    for (name, v), (key, _) in bp.runs.items():
        if key in records:
            per_run.setdefault(v, {})[name] = records[key]["result"]
    return per_run


def run(args: argparse.Namespace) -> int:
    import os

    from ..core.assets import REPO_ROOT, YCB_OBJECTS, ycb_name
    from ..core.masks.settings import MaskTrackerSettings
    from ..core.peers import PeerSettings
    from ..core.batch import (ClusterSettings, TaskStore, estimate, finish, outcome_fields, run_tasks, status_text,
                              tqdm_progress)
    from ._settings import dataclass_from_args

    out: Path = args.out
    store = TaskStore(out)
    if args.status:
        print(status_text(store))
        return 0
    bench = dataclass_from_args(BenchSettings, args)
    cluster = dataclass_from_args(ClusterSettings, args)
    objects = [ycb_name(o) for o in args.objects] if args.objects else (
        list(QUICK_OBJECTS) if args.quick else list(YCB_OBJECTS))
    motions = args.motions or (["robot"] if args.quick else list(MOTIONS))
    variants = args.variants or default_variants(args.quick, not args.no_peers)
    cache = (args.cache or (REPO_ROOT / ".cache" / "bench")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()
    specs = suite(objects, motions)
    if args.start == "generated":
        from .bench_generated import run_generated

        return run_generated(args, bench, specs, cache, out)
    tracker = dataclass_from_args(MaskTrackerSettings, args, prefix="tracker-")
    bp = plan(specs, variants, bench, cache, out, args.masks, bool(args.background_rebuild),
              dataclass_from_args(PeerSettings, args, prefix="peer-"), tracker)
    print(f"bench: {len(specs)} sequences x {len(variants)} variants ({', '.join(variants)}), "
          f"{bench.frames} frames each; {len(bp.tasks)} tasks; results -> {out}", flush=True)

    results = {"quick": bool(args.quick), "bench": dataclasses.asdict(bench), "variants_run": variants,
               "tracker": dataclasses.asdict(tracker),
               "masks": args.masks, "background_rebuild": bool(args.background_rebuild), "sequences": bp.sequences,
               "machine": {"cpu_count": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
                           "python": platform.python_version(), "platform": platform.platform()},
               "variants": {}, "initial_build_s": None}
    t_all = time.perf_counter()
    update, close = tqdm_progress("bench")
    run_keys = {key for key, _ in bp.runs.values()}

    def on_progress(p) -> None:
        update(p)
        rec = p.last
        if rec is not None and rec.get("status") == "done" and rec["key"] in run_keys:  # the tables as the runs finish
            done = {k: r for k in run_keys if (r := store.done(k)) is not None}
            results["variants"] = aggregate(collect(bp, done))
            results["total_s"] = time.perf_counter() - t_all
            write_results(out, results)

    try:
        outcome = run_tasks(bp.tasks, store, cluster, on_progress)
    finally:
        close()
    per_run = collect(bp, outcome.records)
    builds = [r["result"].get("build_s") for k, r in outcome.records.items() if k in outcome.ran and r["kind"] == "model"]
    results["initial_build_s"] = round(sum(b for b in builds if b), 1) if any(builds) else None
    results["variants"] = aggregate(per_run)
    plots = plot_all(per_run, {name: {v: bp.runs[(name, v)][1] for v in variants if name in per_run.get(v, {})}
                               for name in bp.sequences}, out)
    # Every planned task's record, whichever command ran it (a suite resumed over several sessions counts too).
    complete = len(outcome.records) == len(bp.tasks) and not outcome.failed
    results.update({**outcome_fields(outcome), "plots": plots, "total_s": time.perf_counter() - t_all,
                    "n_tasks": len(bp.tasks),
                    "estimate": estimate(outcome.records, len(bp.sequences)) if complete else []})
    write_results(out, results)
    print((out / "report.md").read_text())
    return finish(outcome, f"bench ({results['total_s'] / 60:.1f} min)", f"{out / 'results.json'}, {out / 'report.md'}")

