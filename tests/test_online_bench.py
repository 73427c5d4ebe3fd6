"""``uapose bench`` bookkeeping on hand-made run results: means, totals, the Table 2 / 4 layout, plots."""

import json


from uapose.cli.bench import PAPER, aggregate, plot_adds_curves, results_markdown, suite, write_results


def _run(add, adds, cd, n, errs):
    return {"add_auc": add, "adds_auc": adds, "cd_cm": cd, "n_rebuild": n, "wall_s": 10.0,
            "timings": {"median_frame_ms": 40.0, "median_rebuild_s": 12.0 if n else None},
            "rebuild_frames": list(range(n)), "per_frame_add_m": errs, "per_frame_adds_m": errs}


def test_aggregate_and_tables(tmp_path):
    per_run = {"full": {"a": _run(90, 95, 0.5, 3, [0.001] * 4), "b": _run(80, 91, 0.7, 5, [0.002] * 4)},
               "baseline": {"a": _run(60, 80, 0.9, 0, [0.05] * 4), "b": _run(70, 84, None, 0, [float("inf")] * 4)},
               "complete_every_insert": {"a": _run(85, 92, 0.6, 9, [0.003] * 4)}}
    agg = aggregate(per_run)
    assert agg["full"]["add_auc"] == 85 and agg["full"]["adds_auc"] == 93 and abs(agg["full"]["cd_cm"] - 0.6) < 1e-12
    assert agg["full"]["n_rebuild"] == 8  # summed over sequences, as the paper's N_rebuild
    assert agg["baseline"]["cd_cm"] == 0.9  # a missing CD is left out of the mean
    results = {"quick": False, "bench": {"frames": 4, "refs": 2}, "sequences": ["a", "b"], "variants": agg,
               "machine": {"cpu_count": 2, "python": "3.11"}, "initial_build_s": None}
    md = results_markdown(results)
    assert "| Ours (UA-Pose) | 2 references | Yes | 85.00 | 93.00 | 0.600 | 8 |" in md
    assert "| w/o uncertainty-aware object completion (`complete_every_insert`) | 85.00 | 92.00 | 0.600 | 9 |" in md
    assert "FoundationPose-style" not in md and "uncertainty-agnostic baseline" in md
    # The paper's figures only in their own, labelled table, after ours; never in brackets beside ours.
    paper = md.index("(paper, real YCBInEOAT, RTX 3090)")
    assert paper > md.index("| Ours (UA-Pose) |") and "[" not in md[:paper].replace("![", "")
    assert f"| UA-Pose, Table 2 / 4 | {PAPER['full']['add_auc']} |" in md[paper:]
    assert "--model-seed" not in md  # the default seed goes unsaid; another one is named
    assert "SDF seed (`--model-seed`): **2**" in results_markdown({**results, "bench": {"frames": 4, "refs": 2, "model_seed": 2}})
    assert "--tracker-" not in md  # default tracker settings go unsaid; changed ones are named with their flags
    tuned = results_markdown({**results, "masks": "first", "tracker": {"occluder_margin": 0.015, "luma_bins": 8}})
    assert "`--tracker-occluder-margin 0.015`" in tuned and "luma-bins" not in tuned
    write_results(tmp_path, results)
    back = json.loads((tmp_path / "results.json").read_text())
    assert back["variants"]["baseline"]["per_sequence"]["b"]["cd_cm"] is None
    p = plot_adds_curves(per_run, tmp_path / "curves.png")
    assert p.stat().st_size > 1000


def test_suite_seeds_fixed_per_sequence():
    full = {s.name: s.seed for s in suite(["006_mustard_bottle", "005_tomato_soup_can"], ["robot", "hand"])}
    quick = {s.name: s.seed for s in suite(["005_tomato_soup_can"], ["robot"])}
    assert quick["tomato_soup_can_robot"] == full["tomato_soup_can_robot"]  # a subset renders the same sequence
    assert len(set(full.values())) == 4


def test_scan_names_may_leave_out_their_ycb_number(monkeypatch, tmp_path):
    from uapose.core.assets import ycb_name

    for name in ("005_tomato_soup_can", "006_mustard_bottle", "106_mustard_bottle_twin"):
        (tmp_path / "assets" / "ycb" / name).mkdir(parents=True)
    monkeypatch.setenv("UAPOSE_SHARED", str(tmp_path))
    assert ycb_name("tomato_soup_can") == "005_tomato_soup_can"
    assert ycb_name("005_tomato_soup_can") == "005_tomato_soup_can"
    assert ycb_name("mustard_bottle_twin") == "106_mustard_bottle_twin"
    assert ycb_name("banana") == "banana"  # no scan: left for ycb_mesh's error to name
    (tmp_path / "assets" / "ycb" / "206_mustard_bottle").mkdir()
    assert ycb_name("mustard_bottle") == "mustard_bottle"  # two scans match: never a guess


def test_plan_keys_follow_content_and_settings(tmp_path):
    import dataclasses

    from conftest import ycb_mesh_path

    from uapose.cli.bench import BenchSettings, plan

    ycb_mesh_path("006_mustard_bottle")
    specs = suite(["006_mustard_bottle", "005_tomato_soup_can"], ["robot"])
    a = plan(specs, ["full", "baseline", "o3d_model"], BenchSettings(), tmp_path / "c", tmp_path / "o", "given", False)
    keys = [t.key for t in a.tasks]
    assert len(keys) == len(set(keys)) == 2 * (2 + 3)  # render + model + 3 runs per sequence
    again = plan(specs, ["full", "baseline", "o3d_model"], BenchSettings(), tmp_path / "c", tmp_path / "o", "given", False)
    assert [t.key for t in again.tasks] == keys  # stable: a rerun finds its finished tasks
    # Another SDF step count: new models and runs (they depend on it), the same renders.
    other = plan(specs, ["full", "baseline", "o3d_model"], dataclasses.replace(BenchSettings(), model_steps=200),
                 tmp_path / "c", tmp_path / "o", "given", False)
    changed = {t.kind for t, u in zip(a.tasks, other.tasks) if t.key != u.key}
    assert changed == {"model", "run"} and all(t.key == u.key for t, u in zip(a.tasks, other.tasks) if t.kind == "render")
    # Another SDF seed likewise: its models and runs are another realisation, on the same renders.
    seeded = plan(specs, ["full", "baseline"], dataclasses.replace(BenchSettings(), model_seed=1),
                  tmp_path / "c", tmp_path / "o", "given", False)
    plain = [t for t in a.tasks if t.kind != "peer"]
    assert len(plain) == len(seeded.tasks) and all((t.key == u.key) == (t.kind == "render") for t, u in zip(plain, seeded.tasks))
    # Other mask tracker settings change only our runs (the peers have no tracker), never renders or models.
    from uapose.core.masks.settings import MaskTrackerSettings

    tuned = plan(specs, ["full", "baseline", "o3d_model"], BenchSettings(), tmp_path / "c", tmp_path / "o", "first",
                 False, tracker_settings=MaskTrackerSettings(occluder_margin=0.015))
    first = plan(specs, ["full", "baseline", "o3d_model"], BenchSettings(), tmp_path / "c", tmp_path / "o", "first", False)
    assert len(tuned.tasks) == len(first.tasks)
    assert {t.kind for t, u in zip(first.tasks, tuned.tasks) if t.key != u.key} == {"run"}
    assert all(t.kwargs["tracker"]["occluder_margin"] == 0.015 for t in tuned.tasks if t.kind == "run")
    # Another mask mode changes the runs, not the renders; each run's RUN folder carries its key.
    seg = plan(specs, ["full"], BenchSettings(), tmp_path / "c", tmp_path / "o", "first", False)
    assert seg.runs[("mustard_bottle_robot", "full")][0] != a.runs[("mustard_bottle_robot", "full")][0]
    key, run_dir = a.runs[("mustard_bottle_robot", "full")]
    assert run_dir.name == key.rsplit("/", 1)[1]


def test_generated_plan_shares_the_suites_renders_and_keys_its_tasks(tmp_path):
    import dataclasses

    from conftest import ycb_mesh_path

    from uapose.cli.bench import BenchSettings, plan
    from uapose.cli.bench_generated import generated_plan

    ycb_mesh_path("006_mustard_bottle")
    specs = suite(["006_mustard_bottle", "005_tomato_soup_can"], ["robot"])
    tasks, keys = generated_plan(specs, ["simulated", "inflation"], ["full", "baseline"], BenchSettings(),
                                 tmp_path / "c", tmp_path / "o")
    suite_renders = {t.key for t in plan(specs, ["full"], BenchSettings(), tmp_path / "c", tmp_path / "o", "given",
                                         False).tasks if t.kind == "render"}
    assert {t.key for t in tasks if t.kind == "render"} == suite_renders  # one cache, rendered once for both benches
    gen = [t for t in tasks if t.kind == "generated"]
    assert len(gen) == len(set(keys.values())) == 4 and {t.key for t in gen} == set(keys.values())
    assert all(set(t.deps.values()) <= suite_renders for t in gen)  # a task waits for its sequence only
    again, _ = generated_plan(specs, ["simulated", "inflation"], ["full", "baseline"], BenchSettings(),
                              tmp_path / "c", tmp_path / "o")
    assert [t.key for t in again] == [t.key for t in tasks]  # stable: a rerun skips finished tasks
    fewer, fewer_keys = generated_plan(specs, ["simulated"], ["full"], BenchSettings(), tmp_path / "c", tmp_path / "o")
    assert fewer_keys[("mustard_bottle_robot", "simulated")] != keys[("mustard_bottle_robot", "simulated")]
    other, other_keys = generated_plan(specs, ["simulated"], ["full", "baseline"],
                                       dataclasses.replace(BenchSettings(), model_steps=200), tmp_path / "c", tmp_path / "o")
    assert other_keys[("mustard_bottle_robot", "simulated")] != keys[("mustard_bottle_robot", "simulated")]


def test_generated_report_keeps_the_other_generators_finished_rows(tmp_path):
    """Two commands on one folder, one per generator: each report has both generators' finished tasks."""
    import json

    from conftest import ycb_mesh_path

    from uapose.cli import main
    from uapose.cli.bench import BenchSettings
    from uapose.cli.bench_generated import generated_plan
    from uapose.core.batch import TaskStore

    ycb_mesh_path("006_mustard_bottle")
    out, cache = tmp_path / "o", tmp_path / "c"
    specs = suite(["006_mustard_bottle"], ["robot"])
    tasks, keys = generated_plan(specs, ["simulated", "inflation"], ["full", "baseline"], BenchSettings(), cache, out)
    store = TaskStore(out)
    adds = {"simulated": 91.0, "inflation": 42.0}
    for t in tasks:  # every task finished earlier (by "another command"): nothing runs now
        run = {"add_auc": adds.get(t.kwargs.get("generator"), 0.0), "adds_auc": 95.0, "cd_cm": 0.2, "n_rebuild": 1,
               "scale_error": 0.01, "prepare_s": 1.0, "wall_s": 2.0}
        rec = {"key": t.key, "label": t.label, "status": "done",
               "result": {"runs": {"full": run, "baseline": run}} if t.kind == "generated" else {"seq": str(cache)}}
        store.path(t.key).parent.mkdir(parents=True, exist_ok=True)
        store.path(t.key).write_text(json.dumps(rec))
    rc = main(["bench", "--start", "generated", "--generators", "simulated", "--objects", "006_mustard_bottle",
               "--motions", "robot", "--out", str(out), "--cache", str(cache), "--cluster", "local:1"])
    assert rc == 0
    report = json.loads((out / "generated_results.json").read_text())
    runs = report["runs"]["mustard_bottle_robot"]
    assert runs["simulated"]["full"]["add_auc"] == 91.0 and runs["inflation"]["full"]["add_auc"] == 42.0
    assert report["generators"] == ["simulated", "inflation"]
    assert "| inflation | full | 42.00 |" in (out / "generated_results.md").read_text()
