"""Object and camera trajectories of the synthetic sequences (world frame: z up, table top z = 0).

- ``robot`` (YCBInEOAT-like): the object is held above the table and turns smoothly, mostly
  about the vertical with a tilting axis that keeps changing, through ``total_angle`` degrees
  (default 270) over the sequence, so its back comes into view; small smooth translations.
- ``hand`` (HO3D-like): faster, larger and irregular rotations about random, quickly changing
  axes (smooth random angular velocity) and larger, faster translations.
- ``static``: the object stands still on the table; the camera moves on an arc around it.

Every function returns world poses (N, 4, 4): object-to-world and OpenCV camera-to-world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.se3 import look_at_rotation, make_transform, so3_exp


@dataclass
class Trajectory:
    obj2world: np.ndarray
    """(N, 4, 4) object-to-world poses."""
    cam2world: np.ndarray
    """(N, 4, 4) OpenCV camera-to-world poses."""

    @property
    def obj2cam(self) -> np.ndarray:
        """(N, 4, 4) object-to-camera poses (ground truth)."""
        return np.linalg.inv(self.cam2world) @ self.obj2world


def look_at_camera(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) OpenCV camera-to-world pose of a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, np.float64)
    R = look_at_rotation((eye - np.asarray(target, np.float64))[None], up=np.asarray(up, np.float64))[0]
    # look_at_rotation gives world-to-camera rows for a camera at eye - target around the origin.
    return make_transform(R.T, eye)


def _smooth_noise(rng: np.random.Generator, n: int, dims: int, n_waves: int, max_freq: float) -> np.ndarray:
    """(n, dims) smooth random signals: sums of sinusoids of random frequency (cycles per
    sequence, up to ``max_freq``) and phase, normalised to unit standard deviation."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    out = np.zeros((n, dims))
    for _ in range(n_waves):
        f = rng.uniform(0.3, max_freq, dims)
        out += rng.normal(size=dims) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi, dims))
    return out / (out.std(axis=0, keepdims=True) + 1e-12)


def _integrate(omega: np.ndarray, R0: np.ndarray) -> np.ndarray:
    """World-frame angular steps (N, 3) (radians per frame, step 0 unused) -> rotations (N, 3, 3)."""
    R = np.empty((len(omega), 3, 3))
    R[0] = R0
    for k in range(1, len(omega)):
        R[k] = so3_exp(omega[k]) @ R[k - 1]
    return R


def _upright(rng: np.random.Generator, tilt_deg: float) -> np.ndarray:
    yaw = rng.uniform(-np.pi, np.pi)
    tilt = np.deg2rad(rng.uniform(-tilt_deg, tilt_deg, 2))
    return so3_exp(np.array([tilt[0], tilt[1], 0.0])) @ so3_exp(np.array([0.0, 0.0, yaw]))


def robot(n: int, center: np.ndarray, rng: np.random.Generator, total_angle: float = 270.0,
          hold_height: float = 0.22, camera_distance: float = 0.55) -> Trajectory:
    """Held object turning through ``total_angle`` degrees about changing axes; still camera.

    ``center`` (3,) is the object's bounding-box centre in its own frame: the trajectory moves
    that point, so the object stays in view whatever its origin.
    """
    t = np.linspace(0.0, 1.0, n)
    phase = rng.uniform(0, 2 * np.pi, 2)
    axis = np.stack([0.7 * np.sin(2 * np.pi * 0.9 * t + phase[0]),
                     0.5 * np.sin(2 * np.pi * 0.6 * t + phase[1]),
                     np.ones(n)], 1)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    # Angular speed eases in and out (slow start and end), integrating to total_angle.
    speed = np.sin(np.pi * t) ** 2 + 0.3
    speed *= np.deg2rad(total_angle) / speed[1:].sum()
    omega = axis * speed[:, None]
    R = _integrate(omega, _upright(rng, 15.0))
    wobble = 0.03 * _smooth_noise(rng, n, 3, 3, 1.5)
    p = np.array([0.0, -0.05, hold_height]) + wobble - wobble[0]
    obj = make_transform(R, p - R @ center)
    eye = np.array([0.0, -0.05 - camera_distance * np.cos(0.45), hold_height + camera_distance * np.sin(0.45)])
    cam = look_at_camera(eye, [0.0, -0.05, hold_height - 0.02])
    return Trajectory(obj, np.repeat(cam[None], n, axis=0))


def hand(n: int, center: np.ndarray, rng: np.random.Generator, deg_per_frame: float = 4.0,
         hold_height: float = 0.25, camera_distance: float = 0.5) -> Trajectory:
    """Hand-held object: irregular rotations about quickly changing axes, larger translations."""
    w = _smooth_noise(rng, n, 3, 6, 4.0)
    w[:, 2] += 0.8  # a bias about the vertical keeps the object turning round as well as tumbling
    w /= np.linalg.norm(w, axis=1, keepdims=True).mean()
    omega = w * np.deg2rad(deg_per_frame)
    R = _integrate(omega, _upright(rng, 25.0))
    shift = 0.05 * _smooth_noise(rng, n, 3, 4, 3.0)
    p = np.array([0.0, -0.05, hold_height]) + shift - shift[0]
    obj = make_transform(R, p - R @ center)
    eye = np.array([0.0, -0.05 - camera_distance * np.cos(0.35), hold_height + camera_distance * np.sin(0.35)])
    cam = look_at_camera(eye, [0.0, -0.05, hold_height])
    return Trajectory(obj, np.repeat(cam[None], n, axis=0))


def static(n: int, center: np.ndarray, rng: np.random.Generator, base_z: float = 0.0,
           sweep_deg: float = 120.0, camera_distance: float = 0.55) -> Trajectory:
    """Object standing on the table (yaw only, its lowest point ``base_z`` on the table top); the
    camera sweeps ``sweep_deg`` of azimuth around it while its elevation and distance vary gently."""
    yaw = rng.uniform(-np.pi, np.pi)
    R = so3_exp(np.array([0.0, 0.0, yaw]))
    obj = make_transform(R, np.array([0.0, 0.0, -base_z]))
    world_center = obj[:3, :3] @ center + obj[:3, 3]
    t = np.linspace(0.0, 1.0, n)
    az0 = rng.uniform(-np.pi, np.pi)
    az = az0 + np.deg2rad(sweep_deg) * (t - 0.5)
    el = np.deg2rad(30.0 + 10.0 * np.sin(2 * np.pi * 0.7 * t + rng.uniform(0, 2 * np.pi)))
    d = camera_distance * (1.0 + 0.08 * np.sin(2 * np.pi * 0.5 * t + rng.uniform(0, 2 * np.pi)))
    eye = world_center + np.stack([d * np.cos(el) * np.cos(az), d * np.cos(el) * np.sin(az), d * np.sin(el)], 1)
    jitter = 0.01 * _smooth_noise(rng, n, 3, 3, 2.0)
    cams = np.stack([look_at_camera(e, world_center + j) for e, j in zip(eye, jitter)])
    return Trajectory(np.repeat(obj[None], n, axis=0), cams)


MOTIONS = {"robot": robot, "hand": hand, "static": static}


def rotation_travel(obj2cam: np.ndarray) -> tuple[float, float]:
    """(summed frame-to-frame rotation, largest rotation from frame 0), in degrees, of (N, 4, 4) poses."""
    from ..core.se3 import geodesic_angle

    R = obj2cam[:, :3, :3]
    steps = geodesic_angle(R[1:], R[:-1])
    from_first = geodesic_angle(R, R[:1])
    return float(np.rad2deg(steps.sum())), float(np.rad2deg(from_first.max()))
