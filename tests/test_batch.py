"""``core.batch``: tasks on a Dask LocalCluster survive a killed worker, none runs twice, a rerun does no work,
failures are listed and do not stop the others. References: values computed here directly (x * x), and
marker files the tasks leave (one per start, one per finish)."""

import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from uapose.core.batch import ClusterSettings, Task, TaskStore, run_tasks


def square(x: int, marks: str, key: str, sleep: float = 0.0, unused: dict | None = None) -> dict:
    """A cheap task that leaves a marker when it starts (with its process id) and when it finishes."""
    Path(marks, f"{key}.{os.getpid()}.{time.monotonic_ns()}.start").touch()
    time.sleep(sleep)
    if x < 0:
        raise ValueError(f"negative input {x}")
    Path(marks, f"{key}.{os.getpid()}.{time.monotonic_ns()}.finish").touch()
    return {"value": x * x}


def total(marks: str, key: str, a: dict, b: dict) -> dict:
    Path(marks, f"{key}.{os.getpid()}.{time.monotonic_ns()}.finish").touch()
    return {"value": a["value"] + b["value"]}


def _tasks(marks: Path, xs: list[int], slow: int) -> list[Task]:
    tasks = [Task(f"sq/{x}", f"square {x}", "square", square,
                  {"x": x, "marks": str(marks), "key": f"sq_{x}", "sleep": 4.0 if x == slow else 0.3}) for x in xs]
    tasks.append(Task("sum/2+3", "sum 2 3", "sum", total, {"marks": str(marks), "key": "sum"},
                      deps={"a": "sq/2", "b": "sq/3"}))
    return tasks


def _count(marks: Path, key: str, what: str) -> int:
    return len(list(marks.glob(f"{key}.*.{what}")))


@pytest.fixture
def by_value():
    cloudpickle = pytest.importorskip("cloudpickle")
    pytest.importorskip("distributed")
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    yield
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.mark.slow
def test_killed_worker_task_is_retried_and_rerun_does_nothing(tmp_path, by_value):
    marks = tmp_path / "marks"
    marks.mkdir()
    xs = [1, 2, 3, 4, 5, 6]
    store = TaskStore(tmp_path / "out")
    tasks = _tasks(marks, xs, slow=4)
    box: dict = {}
    th = threading.Thread(target=lambda: box.update(out=run_tasks(tasks, store, ClusterSettings(cluster="local:2"))))
    th.start()
    # Kill the worker process that runs the slow task while it runs it.
    deadline = time.monotonic() + 120
    while not list(marks.glob("sq_4.*.start")) and time.monotonic() < deadline:
        time.sleep(0.05)
    starts = list(marks.glob("sq_4.*.start"))
    assert starts, "the slow task never started"
    pid = int(starts[0].name.split(".")[1])
    assert pid != os.getpid()
    os.kill(pid, signal.SIGKILL)
    th.join(timeout=240)
    assert not th.is_alive()
    out = box["out"]
    assert not out.failed
    assert _count(marks, "sq_4", "start") == 2  # the killed attempt and its retry
    assert {int(p.name.split(".")[1]) for p in marks.glob("sq_4.*.finish")} != {pid}
    for x in xs:  # every result, each finished once, equal to the reference
        assert out.records[f"sq/{x}"]["result"]["value"] == x * x
        assert store.done(f"sq/{x}")["result"]["value"] == x * x
        assert _count(marks, f"sq_{x}", "finish") == 1
    assert out.records["sum/2+3"]["result"]["value"] == 13 and _count(marks, "sum", "finish") == 1
    assert sorted(out.ran) == sorted(t.key for t in tasks)
    # The same command again does no work.
    n_marks = len(list(marks.iterdir()))
    again = run_tasks(tasks, store, ClusterSettings(cluster="local:2"))
    assert again.ran == [] and sorted(again.skipped) == sorted(t.key for t in tasks)
    assert len(list(marks.iterdir())) == n_marks
    assert again.records["sum/2+3"]["result"]["value"] == 13


@pytest.mark.slow
def test_no_task_waits_behind_a_busy_worker_while_another_idles(tmp_path, by_value):
    """A long task holds one worker; three tasks become ready at once while both workers are busy. Each must
    run on the other worker as it frees up, before the long task ends (none queued behind it)."""
    marks = tmp_path / "marks"
    marks.mkdir()

    def sq(x: int, sleep: float) -> Task:
        return Task(f"sq/{x}", f"square {x}", "square", square, {"x": x, "marks": str(marks), "key": f"sq_{x}",
                                                                 "sleep": sleep})

    tasks = [sq(9, 8.0), sq(1, 0.5)]
    for x, sleep in ((2, 0.8), (3, 0.8), (4, 0.8)):  # ready when sq/1 ends, while sq/9 runs
        t = sq(x, sleep)
        tasks.append(Task(t.key, t.label, t.kind, t.fn, t.kwargs, deps={"unused": "sq/1"}))
    out = run_tasks(tasks, TaskStore(tmp_path / "out"), ClusterSettings(cluster="local:2"))
    assert not out.failed and len(out.records) == 5

    def when(key: str, what: str) -> tuple[int, int]:
        (p,) = marks.glob(f"{key}.*.{what}")
        return int(p.name.split(".")[1]), int(p.name.split(".")[2])

    long_pid, long_end = when("sq_9", "finish")
    for x in (2, 3, 4):
        pid, t = when(f"sq_{x}", "finish")
        assert pid != long_pid and t < long_end, f"sq_{x} waited behind the long task"


@pytest.mark.parametrize("cluster", ["none", pytest.param("local:2", marks=pytest.mark.slow)])
def test_failures_are_listed_and_do_not_stop_the_others(tmp_path, cluster, request):
    if cluster != "none":
        request.getfixturevalue("by_value")
    marks = tmp_path / "marks"
    marks.mkdir()
    store = TaskStore(tmp_path / "out")
    tasks = [Task(f"sq/{x}", f"square {x}", "square", square, {"x": x, "marks": str(marks), "key": f"sq_{x}"})
             for x in (-2, 3, 4)]
    tasks.append(Task("sum", "sum", "sum", total, {"marks": str(marks), "key": "sum"}, deps={"a": "sq/-2", "b": "sq/3"}))
    out = run_tasks(tasks, store, ClusterSettings(cluster=cluster))
    assert set(out.failed) == {"sq/-2", "sum"}
    assert "negative input -2" in out.failed["sq/-2"]["error"]
    assert "square -2" in out.failed["sum"]["error"]
    assert out.records["sq/3"]["result"]["value"] == 9 and out.records["sq/4"]["result"]["value"] == 16
    assert store.failure("sq/-2")["traceback"].strip().endswith("ValueError: negative input -2")
    status = store.status()
    assert len(status["done"]) == 2 and len(status["failed"]) == 1 and len(status["pending"]) == 1
    # A rerun retries the failed task only (the finished ones are skipped).
    again = run_tasks(tasks, store, ClusterSettings(cluster="none"))
    assert sorted(again.skipped) == ["sq/3", "sq/4"] and set(again.failed) == {"sq/-2", "sum"}
    assert _count(marks, "sq_3", "start") == 1 and _count(marks, "sq_-2", "start") == 2


def test_force_reruns_and_bad_cluster_is_a_user_error(tmp_path):
    from uapose.core.errors import UserError

    marks = tmp_path / "marks"
    marks.mkdir()
    store = TaskStore(tmp_path / "out")
    tasks = [Task("sq/3", "square 3", "square", square, {"x": 3, "marks": str(marks), "key": "sq_3"})]
    run_tasks(tasks, store, ClusterSettings(cluster="none"))
    run_tasks(tasks, store, ClusterSettings(cluster="none", force=True))
    assert _count(marks, "sq_3", "finish") == 2
    with pytest.raises(UserError, match="local:N"):
        run_tasks(tasks, store, ClusterSettings(cluster="local:zero"))


def test_estimate_from_task_times():
    from uapose.core.batch import estimate

    recs = {"a": {"wall_s": 10.0}, "b": {"wall_s": 30.0}, "c": {"wall_s": 2000.0}}  # 3 tasks of 2 sequences
    rows = {r["workers"]: r["hours"] for r in estimate(recs, 2, target=100, workers=(1, 4, 1000))}
    assert rows[1] == pytest.approx(100 * 1020 / 3600)  # 100 sequences x 1020 s of work each
    assert rows[4] == pytest.approx(100 * 1020 / 4 / 3600)
    assert rows[1000] == pytest.approx(2000 / 3600)  # never below the longest task


def test_status_says_what_runs_where_and_ignores_a_dead_runs_marker(tmp_path):
    import json
    import subprocess

    marks = tmp_path / "marks"
    marks.mkdir()
    store = TaskStore(tmp_path / "out")
    tasks = [Task("sq/5", "square 5", "square", square, {"x": 5, "marks": str(marks), "key": "sq_5", "sleep": 3.0}),
             Task("sq/6", "square 6", "square", square, {"x": 6, "marks": str(marks), "key": "sq_6"})]
    runner = threading.Thread(target=run_tasks, args=(tasks, store, ClusterSettings(cluster="none")))
    runner.start()
    seen = None
    for _ in range(100):
        time.sleep(0.05)
        seen = store.status()
        if seen["running"]:
            break
    runner.join()
    assert [t["key"] for t in seen["running"]] == ["sq/5"]
    assert str(os.getpid()) in seen["running"][0]["where"] and seen["running"][0]["started"]
    after = store.status()
    assert after["running"] == [] and len(after["done"]) == 2
    # a marker left by a process that is gone (a killed run) is not "running"
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = store.running_path("sq/6")
    stale.write_text(json.dumps({"host": __import__("socket").gethostname(), "pid": int(gone.stdout), "worker": "local",
                                 "started": "2026-01-01 00:00:00"}))
    store.path("sq/6").unlink()
    assert store.running("sq/6") is None and [t["key"] for t in store.status()["pending"]] == ["sq/6"]


def test_each_record_says_which_code_made_it(tmp_path):
    from uapose import __version__
    from uapose.core.batch import code_version

    store = TaskStore(tmp_path / "out")
    marks = tmp_path / "marks"
    marks.mkdir()
    run_tasks([Task("sq/7", "square 7", "square", square, {"x": 7, "marks": str(marks), "key": "sq_7"})], store,
              ClusterSettings(cluster="none"))
    code = store.done("sq/7")["code"]
    assert code == code_version() and code.startswith(__version__)
