"""Every file the library writes goes through radmesh.atomic: the umask decides its mode, and a
failed write leaves no temporary file behind."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from tests.conftest import icosphere


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_writers_respect_the_umask(tmp_path, umask_022):
    from radmesh.evaluate.batch import batch_table
    from radmesh.evaluate.pictures import plot_log, turntable_grid
    from radmesh.evaluate.report import write_report
    from radmesh.mesh import save_mesh
    from radmesh.render import turntable
    from radmesh.selection import save_selection

    V, F = icosphere(1)
    files = [save_selection(tmp_path / "s.npy", np.ones(len(V), bool)),
             save_selection(tmp_path / "s.txt", np.ones(len(V), bool))]
    for suffix in (".obj", ".ply", ".off", ".stl"):
        files.append(save_mesh(tmp_path / f"m{suffix}", V, F))
    turntable(V, F, tmp_path / "t.png", n=1, resolution=16)
    files.append(tmp_path / "t.png")
    turntable_grid(V, F, tmp_path / "g.png", n=1, resolution=16)
    files.append(tmp_path / "g.png")
    files.append(plot_log({"epoch": np.arange(3.0), "loss": np.ones(3), "faces": np.ones(3)},
                          tmp_path / "log.png"))
    out = batch_table([{"name": "a", "fq_mean": 0.9, "faces": 80}], tmp_path / "tab")
    files += [out["csv"], out["md"]]
    files += list(write_report({"kind": "mesh", "path": "m.obj", "fq_mean": 0.9}, tmp_path / "rep").values())
    for f in files:
        assert _mode(f) == 0o644, f
    assert not [p for p in tmp_path.rglob("*") if ".tmp" in p.name]
