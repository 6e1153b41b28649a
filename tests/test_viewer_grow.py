"""Live Grow from the GUI controls with the real Run and target guidance: the frame loop keeps
going, the mesh is updated in place between remeshes and re-registered at remeshes, Pause stops
the epoch counter and Resume continues it, Stop leaves a saved snapshot; then scrub and branch."""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

from radmesh.run import load_snapshot
from tests.test_viewer import H, _click_button, _tick, gl  # noqa: F401 - the GL fixture
from tests.shapes import bump_cap

# epochs about as heavy as a small real edit (~0.1 s here; Spot at 256² x 8 views is ~0.3 s): on
# a 642-vertex sphere with 4 tiny views an epoch took 50 ms, which measured the GIL hand-off more
# than the frame loop
FAST = ("render.resolution=128; render.views=8; device=cpu; remesh.every=10; remesh.init_iterations=2; "
        "optim.lr=0.01; seed=4")


@pytest.fixture
def sphere_case(tmp_path):
    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "sphere.obj")
    T = bump_cap(V)
    trimesh.Trimesh(T, F, process=False).export(tmp_path / "target.obj")
    np.save(tmp_path / "sel.npy", V[:, 1] > 0.55)
    return tmp_path


def _frames_until(ps, v, pred, timeout=120.0, fps=40.0):
    t0 = time.perf_counter()
    n = 0
    while not pred():
        ts = time.perf_counter()
        ps.frame_tick()
        n += 1
        time.sleep(max(0.002, 1 / fps - (time.perf_counter() - ts)))
        if time.perf_counter() - t0 > timeout:
            raise AssertionError(f"timed out; worker state {v.worker and v.worker.state}, errors {v.errors}")
    return n


@pytest.mark.gui
@pytest.mark.slow
@pytest.mark.parametrize("worker", ["thread", "process"])
def test_grow_pause_resume_stop_scrub_branch(gl, sphere_case, worker):
    ps = gl
    from app.viewer import Viewer, ViewerOptions

    d = sphere_case
    ps.remove_everything()
    ps.set_window_size(1024, 900)
    v = Viewer(d / "sphere.obj", d / "session", ViewerOptions(torch_threads=1, mesh_refresh_s=0.0, render_budget=1.0,
                                                                  worker=worker))
    v.attach()
    try:
        _tick(ps, 2)
        v.ui.npy_text = str(d / "sel.npy")
        _click_button(ps, v, "Load selection")
        assert v.shown.selection.sum() == int(np.load(d / "sel.npy").sum())
        v.ui.guidance_idx = v.guidance_kinds.index("target")
        v.ui.target_text = str(d / "target.obj")
        # the child process runs ahead of the GUI by up to two queues of updates: a longer run
        # makes sure Stop lands before the last epoch
        v.ui.epochs = 30 if worker == "thread" else 200
        v.ui.adv["extra"] = FAST
        _tick(ps)
        _click_button(ps, v, "Grow")
        assert v.worker is not None and v.worker_node == "edit-1", v.errors
        node = v.worker_node
        faces_seen, epochs_seen = [], []
        regs0 = v.n_registrations

        def watch():
            faces_seen.append(len(v.shown.F))
            epochs_seen.append(v.epoch)
            return False

        n_frames = _frames_until(ps, v, lambda: watch() or v.epoch >= 5)
        # Pause: the epoch counter stops (after the epoch in flight)
        _click_button(ps, v, "Pause")
        _frames_until(ps, v, lambda: v.worker.waiting, 30)
        _tick(ps, 3)
        e_paused = v.worker.epochs_stepped
        t_pause = time.perf_counter()
        _frames_until(ps, v, lambda: time.perf_counter() - t_pause > 1.0, 10)
        assert v.worker.epochs_stepped == e_paused and v.epoch == e_paused
        _click_button(ps, v, "Resume")
        n_frames += _frames_until(ps, v, lambda: watch() or v.epoch >= max(22, e_paused + 12))
        assert v.epoch > e_paused
        # live display: positions updated in place between remeshes, re-registered at the remesh
        # (a frame uploads only the newest of the states it drained, so updates <= frames)
        assert v.n_updates >= 5
        assert v.n_registrations >= regs0 + 2          # start + the remesh at epoch 10 (and 20)
        assert len(set(faces_seen)) >= 2, "the face count never changed at a remesh"
        _click_button(ps, v, "Stop")
        n_frames += _frames_until(ps, v, lambda: not v.worker.alive, 60)
        _tick(ps, 2)
        epochs_run = v.worker.epochs_stepped
        assert n_frames > 1.0 * epochs_run, (n_frames, epochs_run)
        s = v.session
        assert s.nodes[node].status == "stopped"
        snaps = sorted((s.run_dir(node) / "snapshots").glob("rmsh*.npz"))
        assert len(snaps) >= 3 and (s.run_dir(node) / "checkpoint.npz").is_file()
        assert v.losses and len(v.losses) == epochs_run and np.isfinite(v.losses).all()
        # scrub: each snapshot shows its own face count
        tl = s.timeline(node)
        for k, e in enumerate(tl):
            v.show_node(node, k)
            _tick(ps)
            if e.kind == "snapshot":
                assert len(v.shown.F) == load_snapshot(e.path).n_faces
        # branch from snapshot 1
        v.show_node(node, 1)
        _tick(ps)
        snap1 = load_snapshot(tl[1].path)
        _click_button(ps, v, "New edit from here")
        assert v.shown.selection.sum() == 0
        v.set_selection(snap1.vertices[:, 0] > 0.4)
        v.ui.epochs = 3
        _tick(ps)
        _click_button(ps, v, "Grow")
        child = v.worker_node
        assert child != node and s.nodes[child].parent == node and s.nodes[child].parent_snapshot == 1
        _frames_until(ps, v, lambda: v.worker.run is not None or not v.worker.alive, 60)
        assert np.array_equal(v.worker.run.original_vertices, snap1.vertices), v.errors
        _frames_until(ps, v, lambda: not v.worker.alive, 120)
        assert s.nodes[child].status == "done" and child in s.nodes[node].children
    finally:
        v.close()
        ps.set_window_size(1280, H)
        ps.clear_user_callback()
        ps.remove_everything()
