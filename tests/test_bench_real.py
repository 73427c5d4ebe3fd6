"""``uapose bench-real`` helpers that need no real frames: the tracked masks' IoU with the sequence's masks."""

from types import SimpleNamespace

import cv2
import numpy as np

from uapose.cli.bench_real import tracked_mask_iou


def test_tracked_mask_iou_against_hand_counted_overlaps(tmp_path):
    """Frame 0 (given, no file in RUN/masks) is skipped; frames 1 and 2 overlap their truths by 1 and by 1/2."""
    truth = np.zeros((3, 20, 20), bool)
    truth[:, 5:15, 5:15] = True  # 100 pixels each
    tracked = {1: truth[1].copy(), 2: np.zeros((20, 20), bool)}
    tracked[2][5:15, 5:10] = True  # 50 of the 100, nothing outside: IoU 50 / 100
    (tmp_path / "masks").mkdir()
    for i, m in tracked.items():
        cv2.imwrite(str(tmp_path / "masks" / f"{i:06d}.png"), m.astype(np.uint8) * 255)
    seq = SimpleNamespace(names=[f"{i:06d}" for i in range(3)], frame=lambda i: SimpleNamespace(mask=truth[i]))
    assert tracked_mask_iou(seq, tmp_path) == (1.0 + 0.5) / 2


def test_tracked_mask_iou_none_without_tracked_masks(tmp_path):
    (tmp_path / "masks").mkdir()
    seq = SimpleNamespace(names=["000000"], frame=lambda i: SimpleNamespace(mask=np.ones((4, 4), bool)))
    assert tracked_mask_iou(seq, tmp_path) is None
