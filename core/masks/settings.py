"""Settings of the built-in mask tracker (no cv2 import: the command line reads them cheaply).

One flat dataclass, a part of ``core.online.settings.RunSettings`` (``uapose run --tracker-occluder-margin``)
and of ``uapose bench-masks``; ``docs/masks.md`` says how each default was measured.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class MaskTrackerSettings:
    """Settings of :class:`ImageMaskTracker` (one field, one option)."""

    luma_bins: int = field(default=8, metadata={"help": "colour histogram bins of luma Y (coarse: shading changes Y most)"})
    chroma_bins: int = field(default=16, metadata={"help": "colour histogram bins of each chroma channel (Cr, Cb)"})
    learn_rate: float = field(default=0.3, metadata={"help": "weight of the newest accepted mask in the colour histograms"})
    anchor_weight: float = field(default=0.8, metadata={"help": "weight of frame 0's object histogram, which never drifts, in the object model"})
    learn_rejected: float = field(default=1.0, metadata={"help": "pixels inside the prior but left out of the mask with colour log-odds below -this also teach the background (an occluder inside the projection); 0 = off"})
    occluder_margin: float = field(default=0.02, metadata={"help": "a reading this far (m) in front of the prior's rendered depth is an occluder (needs prior_depth)"})
    occluder_grow_margin: float = field(default=0.01, metadata={"help": "an occluder far in front (occluder_grow_seed) also takes the depth-continuous surface joined to it that lies more than this (m) in front of the prior's nearest rendered depth: an arm resting on the object comes down to the object's surface without a depth step (0 = off)"})
    occluder_grow_seed: float = field(default=0.04, metadata={"help": "readings this far (m) in front of the prior's nearest rendered depth seed the occluder's growth (occluder_grow_margin)"})
    occluder_slack_px: int = field(default=8, metadata={"help": "the occluder test compares with the nearest rendered depth within this radius (pixels): a prior a few pixels off puts the object's own near side in front of the rendered far side (0 = per pixel)"})
    margin_px: int = field(default=24, metadata={"help": "crop margin around the previous mask and the prior (pixels)"})
    band_px: int = field(default=20, metadata={"help": "width of the background band outside the mask that teaches the background colours"})
    depth_margin: float = field(default=0.04, metadata={"help": "metres added to each side of the object's depth band (motion between frames)"})
    prior_weight: float = field(default=2.0, metadata={"help": "log-odds the prior adds deep inside it (and removes far outside)"})
    prior_ramp_px: float = field(default=8.0, metadata={"help": "distance from the prior's boundary over which its log-odds ramp up (pixels)"})
    previous_weight: float = field(default=1.0, metadata={"help": "log-odds of the previous mask (used like the prior, weaker: the object moved)"})
    previous_ramp_px: float = field(default=12.0, metadata={"help": "ramp of the previous mask's log-odds (pixels)"})
    segment_weight: float = field(default=2.0, metadata={"help": "log-odds of depth-continuous segments mostly inside (+) or outside (-) the prior"})
    segment_gate: float = field(default=3.0, metadata={"help": "no positive segment vote where the colour log-odds are below -this (a hand touching the object shares its surface)"})
    depth_edge: float = field(default=0.01, metadata={"help": "depth step (m) between neighbouring pixels that separates two surfaces"})
    fill_holes: bool = field(default=True, metadata={"help": "fill holes enclosed by the mask whose depth fits the object (occluders enter from outside)"})
    bias: float = field(default=0.0, metadata={"help": "log-odds added everywhere (positive grows masks)"})
    grabcut_iters: int = field(default=0, metadata={"help": "cv2.grabCut iterations refining the likelihood mask (0 = off)"})
    grabcut_scale: float = field(default=0.5, metadata={"help": "grabCut runs on the crop resized by this factor (its cost grows with the pixels)"})
    smooth_px: int = field(default=2, metadata={"help": "radius of the morphological open/close that removes speckle (0 = off)"})
    collapse_ratio: float = field(default=3.0, metadata={"help": "area change (either way) in one frame that counts as a collapse"})
    max_first_fraction: float = field(default=0.9, metadata={"help": "a first mask covering more of the image than this is refused"})

    def __post_init__(self) -> None:
        for name in ("luma_bins", "chroma_bins"):
            b = getattr(self, name)
            if b < 2 or 256 % b:
                raise ValueError(f"MaskTrackerSettings.{name}: must divide 256 and be >= 2, got {b}")
        for name in ("learn_rate", "anchor_weight"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"MaskTrackerSettings.{name}: must lie in [0, 1], got {getattr(self, name)}")
        for name in ("occluder_margin", "occluder_grow_margin", "occluder_grow_seed", "occluder_slack_px", "margin_px",
                     "band_px", "depth_margin", "depth_edge", "grabcut_iters", "smooth_px", "learn_rejected"):
            if getattr(self, name) < 0:
                raise ValueError(f"MaskTrackerSettings.{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("prior_ramp_px", "previous_ramp_px"):
            if getattr(self, name) <= 0:
                raise ValueError(f"MaskTrackerSettings.{name}: must be > 0 pixels, got {getattr(self, name)}")
        if self.collapse_ratio <= 1.0:
            raise ValueError(f"MaskTrackerSettings.collapse_ratio: must be > 1, got {self.collapse_ratio}")
        if not 0.0 < self.max_first_fraction <= 1.0:
            raise ValueError(f"MaskTrackerSettings.max_first_fraction: must lie in (0, 1], got {self.max_first_fraction}")
        if not 0.1 <= self.grabcut_scale <= 1.0:
            raise ValueError(f"MaskTrackerSettings.grabcut_scale: must lie in [0.1, 1], got {self.grabcut_scale}")
