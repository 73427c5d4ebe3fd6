"""RUN/masks.png, the contact sheet of a run's tracked masks (``core/masks/sheet.py``).

The tinted pixels of a tile are checked against the mask they come from, downscaled independently here, and
the loop's sheet against the masks the run wrote.
"""

import csv

import cv2
import numpy as np
import pytest
from test_online_e2e import _fast_settings, _render_sequence

from uapose.core.assets import demo_mesh
from uapose.core.masks.sheet import TINT, mask_sheet, mask_tile, pick_frames
from uapose.core.mesh import load_mesh
from uapose.core.online import OnlineRunner, OnlineSettings
from uapose.core.sequence import read_mask, read_rgb


def test_pick_frames_spreads_over_the_run_and_keeps_both_ends():
    assert pick_frames([5, 1, 3], 12) == [1, 3, 5]
    picked = pick_frames(list(range(100)), 12)
    assert len(picked) == 12 and picked[0] == 0 and picked[-1] == 99
    assert max(np.diff(picked)) - min(np.diff(picked)) <= 1  # evenly spaced
    with pytest.raises(ValueError, match="n: must be >= 1"):
        pick_frames([1], 0)


def test_a_tile_tints_exactly_the_mask_pixels():
    H, W, width = 96, 128, 64
    rgb = np.full((H, W, 3), 100, np.uint8)
    yy, xx = np.mgrid[:H, :W]
    mask = (yy - 50) ** 2 + (xx - 70) ** 2 < 25 ** 2
    tile = mask_tile(rgb, mask, "000007 tracker", width=width)
    assert tile.shape == (48, 64, 3) and tile.dtype == np.uint8
    # the mask at the tile's scale, by sampling each tile pixel's source pixel (2 x 2 blocks: nearest = top-left)
    small = mask[::2, ::2]
    changed = np.any(tile != 100, axis=2)
    below_label = np.zeros_like(changed)
    below_label[16:] = True
    assert np.array_equal(changed & below_label, small & below_label)
    # every channel moved towards TINT
    inside = small & below_label
    assert np.all((tile[inside].astype(np.float32) - 100) * (TINT - 100) > 0)
    with pytest.raises(ValueError, match="mask: expected shape"):
        mask_tile(rgb, mask[1:], "x")


def test_the_sheet_lays_tiles_in_rows():
    tiles = [np.full((10, 20, 3), k, np.uint8) for k in range(1, 6)]
    sheet = mask_sheet(tiles, columns=4)
    assert sheet.shape == (20, 80, 3)
    assert sheet[0, 0, 0] == 1 and sheet[0, 79, 0] == 4 and sheet[10, 0, 0] == 5 and sheet[10, 20, 0] == 0


def test_a_tracked_run_writes_the_sheet_of_its_masks(tmp_path):
    root = tmp_path / "seq"
    # the object moves 4 cm a frame, so that each frame's mask lies elsewhere and a tile showing the wrong one shows
    _render_sequence(root, load_mesh(demo_mesh()), ref_degs=(-15, 15), frame_degs=[0, 0, 0],
                     frame_shifts=[[0.04 * k, 0.0, 0.0] for k in range(3)])
    model, pose = _fast_settings()
    run = tmp_path / "run"
    OnlineRunner(root, run, OnlineSettings(masks="track", no_completion=True), pose, model).run(progress=False)
    with open(run / "frames.csv", newline="") as f:
        tracked = [r["name"] for r in csv.DictReader(f) if r["mask_source"].startswith("tracker")]
    assert len(tracked) == 2
    sheet = read_rgb(run / "masks.png")
    H, W = read_mask(run / "masks" / f"{tracked[0]}.png").shape
    h = round(H * 256 / W)
    assert sheet.shape == (h, 2 * 256, 3)
    masks = [read_mask(run / "masks" / f"{name}.png") for name in tracked]
    for k, name in enumerate(tracked):  # each tile's tinted area sits where that frame's written mask is
        mask = masks[k]
        tile = sheet[:, k * 256:(k + 1) * 256].astype(np.float32)
        base = read_rgb(root / "rgb" / f"{name}.png")
        plain = cv2.resize(base, (256, h), interpolation=cv2.INTER_AREA).astype(np.float32)
        tinted = np.linalg.norm(tile - plain, axis=2) > 20
        tinted[:16] = False
        ys, xs = np.nonzero(mask)
        ty, tx = np.nonzero(tinted)
        assert abs(ty.mean() - ys.mean() * h / H) < 3 and abs(tx.mean() - xs.mean() * 256 / W) < 3
        # pixel for pixel: the tinted pixels are this frame's mask sampled at the tile's scale, not the other's
        iou = []
        for m in masks:
            small = cv2.resize(m.view(np.uint8), (256, h), interpolation=cv2.INTER_NEAREST) > 0
            small[:16] = False
            iou.append((tinted & small).sum() / (tinted | small).sum())
        assert iou[k] > 0.97 and iou[1 - k] < 0.8, iou
