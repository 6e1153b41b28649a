"""The paper's ablation switches, each tested for what it claims: ``deform.scale = false``
(no_scale), ``remesh.schedule = "once"`` (remesh_once), ``remesh.use_avglen = "inflated"``, and the
``ablation`` record of the config."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from radmesh.config import ABLATIONS, RunConfig
from radmesh.deform import Deformer, ScaleClamp
from radmesh.errors import ConfigError
from radmesh.guidance import make_guidance
from radmesh.guidance.base import Guidance
from radmesh.mesh import mean_edge_length
from radmesh.run import Run
from tests.shapes import bump_cap


def _sphere(sub: int = 2):
    s = trimesh.creation.icosphere(subdivisions=sub)
    return np.asarray(s.vertices, np.float64), np.asarray(s.faces, np.int64)


def _q(d: Deformer, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q = d.initial_quantity().to(torch.float64)
    q[:, :3] += 0.3 * torch.randn(q.shape[0], 3, generator=g, dtype=torch.float64)
    q[:, 3:] += 0.4 * torch.rand(q.shape[0], 3, generator=g, dtype=torch.float64)
    return q


# ------------------------------------------------------------------ no_scale
def test_no_scale_scale_part_has_no_effect_and_no_gradient():
    V, F = _sphere(2)
    sel = V[:, 1] > 0.0
    fixed = Deformer(V, F, sel, scale_clamp=ScaleClamp(enabled=False), dtype=torch.float64)
    scaled = Deformer(V, F, sel, dtype=torch.float64)
    q = _q(fixed).requires_grad_(True)
    x = fixed(q)
    q2 = q.detach().clone()
    q2[:, 3:] = torch.rand(q2.shape[0], 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64) * 5
    # the scale columns change nothing, bit for bit
    assert torch.equal(fixed(q2), x.detach())
    # the local step is the pure rotation: the same as the scaled deformer at scale exactly 1
    q1 = q.detach().clone()
    q1[:, 3:] = 1.0
    assert torch.equal(scaled(q1), x.detach())
    assert torch.equal(fixed.transforms(q.detach()), fixed.rotations(q.detach()))
    w = torch.randn(x.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    (x * w).sum().backward()
    assert torch.count_nonzero(q.grad[:, 3:]) == 0
    assert q.grad[sel, :3].abs().max() > 1e-6          # the direction part still learns
    # with the scale on, the same q moves the mesh and the scale gets a gradient
    qs = q.detach().clone().requires_grad_(True)
    (scaled(qs) * w).sum().backward()
    assert qs.grad[sel, 3:].abs().max() > 1e-6


def test_no_scale_run_keeps_q_layout_and_scale_at_one(tmp_path):
    V, F = _sphere(3)
    T = bump_cap(V, height=0.4)
    target = tmp_path / "t.obj"
    trimesh.Trimesh(T, F, process=False).export(target)
    cfg = RunConfig.preset("local").with_overrides(
        ["epochs=6", "remesh.every=3", "render.resolution=40", "render.views=2", "device=cpu", "optim.lr=0.01",
         "remesh.init_iterations=2", "guidance.kind=target", f"guidance.target={target}"]).with_ablation("no_scale")
    run = Run((V, F), V[:, 1] > 0.5, cfg, make_guidance("target", **cfg.guidance_options()), out_dir=tmp_path / "r")
    assert run.deformer.scale_clamp.enabled is False
    for _ in range(4):                          # across the remesh at epoch 3
        run.step()
    assert run.q.shape == (len(run.base_vertices), 6)
    assert torch.equal(run.q.detach()[:, 3:], torch.ones_like(run.q.detach()[:, 3:]))
    assert torch.count_nonzero(run.adam.exp_avg[:, 3:]) == 0
    assert np.abs(run.vertices - run.base_vertices).max() > 0       # it still deforms
    layers = run.layers(["scale", "rotation_angle"])                 # the viewer's layers still work
    assert np.array_equal(layers["scale"], np.ones(len(run.base_vertices)))
    assert layers["rotation_angle"].max() > 0
    assert json.loads((tmp_path / "r" / "config.json").read_text())["deform"]["scale"] is False


def test_scale_clamp_from_config_enabled_flag():
    c = RunConfig.preset("local").with_ablation("no_scale").deform
    sc = ScaleClamp.from_config(c.scale_clamp, enabled=c.scale)
    assert sc.enabled is False and sc.mode == "softcap"
    x = torch.tensor([0.001, 1.0, 50.0], requires_grad=True)
    y = sc(x)
    assert torch.equal(y, torch.ones(3)) and not y.requires_grad
    assert ScaleClamp.from_config(sc, enabled=True).enabled is True
    with pytest.raises(ConfigError, match="enabled"):
        ScaleClamp(enabled="no")


# ------------------------------------------------------------------ remesh_once
def _target_run(tmp_path, name: str, ablation: str | None, epochs: int = 7, every: int = 3):
    V, F = _sphere(3)
    T = bump_cap(V, height=0.4)
    target = tmp_path / "t.obj"
    trimesh.Trimesh(T, F, process=False).export(target)
    cfg = RunConfig.preset("local").with_overrides(
        [f"epochs={epochs}", f"remesh.every={every}", "render.resolution=40", "render.views=2", "device=cpu",
         "optim.lr=0.01", "remesh.init_iterations=2", "guidance.kind=target",
         f"guidance.target={target}"]).with_ablation(ablation)
    return Run((V, F), V[:, 1] > 0.5, cfg, make_guidance("target", **cfg.guidance_options()),
               out_dir=tmp_path / name)


def test_remesh_once_remeshes_exactly_once_at_the_final_length(tmp_path, monkeypatch):
    import radmesh.remesh as rm

    calls: list = []
    real = rm.remesh

    def counting(V, F, L, **kw):
        calls.append(np.array(L, dtype=np.float64, copy=True))
        return real(V, F, L, **kw)

    monkeypatch.setattr(rm, "remesh", counting)
    periodic = _target_run(tmp_path, "periodic", None)
    periodic.run()
    # periodic: the initial remesh, epochs 3 and 6, and the forced one at epoch 7
    assert len(calls) == 4 and periodic.remesh_count == 3
    final_L = float(calls[-1])
    calls.clear()
    once = _target_run(tmp_path, "once", "remesh_once")
    assert len(calls) == 1                      # the initial remesh ...
    infos = [once.step() for _ in range(7)]
    assert len(calls) == 1                      # ... and none after, not even at the last epoch
    assert not any(i.remeshed for i in infos) and once.remesh_count == 0
    cfg = once.config.remesh
    assert cfg.final_index(7) == 3
    assert float(calls[0]) == final_L == cfg.multiplier(3) * once.avglen
    assert once.last_target_length == final_L
    snaps = sorted(p.name for p in (tmp_path / "once" / "snapshots").glob("*.npz"))
    assert snaps == ["rmsh0-epoch0.npz"]


# ------------------------------------------------------------------ use_avglen
def test_use_avglen_inflated_measures_after_inflation(tmp_path):
    V, F = _sphere(3)
    sel = V[:, 1] > 0.3
    base = RunConfig.preset("local").with_overrides(["epochs=2", "remesh.every=1", "device=cpu",
                                                     "render.resolution=32", "render.views=1",
                                                     "remesh.init_iterations=1", "guidance.kind=target",
                                                     "guidance.target=unused.obj", "inflate.amount=0.3"])
    from radmesh.preprocess import inflate

    runs = {}
    for mode in ("original", "inflated"):
        cfg = base.with_overrides([f"remesh.use_avglen={mode}"])
        runs[mode] = Run((V, F), sel, cfg, _NoGuidance())
    o, i = runs["original"], runs["inflated"]
    assert o.inflation == i.inflation > 0
    ic = base.inflate
    Vi = inflate(o.original_vertices, F, sel, o.inflation, erode_iters=ic.erode_iters, erode_lambda=ic.erode_lambda,
                 offset_smooth_iters=ic.offset_smooth_iters, offset_lambda=ic.offset_lambda)
    after = mean_edge_length(Vi, F)
    assert after > o.avglen * 1.01               # inflation lengthens the edges
    assert o._avglen_for_remesh() == o.avglen
    assert i._avglen_for_remesh() == pytest.approx(after, rel=1e-12)
    assert o.last_target_length == pytest.approx(base.remesh.multiplier(0) * o.avglen, rel=1e-12)
    assert i.last_target_length == pytest.approx(base.remesh.multiplier(0) * after, rel=1e-12)
    assert RunConfig.preset("local").remesh.use_avglen == "original"


class _NoGuidance(Guidance):
    """A guidance that is never asked for a loss (the test only builds runs)."""

    def loss(self, *a, **k):  # pragma: no cover - not called
        raise AssertionError("not used")


# ------------------------------------------------------------------ the ablation record
@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_with_ablation_sets_fields_and_records_name(name):
    for preset in ("local", "global"):
        c = RunConfig.preset(preset).with_ablation(name)
        assert c.ablation == name
        changed = c.changed_fields()
        assert changed.pop("ablation") == name
        # only the ablation's own fields differ (a field may already hold the value in a preset)
        assert set(changed) <= set(ABLATIONS[name])
        for key, want in ABLATIONS[name].items():
            node = c
            for part in key.split("."):
                node = getattr(node, part)
            assert node == want
        assert RunConfig.from_json(c.to_json()) == c


def test_ablation_record_must_match_its_values():
    with pytest.raises(ConfigError, match="ablation 'no_scale' means deform.scale = false"):
        RunConfig.preset("local").with_overrides(["ablation=no_scale"])
    with pytest.raises(ConfigError, match="did you mean 'no_scale'"):
        RunConfig.preset("local").with_ablation("noscale")
    assert RunConfig.preset("local").with_ablation(None) == RunConfig.preset("local")
    assert RunConfig.preset("local").ablation is None


# ------------------------------------------------------------------ resume keeps an ablation
@pytest.mark.parametrize("name", ["no_scale", "remesh_once", "adaptive"])
def test_ablation_resume_equals_uninterrupted(tmp_path, name):
    a = _target_run(tmp_path, "a", name, epochs=7, every=3)
    while not a.done:
        a.step()
    b = _target_run(tmp_path, "b", name, epochs=7, every=3)
    for _ in range(4):                          # past the remesh at epoch 3 (periodic schedules)
        b.step()
    b.save()
    b.close()
    b = Run.resume(tmp_path / "b")
    assert b.epoch == 4 and b.config.ablation == name
    while not b.done:
        b.step()
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert a.remesh_count == b.remesh_count == (0 if name == "remesh_once" else 3)
    if name == "no_scale":
        assert torch.equal(b.q.detach()[:, 3:], torch.ones_like(b.q.detach()[:, 3:]))
