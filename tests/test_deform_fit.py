"""The ``fit`` preset (reconstruction with target guidance): it validates, round-trips, runs from the
CLI and its epochs reduce the target loss."""

from __future__ import annotations

import json

import numpy as np
import trimesh

from conftest import icosphere
from radmesh.cli import main
from radmesh.config import PRESETS, RunConfig
from radmesh.guidance import make_guidance
from radmesh.run import Run

SMALL = ["render.resolution=48", "render.views=3", "device=cpu"]


def test_fit_preset_values_validate_and_round_trip():
    c = RunConfig.preset("fit")
    c.validate()
    assert "fit" in PRESETS and c.preset == "fit"
    assert c.guidance.kind == "target" and not c.inflate.enabled
    assert c.optim.accum_steps == 1
    assert c.optim.lr_at(1) > c.optim.lr_at(c.epochs)            # the lr decays over the run
    assert c.remesh.multiplier(c.epochs // c.remesh.every) < c.remesh.multiplier(1)   # coarse to fine
    assert RunConfig.from_json(c.to_json()) == c
    assert RunConfig.from_dict({"preset": "fit", "epochs": 7}).remesh == c.remesh


def test_fit_preset_runs_and_reduces_the_loss(tmp_path):
    V, F = icosphere(2)
    target = tmp_path / "t.obj"
    trimesh.Trimesh(V * [1.3, 0.9, 1.0], F, process=False).export(target)
    cfg = RunConfig.preset("fit").with_overrides(
        ["epochs=6", "remesh.every=3", f"guidance.target={target}", *SMALL])
    run = Run((V, F), None, cfg, make_guidance("target", **cfg.guidance_options()))
    losses = [run.step().loss for _ in range(cfg.epochs)]
    assert np.all(np.isfinite(run.vertices)) and run.remesh_count == 2
    assert losses[-1] < 0.8 * losses[0], losses


def test_cli_run_with_fit_preset(tmp_path):
    V, F = icosphere(2)
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "s.obj")
    trimesh.Trimesh(V * 1.2, F, process=False).export(tmp_path / "t.obj")
    out = tmp_path / "out"
    args = ["run", str(tmp_path / "s.obj"), "--preset", "fit", "--target", str(tmp_path / "t.obj"),
            "--epochs", "2", "--out", str(out), "--quiet"]
    for s in SMALL + ["remesh.every=2"]:
        args += ["--set", s]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["preset"] == "fit" and summary["guidance"] == "target" and summary["epochs"] == 2
