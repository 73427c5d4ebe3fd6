"""Mesh files: our PLY layout against trimesh's reader and writer, and the user cache of loaded meshes."""

import numpy as np
import pytest
import trimesh

from uapose.core import mesh as M
from uapose.core.errors import UserError
from uapose.core.io_utils import cached_array


@pytest.fixture(autouse=True)
def user_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv(M.MESH_CACHE_ENV, raising=False)


def _mesh(rng) -> M.ObjectMesh:
    box = trimesh.creation.box((0.1, 0.06, 0.04))
    n = len(box.vertices)
    return M.ObjectMesh(box.vertices, box.faces, rng.integers(0, 256, (n, 3), dtype=np.uint8),
                        rng.uniform(0, 1, n).astype(np.float32))


def _same(a: M.ObjectMesh, b: M.ObjectMesh) -> None:
    for name in ("vertices", "faces", "colors", "uncertainty"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def test_saved_ply_reads_back_in_trimesh_and_trimesh_export_reads_in_ours(tmp_path, rng):
    m = _mesh(rng)
    m.save_ply(tmp_path / "ours.ply")
    t = trimesh.load(tmp_path / "ours.ply", process=False)
    np.testing.assert_array_equal(np.asarray(t.vertices, np.float32), m.vertices)
    np.testing.assert_array_equal(t.faces, m.faces)
    np.testing.assert_array_equal(np.asarray(t.visual.vertex_colors)[:, :3], m.colors)
    np.testing.assert_array_equal(t.metadata["_ply_raw"]["vertex"]["data"]["uncertainty"], m.uncertainty)
    m.to_trimesh().export(tmp_path / "trimesh.ply")  # what save_ply wrote before it had its own writer
    _same(M.load_mesh(tmp_path / "trimesh.ply"), m)
    _same(M.load_mesh(tmp_path / "ours.ply"), m)


def test_bad_own_ply_names_the_file(tmp_path, rng):
    m = _mesh(rng)
    m.save_ply(tmp_path / "bad.ply")
    data = bytearray((tmp_path / "bad.ply").read_bytes())
    data[-4:] = np.int32(10**6).tobytes()  # the last face points past the vertices
    (tmp_path / "bad.ply").write_bytes(bytes(data))
    with pytest.raises(UserError, match="bad.ply"):
        M.load_mesh(tmp_path / "bad.ply")
    M.ObjectMesh(m.vertices, np.zeros((0, 3), np.int32)).save_ply(tmp_path / "empty.ply")
    with pytest.raises(UserError, match="empty.ply: no triangle mesh"):
        M.load_mesh(tmp_path / "empty.ply")


def test_a_loaded_mesh_comes_from_the_cache_until_a_file_beside_it_changes(tmp_path, rng, monkeypatch):
    src = tmp_path / "model"
    src.mkdir()
    _mesh(rng).to_trimesh().export(src / "box.glb")
    (src / "texture.png").write_bytes(b"stand-in")
    first = M.load_mesh(src / "box.glb")
    assert M.mesh_cache_file(src / "box.glb").is_file()
    calls = []
    real = M._load_with_trimesh
    monkeypatch.setattr(M, "_load_with_trimesh", lambda p: calls.append(p) or real(p))
    _same(M.load_mesh(src / "box.glb"), first)
    assert calls == []  # read from the cache
    (src / "texture.png").write_bytes(b"another texture")  # a material or texture beside it changed
    _same(M.load_mesh(src / "box.glb"), first)
    assert len(calls) == 1
    monkeypatch.setenv(M.MESH_CACHE_ENV, "0")
    assert M.mesh_cache_file(src / "box.glb") is None
    M.load_mesh(src / "box.glb")
    assert len(calls) == 2
    monkeypatch.delenv(M.MESH_CACHE_ENV)
    M.mesh_cache_file(src / "box.glb").write_bytes(b"ply\ndamaged")  # a damaged entry is read afresh
    _same(M.load_mesh(src / "box.glb"), first)
    assert len(calls) == 3


def test_cached_array_computes_once_and_recovers_from_a_damaged_file(tmp_path):
    calls = []

    def make():
        calls.append(1)
        return np.arange(6.0).reshape(2, 3)

    a, b = cached_array("thing", make), cached_array("thing", make)
    np.testing.assert_array_equal(a, b)
    assert len(calls) == 1
    (tmp_path / "cache" / "uapose" / "arrays" / "thing.npy").write_bytes(b"junk")
    np.testing.assert_array_equal(cached_array("thing", make), a)
    assert len(calls) == 2


def test_icosphere_viewpoints_are_trimeshs_in_its_order_from_the_cache_too(tmp_path, monkeypatch):
    from uapose.core.se3 import icosphere_vertices

    expected = trimesh.creation.icosphere(subdivisions=1, radius=1.0).vertices
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # an empty cache
    np.testing.assert_array_equal(icosphere_vertices(1), expected)  # computed
    assert (tmp_path / "uapose" / "arrays" / "icosphere_1.npy").is_file()

    def not_again(**kw):
        raise AssertionError("computed again instead of read from the cache")

    monkeypatch.setattr(trimesh.creation, "icosphere", not_again)
    np.testing.assert_array_equal(icosphere_vertices(1), expected)  # read back


def test_a_simplified_sphere_stays_on_the_sphere_and_keeps_its_colours_and_labels():
    """``simplified``: about the asked face count, vertices on the surface (the sphere's radius, a closed form),
    each kept vertex with the colour and seen / unseen label of the surface where it lies."""
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)  # 20480 faces
    v = np.asarray(sphere.vertices)
    colors = np.stack([(v[:, 0] / 0.05 + 1) * 127.5, np.full(len(v), 40.0), (v[:, 2] / 0.05 + 1) * 127.5], 1)
    mesh = M.ObjectMesh(v, sphere.faces, np.rint(colors).astype(np.uint8), (v[:, 2] > 0).astype(np.float32))
    small = M.simplified(mesh, 2000)
    assert 1800 <= len(small.faces) <= 2000 and len(small.vertices) < len(mesh.vertices)
    r = np.linalg.norm(small.vertices, axis=1)
    assert np.all(np.abs(r - 0.05) < 0.001)
    sv = small.vertices.astype(np.float64)
    expected = np.stack([(sv[:, 0] / 0.05 + 1) * 127.5, np.full(len(sv), 40.0), (sv[:, 2] / 0.05 + 1) * 127.5], 1)
    assert np.abs(small.colors - expected).max() < 12  # the mean of a few neighbours of a linear ramp
    away = np.abs(sv[:, 2]) > 0.008  # off the equator, the label is the side the vertex lies on
    np.testing.assert_array_equal(small.uncertainty[away] >= 0.5, sv[away, 2] > 0)
    closed = trimesh.Trimesh(small.vertices, small.faces, process=False)
    assert closed.is_watertight and closed.volume > 0.95 * (4 / 3) * np.pi * 0.05 ** 3
    assert M.simplified(mesh, 2000) is small  # once per mesh version
    assert M.simplified(mesh, 30000) is mesh  # nothing to cut
    mesh.uncertainty = np.zeros(len(v), np.float32)
    assert M.simplified(mesh, 2000) is not small
    with pytest.raises(ValueError, match="max_faces"):
        M.simplified(mesh, 0)


def test_simplifying_drops_vertices_that_no_face_uses():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    stray = np.full((10, 3), 1.0)  # unseen vertices in no face, far from the sphere
    n = len(sphere.vertices)
    mesh = M.ObjectMesh(np.concatenate([sphere.vertices, stray]), sphere.faces,
                        uncertainty=np.r_[np.zeros(n), np.ones(10)].astype(np.float32))
    small = M.simplified(mesh, 1000)
    assert len(small.faces) <= 1000 and np.linalg.norm(small.vertices, axis=1).max() < 0.051
    assert small.uncertainty.max() == 0.0
