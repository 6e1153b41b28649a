"""The ``fit`` preset (reconstruction with target guidance): it validates, round-trips, runs from the
CLI and its epochs reduce the target loss."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from conftest import icosphere
from radmesh.cli import main
from radmesh.config import PRESETS, RunConfig
from radmesh.errors import ConfigError
from radmesh.guidance import make_guidance
from radmesh.render import camera_lights, orbit_cameras, render_views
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
    trimesh.Trimesh(V * 1.3, F, process=False).export(target)
    cfg = RunConfig.preset("fit").with_overrides(
        ["epochs=6", "remesh.every=3", f"guidance.target={target}", "device=cpu"])
    g = make_guidance("target", **cfg.guidance_options())
    run = Run((V, F), None, cfg, g)
    for _ in range(cfg.epochs):
        run.step()
    assert np.all(np.isfinite(run.vertices)) and run.remesh_count == 2

    def loss(X, T):        # the target loss on 6 fixed views around the equator and the poles
        cams = orbit_cameras([0, 0, 0, 0, 80, -80], [0, 90, 180, 270, 0, 0], 4.0, 40.0)
        lights = camera_lights(cams)
        img, a = render_views(torch.as_tensor(X, dtype=torch.float32), T, cams, lights,
                              resolution=48, return_alpha=True)
        return float(g.loss(img, cameras=cams, lights=lights, alpha=a))

    before, after = loss(V, F), loss(run.vertices, run.faces)
    assert after < 0.75 * before, (before, after)


def test_min_edge_px_floors_the_target_length(tmp_path):
    V, F = icosphere(2)
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "t.obj")
    cfg = RunConfig.preset("fit").with_overrides(
        [f"guidance.target={tmp_path / 't.obj'}", "device=cpu", "remesh.min_edge_px=40"])
    run = Run((V, F), None, cfg, make_guidance("target", **cfg.guidance_options()))
    floor = 40 * cfg.render.pixel_size()
    assert cfg.remesh.multiplier(0) * run.avglen < floor          # the schedule alone is finer
    assert run.last_target_length == pytest.approx(floor, rel=1e-12)
    mean_edge = np.linalg.norm(run.vertices[run.faces[:, 0]] - run.vertices[run.faces[:, 1]], axis=1).mean()
    assert mean_edge > 0.8 * floor
    cfg = cfg.with_overrides(["remesh.min_edge_px=null"])
    run = Run((V, F), None, cfg, make_guidance("target", **cfg.guidance_options()))
    assert run.last_target_length == pytest.approx(cfg.remesh.multiplier(0) * run.avglen, rel=1e-12)


def test_min_edge_px_validates():
    with pytest.raises(ConfigError, match="remesh.min_edge_px"):
        RunConfig.preset("fit").with_overrides(["remesh.min_edge_px=0"])
    assert RunConfig.preset("local").remesh.min_edge_px is None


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
