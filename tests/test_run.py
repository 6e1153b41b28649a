"""The run loop on CPU with the offline target guidance: growth, locality, quality, schedule, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from radmesh.config import RunConfig
from radmesh.errors import RunError, SelectionError
from radmesh.guidance import make_guidance
from radmesh.guidance.base import Guidance
from radmesh.mesh import face_quality
from radmesh.run import Run, load_snapshot
from tests.shapes import bump_cap


def _sphere(sub: int = 3) -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=sub, radius=1.0)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def _chamfer(A: np.ndarray, FA: np.ndarray, B: np.ndarray, FB: np.ndarray, n: int = 4000) -> float:
    """Symmetric mean point-to-surface distance (samples on each surface, exact closest points on the
    other), so identical surfaces give 0 rather than a sampling-noise floor."""
    import igl

    rng = np.random.default_rng(0)
    pa = trimesh.sample.sample_surface(trimesh.Trimesh(A, FA, process=False), n, seed=rng)[0]
    pb = trimesh.sample.sample_surface(trimesh.Trimesh(B, FB, process=False), n, seed=rng)[0]
    da = igl.point_mesh_squared_distance(pa, np.asarray(B, float), np.asarray(FB, np.int64))[0]
    db = igl.point_mesh_squared_distance(pb, np.asarray(A, float), np.asarray(FA, np.int64))[0]
    return float(np.sqrt(da).mean() + np.sqrt(db).mean())


def _config(epochs: int, every: int, **over: object) -> RunConfig:
    ov = [f"epochs={epochs}", f"remesh.every={every}", "render.resolution=64", "render.views=4",
          "optim.lr=0.01", "seed=3", "device=cpu", "remesh.init_iterations=3"]
    ov += [f"{k}={v}" for k, v in over.items()]
    return RunConfig.preset("local").with_overrides(ov)


@pytest.fixture(scope="module")
def cap_problem(tmp_path_factory):
    V, F = _sphere(3)
    T = bump_cap(V, height=0.45)
    d = tmp_path_factory.mktemp("target")
    target = d / "target.obj"
    # The run normalizes the sphere by its AABB (extent 2): a unit sphere is already normalized,
    # so the target, given in the same units, is mapped with the same transform.
    trimesh.Trimesh(T, F, process=False).export(target)
    sel = V[:, 1] > 0.55
    return V, F, T, sel, target


@pytest.fixture(scope="module")
def grown(cap_problem, tmp_path_factory):
    V, F, T, sel, target = cap_problem
    cfg = _config(60, 20, **{"guidance.kind": "target", "guidance.target": str(target)})
    g = make_guidance("target", **cfg.guidance_options())
    out = tmp_path_factory.mktemp("run")
    run = Run((V, F), sel, cfg, g, out_dir=out)
    infos = [run.step() for _ in range(60)]
    summary = run.finish()
    return run, infos, summary, out


@pytest.mark.slow
def test_local_run_grows_toward_target(grown, cap_problem):
    V, F, T, sel, _ = cap_problem
    run, infos, summary, out = grown
    before = _chamfer(V, F, T, F)
    after = _chamfer(run.vertices, run.faces, T, F)
    assert after <= 0.5 * before, (before, after)
    # Losses trend down.
    first = np.mean([i.loss for i in infos[:5]])
    last = np.mean([i.loss for i in infos[-5:]])
    assert last < 0.7 * first


@pytest.mark.slow
def test_unselected_region_bit_identical(grown):
    run, _, _, _ = grown
    s0 = run.snapshots[0]
    ref = s0.vertices[~s0.selection]
    for s in run.snapshots[1:]:
        np.testing.assert_array_equal(s.vertices[~s.selection], ref)
    np.testing.assert_array_equal(run.vertices[~run.selection], ref)
    # and they are the input vertices themselves (normalization of a unit sphere is exact up to fp)
    assert (~run.selection).sum() == (~run.original_selection).sum()


@pytest.mark.slow
def test_quality_and_schedule(grown):
    run, infos, summary, out = grown
    for s in run.snapshots:
        assert face_quality(s.vertices, s.faces).mean() >= 0.9, s.name
    assert [s.epoch for s in run.snapshots] == [0, 20, 40, 60]
    assert [i.epoch for i in infos if i.remeshed] == [20, 40, 60]
    assert [s.index for s in run.snapshots] == [0, 1, 2, 3]
    files = sorted(p.name for p in (out / "snapshots").iterdir())
    snaps = ["rmsh0-epoch0.npz", "rmsh1-epoch20.npz", "rmsh2-epoch40.npz", "rmsh3-epoch60.npz"]
    assert files == sorted(snaps + [n + ".sha256" for n in snaps])  # each with its checksum
    # Face count changes as the shape grows (the target length is absolute).
    assert len({s.n_faces for s in run.snapshots}) > 1


@pytest.mark.slow
def test_run_directory_layout(grown):
    run, infos, summary, out = grown
    for name in ["config.json", "log.csv", "final.obj", "final.ply", "summary.json",
                 "renders/turntable.png", "evolution.gif"]:
        assert (out / name).is_file(), name
    rows = (out / "log.csv").read_text().strip().splitlines()
    assert rows[0].startswith("epoch,loss")
    assert len(rows) == 61
    s = json.loads((out / "summary.json").read_text())
    assert s["faces"] == len(run.faces) and s["epochs"] == 60
    assert 0.9 <= s["fq_mean"] <= 1.0
    snap = np.load(out / "snapshots" / "rmsh1-epoch20.npz")
    for key in ["deformed_verts", "deformed_faces", "original_verts", "original_faces", "new2old_fi",
                "original_vsel", "deformed_vsel", "original_geometry_xyz_for_current_triangles",
                "deform_by_csd_cfg", "dataset_cfg", "radmesh_exp_avg", "radmesh_exp_avg_sq",
                "radmesh_adam_step", "radmesh_rng"]:
        assert key in snap.files, key
    assert snap["new2old_fi"].shape[0] == snap["deformed_faces"].shape[0]
    # preserved faces keep their original index; faces made by remeshing are -1
    fo = snap["new2old_fi"]
    assert (fo == -1).any() and (fo >= 0).any()
    # the original-surface map lies on the original sphere
    oxyz = snap["original_geometry_xyz_for_current_triangles"]
    r = np.linalg.norm(oxyz, axis=1)
    assert np.abs(r - 1).max() < 0.02
    s1 = load_snapshot(out / "snapshots" / "rmsh1-epoch20.npz")
    assert s1.index == 1 and s1.epoch == 20


def _small_run(tmp_path, cap_problem, name, epochs=24, every=8, **over):
    V, F, T, sel, target = cap_problem
    cfg = _config(epochs, every, **{"guidance.kind": "target", "guidance.target": str(target), **over})
    return Run((V, F), sel, cfg, make_guidance("target", **cfg.guidance_options()), out_dir=tmp_path / name)


@pytest.mark.slow
def test_resume_equivalence(tmp_path, cap_problem):
    a = _small_run(tmp_path, cap_problem, "a")
    while not a.done:
        a.step()
    # b is "killed" after 13 epochs: it resumes from its last snapshot (epoch 8)
    b = _small_run(tmp_path, cap_problem, "b")
    for _ in range(13):
        b.step()
    del b
    b = Run.resume(tmp_path / "b")
    assert b.epoch == 8
    while not b.done:
        b.step()
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    # c checkpoints mid-interval (Ctrl-C) and resumes from exactly there
    c = _small_run(tmp_path, cap_problem, "c")
    for _ in range(13):
        c.step()
    c.save()
    c.close()  # the writer's lock goes with it (a killed process drops it too)
    c = Run.resume(tmp_path / "c")
    assert c.epoch == 13
    while not c.done:
        c.step()
    np.testing.assert_array_equal(a.vertices, c.vertices)
    assert len((tmp_path / "c" / "log.csv").read_text().strip().splitlines()) == 25


@pytest.mark.slow
def test_interpolated_optimizer_state_switch(tmp_path, cap_problem):
    on = _small_run(tmp_path, cap_problem, "on", epochs=8, every=4)
    off = _small_run(tmp_path, cap_problem, "off", epochs=8, every=4,
                     **{"remesh.interpolate_optimizer_state": "false"})
    for _ in range(4):
        on.step()
        off.step()
    # right after the first remesh
    assert on.adam.step_count == 8 and off.adam.step_count == 0
    assert float(on.adam.exp_avg_sq.abs().sum()) > 0
    assert float(off.adam.exp_avg.abs().sum()) == 0 and float(off.adam.exp_avg_sq.abs().sum()) == 0
    assert on.q.shape[0] == len(on.base_vertices)
    # moments are per-vertex attributes of the new mesh
    assert on.adam.exp_avg.shape == (len(on.base_vertices), 6)


def test_empty_and_bad_selection(cap_problem, tmp_path):
    V, F, T, sel, target = cap_problem
    cfg = _config(2, 1, **{"guidance.kind": "target", "guidance.target": str(target)})
    g = make_guidance("target", **cfg.guidance_options())
    with pytest.raises(SelectionError, match="empty"):
        Run((V, F), np.zeros(len(V), bool), cfg, g)
    with pytest.raises(SelectionError, match="vertices"):
        Run((V, F), np.ones(len(V) - 1, bool), cfg, g)


@pytest.mark.slow
def test_select_all_is_global_mode(cap_problem):
    V, F, T, sel, target = cap_problem
    cfg = RunConfig.preset("global").with_overrides(
        ["epochs=3", "remesh.every=3", "render.resolution=48", "render.views=2", "device=cpu",
         "guidance.kind=target", f"guidance.target={target}"])
    run = Run((V, F), np.ones(len(V), bool), cfg, make_guidance("target", **cfg.guidance_options()))
    assert not run.local and run.inflation == 0.0
    for _ in range(3):
        run.step()
    assert run.selection.all() and run.remesh_count == 1


def test_nan_geometry_stops_with_message(cap_problem, tmp_path):
    V, F, T, sel, target = cap_problem
    cfg = _config(5, 100, **{"guidance.kind": "target", "guidance.target": str(target),
                             "inflate.enabled": "false", "remesh.enabled": "false"})
    run = Run((V, F), sel, cfg, make_guidance("target", **cfg.guidance_options()), out_dir=tmp_path / "n")
    run.step()
    with torch.no_grad():
        run.q[:] = float("nan")
    with pytest.raises(RunError, match="NaN"):
        run.step()
    assert (tmp_path / "n" / "snapshots" / "rmsh0-epoch0.npz").is_file()


@pytest.mark.slow
def test_layers_lengths_and_snapshot_roundtrip(grown):
    from radmesh.run.layers import ALL_LAYERS, FACE_LAYERS

    run, _, _, out = grown
    lay = run.layers()
    assert set(lay) == set(ALL_LAYERS)
    for name, arr in lay.items():
        n = len(run.faces) if name in FACE_LAYERS else len(run.vertices)
        assert arr.shape == (n,), name
    np.testing.assert_array_equal(lay["face_quality"], face_quality(run.vertices, run.faces))
    assert lay["displacement"][~run.selection].max() == 0.0
    # right after the final remesh q is at rest: unit scale, no rotation
    np.testing.assert_allclose(lay["scale"], 1.0, atol=1e-6)
    assert lay["rotation_angle"].max() < 1e-2
    assert lay["optimizer_activity"].max() > 0
    for s in run.snapshots:
        disk = load_snapshot(s.path)
        assert set(disk.layers) == set(ALL_LAYERS)
        for name in ALL_LAYERS:
            np.testing.assert_array_equal(disk.layers[name], s.layers[name])
        assert disk.layers["face_quality"].shape == (s.n_faces,)


class _Flaky(Guidance):
    """Wraps a guidance: poisons some gradient entries with NaN, or raises Ctrl-C at an epoch."""

    def __init__(self, inner, *, nan_epochs=(), interrupt_at=None):
        super().__init__()
        self.inner, self.nan_epochs, self.interrupt_at = inner, set(nan_epochs), interrupt_at
        self.last_terms = {}

    def attach(self, norm):
        self.inner.attach(norm)

    def loss(self, images, *, epoch, cameras, lights=None, alpha=None):
        if epoch == self.interrupt_at:
            raise KeyboardInterrupt
        loss = self.inner.loss(images, epoch=epoch, cameras=cameras, lights=lights, alpha=alpha)
        self.last_terms = self.inner.last_terms
        if epoch in self.nan_epochs:
            # d/dx of 0*sqrt(x-x-1) is NaN wherever it is evaluated
            h, w = images.shape[-2] // 2, images.shape[-1] // 2
            c = images[:, :, h - 1:h + 1, w - 1:w + 1]  # pixels on the mesh, so the NaN reaches q
            loss = loss + 0.0 * torch.sqrt(c - c.detach() - 1).sum()
        return loss


def test_nan_gradients_are_zeroed_and_logged(cap_problem, tmp_path):
    V, F, T, sel, target = cap_problem
    cfg = _config(4, 100, **{"guidance.kind": "target", "guidance.target": str(target),
                             "remesh.enabled": "false", "inflate.enabled": "false"})
    g = _Flaky(make_guidance("target", **cfg.guidance_options()), nan_epochs={2})
    run = Run((V, F), sel, cfg, g, out_dir=tmp_path / "r")
    infos = [run.step() for _ in range(4)]
    assert [i.nan_grads > 0 for i in infos] == [False, True, False, False]
    assert torch.isfinite(run.q).all() and np.isfinite(run.vertices).all()
    rows = (tmp_path / "r" / "log.csv").read_text().strip().splitlines()
    col = rows[0].split(",").index("nan_grads")
    assert [int(r.split(",")[col]) > 0 for r in rows[1:]] == [False, True, False, False]


def test_ctrl_c_writes_checkpoint_and_resumes(cap_problem, tmp_path):
    from radmesh.cli import _drive

    V, F, T, sel, target = cap_problem
    cfg = _config(6, 4, **{"guidance.kind": "target", "guidance.target": str(target)})
    inner = make_guidance("target", **cfg.guidance_options())
    run = Run((V, F), sel, cfg, _Flaky(inner, interrupt_at=3), out_dir=tmp_path / "k")
    assert _drive(run, quiet=True) == 130
    assert (tmp_path / "k" / "checkpoint.npz").is_file()
    back = Run.resume(tmp_path / "k", guidance=inner)
    assert back.epoch == 2 and back.resumed_from.name == "checkpoint.npz"
    while not back.done:
        back.step()
    assert back.epoch == 6 and back.remesh_count == 2
