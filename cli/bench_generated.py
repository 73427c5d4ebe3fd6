"""``uapose bench --start generated``: the single-image start on the development suite (SPEC section 6).

Per sequence the reference image is ``SEQ/refs/rgb/000000.png`` with its mask (one unposed RGB image: its
depth and pose are never read by the method; the pose only scores the viewpoint search). Two generators:

- ``simulated``: the simulated learned generator (``core.generated.simulate``: unit cube, random frame,
  smoothed and decimated, blurred colour-shifted texture, a wrong back), seeded by the sequence's seed;
  the viewpoint is searched;
- ``inflation``: the weight-free generator of ``uapose generate``; its mesh is in the reference camera's
  axes, so the known view ``-z/-y`` is used.

Each generator's start (viewpoint, labels, rescale, augmented views) is prepared once per sequence, in one
task (``core.batch``: through the cluster, resumable, like the suite's) with its two runs: ``full`` (UA-Pose: T_gen, augmented views, completion) and ``baseline`` (the rescaled
generated mesh as a fixed model, FoundationPose's use of it in the paper's table). Scored with frame-0
alignment (the generated mesh has its own object frame). Written: DIR/generated_results.json and .md,
DIR/generated/<sequence>-<generator>.ply (the generated meshes), DIR/runs_generated/<sequence>/<generator>/<variant>/.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

GENERATORS = ("simulated", "inflation")
PAPER_GENERATED = {"baseline": {"add_auc": 88.9, "adds_auc": 93.6, "cd_cm": 0.67},
                   "full": {"add_auc": 93.2, "adds_auc": 96.9, "cd_cm": 0.62}}
"""The paper's YCB-Video subset with InstantMesh (supp. C): FoundationPose with the generated mesh, UA-Pose."""


def make_generated(seq: Path, generator: str, seed: int, out: Path):
    """(mesh path, reference rgb, mask, info) of one generator on one sequence's reference image."""
    import trimesh

    from ..core.generated import InflationGenerator, load_reference, save_generated
    from ..core.generated.simulate import SimulatedSettings, simulate_generated
    from ..core.sequence import read_pose

    refs = seq / "refs"
    rgb, mask, _ = load_reference(refs / "rgb" / "000000.png", refs / "masks" / "000000.png")
    T_ref = read_pose(refs / "poses" / "000000.txt")
    out.mkdir(parents=True, exist_ok=True)
    info: dict = {"generator": generator}
    if generator == "simulated":
        from ..core.sequence import Sequence

        scan = trimesh.load(Sequence(seq).model_path, process=False, force="mesh")
        cam = -T_ref[:3, :3].T @ T_ref[:3, 3]
        v = np.asarray(scan.vertices)
        sim = simulate_generated(scan, cam - (v.min(0) + v.max(0)) / 2, SimulatedSettings(seed=seed))
        path = out / f"{seq.name.split('-')[0]}-simulated.ply"
        sim.mesh.save_ply(path)
        info.update(settings=sim.settings.to_dict(), true_factor=1.0 / sim.scale,
                    true_rotation=(T_ref[:3, :3] @ (sim.similarity[:3, :3] / sim.scale).T).tolist(),
                    reference_view="search")
    else:
        mesh = InflationGenerator().generate(rgb, mask)
        path = out / f"{seq.name.split('-')[0]}-inflation.glb"
        save_generated(mesh, path)
        info.update(reference_view="-z/-y", true_rotation=None)
    return path, rgb, mask, info


def prepare(seq: Path, generator: str, seed: int, out: Path, pose_settings):
    """The generated start shared by the runs of one (sequence, generator), and its measured errors."""
    from ..core.datasets import open_sequence
    from ..core.generated import GeneratedSettings, load_generated_mesh, point_diameter, prepare_generated_start
    from ..core.mesh import load_mesh
    from ..core.se3 import geodesic_angle

    path, rgb, mask, info = make_generated(seq, generator, seed, out)
    gsettings = GeneratedSettings(generated_mesh=str(path), reference_image=str(seq / "refs" / "rgb" / "000000.png"),
                                  reference_mask=str(seq / "refs" / "masks" / "000000.png"),
                                  reference_view=info["reference_view"])
    s = open_sequence(seq)
    f0 = s.frame(0, with_pose=False)
    t = time.perf_counter()
    gs = prepare_generated_start(load_generated_mesh(path), rgb, mask, f0, 0, gsettings, pose_settings)
    secs = time.perf_counter() - t
    gt = load_mesh(s.model_path)
    diam_err = point_diameter(gs.mesh.vertices) / point_diameter(gt.vertices) - 1.0
    row = {"generator": generator, "prepare_s": secs, "diameter_error": diam_err,
           "chosen_factor": gs.rescale.factor, "rescale": gs.rescale.summary(), "prepare_timings": gs.info["timings"],
           "seen_fraction": gs.info["seen_fraction"]}
    if info.get("true_factor"):
        row["scale_error"] = gs.rescale.factor / info["true_factor"] - 1.0
        row["simulator"] = info["settings"]
    else:
        row["scale_error"] = diam_err  # no exact truth: the rescaled mesh's diameter against the scan's
    if info.get("true_rotation") is not None:
        row["viewpoint_error_deg"] = float(np.degrees(geodesic_angle(gs.reference_rotation, np.array(info["true_rotation"]))))
    return gsettings, gs, row


def generated_task(rendered: dict, generator: str, seed: int, out: str, variants: list, bench: dict, name: str) -> dict:
    """Task: one generator's start on one rendered sequence, prepared once, and its runs (``full``, ``baseline``), scored."""
    from ..core.io_utils import json_safe
    from ..core.pose.settings import PoseSettings
    from .bench import BenchSettings, model_settings_for, run_variant

    seq, out_p = Path(rendered["seq"]), Path(out)
    pose_settings, model_settings = PoseSettings(), model_settings_for(BenchSettings(**bench))
    gsettings, gs, row = prepare(seq, generator, seed, out_p / "generated", pose_settings)
    runs = {}
    for v in variants:
        run_dir = out_p / "runs_generated" / name / generator / v
        r = run_variant(seq, run_dir, v, None, model_settings, pose_settings, progress=False,
                        generated=gsettings, generated_start=gs, start="generated")
        summary = json.loads((run_dir / "summary.json").read_text())
        r.update(row, switch_frame=(summary.get("generated") or {}).get("t_gen_switch_frame"))
        for k in ("per_frame_add_m", "per_frame_adds_m"):
            r.pop(k, None)
        runs[v] = r
    return json_safe({"runs": runs})


def generated_plan(specs, generators: list, variants: list, bench, cache: Path, out: Path) -> tuple[list, dict]:
    """The render tasks (the suite's own, shared with ``uapose bench``'s cache) and one task per (sequence,
    generator); ``{(sequence, generator): task key}``."""
    from ..core.batch import Task
    from ..core.generated import GeneratedSettings
    from ..core.pose.settings import PoseSettings
    from .bench import _digest, model_settings_for, render_task_of, variant_run_settings

    tasks, keys = [], {}
    bench_d = dataclasses.asdict(bench)
    ms = model_settings_for(bench)
    what = {v: variant_run_settings(v, ms, PoseSettings(), generated=GeneratedSettings()).to_dict() for v in variants}
    for spec in specs:
        render, seq_name = render_task_of(spec, bench, cache)
        tasks.append(render)
        for g in generators:
            key = f"generated/{spec.name}/{g}-" + _digest({"seq": seq_name, "generator": g, "seed": spec.seed, "runs": what,
                                                            "threads": bench.threads})
            keys[(spec.name, g)] = key
            tasks.append(Task(key, f"{spec.name} / {g}", "generated", generated_task,
                              {"generator": g, "seed": spec.seed, "out": str(out), "variants": list(variants),
                               "bench": bench_d, "name": spec.name},
                              deps={"rendered": render.key}, threads=bench.threads, priority=1))
    return tasks, keys


def run_generated(args, bench, specs, cache: Path, out: Path) -> int:
    """``uapose bench --start generated``: the tasks through the cluster (resumable like the suite's)."""
    from ..core.batch import ClusterSettings, TaskStore, finish, outcome_fields, run_tasks, tqdm_progress
    from ..core.io_utils import json_safe
    from ._settings import dataclass_from_args

    generators = args.generators or list(GENERATORS)
    variants = [v for v in (args.variants or ["full", "baseline"]) if v in ("full", "baseline")]
    store = TaskStore(out)
    # One plan over every generator: this command runs its generators' tasks, and the report covers every
    # generator's finished tasks in this folder (two commands, one per generator, keep each other's rows).
    all_tasks, report_keys = generated_plan(specs, list(GENERATORS), variants, bench, cache, out)
    keys = {k: key for k, key in report_keys.items() if k[1] in generators}
    tasks = [t for t in all_tasks if t.kind != "generated" or t.key in keys.values()]
    print(f"bench: single-image start, {len(specs)} sequences x {len(generators)} generators ({', '.join(generators)}) "
          f"x {', '.join(variants)}; {len(tasks)} tasks; results -> {out}", flush=True)
    results: dict = {"bench": dataclasses.asdict(bench), "generators": generators, "variants": variants,
                     "sequences": [s.name for s in specs], "runs": {}, "paper": PAPER_GENERATED}
    t_all = time.perf_counter()

    def write(records: dict) -> None:
        results["runs"] = {}
        for (name, g), key in report_keys.items():
            if (rec := records.get(key)) is not None:
                results["runs"].setdefault(name, {})[g] = rec["result"]["runs"]
        results["generators"] = [g for g in GENERATORS if any(g in r for r in results["runs"].values())]
        results["total_s"] = time.perf_counter() - t_all
        (out / "generated_results.json").write_text(json.dumps(json_safe(results), indent=1))
        (out / "generated_results.md").write_text(generated_markdown(results))

    update, close = tqdm_progress("bench")
    cluster = dataclass_from_args(ClusterSettings, args)
    # earlier commands' records too, unless --force runs them again
    finished = {} if cluster.force else {k: r for k in report_keys.values() if (r := store.done(k)) is not None}

    def on_progress(p) -> None:
        update(p)
        rec = p.last  # the latest finished task, passed again with every later update
        if rec is not None and rec.get("status") == "done" and rec["key"] in keys.values() and rec["key"] not in finished:
            finished[rec["key"]] = rec
            for v, r in rec["result"]["runs"].items():
                print(f"bench: {rec['label']:>34} {v:>9}: ADD {r['add_auc']:6.2f}  ADD-S {r['adds_auc']:6.2f}  "
                      f"rebuilds {r['n_rebuild']:2d}  scale error {100 * r['scale_error']:+.1f}%  "
                      f"T_gen at {r['switch_frame']}", flush=True)
            write(finished)

    try:
        outcome = run_tasks(tasks, store, cluster, on_progress)
    finally:
        close()
    results.update(outcome_fields(outcome))
    # this command's records (a remote worker's may not be in the local store), and whatever another command
    # finished meanwhile
    write({**{k: r for k in report_keys.values() if (r := store.done(k)) is not None}, **outcome.records})
    print((out / "generated_results.md").read_text())
    return finish(outcome, f"bench --start generated ({results['total_s'] / 60:.1f} min)",
                  f"{out / 'generated_results.json'}, {out / 'generated_results.md'}")


def generated_markdown(results: dict) -> str:
    from .bench import _f, _mean

    lines = ["# Single-image start (generated mesh) on the development suite", "",
             f"{len(results['sequences'])} sequences: {', '.join(results['sequences'])}. Reference: refs/rgb/000000.png "
             "with its mask (RGB only). Baseline = the rescaled generated mesh as a fixed model. AUC of ADD / ADD-S "
             "(0-10 cm, x100) after frame-0 alignment, CD in cm, scale error of the rescale (simulated: exact; "
             "inflation: rescaled diameter against the scan's). Means over the sequences finished so far.", "",
             "| generator | variant | ADD | ADD-S | CD | N_rebuild | scale error (mean abs) |", "|---|---|---|---|---|---|---|"]
    for g in results["generators"]:
        for v in results["variants"]:
            rs = [results["runs"][s][g][v] for s in results["sequences"] if v in results["runs"].get(s, {}).get(g, {})]
            if not rs:
                continue
            lines.append(f"| {g} | {v} | {_f(_mean([r['add_auc'] for r in rs]))} | "
                         f"{_f(_mean([r['adds_auc'] for r in rs]))} | {_f(_mean([r['cd_cm'] for r in rs]), 3)} | "
                         f"{sum(r['n_rebuild'] for r in rs)} | "
                         f"{100 * _mean([abs(r['scale_error']) for r in rs]):.1f}% |")
    lines += ["", "Not comparable, for orientation only: the paper's figures (real YCB-Video subset, InstantMesh meshes, "
              "FoundationPose's networks on an RTX 3090; supplementary C):", "",
              "| paper | ADD | ADD-S | CD |", "|---|---|---|---|"]
    for v, name in (("baseline", "FoundationPose, generated mesh"), ("full", "UA-Pose")):
        p = PAPER_GENERATED[v]
        lines.append(f"| {name} | {p['add_auc']} | {p['adds_auc']} | {p['cd_cm']} |")
    lines += ["", "| sequence | generator | variant | ADD | ADD-S | CD | N_rebuild | scale error | viewpoint error | "
              "T_gen frame | prepare (s) | wall (s) |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in results["sequences"]:
        for g, vs in results["runs"].get(s, {}).items():
            for v, r in vs.items():
                vp = r.get("viewpoint_error_deg")
                lines.append(f"| {s} | {g} | {v} | {_f(r['add_auc'])} | {_f(r['adds_auc'])} | {_f(r['cd_cm'], 3)} | "
                             f"{r['n_rebuild']} | {100 * r['scale_error']:+.1f}% | {'-' if vp is None else f'{vp:.1f} deg'} | "
                             f"{r.get('switch_frame')} | {r['prepare_s']:.0f} | {r['wall_s']:.0f} |")
    lines += ["", f"This command's wall time: {results.get('total_s', 0) / 60:.1f} min (finished tasks of earlier commands not counted).", ""]
    return "\n".join(lines)
