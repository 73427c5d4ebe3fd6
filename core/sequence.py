"""The sequence folder of SPEC section 8 (YCBInEOAT layout): reading and writing.

::

    SEQ/cam_K.txt  rgb/NNNNNN.png  depth/NNNNNN.png (uint16 mm)  masks/NNNNNN.png
    annotated_poses/NNNNNN.txt (4x4, optional)  refs/{rgb,depth,masks,poses}/ + refs/cam_K.txt
    model/ (ground-truth mesh, optional)  meta.json

Every reader error names the file and what is wrong with it (:class:`SequenceError`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

IMAGE_EXTS = (".png", ".jpg", ".jpeg")


class SequenceError(ValueError):
    """A malformed sequence folder or file; the message names the path."""


@dataclass
class Frame:
    """One RGB-D frame (SPEC section 7 in-memory formats)."""

    rgb: np.ndarray
    """(H, W, 3) uint8."""
    depth: np.ndarray
    """(H, W) float32 metres, 0 = no reading."""
    K: np.ndarray
    """(3, 3) float64 intrinsics."""
    mask: np.ndarray | None = None
    """(H, W) bool object mask, None when the sequence has none for this frame."""
    pose: np.ndarray | None = None
    """(4, 4) object-to-camera pose (ground truth or reference pose), None when unknown."""
    name: str = ""
    """File stem, e.g. ``000000``."""

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # type: ignore[return-value]


class FrameIndexing:
    """``len()``, ``seq[i]`` (-> ``self.frame(i)``), iteration and the range check, for a reader with ``names``,
    ``root`` and ``frame(i, with_pose=True)``."""

    names: list[str]
    root: Path

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> Frame:
        return self.frame(i)  # type: ignore[attr-defined]

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def _index(self, i: int) -> int:
        """``i`` in 0..len-1 (negative from the end); IndexError naming the folder otherwise."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"{self.root}: frame {i} out of range (0..{len(self) - 1})")
        return i % len(self)


# ---------------------------------------------------------------- single files

def read_K(path: str | Path) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: missing (the 3x3 camera intrinsics)")
    try:
        K = np.loadtxt(path, dtype=np.float64)
    except ValueError as e:
        raise SequenceError(f"{path}: not a 3x3 matrix of numbers ({e})") from None
    if K.shape != (3, 3):
        raise SequenceError(f"{path}: expected a 3x3 matrix, got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise SequenceError(f"{path}: not a pinhole intrinsics matrix (fx, fy > 0, last row 0 0 1)")
    return K


def read_json(path: str | Path) -> dict:
    """A JSON object from ``path``; {} when the file is absent, :class:`SequenceError` when malformed."""
    path = Path(path)
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise SequenceError(f"{path}: not valid JSON ({e})") from None


def write_K(path: str | Path, K: np.ndarray) -> None:
    np.savetxt(path, np.asarray(K, dtype=np.float64), fmt="%.10g")


def read_pose(path: str | Path) -> np.ndarray:
    path = Path(path)
    try:
        rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
        try:  # plain rows of numbers, as write_pose writes them: 6x faster than np.loadtxt (docs/speed.md)
            T = np.array(rows, dtype=np.float64)
        except ValueError:  # comments, ragged rows, words: np.loadtxt's reading of it, and its message
            T = np.loadtxt(path, dtype=np.float64)
    except (OSError, ValueError) as e:  # ValueError includes a file that is not text (UnicodeDecodeError)
        raise SequenceError(f"{path}: cannot read a 4x4 pose ({e})") from None
    if T.shape != (4, 4):
        raise SequenceError(f"{path}: expected a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise SequenceError(f"{path}: pose has non-finite entries")
    return T


def write_pose(path: str | Path, T: np.ndarray) -> None:
    """Write a 4x4 pose as text, atomically (a temporary file renamed over ``path``)."""
    import io

    from .io_utils import atomic_write_text

    buf = io.StringIO()
    np.savetxt(buf, np.asarray(T, dtype=np.float64), fmt="%.10g")
    atomic_write_text(path, buf.getvalue())


def _imread(path: Path, flags: int) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise SequenceError(f"{path}: missing")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise SequenceError(f"{path}: not a readable image")
    return img


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; grey, 16-bit or alpha images are converted as OpenCV's ``IMREAD_COLOR`` does."""
    import cv2

    path = Path(path)
    # An 8-bit BGR PNG read as it is and swapped by cvtColor: 3.4 ms less a 640x480 frame than IMREAD_COLOR
    # and a reversed-axis copy (docs/speed.md). Other files take IMREAD_COLOR (it also applies a JPEG's EXIF
    # orientation, which IMREAD_UNCHANGED does not).
    img = _imread(path, cv2.IMREAD_UNCHANGED) if path.suffix.lower() == ".png" else None
    if img is None or not (img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8):
        img = _imread(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def write_rgb(path: str | Path, rgb: np.ndarray) -> None:
    import cv2

    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"{path}: RGB must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    cv2.imwrite(str(path), np.ascontiguousarray(rgb[:, :, ::-1]))


def read_depth(path: str | Path) -> np.ndarray:
    """uint16 millimetre PNG -> float32 metres."""
    import cv2

    path = Path(path)
    d = _imread(path, cv2.IMREAD_UNCHANGED)
    if d.dtype != np.uint16:
        raise SequenceError(f"{path}: depth PNG must be uint16 millimetres, got {d.dtype}"
                            + (f" with {d.shape[2]} channels" if d.ndim == 3 else ""))
    if d.ndim != 2:
        raise SequenceError(f"{path}: depth PNG must have one channel, got {d.shape[2]}")
    return d.astype(np.float32) / 1000.0


def write_depth(path: str | Path, depth: np.ndarray) -> None:
    """float metres -> uint16 millimetre PNG (0 = no reading; clipped to 65.535 m)."""
    import cv2

    d = np.asarray(depth, dtype=np.float64)
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    mm = np.clip(np.round(d * 1000.0), 0, 65535).astype(np.uint16)
    cv2.imwrite(str(path), mm)


def read_mask(path: str | Path) -> np.ndarray:
    import cv2

    m = _imread(Path(path), cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        m = m.max(axis=2)
    return m > 0


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    import cv2

    cv2.imwrite(str(path), np.asarray(mask, dtype=bool).astype(np.uint8) * 255)


# ---------------------------------------------------------------- folders

def _stems(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS)


def _find(folder: Path, stem: str) -> Path | None:
    for ext in IMAGE_EXTS:
        p = folder / f"{stem}{ext}"
        if p.is_file():
            return p
    return None


class ViewFolder:
    """A folder of frames: ``rgb/ depth/ masks/`` and a pose folder, plus ``cam_K.txt``.

    The test sequence (poses in ``annotated_poses/``) and ``refs/`` (poses in ``poses/``) are
    both read through this class, and the readers of folders like it (YCBInEOAT, plain recordings).
    Frames load lazily; ``len()`` and indexing work.

    Args:
        depth_scale: metres per depth-PNG unit (0: millimetres, the SPEC's unit).
        K: (3, 3) intrinsics to use instead of ``cam_K.txt``.
        mask_dir: the mask folder's name.
    """

    def __init__(self, root: str | Path, pose_dir: str, depth_scale: float = 0.0, K: np.ndarray | None = None,
                 mask_dir: str = "masks") -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise SequenceError(f"{self.root}: not a folder")
        self.K = read_K(self.root / "cam_K.txt") if K is None else np.asarray(K, dtype=np.float64)
        self.depth_unit = float(depth_scale) or 0.001
        """Metres per stored depth unit (what ``seq[i].depth`` was scaled with)."""
        rgb_dir = self.root / "rgb"
        if not rgb_dir.is_dir():
            raise SequenceError(f"{rgb_dir}: missing (the RGB frames)")
        self.names = _stems(rgb_dir)
        if not self.names:
            raise SequenceError(f"{rgb_dir}: no images")
        if not (self.root / "depth").is_dir():
            raise SequenceError(f"{self.root / 'depth'}: missing (the depth frames)")
        for name in self.names:
            if _find(self.root / "depth", name) is None:
                other = sorted((self.root / "depth").glob(f"{name}.*"))
                if other:
                    raise SequenceError(f"{other[0]}: unsupported depth format {other[0].suffix!r} (depth must be a "
                                        "uint16 PNG in millimetres, SPEC section 8)")
                raise SequenceError(f"{self.root / 'depth' / (name + '.png')}: missing (rgb/{name} has no depth)")
        self.pose_dir = self.root / pose_dir
        self.mask_dir = self.root / mask_dir
        self._shape: tuple[int, int] | None = None

    def __len__(self) -> int:
        return len(self.names)

    def image_path(self, i: int) -> Path:
        """The RGB file of frame ``i``."""
        path = _find(self.root / "rgb", self.names[i])
        if path is None:
            raise SequenceError(f"{self.root / 'rgb'}: no image for frame {self.names[i]}")
        return path

    def depth_path(self, i: int) -> Path:
        """The depth file of frame ``i``."""
        return _find(self.root / "depth", self.names[i]) or self.root / "depth" / f"{self.names[i]}.png"

    def has_pose(self, i: int) -> bool:
        return (self.pose_dir / f"{self.names[i]}.txt").is_file()

    def has_mask(self, i: int) -> bool:
        return self.mask_dir.is_dir() and _find(self.mask_dir, self.names[i]) is not None

    def __getitem__(self, i: int) -> Frame:
        return self.frame(i)

    def frame(self, i: int, with_pose: bool = True) -> Frame:
        """Frame ``i``; ``with_pose=False`` leaves the pose file unread (``run`` never needs ground truth)."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"{self.root}: frame {i} out of range (0..{len(self) - 1})")
        name = self.names[i]
        rgb_path = _find(self.root / "rgb", name)
        depth_path = _find(self.root / "depth", name)
        rgb = read_rgb(rgb_path)  # type: ignore[arg-type]
        depth = read_depth(depth_path)  # type: ignore[arg-type]
        if self.depth_unit != 0.001:
            depth = (depth * np.float32(self.depth_unit / 0.001)).astype(np.float32)
        if rgb.shape[:2] != depth.shape:
            depth = self._fit_depth(depth, rgb.shape[:2], depth_path, rgb_path)  # type: ignore[arg-type]
        if self._shape is None:
            self._shape = depth.shape
        elif depth.shape != self._shape:
            raise SequenceError(f"{depth_path}: frame size {depth.shape[::-1]} differs from the first frame's {self._shape[::-1]}")
        mask = None
        if self.has_mask(i):
            mask_path = _find(self.mask_dir, name)
            mask = read_mask(mask_path)  # type: ignore[arg-type]
            if mask.shape != depth.shape:
                raise SequenceError(f"{mask_path}: mask size {mask.shape[::-1]} does not match its image {depth.shape[::-1]}")
        pose = read_pose(self.pose_dir / f"{name}.txt") if with_pose and self.has_pose(i) else None
        return Frame(rgb=rgb, depth=depth, K=self.K.copy(), mask=mask, pose=pose, name=name)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def _fit_depth(self, depth: np.ndarray, shape: tuple[int, int], depth_path: Path, rgb_path: Path) -> np.ndarray:
        """Depth of another size than its colour image: an error here (a reader of recordings may resample)."""
        raise SequenceError(f"{depth_path}: size {depth.shape[::-1]} differs from {rgb_path} {shape[::-1]}")

    def gt_poses(self) -> list[np.ndarray | None]:
        return [read_pose(self.pose_dir / f"{n}.txt") if self.has_pose(i) else None
                for i, n in enumerate(self.names)]


class Sequence(ViewFolder):
    """A test sequence folder (SPEC section 8)."""

    format = "spec"
    object = None

    def __init__(self, root: str | Path, depth_scale: float = 0.0) -> None:
        super().__init__(root, "annotated_poses", depth_scale)
        if not self.has_mask(0):
            raise SequenceError(f"{self.mask_dir / (self.names[0] + '.png')}: missing (the first frame needs an object mask)")

    @property
    def refs(self):
        """The posed references: ``refs/`` (None when the folder has none), unless set from elsewhere
        (``core.datasets.refs_from``)."""
        if getattr(self, "_refs", None) is not None:
            return self._refs
        ref_root = self.root / "refs"
        return ViewFolder(ref_root, "poses", self.depth_unit) if ref_root.is_dir() else None

    @refs.setter
    def refs(self, views) -> None:
        self._refs = views

    @property
    def model_path(self) -> Path | None:
        """The ground-truth mesh under ``model/`` (first .obj/.ply/.glb), or None."""
        folder = self.root / "model"
        if not folder.is_dir():
            return None
        for ext in (".obj", ".ply", ".glb", ".gltf"):
            found = sorted(folder.glob(f"*{ext}"))
            if found:
                return found[0]
        return None

    @property
    def meta(self) -> dict:
        return read_json(self.root / "meta.json")


def write_frame(root: str | Path, name: str, frame: Frame, pose_dir: str = "annotated_poses") -> None:
    """Write one frame's files into a sequence (or refs) folder, creating subfolders."""
    root = Path(root)
    for sub in ("rgb", "depth", "masks", pose_dir):
        (root / sub).mkdir(parents=True, exist_ok=True)
    write_rgb(root / "rgb" / f"{name}.png", frame.rgb)
    write_depth(root / "depth" / f"{name}.png", frame.depth)
    if frame.mask is not None:
        write_mask(root / "masks" / f"{name}.png", frame.mask)
    if frame.pose is not None:
        write_pose(root / pose_dir / f"{name}.txt", frame.pose)
