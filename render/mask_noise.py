"""Segmenter-like mask errors: what a video segmenter's masks get wrong, as a post-process of the exact mask.

The synthetic masks are exact (a Workbench instance pass). Real pipelines get masks from a video
segmenter (Track-Anything, SAM 2), whose errors are of a few kinds; :func:`segmenter_noise` applies them
to one exact (H, W) bool mask, in this order:

1. **boundary noise**: the boundary moves in and out by up to ``boundary_px`` pixels along a smooth random
   field (the mask is the set where signed distance + ``boundary_px`` * field > 0, field in [-1, 1]), so only
   pixels within ``boundary_px`` of the exact boundary change;
2. **missed dark / specular parts**: object pixels whose luma Y is below ``dark_luma`` or above
   ``specular_luma`` are dropped where a smooth random field in [0, 1] is below ``miss_rate`` (segmenters lose
   texture-less dark and saturated regions in blobs, not single pixels);
3. **spill onto the occluder**: occluder (hand / gripper) pixels within ``spill_px`` of the mask join it;
4. **lost frames**: with probability ``lost_rate`` a frame has no mask at all (no file is written).
   Frame 0 is never lost (a sequence needs its first mask).

The per-sequence parameters are drawn once from :class:`MaskNoiseRanges` with the sequence's seed on a
stream of its own (:data:`MASK_NOISE_STREAM`), so RGB, depth and every other draw stay byte-identical
whether the noise is on or off. ``uapose synth --mask-noise segmenter`` uses it, and
:func:`corrupt_sequence_masks` applies it to an existing sequence folder.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

MASK_NOISE_STREAM = 0x3A5C  # SeedSequence([seed, this]) keys every mask-noise draw


@dataclass(frozen=True)
class MaskNoiseRanges:
    """Ranges the per-sequence segmenter-noise parameters are drawn from (uniform)."""

    boundary_px: tuple[float, float] = (1.0, 3.0)
    """largest boundary displacement (pixels)"""
    boundary_scale_px: tuple[float, float] = (8.0, 20.0)
    """spatial scale of the boundary field (pixels: the length of one bump)"""
    dark_luma: tuple[float, float] = (25.0, 45.0)
    """object pixels darker than this (8-bit luma) may be missed"""
    specular_luma: tuple[float, float] = (235.0, 250.0)
    """object pixels brighter than this may be missed"""
    miss_rate: tuple[float, float] = (0.3, 0.7)
    """fraction of the dark / specular area dropped (in blobs)"""
    spill_px: tuple[float, float] = (2.0, 8.0)
    """occluder pixels this close to the mask join it"""
    lost_rate: tuple[float, float] = (0.02, 0.08)
    """probability that a frame's mask is missing"""

    def to_dict(self) -> dict:
        return {k: list(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class SegmenterNoiseParams:
    """One sequence's drawn segmenter-noise parameters (module docstring; units in the names)."""

    boundary_px: float = 2.0
    boundary_scale_px: float = 12.0
    dark_luma: float = 35.0
    specular_luma: float = 245.0
    miss_rate: float = 0.5
    spill_px: float = 4.0
    lost_rate: float = 0.05

    def to_dict(self) -> dict:
        return {k: round(float(v), 6) for k, v in asdict(self).items()}


def draw_params(rng: np.random.Generator, ranges: MaskNoiseRanges | None = None) -> SegmenterNoiseParams:
    """Draw one sequence's parameters from ``ranges`` (fields in declaration order, one uniform each)."""
    ranges = ranges or MaskNoiseRanges()
    return SegmenterNoiseParams(**{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in asdict(ranges).items()})


def noise_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """(parameters, lost frames, per-frame fields) generators of a sequence's mask noise."""
    children = np.random.SeedSequence([seed, MASK_NOISE_STREAM]).spawn(3)
    return tuple(np.random.default_rng(c) for c in children)  # type: ignore[return-value]


def lost_frames(rng: np.random.Generator, n_frames: int, lost_rate: float) -> np.ndarray:
    """(n_frames,) bool: which frames lose their mask (never frame 0)."""
    lost = rng.random(n_frames) < lost_rate
    if n_frames:
        lost[0] = False
    return lost


def smooth_field(rng: np.random.Generator, shape: tuple[int, int], scale_px: float) -> np.ndarray:
    """(H, W) float32 random field, smooth over about ``scale_px`` pixels, in [-1, 1] (unit std, clipped).

    White noise on a grid ``scale_px`` coarser, bicubically upsampled: cheap and smooth.
    """
    h, w = shape
    gh, gw = max(int(np.ceil(h / scale_px)) + 2, 2), max(int(np.ceil(w / scale_px)) + 2, 2)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    f = cv2.resize(coarse, (int(gw * scale_px), int(gh * scale_px)), interpolation=cv2.INTER_CUBIC)[:h, :w]
    # unit standard deviation, clipped: about a third of the image sits at the extremes, so the
    # displacement reaches its full size along much of the boundary, not only at a few peaks
    sd = float(f.std())
    return np.zeros((h, w), np.float32) if sd <= 0 else np.clip(f / sd, -1.0, 1.0).astype(np.float32)


def _signed_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32 distance to the boundary curve, which runs half a pixel outside the mask's edge
    pixels: > 0 inside, < 0 outside (edge pixels +-0.5, so a 1-pixel displacement can move them)."""
    m = mask.astype(np.uint8)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(m > 0, inside - 0.5, 0.5 - outside).astype(np.float32)


def segmenter_noise(mask: np.ndarray, rgb: np.ndarray, depth: np.ndarray | None, occluder_mask: np.ndarray | None,
                    rng: np.random.Generator, params: SegmenterNoiseParams) -> np.ndarray:
    """The exact (H, W) bool ``mask`` with one frame's segmenter errors (module docstring, steps 1-3).

    Args:
        mask: (H, W) bool exact object mask.
        rgb: (H, W, 3) uint8 frame (the luma decides dark / specular parts).
        depth: (H, W) float32 metres or None (unused today; the signature keeps it for depth-aware errors).
        occluder_mask: (H, W) bool hand / gripper pixels, or None (no spill).
        rng: the frame's generator (two smooth fields are drawn from it, always, so the stream's use
            does not depend on the image).
        params: the sequence's drawn parameters.
    Returns:
        (H, W) bool corrupted mask. Lost frames (step 4) are decided by :func:`lost_frames`.
    """
    m = np.asarray(mask, bool)
    if rgb.shape[:2] != m.shape:
        raise ValueError(f"rgb: shape {rgb.shape[:2]} does not match mask {m.shape}")
    if occluder_mask is not None and np.shape(occluder_mask) != m.shape:
        raise ValueError(f"occluder_mask: shape {np.shape(occluder_mask)} does not match mask {m.shape}")
    p = params
    boundary = smooth_field(rng, m.shape, max(p.boundary_scale_px, 1.0))
    blobs = 0.5 * (smooth_field(rng, m.shape, max(2.0 * p.boundary_scale_px, 1.0)) + 1.0)
    if not m.any():
        return m.copy()
    out = m
    if p.boundary_px > 0:
        sd = _signed_distance(m)
        # a pixel changes only where |sd| < boundary_px (the field is bounded by 1): within
        # boundary_px + 0.5 of the nearest pixel on the other side
        out = (sd + np.float32(p.boundary_px) * boundary) > 0
    if p.miss_rate > 0:
        y = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        extreme = (y < p.dark_luma) | (y > p.specular_luma)
        out = out & ~(m & extreme & (blobs < p.miss_rate))
    if occluder_mask is not None and p.spill_px > 0 and out.any():
        dist = cv2.distanceTransform((~out).astype(np.uint8), cv2.DIST_L2, 5)
        out = out | (np.asarray(occluder_mask, bool) & (dist <= p.spill_px))
    return out


def touching_foreground(mask: np.ndarray, depth: np.ndarray, reach_px: float = 12.0, depth_tol: float = 0.03) -> np.ndarray:
    """(H, W) bool stand-in occluder for a sequence without an occluder pass: pixels outside ``mask``,
    within ``reach_px`` of it, whose depth lies within ``depth_tol`` of the object's nearest depth or in front
    of it (a hand or gripper touches the object at its depth; the table and the wall lie behind it)."""
    m = np.asarray(mask, bool)
    z = depth[m]
    z = z[z > 0]
    if z.size == 0:
        return np.zeros_like(m)
    near = float(np.percentile(z, 5))
    far = float(np.percentile(z, 95))
    dist = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 5)
    return ~m & (dist <= reach_px) & (depth > 0) & (depth < min(far, near + depth_tol))


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def corrupt_sequence_masks(src: str | Path, dst: str | Path, seed: int, ranges: MaskNoiseRanges | None = None) -> Path:
    """Copy the SPEC sequence folder ``src`` to ``dst`` with segmenter-corrupted test-frame masks.

    Every file but ``masks/`` and ``meta.json`` is hard-linked (copied across file systems); ``refs/`` keeps
    its exact masks. The occluder for spill is :func:`touching_foreground` (an existing sequence has no
    occluder pass). ``meta.json`` gains ``mask_noise`` (parameters, ranges, lost frames, seed). Refuses a
    ``dst`` that exists and is not empty.
    """
    from ..core.sequence import Sequence, read_depth, read_mask, read_rgb, write_mask

    src, dst = Path(src), Path(dst)
    seq = Sequence(src)  # checks the layout
    if dst.exists() and any(dst.iterdir()):
        raise FileExistsError(f"dst: {dst} exists and is not empty")
    if dst.resolve() == src.resolve():
        raise ValueError("dst: must differ from src")
    for path in sorted(src.rglob("*")):
        rel = path.relative_to(src)
        if rel.parts[0] == "masks" or rel == Path("meta.json"):
            continue
        target = dst / rel
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            _link_or_copy(path, target)
    (dst / "masks").mkdir(parents=True, exist_ok=True)
    rng_params, rng_lost, rng_frames = noise_streams(seed)
    params = draw_params(rng_params, ranges)
    lost = lost_frames(rng_lost, len(seq), params.lost_rate)
    for i, name in enumerate(seq.names):
        if not seq.has_mask(i):
            continue
        frame_rng = np.random.default_rng(rng_frames.integers(0, 2**63))
        if lost[i]:
            continue
        mask_path = next(p for p in (src / "masks").iterdir() if p.stem == name)
        mask = read_mask(mask_path)
        rgb = read_rgb(seq.image_path(i))
        depth = read_depth(next(p for p in (src / "depth").iterdir() if p.stem == name))
        write_mask(dst / "masks" / f"{name}.png",
                   segmenter_noise(mask, rgb, depth, touching_foreground(mask, depth), frame_rng, params))
    meta = seq.meta
    meta["mask_noise"] = noise_meta(params, ranges, lost, seed, occluder="touching_foreground (no occluder pass)",
                                    names=seq.names)
    meta["masks_source"] = str(src)
    (dst / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return dst


def noise_meta(params: SegmenterNoiseParams, ranges: MaskNoiseRanges | None, lost: np.ndarray, seed: int,
               occluder: str, names: list[str] | None = None) -> dict:
    """The ``meta.json`` record of a sequence's mask noise."""
    lost_idx = [int(i) for i in np.flatnonzero(lost)]
    return {"model": "segmenter", "seed": seed, "stream": MASK_NOISE_STREAM, "params": params.to_dict(),
            "ranges": (ranges or MaskNoiseRanges()).to_dict(), "occluder": occluder,
            "lost_frames": [names[i] for i in lost_idx] if names is not None else [f"{i:06d}" for i in lost_idx],
            "order": ["boundary", "missed dark/specular", "spill onto occluder", "lost frames"]}
