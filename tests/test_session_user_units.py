"""A session's geometry and exports give the unselected vertices exactly the user's numbers, in the
user's units (not a unit conversion of the normalized frame), for an edit of the original and for
an edit branched from a snapshot; the branched run records those numbers too."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from radmesh.mesh import Mesh, load_mesh
from radmesh.run import Run
from radmesh.session import Session
from tests.conftest import icosphere
from tests.edits import run_to_end
from tests.shapes import bump_cap
from tests.test_run_user_units import OFFSET, SCALE, _obj_vertices

SHORT = ["render.resolution=40", "render.views=2", "device=cpu", "remesh.every=1",
         "remesh.init_iterations=2", "optim.lr=0.01", "seed=3"]


@pytest.fixture(scope="module")
def far_session(tmp_path_factory):
    d = tmp_path_factory.mktemp("far_session")
    V, F = icosphere(3)
    Vu = V * SCALE + OFFSET
    trimesh.Trimesh(bump_cap(V, height=0.45) * SCALE + OFFSET, F, process=False).export(d / "target.obj")
    sel = V[:, 1] > 0.55
    s = Session(Mesh(Vu, F), d / "session")
    e1 = s.new_edit("original", 0, selection=sel, guidance="target", target=str(d / "target.obj"),
                    epochs=2, overrides=SHORT)
    run_to_end(s, e1.id)
    yield s, e1, Vu, sel, d
    s.close()


def test_session_export_keeps_unselected_vertices_in_user_units(far_session, tmp_path):
    s, e1, Vu, sel, _ = far_session
    g = s.geometry(e1.id, -1)
    keep = ~g.selection
    assert keep.sum() == (~sel).sum()
    # a plain unit conversion of the normalized frame is off by an ulp on some of these vertices
    assert not np.array_equal(g.normalization.inverse(g.normalized)[keep], Vu[~sel])
    np.testing.assert_array_equal(g.vertices[keep], Vu[~sel])
    s.export(e1.id, tmp_path / "e1.obj")
    s.export(e1.id, tmp_path / "e1.ply")
    obj = _obj_vertices(tmp_path / "e1.obj")
    np.testing.assert_array_equal(obj[keep], Vu[~sel])
    np.testing.assert_array_equal(load_mesh(tmp_path / "e1.ply", check=False).vertices[keep], Vu[~sel])
    assert np.abs(obj[~keep] - g.normalization.inverse(g.normalized)[~keep]).max() < 1e-9 * SCALE
    # every snapshot of the timeline too, not only the last entry
    for k in range(len(s.timeline(e1.id))):
        gk = s.geometry(e1.id, k)
        np.testing.assert_array_equal(gk.vertices[~gk.selection], Vu[~sel])


def test_branched_edit_keeps_its_base_in_user_units(far_session, tmp_path):
    s, e1, Vu, sel, d = far_session
    parent = s.geometry(e1.id, 1)
    bsel = parent.normalized[:, 0] > 0.3
    e2 = s.new_edit(e1.id, 1, selection=bsel, guidance="target", target=str(d / "target.obj"),
                    epochs=1, overrides=SHORT)
    run_to_end(s, e2.id)
    g = s.geometry(e2.id, -1)
    keep = ~g.selection
    assert keep.sum() == (~bsel).sum()
    # the branch's kept vertices are its base's numbers as the parent exports them, bit for bit
    np.testing.assert_array_equal(g.vertices[keep], parent.vertices[~bsel])
    s.export(e2.id, tmp_path / "e2.obj")
    np.testing.assert_array_equal(_obj_vertices(tmp_path / "e2.obj")[keep], parent.vertices[~bsel])
    # and the ones neither edit selected are the input's own numbers
    assert (~bsel & ~parent.selection).any()
    np.testing.assert_array_equal(parent.vertices[~parent.selection], Vu[~sel])
    # the branched run recorded the user's coordinates of its base, so its own final mesh keeps them
    r = Run.resume(s.run_dir(e2.id))
    try:
        np.testing.assert_array_equal(r.user_vertices, parent.vertices)
    finally:
        r.close()
    np.testing.assert_array_equal(_obj_vertices(s.run_dir(e2.id) / "final.obj")[keep], parent.vertices[~bsel])
