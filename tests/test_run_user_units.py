"""A local edit leaves the unselected vertices exactly as the user's file has them, in the user's
units (not just in the run's normalized frame), and ``eval`` measures drift in those units."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from radmesh.config import RunConfig
from radmesh.guidance import make_guidance
from radmesh.mesh import load_mesh, save_mesh
from radmesh.run import Run
from tests.conftest import icosphere
from tests.shapes import bump_cap

OFFSET = np.array([1234.0, 0.0, 20.0])  # y and z near 0: the unit conversion rounds there
SCALE = 37.0


def _obj_vertices(path) -> np.ndarray:
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    return np.asarray(rows, dtype=np.float64)


@pytest.fixture(scope="module")
def far_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("far")
    V, F = icosphere(3)
    Vu = V * SCALE + OFFSET
    save_mesh(d / "far.obj", Vu, F)
    trimesh.Trimesh(bump_cap(V, height=0.45) * SCALE + OFFSET, F, process=False).export(d / "target.obj")
    mesh = load_mesh(d / "far.obj")
    np.testing.assert_array_equal(mesh.vertices, Vu)  # the file holds Vu exactly
    sel = V[:, 1] > 0.55
    cfg = RunConfig.preset("local").with_overrides([
        "epochs=2", "remesh.every=1", "render.resolution=48", "render.views=2", "device=cpu",
        "remesh.init_iterations=2", "seed=3", "guidance.kind=target", f"guidance.target={d / 'target.obj'}"])
    run = Run(mesh, sel, cfg, make_guidance("target", **cfg.guidance_options()), out_dir=d / "run")
    run.run()
    run.close()
    return d / "run", Vu, sel, run


def test_final_meshes_keep_unselected_vertices_in_user_units(far_run):
    out, Vu, sel, run = far_run
    keep = ~run.selection
    assert keep.sum() == (~sel).sum()
    # the normalized frame alone does not give the user's numbers back
    assert not np.array_equal(run.normalization.inverse(run.original_vertices)[~sel], Vu[~sel])
    obj = _obj_vertices(out / "final.obj")
    np.testing.assert_array_equal(obj[keep], Vu[~sel])
    ply = trimesh.load(out / "final.ply", process=False)
    np.testing.assert_array_equal(np.asarray(ply.vertices)[keep], Vu[~sel])
    # the selected region did move
    assert np.abs(obj[~keep]).max() > 0


def test_eval_drift_is_in_user_units(far_run, tmp_path):
    from radmesh.evaluate import evaluate_run

    out, Vu, sel, run = far_run
    res = evaluate_run(out, out_dir=tmp_path / "e0", pictures=False)
    assert res["drift_max"] == 0.0
    assert res["locality"]["final_drift"]["unselected"] == int((~sel).sum())
    assert res["locality"]["final_drift"]["drift_exact"] is True
    # one unselected vertex one ulp off in the user's units is drift
    ply = load_mesh(out / "final.ply", check=False)
    Vp = ply.vertices.copy()
    i = int(np.flatnonzero(~run.selection)[5])
    Vp[i, 0] = np.nextafter(Vp[i, 0], np.inf)
    bumped = tmp_path / "bumped"
    bumped.mkdir()
    for p in out.iterdir():
        (bumped / p.name).symlink_to(p)
    (bumped / "final.ply").unlink()
    (bumped / "final.obj").unlink()
    save_mesh(bumped / "final.ply", Vp, ply.faces, vertex_attributes=ply.vertex_attributes)
    res = evaluate_run(bumped, out_dir=tmp_path / "e1", pictures=False)
    assert res["drift_max"] == pytest.approx(float(np.spacing(Vu[i, 0])), rel=1e-6, abs=0)
    assert res["locality"]["final_drift"]["drift_exact"] is False


def test_resume_carries_the_user_coordinates(far_run, tmp_path):
    out, Vu, sel, run = far_run
    r = Run.resume(out)
    try:
        np.testing.assert_array_equal(r.user_vertices, Vu)
        r.export_mesh(tmp_path / "again.obj")
    finally:
        r.close()
    np.testing.assert_array_equal(_obj_vertices(tmp_path / "again.obj")[~r.selection], Vu[~sel])
