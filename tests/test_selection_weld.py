"""Selections of a mesh whose file has duplicate vertices: they number the file's vertices and map
through the loader's weld map, for index files, index arrays and full-length masks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from radmesh.errors import SelectionError
from radmesh.mesh import load_mesh
from radmesh.selection import load_selection, save_selection, selection_mask
from tests.conftest import icosphere


def _split_obj(path: Path, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An icosphere (642 unique vertices) written with one ``v`` line per face corner (3840), in a
    shuffled order. Returns (V unique, F, owner) with ``owner[j]`` the unique vertex of file
    vertex j."""
    V, F = icosphere(3)
    rng = np.random.default_rng(seed)
    corners = F.reshape(-1)                      # 3840 corners, each a file vertex
    perm = rng.permutation(len(corners))         # file vertex perm[k] holds corner k
    owner = np.empty(len(corners), np.int64)
    owner[perm] = corners
    lines = ["v " + " ".join(repr(float(c)) for c in row) for row in V[owner]]
    Ff = perm.reshape(-1, 3) + 1
    lines += [f"f {a} {b} {c}" for a, b, c in Ff]
    path.write_text("\n".join(lines) + "\n")
    return V, F, owner


@pytest.fixture
def split(tmp_path):
    p = tmp_path / "split.obj"
    V, F, owner = _split_obj(p)
    mesh = load_mesh(p)
    # the 26 vertices nearest the +z pole
    intended = np.argsort(-V[:, 2])[:26]
    return p, mesh, V, owner, intended


def _selected_points(mesh, mask) -> set:
    return {tuple(x) for x in mesh.vertices[mask]}


def test_loader_maps_file_vertices_to_welded(split):
    p, mesh, V, owner, _ = split
    assert mesh.n_vertices == 642 and mesh.n_file_vertices == 3840
    assert mesh.welded_duplicates == 3840 - 642
    # every file vertex maps to the welded vertex at its position
    np.testing.assert_array_equal(mesh.vertices[mesh.input_vertex_index], V[owner])


def test_index_file_of_file_vertices_selects_the_intended_ones(split, tmp_path):
    p, mesh, V, owner, intended = split
    first_copy = np.array([np.flatnonzero(owner == i)[0] for i in intended])
    txt = tmp_path / "cap.txt"
    txt.write_text("# 26 vertices, numbered as in split.obj\n" + " ".join(map(str, first_copy)))
    m = load_selection(txt, mesh)
    assert int(m.sum()) == 26
    assert _selected_points(mesh, m) == {tuple(x) for x in V[intended]}
    npy = tmp_path / "cap_idx.npy"
    np.save(npy, first_copy.astype(np.int64))
    np.testing.assert_array_equal(load_selection(npy, mesh), m)


def test_full_length_mask_selects_the_intended_ones(split, tmp_path):
    p, mesh, V, owner, intended = split
    full = np.isin(owner, intended)               # 3840 entries, every copy of the 26
    assert full.shape == (3840,)
    f = tmp_path / "full.npy"
    np.save(f, full)
    m = load_selection(f, mesh)
    assert int(m.sum()) == 26 and _selected_points(mesh, m) == {tuple(x) for x in V[intended]}
    # a 0/1 integer mask of file length is a mask too
    np.save(f, full.astype(np.int8))
    np.testing.assert_array_equal(load_selection(f, mesh), m)
    # one copy marked is enough: a welded vertex is selected when any of its copies is
    one = np.zeros(3840, bool)
    one[[np.flatnonzero(owner == i)[-1] for i in intended]] = True
    np.save(f, one)
    np.testing.assert_array_equal(load_selection(f, mesh), m)


def test_welded_length_mask_still_accepted(split, tmp_path):
    _, mesh, V, _, intended = split
    welded = np.zeros(642, bool)
    welded[mesh.input_vertex_index[0]] = True
    f = tmp_path / "welded.npy"
    np.save(f, welded)
    np.testing.assert_array_equal(load_selection(f, mesh), welded)


@pytest.mark.parametrize("suffix", [".npy", ".txt"])
def test_saved_selection_is_in_file_numbering_and_round_trips(split, tmp_path, suffix):
    _, mesh, V, owner, intended = split
    m = load_selection(_write_idx(tmp_path, owner, intended), mesh)
    out = save_selection(tmp_path / f"saved{suffix}", m, mesh)
    if suffix == ".npy":
        raw = np.load(out)
        assert raw.shape == (3840,) and raw.dtype == np.bool_
        np.testing.assert_array_equal(raw, np.isin(owner, intended))
    else:
        idx = np.loadtxt(out, dtype=np.int64, comments="#")
        np.testing.assert_array_equal(np.sort(idx), np.flatnonzero(np.isin(owner, intended)))
    np.testing.assert_array_equal(load_selection(out, mesh), m)


def _write_idx(tmp_path, owner, intended) -> Path:
    p = tmp_path / "idx.txt"
    p.write_text(" ".join(str(np.flatnonzero(owner == i)[0]) for i in intended))
    return p


def test_file_numbering_errors(split, tmp_path):
    _, mesh, *_ = split
    f = tmp_path / "bad.txt"
    f.write_text("3840")
    with pytest.raises(SelectionError, match=r"out of range \[0, 3839\]"):
        load_selection(f, mesh)
    np.save(tmp_path / "short.npy", np.ones(700, bool))
    with pytest.raises(SelectionError, match="700 entries.*3840 vertices in the file.*642"):
        load_selection(tmp_path / "short.npy", mesh)


def test_index_of_an_unreferenced_file_vertex_is_refused(tmp_path):
    p = tmp_path / "loose.obj"
    p.write_text("v 9 9 9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 2 3 4\n")
    mesh = load_mesh(p)
    assert mesh.input_vertex_index.tolist() == [-1, 0, 1, 2]
    (tmp_path / "s.txt").write_text("0 1")
    with pytest.raises(SelectionError, match="vertex 0 .*used by no face"):
        load_selection(tmp_path / "s.txt", mesh)
    (tmp_path / "ok.txt").write_text("2")
    assert load_selection(tmp_path / "ok.txt", mesh).tolist() == [False, True, False]


def test_obj_with_uv_seams_uses_the_files_v_numbering(tmp_path):
    # trimesh splits vertex 2 (two UVs) and drops the unused vertex 1; selections still number
    # the file's `v` lines
    p = tmp_path / "seam.obj"
    p.write_text("v 0 0 0\nv 7 7 7\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"
                 "vt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\nvt 0.5 0.5\n"
                 "f 1/1 3/2 4/3\nf 3/5 5/4 4/3\n")
    mesh = load_mesh(p, check=False)
    assert mesh.input_vertex_index.tolist() == [0, -1, 1, 2, 3]
    (tmp_path / "s.txt").write_text("4")
    m = load_selection(tmp_path / "s.txt", mesh)
    np.testing.assert_array_equal(mesh.vertices[m], [[1, 1, 0]])


def test_selection_mask_is_the_one_check():
    assert selection_mask(None, 3).tolist() == [True] * 3
    assert selection_mask(np.array([0, 1, 1]), 3).tolist() == [False, True, True]
    import torch

    assert selection_mask(torch.tensor([True, False]), 2).tolist() == [True, False]
    with pytest.raises(SelectionError, match=r"has 2 entries but the mesh has 3 vertices"):
        selection_mask(np.ones(2, bool), 3)
    with pytest.raises(SelectionError, match="must be a bool mask"):
        selection_mask(np.array([0, 2, 1]), 3)
    with pytest.raises(SelectionError, match=r"1-D"):
        selection_mask(np.ones((3, 1), bool), 3)
    with pytest.raises(SelectionError, match="the selection is empty"):
        selection_mask(np.zeros(3, bool), 3, require_nonempty=True)
    assert selection_mask(np.zeros(3, bool), 3).tolist() == [False] * 3
    a = np.ones(3, bool)
    assert selection_mask(a, 3) is not a  # a copy


def test_cli_reads_the_selection_through_the_weld_map_and_says_so_once(split, tmp_path, capsys):
    import argparse

    from radmesh import cli

    p, mesh, V, owner, intended = split
    txt = _write_idx(tmp_path, owner, intended)
    ap = argparse.ArgumentParser()
    cli._run_parser(ap.add_subparsers(dest="cmd"))
    a = ap.parse_args(["run", str(p), "--select", str(txt), "--guidance", "target", "--target", str(p),
                       "--out", str(tmp_path / "never-written")])
    m, sel, cfg = cli.run_inputs(a)
    assert int(sel.sum()) == 26 and _selected_points(m, sel) == {tuple(x) for x in V[intended]}
    err = capsys.readouterr().err
    assert err.count("welded 3198 duplicate vertices") == 1
    assert "the file's 3840 vertices are 642 here" in err


def test_session_branch_selection_uses_the_one_check(tmp_path):
    from radmesh.mesh import Mesh
    from radmesh.session import Session

    V, F = icosphere(2)
    s = Session(Mesh(V, F), tmp_path / "s")
    try:
        bad = np.zeros(len(V), np.int64)
        bad[:3] = 2  # not a mask: it used to become True silently
        with pytest.raises(SelectionError, match="must be a bool mask"):
            s.new_edit("original", 0, selection=bad, guidance="target", target="x.obj")
        with pytest.raises(SelectionError, match=r"on original, entry 0\) has 5 entries"):
            s.new_edit("original", 0, selection=np.ones(5, bool), guidance="target", target="x.obj")
    finally:
        s.close()
