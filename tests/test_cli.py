"""The `radmesh` command line end to end: run (target guidance), resume, eval --json, errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from radmesh.cli import main
from tests.shapes import bump_cap


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    trimesh.Trimesh(V, F, process=False).export(d / "sphere.obj")
    T = bump_cap(V)
    trimesh.Trimesh(T, F, process=False).export(d / "target.obj")
    np.save(d / "sel.npy", V[:, 1] > 0.55)
    (d / "sel.txt").write_text("# cap vertices\n" + " ".join(map(str, np.flatnonzero(V[:, 1] > 0.55))))
    return d


COMMON = ["--guidance", "target", "--preset", "local", "--seed", "1", "--quiet",
          "--set", "render.resolution=48", "--set", "render.views=2", "--set", "device=cpu",
          "--set", "remesh.every=3", "--set", "remesh.init_iterations=2"]


@pytest.mark.slow
def test_run_resume_eval(problem, capsys):
    d = problem
    out = d / "run1"
    rc = main(["run", str(d / "sphere.obj"), "--select", str(d / "sel.txt"), "--target", str(d / "target.obj"),
               "--epochs", "6", "--out", str(out), *COMMON])
    assert rc == 0
    assert (out / "final.obj").is_file() and (out / "summary.json").is_file()
    assert sorted(p.name for p in (out / "snapshots").glob("*.npz")) == [
        "rmsh0-epoch0.npz", "rmsh1-epoch3.npz", "rmsh2-epoch6.npz"]
    # a second run into the same folder is refused, pointing at resume
    rc = main(["run", str(d / "sphere.obj"), "--select", str(d / "sel.npy"), "--target", str(d / "target.obj"),
               "--epochs", "6", "--out", str(out), *COMMON])
    assert rc == 2 and "radmesh resume" in capsys.readouterr().err
    # resume of a finished run just refreshes outputs
    assert main(["resume", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["eval", str(out), "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    for k in ["fq_mean", "fq_min", "faces", "vertices"]:
        assert k in js
    assert js["faces"] == json.loads((out / "summary.json").read_text())["faces"]


def test_bad_inputs_give_clear_errors(problem, capsys, tmp_path):
    d = problem
    rc = main(["run", str(tmp_path / "missing.obj"), "--guidance", "target", "--target", str(d / "target.obj"),
               "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "missing.obj" in err and "Traceback" not in err
    bad = tmp_path / "bad.npy"
    np.save(bad, np.ones(7, bool))
    rc = main(["run", str(d / "sphere.obj"), "--select", str(bad), "--guidance", "target",
               "--target", str(d / "target.obj"), "--out", str(tmp_path / "y")])
    err = capsys.readouterr().err
    assert rc == 2 and "7" in err
    rc = main(["run", str(d / "sphere.obj"), "--guidance", "target", "--out", str(tmp_path / "z")])
    assert rc == 2 and "--target" in capsys.readouterr().err
    rc = main(["run", str(d / "sphere.obj"), "--guidance", "target", "--target", str(d / "target.obj"),
               "--set", "deform.lamb=3", "--out", str(tmp_path / "w")])
    assert rc == 2 and "deform.lamb" in capsys.readouterr().err
    rc = main(["resume", str(tmp_path / "nothing")])
    assert rc == 2 and "nothing" in capsys.readouterr().err


def test_console_script_help():
    r = subprocess.run([sys.executable, "-m", "radmesh.cli", "run", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "--select" in r.stdout and "--selection" in r.stdout
