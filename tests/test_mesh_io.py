"""Mesh IO: round trips, UVs, weld map, and actionable errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from radmesh.errors import MeshError
from radmesh.mesh import Mesh, load_mesh, save_mesh

SEAM_OBJ = """v 0 0 0
v 1 0 0
v 0 1 0
v 1 1 0
vt 0 0
vt 1 0
vt 0 1
vt 1 1
vt 0.5 0.5
f 1/1 2/2 3/3
f 2/5 4/4 3/3
"""


def test_obj_uv_seam_welded_with_map(tmp_path: Path):
    p = tmp_path / "seam.obj"
    p.write_text(SEAM_OBJ)
    m = load_mesh(p, check=False)
    np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [1, 3, 2]])
    # trimesh splits vertex 1 (two UVs); the map numbers the file's four `v` lines
    assert m.input_vertex_index.tolist() == [0, 1, 2, 3]
    np.testing.assert_array_equal(m.corner_uvs[0], [[0, 0], [1, 0], [0, 1]])
    np.testing.assert_array_equal(m.corner_uvs[1], [[0.5, 0.5], [1, 1], [0, 1]])
    assert m.source_path == p
    # write and re-read: the seam's corner UVs survive
    out = save_mesh(tmp_path / "out.obj", m)
    m2 = load_mesh(out, check=False)
    np.testing.assert_array_equal(m2.vertices, m.vertices)
    np.testing.assert_array_equal(m2.faces, m.faces)
    np.testing.assert_array_equal(m2.corner_uvs, m.corner_uvs)


def test_obj_roundtrip_bit_exact(tmp_path: Path, ico2):
    V, F = ico2
    V = V * np.pi + 1e-9
    save_mesh(tmp_path / "s.obj", V, F)
    m = load_mesh(tmp_path / "s.obj")
    np.testing.assert_array_equal(m.vertices, V)
    np.testing.assert_array_equal(m.faces, F)
    assert m.input_vertex_index.tolist() == list(range(len(V)))
    assert m.corner_uvs is None


def test_ply_keeps_selection_and_attributes(tmp_path: Path, ico2):
    V, F = ico2
    sel = V[:, 1] > 0.2
    w = np.arange(len(V) * 2, dtype=np.float32).reshape(-1, 2)
    save_mesh(tmp_path / "s.ply", Mesh(V, F, vertex_attributes={"selection": sel, "w": w}))
    m = load_mesh(tmp_path / "s.ply")
    np.testing.assert_array_equal(m.vertices, V)
    np.testing.assert_array_equal(m.faces, F)
    np.testing.assert_array_equal(m.vertex_attributes["selection"].astype(bool), sel)
    np.testing.assert_array_equal(m.vertex_attributes["w"], w)


@pytest.mark.parametrize("suffix", [".off", ".stl"])
def test_off_stl_roundtrip(tmp_path: Path, ico2, suffix):
    V, F = ico2
    save_mesh(tmp_path / f"s{suffix}", V, F)
    m = load_mesh(tmp_path / f"s{suffix}")
    assert m.faces.shape == F.shape
    # STL is float32 and welds by position; OFF is text
    np.testing.assert_allclose(np.sort(m.vertices, axis=0), np.sort(V, axis=0), atol=1e-6)


def test_spot_mesh_loads(spot_path):
    m = load_mesh(spot_path)
    assert (m.n_vertices, m.n_faces) == (11533, 23062)


def test_missing_empty_unsupported_unreadable(tmp_path: Path):
    with pytest.raises(MeshError, match="not found"):
        load_mesh(tmp_path / "nope.obj")
    (tmp_path / "empty.obj").write_text("")
    with pytest.raises(MeshError, match="empty"):
        load_mesh(tmp_path / "empty.obj")
    (tmp_path / "pts.obj").write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(MeshError, match="no triangles"):
        load_mesh(tmp_path / "pts.obj")
    (tmp_path / "x.glb2").write_text("x")
    with pytest.raises(MeshError, match="unsupported mesh format"):
        load_mesh(tmp_path / "x.glb2")
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n")
    with pytest.raises(MeshError, match="could not read|no triangles"):
        load_mesh(tmp_path / "bad.ply")


def test_degenerate_and_nonmanifold_files_name_elements(tmp_path: Path):
    p = tmp_path / "deg.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\n")
    with pytest.raises(MeshError, match=r"1 degenerate face\(s\).*faces 1\b"):
        load_mesh(p)
    p = tmp_path / "nm.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\n"
                 "f 1 2 3\nf 2 1 4\nf 1 2 5\n")
    with pytest.raises(MeshError, match=r"shared by more than two faces: \(0, 1\)"):
        load_mesh(p)
    p = tmp_path / "bow.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv -1 0 0\nv 0 -1 0\nf 1 2 3\nf 1 4 5\n")
    with pytest.raises(MeshError, match=r"bow-tie\): 0\b"):
        load_mesh(p)
    # check=False loads it anyway
    assert load_mesh(p, check=False).n_faces == 2


def test_unreferenced_vertices_dropped_and_mapped(tmp_path: Path):
    p = save_mesh(tmp_path / "u.ply", np.array([[9.0, 9, 9], [0, 0, 0], [1, 0, 0], [0, 1, 0]]),
                  np.array([[1, 2, 3]]))
    m = load_mesh(p)
    assert m.n_vertices == 3
    assert m.input_vertex_index.tolist() == [-1, 0, 1, 2]


def test_mesh_validates_attribute_length(ico2):
    V, F = ico2
    with pytest.raises(MeshError, match="first dimension 162"):
        Mesh(V, F, vertex_attributes={"a": np.zeros(3)})
    with pytest.raises(MeshError, match="outside"):
        Mesh(V, F + 1000)
