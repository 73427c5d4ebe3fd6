"""``render.appearance``: the camera transforms against closed forms and published colorimetry (no
Blender), and ``synth --appearance real`` against ``clean`` on small renders: only the RGB changes,
references and test frames are lit differently, and ``clean`` reproduces the output from before
the appearance model (statistics recorded with commit 4a575d3)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from uapose.render import appearance as ap

REPO = Path(__file__).resolve().parents[1]
MUSTARD = REPO / "assets" / "006_mustard_bottle" / "006_mustard_bottle.obj"

# Published CIE 1931 chromaticities: CIE illuminant A (a black body at 2856 K) and the Planckian
# locus at 5000 K and 6500 K.
PLANCK_XY = {2856.0: (0.44757, 0.40745), 5000.0: (0.34510, 0.35162), 6500.0: (0.31352, 0.32363)}
# XYZ -> linear sRGB, written out here (IEC 61966-2-1) rather than taken from the module.
M_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])


def _rgb_of_xy(x: float, y: float) -> np.ndarray:
    return M_SRGB @ np.array([x / y, 1.0, (1 - x - y) / y])


def _decode(v8: np.ndarray) -> np.ndarray:
    """sRGB 8-bit -> linear, the standard formula."""
    c = np.asarray(v8, np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


# ------------------------------------------------------------------ closed forms (no Blender)

def test_planck_chromaticity_matches_published_values():
    for T, xy in PLANCK_XY.items():
        np.testing.assert_allclose(ap.planck_xy(T), xy, atol=1.5e-3)
    np.testing.assert_allclose(ap.kelvin_tint(6500.0), [1, 1, 1], atol=1e-9)


def test_white_balance_on_a_grey_patch_gives_the_expected_channel_ratio():
    # A camera white-balancing for tungsten (2856 K) on a neutrally rendered grey patch: linear
    # channel ratios = the inverse of the black body's colour relative to 6500 K.
    grey = np.full((8, 8, 3), 128, np.uint8)
    lin = ap.srgb_to_linear(grey / 255.0)
    out = np.rint(ap.linear_to_srgb(ap.apply_gain_wb(lin, 1.0, ap.white_balance_gains(2856.0))) * 255)
    m = _decode(out).mean(axis=(0, 1))
    tint = _rgb_of_xy(*PLANCK_XY[2856.0]) / _rgb_of_xy(*PLANCK_XY[6500.0])
    expected = (1 / tint) / (1 / tint[1])
    np.testing.assert_allclose(m / m[1], expected, rtol=0.03)
    assert m[2] / m[1] > 1.5 and m[0] / m[1] < 0.75  # tungsten white balance on daylight: blue cast
    np.testing.assert_allclose(m[1], _decode(128), rtol=0.01)  # green gain 1
    # Gain is a plain scale of the linear values.
    g = ap.apply_gain_wb(lin, 1.2, np.ones(3))
    np.testing.assert_allclose(g, 1.2 * _decode(128) * np.ones_like(g), rtol=1e-3)


def test_gamma_on_a_ramp():
    ramp = np.arange(256, dtype=np.float64) / 255.0
    for gamma in (0.9, 1.0, 1.1):
        np.testing.assert_allclose(ap.apply_gamma(ramp, gamma), ramp ** gamma, atol=1e-6)
    assert abs(float(ap.apply_gamma(np.array(0.5), 1.1)) - 0.466516) < 1e-5  # 0.5 ** 1.1
    # sRGB round trip is the identity on 8-bit values.
    np.testing.assert_array_equal(np.rint(ap.linear_to_srgb(ap.srgb_to_linear(ramp)) * 255), np.arange(256))


def test_noise_std_on_flat_images_matches_the_setting():
    rng = np.random.default_rng(0)
    for v, read, shot in ((50.0, 3.0, 0.04), (200.0, 2.0, 0.05), (120.0, 4.0, 0.0)):
        noisy = ap.add_sensor_noise(np.full((200, 200, 3), v), rng, read, shot).astype(np.float64)
        expected = np.sqrt(read**2 + shot * v + 1 / 12)  # Gaussian + rounding to integers
        assert abs(noisy.mean() - v) < 0.05
        assert abs(noisy.std() / expected - 1) < 0.03, (v, noisy.std(), expected)


def test_blur_kernel_is_a_segment_of_the_motion():
    for vec in ((6.0, 0.0), (3.0, -4.0)):
        k = ap.blur_kernel(vec).astype(np.float64)
        r = k.shape[0] // 2
        yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
        assert abs(k.sum() - 1) < 1e-5
        assert abs((k * xx).sum()) < 1e-6 and abs((k * yy).sum()) < 1e-6  # centred
        L = np.hypot(*vec)
        u = np.array(vec) / L
        along = xx * u[0] + yy * u[1]
        across = -xx * u[1] + yy * u[0]
        # A uniform segment of length L: variance L^2 / 12 along it (+ the bilinear splat's 1/6
        # px^2 and the sampling's endpoints: < 0.35); a length of L + 1 px would give L^2/12 + L/6.
        assert L**2 / 12 <= (k * along**2).sum() <= L**2 / 12 + 0.35
        assert (k * across**2).sum() < 0.35
    # Blurring a vertical edge horizontally by 6 px turns it into a ramp ~6 px wide; a still
    # region (moving = False far from the edge) keeps its pixels.
    img = np.zeros((20, 40, 3), np.float32)
    img[:, 20:] = 1.0
    out = ap.motion_blur(img, (6.0, 0.0))
    row = out[10, :, 0]
    assert np.sum((row > 0.02) & (row < 0.98)) in (5, 6, 7)
    moving = np.zeros((20, 40), bool)
    moving[:, 15:25] = True
    part = ap.motion_blur(img, (6.0, 0.0), moving)
    np.testing.assert_array_equal(part[:, :8], img[:, :8])
    np.testing.assert_array_equal(part[:, 33:], img[:, 33:])


def test_image_motion_of_a_translating_object():
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    T = np.repeat(np.eye(4)[None], 5, axis=0)
    T[:, 2, 3] = 0.5
    T[:, 0, 3] = 0.002 * np.arange(5)  # 2 mm per frame sideways at 0.5 m: 2.4 px per frame
    np.testing.assert_allclose(ap.image_motion(T, np.zeros(3), K), [[2.4, 0.0]] * 5, atol=1e-9)


def test_draws_stay_in_their_ranges_and_refs_differ():
    R = ap.AppearanceRanges()
    for seed in range(40):
        plan = ap.plan_appearance(np.random.default_rng(seed), 60, 2, np.zeros((60, 2)), R)
        base = plan.frames[0].light
        ref = plan.refs[0].light
        assert plan.refs[0] == plan.refs[1]  # one capture for the references
        dz = abs((ref.azimuth_deg - plan.base["light"]["azimuth_deg"] + 180) % 360 - 180)
        assert dz >= R.ref_min_azimuth_deg - 1e-6
        assert abs(ref.temperature_k - plan.base["light"]["temperature_k"]) >= R.ref_min_temperature_k - 1e-6
        assert abs(ref.intensity - plan.base["light"]["intensity"]) >= R.ref_min_intensity - 1e-6
        temps = np.array([f.light.temperature_k for f in plan.frames])
        gains = np.array([f.gain for f in plan.frames])
        assert temps.min() >= 3000 and temps.max() <= 7000 and ref.temperature_k >= 3000
        assert gains.min() >= 0.7 and gains.max() <= 1.3
        assert 0.9 <= plan.frames[0].gamma <= 1.1 and 2.0 <= plan.frames[0].read_sigma <= 4.0
        # Smooth drift: no jumps between frames (at most 1 cycle per sequence of amplitude A:
        # step <= 2 pi A / 59), yet the light does change over the sequence.
        assert np.abs(np.diff(temps)).max() <= 2 * np.pi * R.drift_temperature_k / 59 + 1e-6
        assert np.ptp(temps) > 0 or base.temperature_k in (3000, 7000)
        # The white balance error is a few tens of mired at most.
        err = 1e6 / np.array([f.wb_k for f in plan.frames]) - 1e6 / temps
        assert np.abs(err).max() <= 25.0 + 1e-6
    a = ap.plan_appearance(np.random.default_rng(3), 10, 1, np.zeros((10, 2))).to_dict()
    b = ap.plan_appearance(np.random.default_rng(3), 10, 1, np.zeros((10, 2))).to_dict()
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


# ------------------------------------------------------------------ synth (Blender, small)

# Pre-appearance output of these settings in clean mode (statistics of the decoded RGB recorded
# with commit 4a575d3, before this model existed): per-channel mean and std over the image.
CLEAN_BEFORE = {
    "refs/rgb/000000.png": ([86.471, 75.755, 66.853], [30.171, 38.041, 46.546]),
    "rgb/000000.png": ([83.367, 71.922, 62.507], [29.291, 36.95, 45.047]),
    "rgb/000001.png": ([83.009, 71.554, 62.921], [28.584, 36.6, 45.098]),
}


def _settings(out, **kw):
    from uapose.render.synth import SynthSettings

    # ref_spread 0 and no occluder: reference 0 sees the object exactly as test frame 0 does.
    base = dict(out=str(out), mesh=str(MUSTARD), frames=2, refs=1, width=160, height=120, distractors=0,
                quiet=True, max_texture=256, motion="robot", seed=5, ref_spread=0.0, occluder=False)
    base.update(kw)
    return SynthSettings(**base)


@pytest.fixture(scope="module")
def real_and_clean(tmp_path_factory):
    pytest.importorskip("bpy")
    from uapose.render.synth import synthesize

    real = synthesize(_settings(tmp_path_factory.mktemp("real") / "seq"))
    clean = synthesize(_settings(tmp_path_factory.mktemp("clean") / "seq", appearance="clean"))
    return real, clean


def _read_rgb(path: Path) -> np.ndarray:
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1].astype(np.float64)


def _read_mask(path: Path) -> np.ndarray:
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) > 0


def test_real_changes_rgb_only(real_and_clean):
    real, clean = real_and_clean
    meta = json.loads((real / "meta.json").read_text())
    assert meta["appearance"]["mode"] == "real" and meta["settings"]["appearance"] == "real"
    for sub in ("depth", "masks", "annotated_poses", "refs/depth", "refs/masks", "refs/poses"):
        files = sorted((clean / sub).iterdir())
        assert files
        for f in files:
            assert f.read_bytes() == (real / sub / f.name).read_bytes(), f"{sub}/{f.name}"
    for name in ("rgb/000000.png", "rgb/000001.png", "refs/rgb/000000.png"):
        a, b = _read_rgb(real / name), _read_rgb(clean / name)
        assert np.abs(a - b).mean() > 3.0, name
        # Not just a global scale: the noise leaves flat background pixels differing from their neighbours.
        assert np.abs(np.diff(a[:10], axis=1)).mean() > np.abs(np.diff(b[:10], axis=1)).mean() + 1.0


def test_references_and_test_frames_are_lit_differently(real_and_clean):
    real, clean = real_and_clean
    meta = json.loads((real / "meta.json").read_text())["appearance"]
    ref, base = meta["refs"]["light"], meta["frames"]["base"]["light"]
    assert abs(ref["temperature_k"] - base["temperature_k"]) >= 1000
    assert abs((ref["azimuth_deg"] - base["azimuth_deg"] + 180) % 360 - 180) >= 60

    def stats(root: Path, rgb: str, mask: str, both: np.ndarray) -> np.ndarray:
        x = _read_rgb(root / rgb)[both]
        chroma = x / x.sum(axis=1, keepdims=True).clip(1)
        return np.concatenate([chroma.mean(0)[[0, 2]], [x.mean() / 255]])  # r, b chromaticity; brightness

    both = _read_mask(clean / "masks/000000.png") & _read_mask(clean / "refs/masks/000000.png")
    assert both.sum() > 300  # the same view of the object in both
    d = {}
    for name, root in (("real", real), ("clean", clean)):
        d[name] = np.abs(stats(root, "refs/rgb/000000.png", "", both) - stats(root, "rgb/000000.png", "", both))
    print("ref vs frame 0 |d(r chroma, b chroma, brightness)|:", d)
    assert d["clean"][:2].max() < 0.005  # the old studio light is white for both
    # Measured here: real 0.029 / 0.026 (clean 0.003 / 0.003); brightness 0.084 (clean 0.031, the jitter).
    assert d["real"][:2].max() > 0.015
    assert d["real"][:2].max() > 3 * d["clean"][:2].max()


def test_clean_reproduces_the_output_before_the_appearance_model(real_and_clean):
    _, clean = real_and_clean
    assert json.loads((clean / "meta.json").read_text())["appearance"] == {"mode": "clean"}
    for name, (mean, std) in CLEAN_BEFORE.items():
        x = _read_rgb(clean / name).reshape(-1, 3)
        print(name, hashlib.sha256(x.astype(np.uint8).tobytes()).hexdigest()[:16])
        np.testing.assert_allclose(x.mean(0), mean, atol=0.01)
        np.testing.assert_allclose(x.std(0), std, atol=0.01)


def test_light_rig_directions_are_world_directions():
    # Workbench's studio lights live in a y-up frame; the rig takes world directions (z up). A
    # table top (normal +z) and a wall (normal -y), each lit from along its normal, from the side
    # and from behind, with the key light only.
    pytest.importorskip("bpy")
    from uapose.core.se3 import make_transform, so3_exp
    from uapose.render.assets import default_intrinsics
    from uapose.render.motion import look_at_camera
    from uapose.render.passes import render_passes
    from uapose.render.props import table
    from uapose.render.scene import LightRig, RenderScene

    K = default_intrinsics(64, 48)
    with RenderScene(K, 64, 48, name="uapose_test_rig") as rs:
        rs.add(table(seed=0), "plane", 2)
        for pose, eye, normal, side in ((np.eye(4), (0.0, -0.3, 0.5), (0, 0, 1), (1, 0, 0)),
                                        (make_transform(so3_exp(np.array([np.pi / 2, 0, 0])), np.zeros(3)),
                                         (0.1, -0.6, 0.1), (0, -1, 0), (0, 0, 1))):
            rs.set_world_pose("plane", pose)
            rs.set_camera(look_at_camera(np.array(eye), [0.0, 0.0, 0.0]))
            level = {}
            for name, d in (("along", normal), ("side", side), ("behind", tuple(-np.array(normal)))):
                rs.set_light_rig(LightRig(directions=(d,), colors=((0.6, 0.6, 0.6),)))
                rs.set_lighting(0.0, 1.0)
                p = render_passes(rs)
                m = p.mask(2)
                assert m.mean() > 0.5
                level[name] = p.rgb[m].mean()
            assert level["along"] > level["side"] + 20 > level["behind"] + 20, level
        rs.set_light_rig(None)
        assert rs.scene.display.shading.studio_light == "Default"
    import bpy

    assert not [s.name for s in bpy.context.preferences.studio_lights if "uapose_test_rig" in s.name]
