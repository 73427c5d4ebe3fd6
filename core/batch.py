"""Many tasks on a Dask cluster, resumable (``uapose batch``, ``uapose bench``; ``docs/batch.md``).

A :class:`Task` is a top-level function, its keyword arguments and a *key* made from its inputs' content and
its settings (the caller builds it: ``cli/bench.py``, ``cli/batch.py``). :func:`run_tasks` runs a list of
tasks with ``dask.distributed`` and keeps every outcome in a :class:`TaskStore` (``DIR/tasks/``):

- ``tasks/<key>.json``: a finished task (its result, the worker and host that ran it, its wall time);
  written atomically by the worker at the end of the task, so a task that did not finish has none;
- ``tasks/<key>.failed.json``: a task that raised (the error and its traceback); retried by the next run.

A rerun skips every task that has its ``.json`` (``force`` reruns them). A task whose worker dies is retried
by the Dask scheduler on another worker (``distributed.scheduler.allowed-failures``, 3 by default); its result
file is still written once, by the attempt that finishes. A task that raises is not retried (it would raise
again); the tasks that need its result are reported as failed with "needs <label>", the others go on.

Where tasks run (:class:`ClusterSettings`): ``local:N`` (a ``LocalCluster`` of N worker processes, one task
at a time each), ``tcp://HOST:8786`` (a running ``dask scheduler`` with ``dask worker`` processes, possibly
on other machines: the package installed there and the data paths shared), or ``none`` (in this process,
one task after another: the sequential reference). The default is a LocalCluster sized to the machine:
one worker per ``threads`` cores.
"""

from __future__ import annotations

import functools
import os
import socket
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .errors import UserError
from .io_utils import atomic_write_json


@dataclass(frozen=True)
class Task:
    """One unit of work, named by a key made from the content of its inputs and its settings."""

    key: str
    """Unique and stable: the same inputs and settings give the same key (a path-like string: ``run/a/full-1f2e``)."""
    label: str
    """For people: ``mustard_bottle_robot / full``."""
    kind: str
    """``render``, ``model``, ``run`` ...: the report groups timings by it."""
    fn: Callable[..., dict]
    """A top-level (importable) function returning a JSON-able dict."""
    kwargs: dict = field(default_factory=dict)
    """Its keyword arguments (picklable)."""
    deps: dict = field(default_factory=dict)
    """{argument name: key of the task whose result that argument gets}."""
    threads: int = 1
    """torch and numba threads inside the task: the same in every process, so the numbers are too."""
    priority: int = 0
    """Among tasks ready to run, higher first (the bench: renders and models, then the main table's variants)."""


@dataclass
class ClusterSettings:
    """Where the tasks of ``uapose batch`` / ``uapose bench`` run, and whether finished ones run again."""

    cluster: str = field(default="", metadata={
        "help": "where tasks run: local:N (N local worker processes), tcp://HOST:8786 (a running 'dask scheduler'; "
                "see docs/batch.md), or none (this process, one after another); default: local, one worker per "
                "--threads cores"})
    memory_per_worker: str = field(default="auto", metadata={
        "help": "memory limit of each local worker, e.g. 6GiB (auto: the machine's memory / N); a worker over it is "
                "restarted and its task retried elsewhere"})
    force: bool = field(default=False, metadata={"help": "rerun tasks that already finished (their results are replaced)"})


# ------------------------------------------------------------------------------------------ the store


class TaskStore:
    """Finished and failed tasks under ``root/tasks/`` (one JSON file per key), and the plan of the last run."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def path(self, key: str) -> Path:
        return self.root / "tasks" / f"{key}.json"

    def failed_path(self, key: str) -> Path:
        return self.root / "tasks" / f"{key}.failed.json"

    def running_path(self, key: str) -> Path:
        """Written when a task starts, removed when it ends: ``--status`` lists what runs where."""
        return self.root / "tasks" / f"{key}.running.json"

    def running(self, key: str) -> dict | None:
        """Where and since when the task runs; None when it does not (a marker whose process on this host
        is gone is stale: a killed run)."""
        import json

        p = self.running_path(key)
        try:
            rec = json.loads(p.read_text())
        except (OSError, ValueError):
            return None
        if rec.get("host") == socket.gethostname():
            try:
                os.kill(int(rec["pid"]), 0)
            except (ProcessLookupError, ValueError, KeyError):
                return None
            except PermissionError:
                pass
        return rec

    def done(self, key: str) -> dict | None:
        """The record of a finished task, None when it has not finished."""
        import json

        p = self.path(key)
        return json.loads(p.read_text()) if p.is_file() else None

    def failure(self, key: str) -> dict | None:
        import json

        p = self.failed_path(key)
        return json.loads(p.read_text()) if p.is_file() else None

    def write_plan(self, tasks: list[Task], cluster: str) -> None:
        """``root/plan.json``: every task of this run (key, label, kind, deps), for ``--status``."""
        atomic_write_json(self.root / "plan.json", {
            "cluster": cluster, "written": time.strftime("%Y-%m-%d %H:%M:%S"),
            "tasks": [{"key": t.key, "label": t.label, "kind": t.kind, "deps": dict(t.deps)} for t in tasks]})

    def status(self) -> dict:
        """Where the planned run stands: counts of done / failed / not finished, the failures with their errors."""
        import json

        plan_path = self.root / "plan.json"
        if not plan_path.is_file():
            raise UserError(f"{plan_path}: missing (no batch or bench was started with --out {self.root})")
        plan = json.loads(plan_path.read_text())["tasks"]
        done, failed, running, pending = [], [], [], []
        for t in plan:
            if self.path(t["key"]).is_file():
                done.append(t)
            elif (r := self.running(t["key"])) is not None:
                running.append({**t, "where": f"{r.get('host')} pid {r.get('pid')} ({r.get('worker')})",
                                "started": r.get("started")})
            elif (f := self.failure(t["key"])) is not None:
                failed.append({**t, "error": f.get("error")})
            else:
                pending.append(t)
        return {"n_tasks": len(plan), "done": done, "failed": failed, "running": running, "pending": pending}


def _mkdirs(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)


# ------------------------------------------------------------------------------------------ one task


@functools.cache
def code_version() -> str:
    """The package's version and, in a git checkout, its commit (``0.2.0+233986d``, ``-dirty`` with local
    changes): task keys name inputs and settings, not code, so each record says which code made it."""
    import subprocess

    from .. import __version__

    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=7"],
                             capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{__version__}+{rev}" if rev else __version__


def _where() -> dict:
    try:
        from distributed import get_worker

        worker = get_worker().address
    except (ImportError, ValueError):
        worker = "local"
    return {"worker": worker, "host": socket.gethostname(), "pid": os.getpid(), "code": code_version()}


def _peak_rss_mb() -> float | None:
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    except (ImportError, OSError):
        return None


def execute(task: Task, store_root: str, run_id: str, *dep_records: dict) -> dict:
    """Run one task (on a worker or here) and write its record; a raising task writes its ``.failed.json``.

    Idempotent within one :func:`run_tasks` call (``run_id``): when Dask runs it again because the worker that
    held its result died before the client fetched it, the record already written is returned, not recomputed.
    """
    import numba
    import torch

    store = TaskStore(store_root)
    if (done := store.done(task.key)) is not None and done.get("run_id") == run_id:
        return done
    torch.set_num_threads(max(1, task.threads))
    numba.set_num_threads(max(1, min(task.threads, numba.config.NUMBA_NUM_THREADS)))
    args = {name: rec["result"] for name, rec in zip(task.deps, dep_records)}
    started = time.time()
    t = time.perf_counter()
    base = {"key": task.key, "label": task.label, "kind": task.kind, "run_id": run_id, **_where(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(started))}
    _mkdirs(store.running_path(task.key))
    atomic_write_json(store.running_path(task.key), base)
    try:
        result = task.fn(**task.kwargs, **args)
    except BaseException as e:
        store.running_path(task.key).unlink(missing_ok=True)
        _mkdirs(store.failed_path(task.key))
        atomic_write_json(store.failed_path(task.key), {
            **base, "status": "failed", "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(),
            "wall_s": time.perf_counter() - t})
        raise
    record = {**base, "status": "done", "wall_s": time.perf_counter() - t, "peak_rss_mb": _peak_rss_mb(),
              "result": result}
    _mkdirs(store.path(task.key))
    atomic_write_json(store.path(task.key), record)
    store.failed_path(task.key).unlink(missing_ok=True)
    store.running_path(task.key).unlink(missing_ok=True)
    return record


# ------------------------------------------------------------------------------------------ many tasks


@dataclass
class Progress:
    """What :func:`run_tasks` reports to its callback after each change (a progress bar draws it)."""

    total: int
    """Tasks this run executes (finished ones skipped)."""
    done: int = 0
    failed: int = 0
    running: int = 0
    """Tasks the workers are executing now (from the scheduler: assigned tasks, at most one per worker thread)."""
    last: dict | None = None
    """The record (or failure) that just arrived."""


@dataclass
class BatchOutcome:
    """What a :func:`run_tasks` call did."""

    records: dict
    """{key: record} of every finished task (this run's and the skipped ones)."""
    failed: dict
    """{key: {"label", "error"}} of the tasks that did not finish."""
    skipped: list
    """Keys that had finished before (not run again)."""
    ran: list
    """Keys this run executed to the end."""
    cluster: str
    """Where they ran (``none``, ``local:N``, a scheduler address)."""
    workers: int = 0


def cluster_spec(settings: ClusterSettings, threads: int) -> str:
    """The cluster to use: the setting, or ``local:N`` with one worker per ``threads`` cores."""
    if settings.cluster:
        return settings.cluster
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return f"local:{max(1, cores // max(1, threads))}"


def _check_spec(spec: str) -> None:
    ok = spec == "none" or spec.startswith(("tcp://", "tls://", "inproc://")) or (
        spec.startswith("local:") and spec[6:].isdigit() and int(spec[6:]) >= 1)
    if not ok:
        raise UserError(f"--cluster {spec!r}: expected local:N (N >= 1), tcp://HOST:PORT or none")


def run_tasks(tasks: list[Task], store: TaskStore, settings: ClusterSettings | None = None,
              on_progress: Callable[[Progress], None] | None = None) -> BatchOutcome:
    """Run ``tasks`` (in dependency order: a task's deps come before it) where ``settings`` say; skip finished ones.

    Nothing stops at a failure: the failed task and the tasks that need it are in ``BatchOutcome.failed``.
    """
    settings = settings or ClusterSettings()
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("run_tasks: duplicate task keys")
    threads = max((t.threads for t in tasks), default=1)
    spec = cluster_spec(settings, threads)
    _check_spec(spec)
    store.root.mkdir(parents=True, exist_ok=True)
    store.write_plan(tasks, spec)
    records: dict[str, dict] = {}
    skipped = []
    if not settings.force:
        for t in tasks:
            if (rec := store.done(t.key)) is not None:
                records[t.key] = rec
                skipped.append(t.key)
    todo = [t for t in tasks if t.key not in records]
    by_key = {t.key: t for t in tasks}
    for t in todo:
        missing = [k for k in t.deps.values() if k not in by_key]
        if missing:
            raise ValueError(f"run_tasks: {t.key} needs {missing}, which are not tasks of this run")
    progress = Progress(total=len(todo))
    outcome = BatchOutcome(records, {}, skipped, [], spec)
    if not todo:
        return outcome
    run_id = f"{socket.gethostname()}-{os.getpid()}-{time.time_ns()}"
    if spec == "none":
        _run_here(todo, store, outcome, progress, on_progress, by_key, run_id)
    else:
        _run_dask(todo, store, outcome, progress, on_progress, by_key, spec, settings, run_id)
    return outcome


def _failed_dep(t: Task, failed: dict, by_key: dict) -> str | None:
    for k in t.deps.values():
        if k in failed:
            return f"needs {by_key[k].label}, which failed"
    return None


def _note(outcome: BatchOutcome, progress: Progress, on_progress, key: str, record: dict | None = None,
          error: str | None = None, label: str = "") -> None:
    if record is not None:
        outcome.records[key] = record
        outcome.ran.append(key)
        progress.done += 1
        progress.last = record
    else:
        outcome.failed[key] = {"label": label, "error": error}
        progress.failed += 1
        progress.last = {"key": key, "label": label, "status": "failed", "error": error}
    if on_progress:
        on_progress(progress)


def _run_here(todo, store, outcome, progress, on_progress, by_key, run_id: str) -> None:
    # stable: within a priority the plan's order; a task's deps must have at least its priority
    for t in sorted(todo, key=lambda t: -t.priority):
        why = _failed_dep(t, outcome.failed, by_key)
        if why:
            _note(outcome, progress, on_progress, t.key, error=why, label=t.label)
            continue
        progress.running = 1
        try:
            rec = execute(t, str(store.root), run_id, *[outcome.records[k] for k in t.deps.values()])
        except KeyboardInterrupt:
            raise
        except Exception as e:
            progress.running = 0
            _note(outcome, progress, on_progress, t.key, error=f"{type(e).__name__}: {e}", label=t.label)
            continue
        progress.running = 0
        _note(outcome, progress, on_progress, t.key, record=rec)


def _worker_environ() -> dict:
    """Environment Dask's nanny sets in each worker: its default pins OMP/MKL/OpenBLAS to 1 thread; keep this
    process's values instead, so a worker computes what a sequential run computes (torch threads are set per task)."""
    env: dict[str, Any] = {"MALLOC_TRIM_THRESHOLD_": 65536}
    for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        if k in os.environ:
            env[k] = os.environ[k]
    return env


def _run_dask(todo, store, outcome, progress, on_progress, by_key, spec, settings: ClusterSettings, run_id: str) -> None:
    """Submit each task once its deps have finished, with their records as plain values: no result lives only in a
    worker's memory, so a dead worker never makes Dask recompute a finished task for its dependents."""
    import dask
    from distributed import Client, LocalCluster, wait

    cluster = None
    with dask.config.set({"distributed.nanny.pre-spawn-environ": _worker_environ()}):
        if spec.startswith("local:"):
            cluster = LocalCluster(n_workers=int(spec[6:]), threads_per_worker=1, processes=True,
                                   memory_limit=settings.memory_per_worker, dashboard_address=None,
                                   silence_logs=40)
            client = Client(cluster)
        else:
            try:
                client = Client(spec, timeout="20s")
            except OSError as e:
                raise UserError(f"--cluster {spec}: cannot reach the Dask scheduler ({e})") from None
    try:
        outcome.workers = len(client.scheduler_info().get("workers", {}))
        waiting = list(todo)
        futures: dict[Any, str] = {}  # future -> task key

        def free_slots() -> int:
            try:
                return sum(client.nthreads().values()) - len(futures)
            except OSError:
                return 0

        def submit_ready() -> None:
            # At most one task per worker thread is handed over: a task Dask queues on a busy worker stays there
            # (measured: a 10 s baseline waited 15 min behind a 20 min run while the other worker idled).
            slots = free_slots()
            for t in sorted(waiting, key=lambda t: -t.priority):  # stable: the plan's order among equals
                deps = list(t.deps.values())
                if any(k in outcome.failed for k in deps):
                    waiting.remove(t)
                    _note(outcome, progress, on_progress, t.key, error=_failed_dep(t, outcome.failed, by_key),
                          label=t.label)
                elif slots > 0 and all(k in outcome.records for k in deps):
                    slots -= 1
                    waiting.remove(t)
                    # retries=0: a task that raises would raise again; a dead worker's task is retried by the scheduler.
                    f = client.submit(execute, t, str(store.root), run_id, *[outcome.records[k] for k in deps],
                                      key=t.key, pure=False, retries=0, priority=t.priority)
                    futures[f] = t.key

        submit_ready()
        while futures or waiting:
            done = set()
            if not futures:  # no worker free yet (a scheduler whose workers are still joining)
                time.sleep(1.0)
            else:
                try:
                    done, _ = wait(list(futures), timeout=2, return_when="FIRST_COMPLETED")
                except TimeoutError:  # nothing finished in 2 s: refresh the running count
                    pass
            try:  # tasks on workers (one per worker thread, see submit_ready)
                progress.running = min(sum(len(v) for v in client.processing().values()), sum(client.nthreads().values()))
            except OSError:
                pass
            for f in done:
                key = futures.pop(f)
                t = by_key[key]
                if f.status == "finished":
                    _note(outcome, progress, on_progress, key, record=f.result())
                else:
                    exc = f.exception()
                    _note(outcome, progress, on_progress, key, error=f"{type(exc).__name__}: {exc}", label=t.label)
                f.release()
            if done or (waiting and free_slots() > 0):  # a task finished, or a worker joined
                submit_ready()
            if not done and on_progress:
                on_progress(progress)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ------------------------------------------------------------------------------------------ for the CLI


def tqdm_progress(desc: str) -> tuple[Callable[[Progress], None], Callable[[], None]]:
    """A progress callback drawing a tqdm bar over the tasks (done / running / failed), and its closer."""
    from tqdm import tqdm

    bar: dict = {}

    tty = sys.stderr.isatty()

    def update(p: Progress) -> None:
        if "bar" not in bar:
            # to a log file: a line when a task ends, or once a minute, not one every 2 s
            bar["bar"] = tqdm(total=p.total, desc=desc, unit="task", dynamic_ncols=True,
                              mininterval=0.1 if tty else 60.0)
            bar["n"], bar["t"] = -1, 0.0
        b = bar["bar"]
        n = p.done + p.failed
        if not tty and n == bar["n"] and time.monotonic() - bar["t"] < 60.0:
            return
        bar["n"], bar["t"] = n, time.monotonic()
        b.n = n
        b.set_postfix_str(f"running {p.running}, failed {p.failed}", refresh=False)
        if p.last is not None and p.last.get("status") == "failed":
            b.write(f"failed: {p.last['label']}: {p.last['error']}")
            p.last = None
        b.refresh()

    def close() -> None:
        if "bar" in bar:
            bar["bar"].close()

    return update, close


def failures_text(outcome: BatchOutcome) -> str:
    """The failed tasks with their errors (the CLI prints it at the end)."""
    if not outcome.failed:
        return ""
    lines = [f"{len(outcome.failed)} task(s) failed:"]
    lines += [f"  {f['label']} ({k}): {f['error']}" for k, f in outcome.failed.items()]
    return "\n".join(lines)


def status_text(store: TaskStore) -> str:
    """One screen on where a run stands (``--status``)."""
    s = store.status()
    lines = [f"{store.root}: {len(s['done'])} of {s['n_tasks']} tasks done, {len(s['running'])} running, "
             f"{len(s['failed'])} failed, {len(s['pending'])} not started"]
    lines += [f"  running: {t['label']} on {t['where']} since {t['started']}" for t in s["running"]]
    lines += [f"  failed: {t['label']}: {t['error']}" for t in s["failed"]]
    lines += [f"  not started: {t['label']}" for t in s["pending"][:20]]
    if len(s["pending"]) > 20:
        lines.append(f"  ... and {len(s['pending']) - 20} more")
    return "\n".join(lines)


def outcome_fields(outcome: BatchOutcome) -> dict:
    """What a results.json says of the run: where, how many ran / were skipped, the failures, every task's row."""
    earlier = set(outcome.skipped)
    return {"cluster": outcome.cluster, "workers": outcome.workers, "n_ran": len(outcome.ran),
            "n_skipped": len(outcome.skipped), "failed": outcome.failed,
            "tasks": [{**row, "earlier": row["key"] in earlier} for row in task_table(outcome.records)]}


def finish(outcome: BatchOutcome, command: str, wrote: str) -> int:
    """The command's last line and its failures (stderr); exit status 1 when a task failed."""
    import sys

    print(f"{command}: {len(outcome.ran)} tasks run, {len(outcome.skipped)} finished before, {len(outcome.failed)} "
          f"failed, on {outcome.cluster}; wrote {wrote}")
    if outcome.failed:
        print(failures_text(outcome), file=sys.stderr)
        return 1
    return 0


def estimate(records: dict, n_units: int, target: int = 100, workers: tuple[int, ...] = (1, 4, 16)) -> list[dict]:
    """Estimated wall time of ``target`` units (sequences) on N workers, from the measured wall times of the tasks of
    ``n_units`` units: each unit's work is their mean; the time is max(target x work / N, the longest task), since
    the units are independent and their tasks small beside the whole (a lower bound when tasks queue unevenly)."""
    walls = [r.get("wall_s") or 0.0 for r in records.values()]
    if not walls or n_units < 1:
        return []
    per_unit = sum(walls) / n_units
    return [{"workers": n, "per_unit_s": per_unit, "hours": max(target * per_unit / n, max(walls)) / 3600}
            for n in workers]


def task_table(records: dict) -> list[dict]:
    """One row per finished task: label, kind, worker, host, wall time, peak memory (for the report)."""
    return [{"key": r.get("key"), "label": r.get("label"), "kind": r.get("kind"), "worker": r.get("worker"), "host": r.get("host"),
             "wall_s": r.get("wall_s"), "peak_rss_mb": r.get("peak_rss_mb"), "started": r.get("started"),
             "code": r.get("code")}
            for r in records.values()]


__all__ = ["BatchOutcome", "ClusterSettings", "Progress", "Task", "TaskStore", "cluster_spec", "execute",
           "estimate", "failures_text", "finish", "outcome_fields", "run_tasks", "status_text", "task_table", "tqdm_progress"]
