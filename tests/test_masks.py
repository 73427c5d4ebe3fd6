"""``core.masks`` (mask sources) and ``render.mask_noise`` (segmenter-like mask errors).

The tracker tests use small numpy scenes whose true masks are closed forms (an ellipse moving on a
textured wall, a bar occluding it); the noise tests check each error kind against an exact
(scipy) distance transform and the image's own luma, independent of the code under test.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from uapose.core.masks import ImageMaskTracker, MaskSource, MaskTrackerSettings, PriorMaskSource, mask_iou
from uapose.core.sequence import Frame, Sequence, write_frame, write_K
from uapose.render.mask_noise import (MaskNoiseRanges, SegmenterNoiseParams, corrupt_sequence_masks, lost_frames,
                                      segmenter_noise)

H, W = 120, 160
K = np.array([[150.0, 0, (W - 1) / 2], [0, 150.0, (H - 1) / 2], [0, 0, 1]])
YY, XX = np.mgrid[0:H, 0:W]


def ellipse(cx: float, cy: float, a: float = 22.0, b: float = 15.0) -> np.ndarray:
    """(H, W) bool closed-form mask of an axis-aligned ellipse (pixel centres on integers)."""
    return ((XX - cx) / a) ** 2 + ((YY - cy) / b) ** 2 <= 1.0


def bar(x0: int, x1: int) -> np.ndarray:
    """(H, W) bool vertical bar from the top edge down to row 80 (an occluder entering from outside)."""
    return (XX >= x0) & (XX < x1) & (YY < 80)


def scene(obj: np.ndarray | None, rng: np.random.Generator, occluder: np.ndarray | None = None) -> Frame:
    """A frame: a noisy blue-grey wall at 1.0 m, the object (yellow-red stripes) at 0.6 m, a skin-coloured
    occluder at 0.59 m (in front, similarly deep)."""
    rgb = np.empty((H, W, 3), np.float64)
    rgb[:] = (90.0, 100.0, 125.0)
    depth = np.full((H, W), 1.0, np.float32)
    if obj is not None:
        stripes = ((XX // 4) % 2).astype(bool)  # texture: the tracker must model two colours
        rgb[obj & stripes] = (220.0, 190.0, 40.0)
        rgb[obj & ~stripes] = (200.0, 50.0, 40.0)
        depth[obj] = 0.6
    if occluder is not None:
        rgb[occluder] = (205.0, 160.0, 140.0)
        depth[occluder] = 0.59
    rgb += rng.normal(0.0, 4.0, rgb.shape)
    depth = depth + rng.normal(0.0, 0.001, depth.shape).astype(np.float32)
    return Frame(np.clip(rgb, 0, 255).astype(np.uint8), depth.astype(np.float32), K.copy())


def with_fingertips(obj: np.ndarray, tips: np.ndarray, rng: np.random.Generator) -> Frame:
    """:func:`scene` with fingertips of the object's own yellow 2.5 cm in front of it (at 0.575 m) at ``tips``."""
    f = scene(obj, rng)
    rgb, depth = f.rgb.copy(), f.depth.copy()
    rgb[tips] = (220, 190, 40)
    depth[tips] = 0.575
    return Frame(rgb, depth, K)


# ---------------------------------------------------------------------------------------------- tracker


def test_sources_implement_the_protocol():
    assert isinstance(ImageMaskTracker(), MaskSource)
    assert isinstance(PriorMaskSource(), MaskSource)


@pytest.mark.parametrize("with_prior", [False, True])
def test_tracker_follows_a_moving_textured_blob(rng, with_prior):
    tracker = ImageMaskTracker()
    tracker.start(scene(ellipse(50, 60), rng), ellipse(50, 60))
    for k in range(1, 8):
        cx, cy = 50 + 4 * k, 60 + (k % 3)  # 4 px per frame to the right, jittering vertically
        truth = ellipse(cx, cy)
        # the prior is the projection of a pose a little off: the ellipse 2 px away
        prior = ellipse(cx + 2, cy - 1) if with_prior else None
        m, info = tracker.mask(scene(truth, rng), prior)
        assert m.shape == (H, W) and m.dtype == bool
        assert mask_iou(m, truth) > 0.9, (k, mask_iou(m, truth))
        assert not info.collapsed and info.area == int(m.sum())


def test_tracker_rejects_a_similarly_deep_occluder_of_another_colour(rng):
    occ = bar(60, 70)
    obj0 = ellipse(50, 60)
    tracker = ImageMaskTracker()
    tracker.start(scene(obj0, rng, occ), obj0 & ~occ)
    prior_source = PriorMaskSource()
    prior_source.start(scene(obj0, rng, occ), obj0 & ~occ)
    for k in range(1, 6):
        full = ellipse(50 + 3 * k, 60)
        visible = full & ~occ
        frame = scene(full, rng, occ)
        # the prior is the model's projection: it knows nothing of the occluder
        m, _ = tracker.mask(frame, full)
        assert mask_iou(m, visible) > 0.88, (k, mask_iou(m, visible))
        hidden = full & occ
        assert hidden.sum() > 100  # the occluder really covers part of the projection
        assert (m & hidden).sum() < 0.1 * hidden.sum()
        # the depth-checked projection keeps the occluder (1 cm in front is inside any depth band)
        p, _ = prior_source.mask(frame, full)
        assert (p & hidden).sum() > 0.9 * hidden.sum()


def test_prior_depth_rejects_an_occluder_of_the_object_colour(rng):
    """A fingertip coloured like the object, 2.5 cm in front of it, inside its outline: neither colour nor the
    depth band nor the outline can tell them apart; the rendered depth of the prior can."""

    results = {}
    for use_depth in (False, True):
        tracker = ImageMaskTracker()
        tracker.start(with_fingertips(ellipse(50, 60), ellipse(50, 60, 7, 7), rng), ellipse(50, 60) & ~ellipse(50, 60, 7, 7))
        for k in range(1, 5):
            full, tip = ellipse(50 + 3 * k, 60), ellipse(50 + 3 * k, 60, 7, 7)
            rendered = np.where(full, 0.6, 0.0).astype(np.float32)  # the object's surface at the prior
            m, _ = tracker.mask(with_fingertips(full, tip, rng), full, rendered if use_depth else None)
        results[use_depth] = (m & tip).sum() / tip.sum(), mask_iou(m, full & ~tip)
    assert results[True][0] < 0.05 and results[True][1] > 0.9
    assert results[False][0] > 0.5  # not vacuous: without the depth the tip is taken for the object


def test_unseen_model_surface_is_not_taken_for_an_occluder(rng):
    """A model built from two views guesses its unseen side: here it renders the object's right half 4 cm
    behind the real surface. The real surface is then 'in front' of the prior there, which the occluder test
    would cut away; given which pixels are unseen, the tracker keeps them (they lie on one continuous surface
    with the seen half, where model and reading agree), while fingertips 2.5 cm in front of the object, one
    over the seen and one over the unseen half, are still removed."""

    results = {}
    for tell_unseen in (False, True):
        # per pixel (no slack): the slack alone keeps the unseen half's pixels near the seen half
        tracker = ImageMaskTracker(MaskTrackerSettings(occluder_slack_px=0))
        tracker.start(with_fingertips(ellipse(50, 60), np.zeros((H, W), bool), rng), ellipse(50, 60))
        for k in range(1, 6):
            cx = 50 + 3 * k
            full, tip_seen, tip_unseen = ellipse(cx, 60), ellipse(cx - 10, 60, 7, 7), ellipse(cx + 9, 60, 5, 5)
            unseen = full & (XX > cx)
            rendered = np.where(full, np.where(unseen, 0.64, 0.6), 0.0).astype(np.float32)
            m, _ = tracker.mask(with_fingertips(full, tip_seen | tip_unseen, rng), full, rendered, unseen if tell_unseen else None)
        surface = unseen & ~tip_unseen
        results[tell_unseen] = [(m & r).sum() / r.sum() for r in (surface, tip_seen, tip_unseen)]
    kept, tip_seen_kept, tip_unseen_kept = results[True]
    # kept < 1: the depth steps around the tip and the outline and the clean-up take a ring of pixels
    assert kept > 0.75 and tip_seen_kept < 0.05 and tip_unseen_kept < 0.05, results
    assert results[False][0] < 0.1, results  # not vacuous: without the unseen map that half is cut


def test_nearest_depth_is_the_minimum_over_the_disk(rng):
    """Brute force over the disk's offsets; empty pixels (0) are not values, the image border is outside."""
    from uapose.core.masks.tracker import _disk, _nearest_depth

    d = rng.uniform(0.5, 1.5, (30, 40)).astype(np.float32)
    d[rng.random(d.shape) < 0.5] = 0.0
    d[:, 30:] = 0.0  # a region far from any value stays empty
    r = 3
    offsets = np.argwhere(_disk(r) > 0) - r
    ref = np.zeros_like(d)
    for y in range(d.shape[0]):
        for x in range(d.shape[1]):
            vals = [d[y + dy, x + dx] for dy, dx in offsets
                    if 0 <= y + dy < d.shape[0] and 0 <= x + dx < d.shape[1] and d[y + dy, x + dx] > 0]
            ref[y, x] = min(vals) if vals else 0.0
    out = _nearest_depth(d, r)
    assert np.array_equal(out, ref)
    assert (out[:, 34:] == 0).all() and (out[:, :30] > 0).mean() > 0.95
    assert _nearest_depth(d, 0) is d


def cylinder(cx: float, f: float = 600.0):
    """An upright cylinder of radius 4 cm whose near side is 0.6 m away, seen by a camera of focal length ``f``:
    (mask, depth) with the closed-form depth of its curved surface (0 outside)."""
    dx = (XX - cx) * 0.6 / f  # metres from the axis, at the near side's distance
    inside = (np.abs(dx) < 0.04) & (YY >= 10) & (YY < 110)
    depth = np.where(inside, 0.64 - np.sqrt(np.maximum(0.04 ** 2 - dx ** 2, 0.0)), 0.0).astype(np.float32)
    return inside, depth


def test_occluder_slack_keeps_the_near_side_of_a_curved_object_under_a_shifted_prior(rng):
    """A prior 12 px beside a cylinder renders its receding side over the real near side: per pixel that
    reads as something in front of the object (here: more than 1 cm, an occluder) and a band of the object
    8 px wide is cut; compared with the nearest rendered depth within the slack it is kept, while a
    fingertip of the object's colour 4 cm in front of the near side is removed either way."""
    def frame(cx, tip):
        obj, depth = cylinder(cx)
        f = scene(None, rng)
        rgb, d = f.rgb.copy(), f.depth.copy()
        rgb[obj] = (200, 50, 40)
        d[obj] = depth[obj]
        rgb[tip], d[tip] = (200, 50, 40), 0.56
        return Frame(rgb, d, K), obj, depth

    kept = {}
    for slack in (0, 12):
        tracker = ImageMaskTracker(MaskTrackerSettings(occluder_slack_px=slack, occluder_margin=0.01))
        f0, obj0, _ = frame(60, np.zeros((H, W), bool))
        tracker.start(f0, obj0)
        tip = ellipse(64, 50, 7, 7)
        f1, obj1, _ = frame(64, tip)
        prior, prior_depth = cylinder(76)  # 12 px off to the right
        strip = obj1 & prior & (f1.depth < prior_depth - 0.01) & ~tip  # the object, 'in front' of the prior
        assert strip.sum() > 500  # not vacuous: the shift really puts object pixels over 1 cm in front
        m, _ = tracker.mask(f1, prior, prior_depth)
        kept[slack] = ((m & strip).sum() / strip.sum(), (m & tip).sum() / tip.sum(), mask_iou(m, obj1 & ~tip))
    assert kept[0][0] < 0.2, kept  # per pixel: the near side is cut as an occluder
    assert kept[12][0] > 0.8 and kept[12][1] < 0.05 and kept[12][2] > 0.9, kept
    assert kept[0][1] < 0.05, kept


def test_an_arm_resting_on_the_object_is_cut_down_to_the_contact(rng):
    """An arm of the object's own colour lies across it, its underside descending without a depth step from 6 cm
    in front of the object to 2 mm above the surface it rests on. Per pixel only its part over 2 cm in front
    reads as an occluder, so its last centimetres join the mask; grown along the arm's continuous surface from
    where it is over 4 cm in front, the occluder takes every part of it over 1 cm in front, and the object
    beside it stays."""
    arm = bar(44, 60) & (YY <= 71)  # from the top edge to its end on the object (rows 45-75)
    # 0.54 m down to row 45 (the object's top), then 2.2 mm a row to 0.598 m at row 71: no depth edge in the arm
    ramp = (0.54 + 0.058 * np.clip((YY - 45) / 26.0, 0.0, 1.0)).astype(np.float32)

    def frame(obj):
        f = scene(obj, rng)
        rgb, d = f.rgb.copy(), f.depth.copy()
        stripes = ((XX // 4) % 2).astype(bool)
        rgb[arm & stripes], rgb[arm & ~stripes] = (220, 190, 40), (200, 50, 40)  # the object's own two colours
        d[arm] = ramp[arm] + rng.normal(0.0, 0.001, int(arm.sum()))
        return Frame(rgb, d, K)

    cut = {}
    for grow in (0.0, 0.01):
        tracker = ImageMaskTracker(MaskTrackerSettings(occluder_grow_margin=grow))
        tracker.start(scene(ellipse(50, 60), rng), ellipse(50, 60))
        for k in range(1, 4):
            obj = ellipse(50 + 2 * k, 60)
            m, _ = tracker.mask(frame(obj), obj, np.where(obj, 0.6, 0.0).astype(np.float32))
        low = obj & arm & (ramp >= 0.58) & (ramp < 0.59)  # within 2 cm of the object, over 1 cm in front
        assert low.sum() >= 64  # not vacuous: 5 rows of the 16 px arm
        cut[grow] = ((m & low).sum() / low.sum(), mask_iou(m, obj & ~(arm & (ramp < 0.59))))
    assert cut[0.0][0] > 0.5, cut  # per pixel the resting part of the arm is taken for the object
    assert cut[0.01][0] < 0.1 and cut[0.01][1] > 0.9, cut


def test_collapse_is_flagged_and_falls_back(rng):
    obj = ellipse(50, 60)
    tracker = ImageMaskTracker()
    tracker.start(scene(obj, rng), obj)
    m1, info1 = tracker.mask(scene(ellipse(53, 60), rng), ellipse(53, 60))
    assert not info1.collapsed
    # the object vanishes from the image (lost behind something of the wall's colour and depth)
    prior = ellipse(56, 60)
    m2, info2 = tracker.mask(scene(None, rng), prior)
    assert info2.collapsed and info2.fallback == "prior"
    assert info2.area_ratio < 1 / 3
    assert np.array_equal(m2, prior)
    # without a prior the last accepted mask is held
    m3, info3 = tracker.mask(scene(None, rng), None)
    assert info3.collapsed and info3.fallback == "previous"
    assert np.array_equal(m3, m2)


def test_collapse_on_growth(rng):
    """The object's area jumps 15x in one frame (a far larger object of the same colours and depth takes its
    place): the estimate grows past 3x the previous area, is flagged and replaced by the previous mask."""
    obj = ellipse(50, 60, 10, 8)
    tracker = ImageMaskTracker()
    tracker.start(scene(obj, rng), obj)
    big = ellipse(60, 60, 40, 30)
    m, info = tracker.mask(scene(big, rng), None)
    assert info.collapsed and info.fallback == "previous"
    assert info.area_ratio > 3.0
    assert np.array_equal(m, obj)
    # a prior there instead: the fallback is the prior (inside the depth band, which the big object fills)
    tracker = ImageMaskTracker()
    tracker.start(scene(obj, rng), obj)
    prior = ellipse(52, 60, 10, 8)
    m, info = tracker.mask(scene(big, rng), prior)
    assert info.collapsed and info.fallback == "prior" and info.area_ratio > 3.0
    assert np.array_equal(m, prior)


@pytest.mark.parametrize("source", [ImageMaskTracker, PriorMaskSource])
def test_bad_first_masks_raise(rng, source):
    f = scene(ellipse(50, 60), rng)
    with pytest.raises(ValueError, match="empty"):
        source().start(f, np.zeros((H, W), bool))
    with pytest.raises(ValueError, match="covers"):
        source().start(f, np.ones((H, W), bool))
    no_depth = Frame(f.rgb, np.zeros((H, W), np.float32), K)
    with pytest.raises(ValueError, match="valid depth"):
        source().start(no_depth, ellipse(50, 60))
    with pytest.raises(ValueError, match="shape"):
        source().start(f, np.ones((10, 10), bool))
    with pytest.raises(RuntimeError, match="start"):
        source().mask(f, None)


# ---------------------------------------------------------------------------------------------- segmenter noise

ONLY = dict(boundary_px=0.0, miss_rate=0.0, spill_px=0.0, lost_rate=0.0)


def _exact_distance_to_boundary(mask: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance of every pixel to the nearest pixel on the other side of the mask."""
    return np.where(mask, ndimage.distance_transform_edt(mask), ndimage.distance_transform_edt(~mask))


def test_boundary_noise_moves_only_pixels_near_the_boundary(rng):
    mask = ellipse(80, 60, 40, 30)
    f = scene(mask, rng)
    for k in (1.0, 3.0):
        p = SegmenterNoiseParams(**{**ONLY, "boundary_px": k, "boundary_scale_px": 10.0})
        out = segmenter_noise(mask, f.rgb, f.depth, None, np.random.default_rng(1), p)
        changed = out ^ mask
        assert changed.sum() > 20  # not vacuous: the boundary did move
        d = _exact_distance_to_boundary(mask)
        assert d[changed].max() <= k + 1.0  # +1: a pixel on the wrong side is at distance >= 1
        # both directions: some pixels grown, some eroded
        assert (out & ~mask).any() and (mask & ~out).any()


def test_missed_parts_are_dark_or_specular_object_pixels(rng):
    mask = ellipse(80, 60, 40, 30)
    f = scene(mask, rng)
    rgb = f.rgb.copy()
    rgb[(XX < 80) & mask] = 15  # a dark half
    rgb[(YY < 50) & (XX >= 80) & mask] = 252  # a specular corner
    p = SegmenterNoiseParams(**{**ONLY, "miss_rate": 0.6, "dark_luma": 35.0, "specular_luma": 245.0})
    out = segmenter_noise(mask, rgb, f.depth, None, np.random.default_rng(2), p)
    removed = mask & ~out
    assert not (out & ~mask).any()
    luma = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    assert removed.sum() > 100
    assert np.all((luma[removed] < 35) | (luma[removed] > 245))
    # a mask over mid-tones loses nothing
    out2 = segmenter_noise(mask, f.rgb, f.depth, None, np.random.default_rng(2), p)
    assert np.array_equal(out2, mask)


def test_spill_joins_occluder_pixels_near_the_mask(rng):
    mask = ellipse(80, 60, 30, 20)
    occ = bar(100, 125) & ~mask
    f = scene(mask, rng, occ)
    p = SegmenterNoiseParams(**{**ONLY, "spill_px": 4.0})
    out = segmenter_noise(mask, f.rgb, f.depth, occ, np.random.default_rng(3), p)
    added = out & ~mask
    assert not (mask & ~out).any()
    d_out = ndimage.distance_transform_edt(~mask)
    assert added.sum() > 10 and np.all(occ[added]) and d_out[added].max() <= 4.0 + 1e-6
    assert np.all(added[occ & (d_out <= 3.0)])  # every occluder pixel that close spilled


def test_lost_frames_never_frame_0():
    lost = lost_frames(np.random.default_rng(0), 200, 0.5)
    assert not lost[0] and 60 < lost.sum() < 140


def _tiny_sequence(root: Path, n: int = 6) -> Path:
    rng = np.random.default_rng(5)
    for k in range(n):
        m = ellipse(50 + 3 * k, 60)
        f = scene(m, rng, bar(70 + 3 * k, 80 + 3 * k) & ~m)
        f.mask, f.pose, f.name = m, np.eye(4), f"{k:06d}"
        write_frame(root, f.name, f)
    write_K(root / "cam_K.txt", K)
    (root / "meta.json").write_text(json.dumps({"seed": 5}))
    return root


def _mask_hashes(root: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((root / "masks").iterdir())}


def test_corrupt_sequence_masks_is_seeded_and_keeps_other_files(tmp_path):
    src = _tiny_sequence(tmp_path / "src")
    a = corrupt_sequence_masks(src, tmp_path / "a", seed=1)
    b = corrupt_sequence_masks(src, tmp_path / "b", seed=1)
    c = corrupt_sequence_masks(src, tmp_path / "c", seed=2)
    assert _mask_hashes(a) == _mask_hashes(b)
    assert _mask_hashes(a) != _mask_hashes(c)
    assert _mask_hashes(a) != _mask_hashes(src)
    for sub in ("rgb", "depth", "annotated_poses"):
        for p in (src / sub).iterdir():
            assert (a / sub / p.name).read_bytes() == p.read_bytes()
    meta = json.loads((a / "meta.json").read_text())
    assert meta["seed"] == 5 and meta["mask_noise"]["model"] == "segmenter"
    assert set(meta["mask_noise"]["params"]) >= {"boundary_px", "miss_rate", "spill_px", "lost_rate"}
    seq = Sequence(a)  # still a valid sequence (frame 0 keeps its mask)
    assert seq.has_mask(0)
    with pytest.raises(FileExistsError):
        corrupt_sequence_masks(src, a, seed=1)


def test_lost_frames_write_no_mask_file(tmp_path):
    src = _tiny_sequence(tmp_path / "src")
    always = MaskNoiseRanges(lost_rate=(1.0, 1.0))
    dst = corrupt_sequence_masks(src, tmp_path / "lost", seed=0, ranges=always)
    assert sorted(p.name for p in (dst / "masks").iterdir()) == ["000000.png"]
    meta = json.loads((dst / "meta.json").read_text())
    assert meta["mask_noise"]["lost_frames"] == [f"{k:06d}" for k in range(1, 6)]


@pytest.mark.slow
def test_synth_mask_noise_changes_only_masks(tmp_path):
    pytest.importorskip("bpy")
    from uapose.render.synth import SynthSettings, synthesize

    repo = Path(__file__).resolve().parents[1]
    base = dict(mesh=str(repo / "assets" / "006_mustard_bottle" / "006_mustard_bottle.obj"), frames=5, refs=1,
                width=160, height=120, distractors=0, quiet=True, max_texture=256, motion="hand", seed=4)
    a = synthesize(SynthSettings(out=str(tmp_path / "a"), **base))
    b = synthesize(SynthSettings(out=str(tmp_path / "b"), mask_noise="segmenter", **base))
    for sub in ("rgb", "depth", "annotated_poses", "refs/masks", "refs/rgb"):
        for p in sorted((a / sub).iterdir()):
            assert (b / sub / p.name).read_bytes() == p.read_bytes(), p
    meta = json.loads((b / "meta.json").read_text())["mask_noise"]
    assert meta["model"] == "segmenter" and json.loads((a / "meta.json").read_text())["mask_noise"] == {"model": "none"}
    lost = set(meta["lost_frames"])
    assert (a / "masks" / "000000.png").is_file() and (b / "masks" / "000000.png").is_file()
    differs = 0
    for k in range(5):
        name = f"{k:06d}.png"
        assert (b / "masks" / name).is_file() == (f"{k:06d}" not in lost)
        if (b / "masks" / name).is_file():
            differs += (b / "masks" / name).read_bytes() != (a / "masks" / name).read_bytes()
    assert differs >= 1


def test_a_runs_replayed_prior_is_where_its_loop_predicted_the_object(tmp_path):
    """``run_prior_fn``: on a constant motion the prediction from the two poses before a frame is the frame's own
    pose (closed form), so the prior is the render there; after a low-confidence frame it is the pose before."""
    from test_pose_scenes import K as K_BOX, H as H_BOX, W as W_BOX, TILTED, box_mesh, perturb, pose_at

    from uapose.core.masks.evaluate import run_prior_fn
    from uapose.core.masks.prior import render_prior
    from uapose.core.sequence import write_pose

    mesh = box_mesh()
    c = mesh.center
    poses = [pose_at(TILTED, [0.0, 0.0, 0.5], c)]
    step = perturb(poses[0], c, [0.3, 1.0, 0.2], 4.0, [0.006, 0.0, 0.0]) @ np.linalg.inv(poses[0])
    for _ in range(4):  # 4 degrees and 6 mm a frame, the same camera-frame motion every frame
        poses.append(step @ poses[-1])
    run = tmp_path / "run"
    (run / "model").mkdir(parents=True)
    mesh.save_ply(run / "model" / "initial.ply")
    (run / "poses").mkdir()
    names = [f"{i:06d}" for i in range(5)]
    for n, T in zip(names, poses):
        write_pose(run / "poses" / f"{n}.txt", T)
    low = [0, 0, 0, 1, 0]  # frame 3 was tracked with low confidence
    (run / "frames.csv").write_text("frame,name,status,low_confidence,anchored,relocalized\n"
                                    + "".join(f"{i},{n},ok,{low[i]},0,0\n" for i, n in enumerate(names)))
    prior = run_prior_fn(run, names)
    frame = lambda i: Frame(np.zeros((H_BOX, W_BOX, 3), np.uint8), np.zeros((H_BOX, W_BOX), np.float32), K_BOX,
                            None, None, names[i])
    at = lambda T: render_prior(mesh, K_BOX, T, H_BOX, W_BOX).mask
    assert prior(frame(0)) is None
    assert np.array_equal(prior(frame(1)).mask, at(poses[0]))  # one pose before: nothing to extrapolate from
    assert mask_iou(prior(frame(2)).mask, at(poses[2])) > 0.99
    assert mask_iou(prior(frame(2)).mask, at(poses[1])) < 0.95  # the motion is visible in the mask
    assert mask_iou(prior(frame(3)).mask, at(poses[3])) > 0.99
    assert np.array_equal(prior(frame(4)).mask, at(poses[3]))  # frame 3 was not trusted: no extrapolation


def test_bench_masks_pairs_each_sequence_with_its_own_prior_run(tmp_path, monkeypatch, capsys):
    """``bench-masks --prior run``: the K-th ``--prior-run`` folder serves the K-th ``--seq``, also when one sequence
    is listed twice to compare two runs on it (it used to look the folder up by the sequence's first position)."""
    import uapose.core.masks.evaluate as evaluate
    from uapose.cli import main

    seq = str(_tiny_sequence(tmp_path / "seq"))
    asked = []

    def fake_run_prior_fn(run_dir, names, rasterizer=None):
        asked.append(str(run_dir))
        return lambda frame: None  # no prior: the tracker runs on the first mask alone

    monkeypatch.setattr(evaluate, "run_prior_fn", fake_run_prior_fn)
    runs = [str(tmp_path / "run_a"), str(tmp_path / "run_b")]
    assert main(["bench-masks", "--seq", seq, seq, "--prior", "run", "--prior-run", *runs]) == 0
    assert asked == runs
    assert capsys.readouterr().out.count("seq ") == 2  # one row per listed sequence
