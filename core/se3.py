"""Rotations and rigid transforms: exp/log, composition, inverse, geodesic distance, look-at.

Numpy, batched over leading dimensions. Rotations are (..., 3, 3), transforms (..., 4, 4),
axis-angle vectors (..., 3) in radians, twists (..., 6) as (rho, phi): translation part first.
"""

from __future__ import annotations

import numpy as np


def skew(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    w = np.asarray(w, dtype=np.float64)
    z = np.zeros(w.shape[:-1])
    return np.stack(
        [np.stack([z, -w[..., 2], w[..., 1]], -1),
         np.stack([w[..., 2], z, -w[..., 0]], -1),
         np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: axis-angle (..., 3) -> rotation (..., 3, 3)."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    W = skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * W + b * (W @ W)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation (..., 3, 3) -> axis-angle (..., 3), angle in [0, pi]; stable near 0 and pi."""
    R = np.asarray(R, dtype=np.float64)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    vee = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = np.sin(theta)
    small = theta < 1e-6
    near_pi = theta > np.pi - 1e-3
    scale = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * np.where(small, 1.0, sin)))
    out = vee * scale[..., None]
    if np.any(near_pi):
        # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
        Rp = R[near_pi]
        c = cos[near_pi][..., None, None]
        # Symmetric part: (R + R^T) / 2 = cos I + (1 - cos) a a^T, free of the sin term.
        B = ((Rp + np.swapaxes(Rp, -1, -2)) / 2.0 - c * np.eye(3)) / (1.0 - c)
        col = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        axis = B[np.arange(len(Rp)), :, col]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        # Fix the sign from the (small) antisymmetric part where it is informative.
        sign = np.sign(np.sum(axis * vee[near_pi], axis=-1))
        sign = np.where(sign == 0, 1.0, sign)
        out[near_pi] = axis * (sign * theta[near_pi])[..., None]
    return out


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 3, 3) and (..., 3) -> (..., 4, 4)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Twist (..., 6) = (rho, phi) -> transform (..., 4, 4) (exact SE(3) exponential)."""
    xi = np.asarray(xi, dtype=np.float64)
    rho, phi = xi[..., :3], xi[..., 3:]
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    W = skew(phi)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    c = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (safe - np.sin(safe)) / safe**3)
    V = np.eye(3) + b * W + c * (W @ W)
    return make_transform(so3_exp(phi), (V @ rho[..., None])[..., 0])


def se3_log(T: np.ndarray) -> np.ndarray:
    """Transform (..., 4, 4) -> twist (..., 6) = (rho, phi); inverse of :func:`se3_exp`."""
    T = np.asarray(T, dtype=np.float64)
    phi = so3_log(T[..., :3, :3])
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    W = skew(phi)
    small = theta < 1e-6
    safe = np.where(small, 1.0, theta)
    half = safe / 2.0
    coef = np.where(small, 1.0 / 12.0, (1.0 - half * np.cos(half) / np.sin(half)) / safe**2)
    V_inv = np.eye(3) - 0.5 * W + coef * (W @ W)
    rho = (V_inv @ T[..., :3, 3, None])[..., 0]
    return np.concatenate([rho, phi], axis=-1)


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4)."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3, None])[..., 0])


def compose(*transforms: np.ndarray) -> np.ndarray:
    """``compose(A, B, C) = A @ B @ C`` (apply C first)."""
    out = np.asarray(transforms[0], dtype=np.float64)
    for T in transforms[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def geodesic_angle(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Rotational geodesic distance (radians, in [0, pi]) between (..., 3, 3) rotations.

    Accepts 4x4 transforms too (their rotation parts are used).
    """
    R1 = np.asarray(R1, dtype=np.float64)[..., :3, :3]
    R2 = np.asarray(R2, dtype=np.float64)[..., :3, :3]
    cos = (np.einsum("...ij,...ij->...", R1, R2) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation (SVD, determinant +1) to each (..., 3, 3) matrix."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, -1] *= d[..., None]
    return U @ Vt


def look_at_rotation(viewpoints: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Object-to-camera rotations of OpenCV cameras placed at ``viewpoints`` and looking at the origin.

    Args:
        viewpoints: (N, 3) camera centres in the object frame (any non-zero length).
        up: (3,) object-frame direction that should point up in the image (-y of the camera);
            defaults to +z, switching to +y for viewpoints (nearly) along z.

    Returns:
        (N, 3, 3) rotations R with x_cam = R @ x_obj (the translation is then (0, 0, distance)).
    """
    c = np.atleast_2d(np.asarray(viewpoints, dtype=np.float64))
    z = -c / np.linalg.norm(c, axis=-1, keepdims=True)  # camera z axis points at the origin
    if up is None:
        up_v = np.tile([0.0, 0.0, 1.0], (len(c), 1))
        along_z = np.abs(z[:, 2]) > 0.99
        up_v[along_z] = [0.0, 1.0, 0.0]
    else:
        up_v = np.tile(np.asarray(up, dtype=np.float64), (len(c), 1))
    x = np.cross(-up_v, z)  # image y (down) = -up
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    # Rows of R are the camera axes expressed in the object frame.
    return np.stack([x, y, z], axis=1)


def icosphere_vertices(subdivisions: int) -> np.ndarray:
    """Unit vertices of an icosphere: 12, 42, 162, 642 ... for 0, 1, 2, 3 subdivisions (trimesh's, in its order).

    Kept in the user cache after the first call: importing trimesh cost 0.7 s of every registration.
    """
    from .io_utils import cached_array

    def make() -> np.ndarray:
        import trimesh

        return np.asarray(trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0).vertices, np.float64)

    return cached_array(f"icosphere_{int(subdivisions)}", make)


def icosphere_viewpoints(n: int = 42) -> np.ndarray:
    """(n, 3) unit viewpoints: an icosphere's vertices when ``n`` is 12, 42, 162, 642, else a
    Fibonacci sphere (near-uniform for any n)."""
    for level in range(5):
        if 10 * 4**level + 2 == n:
            return icosphere_vertices(level)
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = np.pi * (1.0 + 5.0**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


def inplane_rotations(n: int = 12) -> np.ndarray:
    """(n, 3, 3) rotations about the camera's optical axis by 0, 360/n, ... degrees."""
    a = 2.0 * np.pi * np.arange(n) / n
    R = np.zeros((n, 3, 3))
    R[:, 0, 0] = np.cos(a)
    R[:, 0, 1] = -np.sin(a)
    R[:, 1, 0] = np.sin(a)
    R[:, 1, 1] = np.cos(a)
    R[:, 2, 2] = 1.0
    return R


def rotation_hypotheses(n_views: int = 42, n_inplane: int = 12) -> np.ndarray:
    """(n_views * n_inplane, 3, 3) object-to-camera rotations: icosphere look-at x in-plane."""
    Rv = look_at_rotation(icosphere_viewpoints(n_views))
    Rin = inplane_rotations(n_inplane)
    return (Rin[None, :] @ Rv[:, None]).reshape(-1, 3, 3)


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) rotations uniform on SO(3) (from uniform unit quaternions)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)
