"""Render-and-compare refinement against closed-form ray-cast frames (tests/test_pose_scenes.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_pose_scenes import BOX, CYL_H, TILTED, box_mesh, cylinder_mesh, make_frame, perturb, pose_at

from uapose.core.mesh import ObjectMesh
from uapose.core.pose import PoseSettings, RenderCompareRefiner
from uapose.core.se3 import geodesic_angle


def _errors(P: np.ndarray, T: np.ndarray, center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(degrees, metres) rotation and object-centre errors of poses (N, 4, 4) against ``T``."""
    rot = np.degrees(geodesic_angle(P, T[None]))
    c = P[:, :3, :3] @ center + P[:, :3, 3]
    return rot, np.linalg.norm(c - (T[:3, :3] @ center + T[:3, 3]), axis=1)


@pytest.fixture(scope="module")
def box_case():
    T = pose_at(TILTED, [0.01, -0.01, 0.5], [0, 0, 0])
    return box_mesh(), make_frame("box", T, background=0.9), T


def test_refine_converges_from_15_degrees_and_2_cm(box_case):
    mesh, frame, T = box_case
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(6, 3))
    shifts = rng.normal(size=(6, 3))
    shifts *= 0.02 / np.linalg.norm(shifts, axis=1, keepdims=True)
    start = np.stack([perturb(T, np.zeros(3), a, 15.0, s) for a, s in zip(axes, shifts)])
    rot0, tr0 = _errors(start, T, np.zeros(3))
    assert np.all(rot0 > 14.9) and np.allclose(tr0, 0.02)
    refined = RenderCompareRefiner(PoseSettings()).refine(mesh, frame, start, iterations=5)
    rot, tr = _errors(refined, T, np.zeros(3))
    assert np.all(rot < 2.0), rot
    assert np.all(tr < 0.002), tr


def test_refine_with_noisy_depth_stays_close(box_case):
    mesh, _, T = box_case
    frame = make_frame("box", T, background=0.9, noise=0.002, rng=np.random.default_rng(1))
    start = perturb(T, np.zeros(3), [0.3, 1.0, -0.2], 10.0, [0.01, -0.005, 0.01])[None]
    rot, tr = _errors(RenderCompareRefiner(PoseSettings()).refine(mesh, frame, start, 5), T, np.zeros(3))
    assert rot[0] < 2.0 and tr[0] < 0.003


def test_photometric_term_fixes_rotation_about_a_symmetry_axis():
    """A cylinder turned about its own axis looks the same in depth and silhouette: only texture
    can undo the turn. With the photometric term off the refiner must not (the geometry is blind)."""
    mesh = cylinder_mesh()
    center = np.array([0.0, 0.0, CYL_H / 2])
    T = pose_at(TILTED, [0.0, 0.01, 0.42], center)
    frame = make_frame("cylinder", T, background=0.9)
    axis_cam = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    start = np.stack([perturb(T, center, axis_cam, a, [0, 0, 0]) for a in (15.0, -15.0)])
    with_photo = RenderCompareRefiner(PoseSettings()).refine(mesh, frame, start, 5)
    rot, tr = _errors(with_photo, T, center)
    assert np.all(rot < 2.0), rot
    assert np.all(tr < 0.002), tr
    blind = RenderCompareRefiner(PoseSettings(w_photo=0.0)).refine(mesh, frame, start, 5)
    rot_blind, _ = _errors(blind, T, center)
    assert np.all(rot_blind > 10.0), rot_blind


def test_unseen_surface_counts_less_than_seen_surface(box_case):
    """A partial model's unseen side is a guess: here one visible face of the box bulges out by a
    2 cm dome and is marked unseen (u = 1). Fitting that dome to the flat observed face shifts the
    pose by about a centimetre; down-weighted (``w_unseen``), the seen faces keep it within 4 mm."""
    true, frame, T = box_case
    cam = -T[:3, :3].T @ T[:3, 3]  # camera centre in the object frame: the -x face is in view
    v = true.vertices.copy()
    face = v[:, 0] * np.sign(cam[0]) >= BOX[0] / 2 - 1e-9
    dome = 1 - ((v[:, 1] / (BOX[1] / 2)) ** 2 + (v[:, 2] / (BOX[2] / 2)) ** 2) / 2
    v[face, 0] += np.sign(cam[0]) * 0.02 * np.clip(dome[face], 0, 1)
    guessed = ObjectMesh(v, true.faces, true.colors, face.astype(np.float32))
    rng = np.random.default_rng(3)
    start = np.stack([perturb(T, np.zeros(3), rng.normal(size=3), 8.0, rng.normal(size=3) * 0.006) for _ in range(4)])
    _, tr_plain = _errors(RenderCompareRefiner(PoseSettings(w_unseen=1.0)).refine(guessed, frame, start, 5), T,
                          np.zeros(3))
    rot, tr = _errors(RenderCompareRefiner(PoseSettings(w_unseen=0.1)).refine(guessed, frame, start, 5), T,
                      np.zeros(3))
    assert np.all(tr_plain > 0.008), tr_plain  # the scene does test something
    assert np.all(tr < 0.004), tr
    assert np.all(rot < 2.0), rot


def test_unseen_outline_does_not_pull(box_case):
    """The unseen half of a partial model grown too big (twice as long: the sphere prior's bulge)
    sticks out of the observed silhouette. Taken as seen, its outline tilts the pose by over 5
    degrees; marked unseen, the seen half alone places the box."""
    true, frame, T = box_case
    v = true.vertices.copy()
    grown = v[:, 1] > 0
    v[grown, 1] *= 2.0
    rng = np.random.default_rng(3)
    start = np.stack([perturb(T, np.zeros(3), rng.normal(size=3), 8.0, rng.normal(size=3) * 0.006) for _ in range(4)])
    errors = {}
    for name, u in (("taken as seen", np.zeros(len(v), np.float32)), ("marked unseen", grown.astype(np.float32))):
        P = RenderCompareRefiner(PoseSettings()).refine(ObjectMesh(v, true.faces, true.colors, u), frame, start, 5)
        errors[name] = _errors(P, T, np.zeros(3))
    assert np.all(errors["taken as seen"][0] > 5.0), errors
    assert np.all(errors["marked unseen"][0] < 1.0) and np.all(errors["marked unseen"][1] < 0.001), errors


def test_refine_handles_hopeless_poses_without_nan(box_case):
    mesh, frame, T = box_case
    off_screen = T.copy()
    off_screen[:3, 3] += [2.0, 0.0, 0.0]
    behind = T.copy()
    behind[2, 3] = -0.5
    grazing = T.copy()
    grazing[2, 3] = 0.02  # the box straddles the camera plane
    far = T.copy()
    far[2, 3] = 50.0
    start = np.stack([off_screen, behind, grazing, far, T])
    out = RenderCompareRefiner(PoseSettings()).refine(mesh, frame, start, 3)
    assert out.shape == start.shape and np.all(np.isfinite(out))
    R = out[:, :3, :3]
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    rot, tr = _errors(out[-1:], T, np.zeros(3))  # the right pose stays right
    assert rot[0] < 0.5 and tr[0] < 0.001


def test_refine_rejects_malformed_poses(box_case):
    mesh, frame, T = box_case
    ref = RenderCompareRefiner(PoseSettings())
    with pytest.raises(ValueError, match="poses"):
        ref.refine(mesh, frame, np.zeros((2, 3, 4)), 1)
    bad = T.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        ref.refine(mesh, frame, bad[None], 1)


def test_zero_iterations_return_the_input(box_case):
    mesh, frame, T = box_case
    start = perturb(T, np.zeros(3), [1, 0, 0], 5.0, [0, 0, 0.01])[None]
    out = RenderCompareRefiner(PoseSettings()).refine(mesh, frame, start, 0)
    assert np.allclose(out, start, atol=1e-12)


def test_settings_validate_their_fields():
    with pytest.raises(ValueError, match="refine_size"):
        PoseSettings(refine_size=0)
    with pytest.raises(ValueError, match="depth_scale"):
        PoseSettings(depth_scale=-1.0)
    with pytest.raises(ValueError, match="w_unseen"):
        PoseSettings(w_unseen=1.5)
    helps = [f.metadata.get("help") for f in dataclasses.fields(PoseSettings)]
    assert all(helps), "every PoseSettings field needs a help text (it drives the CLI)"


def _edge_scene():
    """A 60 x 60 depth map: object (0.5 m) in columns 20-39, a hand in front (0.45 m) right of it from column 44
    with a 4-pixel dropout strip between (40-43), background (0.9 m) left of it after a 6-pixel dropout (14-19)."""
    d = np.zeros((60, 60), np.float32)
    d[:, 20:40] = 0.5
    d[:, 44:] = 0.45
    d[:, :14] = 0.9
    return d


def test_a_contour_point_is_pulled_only_to_the_objects_own_edge():
    """The silhouette term's test (``kernels._object_edge``) against the scene's known layout: beyond the
    mask's left boundary the first reading is the far background (the object's edge), beyond the right one the
    hand in front (an occluder's edge); dropout strips between are skipped, no reading at all counts as an edge."""
    from uapose.core.pose.kernels import _object_edge

    d = _edge_scene()
    # A model contour point 2 px inside the mask, 0.5 m deep; the signed distance grows outward (gradient / scale).
    left = _object_edge(22.0, 30.0, -2.0, -1.0 / 2.0, 0.0, 2.0, 0.5, d)    # outward = -u: dropout, then 0.9 m
    right = _object_edge(37.0, 30.0, -2.0, 1.0 / 2.0, 0.0, 2.0, 0.5, d)    # outward = +u: dropout, then 0.45 m
    assert left and not right
    none = d.copy()
    none[:, :20] = 0.0  # no reading within reach beyond the left edge
    assert _object_edge(22.0, 30.0, -2.0, -0.5, 0.0, 2.0, 0.5, none)
    assert _object_edge(22.0, 30.0, -2.0, 0.0, 0.0, 2.0, 0.5, d)  # no gradient: counts as the object's edge
