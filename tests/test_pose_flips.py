"""Flip discrimination (core/pose/flips.py): closed-form ray-cast boxes under changed light, and a real frame.

The box is its own geometric twin under every 180-degree flip about its axes, so only appearance can
decide; the frames get a white balance, a shading ramp and a gamma that the model's colours do not share.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_pose_scenes import TILTED, W, box_mesh, make_frame, pose_at

from uapose.core.mesh import ObjectMesh
from uapose.core.pose import PoseEstimator, PoseSettings
from uapose.core.pose.flips import FlipTest, FlipVerdict, affine_colour, principal_flips
from uapose.core.raster import get_rasterizer
from uapose.core.se3 import geodesic_angle
from uapose.core.sequence import Frame

REAL = __import__("conftest").SHARED / "data" / "ycbv_real"


def relit(frame: Frame, gains=(1.25, 1.0, 0.7), gamma: float = 1.15) -> Frame:
    """The frame under other light: per-channel camera gains, a left-to-right shading ramp, a gamma."""
    x = frame.rgb.astype(np.float64) / 255.0
    ramp = np.linspace(0.65, 1.1, W)[None, :, None]
    x = np.clip(x * ramp * np.asarray(gains), 0, 1) ** gamma
    rgb = np.round(x * 255).astype(np.uint8)
    return Frame(rgb, frame.depth, frame.K, frame.mask, frame.pose, frame.name)


@pytest.fixture(scope="module")
def box_scene():
    T = pose_at(TILTED, [0.0, 0.01, 0.5], [0, 0, 0])
    return box_mesh(), relit(make_frame("box", T, background=0.9)), T


def test_principal_flips_are_half_turns_that_map_the_box_onto_itself():
    mesh = box_mesh(4)
    F = principal_flips(mesh)
    for Fk in F:
        R = Fk[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1.0)
        assert np.isclose(np.degrees(np.arccos((np.trace(R) - 1) / 2)), 180.0, atol=1e-6)
        moved = mesh.vertices @ R.T + Fk[:3, 3]
        assert np.allclose(np.sort(np.abs(moved), axis=0), np.sort(np.abs(mesh.vertices), axis=0), atol=1e-6)
    # largest extent first: the first axis is the box's long (z) side
    assert abs(np.linalg.svd(mesh.vertices - mesh.vertices.mean(0))[2][0][2]) > 0.99


def test_flip_test_prefers_the_true_pose_under_other_light(box_scene):
    mesh, frame, T = box_scene
    flips = T[None] @ principal_flips(mesh)
    test = FlipTest(get_rasterizer())
    for v in test.compare(mesh, frame, T, flips):
        assert v.prefers_a(30, 3.0), v
    for Fk in flips:  # and from the wrong side, it asks for the true pose
        (v,) = test.compare(mesh, frame, Fk, T[None])
        assert v.prefers_b(30, 3.0), v


def test_registration_picks_the_true_twin_of_a_box(box_scene):
    mesh, frame, T = box_scene
    r = PoseEstimator(mesh).register(frame)
    assert np.degrees(geodesic_angle(r.pose[:3, :3], T[:3, :3])) < 5.0
    assert not r.ambiguous


def test_flip_test_off_is_the_old_registration(box_scene):
    mesh, frame, T = box_scene
    r = PoseEstimator(mesh, PoseSettings(flip_test=False)).register(frame)
    assert "flips" not in r.timings or r.timings["flips"] < 1e-3
    assert not r.flipped and not r.ambiguous


def _facing(mesh: ObjectMesh, T: np.ndarray) -> np.ndarray:
    """(V,) bool: vertices whose (area-weighted) normal faces the camera of pose T."""
    cam = -T[:3, :3].T @ T[:3, 3]
    normals = np.zeros_like(mesh.vertices)
    v, f = mesh.vertices.astype(np.float64), mesh.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    for k in range(3):
        np.add.at(normals, f[:, k], n)
    return np.einsum("ij,ij->i", normals, cam - v) > 0


def test_a_view_of_only_unseen_surface_is_flagged_ambiguous(box_scene):
    mesh, frame, T = box_scene
    # Mark every vertex the camera faces as unseen: the frame shows only the model's unknown side.
    facing = _facing(mesh, T)
    unseen = ObjectMesh(mesh.vertices, mesh.faces, mesh.colors, facing.astype(np.float32))
    assert 0.2 < facing.mean() < 0.8
    est = PoseEstimator(unseen, PoseSettings(flip_check_every=1))
    r = est.register(frame)
    assert r.ambiguous
    assert est.track(frame, r.pose).ambiguous  # checked again on the next frame: still undecided
    seen = PoseEstimator(mesh, PoseSettings(flip_check_every=1))
    assert not seen.register(frame).ambiguous  # the same frame with the texture known decides
    assert not seen.track(frame, T).ambiguous


@pytest.mark.slow
def test_real_frame_mustard_bottle_is_not_taken_for_its_flip():
    """YCB-Video 0050 frame 1: the bottle's front and back fit the depth alike; the label must decide."""
    if not (REAL / "0050").is_dir():
        pytest.skip(f"real YCB-Video frames not found at {REAL}")
    from uapose.core.datasets import open_sequence
    from uapose.core.mesh import load_mesh

    seq = open_sequence(REAL / "0050", object="006_mustard_bottle")
    frame = seq[0]
    mesh = load_mesh(seq.model_path)
    est = PoseEstimator(mesh)
    twin = est.refiner.refine(mesh, frame, frame.pose[None] @ principal_flips(mesh)[:1], 5)[0]
    true = est.refiner.refine(mesh, frame, frame.pose[None], 5)[0]
    assert np.degrees(geodesic_angle(twin[:3, :3], frame.pose[:3, :3])) > 150  # a real twin, not the pose again
    (v,) = FlipTest(get_rasterizer()).compare(mesh, frame, twin, true[None])
    assert v.prefers_b(30, 3.0), v
    r = est.register(frame)
    assert np.degrees(geodesic_angle(r.pose[:3, :3], frame.pose[:3, :3])) < 10.0


def _texture_of_the_twin(mesh: ObjectMesh, flip: np.ndarray) -> ObjectMesh:
    """The box with each vertex coloured as the true box's vertex its flip lands on: what a model
    learnt from frames tracked in the flipped pose looks like (it explains those frames exactly)."""
    moved = mesh.vertices.astype(np.float64) @ flip[:3, :3].T + flip[:3, 3]
    d = np.linalg.norm(moved[:, None, :] - mesh.vertices[None, :, :], axis=2)
    return ObjectMesh(mesh.vertices, mesh.faces, mesh.colors[d.argmin(1)])


def test_only_the_anchor_texture_can_overrule_a_tracked_pose(box_scene):
    """A rebuilt model's texture was learnt under the tracker's poses; it may not vote the pose into a flip.

    The current model is coloured as if learnt in the flipped pose, so at the true pose T it prefers the
    flip. Without an anchor (the model itself) the tracked pose goes to the flip; with the start's model as
    the anchor the pose stays: confidently when the anchor saw the visible side, flagged ambiguous when
    the anchor never saw it.
    """
    mesh, frame, T = box_scene
    flip = principal_flips(mesh)[0]
    learnt = _texture_of_the_twin(mesh, flip)
    settings = PoseSettings(flip_check_every=1)

    def angle_to_truth(r):
        return np.degrees(geodesic_angle(r.pose[:3, :3], T[:3, :3]))

    alone = PoseEstimator(learnt, settings).track(frame, T)
    assert alone.flipped and angle_to_truth(alone) > 150  # what the suite's mustard run did

    anchored = PoseEstimator(learnt, settings, anchor=mesh).track(frame, T)
    assert not anchored.flipped and angle_to_truth(anchored) < 5 and not anchored.ambiguous

    unseen_side = ObjectMesh(mesh.vertices, mesh.faces, mesh.colors, _facing(mesh, T).astype(np.float32))
    blind = PoseEstimator(learnt, settings, anchor=unseen_side).track(frame, T)
    assert not blind.flipped and angle_to_truth(blind) < 5 and blind.ambiguous


@pytest.mark.parametrize("errs, affine, votes, a, b", [
    ((10.0, 20.0), (30.0, 40.0), (1, 1), True, False),     # both votes for A
    ((20.0, 10.0), (40.0, 30.0), (-1, -1), False, True),   # both for B
    ((20.0, 10.0), (40.0, 41.0), (-1, 0), False, True),    # one for B, the other within the margin
    ((10.0, 20.0), (40.0, 30.0), (1, -1), True, False),    # split: the pose stays (a flip must win outright)
])
def test_flip_verdict_votes_and_what_they_decide(errs, affine, votes, a, b):
    v = FlipVerdict(100, *errs, 100, *affine)
    assert v.votes(30, 3.0) == votes
    assert v.prefers_a(30, 3.0) is a and v.prefers_b(30, 3.0) is b


def test_affine_colour_recovers_an_exact_colour_map_on_the_whole_crop_and_at_chosen_pixels():
    rng = np.random.default_rng(3)
    render = rng.uniform(0, 255, (20, 24, 3)).astype(np.float32)
    M, offset = np.array([[0.9, 0.1, 0.0], [0.05, 1.1, -0.1], [0.0, 0.2, 0.7]]), np.array([12.0, -5.0, 30.0])
    frame = render.astype(np.float64) @ M + offset  # the camera's colours: an affine map of the render's
    inliers = rng.random((20, 24)) < 0.3
    whole = affine_colour(render, frame, inliers)
    assert whole.shape == render.shape and np.allclose(whole, frame, atol=1e-3)
    at = np.flatnonzero(~inliers)[:50]  # pixels the fit never saw
    assert np.allclose(affine_colour(render, frame, inliers, at), frame.reshape(-1, 3)[at], atol=1e-3)


def test_flip_verdict_abstains_on_too_few_pixels():
    v = FlipVerdict(10, 5.0, 50.0, 10, 5.0, 50.0)
    assert v.votes(30, 3.0) == (0, 0) and not v.prefers_a(30, 3.0) and not v.prefers_b(30, 3.0)


def _lab_ab_closed_form(rgb: np.ndarray) -> np.ndarray:
    """CIELAB a*b* of sRGB in [0, 255] by the CIE formulas (sRGB decoding, D65 white)."""
    c = rgb.astype(np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    M = np.array([[0.412453, 0.357580, 0.180423], [0.212671, 0.715160, 0.072169], [0.019334, 0.119193, 0.950227]])
    xyz = lin @ M.T / np.array([0.950456, 1.0, 1.088754])
    d = 6.0 / 29.0
    f = np.where(xyz > d**3, np.cbrt(xyz), xyz / (3 * d * d) + 4.0 / 29.0)
    return np.stack([500.0 * (f[..., 0] - f[..., 1]), 200.0 * (f[..., 1] - f[..., 2])], axis=-1)


def test_lab_chroma_matches_the_cie_formulas_and_the_table_warm_up_is_once_per_process():
    from uapose.core.pose import flips

    flips.warm_lab_tables()
    first = flips._lab_tables
    flips.warm_lab_tables()
    assert flips._lab_tables is first  # one thread per process, not one per estimator
    rgb = np.random.default_rng(0).integers(0, 256, size=(16, 16, 3)).astype(np.float32)
    ab = flips._lab_ab(rgb, blur=0.0)
    assert ab.shape == (16, 16, 2)
    assert not first.is_alive()
    np.testing.assert_allclose(ab, _lab_ab_closed_form(rgb), atol=0.5)
