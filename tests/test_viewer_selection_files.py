"""The same selection files load the same way in the viewer (its Load/Save selection buttons,
clicked through injected imgui input) and in `radmesh run --select` (radmesh.selection's loader):
a 0/1 integer mask, a bool mask, an index .npy and a text index file."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from radmesh.cli import main as cli_main
from radmesh.selection import load_selection
from tests.test_viewer import _click_button, _tick, gl, viewer  # noqa: F401 - fixtures


def _files(tmp_path, n):
    """Four spellings of one selection of an n-vertex mesh (the 0/1 mask selects more than 2
    vertices, so reading it as indices would give {0, 1})."""
    rng = np.random.default_rng(3)
    want = np.zeros(n, bool)
    want[rng.choice(n, size=37, replace=False)] = True
    idx = np.flatnonzero(want)
    paths = {"int01": tmp_path / "mask01.npy", "bool": tmp_path / "mask.npy", "index": tmp_path / "idx.npy",
             "text": tmp_path / "idx.txt"}
    np.save(paths["int01"], want.astype(np.int64))
    np.save(paths["bool"], want)
    np.save(paths["index"], idx.astype(np.int32))
    paths["text"].write_text("# picked by hand\n" + ", ".join(map(str, idx[:20])) + "\n" + " ".join(map(str, idx[20:])))
    return want, paths


@pytest.mark.gui
def test_viewer_and_cli_read_the_same_files_alike(gl, viewer, tmp_path):
    ps, v = gl, viewer
    n = len(v.shown.V)
    want, paths = _files(tmp_path, n)
    for kind, p in paths.items():
        v.set_selection(np.zeros(n, bool))
        v.ui.npy_text = str(p)
        _tick(ps)
        _click_button(ps, v, "Load selection")
        assert not v.errors, (kind, v.errors)
        assert np.array_equal(v.shown.selection, want), kind
        assert np.array_equal(load_selection(p, n), want), kind        # what `radmesh run --select` reads
        assert f"{int(want.sum())}" in v.status and p.name in v.status, v.status
    # Save selection writes what both read back (a text file for a non-.npy name)
    for name in ("saved.npy", "saved.txt"):
        v.ui.npy_text = str(tmp_path / name)
        _tick(ps)
        _click_button(ps, v, "Save selection")
        assert np.array_equal(load_selection(tmp_path / name, n), want), name
    # a bool mask made for another mesh: both refuse it with the vertex counts; the viewer keeps its selection
    bad = tmp_path / "other.npy"
    np.save(bad, np.ones(n + 5, bool))
    v.ui.npy_text = str(bad)
    _tick(ps)
    _click_button(ps, v, "Load selection")
    assert v.errors and str(n + 5) in v.errors[-1] and np.array_equal(v.shown.selection, want)


@pytest.mark.gui
def test_cli_accepts_and_refuses_the_same_files(tmp_path, capsys):
    """`radmesh run --select` on each file: accepted files get past the selection to the next check
    (a misspelt override, so no run starts); the wrong-length mask is refused naming its length."""
    s = trimesh.creation.icosphere(subdivisions=2)
    mesh = tmp_path / "sphere.obj"
    trimesh.Trimesh(s.vertices, s.faces, process=False).export(mesh)
    n = len(s.vertices)
    want, paths = _files(tmp_path, n)
    common = ["--guidance", "target", "--target", str(mesh), "--set", "deform.lamb=3", "--quiet"]
    for kind, p in paths.items():
        rc = cli_main(["run", str(mesh), "--select", str(p), *common, "--out", str(tmp_path / kind)])
        err = capsys.readouterr().err
        assert rc == 2 and "deform.lamb" in err and "selection" not in err.lower(), (kind, err)
    bad = tmp_path / "other.npy"
    np.save(bad, np.ones(n + 5, bool))
    rc = cli_main(["run", str(mesh), "--select", str(bad), *common, "--out", str(tmp_path / "bad")])
    err = capsys.readouterr().err
    assert rc == 2 and str(n + 5) in err


@pytest.mark.gui
def test_viewer_reads_selections_of_a_split_vertex_file_through_the_weld_map(gl, tmp_path):
    # The mesh file has one `v` line per face corner; a selection file numbers those lines. The
    # viewer, like `radmesh run --select`, maps it through the loader's weld map, and says once
    # that duplicates were welded.
    from app.viewer import Viewer
    from radmesh.mesh import load_mesh
    from tests.test_selection_weld import _split_obj

    ps = gl
    ps.remove_everything()
    obj = tmp_path / "split.obj"
    V, F, owner = _split_obj(obj)
    intended = np.argsort(-V[:, 2])[:26]
    idx = tmp_path / "cap.txt"
    idx.write_text(" ".join(str(np.flatnonzero(owner == i)[0]) for i in intended))
    mask = tmp_path / "cap.npy"
    np.save(mask, np.isin(owner, intended))                 # one entry per file vertex (3840)
    v = Viewer(obj, tmp_path / "session")
    v.attach()
    try:
        assert "welded" in v.status, v.status
        # the welded numbering is the loader's own: find the intended vertices by position
        pts = {tuple(x) for x in V[intended]}
        want = np.array([tuple(x) in pts for x in load_mesh(obj).vertices])
        assert want.sum() == 26
        for p in (idx, mask):
            v.set_selection(np.zeros(len(v.shown.V), bool))
            v.ui.npy_text = str(p)
            _tick(ps)
            _click_button(ps, v, "Load selection")
            assert not v.errors, v.errors
            assert np.array_equal(v.shown.selection, want), p.name
            assert np.array_equal(load_selection(p, load_mesh(obj)), want), p.name
        # saved in the file's numbering: the CLI reads it back to the same vertices
        v.ui.npy_text = str(tmp_path / "saved.txt")
        _tick(ps)
        _click_button(ps, v, "Save selection")
        assert np.array_equal(load_selection(tmp_path / "saved.txt", load_mesh(obj)), want)
    finally:
        v.close()
        ps.clear_user_callback()
        ps.remove_everything()
