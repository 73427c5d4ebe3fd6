"""The sequence folder: round trip and clear errors on malformed folders."""

import cv2
import numpy as np
import pytest

from uapose.core import sequence as sq

K = np.array([[500.0, 0, 31.5], [0, 500.0, 23.5], [0, 0, 1]])


def _frame(rng, h=48, w=64, with_pose=True):
    depth = rng.uniform(0.4, 1.2, size=(h, w)).astype(np.float32)
    depth[0, 0] = 0
    T = np.eye(4)
    T[:3, 3] = rng.normal(size=3)
    return sq.Frame(rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8), depth=depth, K=K,
                    mask=depth > 0.8, pose=T if with_pose else None)


def _write_seq(root, rng, n=3):
    root.mkdir(parents=True, exist_ok=True)
    sq.write_K(root / "cam_K.txt", K)
    frames = [_frame(rng) for _ in range(n)]
    for i, f in enumerate(frames):
        sq.write_frame(root, f"{i:06d}", f)
    return frames


def test_roundtrip(tmp_path, rng):
    frames = _write_seq(tmp_path / "seq", rng)
    seq = sq.Sequence(tmp_path / "seq")
    assert len(seq) == 3 and seq.names == ["000000", "000001", "000002"]
    for f, g in zip(frames, seq):
        np.testing.assert_array_equal(g.rgb, f.rgb)
        # uint16 millimetres: within half a millimetre; 0 stays "no reading".
        assert np.abs(g.depth - f.depth).max() <= 0.0005 + 1e-7
        assert g.depth[0, 0] == 0
        np.testing.assert_array_equal(g.mask, f.mask)
        np.testing.assert_allclose(g.pose, f.pose, rtol=1e-9)
        np.testing.assert_allclose(g.K, K)
    assert seq.refs is None and seq.model_path is None


def test_depth_png_is_uint16_millimetres(tmp_path):
    sq.write_depth(tmp_path / "d.png", np.array([[0.0, 1.2344, np.nan, 70.0]], np.float32))
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, [[0, 1234, 0, 65535]])  # NaN = no reading; clipped at 65.535 m


def test_missing_intrinsics_names_the_file(tmp_path, rng):
    _write_seq(tmp_path / "seq", rng)
    (tmp_path / "seq" / "cam_K.txt").unlink()
    with pytest.raises(sq.SequenceError, match=r"cam_K\.txt: missing"):
        sq.Sequence(tmp_path / "seq")


def test_eight_bit_depth_is_rejected(tmp_path, rng):
    _write_seq(tmp_path / "seq", rng)
    bad = tmp_path / "seq" / "depth" / "000001.png"
    cv2.imwrite(str(bad), np.full((48, 64), 100, np.uint8))
    seq = sq.Sequence(tmp_path / "seq")
    with pytest.raises(sq.SequenceError, match=r"000001\.png: depth PNG must be uint16"):
        seq[1]


def test_frame_size_change_is_rejected(tmp_path, rng):
    _write_seq(tmp_path / "seq", rng)
    seq_dir = tmp_path / "seq"
    sq.write_frame(seq_dir, "000002", _frame(rng, h=40, w=64))
    seq = sq.Sequence(seq_dir)
    seq[0]
    with pytest.raises(sq.SequenceError, match=r"000002\.png: frame size"):
        seq[2]


def test_mask_of_wrong_size_is_rejected(tmp_path, rng):
    _write_seq(tmp_path / "seq", rng)
    sq.write_mask(tmp_path / "seq" / "masks" / "000001.png", np.ones((10, 10), bool))
    with pytest.raises(sq.SequenceError, match=r"masks/000001\.png: mask size"):
        sq.Sequence(tmp_path / "seq")[1]


def test_first_mask_required_and_bad_pose_named(tmp_path, rng):
    _write_seq(tmp_path / "seq", rng)
    (tmp_path / "seq" / "annotated_poses" / "000001.txt").write_text("1 2 3\n")
    with pytest.raises(sq.SequenceError, match=r"000001\.txt: expected a 4x4"):
        sq.Sequence(tmp_path / "seq")[1]
    (tmp_path / "seq" / "masks" / "000000.png").unlink()
    with pytest.raises(sq.SequenceError, match="first frame needs an object mask"):
        sq.Sequence(tmp_path / "seq")


def test_missing_depth_named(tmp_path, rng):
    _write_seq(tmp_path / "seq", rng)
    (tmp_path / "seq" / "depth" / "000002.png").unlink()
    with pytest.raises(sq.SequenceError, match=r"depth/000002\.png: missing"):
        sq.Sequence(tmp_path / "seq")


def test_rgb_reader_converts_every_png_kind_to_8_bit_rgb(tmp_path, rng):
    """8-bit RGB (the fast path), grey, RGBA and 16-bit PNGs all read as (H, W, 3) uint8 RGB."""
    rgb = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    grey = rng.integers(0, 256, (6, 7), dtype=np.uint8)
    rgb16 = rng.integers(0, 65536, (6, 7, 3), dtype=np.uint16)
    alpha = rng.integers(0, 256, (6, 7, 1), dtype=np.uint8)
    cases = {  # what is written (channels in file order: OpenCV writes BGR) -> the RGB expected back
        "rgb": (rgb[:, :, ::-1], rgb),
        "grey": (grey, np.repeat(grey[:, :, None], 3, axis=2)),
        "rgba": (np.concatenate([rgb[:, :, ::-1], alpha], axis=2), rgb),
        "rgb16": (rgb16[:, :, ::-1], (rgb16 >> 8).astype(np.uint8)),
    }
    for name, (stored, expected) in cases.items():
        cv2.imwrite(str(tmp_path / f"{name}.png"), np.ascontiguousarray(stored))
        got = sq.read_rgb(tmp_path / f"{name}.png")
        assert got.dtype == np.uint8 and got.shape == (6, 7, 3) and got.flags["C_CONTIGUOUS"], name
        np.testing.assert_array_equal(got, expected, err_msg=name)


def test_pose_files_read_as_numpy_reads_them(tmp_path, rng):
    """``read_pose`` parses plain rows itself (faster); it must agree with ``np.loadtxt`` on what that reads
    (comments, tabs, any float spelling) and reject what is not a finite 4x4 matrix, naming the file."""
    from uapose.core.sequence import SequenceError, read_pose, write_pose

    T = np.eye(4)
    T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    T[:3, 3] = rng.normal(size=3)
    write_pose(tmp_path / "a.txt", T)
    np.testing.assert_array_equal(read_pose(tmp_path / "a.txt"), np.loadtxt(tmp_path / "a.txt"))
    odd = "# object to camera\n" + "\n".join("\t".join(f"{v:.17e}" for v in row) + "  # row" for row in T) + "\n\n"
    (tmp_path / "b.txt").write_text(odd)
    np.testing.assert_array_equal(read_pose(tmp_path / "b.txt"), T)
    for name, text, problem in [("c.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n", "expected a 4x4 matrix"),
                                ("d.txt", " ".join(["1"] * 16), "expected a 4x4 matrix"),
                                ("e.txt", "1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n", "cannot read a 4x4 pose"),
                                ("f.txt", "1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "non-finite")]:
        (tmp_path / name).write_text(text)
        with pytest.raises(SequenceError, match=f"{name}.*{problem}"):
            read_pose(tmp_path / name)
