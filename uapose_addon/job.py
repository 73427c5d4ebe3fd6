"""A UA-Pose run inside Blender: the runner's frames flow into the results scene as they come.

:class:`RunJob` owns an ``OnlineRunner``-like object (``step() -> record | None``, ``close()``,
``n_frames``) and a :class:`~.scene.ResultsScene`. Two ways to drive it:

- ``threaded=True`` (the modal operator's default): a worker thread calls ``step()`` in a loop;
  the runner never touches ``bpy``, so this is safe, and the main thread stays free for the
  interface. :meth:`poll`, called from the operator's timer, moves the finished frames into the
  scene (only frames the worker has fully written).
- ``threaded=False``: :meth:`poll` runs one ``step()`` itself (the ``execute`` path, background
  mode, scripts).

Cancelling stops after the frame in progress; :meth:`finish` closes the runner (final model,
summary) and syncs the scene, so what was done stays in the RUN folder and in the scene.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .scene import ResultsScene


@dataclass
class JobState:
    """What the panel and the status bar show."""

    done: int = 0
    total: int = 0
    stage: str = ""
    last_seen_iou: float | None = None
    error: str | None = None
    cancelled: bool = False
    finished: bool = False

    @property
    def fraction(self) -> float:
        return self.done / self.total if self.total else 0.0

    def text(self) -> str:
        if self.error:
            return f"UA-Pose: failed: {self.error}"
        s = f"UA-Pose: frame {self.done}/{self.total}"
        if self.last_seen_iou is not None:
            s += f", seen IoU {self.last_seen_iou:.2f}"
        if self.stage:
            s += f" ({self.stage})"
        if self.cancelled and not self.finished:
            s += ", cancelling after this frame"
        return s


class RunJob:
    """Run ``make_runner()``'s runner over the sequence, updating ``scene`` as frames finish.

    Args:
        scene: ``bpy.types.Scene`` for the results.
        sequence_dir, run_dir: the sequence and the RUN folder the runner writes.
        make_runner: ``make_runner(on_progress) -> runner``; ``on_progress(stage, fraction)`` may
            be called from the worker thread (it only stores the values).
        threaded: compute in a worker thread (see the module docstring).
    """

    def __init__(self, scene, sequence_dir: str | Path, run_dir: str | Path,
                 make_runner: Callable, threaded: bool = True) -> None:
        self.scene = scene
        self.results = ResultsScene(scene, sequence_dir, run_dir)
        self.state = JobState()
        self._stage = ("", 0.0)
        self.runner = make_runner(self._on_progress)
        self.state.total = int(getattr(self.runner, "n_frames", len(self.results.seq)))
        self.threaded = threaded
        self._records: queue.Queue = queue.Queue()
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None
        self._worker_done = threading.Event()
        self._closed = False

    # -------------------------------------------------------------- worker side (no bpy here)

    def _on_progress(self, stage: str, fraction: float) -> None:
        self._stage = (stage, float(fraction))

    def _work(self) -> None:
        try:
            while not self._cancel.is_set():
                rec = self.runner.step()
                if rec is None:
                    break
                self._records.put(rec)
        except BaseException as e:  # reported on the main thread by poll()
            self._records.put(e)
        finally:
            self._worker_done.set()

    # -------------------------------------------------------------- main thread

    def start(self) -> None:
        """Build the scene (camera, background, ground truth) and start computing."""
        self.results.build()
        if self.threaded:
            self._thread = threading.Thread(target=self._work, name="uapose-run", daemon=True)
            self._thread.start()

    def cancel(self) -> None:
        """Stop after the frame in progress (``poll`` then reports done)."""
        self.state.cancelled = True
        self._cancel.set()

    @property
    def worker_done(self) -> bool:
        return self._worker_done.is_set() if self.threaded else self.state.finished

    def _take(self, rec) -> None:
        if isinstance(rec, BaseException):
            self.state.error = f"{type(rec).__name__}: {rec}"
            self._cancel.set()
            return
        self.state.done += 1
        iou = getattr(rec, "seen_iou", None)
        self.state.last_seen_iou = float(iou) if iou is not None else None

    def poll(self) -> bool:
        """Move finished frames into the scene; True when the work has stopped (done, cancelled, failed)."""
        if self.threaded:
            while True:
                try:
                    self._take(self._records.get_nowait())
                except queue.Empty:
                    break
            stopped = self._worker_done.is_set() and self._records.empty()
        else:
            stopped = self._cancel.is_set()
            if not stopped:
                try:
                    rec = self.runner.step()
                except Exception as e:
                    rec = e
                if rec is None:
                    stopped = True
                else:
                    self._take(rec)
                    stopped = self._cancel.is_set()
        stage, fraction = self._stage
        self.state.stage = f"{stage} {100 * fraction:.0f}%" if stage and 0.0 < fraction < 1.0 else ""
        # Only frames the runner has finished writing (done) are read from the RUN folder.
        try:
            self.results.sync(upto=self.state.done)
        except ReferenceError:  # the user deleted the results objects meanwhile: stop, keep the files
            self.state.error = self.state.error or "the results scene was removed during the run"
            self.cancel()
            return self.worker_done
        return stopped

    def finish(self, timeout: float | None = None) -> JobState:
        """Wait for the worker, close the runner (final model + summary), final scene sync."""
        if self._closed:
            return self.state
        if self._thread is not None:
            self._thread.join(timeout)
            while not self._records.empty():
                self._take(self._records.get_nowait())
        try:
            # A pending background rebuild is applied only when the run is complete.
            self.runner.close(wait_for_rebuild=not self.state.cancelled)
        except TypeError:
            self.runner.close()
        except Exception as e:
            self.state.error = self.state.error or f"{type(e).__name__}: {e}"
        try:
            self.results.sync(upto=self.state.done)
            self.results.finish()
        except ReferenceError:
            pass  # the RUN folder is complete; Load Run shows it again
        self.state.finished = True
        self._closed = True
        return self.state

    def run_to_end(self, max_seconds: float | None = None) -> JobState:
        """Synchronous run (``execute``): poll until done; stops early after ``max_seconds``."""
        self.start()
        t0 = time.perf_counter()
        while not self.poll():
            if self.threaded:
                time.sleep(0.02)
            if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
                self.cancel()
        return self.finish()
