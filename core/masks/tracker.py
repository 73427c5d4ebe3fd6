"""``ImageMaskTracker``: a weight-free object mask tracker from colour and depth evidence.

Per frame, on a crop around the previous mask and the prior (the predicted pose's projection):

1. **colour**: log-likelihood ratio of two colour histograms (object vs. its surroundings), learned from
   frame 0's mask and blended with each accepted mask (lighting and white balance drift over a video).
   The surroundings' histogram is learned in a band just outside the mask, which is where a hand or a
   gripper holding the object appears, so their colours count against the object.
2. **depth**: pixels with a reading outside the object's depth band (the previous mask's robust depth
   range, joined with the prior's rendered depth range when given, widened by a margin for motion) are background whatever their colour; this cuts the table,
   the wall and clutter of similar colour.
3. **shape prior**: a clipped signed distance to the prior's boundary (and, more weakly, to the previous
   mask's), so the prior pulls where colour is ambiguous but does not override clear colour evidence:
   an occluding hand inside the projection is removed by its colour.
4. **occluders in front** (when the loop also passes the prior's rendered depth): pixels whose reading lies
   more than ``occluder_margin`` in front of the rendered object surface are something between camera and
   object (a hand, a gripper finger) and are background whatever their colour; they also teach the
   background colours. "In front" of the nearest rendered depth within ``occluder_slack_px``: a prior a
   few pixels off renders the object's receding side over its real near side. A reading far in front
   (``occluder_grow_seed``) also takes the rest of its depth-continuous surface down to ``occluder_grow_margin``
   in front: an arm resting on the object descends to it without a depth step. Not so in front of the
   model's *unseen* surface (``prior_unseen``), which is a
   guess: there a reading on one depth-continuous surface with the seen, agreeing part is the object.
5. the summed log-odds are thresholded, optionally refined by ``cv2.grabCut`` (its GMMs see colour
   detail the histograms blur), cleaned morphologically, and only components touching the prior or the
   previous mask are kept.

Collapse: when the estimate's area changes more than ``collapse_ratio`` times from the previous accepted
mask in one frame, the estimate is rejected, ``MaskInfo.collapsed`` is set and the prior (depth-checked)
or, without a prior, the previous mask is returned; the colour models are not updated from it.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from ..sequence import Frame
from .base import MaskInfo, check_first_mask
from .settings import MaskTrackerSettings


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1) half-open box of the True pixels of an (H, W) bool mask, None when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _signed_distance(mask: np.ndarray) -> np.ndarray:
    """(h, w) float32 distance in pixels to the boundary of an (h, w) bool mask: > 0 inside, < 0 outside."""
    m = mask.astype(np.uint8)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, 3)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 3)
    return inside - outside


def _depth_edges(depth: np.ndarray, step: float) -> np.ndarray:
    """(h, w) bool pixels next to a depth step larger than ``step`` (m) to a 4-neighbour of an (h, w) depth map."""
    edge = np.zeros(depth.shape, bool)
    jump = np.abs(np.diff(depth, axis=1)) > step
    edge[:, 1:] |= jump
    edge[:, :-1] |= jump
    jump = np.abs(np.diff(depth, axis=0)) > step
    edge[1:] |= jump
    edge[:-1] |= jump
    return edge


def _nearest_depth(depth: np.ndarray, radius: int) -> np.ndarray:
    """(h, w) float32: the smallest positive value of an (h, w) depth map over the disk of ``radius`` pixels
    around each pixel (:func:`_disk`, OpenCV's ellipse); 0 where no pixel of the disk has a value."""
    if radius <= 0:
        return depth
    far = np.float32(1e6)
    d = np.where(depth > 0, depth, far).astype(np.float32)
    d = cv2.erode(d, _disk(radius), borderType=cv2.BORDER_CONSTANT, borderValue=float(far))
    return np.where(d < far, d, 0.0).astype(np.float32)


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


class ImageMaskTracker:
    """Weight-free :class:`~.base.MaskSource`: colour histograms + depth band + shape prior (module docstring)."""

    name = "tracker"

    def __init__(self, settings: MaskTrackerSettings | None = None) -> None:
        self.settings = settings or MaskTrackerSettings()
        s = self.settings  # checked by MaskTrackerSettings itself
        self._shift_y = int(np.log2(256 // s.luma_bins))
        self._shift_c = int(np.log2(256 // s.chroma_bins))
        self._n_bins = s.luma_bins * s.chroma_bins ** 2
        self._prev: np.ndarray | None = None
        self._obj_hist: np.ndarray | None = None
        self._bg_hist: np.ndarray | None = None
        self._obj_hist0: np.ndarray | None = None
        self._colour: np.ndarray | None = None  # (H, W) float32 colour log-odds of the last estimate
        self._z: tuple[float, float] = (0.0, np.inf)  # the last accepted mask's depth range (m)
        self._z_now = self._z  # this frame's band: with the prior's depth, the union with its range
        self._before: tuple | None = None  # the models before the last mask() learnt from it (revise)

    # ------------------------------------------------------------------ models

    def _colour_index(self, rgb: np.ndarray) -> np.ndarray:
        """(h, w) int32 histogram bin of each pixel of an (h, w, 3) uint8 RGB image (YCrCb bins)."""
        ycc = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2YCrCb)
        b = self.settings.chroma_bins
        y = (ycc[..., 0] >> self._shift_y).astype(np.int32)
        return (y * b + (ycc[..., 1] >> self._shift_c)) * b + (ycc[..., 2] >> self._shift_c)

    def _histograms(self, idx: np.ndarray, obj: np.ndarray, bg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised (bins^3,) histograms of the object and background pixels of one frame."""
        n = self._n_bins
        ho = np.bincount(idx[obj], minlength=n).astype(np.float64)
        hb = np.bincount(idx[bg], minlength=n).astype(np.float64)
        return ho / max(ho.sum(), 1.0), hb / max(hb.sum(), 1.0)

    def _learn(self, frame: Frame, mask: np.ndarray, rate: float, prior: np.ndarray | None = None,
               occluder: np.ndarray | None = None) -> None:
        """Blend the colour histograms and reset the depth band from an accepted (H, W) bool mask.

        The background band leaves out the (H, W) bool ``prior``'s pixels: object parts the mask missed
        lie there, and learning them as background would make the miss grow frame by frame.
        """
        s = self.settings
        box = _bbox(mask)
        assert box is not None
        h, w = mask.shape
        y0, y1, x0, x1 = box
        m = s.band_px + 2
        y0, y1, x0, x1 = max(y0 - m, 0), min(y1 + m, h), max(x0 - m, 0), min(x1 + m, w)
        crop = mask[y0:y1, x0:x1].astype(np.uint8)
        # Object colours from slightly inside the mask (its edge pixels mix with the background),
        # background colours from a band outside it (a holding hand or gripper is there).
        inner = cv2.erode(crop, _disk(1)) > 0
        if inner.sum() < 0.3 * crop.sum():
            inner = crop > 0
        outside = cv2.distanceTransform(1 - crop, cv2.DIST_L2, 3)
        band = (outside > 2.5) & (outside <= s.band_px)
        if prior is not None:
            pr = prior[y0:y1, x0:x1]
            band &= ~pr
            if s.learn_rejected > 0 and self._colour is not None:
                # what the colours clearly rejected inside the projection is most likely an occluder
                band |= pr & (outside > 2.5) & (self._colour[y0:y1, x0:x1] < -s.learn_rejected)
        if occluder is not None:
            band |= occluder[y0:y1, x0:x1] & (outside > 1.5)
        idx = self._colour_index(frame.rgb[y0:y1, x0:x1])
        ho, hb = self._histograms(idx, inner, band)
        if self._obj_hist is None or rate >= 1.0:
            self._obj_hist, self._bg_hist = ho, hb
            self._obj_hist0 = ho
        else:
            self._obj_hist = (1 - rate) * self._obj_hist + rate * ho
            self._bg_hist = (1 - rate) * self._bg_hist + rate * hb
        z = frame.depth[mask]
        z = z[z > 0]
        if z.size >= 20:
            lo, hi = np.percentile(z, [2.0, 98.0])
            self._z = (float(lo), float(hi))

    # ------------------------------------------------------------------ the interface

    def start(self, frame0: Frame, mask0: np.ndarray) -> None:
        m = check_first_mask(frame0, mask0, self.settings.max_first_fraction)
        self._obj_hist = self._bg_hist = None
        self._learn(frame0, m, 1.0)
        self._prev = m

    def mask(self, frame: Frame, prior: np.ndarray | None = None, prior_depth: np.ndarray | None = None,
             prior_unseen: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
        t0 = time.perf_counter()
        if self._prev is None:
            raise RuntimeError("ImageMaskTracker.mask: call start(frame0, mask0) first")
        # Every update below replaces these arrays (none is changed in place), so keeping them is a snapshot.
        self._before = (self._prev, self._obj_hist, self._bg_hist, self._colour, self._z)
        s = self.settings
        h, w = frame.depth.shape
        if prior is not None:
            prior = np.asarray(prior, bool)
            if prior.shape != (h, w):
                raise ValueError(f"prior: shape {prior.shape} does not match the frame {(h, w)}")
            if not prior.any():
                prior = None  # the pose left the image: nothing to pull towards
        occluder = None
        self._z_now = self._z
        if prior_depth is not None and prior is not None:
            prior_depth = np.asarray(prior_depth, np.float32)
            if prior_depth.shape != (h, w):
                raise ValueError(f"prior_depth: shape {prior_depth.shape} does not match the frame {(h, w)}")
            occluder = np.zeros((h, w), bool)
            box = _bbox(prior)  # only where the prior is: the full-frame comparison cost ~2 ms
            assert box is not None
            y0, y1, x0, x1 = box
            d, pd = frame.depth[y0:y1, x0:x1], prior_depth[y0:y1, x0:x1]
            pr = prior[y0:y1, x0:x1]
            near = _nearest_depth(pd, s.occluder_slack_px)
            both = pr & (d > 0) & (pd > 0)  # a reading and a rendered surface to compare it with
            front = both & (d < near - s.occluder_margin)
            if s.occluder_grow_margin > 0:
                # Seeded only where a reading is far in front: a prior a few mm off can put the object's own
                # near side 2 cm in front of it, and growing from there would eat the object.
                seeds = front & (d < near - s.occluder_grow_seed)
                if seeds.any():
                    front |= self._grow_occluder(seeds, d, both & (d < near - s.occluder_grow_margin))
            if prior_unseen is not None:
                if np.shape(prior_unseen) != (h, w):
                    raise ValueError(f"prior_unseen: shape {np.shape(prior_unseen)} does not match the frame {(h, w)}")
                front &= ~self._object_surface(d, pd, pr, np.asarray(prior_unseen, bool)[y0:y1, x0:x1])
            occluder[y0:y1, x0:x1] = front
            # The predicted pose says where the whole object is, the previous mask only where its visible
            # part was: an object coming out from behind a hand at another depth needs the union.
            z = pd[prior[y0:y1, x0:x1] & (pd > 0)]
            if z.size:
                self._z_now = (min(self._z[0], float(z.min())), max(self._z[1], float(z.max())))
        est = self._estimate(frame, prior, occluder)
        prev_area = int(self._prev.sum())
        area = int(est.sum())
        ratio = area / max(prev_area, 1)
        collapsed = area == 0 or ratio > s.collapse_ratio or ratio < 1.0 / s.collapse_ratio
        fallback = None
        if collapsed:
            if prior is not None:
                out, fallback = prior & self._depth_ok(frame.depth), "prior"
                if occluder is not None:
                    out &= ~occluder
                if not out.any():
                    out = prior
            else:
                out, fallback = self._prev.copy(), "previous"
        else:
            out = est
            self._learn(frame, out, s.learn_rate, prior, occluder)
        if out.any():
            self._prev = out
        info = MaskInfo(source=self.name, area=int(out.sum()), area_ratio=float(ratio), collapsed=collapsed,
                        fallback=fallback, ms=(time.perf_counter() - t0) * 1000.0)
        return out, info

    def revise(self, frame: Frame, prior: np.ndarray | None = None, prior_depth: np.ndarray | None = None,
               prior_unseen: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
        """The last frame's mask made again with another prior (the loop's second look: at the pose refined
        on the first mask); the models first return to where they were before that frame, so only the
        revised mask is learnt from."""
        if self._before is None:
            raise RuntimeError("ImageMaskTracker.revise: no frame to revise (call mask first)")
        self._prev, self._obj_hist, self._bg_hist, self._colour, self._z = self._before
        return self.mask(frame, prior, prior_depth, prior_unseen)

    # ------------------------------------------------------------------ one estimate

    def _depth_ok(self, depth: np.ndarray) -> np.ndarray:
        """(same shape) bool: no reading, or a reading inside the object's widened depth band."""
        lo, hi = self._z_now
        m = self.settings.depth_margin
        return (depth <= 0) | ((depth > lo - m) & (depth < hi + m))

    def _estimate(self, frame: Frame, prior: np.ndarray | None, occluder: np.ndarray | None = None) -> np.ndarray:
        """(H, W) bool estimate from colour, depth and the shape priors (before the collapse check)."""
        s = self.settings
        h, w = frame.depth.shape
        prev = self._prev
        assert prev is not None and self._obj_hist is not None and self._bg_hist is not None
        support = prev if prior is None else prev | prior
        box = _bbox(support)
        assert box is not None
        y0, y1, x0, x1 = box
        m = s.margin_px + int(0.15 * max(y1 - y0, x1 - x0))  # larger objects move more pixels
        y0, y1, x0, x1 = max(y0 - m, 0), min(y1 + m, h), max(x0 - m, 0), min(x1 + m, w)
        rgb = frame.rgb[y0:y1, x0:x1]
        depth = frame.depth[y0:y1, x0:x1]

        # Colour log-likelihood ratio; the floor stands for colours never seen on either side.
        eps = 1e-4
        # Frame 0's object colours are the only ones known to be right: a hand that once leaked into the
        # mask would otherwise teach the running histogram its colours and stay.
        obj = s.anchor_weight * self._obj_hist0 + (1.0 - s.anchor_weight) * self._obj_hist
        llr = np.log(obj + eps) - np.log(self._bg_hist + eps)
        score = llr[self._colour_index(rgb)].astype(np.float32)
        score = np.clip(score, -6.0, 6.0)
        colour = score.copy()
        self._colour = np.zeros((h, w), np.float32)
        self._colour[y0:y1, x0:x1] = colour
        score += np.float32(s.bias)

        pv = prev[y0:y1, x0:x1]
        ramp = np.clip(_signed_distance(pv) / s.previous_ramp_px, -1.0, 1.0)
        score += np.float32(s.previous_weight if prior is None else 0.5 * s.previous_weight) * ramp
        if prior is not None:
            pr = prior[y0:y1, x0:x1]
            score += np.float32(s.prior_weight) * np.clip(_signed_distance(pr) / s.prior_ramp_px, -1.0, 1.0)
        depth_ok = self._depth_ok(depth)
        if occluder is not None:
            depth_ok &= ~occluder[y0:y1, x0:x1]  # in front of the object surface: not the object
        anchor = pr if prior is not None else pv
        if s.segment_weight > 0:
            vote = self._segment_vote(depth, depth_ok, anchor)
            vote[(vote > 0) & (colour < -s.segment_gate)] = 0.0
            score += np.float32(s.segment_weight) * vote
        fg = (score > 0) & depth_ok

        if s.grabcut_iters > 0 and fg.any() and (~fg).any():
            fg = self._grabcut(rgb, score, fg, depth_ok)

        u8 = fg.astype(np.uint8)
        if s.smooth_px > 0:
            k = _disk(s.smooth_px)
            u8 = cv2.morphologyEx(cv2.morphologyEx(u8, cv2.MORPH_OPEN, k), cv2.MORPH_CLOSE, k)
        # Keep the components that overlap where the object should be (prior, else previous mask).
        n, labels = cv2.connectedComponents(u8, connectivity=8)
        if n > 2:
            hits = np.bincount(labels[anchor & (u8 > 0)], minlength=n)
            hits[0] = 0
            keep = hits > 0.02 * max(int(hits.sum()), 1)
            u8 = keep[labels].astype(np.uint8)
        if s.fill_holes and u8.any():
            u8 = u8 | (self._holes(u8) & depth_ok)
        out = np.zeros((h, w), bool)
        out[y0:y1, x0:x1] = u8 > 0
        return out

    def _object_surface(self, d: np.ndarray, pd: np.ndarray, pr: np.ndarray, unseen: np.ndarray) -> np.ndarray:
        """(h, w) bool: the prior's unseen pixels whose reading belongs to the object's own surface.

        The model's unseen surface is a guess (from two views it can sit centimetres off), so a reading in
        front of it may be the object itself. It is, when it lies on one depth-continuous surface with
        pixels where the seen model and the reading agree; an occluder (a gripper finger, a hand) is cut
        off from them by a depth step.
        """
        s = self.settings
        n, labels = cv2.connectedComponents(((d > 0) & ~_depth_edges(d, s.depth_edge)).astype(np.uint8), connectivity=4)
        agree = pr & ~unseen & (d > 0) & (np.abs(d - pd) <= s.occluder_margin)
        hits = np.bincount(labels[agree], minlength=n)
        hits[0] = 0
        return (hits >= 20)[labels] & unseen

    def _grow_occluder(self, seeds: np.ndarray, d: np.ndarray, nearer: np.ndarray) -> np.ndarray:
        """(h, w) bool: ``seeds`` (readings clearly in front of the object) and the pixels of ``nearer`` (readings
        somewhat in front of it) on the same depth-continuous surface as a seed.

        Where an arm rests on the object its surface descends to the object's without a depth step, so the last
        centimetres of the arm are within ``occluder_margin`` of the object's depth yet plainly part of the arm.
        """
        cand = (seeds | nearer) & ~_depth_edges(d, self.settings.depth_edge)
        n, labels = cv2.connectedComponents(cand.astype(np.uint8), connectivity=4)
        if n <= 1:
            return seeds
        hit = np.zeros(n, bool)
        hit[labels[seeds & cand]] = True
        hit[0] = False
        grown = (seeds | hit[labels]).astype(np.uint8)
        # The pixels on the arm's own depth edges (where it steps down to the object beside it) are left out of
        # the components; one pixel more takes them.
        return (cv2.dilate(grown, np.ones((3, 3), np.uint8)) > 0) & (seeds | nearer)

    @staticmethod
    def _holes(u8: np.ndarray) -> np.ndarray:
        """(h, w) bool background pixels of the (h, w) uint8 mask that the crop border cannot reach."""
        bg = (u8 == 0).astype(np.uint8)
        n, labels = cv2.connectedComponents(bg, connectivity=4)
        border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
        hole = np.ones(n, bool)
        hole[border] = False
        hole[0] = False  # label 0 is the mask itself
        return hole[labels]

    def _segment_vote(self, depth: np.ndarray, depth_ok: np.ndarray, anchor: np.ndarray) -> np.ndarray:
        """(h, w) float32 in {-1, 0, 1}: +1 on depth-continuous segments mostly inside ``anchor``, -1 on
        those mostly outside, 0 elsewhere (no reading, depth edges, small segments).

        A surface is one segment when no step larger than ``depth_edge`` separates neighbouring pixels;
        the table behind a held object, or a box beside it, is cut off by the step, whatever its colour.
        """
        cont = ((depth > 0) & depth_ok & ~_depth_edges(depth, self.settings.depth_edge)).astype(np.uint8)
        n, labels = cv2.connectedComponents(cont, connectivity=4)
        if n <= 1:
            return np.zeros(depth.shape, np.float32)
        size = np.bincount(labels.ravel(), minlength=n).astype(np.float64)
        inside = np.bincount(labels[anchor], minlength=n).astype(np.float64)
        frac = inside / np.maximum(size, 1.0)
        vote = np.where(frac > 0.5, 1.0, np.where(frac < 0.2, -1.0, 0.0)).astype(np.float32)
        vote[(size < 30)] = 0.0
        vote[0] = 0.0  # label 0: no reading, edges, outside the depth band
        return vote[labels]

    def _grabcut(self, rgb: np.ndarray, score: np.ndarray, fg: np.ndarray, depth_ok: np.ndarray) -> np.ndarray:
        """(h, w) bool: ``cv2.grabCut`` seeded with the likelihood mask ``fg`` on the resized crop.

        Confident log-odds (|score| > 4) and depth-rejected pixels are fixed labels; the rest are "probable".
        """
        s = self.settings
        h, w = fg.shape
        gc = np.where(fg, cv2.GC_PR_FGD, cv2.GC_PR_BGD).astype(np.uint8)
        gc[score > 4.0] = cv2.GC_FGD
        gc[(score < -4.0) | ~depth_ok] = cv2.GC_BGD
        img = np.ascontiguousarray(rgb[..., ::-1])
        if s.grabcut_scale < 1.0:
            size = (max(int(round(w * s.grabcut_scale)), 8), max(int(round(h * s.grabcut_scale)), 8))
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            gc = cv2.resize(gc, size, interpolation=cv2.INTER_NEAREST)
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        try:
            cv2.grabCut(img, gc, None, bgd, fgd, s.grabcut_iters, cv2.GC_INIT_WITH_MASK)
        except cv2.error:
            return fg  # a degenerate GMM (too few pixels on one side): keep the likelihood mask
        out = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
        if out.shape != (h, w):
            out = cv2.resize(out, (w, h), interpolation=cv2.INTER_NEAREST)
        return (out > 0) & depth_ok
