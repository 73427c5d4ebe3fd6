"""``uapose bench-drift``: its error decomposition and start offsets against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from uapose.cli.bench_drift import drift, long_axis, parse_config, turned
from uapose.core.se3 import so3_exp


def _pose(rng) -> np.ndarray:
    G = np.eye(4)
    G[:3, :3] = so3_exp(rng.normal(size=3))
    G[:3, 3] = rng.normal(size=3) * 0.1 + [0, 0, 0.6]
    return G


@pytest.mark.parametrize("degrees", [7.0, -12.5, 0.0])
def test_a_turn_about_the_axis_is_reported_with_its_sign_and_the_origin_shift(degrees):
    rng = np.random.default_rng(4)
    G = _pose(rng)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    center = np.array([0.03, -0.02, 0.05])
    about, angle, mm = drift(turned(G, axis, center, degrees), G, axis)
    assert about == pytest.approx(degrees, abs=1e-6)
    assert angle == pytest.approx(abs(degrees), abs=1e-6)
    # The origin moves on a circle about the axis through the centre: chord 2 r sin(theta / 2).
    r = np.linalg.norm(center - (center @ axis) * axis)
    assert mm == pytest.approx(2000 * r * abs(np.sin(np.radians(degrees) / 2)), rel=1e-6, abs=1e-9)


def test_a_turn_about_a_perpendicular_axis_is_not_counted_about_the_long_axis():
    rng = np.random.default_rng(5)
    G = _pose(rng)
    axis = np.array([0.0, 0.0, 1.0])
    about, angle, _ = drift(turned(G, np.array([1.0, 0.0, 0.0]), np.zeros(3), 9.0), G, axis)
    assert abs(about) < 1e-9 and angle == pytest.approx(9.0)


def test_long_axis_of_an_elongated_point_cloud():
    rng = np.random.default_rng(6)
    pts = rng.normal(size=(2000, 3)) * [0.01, 0.01, 0.08]
    R = so3_exp(np.array([0.3, -0.7, 0.2]))
    a = long_axis(pts @ R.T)
    assert abs(a @ (R @ [0.0, 0.0, 1.0])) > 0.99


def test_parse_config_casts_fields_and_names_bad_ones():
    name, kw = parse_config("strong:w_photo=3,iters-track=4,flip_test=false")
    assert name == "strong" and kw == {"w_photo": 3.0, "iters_track": 4, "flip_test": False}
    with pytest.raises(SystemExit, match="no field 'w_fotos'"):
        parse_config("x:w_fotos=1")
    with pytest.raises(SystemExit, match="expected NAME:key=value"):
        parse_config("nothing")
    with pytest.raises(SystemExit, match="w_unseen"):
        parse_config("x:w_unseen=2")
