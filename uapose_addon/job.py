"""An engine command in flight, and what it writes flowing into Blender.

:class:`EngineJob` owns an :class:`~.engine.EngineProcess` (``uapose run`` or ``uapose synth``) and reads
the files it writes, never its memory:

- ``run``: the results scene is built as soon as RUN/sequence.json exists (camera, test images, ground
  truth); then every :meth:`EngineJob.poll` adds the frames listed in RUN/frames.csv (each row is flushed
  after the frame's pose and models are written) and the models in RUN/model. Progress = rows /
  ``n_frames_total`` of RUN/summary.json.
- ``synth``: progress = images in OUT/rgb / the frames asked for.

:meth:`EngineJob.cancel` interrupts the engine as Ctrl-C does (SIGINT; CTRL_BREAK_EVENT on Windows): it
finishes the frame's files, writes the final model and marks RUN/summary.json ``interrupted``.
:meth:`EngineJob.finish` waits for it and syncs the scene a last time.

One job at a time (:data:`current`): the operators start it, the modal timer or a waiting ``execute``
polls it, ``uapose.cancel`` stops it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from .engine import EngineProcess
from .run_folder import SEQUENCE_JSON, RunFolderError, read_frames_csv, read_json, read_summary

FINISH_TIMEOUT_S = 120.0
"""How long an interrupted engine may take to write its final model and summary before it is killed."""


@dataclass
class JobState:
    """What the panel and the status bar show."""

    kind: str = "run"
    done: int = 0
    total: int = 0
    stage: str = "starting the engine"
    error: str | None = None
    cancelled: bool = False
    finished: bool = False
    outcome: str = ""
    """RUN/summary.json's final status (done / interrupted / failed) or, for synth, done / interrupted / failed."""

    @property
    def fraction(self) -> float:
        return min(1.0, self.done / self.total) if self.total else 0.0

    def text(self) -> str:
        if self.error:
            return f"UA-Pose: failed: {self.error}"
        what = "frame" if self.kind == "run" else "rendered frame"
        s = f"UA-Pose: {what} {self.done}/{self.total or '?'}"
        if self.stage:
            s += f" ({self.stage})"
        if self.cancelled and not self.finished:
            s += ", stopping"
        return s


class EngineJob:
    """Follow ``process`` and show what it writes.

    Args:
        scene: the ``bpy.types.Scene`` for the results (kind "run").
        process: the engine command, already started.
        kind: "run" (``out`` is the RUN folder) or "synth" (``out`` is the new sequence folder).
        total: frames expected (run: until summary.json says; synth: the frames asked for).
        sequence_dir: for "run", where the sequence lies ("" = as recorded in RUN/sequence.json).
    """

    def __init__(self, scene, process: EngineProcess, kind: str, out: str | Path, total: int = 0,
                 sequence_dir: str | Path | None = None) -> None:
        self.scene = scene
        self.process = process
        self.kind = kind
        self.out = Path(out)
        self.sequence_dir = sequence_dir
        self.results = None
        self.state = JobState(kind=kind, total=total)
        self.modal_owner = False
        """A modal operator follows this job (and ends it); else whoever cancels or waits ends it."""

    # -------------------------------------------------------------- polling (main thread: touches bpy)

    def poll(self) -> bool:
        """Take in what the engine wrote since the last call; True once the engine has exited."""
        exited = not self.process.running  # read first: everything it wrote before exiting is on disk now
        if self.kind == "run":
            self._poll_run()
        else:
            rgb = self.out / "rgb"
            self.state.done = sum(1 for _ in rgb.iterdir()) if rgb.is_dir() else 0
            self.state.stage = "rendering" if self.state.done else "starting the engine"
        return exited

    def _poll_run(self) -> None:
        from .scene import ResultsScene

        st = self.state
        if self.results is None:
            if not read_json(self.out / SEQUENCE_JSON):  # not written yet, or caught half-written: next poll
                return
            try:
                self.results = ResultsScene(self.scene, self.out, self.sequence_dir)
                self.results.build()
            except (RunFolderError, OSError) as e:
                st.error = str(e)
                self.results = None
                self.cancel()
                return
        summary = read_summary(self.out)
        if summary.get("n_frames_total"):
            st.total = int(summary["n_frames_total"])
        rows = read_frames_csv(self.out)
        st.done = len(rows)
        st.stage = "" if rows else "building the initial model"
        upto = max(r["frame"] for r in rows) + 1 if rows else 0
        try:
            self.results.sync(upto=upto)
        except ReferenceError:  # the user deleted the results objects meanwhile: stop, keep the files
            st.error = st.error or "the results scene was removed during the run"
            self.cancel()

    # -------------------------------------------------------------- stopping

    def cancel(self) -> None:
        """Interrupt the engine (it saves what was done and marks the RUN interrupted)."""
        self.state.cancelled = True
        self.process.interrupt()

    def finish(self, timeout: float = FINISH_TIMEOUT_S) -> JobState:
        """Wait for the engine to exit, take in its last files, set :attr:`JobState.outcome`."""
        st = self.state
        if st.finished:
            return st
        if self.process.wait(timeout) is None:
            self.process.kill()  # it did not stop: what it wrote so far stays
            st.error = st.error or f"the engine did not stop within {timeout:.0f} s and was killed"
        self.process.close()
        self.poll()
        code = self.process.returncode
        if self.kind == "run":
            st.outcome = read_summary(self.out).get("status", "") or ("failed" if code else "")
            if self.results is not None:
                try:
                    self.results.finish()
                except ReferenceError:
                    pass
        else:
            st.outcome = "done" if code == 0 else "interrupted" if self.process.interrupted else "failed"
        if code not in (0, None) and not self.process.interrupted and not st.error:
            st.error = self.process.tail() or f"the engine exited with code {code}"
        if self.kind == "run" and code == 0 and self.results is None and not st.error:
            st.error = f"{self.out / SEQUENCE_JSON}: missing or unreadable after the engine finished"
        st.finished = True
        st.stage = ""
        return st

    def wait(self, poll_s: float = 0.25, on_poll=None) -> JobState:
        """Block until the engine exits (``wait=True`` operators, ``blender -b`` scripts), syncing as it goes."""
        while not self.poll():
            if on_poll is not None:
                on_poll(self)
            time.sleep(poll_s)
        return self.finish()


current: EngineJob | None = None
"""The job in flight (one at a time), or None."""
