"""A contact sheet of a run's tracked masks: RUN/masks.png, one look instead of a folder of PNGs.

With only a first mask, every later mask comes from a mask source, and whether it followed the object is
the first thing a user wants to know. The sheet shows up to ``n`` of those frames, evenly spaced, each
downscaled with its mask tinted and outlined, and labelled with the frame's name and mask source (a
collapsed estimate, replaced by the pose prior, says so).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TINT = np.array([0, 200, 255], np.float32)
"""RGB of the mask's tint and outline (cyan: it stands out on skin, wood and the YCB objects' labels)."""


def pick_frames(indices: list[int], n: int) -> list[int]:
    """Up to ``n`` of ``indices`` (sorted), evenly spaced, the first and the last always among them."""
    if n < 1:
        raise ValueError(f"n: must be >= 1, got {n}")
    indices = sorted(indices)
    if len(indices) <= n:
        return indices
    at = np.round(np.linspace(0, len(indices) - 1, n)).astype(int)
    return [indices[k] for k in at]


def mask_tile(rgb: np.ndarray, mask: np.ndarray, label: str, width: int = 256, alpha: float = 0.45) -> np.ndarray:
    """(h, width, 3) uint8: ``rgb`` (H, W, 3) uint8 scaled to ``width``, ``mask`` (H, W) bool tinted and outlined.

    The tile's tinted pixels are the mask's pixels at the tile's scale (nearest-neighbour), so a reader can
    compare the two directly.
    """
    import cv2

    rgb = np.asarray(rgb)
    mask = np.asarray(mask, bool)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if mask.shape != rgb.shape[:2]:
        raise ValueError(f"mask: expected shape {rgb.shape[:2]}, got {mask.shape}")
    H, W = mask.shape
    h = max(1, int(round(H * width / W)))
    img = cv2.resize(rgb, (width, h), interpolation=cv2.INTER_AREA).astype(np.float32)
    m = cv2.resize(mask.view(np.uint8), (width, h), interpolation=cv2.INTER_NEAREST) > 0
    img[m] = (1 - alpha) * img[m] + alpha * TINT
    out = np.clip(img, 0, 255).astype(np.uint8)
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, tuple(int(c) for c in TINT), 1)
    cv2.rectangle(out, (0, 0), (width - 1, 15), (0, 0, 0), -1)
    cv2.putText(out, label, (3, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def mask_sheet(tiles: list[np.ndarray], columns: int = 4) -> np.ndarray:
    """The tiles (each (h, w, 3) uint8, one size) in rows of ``columns``, the last row padded black."""
    if not tiles:
        raise ValueError("tiles: none given")
    h, w = tiles[0].shape[:2]
    if any(t.shape != tiles[0].shape for t in tiles):
        raise ValueError("tiles: all must have one shape")
    columns = max(1, min(int(columns), len(tiles)))
    rows = -(-len(tiles) // columns)
    sheet = np.zeros((rows * h, columns * w, 3), np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = t
    return sheet


def write_mask_sheet(path: str | Path, frames: list[tuple[str, Path, Path]], n: int = 12) -> Path | None:
    """Write the sheet of ``frames`` ((label, RGB image path, mask PNG path), in frame order) to ``path``.

    Up to ``n`` of them, evenly spaced (:func:`pick_frames`); frames whose files cannot be read are left out.
    Returns the path, or None when no frame could be shown.
    """
    import cv2

    from ..sequence import SequenceError, read_mask, read_rgb

    tiles = []
    for k in pick_frames(list(range(len(frames))), n):
        label, rgb_path, mask_path = frames[k]
        try:
            rgb, mask = read_rgb(rgb_path), read_mask(mask_path)
        except (SequenceError, OSError):
            continue
        if mask.shape != rgb.shape[:2]:
            continue
        tiles.append(mask_tile(rgb, mask, label))
    if not tiles:
        return None
    path = Path(path)
    if not cv2.imwrite(str(path), mask_sheet(tiles)[:, :, ::-1]):
        raise OSError(f"{path}: could not write the mask sheet")
    return path
