"""One test frame prepared for render-and-compare: checked once, with the maps every hypothesis reads.

A refiner or scorer associates rendered model points with the observation by projecting them
into the full-resolution frame (projective association), so the observation is never cropped per
hypothesis; only the renders are. What is prepared here, once per frame:

- ``valid``: mask pixels with a depth reading;
- ``sdf``: the signed distance (pixels) to the observed mask boundary, positive outside, and its
  gradient, for the silhouette term;
- on demand, a photometric channel (intensity, or chromaticity along a model's direction) and the
  gradient of its blurred copy, for the photometric term (:meth:`Observation.photometric_maps`);

both over a region around the mask (``roi``), which is all that renders of hypotheses near the
object ever look at.

:func:`check_frame` gives a bad frame a status string ("no_mask", "empty_mask", "no_depth")
instead of letting it fail deep inside numpy.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ..camera import check_intrinsics

FRAME_OK = "ok"

CHROMA_OFFSET = 30.0
"""Added to r + g + b (0-255 each) before dividing: keeps the chromaticity of dark pixels, which
is mostly sensor noise, near the neutral value instead of amplifying the noise."""


def photometric_channel(rgb: np.ndarray, direction: np.ndarray | None = None) -> np.ndarray:
    """(...) float32 photometric channel of uint8 RGB (..., 3).

    ``direction`` None: intensity in [0, 1]. A (3,) direction: its dot product with the
    chromaticity ``rgb / (r + g + b + CHROMA_OFFSET)``, which shading (a common factor on the three
    channels) leaves unchanged. The same function makes the model's vertex values.
    """
    c = np.asarray(rgb)
    r, g, b = (c[..., k].astype(np.float32) for k in range(3))  # channel by channel: a strided
    if direction is None:                                       # sum over the last axis is slow
        return (0.299 / 255.0) * r + (0.587 / 255.0) * g + (0.114 / 255.0) * b
    e = np.asarray(direction, np.float64)
    num = np.float32(e[0]) * r + np.float32(e[1]) * g + np.float32(e[2]) * b
    return num / (r + g + b + np.float32(CHROMA_OFFSET))


@contextmanager
def _single_thread_cv2():
    """OpenCV's thread pool costs more than it saves on these small images (measured: 3x slower on
    a busy 2-core machine); run single-threaded and restore the caller's setting."""
    import cv2

    threads = cv2.getNumThreads()
    if threads == 1:  # the `uapose` command runs OpenCV on one thread throughout (cli/__init__.py)
        yield
        return
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(threads)


def _gradient(img: np.ndarray) -> np.ndarray:
    """(2, h, w) float32 gradient (d/dx, d/dy) of an (h, w) float32 image: Sobel with ksize 3 over 8.

    Sobel writes into the result's two planes (no stacked copy: 0.25 -> 0.17 ms at 200 x 300); its own
    ``scale=`` is not used, as that path rounds some pixels differently.
    """
    import cv2

    grad = np.empty((2,) + img.shape, np.float32)
    cv2.Sobel(img, cv2.CV_32F, 1, 0, dst=grad[0], ksize=3)
    cv2.Sobel(img, cv2.CV_32F, 0, 1, dst=grad[1], ksize=3)
    grad *= 0.125  # Sobel with ksize 3 is 8x the central-difference gradient per pixel
    return grad


@dataclass
class Observation:
    """A frame (duck-types ``core.sequence.Frame``) plus the maps of the render-and-compare terms."""

    rgb: np.ndarray
    """(H, W, 3) uint8."""
    depth: np.ndarray
    """(H, W) float32 metres; a value that is not > 0 (0, NaN) is no reading."""
    K: np.ndarray
    """(3, 3) float64 intrinsics."""
    mask: np.ndarray
    """(H, W) bool object mask."""
    valid: np.ndarray
    """(H, W) bool: mask & depth > 0."""
    sdf: np.ndarray
    """(h, w) float32 signed distance to the mask boundary in pixels (> 0 outside the mask) over ``roi``."""
    sdf_grad: np.ndarray
    """(2, h, w) float32 gradient of ``sdf``."""
    mask_area: int
    """Number of mask pixels."""
    roi: tuple[int, int, int, int] = (0, 0, 0, 0)
    """(y0, y1, x0, x1): the frame region that ``sdf`` and the photometric maps cover (the mask's
    bounding box with a margin); ``sdf[0, 0]`` is frame pixel (x0, y0)."""
    photo_blur: float = 1.5
    """Gaussian sigma (pixels) of the photometric gradient."""
    name: str = ""
    pose: np.ndarray | None = None
    """Ground truth when the frame carries it (never used by the estimator)."""
    _photo: dict = field(default_factory=dict, repr=False)

    def photometric_maps(self, direction: np.ndarray | None = None,
                         blur: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """((h, w) channel, (2, h, w) gradient of its blurred copy) over ``roi``; cached.

        Args:
            direction: (3,) chromaticity direction, or None for intensity.
            blur: Gaussian sigma (pixels) of the gradient's copy (default ``photo_blur``).


        The channel is :func:`photometric_channel` of the frame's RGB. The residual compares the
        unblurred channel (the model's vertex values are not blurred either, so the optimum is
        unbiased); the gradient comes from a blurred copy, which widens the basin of the term.
        """
        blur = self.photo_blur if blur is None else float(blur)
        dkey = None if direction is None else tuple(np.round(np.asarray(direction, np.float64), 6))
        key = (dkey, round(blur, 3))
        if key not in self._photo:
            import cv2

            if (dkey, None) not in self._photo:
                y0, y1, x0, x1 = self.roi
                self._photo[(dkey, None)] = np.ascontiguousarray(
                    photometric_channel(self.rgb[y0:y1, x0:x1], direction))
            ch = self._photo[(dkey, None)]
            with _single_thread_cv2():
                smooth = cv2.GaussianBlur(ch, (0, 0), blur) if blur > 0 else ch
                grad = _gradient(smooth)
            self._photo[key] = (ch, grad)
        return self._photo[key]

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # type: ignore[return-value]


def _check_arrays(frame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Boundary checks on a Frame-like object; raises ``ValueError`` naming the field."""
    for attr in ("rgb", "depth", "K"):
        if getattr(frame, attr, None) is None:
            raise ValueError(f"frame.{attr}: missing")
    depth = np.asarray(frame.depth)
    if depth.ndim != 2:
        raise ValueError(f"frame.depth: expected (H, W), got {depth.shape}")
    rgb = np.asarray(frame.rgb)
    if rgb.shape != depth.shape + (3,):
        raise ValueError(f"frame.rgb: expected {depth.shape + (3,)} to match the depth, got {rgb.shape}")
    K = check_intrinsics(frame.K, "frame.K")
    if K.ndim != 2:
        raise ValueError(f"frame.K: expected (3, 3), got {K.shape}")
    mask = getattr(frame, "mask", None)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise ValueError(f"frame.mask: expected {depth.shape} to match the depth, got {mask.shape}")
        mask = mask.astype(bool)
    return rgb, depth, K, mask


def check_frame(frame, min_valid_pixels: int = 30) -> str:
    """``"ok"``, or why the frame cannot be used: ``"no_mask"``, ``"empty_mask"``, ``"no_depth"``.

    Malformed arrays (wrong shapes, bad K) raise ``ValueError`` naming the field.
    """
    _, depth, _, mask = _check_arrays(frame)
    if mask is None:
        return "no_mask"
    if not mask.any():
        return "empty_mask"
    d = depth[mask]
    if int(np.count_nonzero(np.isfinite(d) & (d > 0))) < min_valid_pixels:
        return "no_depth"
    return FRAME_OK


def _roi(mask: np.ndarray, margin: float) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1): the mask's bounding box grown by ``margin`` x its larger side + 16 px."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return 0, 0, 0, 0
    H, W = mask.shape
    grow = int(margin * max(rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1)) + 16
    return (max(rows[0] - grow, 0), min(rows[-1] + 1 + grow, H), max(cols[0] - grow, 0), min(cols[-1] + 1 + grow, W))


def prepare_observation(frame, photo_blur: float = 1.5, roi_margin: float = 0.5) -> Observation:
    """Build the :class:`Observation` of a frame that :func:`check_frame` passed.

    Args:
        frame: a ``core.sequence.Frame`` (or anything with rgb, depth, K, mask), or an Observation
            (returned unchanged).
        photo_blur: Gaussian sigma (pixels) applied to the photometric channel before its
            gradient; a little blur widens the basin of the photometric term.
        roi_margin: the intensity and mask-distance maps cover the mask's bounding box grown by
            this x its larger side (+16 px).
    """
    if isinstance(frame, Observation):
        return frame
    with _single_thread_cv2():
        return _prepare(frame, photo_blur, roi_margin)


def _prepare(frame, photo_blur: float, roi_margin: float) -> Observation:
    import cv2

    rgb, depth, K, mask = _check_arrays(frame)
    if mask is None:
        raise ValueError("frame.mask: missing (the pose engine needs an object mask per frame)")
    # Kernels treat any depth that is not > 0 (0, negative, NaN) as no reading: no copy needed.
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    # Only a region around the mask is ever compared (renders of hypotheses near the object), so
    # the maps cover that region: a full-frame distance transform costs more than a tracking
    # step's Gauss-Newton updates.
    y0, y1, x0, x1 = _roi(mask, roi_margin)
    sl = (slice(y0, y1), slice(x0, x1))
    m8 = mask[sl].astype(np.uint8)
    outside = cv2.distanceTransform(1 - m8, cv2.DIST_L2, cv2.DIST_MASK_5)
    inside = cv2.distanceTransform(m8, cv2.DIST_L2, cv2.DIST_MASK_5)
    # Boundary halfway between the last mask pixel and the first background pixel.
    sdf = np.where(m8 > 0, 0.5 - inside, outside - 0.5).astype(np.float32)
    sgrad = _gradient(sdf)
    return Observation(
        rgb=rgb, depth=depth, K=K, mask=mask, valid=mask & (depth > 0), sdf=sdf, sdf_grad=sgrad,
        mask_area=int(np.count_nonzero(mask)), roi=(y0, y1, x0, x1), photo_blur=float(photo_blur),
        name=str(getattr(frame, "name", "")), pose=getattr(frame, "pose", None),
    )
