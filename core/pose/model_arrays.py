"""What the pose engine's parts (refiner, scorer, flip test, estimator) share about a model and its poses.

:class:`ModelArrays` is what the numba kernels read of a mesh (computed once per model, kept by
:class:`ModelCache`); :func:`check_poses` is the boundary check on pose batches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import ObjectMesh
from .observation import CHROMA_OFFSET, photometric_channel


@dataclass
class ModelArrays:
    """What the kernels read of a model, computed once per model."""

    mesh: ObjectMesh
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int32
    face_normals: np.ndarray  # (F, 3) float64 unit, object frame (0 for degenerate faces)
    photo_dir: np.ndarray | None  # (3,) chromaticity direction of the photometric channel; None = intensity
    photo: np.ndarray  # (V,) float64 vertex values of that channel
    center: np.ndarray  # (3,) bounding-box centre
    radius: float  # bounding-sphere radius about the centre


def model_arrays(mesh: ObjectMesh) -> ModelArrays:
    """Per-model arrays of the kernels (face normals, vertex intensity, centre, radius)."""
    v = mesh.vertices.astype(np.float64)
    f = mesh.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 1e-20, n / np.maximum(length, 1e-20), 0.0)
    direction = photometric_direction(mesh.colors)
    photo = photometric_channel(mesh.colors, direction).astype(np.float64)
    return ModelArrays(mesh, v, np.ascontiguousarray(f), np.ascontiguousarray(n), direction, photo, mesh.center,
                       mesh.radius)


MIN_CHROMA_STD = 0.02
"""Below this spread of the vertex chromaticity along its main direction the model is taken as
colourless and the photometric channel falls back to intensity."""


def photometric_direction(colors: np.ndarray) -> np.ndarray | None:
    """(3,) main direction of the vertex chromaticities of uint8 colours (V, 3), or None (grey model).

    The photometric term works on chromaticity along this direction, not on intensity: intensity
    in a frame is mostly shading, which the model's (baked) vertex colours do not share, and
    measured here it turned a tracked soup can about its axis by about 10 degrees a frame.
    """
    c = np.asarray(colors, np.float64)
    chroma = c / (c.sum(axis=1, keepdims=True) + CHROMA_OFFSET)
    chroma -= chroma.mean(axis=0)
    _, sv, vt = np.linalg.svd(chroma, full_matrices=False)
    if len(c) < 3 or sv[0] / np.sqrt(len(c)) < MIN_CHROMA_STD:
        return None
    return vt[0]


class ModelCache:
    """Keeps :class:`ModelArrays` of the last few models seen, by mesh version (the online loop swaps models now
    and then; registration uses a simplified model beside the full one)."""

    SIZE = 4

    def __init__(self) -> None:
        self._arrays: dict[int, ModelArrays] = {}

    def get(self, mesh: ObjectMesh) -> ModelArrays:
        a = self._arrays.pop(mesh.version, None)
        if a is None:
            a = model_arrays(mesh)
            if len(self._arrays) >= self.SIZE:
                self._arrays.pop(next(iter(self._arrays)))  # the least recently used
        self._arrays[mesh.version] = a
        return a


def check_poses(poses: np.ndarray, name: str = "poses") -> np.ndarray:
    """(N, 4, 4) float64 finite poses; raises ``ValueError`` naming ``name`` otherwise."""
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim == 2:
        P = P[None]
    if P.ndim != 3 or P.shape[1:] != (4, 4):
        raise ValueError(f"{name}: expected (N, 4, 4), got {np.shape(poses)}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{name}: contains non-finite values")
    return P
