"""Peers a user would try instead of UA-Pose, built on Open3D's public API (the optional extra ``uapose[peers]``).

- ``o3d_model`` (model-based, given the full scan ``SEQ/model/``): frame 0 registered globally (FPFH features +
  RANSAC, then point-to-plane ICP), every later frame tracked by point-to-plane ICP from the previous pose, and
  registered globally again when the ICP fitness falls below :attr:`PeerSettings.refit_fitness`.
- ``o3d_tsdf`` (model-free, from the 2 posed references like UA-Pose): the references' masked RGB-D fused into a
  TSDF volume (Open3D's ScalableTSDFVolume), its mesh tracked as above; the mesh is the run's final model (CD).

Both write a RUN folder (SPEC section 9: ``poses/``, ``frames.csv``, ``summary.json``, ``model/final.ply`` for the
TSDF peer), so ``uapose eval`` and the bench score them like our runs. Frames without a mask file use the depth
points within the model's radius (x 1.3) of the previous position. Written for this project; no code from
FoundationPose or BundleSDF.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PEER_NAMES = ("o3d_model", "o3d_tsdf")
PEER_VERSION = 2
"""Bumped when the peers compute something else (part of the bench's task keys): 2 = robust TSDF bounds."""


@dataclass
class PeerSettings:
    """Settings of the Open3D peers (the defaults are what the bench runs)."""

    voxel: float = field(default=0.005, metadata={"help": "voxel size (m) of the downsampled clouds"})
    fpfh_radius: float = field(default=5.0, metadata={"help": "FPFH feature radius, in voxels"})
    ransac_iterations: int = field(default=100000, metadata={"help": "RANSAC iterations of the global registration"})
    icp_coarse: float = field(default=0.02, metadata={"help": "first ICP pass: largest correspondence distance (m)"})
    icp_fine: float = field(default=0.0075, metadata={"help": "second ICP pass: largest correspondence distance (m)"})
    refit_fitness: float = field(default=0.3, metadata={
        "help": "register globally again when the tracking ICP's fitness (matched fraction of the frame's points) is below this"})
    tsdf_voxel: float = field(default=0.002, metadata={"help": "TSDF voxel size (m) of the model-free peer"})
    tsdf_trunc: float = field(default=0.01, metadata={"help": "TSDF truncation distance (m)"})
    model_points: int = field(default=20000, metadata={"help": "points sampled from the model mesh before downsampling"})
    seed: int = field(default=0, metadata={"help": "Open3D's random seed (RANSAC, sampling)"})


def _o3d():
    try:
        import open3d as o3d
    except ImportError as e:  # pragma: no cover - depends on the extra
        from .errors import UserError

        raise UserError(f"the Open3D peers need open3d: pip install 'uapose[peers]' (and the system's libusb) ({e})") from None
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # RANSAC's fallback warnings would drown the progress bar
    return o3d


def _cloud(points: np.ndarray, s: PeerSettings, normals: np.ndarray | None = None):
    o3d = _o3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    pcd = pcd.voxel_down_sample(s.voxel)
    if normals is None:
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * s.voxel, max_nn=30))
    return pcd


def _fpfh(pcd, s: PeerSettings):
    o3d = _o3d()
    return o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=s.fpfh_radius * s.voxel, max_nn=100))


def frame_points(depth: np.ndarray, K: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points of the pixels in ``keep`` with a depth reading."""
    v, u = np.nonzero(keep & (depth > 0))
    z = depth[v, u].astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)


class Open3DTracker:
    """Global registration + point-to-plane ICP tracking of one model (points with normals, object frame)."""

    def __init__(self, model_points: np.ndarray, model_normals: np.ndarray, settings: PeerSettings) -> None:
        self.s = settings
        self.model = _cloud(model_points, settings, model_normals)
        self.model_fpfh = _fpfh(self.model, settings)
        self.radius = float(np.linalg.norm(model_points - model_points.mean(0), axis=1).max())
        self.centre = model_points.mean(0)

    def register(self, pts: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Global registration of the frame points: (object-to-camera pose, fitness, inlier RMSE)."""
        o3d = _o3d()
        reg = o3d.pipelines.registration
        src = _cloud(pts, self.s)
        d = 1.5 * self.s.voxel
        ransac = reg.registration_ransac_based_on_feature_matching(
            src, self.model, _fpfh(src, self.s), self.model_fpfh, True, d,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(d)],
            reg.RANSACConvergenceCriteria(self.s.ransac_iterations, 0.999))
        return self._refine(src, ransac.transformation)

    def track(self, pts: np.ndarray, previous: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Point-to-plane ICP from the previous object-to-camera pose."""
        return self._refine(_cloud(pts, self.s), np.linalg.inv(previous))

    def _refine(self, src, cam_to_obj: np.ndarray) -> tuple[np.ndarray, float, float]:
        o3d = _o3d()
        reg = o3d.pipelines.registration
        T = np.asarray(cam_to_obj, np.float64)
        res = None
        for dist in (self.s.icp_coarse, self.s.icp_fine):
            res = reg.registration_icp(src, self.model, dist, T, reg.TransformationEstimationPointToPlane(),
                                       reg.ICPConvergenceCriteria(max_iteration=30))
            T = np.asarray(res.transformation)
        return np.linalg.inv(T), float(res.fitness), float(res.inlier_rmse)


def tsdf_model(refs, settings: PeerSettings):
    """Open3D TSDF fusion of the posed references' masked RGB-D, in the object frame: an Open3D triangle mesh.

    A UniformTSDFVolume over the cube that holds the references' object points (Open3D 0.20's ScalableTSDFVolume
    extracted nothing from the same images here).
    """
    o3d = _o3d()
    views, pts = [], []
    for i in range(len(refs)):
        f = refs[i]
        depth = np.where(f.mask, f.depth, 0).astype(np.float32)
        cam = frame_points(depth, f.K, f.mask)
        T = np.asarray(f.pose, np.float64)
        pts.append((cam - T[:3, 3]) @ T[:3, :3])  # camera -> object frame
        views.append((f, depth, T))
    pts = np.concatenate(pts)
    # Robust bounds: mask edges carry depth from the background (flying pixels) that would blow the cube up.
    lo, hi = np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)
    pad = 0.1 * (hi - lo) + 2 * settings.tsdf_trunc
    lo, hi = lo - pad, hi + pad
    length = float((hi - lo).max())
    vol = o3d.pipelines.integration.UniformTSDFVolume(
        length=length, resolution=int(np.ceil(length / settings.tsdf_voxel)), sdf_trunc=settings.tsdf_trunc,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8, origin=lo.reshape(3, 1))
    for f, depth, T in views:
        h, w = depth.shape
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(f.rgb)), o3d.geometry.Image(np.ascontiguousarray(depth)),
            depth_scale=1.0, depth_trunc=10.0, convert_rgb_to_intensity=False)
        K = f.K
        intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        vol.integrate(rgbd, intr, T)  # extrinsic: object (world) -> camera
    mesh = vol.extract_triangle_mesh()
    mesh.compute_vertex_normals()
    return mesh


def _mesh_samples(mesh, settings: PeerSettings) -> tuple[np.ndarray, np.ndarray]:
    mesh.compute_triangle_normals()
    pcd = mesh.sample_points_uniformly(number_of_points=settings.model_points, use_triangle_normal=True)
    return np.asarray(pcd.points), np.asarray(pcd.normals)


def run_peer(name: str, seq_dir: str | Path, run_dir: str | Path, settings: PeerSettings | None = None,
             max_frames: int = 0) -> dict:
    """Run one peer over a sequence into ``run_dir`` (replaced if it holds a previous run); returns its summary.

    ``max_frames``: only the first N frames (0 = all).
    """
    from .datasets import open_sequence
    from .io_utils import atomic_write_json
    from .online.loop import _read_frame
    from .run_folder import claim_run_dir, sequence_fingerprint
    from .sequence import SequenceError, write_pose

    if name not in PEER_NAMES:
        raise ValueError(f"peer: expected one of {PEER_NAMES}, got {name!r}")
    s = settings or PeerSettings()
    o3d = _o3d()
    o3d.utility.random.seed(s.seed)
    seq = open_sequence(seq_dir)
    run_dir = Path(run_dir)
    claim_run_dir(run_dir, seq.root, "overwrite")
    t_start = time.perf_counter()
    if name == "o3d_model":
        if seq.model_path is None:
            raise SequenceError(f"{seq.root / 'model'}: missing (the model-based peer tracks the full scan)")
        mesh = o3d.io.read_triangle_mesh(str(seq.model_path))
        final = None
    else:
        if seq.refs is None:
            raise SequenceError(f"{seq.root / 'refs'}: missing (the TSDF peer fuses the posed references)")
        mesh = final = tsdf_model(seq.refs, s)
        if len(mesh.triangles) == 0:
            raise SequenceError(f"{seq.root / 'refs'}: the TSDF fusion of the references is empty")
    build_s = time.perf_counter() - t_start
    tracker = Open3DTracker(*_mesh_samples(mesh, s), s)
    (run_dir / "poses").mkdir(parents=True, exist_ok=True)
    if final is not None:
        (run_dir / "model").mkdir(exist_ok=True)
        o3d.io.write_triangle_mesh(str(run_dir / "model" / "final.ply"), final)
    rows, prev, first_frame_unix = [], None, time.time()
    n = len(seq) if max_frames <= 0 else min(max_frames, len(seq))
    with open(run_dir / "frames.csv", "w", newline="") as fh:
        cols = ["frame", "name", "status", "fitness", "inlier_rmse_m", "registered", "ms"]
        out = csv.DictWriter(fh, fieldnames=cols)
        out.writeheader()
        for i in range(n):
            t = time.perf_counter()
            f = _read_frame(seq, i)
            if f.mask is not None:
                keep = f.mask
            elif prev is not None:  # no mask file: the depth points near the previous position
                c = prev[:3, :3] @ tracker.centre + prev[:3, 3]
                pts_all = frame_points(f.depth, f.K, np.ones_like(f.depth, bool))
                keep = None
                pts = pts_all[np.linalg.norm(pts_all - c, axis=1) < 1.3 * tracker.radius]
            else:
                keep = np.zeros_like(f.depth, bool)
            if keep is not None:
                pts = frame_points(f.depth, f.K, keep)
            status, registered, fit, rmse = "ok", 0, float("nan"), float("nan")
            if len(pts) < 30:
                status = "failed:too_few_points"
            elif prev is None:
                prev, fit, rmse = tracker.register(pts)
                registered = 1
            else:
                pose, fit, rmse = tracker.track(pts, prev)
                if fit < s.refit_fitness:
                    again = tracker.register(pts)
                    registered = 1
                    if again[1] > fit:
                        pose, fit, rmse = again
                prev = pose
            if prev is not None:
                write_pose(run_dir / "poses" / f"{f.name}.txt", prev)
            row = {"frame": i, "name": f.name, "status": status, "fitness": fit, "inlier_rmse_m": rmse,
                   "registered": registered, "ms": (time.perf_counter() - t) * 1000}
            out.writerow(row)
            fh.flush()
            rows.append(row)
    track_ms = [r["ms"] for r in rows[1:] if not r["registered"]]
    summary = {
        "seq": str(seq.root), "seq_format": getattr(seq, "format", "spec"), "seq_fingerprint": sequence_fingerprint(seq),
        "start": "model" if name == "o3d_model" else "refs", "variant": name, "peer": True, "status": "done",
        "complete": True, "error": None, "n_frames": len(rows), "n_frames_total": n, "n_frames_sequence": len(seq),
        "n_failed": sum(r["status"] != "ok" for r in rows), "n_rebuild": 0, "rebuilds": [],
        "n_registrations": sum(r["registered"] for r in rows), "settings": {"peer": s.__dict__},
        "timings": {"model_s": build_s, "register_ms": rows[0]["ms"] if rows else None,
                    "median_frame_ms": float(np.median(track_ms)) if track_ms else None,
                    "median_rebuild_s": None, "total_s": time.perf_counter() - t_start,
                    "first_frame_unix": first_frame_unix},
    }
    atomic_write_json(run_dir / "summary.json", summary)
    return summary
