"""Keypoint evidence from posed views: SIFT matches whose 3D object coordinates come from depth (``docs/pose.md``).

The render-and-compare refiner only looks a few pixels around its start: once a pose has walked off
(a can turned about its axis while only surface the model guessed is in view), nothing local brings
it back. A posed RGB-D view (a reference, or frame 0 of a first-frame start) carries, at every pixel,
a 3D point in the object frame (its depth through the inverse of its pose). SIFT matches between
such a view and a test frame therefore give 3D-3D correspondences (object point, camera point from
the frame's depth), and a RANSAC rigid fit over them is a pose hypothesis that does not depend on
the tracked pose at all. SIFT describes local gradient orientation, so it survives changes of light,
white balance and gain that break colour comparisons.

:class:`KeypointViews` holds the views' features; :meth:`KeypointViews.match` returns the
:class:`KeypointMatches` of a frame, which fit a pose (:meth:`KeypointMatches.fit`) and count how
many matches a given pose explains (:meth:`KeypointMatches.support`), the evidence the estimator
weighs against the tracked pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import transform_points
from .observation import _single_thread_cv2


@dataclass(frozen=True)
class KeypointFit:
    """A rigid pose fitted to keypoint matches."""

    pose: np.ndarray
    """(4, 4) object-to-camera."""
    n_inliers: int
    """Matches within the inlier distance under ``pose``."""
    n_matches: int
    """Matches that had depth on both sides."""


@dataclass(frozen=True)
class KeypointMatches:
    """3D-3D correspondences between posed views and one frame."""

    object_points: np.ndarray
    """(M, 3) object-frame points (from the views' depth and poses)."""
    camera_points: np.ndarray
    """(M, 3) camera-frame points of the frame (from its depth)."""
    inlier_dist: float
    """Distance (m) within which a pose explains a match."""
    previous: np.ndarray | None = None
    """(M,) bool: the match is to the previous frame (whose pose is the tracker's own), not to a posed view."""

    def __len__(self) -> int:
        return len(self.object_points)

    def _take(self, keep: np.ndarray) -> "KeypointMatches":
        prev = None if self.previous is None else self.previous[keep]
        return KeypointMatches(self.object_points[keep], self.camera_points[keep], self.inlier_dist, prev)

    def posed(self) -> "KeypointMatches":
        """The matches to the posed views only (not to the previous frame)."""
        if self.previous is None:
            return self
        return self._take(~self.previous)

    def _explained(self, poses: np.ndarray) -> np.ndarray:
        """(N, M) bool: match m lies within the inlier distance under pose n of (N, 4, 4) (or one (4, 4))."""
        P = np.asarray(poses, np.float64).reshape(-1, 4, 4)
        return np.linalg.norm(transform_points(P, self.object_points) - self.camera_points, axis=2) < self.inlier_dist

    def support(self, poses: np.ndarray) -> np.ndarray:
        """(N,) number of matches each pose of (N, 4, 4) (or one (4, 4)) explains."""
        return self._explained(poses).sum(1)

    def subset(self, pose: np.ndarray) -> "KeypointMatches":
        """The matches ``pose`` (4, 4) explains (a fit's inliers)."""
        return self._take(self._explained(pose)[0])

    def fit(self, iterations: int = 256, min_inliers: int = 8, seed: int = 0) -> KeypointFit | None:
        """RANSAC rigid fit (3-point samples, Kabsch), refitted on its inliers; None below ``min_inliers``."""
        n = len(self)
        if n < max(3, min_inliers):
            return None
        X, Y = self.object_points, self.camera_points
        idx = distinct_triples(n, iterations, np.random.default_rng(seed))
        R, t = _kabsch(X[idx], Y[idx])
        # Near-collinear samples fix no rotation about their line.
        tri = np.linalg.norm(np.cross(X[idx[:, 1]] - X[idx[:, 0]], X[idx[:, 2]] - X[idx[:, 0]]), axis=1)
        moved = X @ np.swapaxes(R, 1, 2) + t[:, None, :]  # (K, M, 3); a batched product, 16x einsum's speed
        inl = np.linalg.norm(moved - Y[None], axis=2) < self.inlier_dist
        counts = np.where(tri > (2 * self.inlier_dist) ** 2, inl.sum(1), 0)
        best = inl[int(np.argmax(counts))]
        if counts.max() < min_inliers:
            return None
        for _ in range(2):  # refit on the inliers, then take the inliers of the refit
            R1, t1 = _kabsch(X[best][None], Y[best][None])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R1[0], t1[0]
            best = self._explained(T)[0]
            if best.sum() < 3:
                return None
        if best.sum() < min_inliers:
            return None
        return KeypointFit(T, int(best.sum()), n)


def distinct_triples(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k, 3) int64 rows of three distinct indices in [0, n), each row uniform over the ordered triples.

    The second index is drawn from the n - 1 others and the third from the n - 2 left, each shifted past
    the ones taken: all k rows at once (``rng.choice(n, 3, replace=False)`` per row cost 27 us a row, 7 ms
    a RANSAC fit of 256 samples, every tracked frame; docs/speed.md).
    """
    if n < 3:
        raise ValueError(f"distinct_triples: need n >= 3, got {n}")
    a = rng.integers(0, n, k)
    b = rng.integers(0, n - 1, k)
    b += b >= a
    c = rng.integers(0, n - 2, k)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    c += c >= lo
    c += c >= hi
    return np.stack([a, b, c], axis=1)


def _kabsch(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (K, 3, 3) and translations (K, 3) minimising |R X + t - Y| per batch of (K, M, 3) pairs."""
    cx, cy = X.mean(1, keepdims=True), Y.mean(1, keepdims=True)
    H = np.swapaxes(X - cx, 1, 2) @ (Y - cy)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    D = np.tile(np.eye(3), (len(X), 1, 1))
    D[:, 2, 2] = d
    R = np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)
    t = cy[:, 0] - np.einsum("kij,kj->ki", R, cx[:, 0])
    return R, t


def _points_at(depth: np.ndarray, K: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera points (M, 3) at pixel positions ``uv`` (M, 2) and which of them had a depth reading (M,)."""
    h, w = depth.shape
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    z = depth[v, u].astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    z = np.where(ok, z, 0.0)
    pts = np.stack([(uv[:, 0] - K[0, 2]) * z / K[0, 0], (uv[:, 1] - K[1, 2]) * z / K[1, 1], z], axis=1)
    return pts, ok


def _bbox(mask: np.ndarray, pad: int) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    h, w = mask.shape
    return max(0, ys.min() - pad), min(h, ys.max() + pad + 1), max(0, xs.min() - pad), min(w, xs.max() + pad + 1)


@dataclass(frozen=True)
class _ViewFeatures:
    descriptors: np.ndarray
    """(F, 128) float32 SIFT descriptors."""
    object_points: np.ndarray
    """(F, 3) their object-frame points."""
    eye: np.ndarray
    """(3,) unit direction from the object's origin to the view's camera, in the object frame."""


def _eye(pose: np.ndarray) -> np.ndarray:
    """(3,) unit direction (object frame) from the object's origin towards the camera of a (4, 4) pose."""
    c = -pose[:3, :3].T @ pose[:3, 3]
    return c / max(np.linalg.norm(c), 1e-12)


class KeypointViews:
    """SIFT features of posed RGB-D views with their object-frame 3D points.

    The views are keyed: :meth:`update` adds views it has not seen and forgets those no longer
    given, so the online loop can hand over its memory pool after every change at the cost of the
    new frames only.

    Args:
        views: frames with ``rgb``, ``depth``, ``K``, ``mask`` and ``pose`` (object-to-camera).
        n_features: most SIFT features kept per view and per frame.
        ratio: Lowe's ratio test for a match.
        inlier_dist: distance (m) within which a pose explains a match.
        frame_pad: pixels around the frame's mask searched for features (a tracked mask can miss parts).
        min_side: a view's or frame's object box is enlarged to at least this side (pixels) for detection.
        max_side: ... and shrunk to at most this side (0 = never shrunk); SIFT's cost grows with the pixels.
        max_views: a frame is matched against at most this many views, those seen from nearest the
            frame's expected viewpoint (matching cost grows with the features searched).
    """

    def __init__(self, views=(), n_features: int = 500, ratio: float = 0.8, inlier_dist: float = 0.006,
                 frame_pad: int = 12, min_side: int = 160, max_side: int = 0, max_views: int = 6) -> None:
        import cv2

        self.min_side = int(min_side)
        self.max_side = int(max_side)
        self.ratio = float(ratio)
        self.inlier_dist = float(inlier_dist)
        self.frame_pad = int(frame_pad)
        self.max_views = int(max_views)
        self._sift = cv2.SIFT_create(nfeatures=int(n_features))
        self._matcher = cv2.BFMatcher(cv2.NORM_L2)
        self._views: dict = {}
        self._previous: _ViewFeatures | None = None
        self._last: tuple | None = None

        self.update(views)

    @staticmethod
    def _key(view) -> tuple:
        return (view.name, np.asarray(view.pose, np.float64).round(9).tobytes())

    def update(self, views) -> None:
        """Make ``views`` the set of views: features of new ones are computed, missing ones dropped."""
        import cv2

        keep: dict = {}
        for k, v in enumerate(views):
            if v.pose is None or v.mask is None:
                raise ValueError(f"views[{k}]: a keypoint view needs a pose and a mask")
            key = self._key(v)
            if key in self._views:
                keep[key] = self._views[key]
                continue
            # Off the silhouette: a feature on the outline may take its depth from the background.
            inner = cv2.erode(np.asarray(v.mask, np.uint8), np.ones((5, 5), np.uint8)) > 0
            T = np.asarray(v.pose, np.float64)
            d = None
            if inner.any():
                uv, d = self._detect(v.rgb, inner, 0)
            if d is None:
                feats = _ViewFeatures(np.zeros((0, 128), np.float32), np.zeros((0, 3)), _eye(T))
            else:
                cam, ok = _points_at(v.depth, v.K, uv)
                feats = _ViewFeatures(d[ok], transform_points(np.linalg.inv(T), cam[ok]), _eye(T))
            keep[key] = feats
        self._views = keep

    def __len__(self) -> int:
        """Features over all views."""
        return sum(len(f.descriptors) for f in self._views.values())

    def _nearest(self, pose: np.ndarray | None) -> list[_ViewFeatures]:
        views = [f for f in self._views.values() if len(f.descriptors)]
        if pose is None or len(views) <= self.max_views:
            return views
        eye = _eye(np.asarray(pose, np.float64))
        order = np.argsort([-float(f.eye @ eye) for f in views], kind="stable")
        return [views[k] for k in order[: self.max_views]]

    def _detect(self, rgb: np.ndarray, mask: np.ndarray, pad: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Pixel positions (M, 2) and descriptors (M, 128) of the features in ``mask``'s box (searching ``pad`` around).

        A small object is enlarged to ``min_side`` pixels first: SIFT finds few stable features on a
        can 40 pixels wide, and the views and frames then meet at comparable scales.
        """
        import cv2

        y0, y1, x0, x1 = _bbox(mask, pad)
        m = mask[y0:y1, x0:x1].astype(np.uint8)
        if pad:
            m = cv2.dilate(m, np.ones((2 * pad + 1, 2 * pad + 1), np.uint8))
        gray = cv2.cvtColor(np.ascontiguousarray(rgb[y0:y1, x0:x1]), cv2.COLOR_RGB2GRAY)
        scale = max(1.0, self.min_side / max(gray.shape))
        if self.max_side and max(gray.shape) * scale > self.max_side:
            scale = self.max_side / max(gray.shape)
        with _single_thread_cv2():
            if scale != 1.0:
                size = (round(gray.shape[1] * scale), round(gray.shape[0] * scale))
                gray = cv2.resize(gray, size, interpolation=cv2.INTER_LINEAR)
                m = cv2.resize(m, size, interpolation=cv2.INTER_NEAREST)
            kps, d = self._sift.detectAndCompute(gray, m)
        if d is None or not kps:
            return np.zeros((0, 2)), None
        # pixel centres: crop pixel c covers [c - 0.5, c + 0.5], so positions scale about -0.5
        uv = (np.array([k.pt for k in kps], np.float64) + 0.5) / scale - 0.5 + [x0, y0]
        return uv, d

    def match(self, frame, near: np.ndarray | None = None) -> KeypointMatches:
        """Matches between the views and ``frame`` (rgb, depth, K, mask) with depth on both sides.

        ``near``: a (4, 4) pose near the frame's (the tracked one); only the ``max_views`` views seen from
        nearest its viewpoint are searched. None searches all.
        """
        empty = KeypointMatches(np.zeros((0, 3)), np.zeros((0, 3)), self.inlier_dist)
        self._last = None
        views = self._nearest(near)
        n_posed = sum(len(f.descriptors) for f in views)
        if self._previous is not None:
            views = views + [self._previous]
        if frame.mask is None or not np.any(frame.mask):
            return empty
        uv, d = self._detect(frame.rgb, np.asarray(frame.mask, bool), self.frame_pad)
        if d is None or len(d) < 2:
            return empty
        cam_all, ok_all = _points_at(np.asarray(frame.depth), np.asarray(frame.K, np.float64), uv)
        self._last = (frame.mask, uv, d, cam_all, ok_all)  # for remember(); nothing computed unless it is called
        if sum(len(f.descriptors) for f in views) < 2:
            return empty
        descriptors = np.concatenate([f.descriptors for f in views])
        points = np.concatenate([f.object_points for f in views])
        with _single_thread_cv2():
            pairs = self._matcher.knnMatch(d, descriptors, k=2)
        q, t = [], []
        for p in pairs:
            if len(p) == 2 and p[0].distance < self.ratio * p[1].distance:
                q.append(p[0].queryIdx)
                t.append(p[0].trainIdx)
        if not q:
            return empty
        q, t = np.asarray(q), np.asarray(t)
        ok = ok_all[q]
        return KeypointMatches(points[t][ok], cam_all[q][ok], self.inlier_dist, (t >= n_posed)[ok])

    def remember(self, pose: np.ndarray) -> None:
        """Make the frame of the last :meth:`match` the *previous frame* view, at ``pose`` (4, 4).

        The previous frame is matched beside the posed views: its real texture covers surface the
        model never saw (where the model's colours are a guess and the refiner has nothing to hold
        on to), so a turn there is still followed, frame to frame.
        """
        import cv2

        if self._last is None:
            return
        mask, uv, d, cam, ok = self._last
        # Features on the object only (inside the mask, off its outline): background features follow the camera,
        # not the object, and pulled towards "no motion".
        inner = cv2.erode(np.asarray(mask, np.uint8), np.ones((5, 5), np.uint8)) > 0
        h, w = inner.shape
        keep = ok & inner[np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1), np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)]
        T = np.asarray(pose, np.float64)
        self._previous = _ViewFeatures(d[keep], transform_points(np.linalg.inv(T), cam[keep]), _eye(T))

    def forget_previous(self) -> None:
        """Drop the previous-frame view (the track was lost or restarted)."""
        self._previous = None
