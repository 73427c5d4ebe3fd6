"""The mask-source interface: where a frame's object mask comes from when the sequence has only the first.

SPEC section 5: masks are an input; where only frame 0's mask exists, a mask source supplies the later
ones from image evidence, with the tracked model's projection (the *prior*) passed in by the loop only as
a prior. A learned video segmenter (e.g. SAM 2) implements the same two calls.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..sequence import Frame


@dataclass(frozen=True)
class MaskInfo:
    """What a mask source says about one mask it produced."""

    source: str
    """which source made it (e.g. ``tracker``, ``prior``)"""
    area: int
    """pixels in the returned mask"""
    area_ratio: float
    """returned area / the previous frame's accepted area (1.0 on the first frame)"""
    collapsed: bool = False
    """the source's own estimate changed area by more than its collapse ratio in one frame and was replaced"""
    fallback: str | None = None
    """what replaced a collapsed estimate: ``prior`` (the prior, depth-checked) or ``previous`` (last accepted mask)"""
    ms: float = 0.0
    """wall time of the call in milliseconds"""

    def to_dict(self) -> dict:
        return asdict(self)


@runtime_checkable
class MaskSource(Protocol):
    """Supplies object masks for a video given only the first frame's mask.

    ``start`` is called once with frame 0 and its (H, W) bool mask; ``mask`` then once per later frame,
    in order, with ``prior`` = the (H, W) bool projection of the object at the predicted pose (None when the
    loop has no pose yet) and, optionally, ``prior_depth`` = that render's (H, W) float32 depth in metres
    (0 outside), which lets a source tell an occluder in front of the object from the object, and
    ``prior_unseen`` = the (H, W) bool pixels where that render shows the model's unseen (uncertain) surface,
    whose depth is a guess (``core.masks.prior.render_prior`` makes all three). Sources must
    treat the prior as a prior: a mask equal to the prior would make the pose engine's seen IoU compare the
    model with itself.

    Optional: ``revise(frame, prior, prior_depth, prior_unseen)`` makes the last frame's mask again with
    another prior, as if ``mask`` had been called with it instead (the loop's second look,
    ``OnlineSettings.second_look_iou``); a source without it is never asked twice.
    """

    name: str

    def start(self, frame0: Frame, mask0: np.ndarray) -> None:
        """Learn the object from frame 0; raise ValueError when ``mask0`` is unusable."""
        ...

    def mask(self, frame: Frame, prior: np.ndarray | None = None, prior_depth: np.ndarray | None = None,
             prior_unseen: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
        """(H, W) bool mask of the object in ``frame`` and what the source says about it."""
        ...


def check_first_mask(frame0: Frame, mask0: np.ndarray, max_fraction: float = 0.9, min_depth_px: int = 20) -> np.ndarray:
    """``mask0`` as (H, W) bool, or ValueError naming what is wrong with it.

    Refused: a shape other than the frame's, an empty mask, one covering more than ``max_fraction`` of the
    image (a whole-image mask says nothing about the object), or fewer than ``min_depth_px`` masked pixels
    with a depth reading (the depth model of the object could not be learned).
    """
    m = np.asarray(mask0)
    if m.shape != frame0.depth.shape:
        raise ValueError(f"mask0: shape {m.shape} does not match frame {frame0.name!r} {frame0.depth.shape}")
    m = m.astype(bool)
    n = int(m.sum())
    if n == 0:
        raise ValueError(f"mask0: the first mask (frame {frame0.name!r}) is empty")
    if n > max_fraction * m.size:
        raise ValueError(f"mask0: the first mask (frame {frame0.name!r}) covers {100.0 * n / m.size:.0f}% of the image "
                         f"(more than {100 * max_fraction:.0f}%): not an object mask")
    n_depth = int((frame0.depth[m] > 0).sum())
    if n_depth < min_depth_px:
        raise ValueError(f"mask0: the first mask (frame {frame0.name!r}) has {n_depth} pixels with valid depth "
                         f"(need at least {min_depth_px})")
    return m


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two (H, W) bool masks; 1.0 when both are empty."""
    a = np.asarray(a, bool)
    b = np.asarray(b, bool)
    union = int(np.count_nonzero(a | b))
    return 1.0 if union == 0 else int(np.count_nonzero(a & b)) / union
