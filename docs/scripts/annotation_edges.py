"""Which pose does the image's print favour: the dataset's annotation or a run's estimate? (docs/data.md)

A one-off analysis for real YCB-Video frames, independent of the pose engine's own scores: the shared scan is
rendered with its UV texture (full resolution; the engine's renders use per-vertex colours)
at poses on the straight path from the annotation (fraction 0) to the run's estimate (fraction 1), on to 1.5
and back to -0.5, and each render's intensity edges are correlated (NCC of Sobel magnitudes, 1.5 px blur) with
the frame's inside the label mask. The rasteriser only gives the visible face per pixel; the texture lookup is
done here with perspective-correct barycentrics.

    python docs/scripts/annotation_edges.py --scene ../shared/data/ycbv_real/0050 \
        --object 005_tomato_soup_can --run RUN

RUN: a ``uapose run --model`` folder on the scene (``uapose ycbv-model`` writes the model). Prints one line a
frame and the median curve.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from uapose.core.assets import ycb_mesh
from uapose.core.datasets import open_sequence
from uapose.core.datasets.ycbv import scan_to_ycbv
from uapose.core.mesh import ObjectMesh
from uapose.core.raster import get_rasterizer
from uapose.core.run_folder import read_run_poses
from uapose.render.assets import load_textured_mesh

FRACTIONS = (-0.5, 0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5)


class TexturedScan:
    """The scan with its UV texture (``render.assets.load_textured_mesh``, full size), in the YCB-Video frame."""

    def __init__(self, name: str) -> None:
        tm = load_textured_mesh(ycb_mesh(name), max_texture=0)
        G = scan_to_ycbv(name)
        self.V = tm.vertices @ G[:3, :3].T + G[:3, 3]
        self.F, self.UV, self.texture = tm.faces, tm.uv, tm.texture  # (F, 3, 2) corner UVs, RGB texture
        self.mesh = ObjectMesh(self.V.astype(np.float32), self.F.astype(np.int32),
                               np.full((len(self.V), 3), 128, np.uint8))
        self.raster = get_rasterizer()

    def render(self, K: np.ndarray, T: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        """(h, w, 3) uint8 RGB textured render and its (h, w) bool mask at pose T (4, 4)."""
        fid = self.raster.render(self.mesh, K, T[None], h, w, maps=()).face_ids[0]
        ys, xs = np.nonzero(fid >= 0)
        faces = fid[ys, xs]
        P = self.V[self.F[faces]] @ T[:3, :3].T + T[:3, 3]            # (n, 3, 3) camera coordinates
        p = P @ K.T
        p = p[..., :2] / p[..., 2:3]
        a, e1, e2 = p[:, 0], p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        q = np.stack([xs, ys], 1) - a
        den = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
        den = np.where(np.abs(den) < 1e-12, 1e-12, den)
        l1 = (q[:, 0] * e2[:, 1] - e2[:, 0] * q[:, 1]) / den
        l2 = (e1[:, 0] * q[:, 1] - q[:, 0] * e1[:, 1]) / den
        lam = np.stack([1 - l1 - l2, l1, l2], 1) / P[..., 2]          # perspective-correct
        lam /= lam.sum(1, keepdims=True)
        uv = (self.UV[faces] * lam[..., None]).sum(1)
        th, tw = self.texture.shape[:2]
        img = np.zeros((h, w, 3), np.uint8)
        img[ys, xs] = self.texture[np.clip(((1 - uv[:, 1]) * th).astype(int), 0, th - 1),
                                   np.clip((uv[:, 0] * tw).astype(int), 0, tw - 1)]
        return img, fid >= 0


def edges(rgb: np.ndarray) -> np.ndarray:
    """(H, W) float32 Sobel magnitude of an (H, W, 3) uint8 RGB image's luma, blurred by 1.5 px first."""
    g = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32), (0, 0), 1.5)
    return np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))


def edge_ncc(frame_edges: np.ndarray, render: np.ndarray, mask: np.ndarray) -> float:
    """NCC of the frame's and the render's edge magnitudes over ``mask`` eroded by 3 px (no silhouette edge)."""
    k = cv2.erode(mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    a = frame_edges[k] - frame_edges[k].mean()
    b = edges(render)[k]
    b = b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", required=True, help="YCB-Video scene folder")
    ap.add_argument("--object", required=True, help="object name, e.g. 005_tomato_soup_can")
    ap.add_argument("--run", required=True, help="RUN folder of a run on the scene")
    args = ap.parse_args()
    seq = open_sequence(args.scene, object=args.object)
    scan = TexturedScan(args.object)
    estimates = read_run_poses(args.run, list(seq.names))
    curves = []
    for i, name in enumerate(seq.names):
        f, E = seq[i], estimates[i]
        if E is None or f.pose is None or f.mask is None:
            continue
        G = f.pose
        D = np.linalg.inv(G) @ E
        rv = Rotation.from_matrix(D[:3, :3]).as_rotvec()
        fe = edges(np.ascontiguousarray(f.rgb))
        h, w = f.mask.shape
        row = []
        for s in FRACTIONS:
            X = np.eye(4)
            X[:3, :3] = Rotation.from_rotvec(s * rv).as_matrix()
            X[:3, 3] = s * D[:3, 3]
            img, m = scan.render(f.K, G @ X, h, w)
            row.append(edge_ncc(fe, img, f.mask & m))
        curves.append(row)
        print(f"{name}: estimate {np.degrees(np.linalg.norm(rv)):.1f} deg / {1000 * np.linalg.norm(D[:3, 3]):.1f} mm "
              f"from the annotation; edge NCC " + " ".join(f"{s:+.2f}:{v:.3f}" for s, v in zip(FRACTIONS, row)),
              flush=True)
    c = np.asarray(curves)
    print("median  " + " ".join(f"{s:+.2f}:{v:.3f}" for s, v in zip(FRACTIONS, np.median(c, 0))))
    best = [FRACTIONS[k] for k in c.argmax(1)]
    print(f"best fraction per frame: {best}; the annotation (0) best on {sum(b == 0.0 for b in best)} of {len(best)}")


if __name__ == "__main__":
    main()
