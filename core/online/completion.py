"""When to complete the object, and what a rebuild trains on (paper section 3.4; SPEC section 4).

- Trigger (full method): the current frame's seen IoU < T_complete. A rebuild also needs at least
  ``min_new_frames`` pool frames that the current model was not built from: rebuilding on the very
  same views would return the same model (our addition; the paper does not say how it avoids it).
- ``complete_every_insert`` ablation: rebuild whenever a frame joins the pool (same new-frame rule).
- Views: the fixed views of the start (the posed references; none for a first-frame start, whose
  frame 0 is pool entry 0) plus the sampled pool frames with their estimated poses and masks. The
  references (or frame 0) are the only absolute poses, so the object frame never moves.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable

from .settings import OnlineSettings


def completion_due(settings: OnlineSettings, seen_iou: float, joined: bool, n_new: int, frame_ok: bool = True,
                   pending: bool = False) -> bool:
    """Whether this frame starts a rebuild.

    Args:
        settings: the loop settings (variant flags, T_complete, min_new_frames).
        seen_iou: seen IoU of the current frame's estimate (NaN counts as below any threshold).
        joined: the frame joined the pool on this step.
        n_new: pool frames the current model was not built from (after this step's insertion).
        frame_ok: the frame gave a usable estimate (a frame without a mask or depth never triggers).
        pending: a background rebuild is still running (no second one is started).
    """
    if not settings.completes or pending or not frame_ok:
        return False
    if n_new < max(1, settings.min_new_frames):
        return False
    if settings.complete_every_insert:
        return bool(joined)
    return not (seen_iou >= settings.t_complete)  # written so that NaN triggers


class RebuildCancelled(Exception):
    """Raised inside a background build's progress callback once the runner is closed."""


class BackgroundBuild:
    """One model build in a worker thread; tracking goes on with the old model meanwhile.

    ``build(views, progress)`` runs in the thread; ``cancel()`` makes the next progress report
    raise :class:`RebuildCancelled`, so a builder that reports progress stops soon after.
    """

    def __init__(self, build: Callable, views: list, trigger_frame: int, used_frames: list[int]) -> None:
        self.trigger_frame = trigger_frame
        self.used_frames = used_frames
        self.n_views = len(views)
        self.progress = 0.0
        self._cancel = threading.Event()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="uapose-rebuild")
        self.future: Future = self._pool.submit(build, views, self._report)
        self._pool.shutdown(wait=False)

    def _report(self, fraction: float) -> None:
        if self._cancel.is_set():
            raise RebuildCancelled()
        self.progress = float(fraction)

    def done(self) -> bool:
        return self.future.done()

    def cancel(self) -> None:
        self._cancel.set()
