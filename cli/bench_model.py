"""``uapose bench-model [--json OUT]``: quality and build time of the hybrid object model.

For each object (default: the YCB mustard bottle and cracker box from the shared assets), on
Blender-rendered views (``render.views.render_views``, 640 x 480, exact depth and masks):

(a) **2 references from a narrow viewpoint range**: two neighbouring viewpoints of a 42-view
    icosphere (about 30 degrees apart) facing the object's broadest side from 20 degrees
    above. Reported: ``cd_seen_2refs_cm``, the Chamfer distance between the model's seen part
    (faces whose vertices all have u = 0) and the ground-truth surface those two views see
    (points within 3 mm of the views' depth, inside their masks; pred -> gt goes to the whole
    ground-truth surface, so a seen point is only penalised for being off the object);
    ``coverage_2refs``, the fraction of the ground-truth surface within 5 mm of the seen part
    (next to it ``visible_2refs``, the fraction the two views see at all: the upper bound).
(b) **16 views around** (a 16-view Fibonacci sphere): ``cd_all_16views_cm``, the Chamfer
    distance of the whole mesh to the ground-truth surface.

``build_s`` is the median total seconds of the builds (wall clock); the split into SDF
training, marching cubes, colours and uncertainty is printed per build, with the process CPU
seconds (on a loaded machine wall time overstates). ``--pictures DIR`` saves the coloured and
the uncertainty (red seen, grey unseen) renders of the first object's 2-reference model.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from ._settings import add_dataclass_arguments, dataclass_from_args

from ..core.assets import ycb_dir

_YCB = ycb_dir()
DEFAULT_OBJECTS = ("006_mustard_bottle", "003_cracker_box")
N_SURFACE = 30000
VISIBLE_TOL_M = 0.003
COVERAGE_TOL_M = 0.005


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core.model.settings import ModelSettings

    p.add_argument("--objects", nargs="+", default=list(DEFAULT_OBJECTS),
                   help="YCB object folders under shared/assets/ycb, or mesh files")
    p.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file (updated per object)")
    p.add_argument("--repeats", type=int, default=1, help="builds per case (the median time is reported)")
    p.add_argument("--width", type=int, default=640, help="view width in pixels")
    p.add_argument("--height", type=int, default=480, help="view height in pixels")
    p.add_argument("--cases", nargs="+", default=["2refs", "16views"], choices=["2refs", "16views"],
                   help="which builds to run")
    p.add_argument("--pictures", type=Path, default=None,
                   help="save model_color.png / model_uncertainty.png of the first object's 2-reference model here")
    p.add_argument("--save-models", type=Path, default=None, help="save every built model under this folder")
    add_dataclass_arguments(p, ModelSettings)


def _mesh_path(name: str) -> Path:
    p = Path(name)
    if p.is_file():
        return p
    cand = _YCB / name / f"{name}.obj"
    if not cand.is_file():
        from ..core.errors import UserError

        raise UserError(f"no mesh file {name!r} and no {cand}")
    return cand


def narrow_pair(views, extent: np.ndarray, elevation_deg: float = 20.0) -> list[int]:
    """Indices of two neighbouring viewpoints facing the broadest side from ``elevation_deg`` up."""
    centres = np.array([-(v.pose[:3, :3].T @ v.pose[:3, 3]) for v in views])
    dirs = centres - centres.mean(0)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    thin = int(np.argmin(extent[:2]))  # the broad side faces along the thinner horizontal axis
    target = np.zeros(3)
    target[thin] = -np.cos(np.radians(elevation_deg))
    target[2] = np.sin(np.radians(elevation_deg))
    first = int(np.argmax(dirs @ target))
    cos = dirs @ dirs[first]
    cos[first] = -2
    return [first, int(np.argmax(cos))]


def visible_points(points: np.ndarray, views, tol: float = VISIBLE_TOL_M) -> np.ndarray:
    """(M,) bool: ground-truth surface points that a view's depth map shows (inside its mask)."""
    seen = np.zeros(len(points), bool)
    for v in views:
        pc = points @ v.pose[:3, :3].T + v.pose[:3, 3]
        z = pc[:, 2]
        u = np.round(v.K[0, 0] * pc[:, 0] / z + v.K[0, 2]).astype(int)
        w = np.round(v.K[1, 1] * pc[:, 1] / z + v.K[1, 2]).astype(int)
        h, wd = v.depth.shape
        ok = (z > 0) & (u >= 0) & (u < wd) & (w >= 0) & (w < h)
        idx = np.flatnonzero(ok)
        d = v.depth[w[idx], u[idx]]
        m = v.mask[w[idx], u[idx]]
        seen[idx[m & (np.abs(d - z[idx]) < tol)]] = True
    return seen


def seen_surface_points(mesh, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points on the faces whose three vertices are seen (empty when none is)."""
    from ..core.metrics import sample_surface

    faces = mesh.faces[(mesh.uncertainty[mesh.faces] < 0.5).all(1)]
    if len(faces) == 0:
        return np.zeros((0, 3))
    return sample_surface(mesh.vertices, faces, n, seed)


def _split(stats: dict) -> str:
    return " ".join(f"{k[:-2]} {stats[k]:.1f}s" for k in ("normalize_s", "sdf_s", "mc_s", "colors_s", "uncertainty_s"))


def _pictures(model, folder: Path) -> list[Path]:
    """Coloured and uncertainty renders (red seen / grey unseen) from four viewpoints."""
    import cv2

    from ..core.mesh import ObjectMesh
    from ..core.raster import get_rasterizer
    from ..core.se3 import look_at_rotation, make_transform

    mesh = model.mesh
    # viewpoints: the first reference's side, its two flanks and the back, from slightly above
    c0 = -(model.views[0].pose[:3, :3].T @ model.views[0].pose[:3, 3]) - mesh.center
    az0 = np.arctan2(c0[1], c0[0])
    dirs = np.array([[np.cos(az0 + a), np.sin(az0 + a), 0.35] for a in np.radians([0, 90, 180, 270])])
    R = look_at_rotation(dirs)
    size, f = 360, 900.0
    dist = f * mesh.radius / (0.42 * size)
    T = make_transform(R, np.array([0.0, 0.0, dist]) - R @ mesh.center)
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    ras = get_rasterizer()
    out = ras.render(mesh, K, T, size, size, maps=("rgb", "normals"))
    shade = 0.6 + 0.4 * np.abs(out.normals[..., 2:3])  # mild shading so the shape reads
    color = np.where(out.mask[..., None], np.clip(out.rgb * shade, 0, 255), 255).astype(np.uint8)
    seen_col = np.where(mesh.uncertainty[:, None] < 0.5, [[220, 40, 40]], [[150, 150, 150]]).astype(np.uint8)
    umesh = ObjectMesh(mesh.vertices, mesh.faces, seen_col, mesh.uncertainty)
    uo = ras.render(umesh, K, T, size, size, maps=("rgb", "normals"))
    unc = np.where(uo.mask[..., None], np.clip(uo.rgb * (0.35 + 0.65 * np.abs(uo.normals[..., 2:3])), 0, 255), 255)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / "model_color.png", folder / "model_uncertainty.png"]
    cv2.imwrite(str(paths[0]), np.concatenate(list(color), 1)[..., ::-1])
    cv2.imwrite(str(paths[1]), np.concatenate(list(unc.astype(np.uint8)), 1)[..., ::-1])
    return paths


def run(args: argparse.Namespace) -> int:
    import trimesh

    from ..core.metrics import chamfer_distance_cm, sample_surface
    from ..core.model.build import ModelSettings, build_model
    from ..render.views import render_views

    settings = dataclass_from_args(ModelSettings, args)
    results: dict = {"settings": {k: getattr(settings, k) for k in ("steps", "batch_rays", "mc_resolution", "threads")},
                     "views": f"Blender (render.views.render_views, workbench) {args.width}x{args.height}",
                     "objects": {}}
    pictures_done = args.pictures is None
    for name in args.objects:
        path = _mesh_path(name)
        label = path.stem
        gt = trimesh.load(path, force="mesh", process=False)
        gt_pts = sample_surface(np.asarray(gt.vertices), np.asarray(gt.faces), N_SURFACE, seed=1)
        extent = np.asarray(gt.vertices).max(0) - np.asarray(gt.vertices).min(0)
        res: dict = {}   # exactly the four keys of the issue
        det: dict = {}   # everything else
        times: list[float] = []
        print(f"[{label}] rendering views with Blender ...", flush=True)
        if "2refs" in args.cases:
            t = time.perf_counter()
            ring = render_views(path, n=42, width=args.width, height=args.height)
            pair = narrow_pair(ring, extent)
            refs = [ring[i] for i in pair]
            ang = np.degrees(np.arccos(np.clip(refs[0].pose[2, :3] @ refs[1].pose[2, :3], -1, 1)))
            print(f"[{label}] 2 refs: views {pair} of 42, {ang:.0f} deg apart ({time.perf_counter() - t:.0f} s to render)", flush=True)
            vis = visible_points(gt_pts, refs)
            for rep in range(args.repeats):
                c = time.process_time()
                model = build_model(refs, settings)
                cpu = time.process_time() - c
                times.append(model.stats["total_s"])
                det.setdefault("cpu_s", []).append(cpu)
                print(f"[{label}] 2refs build {rep + 1}: {model.stats['total_s']:.1f} s wall, {cpu:.1f} s CPU "
                      f"({_split(model.stats)}), {model.stats['n_vertices']} vertices, "
                      f"{100 * model.mesh.seen_fraction:.0f}% seen", flush=True)
            seen_pts = seen_surface_points(model.mesh, N_SURFACE)
            if len(seen_pts):
                from scipy.spatial import cKDTree

                d_pg, _ = cKDTree(gt_pts).query(seen_pts)
                d_gp, _ = cKDTree(seen_pts).query(gt_pts[vis])
                res["cd_seen_2refs_cm"] = float(0.5 * (d_pg.mean() + d_gp.mean()) * 100)
                d_cov, _ = cKDTree(seen_pts).query(gt_pts)
                res["coverage_2refs"] = float(np.mean(d_cov < COVERAGE_TOL_M))
            else:
                res["cd_seen_2refs_cm"] = float("nan")
                res["coverage_2refs"] = 0.0
            det["visible_2refs"] = float(vis.mean())
            det["seen_vertex_fraction_2refs"] = model.mesh.seen_fraction
            det["split_2refs_s"] = {k: model.stats[k] for k in ("sdf_s", "mc_s", "colors_s", "uncertainty_s", "total_s")}
            print(f"[{label}] 2refs: seen-part CD {res['cd_seen_2refs_cm']:.3f} cm, coverage {res['coverage_2refs']:.2f} "
                  f"(the refs see {det['visible_2refs']:.2f} of the surface)", flush=True)
            if args.save_models:
                model.save(args.save_models / f"{label}_2refs")
            if not pictures_done:
                paths = _pictures(model, args.pictures)
                print(f"[{label}] pictures: {', '.join(map(str, paths))}", flush=True)
                pictures_done = True
        if "16views" in args.cases:
            views = render_views(path, n=16, width=args.width, height=args.height)
            for rep in range(args.repeats):
                c = time.process_time()
                model = build_model(views, settings)
                cpu = time.process_time() - c
                times.append(model.stats["total_s"])
                det.setdefault("cpu_s", []).append(cpu)
                print(f"[{label}] 16views build {rep + 1}: {model.stats['total_s']:.1f} s wall, {cpu:.1f} s CPU "
                      f"({_split(model.stats)}), {model.stats['n_vertices']} vertices", flush=True)
            pred = sample_surface(model.mesh.vertices, model.mesh.faces, N_SURFACE, seed=2)
            res["cd_all_16views_cm"] = chamfer_distance_cm(pred, gt_pts)
            det["split_16views_s"] = {k: model.stats[k] for k in ("sdf_s", "mc_s", "colors_s", "uncertainty_s", "total_s")}
            print(f"[{label}] 16views: whole-mesh CD {res['cd_all_16views_cm']:.3f} cm", flush=True)
            if args.save_models:
                model.save(args.save_models / f"{label}_16views")
        res["build_s"] = float(statistics.median(times)) if times else float("nan")
        results["objects"][label] = res
        results.setdefault("details", {})[label] = det
        print(f"[{label}] build_s (median of {len(times)}) {res['build_s']:.1f} s", flush=True)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(results, indent=1))
    print(json.dumps(results["objects"], indent=1))
    return 0
