"""Choosing the K pool frames a rebuild trains on (paper section 3.4; SPEC section 4).

Uncertainty-aware sampling: all of P when |P| <= K; otherwise the first and the latest frame, then
greedily the frame that reveals the most still-unseen model surface, until K frames. "Reveals" is
measured on the current model: render it at each pooled frame's estimated pose, keep the faces
visible inside that frame's observed mask (an occluded part, e.g. behind a hand, reveals nothing),
and count the area of the faces that are unseen (u = 1) and not yet covered by a selected frame.
When no frame reveals anything new, the remaining picks go to the frame farthest in rotation from
the selection, so a rebuild still gets K diverse views.

Geodesic sampling (the BundleSDF-style ablation): the first and the latest frame, then greedily
the frame whose rotation is farthest (geodesic distance) from every selected one.
"""

from __future__ import annotations

import numpy as np

from ..camera import Window, check_intrinsics, crop_image, crop_intrinsics
from ..mesh import ObjectMesh
from ..se3 import geodesic_angle

UNSEEN_THRESHOLD = 0.5
"""A face is unseen when the mean uncertainty of its three vertices is >= this."""


def face_areas(mesh: ObjectMesh) -> np.ndarray:
    """(F,) triangle areas (m^2)."""
    tri = mesh.vertices.astype(np.float64)[mesh.faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def unseen_faces(mesh: ObjectMesh) -> np.ndarray:
    """(F,) bool faces whose vertices are, on average, unseen."""
    return mesh.uncertainty[mesh.faces].mean(axis=1) >= UNSEEN_THRESHOLD


def _mask_window(mask: np.ndarray, size: int, margin: float = 1.1) -> Window:
    """Square window (edge coordinates) around the mask's bounding box, resampled to ``size``."""
    v, u = np.nonzero(mask)
    x0, x1, y0, y1 = u.min(), u.max() + 1.0, v.min(), v.max() + 1.0
    side = max(x1 - x0, y1 - y0) * margin
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return Window(cx - side / 2, cy - side / 2, side, side, size, size)


def visible_faces(mesh: ObjectMesh, K: np.ndarray, poses: np.ndarray, masks: list[np.ndarray],
                  rasterizer=None, size: int = 128) -> list[np.ndarray]:
    """Faces of ``mesh`` visible inside each frame's observed mask.

    Args:
        mesh: the current model.
        K: (3, 3) or (N, 3, 3) intrinsics of the frames.
        poses: (N, 4, 4) estimated object-to-camera poses.
        masks: N (H, W) bool observed object masks.
        rasterizer: a ``core.raster`` backend (default ``get_rasterizer()``).
        size: side of the square crop around each mask that is rendered.

    Returns:
        N int arrays of unique face ids (empty for an empty mask).
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    n = len(poses)
    if len(masks) != n:
        raise ValueError(f"masks: expected {n} masks for {n} poses, got {len(masks)}")
    K = check_intrinsics(K)
    Ks = np.broadcast_to(K, (n, 3, 3)) if K.ndim == 2 else K
    out: list[np.ndarray] = [np.zeros(0, np.int64) for _ in range(n)]
    todo = [i for i in range(n) if np.asarray(masks[i]).any()]
    if not todo:
        return out
    if rasterizer is None:
        from ..raster import get_rasterizer

        rasterizer = get_rasterizer()
    windows = [_mask_window(np.asarray(masks[i], bool), size) for i in todo]
    Kc = np.stack([crop_intrinsics(Ks[i], w) for i, w in zip(todo, windows)])
    r = rasterizer.render(mesh, Kc, poses[todo], size, size, maps=())
    for j, (i, w) in enumerate(zip(todo, windows)):
        m = crop_image(np.asarray(masks[i], bool), Ks[i], w, interpolation="nearest")
        ids = r.face_ids[j][m & (r.face_ids[j] >= 0)]
        out[i] = np.unique(ids).astype(np.int64)
    return out


def _farthest_rotation(poses: np.ndarray, selected: list[int], candidates: list[int]) -> int:
    """The candidate whose smallest geodesic distance to the selected poses is largest (ties: earliest)."""
    R = poses[:, :3, :3]
    d = np.stack([geodesic_angle(R[candidates], R[s][None]) for s in selected]).min(axis=0)
    return candidates[int(np.argmax(d))]


def greedy_unseen_cover(visible: list[np.ndarray], unseen: np.ndarray, weights: np.ndarray, k: int,
                        poses: np.ndarray) -> list[int]:
    """Uncertainty-aware selection on precomputed visibility (the pure part of the sampler).

    Args:
        visible: per pooled frame (insertion order), the face ids it sees.
        unseen: (F,) bool faces unseen in the current model.
        weights: (F,) what a face is worth (its area).
        k: frames to select.
        poses: (|P|, 4, 4) poses, for the farthest-rotation fill when nothing new is revealed.

    Returns:
        Selected pool indices, sorted; all of them when |P| <= k.
    """
    n = len(visible)
    if n <= k:
        return list(range(n))
    unseen = np.asarray(unseen, bool)
    w = np.where(unseen, np.asarray(weights, np.float64), 0.0)
    selected = [0, n - 1]
    covered = np.zeros(len(unseen), bool)
    for i in selected:
        covered[visible[i]] = True
    while len(selected) < k:
        candidates = [i for i in range(n) if i not in selected]
        gains = np.array([w[visible[i]][~covered[visible[i]]].sum() for i in candidates])
        if gains.max() > 0:
            pick = candidates[int(np.argmax(gains))]
        else:
            pick = _farthest_rotation(np.asarray(poses), selected, candidates)
        selected.append(pick)
        covered[visible[pick]] = True
    return sorted(selected)


def uncertainty_aware_sample(mesh: ObjectMesh, entries: list, k: int, rasterizer=None, size: int = 128) -> list[int]:
    """Indices into ``entries`` (pool entries with ``.frame`` = Frame and ``.pose``) to rebuild from."""
    if len(entries) <= k:
        return list(range(len(entries)))
    poses = np.stack([e.pose for e in entries])
    K = np.stack([e.frame.K for e in entries])
    visible = visible_faces(mesh, K, poses, [e.frame.mask for e in entries], rasterizer, size)
    return greedy_unseen_cover(visible, unseen_faces(mesh), face_areas(mesh), k, poses)


def geodesic_sample(poses: np.ndarray, k: int) -> list[int]:
    """Rotation farthest-point selection: first, latest, then the farthest from the selection, until k."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    n = len(poses)
    if n <= k:
        return list(range(n))
    selected = [0, n - 1]
    while len(selected) < k:
        selected.append(_farthest_rotation(poses, selected, [i for i in range(n) if i not in selected]))
    return sorted(selected)
