"""``uapose bench-render [--json OUT]``: time the batched CPU rasteriser on the YCB mustard bottle.

Prints the median wall time (after warm-up) of: 504 random poses at 160x160 with all maps,
one full 640x480 frame, uncertainty rate + seen IoU of the 504 renders against one test mask,
and the ratio against trimesh ray casting of the same poses (measured on a subset of poses and
pixels in the same run and scaled up, which the output says).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ._settings import add_dataclass_arguments, dataclass_from_args

from ..core.assets import demo_mesh, ycb_dir

_SHARED_MUSTARD = ycb_dir() / "006_mustard_bottle" / "006_mustard_bottle.obj"
_BUNDLED_MUSTARD = demo_mesh()


@dataclass
class BenchRenderSettings:
    """What ``bench-render`` measures."""

    mesh: str = field(default="", metadata={"help": "mesh file (default: the shared YCB mustard bottle, else the bundled one)"})
    poses: int = field(default=504, metadata={"help": "number of hypotheses in the batch"})
    crop: int = field(default=160, metadata={"help": "crop side in pixels"})
    repeats: int = field(default=7, metadata={"help": "timed repeats (the median is reported)"})
    warmup: int = field(default=2, metadata={"help": "untimed calls first (compilation, caches)"})
    raycast_poses: int = field(default=2, metadata={"help": "poses ray-cast with trimesh for the reference time"})
    raycast_pixels: int = field(default=2048, metadata={"help": "random crop pixels ray-cast per reference pose"})
    seed: int = field(default=0, metadata={"help": "random seed for poses and pixels"})


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_dataclass_arguments(p, BenchRenderSettings)
    p.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")


_CPU: dict[str, float] = {}


def _median_time(fn, repeats: int, warmup: int, name: str = "") -> tuple[float, object]:
    """Median wall seconds of ``fn()`` after ``warmup`` calls; the median CPU seconds (all
    threads) go to ``_CPU[name]`` (under load from other processes, wall time overstates)."""
    import numpy as np

    out = None
    for _ in range(warmup):
        out = fn()
    times, cpu = [], []
    for _ in range(repeats):
        out = None  # release the previous result first, as a caller in a loop would
        c = time.process_time()
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    if name:
        _CPU[name] = float(np.median(cpu))
    return float(np.median(times)), out


def _poses(mesh, n: int, rng):
    """(n, 4, 4) random rotations, object centre 0.45-0.9 m away and inside a 640x480 view."""
    import numpy as np

    from ..core.se3 import random_rotations

    R = random_rotations(n, rng)
    z = rng.uniform(0.45, 0.9, n)
    x = rng.uniform(-0.35, 0.35, n) * z  # |x / z| < 0.35 keeps the centre inside fx = 600, 640 px
    y = rng.uniform(-0.25, 0.25, n) * z
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = np.stack([x, y, z], 1) - R @ mesh.center
    return T


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..core.camera import crop_intrinsics, object_window
    from ..core.confidence import confidence, crop_masks
    from ..core.mesh import load_mesh
    from ..core.raster import get_rasterizer

    s = dataclass_from_args(BenchRenderSettings, args)
    path = Path(s.mesh) if s.mesh else (_SHARED_MUSTARD if _SHARED_MUSTARD.is_file() else _BUNDLED_MUSTARD)
    mesh = load_mesh(path)  # a bad file: one line on stderr, exit 2 (cli.main)
    rng = np.random.default_rng(s.seed)
    # a partial model: the half of the surface with x above the centre is "unseen"
    mesh.uncertainty = (mesh.vertices[:, 0] > mesh.center[0]).astype(np.float32)
    K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
    T = _poses(mesh, s.poses, rng)
    centred = T.copy()
    centred[:, :3, 3] = T[:, :3, 3] + T[:, :3, :3] @ mesh.center
    Ks = np.stack([crop_intrinsics(K, object_window(K, Ti, mesh.radius, s.crop)) for Ti in centred])
    raster = get_rasterizer()
    load = os.getloadavg()
    print(f"mesh {path} ({len(mesh.faces)} faces, {len(mesh.vertices)} vertices, "
          f"{100 * (1 - mesh.seen_fraction):.0f}% unseen)")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {load[0]:.2f}; numba threads {__import__('numba').get_num_threads()}")

    t0 = time.perf_counter()
    raster.render(mesh, Ks[:2], T[:2], s.crop, s.crop)
    raster.render(mesh, K, T[:1], 480, 640)
    print(f"first calls (compile or load the kernel cache): {time.perf_counter() - t0:.2f} s")

    render504, out = _median_time(lambda: raster.render(mesh, Ks, T, s.crop, s.crop), s.repeats, s.warmup,
                                  "render504")
    render_full, _ = _median_time(lambda: raster.render(mesh, K, T[:1], 480, 640), max(s.repeats, 20), s.warmup,
                                  "render_full")

    # test mask: the object at a pose of its own, full frame, then into every hypothesis' crop
    test_full = raster.render(mesh, K, _poses(mesh, 1, rng), 480, 640, maps=()).mask[0]
    test_full |= raster.render(mesh, K, T[:1], 480, 640, maps=()).mask[0]
    crop504, tests = _median_time(lambda: crop_masks(test_full, K, Ks, s.crop, s.crop), s.repeats, s.warmup)
    maps504, (rate, iou) = _median_time(lambda: confidence(out, tests), s.repeats, s.warmup, "maps504")

    # reference: trimesh ray casting of the same poses, on a subset of poses and pixels, scaled up
    ray_s, ray_note = _raycast_time(mesh, Ks, T, s, rng)
    ratio = ray_s / render504 if ray_s == ray_s else float("nan")

    rows = [
        (f"render {s.poses} x {s.crop}x{s.crop}, all maps", render504, _CPU["render504"], 0.25),
        ("render 1 x 640x480, all maps", render_full, _CPU["render_full"], 0.010),
        (f"uncertainty rate + seen IoU, {s.poses} poses", maps504, _CPU["maps504"], 0.030),
        (f"(crop the test mask into {s.poses} crops)", crop504, None, None),
        (f"trimesh ray cast, {s.poses} poses (scaled)", ray_s, None, None),
    ]
    print(f"\n{'what':<44} {'wall':>10} {'CPU':>10} {'target':>8}")
    for name, v, cpu, target in rows:
        tgt = f"{target * 1e3:.0f} ms" if target else ""
        cpu_s = f"{cpu * 1e3:7.1f} ms" if cpu is not None else ""
        print(f"{name:<44} {v * 1e3:>7.1f} ms {cpu_s:>10} {tgt:>8}")
    print("(medians; wall is what the targets mean, CPU sums all threads)")
    print(f"raycast_ratio (trimesh / ours): {ratio:.0f}x  [{ray_note}]")
    print(f"coverage {out.mask.mean():.3f} of crop pixels; mean uncertainty rate {rate.mean():.2f}, "
          f"mean seen IoU {iou.mean():.3f}")
    figures = {
        "render504_s": render504,
        "render_full_s": render_full,
        "maps504_s": maps504,
        "raycast_ratio": ratio,
        "cropmasks504_s": crop504,
        "cpu_s": dict(_CPU),
        "raycast504_s": ray_s,
        "raycast_note": ray_note,
        "settings": asdict(s),
        "mesh": str(path),
        "faces": int(len(mesh.faces)),
        "machine": {"processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                    "loadavg_at_start": load, "numba_threads": __import__("numba").get_num_threads()},
    }
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=1))
        print(f"wrote {args.json}")
    return 0


def _raycast_time(mesh, Ks, T, s: BenchRenderSettings, rng) -> tuple[float, str]:
    """Seconds trimesh would take for all poses x crop pixels, from a timed subset."""
    import numpy as np

    try:
        import rtree  # noqa: F401  (trimesh's ray queries need it)
        import trimesh
    except ImportError as e:
        return float("nan"), f"trimesh ray casting unavailable: {e}"
    tm = trimesh.Trimesh(mesh.vertices.astype(np.float64), mesh.faces, process=False)
    caster = trimesh.ray.ray_triangle.RayMeshIntersector(tm)
    caster.intersects_first(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))  # build the tree untimed
    n_pose = min(s.raycast_poses, len(T))
    n_pix = min(s.raycast_pixels, s.crop * s.crop)
    elapsed = 0.0
    for i in range(n_pose):
        R, t = T[i, :3, :3], T[i, :3, 3]
        pix = rng.choice(s.crop * s.crop, n_pix, replace=False)
        u, v = pix % s.crop, pix // s.crop
        y = (v - Ks[i, 1, 2]) / Ks[i, 1, 1]
        x = (u - Ks[i, 0, 2]) / Ks[i, 0, 0]
        d = np.stack([x, y, np.ones_like(x)], 1) @ R  # object frame
        start = time.perf_counter()
        caster.intersects_first(np.tile(-R.T @ t, (n_pix, 1)), d)  # nearest hit per ray
        elapsed += time.perf_counter() - start
    scale = (len(T) * s.crop * s.crop) / (n_pose * n_pix)
    note = (f"trimesh.ray.ray_triangle (rtree) timed on {n_pose} poses x {n_pix} random crop pixels, "
            f"scaled by {scale:.0f} to {len(T)} x {s.crop}x{s.crop}")
    return elapsed * scale, note
