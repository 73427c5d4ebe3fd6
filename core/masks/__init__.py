"""Object masks for frames that have none: the :class:`MaskSource` interface and the built-in sources.

- :class:`ImageMaskTracker` (``tracker``): colour and depth models of object and surroundings learned
  from frame 0's mask and updated over time, the predicted pose's projection only as a prior.
- :class:`PriorMaskSource` (``prior``): the projection checked against depth (the old behaviour).

``docs/masks.md`` gives the design and the measured figures.
"""

from .base import MaskInfo, MaskSource, check_first_mask, mask_iou
from .prior import PriorMaskSource, render_prior
from .tracker import ImageMaskTracker, MaskTrackerSettings

SOURCES = {"tracker": ImageMaskTracker, "prior": PriorMaskSource}


def make_mask_source(name: str, settings: MaskTrackerSettings | None = None) -> MaskSource:
    """A fresh mask source by name (``tracker`` takes ``settings``)."""
    if name == "tracker":
        return ImageMaskTracker(settings)
    if name == "prior":
        return PriorMaskSource()
    raise ValueError(f"mask source: unknown {name!r} (available: {', '.join(sorted(SOURCES))})")


__all__ = ["ImageMaskTracker", "MaskInfo", "MaskSource", "MaskTrackerSettings", "PriorMaskSource", "SOURCES",
           "check_first_mask", "make_mask_source", "mask_iou", "render_prior"]
