"""Object masks for frames that have none: the :class:`MaskSource` interface and the built-in sources.

- :class:`ImageMaskTracker` (``tracker``): colour and depth models of object and surroundings learned
  from frame 0's mask and updated over time, the predicted pose's projection only as a prior.
- :class:`PriorMaskSource` (``prior``): the projection checked against depth (the old behaviour).
- ``Sam2MaskSource`` (``sam2``, optional: ``pip install 'uapose[sam2]'``): SAM 2's video predictor
  (``core/masks/sam2.py``), imported only when asked for.

``docs/masks.md`` gives the design and the measured figures.
"""

from .base import MaskInfo, MaskSource, check_first_mask, mask_iou
from .prior import Prior, PriorMaskSource, render_prior
from .settings import MaskTrackerSettings
from .tracker import ImageMaskTracker

SOURCES = ("tracker", "prior", "sam2")


def make_mask_source(name: str, settings: MaskTrackerSettings | None = None, sam2_checkpoint: str | None = None,
                     sam2_config: str | None = None, sam2_device: str = "cpu") -> MaskSource:
    """A fresh mask source by name (``tracker`` takes ``settings``; ``sam2`` its checkpoint file and config)."""
    if name == "tracker":
        return ImageMaskTracker(settings)
    if name == "prior":
        return PriorMaskSource()
    if name == "sam2":
        from .sam2 import DEFAULT_CONFIG, Sam2MaskSource

        if not sam2_checkpoint:
            raise ValueError("mask source 'sam2': needs a checkpoint file (--sam2-checkpoint)")
        return Sam2MaskSource(sam2_checkpoint, sam2_config or DEFAULT_CONFIG, device=sam2_device)
    raise ValueError(f"mask source: unknown {name!r} (available: {', '.join(sorted(SOURCES))})")


__all__ = ["ImageMaskTracker", "MaskInfo", "MaskSource", "MaskTrackerSettings", "Prior", "PriorMaskSource", "SOURCES",
           "check_first_mask", "make_mask_source", "mask_iou", "render_prior"]
