"""Appearance that does not flatter: real-camera lighting and image formation for synthetic frames.

Rendered colours match the model's texture exactly, which flatters any appearance term of a pose
engine; real RGB-D frames (YCB-Video, YCBInEOAT) do not. This module draws, from a sequence's
seed, what a real capture varies, and applies the camera side in numpy after the render (depth
and masks come from the exact geometry pass and are never touched):

- **lighting** (:class:`LightSetup`, rendered by Blender through :meth:`.scene.RenderScene.set_light_rig`):
  key-light direction (azimuth, elevation), overall intensity and key colour temperature. The
  references get a setup of their own (a different capture: at least ``ref_min_*`` away from the
  test frames' in azimuth, temperature and intensity); the test frames get a per-sequence setup
  that drifts smoothly over the sequence (one low-frequency sinusoid per parameter).
- **camera / ISP** (:func:`apply_camera`), in this order, on the 8-bit sRGB render:
  1. sRGB -> linear;
  2. motion blur along the image motion of the object centre, where it moved at least
     ``min_blur_px`` during the exposure (``exposure`` = fraction of the frame interval the
     shutter is open);
  3. gain (exposure / ISO, slowly varying) and white balance: the camera corrects for an
     illuminant of ``wb_k`` = key temperature off by an auto-white-balance error, so the residual cast
     is the error's (and the neutral fill is over- or under-corrected, as under mixed light); the
     error is in mired (1e6 / K), the unit in which a colour-temperature error looks the same
     size at 3000 K and at 7000 K;
  4. linear -> sRGB, then a tone-curve exponent ``gamma`` on the encoded value;
  5. sensor noise in 8-bit units: Gaussian with variance ``read_sigma^2 + shot * v`` (read noise
     plus a shot-like term growing with the value v), rounded to uint8.

Every drawn value goes to ``meta.json`` through :meth:`AppearancePlan.to_dict`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .scene import LightRig

# CIE XYZ -> linear sRGB (D65), IEC 61966-2-1.
XYZ_TO_SRGB = np.array([[3.2404542, -1.5371385, -0.4985314],
                        [-0.9692660, 1.8760108, 0.0415560],
                        [0.0556434, -0.2040259, 1.0572252]])
LUMA = np.array([0.2126, 0.7152, 0.0722])  # linear sRGB luminance weights
NEUTRAL_K = 6500.0  # the temperature that renders as the old, white studio light


@dataclass(frozen=True)
class AppearanceRanges:
    """What is drawn and from which range (uniform unless noted). Units in the names."""

    temperature_k: tuple[float, float] = (3000.0, 7000.0)
    """key light colour temperature (tungsten 3000 K to overcast daylight 7000 K)"""
    azimuth_deg: tuple[float, float] = (-180.0, 180.0)
    """key light direction about the world z axis"""
    elevation_deg: tuple[float, float] = (15.0, 75.0)
    """key light height above the horizontal"""
    intensity: tuple[float, float] = (0.75, 1.25)
    """overall light strength (1 = the old studio light)"""
    ref_min_azimuth_deg: float = 60.0
    """references: key azimuth at least this far from the test frames' base"""
    ref_min_temperature_k: float = 1000.0
    """references: key temperature at least this far from the test frames' base"""
    ref_min_intensity: float = 0.15
    """references: intensity at least this far from the test frames' base"""
    drift_azimuth_deg: float = 30.0
    """test frames: largest drift amplitude of each parameter over the sequence ..."""
    drift_elevation_deg: float = 10.0
    drift_intensity: float = 0.10
    """... relative to the base"""
    drift_temperature_k: float = 400.0
    drift_cycles: tuple[float, float] = (0.3, 1.0)
    """drift frequency in cycles per sequence (slow: no flicker)"""
    gain: tuple[float, float] = (0.8, 1.2)
    """camera gain (exposure x ISO) per capture; drifts by +- drift_gain (relative), clipped to gain_limits"""
    drift_gain: float = 0.08
    gain_limits: tuple[float, float] = (0.7, 1.3)
    wb_error_mired: tuple[float, float] = (-20.0, 20.0)
    """auto white balance error: the camera corrects for 1e6 / (1e6 / key temperature + this)
    (+-20 mired: +-1100 K at 7000 K, +-190 K at 3000 K)"""
    drift_wb_mired: float = 5.0
    gamma: tuple[float, float] = (0.9, 1.1)
    """tone-curve exponent on the sRGB-encoded value, per capture"""
    read_sigma: tuple[float, float] = (2.0, 4.0)
    """Gaussian read noise, 8-bit units, per capture"""
    shot: tuple[float, float] = (0.01, 0.05)
    """shot-like noise: variance per unit of 8-bit value (at v = 255: sigma 1.6 to 3.6)"""
    exposure: tuple[float, float] = (0.2, 0.5)
    """shutter time as a fraction of the frame interval (1/150 to 1/60 s at 30 fps)"""
    min_blur_px: float = 1.0
    """no blur below this blur length (pixels)"""

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class LightSetup:
    """One light setup: the key light's direction, colour temperature and the overall strength."""

    azimuth_deg: float
    elevation_deg: float
    intensity: float
    temperature_k: float


@dataclass(frozen=True)
class FrameAppearance:
    """Everything that makes one view's RGB: its light and its camera settings."""

    light: LightSetup
    gain: float
    wb_k: float
    """illuminant temperature the camera's white balance corrects for"""
    gamma: float
    read_sigma: float
    shot: float
    blur_px: tuple[float, float] = (0.0, 0.0)
    """(dx, dy) blur vector in pixels (the motion during the exposure); (0, 0) = none"""


# ----------------------------------------------------------------------------- colour

def planck_xy(temperature_k: float) -> np.ndarray:
    """(2,) CIE 1931 xy of a black body (Kim et al. 2002 cubic spline, 1667-25000 K, ~1e-3 accurate)."""
    T = float(np.clip(temperature_k, 1667.0, 25000.0))
    if T <= 4000.0:
        x = -0.2661239e9 / T**3 - 0.2343589e6 / T**2 + 0.8776956e3 / T + 0.179910
    else:
        x = -3.0258469e9 / T**3 + 2.1070379e6 / T**2 + 0.2226347e3 / T + 0.240390
    if T <= 2222.0:
        y = -1.1063814 * x**3 - 1.34811020 * x**2 + 2.18555832 * x - 0.20219683
    elif T <= 4000.0:
        y = -0.9549476 * x**3 - 1.37418593 * x**2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x**3 - 5.87338670 * x**2 + 3.75112997 * x - 0.37001483
    return np.array([x, y])


def _xy_to_linear_srgb(xy: np.ndarray) -> np.ndarray:
    x, y = xy
    return XYZ_TO_SRGB @ np.array([x / y, 1.0, (1.0 - x - y) / y])


def kelvin_tint(temperature_k: float) -> np.ndarray:
    """(3,) linear sRGB colour of a black body at ``temperature_k``, relative to NEUTRAL_K (which
    gives (1, 1, 1)), scaled to unit luminance (so a change of temperature keeps the brightness)."""
    rgb = _xy_to_linear_srgb(planck_xy(temperature_k)) / _xy_to_linear_srgb(planck_xy(NEUTRAL_K))
    return rgb / float(LUMA @ rgb)


def white_balance_gains(camera_k: float) -> np.ndarray:
    """(3,) per-channel gains (green = 1) of a camera that white-balances for an illuminant of
    ``camera_k``: they turn a grey surface lit by a black body at that temperature neutral."""
    g = 1.0 / kelvin_tint(camera_k)
    return g / g[1]


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear (IEC 61966-2-1), same shape, float32."""
    c = np.asarray(encoded, np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear values (clipped to [0, 1]) -> sRGB-encoded [0, 1], same shape, float32."""
    c = np.clip(np.asarray(linear, np.float32), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055).astype(np.float32)


def light_rig(light: LightSetup) -> LightRig:
    """The Blender light rig of a setup: a key light from (azimuth, elevation) tinted by its
    temperature, a dim neutral fill from the opposite side, a little neutral ambient; strengths
    chosen so that intensity 1 at NEUTRAL_K is about as bright as Blender's default studio light."""
    az, el = np.deg2rad(light.azimuth_deg), np.deg2rad(light.elevation_deg)
    key = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    fill = np.array([-np.cos(az) * 0.8, -np.sin(az) * 0.8, 0.6])
    fill /= np.linalg.norm(fill)
    return LightRig(directions=(tuple(key), tuple(fill)),
                    colors=(tuple(0.55 * kelvin_tint(light.temperature_k)), (0.12, 0.12, 0.12)),
                    ambient=(0.03, 0.03, 0.03), intensity=float(light.intensity),
                    background_tint=tuple(float(light.intensity) * kelvin_tint(light.temperature_k)))


# ----------------------------------------------------------------------------- camera

def apply_gain_wb(linear: np.ndarray, gain: float, wb: np.ndarray) -> np.ndarray:
    """(H, W, 3) linear -> linear * gain * wb (3,), float32 (not clipped: highlights saturate later)."""
    return (np.asarray(linear, np.float32) * (np.float32(gain) * np.asarray(wb, np.float32))).astype(np.float32)


def apply_gamma(encoded: np.ndarray, gamma: float) -> np.ndarray:
    """Tone-curve jitter on encoded values in [0, 1]: v -> v ** gamma (gamma > 1 darkens mid-tones)."""
    return np.power(np.clip(np.asarray(encoded, np.float32), 0.0, 1.0), np.float32(gamma))


def add_sensor_noise(values: np.ndarray, rng: np.random.Generator, read_sigma: float, shot: float) -> np.ndarray:
    """(H, W, 3) values in 8-bit units (float) -> noisy uint8: Gaussian with variance
    read_sigma^2 + shot * v per pixel and channel, rounded and clipped to 0..255."""
    v = np.asarray(values, np.float32)
    sigma = np.sqrt(np.float32(read_sigma) ** 2 + np.float32(shot) * np.clip(v, 0.0, None))
    noisy = v + sigma * rng.standard_normal(v.shape, dtype=np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def blur_kernel(vec_px: tuple[float, float]) -> np.ndarray:
    """(n, n) float32 kernel (sum 1) of a uniform motion along the segment -vec/2 .. vec/2 (pixels,
    x right, y down), bilinearly splatted from 8 samples per pixel of length."""
    dx, dy = float(vec_px[0]), float(vec_px[1])
    length = float(np.hypot(dx, dy))
    r = int(np.ceil(length / 2)) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float64)
    m = max(2, int(np.ceil(8 * length)))
    for s in np.linspace(-0.5, 0.5, m):
        x, y = r + s * dx, r + s * dy
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return (k / k.sum()).astype(np.float32)


def motion_blur(linear: np.ndarray, vec_px: tuple[float, float], moving: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) linear image blurred along ``vec_px`` where things moved.

    ``moving`` (H, W) bool: the pixels of what moved (None = everything, a moving camera); the
    blurred image is blended in over them, dilated by the blur length and feathered, since a
    moving object smears over the still background around it.
    """
    import cv2

    img = np.asarray(linear, np.float32)
    blurred = cv2.filter2D(img, -1, blur_kernel(vec_px), borderType=cv2.BORDER_REPLICATE)
    if moving is None:
        return blurred
    r = int(np.ceil(np.hypot(*vec_px) / 2)) + 1
    alpha = cv2.dilate(moving.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(np.float32)
    alpha = cv2.GaussianBlur(alpha, (2 * r + 1, 2 * r + 1), 0)[..., None]
    return (alpha * blurred + (1 - alpha) * img).astype(np.float32)


_DECODE_LUT = srgb_to_linear(np.arange(256) / 255.0)


def apply_camera(rgb: np.ndarray, fa: FrameAppearance, rng: np.random.Generator,
                 moving: np.ndarray | None = None, min_blur_px: float = 1.0) -> np.ndarray:
    """The camera side of one view: (H, W, 3) uint8 sRGB render -> (H, W, 3) uint8 as a real
    camera would record it (steps 1-5 of the module docstring). ``moving``: see :func:`motion_blur`."""
    lin = _DECODE_LUT[np.asarray(rgb, np.uint8)]  # the same values as srgb_to_linear(rgb / 255), 5x faster
    if np.hypot(*fa.blur_px) >= min_blur_px:
        lin = motion_blur(lin, fa.blur_px, moving)
    lin = apply_gain_wb(lin, fa.gain, white_balance_gains(fa.wb_k))
    enc = apply_gamma(linear_to_srgb(lin), fa.gamma)
    return add_sensor_noise(enc * 255.0, rng, fa.read_sigma, fa.shot)


# ----------------------------------------------------------------------------- draws

def _uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _away(rng: np.random.Generator, lo_hi: tuple[float, float], base: float, min_gap: float) -> float:
    """Uniform on the part of [lo, hi] at least ``min_gap`` from ``base`` (the farther side if one is empty)."""
    lo, hi = lo_hi
    below, above = (lo, base - min_gap), (base + min_gap, hi)
    lens = np.array([max(0.0, below[1] - below[0]), max(0.0, above[1] - above[0])])
    if lens.sum() <= 0:
        return lo if base - lo > hi - base else hi
    u = rng.uniform(0.0, lens.sum())
    return below[0] + u if u < lens[0] else above[0] + (u - lens[0])


def _drift(rng: np.random.Generator, n: int, max_amplitude: float, cycles: tuple[float, float]) -> tuple[np.ndarray, dict]:
    """(n,) smooth drift a sin(2 pi f t + phi), t in [0, 1] over the sequence; and its description."""
    a = float(rng.uniform(0.5, 1.0)) * max_amplitude
    f = _uniform(rng, cycles)
    phi = float(rng.uniform(0.0, 2 * np.pi))
    t = np.linspace(0.0, 1.0, n)
    return a * np.sin(2 * np.pi * f * t + phi), {"amplitude": round(a, 6), "cycles": round(f, 6), "phase": round(phi, 6)}


def _wb_k(light_k, error_mired):
    """The temperature a camera white-balances for: the light's, off by ``error_mired``."""
    return 1e6 / (1e6 / np.asarray(light_k, np.float64) + np.asarray(error_mired, np.float64))


def image_motion(obj2cam: np.ndarray, center: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) pixels per frame of the projected object centre (central differences; one-sided at
    the ends; zeros for a single frame). ``obj2cam`` (N, 4, 4), ``center`` (3,) in the object frame."""
    c = np.einsum("nij,j->ni", obj2cam[:, :3, :3], center) + obj2cam[:, :3, 3]
    uv = (c[:, :2] / c[:, 2:3]) * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
    if len(uv) < 2:
        return np.zeros((len(uv), 2))
    return np.gradient(uv, axis=0)


@dataclass
class AppearancePlan:
    """The drawn appearance of a sequence: one :class:`FrameAppearance` per reference and per test frame."""

    ranges: AppearanceRanges
    refs: list[FrameAppearance]
    frames: list[FrameAppearance]
    drift: dict = field(default_factory=dict)
    base: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The ``meta.json["appearance"]`` block: ranges, the references' setup, the test frames'
        base, drift and per-frame values (rounded for reading; the draws themselves are exact)."""
        def cap(fa: FrameAppearance) -> dict:
            return {"light": {k: round(v, 6) for k, v in asdict(fa.light).items()},
                    "gain": round(fa.gain, 6), "wb_k": round(fa.wb_k, 3), "gamma": round(fa.gamma, 6),
                    "read_sigma": round(fa.read_sigma, 6), "shot": round(fa.shot, 6)}

        per = {
            **{k: [round(getattr(f.light, k), 4) for f in self.frames] for k in asdict(self.frames[0].light)},
            "gain": [round(f.gain, 4) for f in self.frames],
            "wb_k": [round(f.wb_k, 1) for f in self.frames],
            "blur_px": [[round(f.blur_px[0], 3), round(f.blur_px[1], 3)] for f in self.frames],
        } if self.frames else {}
        return {
            "mode": "real",
            "ranges": self.ranges.to_dict(),
            "order": "srgb->linear, motion blur, gain x white balance, linear->srgb, ^gamma, + noise (8-bit units)",
            "refs": cap(self.refs[0]) if self.refs else None,
            "frames": {"base": self.base, "drift": self.drift, "per_frame": per,
                       "blurred_frames": int(sum(np.hypot(*f.blur_px) >= self.ranges.min_blur_px for f in self.frames))},
        }


def plan_appearance(rng: np.random.Generator, n_frames: int, n_refs: int, motion_px: np.ndarray,
                    ranges: AppearanceRanges = AppearanceRanges()) -> AppearancePlan:
    """Draw the appearance of a sequence.

    Args:
        rng: the sequence's appearance stream (same state, same plan).
        n_frames, n_refs: test frames and references.
        motion_px: (n_frames, 2) image motion of the object centre per frame (:func:`image_motion`).
    Returns:
        the plan; references share one setup (one capture, no motion), test frames drift.
    """
    R = ranges
    base = LightSetup(_uniform(rng, R.azimuth_deg), _uniform(rng, R.elevation_deg),
                      _uniform(rng, R.intensity), _uniform(rng, R.temperature_k))
    d_az = float(rng.uniform(R.ref_min_azimuth_deg, 180.0)) * (1 if rng.random() < 0.5 else -1)
    ref_light = LightSetup(float((base.azimuth_deg + d_az + 180.0) % 360.0 - 180.0), _uniform(rng, R.elevation_deg),
                           _away(rng, R.intensity, base.intensity, R.ref_min_intensity),
                           _away(rng, R.temperature_k, base.temperature_k, R.ref_min_temperature_k))

    def capture() -> dict:
        return {"gain": _uniform(rng, R.gain), "wb_error_mired": _uniform(rng, R.wb_error_mired),
                "gamma": _uniform(rng, R.gamma), "read_sigma": _uniform(rng, R.read_sigma),
                "shot": _uniform(rng, R.shot), "exposure": _uniform(rng, R.exposure)}

    ref_cam, cam = capture(), capture()
    refs = [FrameAppearance(ref_light, ref_cam["gain"], float(_wb_k(ref_light.temperature_k, ref_cam["wb_error_mired"])),
                            ref_cam["gamma"], ref_cam["read_sigma"], ref_cam["shot"])] * n_refs
    n = n_frames
    drifts = {}
    d = {}
    for name, amp in (("azimuth_deg", R.drift_azimuth_deg), ("elevation_deg", R.drift_elevation_deg),
                      ("intensity", R.drift_intensity), ("temperature_k", R.drift_temperature_k),
                      ("gain", R.drift_gain), ("wb_mired", R.drift_wb_mired)):
        d[name], drifts[name] = _drift(rng, n, amp, R.drift_cycles)
    az = base.azimuth_deg + d["azimuth_deg"]
    el = np.clip(base.elevation_deg + d["elevation_deg"], 5.0, 85.0)
    inten = base.intensity * (1.0 + d["intensity"])
    temp = np.clip(base.temperature_k + d["temperature_k"], *R.temperature_k)
    gain = np.clip(cam["gain"] * (1.0 + d["gain"]), *R.gain_limits)
    wb = _wb_k(temp, cam["wb_error_mired"] + d["wb_mired"])
    blur = np.asarray(motion_px, np.float64).reshape(n, 2) * cam["exposure"]
    frames = [FrameAppearance(LightSetup(float(az[k]), float(el[k]), float(inten[k]), float(temp[k])),
                              float(gain[k]), float(wb[k]), cam["gamma"], cam["read_sigma"], cam["shot"],
                              (float(blur[k, 0]), float(blur[k, 1])))
              for k in range(n)]
    drifts["intensity"]["relative"] = True
    drifts["gain"]["relative"] = True
    base_d = {"light": {k: round(v, 6) for k, v in asdict(base).items()},
              "camera": {k: round(v, 6) for k, v in cam.items()}}
    plan = AppearancePlan(R, refs, frames, drifts, base_d)
    plan.base["refs_camera"] = {k: round(v, 6) for k, v in ref_cam.items()}
    return plan
