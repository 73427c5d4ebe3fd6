"""The online loop's rules, on hand-made data and stand-in pose engines / builders.

The pool, trigger and samplers are checked against rules worked out by hand (which frame must
join, which frame reveals the unseen side); the runner is driven with a scripted estimator (poses
and seen IoU chosen per frame) so each ablation flag's effect can be predicted exactly.
"""

import csv
import json
import math
import time

import numpy as np
import pytest

from uapose.core.mesh import ObjectMesh
from uapose.core.online import (MemoryPool, OnlineRunner, OnlineSettings, admission, completion_due,
                                geodesic_sample, greedy_unseen_cover, uncertainty_aware_sample, variant_settings,
                                visible_faces)
from uapose.core.online.pool import PoolEntry
from uapose.core.se3 import make_transform, so3_exp
from uapose.core.sequence import Frame, write_K, write_frame


def rot_y(deg: float) -> np.ndarray:
    return so3_exp(np.array([0.0, math.radians(deg), 0.0]))


def pose_y(deg: float, z: float = 0.5) -> np.ndarray:
    return make_transform(rot_y(deg), np.array([0.0, 0.0, z]))


# ------------------------------------------------------------------------------------ pool rules


def test_admission_rules():
    P0 = pose_y(0)
    assert admission(0, None, P0, 0.9, 10, 0.5, 30) == (True, "first")
    # A first frame that fails T_conf waits (its registration was not trusted) unless its pose is exact.
    assert admission(0, None, P0, 0.3, 10, 0.5, 30) == (False, "low_confidence")
    assert admission(0, None, P0, 0.3, 10, 0.5, 30, trusted=True) == (True, "first")
    assert admission(0, None, P0, 0.3, 10, 0.5, 30, use_filter=False) == (True, "first")
    assert admission(1, P0, pose_y(9.9), 0.9, 10, 0.5, 30) == (False, "close_view")
    assert admission(1, P0, pose_y(10.5), 0.9, 10, 0.5, 30) == (True, "added")
    assert admission(1, P0, pose_y(30), 0.5, 10, 0.5, 30) == (False, "low_confidence")  # needs > T_conf
    assert admission(1, P0, pose_y(30), float("nan"), 10, 0.5, 30) == (False, "low_confidence")
    assert admission(1, P0, pose_y(30), 0.1, 10, 0.5, 30, use_filter=False) == (True, "added")
    assert admission(30, P0, pose_y(30), 0.9, 10, 0.5, 30) == (False, "full")
    bad = pose_y(30)
    bad[0, 3] = np.nan
    assert admission(1, P0, bad, 0.9, 10, 0.5, 30) == (False, "no_pose")


def test_pool_compares_with_last_added_not_last_offered():
    pool = MemoryPool(t_geo_deg=10, t_conf=0.5, pool_max=30)
    def frame(deg):
        return Frame(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32), np.eye(3), None, pose_y(deg))
    # 0 joins; 6 and 9 are within 10 deg of 0; 12 is 12 deg from 0 (the last added) and joins although
    # it is only 3 deg from the last frame offered; 21 is 9 deg from 12 and stays out.
    got = [pool.offer(i, frame(d), 0.9)[0] for i, d in enumerate([0, 6, 9, 12, 21, 23])]
    assert got == [True, False, False, True, False, True]
    assert [e.index for e in pool.entries] == [0, 3, 5]


def test_pool_max():
    pool = MemoryPool(t_geo_deg=10, t_conf=0.5, pool_max=3)
    for i in range(6):
        pool.offer(i, Frame(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32), np.eye(3), None,
                            pose_y(20 * i)), 0.9)
    assert [e.index for e in pool.entries] == [0, 1, 2]


def test_full_pool_replaces_the_most_redundant_view():
    pool = MemoryPool(t_geo_deg=10, t_conf=0.5, pool_max=3, when_full="replace")
    def offer(i, deg, iou=0.9):
        return pool.offer(i, Frame(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32), np.eye(3), None,
                                   pose_y(deg)), iou)
    assert [offer(i, d)[0] for i, d in enumerate([0, 20, 32])] == [True, True, True]  # full
    # 60 deg: entries 20 and 32 are 12 deg apart (the closest pair; the first frame is never replaced);
    # 60 lies 28 deg from 32 and 60 from 0 (> 12): it replaces 20, the first of the pair
    assert offer(3, 60) == (True, "replaced")
    assert [e.index for e in pool.entries] == [0, 2, 3] and pool.n_added == 4 and pool.n_replaced == 1
    assert offer(4, 65) == (False, "full")                 # within T_geo of the last added: not novel
    assert offer(5, 90, iou=0.3) == (False, "full")        # not confident
    # 75: pool {0, 32, 60}, closest pair 32/60 (28 deg): 75 would lie 15 deg from 60 (< 28): no gain
    assert offer(6, 75) == (False, "full")
    assert offer(7, 110) == (True, "replaced")             # 50 deg from 60 > 28: replaces 32
    assert [e.index for e in pool.entries] == [0, 3, 7]
    keep = MemoryPool(t_geo_deg=10, t_conf=0.5, pool_max=3, when_full="keep")
    for i, d in enumerate([0, 20, 32, 60, 110]):
        keep.offer(i, Frame(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32), np.eye(3), None, pose_y(d)), 0.9)
    assert [e.index for e in keep.entries] == [0, 1, 2]


def test_long_sequence_keeps_completing_with_a_full_pool(tmp_path):
    # 12 frames 12 deg apart, every frame below T_complete: with a pool of 3 that keeps its frames, nothing
    # new joins after frame 2 and rebuilds stop; replacing keeps new views coming, so rebuilds go on.
    ious = [0.6] * 12
    n, last = {}, {}
    for policy in ("keep", "replace"):
        runner, builder = _runner(tmp_path, DEGS, ious, OnlineSettings(pool_max=3, pool_full=policy), name=policy)
        s = runner.run(progress=False)
        n[policy], last[policy] = s["n_rebuild"], s["rebuilds"][-1]["trigger_frame"]
    assert n["keep"] == 3 and last["keep"] == 2  # frames 0, 1, 2 fill the pool; then nothing is new
    # replacing: a newcomer 24+ deg past the pool's closest pair (12 deg) joins every few frames, to the end
    assert n["replace"] >= 6 and last["replace"] >= 9


# ------------------------------------------------------------------------------------ trigger


def test_trigger():
    full = OnlineSettings()
    assert completion_due(full, 0.69, joined=False, n_new=1)
    assert not completion_due(full, 0.70, joined=True, n_new=1)  # below T_complete only
    assert completion_due(full, float("nan"), joined=False, n_new=1)
    assert not completion_due(full, 0.3, joined=False, n_new=0)  # nothing new to build from
    assert not completion_due(full, 0.3, joined=False, n_new=1, frame_ok=False)
    assert not completion_due(full, 0.3, joined=False, n_new=1, pending=True)
    every = variant_settings("complete_every_insert")
    assert completion_due(every, 0.95, joined=True, n_new=1)
    assert not completion_due(every, 0.1, joined=False, n_new=1)
    for v in ("baseline", "no_completion"):
        assert not completion_due(variant_settings(v), 0.1, joined=True, n_new=5)


# ------------------------------------------------------------------------------------ samplers


def test_greedy_cover_hand_made():
    # 8 faces; faces 0-1 seen, 2-7 unseen with areas 1..; frame visibility by hand.
    unseen = np.array([0, 0, 1, 1, 1, 1, 1, 1], bool)
    area = np.array([5, 5, 1, 1, 1, 1, 2, 2], float)
    visible = [np.array([0, 1]),        # first
               np.array([2, 3]),        # reveals 2
               np.array([0, 6, 7]),     # reveals 4 (the most)
               np.array([6, 7, 4]),     # reveals 5, but 6, 7 are covered once frame 2 is in: then 1
               np.array([4, 5]),        # reveals 2
               np.array([1])]           # latest
    poses = np.stack([pose_y(10 * i) for i in range(6)])
    assert greedy_unseen_cover(visible, unseen, area, 3, poses) == [0, 3, 5]  # 5 > 4 at first
    # after 3 (covers 4, 6, 7): frame 1 reveals 2 new, frame 4 only face 5 (1), frame 2 nothing
    assert greedy_unseen_cover(visible, unseen, area, 4, poses) == [0, 1, 3, 5]
    assert greedy_unseen_cover(visible, unseen, area, 6, poses) == list(range(6))
    assert greedy_unseen_cover(visible[:3], unseen, area, 12, poses[:3]) == [0, 1, 2]  # |P| <= K: all


def test_greedy_cover_fills_by_rotation_when_nothing_new():
    unseen = np.zeros(4, bool)  # the model is fully seen: every gain is 0
    visible = [np.array([0])] * 5
    poses = np.stack([pose_y(d) for d in (0, 10, 80, 20, 40)])
    # selected 0 deg and 40 deg; farthest from both: 80 deg (40 away) vs 20 (20), 10 (10)
    assert greedy_unseen_cover(visible, unseen, np.ones(4), 3, poses) == [0, 2, 4]


def test_geodesic_sample():
    poses = np.stack([pose_y(d) for d in (0, 5, 90, 45, 180, 100)])
    # first 0, latest 100; then 180 (80 from 100), then 45 (45 from 0 / 55 from 100)
    assert geodesic_sample(poses, 4) == [0, 3, 4, 5]
    assert geodesic_sample(poses, 10) == list(range(6))


def _half_unseen_sphere() -> ObjectMesh:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    v = np.asarray(s.vertices)
    return ObjectMesh(v, np.asarray(s.faces), uncertainty=(v[:, 0] > 0.01).astype(np.float32))  # +x side unseen


def _view_from(direction_deg: float, K: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Pose looking at the sphere from azimuth ``direction_deg`` about y (0 = from -z... see below), and a full mask."""
    # Camera on the object's -z axis at R = I; rotating the object by -a about y shows the side at azimuth a.
    T = pose_y(-direction_deg, z=0.4)
    return T, np.ones((size, size), bool)


def test_uncertainty_sampler_prefers_frame_revealing_unseen_side():
    mesh = _half_unseen_sphere()
    size = 64
    K = np.array([[80.0, 0, (size - 1) / 2], [0, 80.0, (size - 1) / 2], [0, 0, 1]])
    # The camera looks along +z at the object; object point x maps to R x + t. With R = rot_y(-a), the
    # object direction facing the camera (-z in the camera) is rot_y(a) @ (0, 0, -1).
    # a = +90 deg -> faces (-1, 0, 0) (seen side); a = -90 deg -> faces (+1, 0, 0) (the unseen side).
    azimuths = [0, 90, -90, -45, 30]  # first, seen side, unseen side, partly unseen side, latest
    entries = []
    for i, a in enumerate(azimuths):
        T, m = _view_from(a, K, size)
        entries.append(PoolEntry(i, Frame(np.zeros((size, size, 3), np.uint8), np.zeros((size, size), np.float32),
                                          K, m, T), 0.9))
    faces_unseen = mesh.uncertainty[mesh.faces].mean(1) >= 0.5
    vis = visible_faces(mesh, K, np.stack([e.pose for e in entries]), [e.frame.mask for e in entries])
    # independent check of the renders: the unseen-side view sees mostly unseen faces, the seen-side view few
    assert faces_unseen[vis[2]].mean() > 0.8 and faces_unseen[vis[1]].mean() < 0.2
    assert uncertainty_aware_sample(mesh, entries, 3) == [0, 2, 4]
    # A mask that hides the object in the unseen-side frame (an occluder) makes it reveal nothing;
    # then the frame that sees part of the unseen side wins.
    entries[2].frame.mask = np.zeros((size, size), bool)
    entries[2].frame.mask[:2, :2] = True
    assert uncertainty_aware_sample(mesh, entries, 3) == [0, 3, 4]


# ------------------------------------------------------------------------------------ runner with stand-ins


SIZE = 24


def _tiny_sequence(root, degs, with_refs=True):
    K = np.array([[30.0, 0, (SIZE - 1) / 2], [0, 30.0, (SIZE - 1) / 2], [0, 0, 1]])
    mask = np.zeros((SIZE, SIZE), bool)
    mask[6:18, 6:18] = True
    depth = np.where(mask, 0.5, 0).astype(np.float32)
    rgb = np.full((SIZE, SIZE, 3), 100, np.uint8)
    root.mkdir(parents=True, exist_ok=True)
    write_K(root / "cam_K.txt", K)
    for i, d in enumerate(degs):
        write_frame(root, f"{i:06d}", Frame(rgb, depth, K, mask, pose_y(d)))
    if with_refs:
        (root / "refs").mkdir()
        write_K(root / "refs" / "cam_K.txt", K)
        for i, d in enumerate((0, 40)):
            write_frame(root / "refs", f"{i:06d}", Frame(rgb, depth, K, mask, pose_y(d)), pose_dir="poses")
    return root


class ScriptedEstimator:
    """Returns the scripted pose (the sequence's true rotation; the runner never reads ground truth) and a
    scripted seen IoU per frame (by frame name)."""

    instances: list = []

    def __init__(self, mesh, pose_settings, ious, degs=None):
        self.mesh, self.pose_settings, self.ious = mesh, pose_settings, ious
        self.degs = degs if degs is not None else DEGS
        self.calls: list = []
        self.models = [mesh]
        ScriptedEstimator.instances.append(self)

    def _result(self, frame):
        from types import SimpleNamespace

        assert frame.pose is None  # ground truth is for eval only
        return SimpleNamespace(pose=pose_y(self.degs[int(frame.name)]), score=1.0, seen_iou=self.ious[int(frame.name)],
                               uncertainty_rate=0.1, low_confidence=False, status="ok")

    def register(self, frame):
        self.calls.append(("register", int(frame.name)))
        return self._result(frame)

    def track(self, frame, prev):
        self.calls.append(("track", int(frame.name)))
        return self._result(frame)

    def set_model(self, mesh):
        self.models.append(mesh)

    def set_keypoint_views(self, views):
        self.keypoint_views = [(v.name, v.pose.copy()) for v in views]


class RecordingBuilder:
    def __init__(self, sleep=0.0):
        self.calls: list[list] = []
        self.sleep = sleep

    def __call__(self, views, progress=None):
        self.calls.append([(v.name, v.pose.copy()) for v in views])
        for k in range(5):
            if progress:
                progress(k / 5)
            time.sleep(self.sleep / 5)
        return _half_unseen_sphere()


def _runner(tmp_path, degs, ious, settings, builder=None, name="run", **kw):
    seq = tmp_path / "seq"
    if not seq.exists():
        _tiny_sequence(seq, degs)
    builder = builder or RecordingBuilder()
    runner = OnlineRunner(seq, tmp_path / name, settings,
                          pose_settings=__import__("uapose.core.pose.settings", fromlist=["PoseSettings"]).PoseSettings(),
                          builder=builder, estimator_factory=lambda m, ps: ScriptedEstimator(m, ps, ious, degs), **kw)
    return runner, builder


# 12 frames rotating 12 deg per frame (every frame is > T_geo from the previous one)
DEGS = [12 * i for i in range(12)]
# seen IoU: high, with two dips below T_complete (0.6 at frames 4, 8) and one below T_conf (0.3 at 6)
IOUS = [0.9, 0.9, 0.9, 0.9, 0.6, 0.9, 0.3, 0.9, 0.6, 0.9, 0.9, 0.9]


def _rows(run_dir):
    with open(run_dir / "frames.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_results_written_frame_by_frame(tmp_path):
    runner, _ = _runner(tmp_path, DEGS, IOUS, OnlineSettings())
    for k in range(1, 4):
        runner.step()
        assert len(list((tmp_path / "run" / "poses").glob("*.txt"))) == k
        rows = _rows(tmp_path / "run")
        assert len(rows) == k and int(rows[-1]["frame"]) == k - 1
        np.testing.assert_allclose(np.loadtxt(tmp_path / "run" / "poses" / f"{k - 1:06d}.txt"), pose_y(DEGS[k - 1]),
                                   atol=1e-9)
    assert (tmp_path / "run" / "summary.json").is_file()  # written at the start already
    assert not (tmp_path / "run" / "model" / "final.ply").exists()
    summary = runner.close()  # a cancel after 3 frames
    assert summary["status"] == "interrupted" and summary["n_frames"] == 3 and not summary["complete"]
    assert (tmp_path / "run" / "model" / "final.ply").is_file()
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "interrupted"
    runner.close()  # twice is fine
    with pytest.raises(RuntimeError):
        runner.step()


def test_full_method_pool_and_trigger(tmp_path):
    runner, builder = _runner(tmp_path, DEGS, IOUS, OnlineSettings(k_views=12))
    s = runner.run(progress=False)
    rows = _rows(tmp_path / "run")
    # pool: every frame except 6 (seen IoU 0.3 <= T_conf); 7 is 24 deg from 5 and joins
    assert s["pool"] == [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11]
    assert [int(r["in_pool"]) for r in rows] == [1, 1, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1]
    # trigger at 4 (0.6), 6 (0.3: below T_complete though not pooled; frame 5 is new) and 8 (0.6)
    assert [int(r["rebuilt"]) for r in rows] == [0, 0, 0, 0, 1, 0, 1, 0, 1, 0, 0, 0]
    assert s["n_rebuild"] == 3
    # each rebuild: the two references then the pool frames so far (|P| <= K), with estimated poses
    assert [v[0] for v in builder.calls[1]] == ["000000", "000001", "000000", "000001", "000002", "000003", "000004"]
    np.testing.assert_allclose(builder.calls[1][3][1], pose_y(12), atol=1e-9)
    assert [v[0] for v in builder.calls[3]][2:] == ["000000", "000001", "000002", "000003", "000004", "000005",
                                                    "000007", "000008"]
    est = ScriptedEstimator.instances[-1]
    assert est.calls[0] == ("register", 0) and all(c[0] == "track" for c in est.calls[1:])
    assert len(est.models) == 4  # initial + 3 rebuilds handed to the pose engine
    assert (tmp_path / "run" / "model" / "rebuild_003_frame000008.ply").is_file()


def test_keypoint_views_are_the_references_then_the_pool(tmp_path):
    """The pose engine matches keypoints against the posed references and, in the full method, the pool's
    frames at their estimated poses; the baseline has no pool, only the references."""
    runner, _ = _runner(tmp_path, DEGS, IOUS, OnlineSettings(), name="full")
    runner.run(progress=False)
    est = ScriptedEstimator.instances[-1]
    names = [v[0] for v in est.keypoint_views]
    assert names[:2] == ["000000", "000001"]  # refs/ (its own names)
    assert names[2:] == ["000000", "000001", "000002", "000003", "000004", "000005", "000007", "000008", "000009",
                         "000010", "000011"]  # the final pool
    np.testing.assert_allclose(est.keypoint_views[1][1], pose_y(40), atol=1e-9)  # a reference's own pose
    np.testing.assert_allclose(est.keypoint_views[5][1], pose_y(DEGS[3]), atol=1e-9)  # an estimate
    runner, _ = _runner(tmp_path, DEGS, IOUS, variant_settings("baseline"), name="baseline")
    runner.run(progress=False)
    assert [v[0] for v in ScriptedEstimator.instances[-1].keypoint_views] == ["000000", "000001"]


def test_relocalized_and_anchored_frames_are_in_frames_csv_and_the_summary(tmp_path, monkeypatch):
    """What the pose engine says of a frame (a fresh registration or keypoint matches replaced the tracked pose)
    reaches its frames.csv row and the summary's frame lists."""
    scripted = ScriptedEstimator._result

    def flagged(self, frame):
        r = scripted(self, frame)
        r.relocalized, r.anchored = int(frame.name) in (4, 9), int(frame.name) == 6
        return r

    monkeypatch.setattr(ScriptedEstimator, "_result", flagged)
    runner, _ = _runner(tmp_path, DEGS, IOUS, OnlineSettings())
    s = runner.run(progress=False)
    rows = _rows(tmp_path / "run")
    assert [int(r["frame"]) for r in rows if r["relocalized"] == "1"] == [4, 9] == s["relocalized_frames"]
    assert [int(r["frame"]) for r in rows if r["anchored"] == "1"] == [6] == s["anchored_frames"]


def test_ablation_flags(tmp_path):
    n_rebuild, pools = {}, {}
    for v in ("full", "baseline", "no_completion", "complete_every_insert", "no_pool_filter"):
        runner, builder = _runner(tmp_path, DEGS, IOUS, variant_settings(v), name=v)
        s = runner.run(progress=False)
        n_rebuild[v], pools[v] = s["n_rebuild"], s["pool"]
        est = ScriptedEstimator.instances[-1]
        filt = (est.pose_settings.t_u, est.pose_settings.t_s)
        assert filt == ((1.0, 0.0) if v == "baseline" else (0.5, 0.5)), v  # baseline: no uncertainty filter
        assert len(builder.calls) == 1 + n_rebuild[v]  # the initial model + each rebuild
    assert n_rebuild["baseline"] == 0 and pools["baseline"] == []
    assert n_rebuild["no_completion"] == 0 and pools["no_completion"] == pools["full"]
    # every insertion, frame 0's included (the references' model has not seen it)
    assert n_rebuild["complete_every_insert"] == len(pools["full"])
    assert n_rebuild["complete_every_insert"] > n_rebuild["full"]
    assert pools["no_pool_filter"] == list(range(12))  # frame 6 (seen IoU 0.3) joins without the filter


def test_geodesic_vs_uncertainty_sampling(tmp_path):
    # A pool bigger than K = 3, one trigger at the last frame. The model (a sphere whose +x half is
    # unseen) is seen from azimuth a at pose rot_y(-a) (see the sampler test): frame 3 at -90 deg
    # faces the unseen side; geodesic sampling picks the rotation farthest from 0 and 20 instead (frame 2).
    degs = [0, -30, 160, 90, 20]
    ious = [0.9, 0.9, 0.9, 0.9, 0.6]
    # frame poses are rot_y(deg); azimuth = -deg
    picks = {}
    for v in ("full", "geodesic_sampling"):
        runner, builder = _runner(tmp_path, degs, ious, variant_settings(v, k_views=3, min_new_frames=5), name=v)
        runner.run(progress=False)
        assert len(builder.calls) == 2
        picks[v] = [n for n, _ in builder.calls[1][2:]]
    assert picks["geodesic_sampling"] == ["000000", "000002", "000004"]
    assert picks["full"] == ["000000", "000003", "000004"]


def test_first_frame_start_defines_object_frame(tmp_path):
    seq = _tiny_sequence(tmp_path / "seq", DEGS[:4], with_refs=False)
    builder = RecordingBuilder()
    runner = OnlineRunner(seq, tmp_path / "run", OnlineSettings(start="first_frame"),
                          pose_settings=__import__("uapose.core.pose.settings", fromlist=["PoseSettings"]).PoseSettings(),
                          builder=builder, estimator_factory=lambda m, ps: ScriptedEstimator(m, ps, IOUS))
    s = runner.run(progress=False)
    T0 = np.loadtxt(tmp_path / "run" / "poses" / "000000.txt")
    # identity rotation, origin at the median masked point: (0, 0, 0.5) back-projected at the image centre
    np.testing.assert_allclose(T0, make_transform(np.eye(3), np.array([0.0, 0.0, 0.5])), atol=1e-6)
    assert [v[0] for v in builder.calls[0]] == ["000000"]  # the initial model is frame 0 alone
    np.testing.assert_allclose(builder.calls[0][0][1], T0)
    assert s["start"] == "first_frame" and s["n_rebuild"] == 0  # frame 0 is in the model: nothing new


def test_background_rebuild(tmp_path):
    ious = [0.9, 0.9, 0.6] + [0.9] * 9
    runner, builder = _runner(tmp_path, DEGS, ious, OnlineSettings(background_rebuild=True),
                              builder=RecordingBuilder(sleep=0.0))
    runner.prepare()
    builder.sleep = 0.3  # rebuilds are slow, tracking is not
    recs = []
    while (r := runner.step()) is not None:
        recs.append(r)
        time.sleep(0.1)
    runner.close()
    trig = [r.index for r in recs if r.triggered]
    applied = [r.index for r in recs if r.rebuilt]
    assert trig == [2] and len(applied) == 1 and applied[0] > 2  # swapped in later; frames went on meanwhile
    assert recs[2].rebuild_ms == 0.0 and runner.n_rebuild == 1


def test_close_cancels_background_rebuild(tmp_path):
    runner, builder = _runner(tmp_path, DEGS, [0.6] * 12, OnlineSettings(background_rebuild=True))
    runner.prepare()
    builder.sleep = 5.0
    for _ in range(3):
        runner.step()
    t = time.perf_counter()
    s = runner.close()
    assert time.perf_counter() - t < 2.5  # stopped at its next progress report, not after 5 s
    assert s["status"] == "interrupted" and s["n_rebuild"] == 0
