"""Sequence readers (core/datasets): YCB-Video's native layout on the real frames, format detection, errors.

The real frames (``../shared/data/ycbv_real``) are read here with OpenCV and SciPy directly, so each check
compares the reader with the files themselves; the tests skip when the data is absent.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from conftest import SHARED

from uapose.core.datasets import FrameList, detect_format, open_sequence, refs_from
from uapose.core.sequence import SequenceError

REAL = SHARED / "data" / "ycbv_real"


def _scene(name: str = "0050"):
    path = REAL / name
    if not path.is_dir():
        pytest.skip(f"real YCB-Video frames not found at {path}")
    return path


def test_ycbv_frame_matches_its_files():
    import cv2
    import scipy.io

    scene = _scene()
    seq = open_sequence(scene, object="006_mustard_bottle")
    assert detect_format(scene) == "ycbv" and seq.format == "ycbv" and seq.object == "006_mustard_bottle"
    assert len(seq) == 20 and seq.names[0] == "000001"
    f = seq[0]
    label = cv2.imread(str(scene / "000001-label.png"), cv2.IMREAD_UNCHANGED)
    raw = cv2.imread(str(scene / "000001-depth.png"), cv2.IMREAD_UNCHANGED)
    bgr = cv2.imread(str(scene / "000001-color.png"))
    meta = scipy.io.loadmat(str(scene / "000001-meta.mat"))
    assert f.mask.sum() == (label == 5).sum() > 1000  # class 5 = 006_mustard_bottle
    assert np.allclose(f.depth, raw / float(meta["factor_depth"][0, 0]))
    assert np.array_equal(f.rgb, bgr[:, :, ::-1])
    assert np.allclose(f.K, meta["intrinsic_matrix"])
    k = list(meta["cls_indexes"].ravel()).index(5)
    assert np.allclose(f.pose[:3], meta["poses"][:, :, k]) and np.allclose(f.pose[3], [0, 0, 0, 1])
    assert seq.has_mask(0) and seq.has_pose(0)


def test_ycbv_pose_puts_the_moved_scan_on_its_mask():
    """The scan moved into the YCB-Video frame, posed by the ground truth, projects inside the label mask."""
    import trimesh

    seq = open_sequence(_scene(), object="006_mustard_bottle")
    model = seq.model_path
    if model is None:
        pytest.skip("shared YCB scan not found")
    f = seq[0]
    v = np.asarray(trimesh.load(model, process=False, force="mesh").vertices)
    pc = v @ f.pose[:3, :3].T + f.pose[:3, 3]
    uv = np.round(pc[:, :2] / pc[:, 2:] * [f.K[0, 0], f.K[1, 1]] + f.K[:2, 2]).astype(int)
    inside = f.mask[uv[:, 1].clip(0, 479), uv[:, 0].clip(0, 639)]
    assert inside.mean() > 0.95
    # and the depth of the visible side agrees: masked depth median within 3 cm of the vertices' nearest quarter
    z = np.median(f.depth[f.mask & (f.depth > 0)])
    assert np.quantile(pc[:, 2], 0.05) - 0.03 < z < np.quantile(pc[:, 2], 0.6)


def test_refs_from_another_scene_carry_their_poses_and_masks():
    _scene("0001")
    refs = refs_from(f"{REAL / '0001'}:000001,000020", object="003_cracker_box")
    assert isinstance(refs, FrameList) and refs.names == ["000001", "000020"]
    assert all(v.pose is not None and v.mask.any() for v in refs.frames)
    default = refs_from(str(REAL / "0001"), object="003_cracker_box")
    assert default.names == ["000001", "000020"]  # first and last
    by_index = refs_from(f"{REAL / '0001'}:0,-1", object="003_cracker_box")
    assert by_index.names == ["000001", "000020"]


@pytest.mark.parametrize("object, message", [
    ("007_bogus", "not a YCB-Video object"),
    ("011_banana", "is not in this scene"),  # class 10 appears in 0050 only
    ("99", "class ids are 1..21"),
    (None, "choose one with --object"),
])
def test_ycbv_object_errors_name_the_problem(object, message):
    with pytest.raises(SequenceError, match=message):
        open_sequence(_scene("0001"), object=object)


def test_ycbv_bad_or_missing_meta_names_the_file(tmp_path):
    scene = _scene()
    for ext in ("color.png", "depth.png", "label.png"):
        shutil.copy(scene / f"000001-{ext}", tmp_path / f"000001-{ext}")
    (tmp_path / "000001-meta.mat").write_bytes(b"not a MATLAB file")
    with pytest.raises(SequenceError, match=r"000001-meta\.mat.*not a readable MATLAB file"):
        open_sequence(tmp_path, object="006_mustard_bottle")
    # a missing meta.mat for a later frame: the error names that file when the frame is read
    shutil.copy(scene / "000001-meta.mat", tmp_path / "000001-meta.mat")
    for ext in ("color.png", "depth.png", "label.png"):
        shutil.copy(scene / f"000002-{ext}", tmp_path / f"000002-{ext}")
    seq = open_sequence(tmp_path, object="006_mustard_bottle")
    with pytest.raises(SequenceError, match=r"000002-meta\.mat: missing"):
        seq[1]


def test_unknown_folder_and_format_are_clear(tmp_path):
    with pytest.raises(SequenceError, match="not a sequence folder of a known format"):
        open_sequence(tmp_path)
    with pytest.raises(SequenceError, match="--format"):
        open_sequence(tmp_path, format="bop2")
