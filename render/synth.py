"""Synthetic RGB-D test sequences with posed references (SPEC section 8), rendered with Blender.

``synthesize(SynthSettings(...))`` builds a table scene with the object (a real textured scan),
optional distractors (other scans) and a gripper-like (``robot``) or hand-like (``hand``)
occluder attached to the object, moves object or camera along a trajectory of :mod:`.motion`,
and writes, frame by frame: ``rgb/``, ``depth/`` (Kinect-like noise unless ``noise = none``),
``masks/`` (visible object pixels only, occluders removed), ``annotated_poses/`` (ground truth),
``cam_K.txt``, ``refs/`` (posed references from a narrow range of viewpoints around frame 0's
viewpoint, occluders hidden, poses in the ground-truth object frame), ``model/`` (the mesh and
its attribution) and ``meta.json``. The same settings and seed give byte-identical files.

``appearance = "real"`` (the default) lights the references and the test frames differently and
passes the RGB through a camera model (gain, white balance, gamma, noise, motion blur;
:mod:`.appearance`), so that appearance terms are not flattered by colours that match the texture
exactly; ``"clean"`` renders as before (default studio light, the renderer's colours).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from ..core.errors import UserError

from ..core.se3 import look_at_rotation, make_transform, so3_exp
from ..core.sequence import Frame, write_frame, write_K
from .appearance import AppearancePlan, AppearanceRanges, apply_camera, image_motion, light_rig, plan_appearance
from .assets import TexturedMesh, load_textured_mesh
from .mask_noise import draw_params, lost_frames, noise_meta, noise_streams, segmenter_noise
from .motion import MOTIONS, rotation_travel
from .noise import KinectNoise, apply_kinect_noise
from .passes import render_passes
from .props import gripper, hand, table
from .scene import RenderScene

from ..core.assets import demo_mesh, ycb_dir

DEFAULT_MESH = demo_mesh()
SHARED_YCB = ycb_dir()

ID_OBJECT, ID_TABLE, ID_OCCLUDER, ID_DISTRACTOR0 = 1, 2, 3, 4
# Appearance draws get streams of their own (keyed by the seed), so the clean mode's draws, and
# the depth noise in both modes, are the same as before the appearance model existed.
APPEARANCE_STREAM, CAMERA_NOISE_STREAM = 0xA9E, 0xA9F


@dataclass
class SynthSettings:
    """Settings of ``uapose synth`` (one field, one command-line option)."""

    out: str = field(default="seq", metadata={"help": "output sequence folder (SPEC section 8 layout)"})
    mesh: str = field(default=str(DEFAULT_MESH), metadata={"help": "object mesh (OBJ+MTL+texture, PLY, GLB) in metres"})
    mesh_scale: float = field(default=0.0, metadata={
        "help": "metres per mesh unit (0 = metres, checked: a diameter outside 5 mm-3 m stops; 0.001 for a mesh in millimetres)"})
    frames: int = field(default=120, metadata={"help": "number of test frames"})
    motion: Literal["robot", "hand", "static"] = field(
        default="robot", metadata={"help": "robot: held object turning >= 180 deg; hand: fast, hand-occluded; static: moving camera"})
    refs: int = field(default=2, metadata={"help": "posed reference views around frame 0's viewpoint (0 = none)"})
    ref_spread: float = field(default=20.0, metadata={"help": "angle (deg) between frame 0's viewpoint and each reference's"})
    seed: int = field(default=0, metadata={"help": "random seed (same settings + seed = byte-identical files)"})
    engine: Literal["workbench", "cycles", "eevee"] = field(
        default="workbench", metadata={"help": "RGB engine; depth and masks always come from exact Workbench passes"})
    aa: Literal["edges", "fxaa", "off"] = field(
        default="edges", metadata={"help": "workbench RGB anti-aliasing: blend silhouette edges (fast), Blender's FXAA (slow), off"})
    samples: int = field(default=0, metadata={"help": "render samples for cycles / eevee (0 = 16 for cycles, 1 for eevee)"})
    width: int = field(default=640, metadata={"help": "image width in pixels"})
    height: int = field(default=480, metadata={"help": "image height in pixels"})
    fx: float = field(default=0.0, metadata={"help": "focal length in pixels (fx = fy); 0 = 0.96 * width"})
    distractors: int = field(default=3, metadata={"help": "other scans placed on the table for clutter"})
    distractor_meshes: list[str] = field(
        default_factory=list, metadata={"help": "meshes for distractors (default: the other YCB scans found beside the object or in ../shared/assets/ycb)"})
    occluder: bool = field(default=True, metadata={"help": "gripper (robot) or hand (hand) attached to the object"})
    table: bool = field(default=True, metadata={"help": "table plane under the scene"})
    turn: float = field(default=270.0, metadata={"help": "robot: total rotation over the sequence (deg); hand: mean deg per frame = turn / 60"})
    noise: Literal["kinect", "none"] = field(default="kinect", metadata={"help": "depth noise model (parameters go to meta.json)"})
    appearance: Literal["real", "clean"] = field(
        default="real", metadata={"help": "real: references and test frames under different, drifting lights, camera gain / "
                                          "white balance / gamma jitter, RGB noise, motion blur (all in meta.json); "
                                          "clean: the renderer's colours under the default light (the output before issue 12)"})
    mask_noise: Literal["none", "segmenter"] = field(
        default="none", metadata={"help": "none: exact masks; segmenter: a video segmenter's errors on the test frames' masks "
                                          "(boundary noise, missed dark/specular parts, spill onto the hand/gripper, lost "
                                          "frames; drawn from the seed, in meta.json; render/mask_noise.py)"})
    light_jitter: float = field(default=0.2, metadata={"help": "clean appearance: per-view light rotation (rad) and relative strength range (real: smooth drift instead)"})
    max_texture: int = field(default=1024, metadata={"help": "downscale textures to this side once (0 = full 4096 px)"})
    quiet: bool = field(default=False, metadata={"help": "no progress output"})


# ----------------------------------------------------------------------------- helpers

def intrinsics(settings: SynthSettings) -> np.ndarray:
    f = settings.fx if settings.fx > 0 else 0.96 * settings.width
    return np.array([[f, 0.0, (settings.width - 1) / 2.0], [0.0, f, (settings.height - 1) / 2.0], [0.0, 0.0, 1.0]])


def find_distractor_meshes(mesh_path: Path) -> list[Path]:
    """Other scans beside the object's folder (``<collection>/<name>/<name>.obj``), else the
    shared YCB folder; never the object itself."""
    own = mesh_path.resolve()
    found: list[Path] = []
    for root in (mesh_path.resolve().parent.parent, SHARED_YCB):
        if root.is_dir():
            for p in sorted(root.glob("*/*.obj")):
                if p.resolve() != own and p.stem != mesh_path.stem and p.stem not in {q.stem for q in found}:
                    found.append(p)
        if found:
            break
    return found


def reference_poses(T0: np.ndarray, center: np.ndarray, n: int, spread_deg: float) -> np.ndarray:
    """(n, 4, 4) object-to-camera poses of references around frame 0's viewpoint.

    The camera centres lie on a cone of half-angle ``spread_deg`` about frame 0's viewing
    direction (seen from the object centre), at frame 0's distance, evenly spaced in angle
    around it starting sideways; each looks at the object centre with frame 0's image-up.
    """
    R0, t0 = T0[:3, :3], T0[:3, 3]
    c0 = -R0.T @ t0 - center  # frame 0's camera centre relative to the object centre
    dist = np.linalg.norm(c0)
    d0 = c0 / dist
    up = R0.T @ np.array([0.0, -1.0, 0.0])  # image up of frame 0 in the object frame
    side = np.cross(up, d0)
    side /= np.linalg.norm(side)
    up_o = np.cross(d0, side)
    a = np.deg2rad(spread_deg)
    poses = []
    for i in range(n):
        phi = 2 * np.pi * i / max(n, 1)
        axis = np.cos(phi) * up_o + np.sin(phi) * side  # rotating about it moves the view sideways first
        c = so3_exp(axis * a) @ d0 * dist
        R = look_at_rotation(c[None], up=up)[0]
        # The camera sits at center + c and looks at the centre: x_cam = R (x - center - c).
        poses.append(make_transform(R, -R @ (c + center)))
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


def _attribution(mesh_path: Path) -> str:
    """Provenance/attribution paragraphs of the README beside the mesh's collection, if any."""
    for readme in (mesh_path.parent / "README.md", mesh_path.parent.parent / "README.md"):
        if readme.is_file():
            text = readme.read_text()
            keep = [p for p in text.split("\n\n") if any(k in p for k in ("Attribution", "Provenance", "CC BY", "licen"))]
            return "\n\n".join(keep or [text]).strip() + "\n"
    return ""


def copy_model(mesh_path: Path, dest: Path) -> Path:
    """Copy the mesh and, for OBJ, its MTL and textures into ``dest``; add ATTRIBUTION.txt."""
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(mesh_path, dest / mesh_path.name)
    if mesh_path.suffix.lower() == ".obj":
        for line in mesh_path.read_text(errors="replace").splitlines():
            if line.startswith("mtllib"):
                mtl = mesh_path.parent / line.split(maxsplit=1)[1].strip()
                if mtl.is_file():
                    shutil.copyfile(mtl, dest / mtl.name)
                    for mline in mtl.read_text(errors="replace").splitlines():
                        parts = mline.split()
                        if parts and parts[0].lower().startswith("map_") and len(parts) > 1:
                            tex = mesh_path.parent / parts[-1]
                            if tex.is_file():
                                shutil.copyfile(tex, dest / tex.name)
    text = _attribution(mesh_path)
    if text:
        (dest / "ATTRIBUTION.txt").write_text(text)
    return dest / mesh_path.name


def _place_distractors(rng: np.random.Generator, meshes: list[TexturedMesh], keep_out: np.ndarray,
                       keep_out_r: float, region: tuple[float, float, float, float]) -> list[np.ndarray]:
    """Upright world poses on the table (z = 0), random yaw, no overlap with each other or with
    the disc ``keep_out`` (2,) of radius ``keep_out_r``; ``region`` = (x0, x1, y0, y1)."""
    placed: list[tuple[np.ndarray, float]] = [(keep_out, keep_out_r)]
    poses = []
    for m in meshes:
        r = 0.5 * float(np.linalg.norm(m.extent[:2]))
        for _ in range(200):
            xy = np.array([rng.uniform(region[0], region[1]), rng.uniform(region[2], region[3])])
            if all(np.linalg.norm(xy - q) > r + rq + 0.01 for q, rq in placed):
                break
        placed.append((xy, r))
        R = so3_exp(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
        c = R @ m.center
        poses.append(make_transform(R, np.array([xy[0] - c[0], xy[1] - c[1], -float(m.vertices[:, 2].min())])))
    return poses


# ----------------------------------------------------------------------------- main

def synthesize(settings: SynthSettings) -> Path:
    """Render the sequence of ``settings`` into ``settings.out`` and return that folder."""
    s = settings
    if s.frames < 1:
        raise UserError(f"--frames: need at least 1, got {s.frames}")
    if s.motion not in MOTIONS:
        raise UserError(f"--motion: expected one of {sorted(MOTIONS)}, got {s.motion!r}")
    if s.noise not in ("kinect", "none"):
        raise UserError(f"--noise: expected 'kinect' or 'none', got {s.noise!r}")
    if s.appearance not in ("real", "clean"):
        raise UserError(f"--appearance: expected 'real' or 'clean', got {s.appearance!r}")
    if s.mask_noise not in ("none", "segmenter"):
        raise UserError(f"--mask-noise: expected 'none' or 'segmenter', got {s.mask_noise!r}")
    if s.refs < 0 or s.distractors < 0:
        raise UserError(f"--refs, distractors: must be >= 0, got {s.refs}, {s.distractors}")
    if s.mesh_scale < 0:
        raise UserError(f"--mesh-scale: must be > 0 (or 0 for metres), got {s.mesh_scale}")
    mesh_path = Path(s.mesh)
    if not mesh_path.is_file():
        raise FileNotFoundError(f"--mesh: file not found: {mesh_path}")
    scale = s.mesh_scale or 1.0
    try:
        obj = load_textured_mesh(mesh_path, max_texture=s.max_texture, scale=scale)
    except (ValueError, KeyError, IndexError, OSError, AttributeError, TypeError) as e:
        # trimesh's messages do not name the file (or the problem: "not a mesh" reads as a KeyError)
        raise UserError(f"{mesh_path}: cannot read a triangle mesh ({type(e).__name__}: {e})") from None
    if not s.mesh_scale:
        from ..core.units import check_mesh_diameter

        check_mesh_diameter(obj, mesh_path, "--mesh-scale")
    out = Path(s.out)
    if out.exists() and any(out.iterdir()):
        if not (out / "meta.json").is_file():
            raise FileExistsError(f"out: {out} exists, is not empty and is not a sequence folder; refusing to overwrite")
        for sub in ("rgb", "depth", "masks", "annotated_poses", "refs", "model"):
            shutil.rmtree(out / sub, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)

    rng = np.random.default_rng(s.seed)
    rng_motion, rng_scene, rng_light, rng_noise = (np.random.default_rng(x) for x in rng.integers(0, 2**63, 4))
    K = intrinsics(s)
    center = obj.center

    # Trajectory.
    if s.motion == "robot":
        traj = MOTIONS["robot"](s.frames, center, rng_motion, total_angle=s.turn)
    elif s.motion == "hand":
        traj = MOTIONS["hand"](s.frames, center, rng_motion, deg_per_frame=s.turn / 60.0)
    else:
        traj = MOTIONS["static"](s.frames, center, rng_motion, base_z=float(obj.vertices[:, 2].min()))
    gt = traj.obj2cam

    # Distractors.
    paths = [Path(p) for p in s.distractor_meshes] or find_distractor_meshes(mesh_path)
    if s.distractors and not paths:
        print(f"synth: no distractor meshes found beside {mesh_path}; rendering without", file=sys.stderr)
    chosen = [paths[i % len(paths)] for i in (rng_scene.permutation(max(len(paths), 1))[:s.distractors] if paths else [])]
    if len(chosen) < s.distractors and paths:
        chosen += [paths[int(i)] for i in rng_scene.integers(0, len(paths), s.distractors - len(chosen))]
    d_meshes = [load_textured_mesh(p, max_texture=s.max_texture) for p in chosen]
    obj_xy = (traj.obj2world[0, :3, :3] @ center + traj.obj2world[0, :3, 3])[:2]
    if s.motion == "static":
        region = (obj_xy[0] - 0.35, obj_xy[0] + 0.35, obj_xy[1] - 0.35, obj_xy[1] + 0.35)
        d_poses = _place_distractors(rng_scene, d_meshes, obj_xy, obj.radius + 0.03, region)
    else:
        d_poses = _place_distractors(rng_scene, d_meshes, obj_xy, obj.radius + 0.05, (-0.35, 0.35, 0.0, 0.35))

    refs_T = reference_poses(gt[0], center, s.refs, s.ref_spread)
    light = np.stack([rng_light.uniform(-1, 1, s.frames + s.refs) * s.light_jitter,
                      1.0 + rng_light.uniform(-1, 1, s.frames + s.refs) * s.light_jitter / 2], 1)
    noise = KinectNoise()
    plan: AppearancePlan | None = None
    rng_camera = np.random.default_rng(np.random.SeedSequence([s.seed, CAMERA_NOISE_STREAM]))
    if s.appearance == "real":
        plan = plan_appearance(np.random.default_rng(np.random.SeedSequence([s.seed, APPEARANCE_STREAM])),
                               s.frames, s.refs, image_motion(gt, center, K), AppearanceRanges())

    # Mask noise has streams of its own: RGB, depth and all other draws are the same with it on or off.
    mask_params = mask_lost = rng_mask_frames = None
    if s.mask_noise == "segmenter":
        rng_mask_params, rng_mask_lost, rng_mask_frames = noise_streams(s.seed)
        mask_params = draw_params(rng_mask_params)
        mask_lost = lost_frames(rng_mask_lost, s.frames, mask_params.lost_rate)

    write_K(out / "cam_K.txt", K)
    if scale == 1.0:
        copy_model(mesh_path, out / "model")
    else:  # the ground truth in metres, as eval expects
        import trimesh

        (out / "model").mkdir(parents=True, exist_ok=True)
        tm = trimesh.load(mesh_path, process=False, force="mesh")
        tm.apply_scale(scale)
        tm.export(out / "model" / f"{mesh_path.stem}.ply")
    travel, max_from_first = rotation_travel(gt)
    meta = {
        "generator": "uapose synth",
        "settings": {k: (v if not isinstance(v, Path) else str(v)) for k, v in dataclasses.asdict(s).items()
                     if k not in ("out", "quiet")},
        "mesh": str(mesh_path),
        "model": f"model/{mesh_path.name if scale == 1.0 else mesh_path.stem + '.ply'}",
        "seed": s.seed,
        "motion": {"type": s.motion, "rotation_travel_deg": round(travel, 3),
                   "max_rotation_from_first_deg": round(max_from_first, 3)},
        "noise": noise.to_dict() if s.noise == "kinect" else {"model": "none"},
        "renderer": {"blender": _blender_version(), "rgb_engine": s.engine, "aa": s.aa if s.engine == "workbench" else None,
                     "depth_and_masks": "workbench flat, no anti-aliasing, planar Z pass",
                     "samples": (s.samples if s.samples > 0 else (1 if s.engine == "eevee" else 16))
                     if s.engine != "workbench" else None,
                     "width": s.width, "height": s.height, "K": K.tolist(), "max_texture": s.max_texture},
        "scene": {"table": s.table, "occluder": (("gripper" if s.motion == "robot" else "hand")
                                                  if s.occluder and s.motion != "static" else None),
                  "distractors": [{"mesh": str(p), "obj2world": T.round(9).tolist()} for p, T in zip(chosen, d_poses)],
                  "cam2world_first": traj.cam2world[0].round(9).tolist()},
        "refs": {"count": s.refs, "spread_deg": s.ref_spread, "occluders_hidden": True},
        "appearance": plan.to_dict() if plan is not None else {"mode": "clean"},
        "masks": "visible object pixels (occluded parts removed)" + (
            "; test frames with segmenter errors (mask_noise)" if mask_params is not None else ""),
        "mask_noise": (noise_meta(mask_params, None, mask_lost, s.seed, occluder="the gripper / hand instance pass")
                       if mask_params is not None else {"model": "none"}),
        "frames": s.frames,
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")

    samples = s.samples if s.samples > 0 else (1 if s.engine == "eevee" else 16)
    with RenderScene(K, s.width, s.height, engine=s.engine, samples=samples, aa=s.aa,
                     background=(0.20, 0.21, 0.23), name="uapose_synth") as rs:
        rs.add(obj, "object", ID_OBJECT)
        if s.table:
            rs.add(table(seed=s.seed), "table", ID_TABLE)
            rs.set_world_pose("table", np.eye(4))
        occluder = None
        if s.occluder and s.motion in ("robot", "hand"):
            occluder = (gripper if s.motion == "robot" else hand)(obj.extent, center)
            rs.add(occluder, "occluder", ID_OCCLUDER)
        for i, (m, T) in enumerate(zip(d_meshes, d_poses)):
            rs.add(m, f"distractor{i}", ID_DISTRACTOR0 + i)
            rs.set_world_pose(f"distractor{i}", T)

        timing = {"render": 0.0, "noise": 0.0, "write": 0.0}

        timing["camera"] = 0.0
        moving_ids = [ID_OBJECT] + ([ID_OCCLUDER] if occluder is not None else [])

        def shoot(cam2world, obj2world, k_light, show_occluder, fa=None):
            t0 = time.perf_counter()
            rs.set_camera(cam2world)
            rs.set_world_pose("object", obj2world)
            if occluder is not None:
                rs.set_world_pose("occluder", obj2world)
                rs.set_visible("occluder", show_occluder)
            if fa is None:
                rs.set_lighting(float(light[k_light, 0]), float(light[k_light, 1]))
            else:  # the drawn light drifts smoothly; the clean mode's per-view jitter would flicker
                rs.set_light_rig(light_rig(fa.light))
                rs.set_lighting(0.0, 1.0)
            p = render_passes(rs)
            t1 = time.perf_counter()
            mask = p.mask(ID_OBJECT)
            depth = p.depth if s.noise == "none" else apply_kinect_noise(p.depth, K, rng_noise, noise)
            t2 = time.perf_counter()
            rgb = p.rgb
            if fa is not None:
                # A moving camera (static motion) moves everything; otherwise what moves with the object.
                moving = None if s.motion == "static" else np.isin(p.instances, moving_ids)
                rgb = apply_camera(rgb, fa, rng_camera, moving, plan.ranges.min_blur_px)
            timing["render"] += t1 - t0
            timing["noise"] += t2 - t1
            timing["camera"] += time.perf_counter() - t2
            return rgb, depth, mask, p

        # References first (they are short, and the test frames then stream out).
        for i, T in enumerate(refs_T):
            cam2world = traj.obj2world[0] @ np.linalg.inv(T)
            rgb, depth, mask, _ = shoot(cam2world, traj.obj2world[0], s.frames + i, False,
                                     plan.refs[i] if plan is not None else None)
            write_frame(out / "refs", f"{i:06d}", Frame(rgb, depth, K, mask, T), pose_dir="poses")
        if s.refs:
            write_K(out / "refs" / "cam_K.txt", K)

        t_start = time.perf_counter()
        for k in range(s.frames):
            rgb, depth, mask, passes = shoot(traj.cam2world[k], traj.obj2world[k], k, True,
                                             plan.frames[k] if plan is not None else None)
            if mask_params is not None:
                # one generator per frame, drawn whether or not the frame is lost: frame k's errors
                # do not depend on which earlier frames were lost
                frame_rng = np.random.default_rng(rng_mask_frames.integers(0, 2**63))
                occ = passes.mask(ID_OCCLUDER) if occluder is not None else None
                mask = None if mask_lost[k] else segmenter_noise(mask, rgb, depth, occ, frame_rng, mask_params)
            t_w = time.perf_counter()
            write_frame(out, f"{k:06d}", Frame(rgb, depth, K, mask, gt[k]))
            timing["write"] += time.perf_counter() - t_w
            if not s.quiet and ((k + 1) % 10 == 0 or k + 1 == s.frames):
                el = time.perf_counter() - t_start
                print(f"synth: frame {k + 1}/{s.frames}  {(k + 1) / el:.2f} fps", flush=True)
        elapsed = time.perf_counter() - t_start
    if not s.quiet:
        n = s.frames + s.refs
        print(f"synth: wrote {s.frames} frames + {s.refs} refs to {out} "
              f"({s.frames / elapsed:.2f} fps, {s.engine} {s.width}x{s.height}, {len(d_meshes)} distractors; "
              f"per view: render {1000 * timing['render'] / n:.0f} ms, noise {1000 * timing['noise'] / n:.0f} ms, "
              f"camera {1000 * timing['camera'] / n:.0f} ms, "
              f"write {1000 * timing['write'] / s.frames:.0f} ms)")
    return out


def _blender_version() -> str:
    import bpy

    return bpy.app.version_string
