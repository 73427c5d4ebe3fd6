"""Telling a pose from its 180-degree flips by appearance that survives real light (``docs/pose.md``).

Many objects (boxes, cans, bottles) fit the depth almost as well upside down or turned round: the
shape cannot decide, the texture must. On real frames a whole-object colour score barely moves
between a pose and its flip: the two renders agree on most pixels (the bottle is yellow either
way), and shading, specular highlights and white balance add noise to every pixel. So the test here
is *differential*:

1. render the pose A and its flip B into the same crop;
2. give each render the camera's white balance (per-channel gains fitted on its depth inliers);
3. compare colours in CIELAB's a*b* plane (chroma only: shading and exposure change L*, little
   else) after a small blur (sensor noise, demosaicing, sub-pixel misalignment);
4. look only at the pixels where A and B *disagree* (seen surface, depth inliers of both, a*b*
   apart by more than ``flip_disagree``): there the frame votes for one of them, with the mean
   (truncated) a*b* distance to the observed colour.

B replaces A when its geometry fits about as well and its error on the disagreement pixels is
lower by a margin. When the geometry fits both and the disagreement pixels are too few or the
errors too close, the pose is *ambiguous* (the frame cannot tell; ``PoseResult.ambiguous``).

The flips are rotations by 180 degrees about the model's three principal axes through its centre.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from ..mesh import ObjectMesh
from ..se3 import so3_exp
from ..camera import crop_intrinsics_batch
from .model_arrays import ModelCache
from .observation import _single_thread_cv2

AB_CAP = 60.0
"""a*b* distances are truncated here (a wrong colour counts as wrong, however wrong)."""


AFFINE_DISAGREE = 20.0
"""RGB distance (0-255) above which two colour-mapped renders disagree at a pixel."""
AFFINE_CAP = 80.0


def affine_colour(render: np.ndarray, frame: np.ndarray, inliers: np.ndarray,
                  at: np.ndarray | None = None) -> np.ndarray:
    """``render`` (H, W, 3) through the affine colour map (3x3 + offset) that best maps it to ``frame``
    (H, W, 3) on the ``inliers`` (H, W) pixels, by least squares: (H, W, 3), or (M, 3) at the flat pixel
    indices ``at`` (M,) only."""
    return _apply_affine(render, _fit_affine(render, frame, inliers), at)


def _fit_affine(render: np.ndarray, frame: np.ndarray, inliers: np.ndarray) -> np.ndarray:
    """(4, 3) float64 least-squares affine colour map from ``render`` to ``frame`` on ``inliers`` (rows: 3x3, offset)."""
    X = np.concatenate([render[inliers], np.ones((int(inliers.sum()), 1), np.float32)], axis=1)
    W, *_ = np.linalg.lstsq(X.astype(np.float64), frame[inliers].astype(np.float64), rcond=None)
    return W


def _apply_affine(render: np.ndarray, W: np.ndarray, at: np.ndarray | None = None) -> np.ndarray:
    """``render`` (H, W, 3) through the (4, 3) map ``W``: (H, W, 3) float32, or (M, 3) at flat pixel indices ``at``."""
    if at is not None:
        return (render.reshape(-1, 3)[at] @ W[:3] + W[3]).astype(np.float32)
    return (render.reshape(-1, 3) @ W[:3] + W[3]).reshape(render.shape).astype(np.float32)


def principal_flips(mesh: ObjectMesh) -> np.ndarray:
    """(3, 4, 4) object-frame rotations by 180 degrees about the principal axes through the centre.

    ``pose @ flips[k]`` is pose ``pose`` turned about the object's own axis k (largest extent first).
    """
    v = mesh.vertices.astype(np.float64)
    c = mesh.center
    _, _, axes = np.linalg.svd(v - v.mean(0), full_matrices=False)
    out = np.tile(np.eye(4), (3, 1, 1))
    for k, axis in enumerate(axes):
        R = so3_exp(np.pi * axis / np.linalg.norm(axis))
        out[k, :3, :3] = R
        out[k, :3, 3] = c - R @ c
    return out


_lab_tables: threading.Thread | None = None
_lab_tables_lock = threading.Lock()


def warm_lab_tables() -> None:
    """Start building OpenCV's CIELAB tables in a background thread, once per process.

    A process's first RGB -> Lab conversion builds them (about 90 ms here), and without this it
    lands on registration's first flip check. ``cvtColor`` releases the GIL, so the thread builds
    them on the other core meanwhile. The tables are the same either way, and :func:`_lab_ab`
    waits for the thread, so they are never built by two threads at once.
    """
    global _lab_tables
    with _lab_tables_lock:
        if _lab_tables is None:
            import cv2

            def build() -> None:
                cv2.cvtColor(np.zeros((1, 1, 3), np.uint8), cv2.COLOR_RGB2Lab)

            _lab_tables = threading.Thread(target=build, name="uapose-lab-tables", daemon=True)
            _lab_tables.start()


def _lab_ab(rgb: np.ndarray, blur: float) -> np.ndarray:
    """(..., H, W, 2) CIELAB a*b* of float RGB in [0, 255] (blurred by ``blur`` pixels first)."""
    import cv2

    if _lab_tables is not None:
        _lab_tables.join()  # returns at once after the first time
    x = np.clip(rgb.astype(np.float32) / 255.0, 0.0, 1.0)
    if blur > 0:
        x = cv2.GaussianBlur(x, (0, 0), blur)
    return cv2.cvtColor(x, cv2.COLOR_RGB2Lab)[..., 1:]


@dataclass
class FlipVerdict:
    """The outcome of comparing a pose with one flip of it: two votes, chroma and fitted colour."""

    n_disagree: int
    """Pixels where the two renders' chroma differs (seen surface, depth inliers of both)."""
    err_a: float
    """Mean truncated a*b* distance of pose A's white-balanced render to the frame on those pixels."""
    err_b: float
    """The same for the flip B."""
    n_affine: int = 0
    """Pixels where the two renders differ after each one's fitted colour transform."""
    aff_a: float = float("nan")
    """Mean truncated RGB distance of A's render, through its fitted affine colour map, on those pixels."""
    aff_b: float = float("nan")
    """The same for B."""

    def _chroma(self, min_pixels: int, margin: float) -> int:
        if self.n_disagree < min_pixels:
            return 0
        return 1 if self.err_a < self.err_b - margin else -1 if self.err_b < self.err_a - margin else 0

    def _affine(self, min_pixels: int, margin: float) -> int:
        if self.n_affine < min_pixels:
            return 0
        return 1 if self.aff_a < self.aff_b - margin else -1 if self.aff_b < self.aff_a - margin else 0

    def votes(self, min_pixels: int, margin: float) -> tuple[int, int]:
        """(chroma, fitted colour) votes: +1 for A, -1 for B, 0 undecided (too few pixels or within ``margin``)."""
        return self._chroma(min_pixels, margin), self._affine(min_pixels, margin)

    def prefers_b(self, min_pixels: int, margin: float) -> bool:
        """One vote for B and none for A."""
        votes = self.votes(min_pixels, margin)
        return -1 in votes and 1 not in votes

    def prefers_a(self, min_pixels: int, margin: float) -> bool:
        """At least one vote for A (a split vote keeps the pose: a flip must win outright)."""
        return 1 in self.votes(min_pixels, margin)


class _CropRenders:
    """N poses rendered into one crop beside the frame (what every comparison starts from).

    The geometry of every pose is made at once; the colour data of a pose (white balance, blur, a*b*) and of
    the frame only when a comparison first asks for them: a flip check measures the geometry of a pose and
    its 3 flips but compares colours only for the flips that fit as well (usually one).
    """

    def __init__(self, r, rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, blur: float,
                 depth_tol: float) -> None:
        self._r, self._rgb, self._blur = r, rgb, blur
        n = len(r.mask)
        self.fits = [r.mask[k] & mask & (depth > 0) & (np.abs(r.depth[k] - depth) < depth_tol) for k in range(n)]
        # Geometry alone, seen or not: depth-agreeing pixels over the union of both masks.
        self.geometry = np.array([self.fits[k].sum() / max(1, (r.mask[k] | mask).sum()) for k in range(n)], float)
        self._frame: tuple[np.ndarray, np.ndarray] | None = None
        self._poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._blurred: dict[int, np.ndarray] = {}

    def _smooth(self, x: np.ndarray) -> np.ndarray:
        import cv2

        return cv2.GaussianBlur(x, (0, 0), self._blur) if self._blur > 0 else x

    def frame(self) -> tuple[np.ndarray, np.ndarray]:
        """((H, W, 2) a*b* of the blurred frame crop, (H, W, 3) float32 blurred frame crop)."""
        if self._frame is None:
            with _single_thread_cv2():
                self._frame = (_lab_ab(self._rgb, self._blur), self._smooth(self._rgb.astype(np.float32)))
        return self._frame

    def pose(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Render row ``k``'s ((H, W) bool inliers: seen rendered pixels that agree with the frame's depth, away
        from the silhouette; (H, W, 2) a*b* of the white-balanced, blurred render)."""
        if k not in self._poses:
            import cv2

            r, rgb = self._r, self._rgb
            with _single_thread_cv2():
                inl = self.fits[k] & ~r.uncertainty[k]
                # Blur mixes the black background into silhouette pixels: compare away from the edge.
                inl &= cv2.erode(r.mask[k].astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2) > 0
                rend = r.rgb[k].astype(np.float32)
                if inl.sum() >= 10:
                    gain = (np.median(rgb[inl].astype(np.float32), 0) + 1.0) / (np.median(rend[inl], 0) + 1.0)
                    rend = rend * np.clip(gain, 0.25, 4.0)
                self._poses[k] = (inl, _lab_ab(rend, self._blur))
        return self._poses[k]

    def blurred(self, k: int) -> np.ndarray:
        """(H, W, 3) float32 render of row ``k``, blurred, without white balance (the fitted colour map's input;
        only :meth:`FlipTest.compare` asks for it)."""
        if k not in self._blurred:
            with _single_thread_cv2():
                self._blurred[k] = self._smooth(self._r.rgb[k].astype(np.float32))
        return self._blurred[k]


@dataclass
class _Crop:
    """Some rows of a :class:`_CropRenders`: the poses one comparison asked for, in its order."""

    renders: _CropRenders
    rows: list
    """Render row of each pose (the first is the pose the crop is centred on)."""

    @property
    def geometry(self) -> np.ndarray:
        """(N,) depth-agreeing pixels over the union of render and frame mask, seen and unseen alike."""
        return self.renders.geometry[self.rows]

    def pose(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(inliers, a*b*) of pose ``k`` (see :meth:`_CropRenders.pose`)."""
        return self.renders.pose(self.rows[k])

    def blurred(self, k: int) -> np.ndarray:
        """The blurred render of pose ``k`` (see :meth:`_CropRenders.blurred`)."""
        return self.renders.blurred(self.rows[k])

    def take(self, rows: list[int]) -> "_Crop":
        """The crop of the poses ``rows`` (the first must be the pose the crop is centred on)."""
        return _Crop(self.renders, [self.rows[k] for k in rows])


def _rows_of(P: np.ndarray, Q: np.ndarray) -> list[int] | None:
    """Row of ``Q`` equal to each pose of ``P``, with ``P[0]`` as ``Q[0]`` (the crop's centre); None if any is missing."""
    if not np.array_equal(P[0], Q[0]):
        return None
    rows = []
    for pose in P:
        hit = np.flatnonzero(np.all(Q == pose, axis=(1, 2)))
        if hit.size == 0:
            return None
        rows.append(int(hit[0]))
    return rows


class FlipTest:
    """Pairwise appearance comparison of poses in one common crop (see the module docstring).

    Args:
        rasterizer: a ``core.raster`` backend.
        size: crop side in pixels.
        margin: crop side = projected bounding-sphere diameter x this.
        depth_tol: depth inlier tolerance (m).
        blur: Gaussian sigma (crop pixels) before the colour comparison.
        disagree: a*b* distance above which the two renders disagree at a pixel.
    """

    def __init__(self, rasterizer, size: int = 128, margin: float = 1.2, depth_tol: float = 0.01,
                 blur: float = 1.5, disagree: float = 15.0, cap: float = AB_CAP) -> None:
        self.rasterizer = rasterizer
        self.size = int(size)
        self.margin = float(margin)
        self.depth_tol = float(depth_tol)
        self.blur = float(blur)
        self.disagree = float(disagree)
        self.cap = float(cap)
        self._models = ModelCache()
        self._last: tuple | None = None

    def _prepare(self, model: ObjectMesh, obs, P: np.ndarray) -> "_Crop":
        """Renders of poses P (N, 4, 4) and the frame in one crop around P[0].

        The last call's crop is kept: a flip check asks for the geometry of a pose and its flips, then compares
        some of them and explains the pose, all on one frame and model. Every pose's part of a crop depends only on
        that pose and the crop's centre, so a subset is the same as a new crop of it (and the renders are not
        made three times).
        """
        last = self._last
        if last is not None and last[0] is obs and last[1] is model and last[2] == model.version:
            rows = _rows_of(P, last[3])
            if rows is not None:
                return last[4].take(rows)
        with _single_thread_cv2():  # same pixels; OpenCV's thread pool costs more than it saves on 128 px crops
            crop = self._render(model, obs, P)
        self._last = (obs, model, model.version, P.copy(), crop)
        return crop

    def _render(self, model: ObjectMesh, obs, P: np.ndarray) -> "_Crop":
        import cv2

        m = self._models.get(model)
        Kc = crop_intrinsics_batch(obs.K, P[:1], m.center, m.radius, self.size, self.margin)[0]
        n, s = len(P), self.size
        r = self.rasterizer.render(model, np.repeat(Kc[None], n, 0), P, s, s, maps=("rgb", "uncertainty"))
        # The frame, warped into the crop (Kc = A K, A the frame-to-crop affine).
        A = (Kc @ np.linalg.inv(obs.K))[:2]
        rgb = cv2.warpAffine(obs.rgb, A, (s, s), flags=cv2.INTER_LINEAR)
        # Nearest-neighbour warps copy values, so cleaning the crop equals cleaning the frame first (which
        # cost 3 ms a check on a 640 x 480 frame).
        depth = np.nan_to_num(cv2.warpAffine(np.asarray(obs.depth, np.float32), A, (s, s), flags=cv2.INTER_NEAREST))
        mask = cv2.warpAffine(np.ascontiguousarray(obs.mask, dtype=bool).view(np.uint8), A, (s, s),
                              flags=cv2.INTER_NEAREST) > 0
        return _Crop(_CropRenders(r, rgb, depth, mask, self.blur, self.depth_tol), list(range(n)))

    def geometry(self, model: ObjectMesh, obs, poses: np.ndarray) -> np.ndarray:
        """(N,) depth-agreeing pixels over the union of render and frame mask, seen and unseen surface alike."""
        return self._prepare(model, obs, np.asarray(poses, np.float64).reshape(-1, 4, 4)).geometry

    def explained(self, model: ObjectMesh, obs, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """How well each pose's seen texture explains the frame's colours, against one flat colour.

        Per pose, on its seen depth inliers: the truncated a*b* error of the render (err_texture) and of
        one flat colour, the render's mean there (err_flat). Returns ((N,) ratio 1 - err_texture /
        err_flat, (N,) t statistic of err_flat - err_texture over 16 x 16 pixel blocks of the crop).
        Neighbouring pixels are not independent (blur, texture), blocks nearly are, so t > 2 says the
        texture explains the colours, t < -2 that it contradicts them (the wrong side). NaN without
        enough inliers.
        """
        P = np.asarray(poses, np.float64).reshape(-1, 4, 4)
        c = self._prepare(model, obs, P)
        ratio, tstat = np.full(len(P), np.nan), np.full(len(P), np.nan)
        block = np.arange(self.size) // 16
        cell = block[:, None] * (block[-1] + 1) + block[None, :]
        ab_obs = c.renders.frame()[0]
        for k in range(len(P)):
            m, a = c.pose(k)
            if m.sum() < 10:
                continue
            tex = np.minimum(np.linalg.norm(ab_obs[m] - a[m], axis=1), self.cap)
            flat = np.minimum(np.linalg.norm(ab_obs[m] - a[m].mean(0), axis=1), self.cap)
            ratio[k] = 1.0 - tex.mean() / max(flat.mean(), 1e-6)
            ids = cell[m]
            counts = np.bincount(ids)
            keep = counts >= 10
            gain = np.bincount(ids, flat - tex)[keep] / counts[keep]
            if len(gain) >= 3:
                tstat[k] = gain.mean() / max(gain.std(ddof=1) / np.sqrt(len(gain)), 1e-6)
        return ratio, tstat

    def compare(self, model: ObjectMesh, obs, pose_a: np.ndarray, poses_b: np.ndarray) -> list[FlipVerdict]:
        """Compare ``pose_a`` (4, 4) with each of ``poses_b`` (M, 4, 4) on frame ``obs`` (Frame/Observation)."""
        P = np.concatenate([pose_a[None], np.asarray(poses_b, np.float64).reshape(-1, 4, 4)])
        c = self._prepare(model, obs, P)
        ab_obs, obs_rgb = c.renders.frame()
        inl_a, ab_a = c.pose(0)
        flat_ab_obs, flat_obs_rgb, flat_ab_a = ab_obs.reshape(-1, 2), obs_rgb.reshape(-1, 3), ab_a.reshape(-1, 2)
        map_a = None  # pose a's colour map: fitted on its own inliers, the same for every rival
        out = []
        for k in range(1, len(P)):
            inl_b, ab_b = c.pose(k)
            # Only the pixels both renders explain can vote: work on those alone (flat indices, row-major,
            # so every mean below runs over the same values in the same order as on the whole crop).
            both = np.flatnonzero(inl_a & inl_b)
            oab, aab, bab = flat_ab_obs[both], flat_ab_a[both], ab_b.reshape(-1, 2)[both]
            dis = np.linalg.norm(aab - bab, axis=1) > self.disagree
            nd = int(dis.sum())
            ea = eb = float("nan")
            if nd:
                ea = float(np.minimum(np.linalg.norm(oab[dis] - aab[dis], axis=1), self.cap).mean())
                eb = float(np.minimum(np.linalg.norm(oab[dis] - bab[dis], axis=1), self.cap).mean())
            # Second vote: each render through its own least-squares affine colour map (mixed light
            # colours, desaturation, exposure), compared in RGB where the two mapped renders differ.
            na, fa, fb = 0, float("nan"), float("nan")
            if both.size >= 30:
                if map_a is None:
                    map_a = _fit_affine(c.blurred(0), obs_rgb, inl_a)
                ma = _apply_affine(c.blurred(0), map_a, both)
                mb = affine_colour(c.blurred(k), obs_rgb, inl_b, both)
                dis2 = np.linalg.norm(ma - mb, axis=1) > AFFINE_DISAGREE
                na = int(dis2.sum())
                if na:
                    orgb = flat_obs_rgb[both][dis2]
                    fa = float(np.minimum(np.linalg.norm(orgb - ma[dis2], axis=1), AFFINE_CAP).mean())
                    fb = float(np.minimum(np.linalg.norm(orgb - mb[dis2], axis=1), AFFINE_CAP).mean())
            out.append(FlipVerdict(nd, ea, eb, na, fa, fb))
        return out
