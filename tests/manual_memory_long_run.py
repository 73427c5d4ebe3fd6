"""Resident size over a long run (issue 13): a 1000-frame 320x240 sequence rasterised by core.raster (a stand-in
for `uapose synth --motion static`, which takes minutes in Blender), the full method, 100-step builds.

    PYTHONPATH=... python tests/manual_memory_long_run.py [N_FRAMES] [WORK_DIR]

Prints the RSS after the first rebuild, its maximum afterwards and the growth (docs/online.md, "Long runs").
Not collected by pytest (minutes of CPU).
"""
import math, sys, time, json
from pathlib import Path
import numpy as np
from uapose.core.assets import demo_mesh
from uapose.core.mesh import load_mesh
from uapose.core.raster import get_rasterizer
from uapose.core.se3 import make_transform, so3_exp
from uapose.core.sequence import Frame, write_K, write_frame

W, H, N = 320, 240, int(sys.argv[1]) if len(sys.argv) > 1 else 1000
WORK = Path(sys.argv[2]) if len(sys.argv) > 2 else Path("/tmp/uapose_memory")
root = WORK / "seq"
K = np.array([[520.0, 0, (W - 1) / 2], [0, 520.0, (H - 1) / 2], [0, 0, 1]])
R_BASE = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
mesh = load_mesh(demo_mesh())
def pose(deg, tilt=0.0):
    R = so3_exp(np.array([math.radians(tilt), 0, 0])) @ R_BASE @ so3_exp(np.array([0, 0, math.radians(deg)]))
    return make_transform(R, np.array([0, 0, 0.5]) - R @ mesh.center)
if not (root / "done").exists():
    ras = get_rasterizer()
    root.mkdir(parents=True, exist_ok=True)
    write_K(root / "cam_K.txt", K); (root / "refs").mkdir(exist_ok=True); write_K(root / "refs" / "cam_K.txt", K)
    bg = np.full((H, W, 3), 40, np.uint8)
    for folder, degs, pd in ((root / "refs", [-15, 15], "poses"), (root, [0.5 * i for i in range(N)], "annotated_poses")):
        for a in range(0, len(degs), 50):
            chunk = degs[a:a + 50]
            P = np.stack([pose(d, 10 * math.sin(math.radians(d))) for d in chunk])
            r = ras.render(mesh, K, P, H, W, maps=("rgb",))
            for j in range(len(chunk)):
                rgb = np.where(r.mask[j][..., None], r.rgb[j], bg)
                write_frame(folder, f"{a + j:06d}", Frame(rgb, r.depth[j], K, r.mask[j], P[j]), pose_dir=pd)
    (root / "done").write_text("ok")
print("sequence ready", flush=True)

from uapose.core.model.build import ModelSettings
from uapose.core.online import OnlineRunner, OnlineSettings
from uapose.core.online.settings import RunSettings
from uapose.core.pose import PoseSettings

def rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
settings = RunSettings(OnlineSettings(max_frames=N), PoseSettings(), ModelSettings(steps=100, batch_rays=1024, mc_resolution=56))
r = OnlineRunner(root, WORK / "run", settings, existing="overwrite")
t = time.perf_counter()
samples = []
first_rebuild_rss = None
max_after = 0.0
while (rec := r.step()) is not None:
    m = rss_mb()
    if rec.rebuilt and first_rebuild_rss is None:
        first_rebuild_rss = m
    if first_rebuild_rss is not None:
        max_after = max(max_after, m)
    if rec.index % 50 == 0 or rec.rebuilt:
        samples.append((rec.index, round(m, 1), r.n_rebuild, len(r.pool)))
s = r.close()
out = {"frames": s["n_frames"], "n_rebuild": s["n_rebuild"], "pool_replaced": s["pool_replaced"],
       "rss_after_first_rebuild_mb": first_rebuild_rss, "max_rss_after_first_rebuild_mb": max_after,
       "growth_after_first_rebuild_mb": None if first_rebuild_rss is None else max_after - first_rebuild_rss, "rss_final_mb": rss_mb(),
       "rss_max_mb": max(m for _, m, _, _ in samples), "wall_s": time.perf_counter() - t,
       "samples": samples[::max(1, len(samples) // 25)]}
print(json.dumps(out, indent=1))
