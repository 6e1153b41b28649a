"""radmesh.session: the edit tree, branching from snapshots, save/reload, autosave, the worker
thread (bounded queue, Pause/Resume/Stop) and export in the user's units, driving the real Run
with the offline target guidance on a small sphere."""

from __future__ import annotations

import json
import shutil
import time

import numpy as np
import pytest
import trimesh

from radmesh.errors import RunError, SelectionError
from radmesh.mesh import Mesh, load_mesh
from radmesh.run import load_snapshot
from radmesh.session import RunWorker, Session
from tests.edits import FAST, OFFSET, SCALE, run_to_end as _finish, wait_until as _wait
from tests.shapes import bump_cap


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    d = tmp_path_factory.mktemp("sess")
    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    T = bump_cap(V)
    trimesh.Trimesh(T * SCALE + OFFSET, F, process=False).export(d / "target.obj")
    # corner UVs: a distinct value per corner so a wrong mapping cannot pass
    uv = np.stack([np.arange(len(F) * 3) % 97 / 97.0, np.arange(len(F) * 3) // 97 / 97.0], 1).reshape(-1, 3, 2)
    mesh = Mesh(V * SCALE + OFFSET, F, corner_uvs=uv)
    sel = V[:, 1] > 0.55
    return d, mesh, sel


@pytest.fixture(scope="module")
def grown(problem, tmp_path_factory):
    d, mesh, sel = problem
    s = Session(mesh, tmp_path_factory.mktemp("s1") / "session")
    e1 = s.new_edit("original", 0, selection=sel, prompt="", guidance="target", target=str(d / "target.obj"),
                    epochs=6, overrides=FAST)
    w, ups = _finish(s, e1.id)
    return s, e1, w, ups


def test_edit_runs_and_autosaves_every_snapshot(grown, problem):
    s, e1, w, ups = grown
    kinds = [u.kind for u in ups]
    assert kinds[0] == "started" and kinds[-1] == "done" and kinds.count("epoch") <= 6
    assert s.nodes[e1.id].status == "done" and s.nodes[e1.id].epoch == 6
    # snapshots at epochs 0, 3, 6 and their names are recorded in session.json on disk
    on_disk = json.loads((s.directory / "session.json").read_text())
    node = [n for n in on_disk["nodes"] if n["id"] == e1.id][0]
    assert node["snapshots"] == ["rmsh0-epoch0.npz", "rmsh1-epoch3.npz", "rmsh2-epoch6.npz"]
    assert [t.kind for t in s.timeline(e1.id)] == ["snapshot"] * 3 + ["result"]
    # unselected vertices of every snapshot equal snapshot 0's bit for bit (local run)
    g0 = s.geometry(e1.id, 0)
    for k in (1, 2):
        gk = s.geometry(e1.id, k)
        assert np.array_equal(gk.normalized[~gk.selection], g0.normalized[~g0.selection])
    # geometry is reported in the user's units: untouched vertices equal the input ones
    _, mesh, sel = problem
    far = mesh.vertices[:, 1] < OFFSET[1] - 0.2 * SCALE
    gl = s.geometry(e1.id, -1)
    d = np.abs(gl.vertices[:, None, :] - mesh.vertices[far][None]).sum(-1).min(0)
    assert d.max() < 1e-9


def test_branch_from_snapshot_uses_its_geometry(grown, problem):
    s, e1, _, _ = grown
    d, _, _ = problem
    snap1 = load_snapshot(s.run_dir(e1.id) / "snapshots" / "rmsh1-epoch3.npz")
    sel = snap1.vertices[:, 0] > 0.3
    child = s.new_edit(e1.id, 1, selection=sel, guidance="target", target=str(d / "target.obj"),
                       epochs=3, overrides=FAST)
    assert child.parent == e1.id and child.parent_snapshot == 1 and child.id in s.nodes[e1.id].children
    V, F, bsel, norm = s.base(child.id)
    assert np.array_equal(V, snap1.vertices) and np.array_equal(F, snap1.faces) and np.array_equal(bsel, sel)
    assert norm is not None and norm.to_dict() == s.nodes[e1.id].normalization
    def factory(cfg):
        from radmesh.guidance import make_guidance
        return make_guidance("target", **cfg.guidance_options())

    w = s.start(child.id, guidance_factory=factory)
    _wait(lambda: w.run is not None or not w.alive, 120)
    run = w.run
    assert run is not None, w.error
    # the child's run started in the parent's normalized frame from snapshot 1's geometry
    assert np.array_equal(run.original_vertices, snap1.vertices)
    assert run.normalization.to_dict() == s.nodes[e1.id].normalization
    _wait(lambda: (w.poll() or True) and not w.alive, 240)
    assert s.nodes[child.id].status == "done"
    # a second branch from the same snapshot is a sibling
    sib = s.new_edit(e1.id, 1, selection=~sel, guidance="target", target=str(d / "target.obj"), epochs=3)
    assert s.nodes[e1.id].children == [child.id, sib.id]


def test_save_and_reload_restores_tree(grown, tmp_path):
    s, e1, _, _ = grown
    s.save()
    r = Session.open(s.directory)
    assert json.loads(r.to_json())["nodes"] == json.loads(s.to_json())["nodes"]
    assert [t.name for t in r.timeline(e1.id)] == [t.name for t in s.timeline(e1.id)]
    assert np.array_equal(r.geometry(e1.id, 2).vertices, s.geometry(e1.id, 2).vertices)
    # "save as" copies the folder and continues there
    s2 = Session.open(s.directory)
    dst = s2.save(tmp_path / "copy")
    r2 = Session.open(dst)
    assert sorted(r2.nodes) == sorted(s.nodes)
    assert np.array_equal(r2.geometry(e1.id, -1).faces, s.geometry(e1.id, -1).faces)


def test_export_in_user_units_keeps_uvs_outside_edit(grown, problem, tmp_path):
    s, e1, _, _ = grown
    _, mesh, _ = problem
    p = s.export(e1.id, tmp_path / "out.obj")
    m = load_mesh(p)
    g = s.geometry(e1.id, -1)
    assert np.allclose(m.vertices, g.vertices, atol=1e-5)        # OBJ text precision
    keep = g.uv_origin >= 0
    assert keep.sum() > 0.5 * len(g.faces) and (~keep).sum() > 0
    assert np.allclose(m.corner_uvs[keep], mesh.corner_uvs[g.uv_origin[keep]], atol=1e-6)
    # a kept face really is an untouched input face (same corners, user units)
    fo = g.uv_origin[keep]
    assert np.allclose(g.vertices[g.faces[keep]], mesh.vertices[mesh.faces[fo]], atol=1e-9)
    s.export(e1.id, tmp_path / "out.ply")
    assert load_mesh(tmp_path / "out.ply").vertices.shape == g.vertices.shape


def test_pause_resume_stop_and_interrupted_reload(problem, tmp_path):
    d, mesh, sel = problem
    s = Session(mesh, tmp_path / "session")
    e = s.new_edit("original", 0, selection=sel, guidance="target", target=str(d / "target.obj"),
                   epochs=200, overrides=FAST)
    w = s.start(e.id, queue_size=2)
    got = []
    _wait(lambda: (got.extend(w.poll()) or True) and w.epochs_stepped >= 4, 120)
    # a kill now loses at most one remesh interval: the folder opens as an interrupted edit
    crash = tmp_path / "crash"
    shutil.copytree(s.directory, crash)
    c = Session.open(crash)
    assert c.nodes[e.id].status == "interrupted" and len(c.nodes[e.id].snapshots) >= 2
    w.pause()
    time.sleep(0.3)
    got.extend(w.poll())
    n0 = w.epochs_stepped
    for _ in range(10):
        time.sleep(0.1)
        got.extend(w.poll())
    assert w.epochs_stepped == n0 and w.state == "paused"
    w.resume()
    _wait(lambda: (got.extend(w.poll()) or True) and w.epochs_stepped > n0 + 1, 60)
    w.stop()
    got.extend(w.poll())
    assert not w.alive and got[-1].kind == "stopped"
    assert s.nodes[e.id].status == "stopped"
    ck = s.run_dir(e.id) / "checkpoint.npz"
    assert ck.is_file()
    stopped_at = got[-1].epoch
    # the queue never held more than its bound
    assert w.updates.maxsize == 2
    # Continue resumes from the checkpoint's epoch
    r = Session.open(s.directory)
    w2 = r.resume(e.id)
    got2 = []
    _wait(lambda: (got2.extend(w2.poll()) or True) and (any(u.kind == "started" for u in got2) or not w2.alive), 60)
    assert w2.run is not None, w2.error
    started = next(u for u in got2 if u.kind == "started")
    assert started.epoch == stopped_at          # the resumed run begins where Stop left it
    w2.stop()


class _ScriptRun:
    """A scripted step source with the Run interface (test-only)."""

    def __init__(self, n=50, fail_at=None):
        self.epoch, self.total_epochs, self.fail_at = 0, n, fail_at
        self.vertices = np.zeros((4, 3)); self.faces = np.array([[0, 1, 2], [0, 2, 3]])
        self.selection = np.ones(4, bool); self.snapshots = []; self.latest_renders = None
        self.saved = 0

    @property
    def done(self):
        return self.epoch >= self.total_epochs

    def step(self):
        from radmesh.run import EpochInfo
        if self.fail_at is not None and self.epoch == self.fail_at:
            raise FloatingPointError("NaN geometry at epoch 3")
        self.epoch += 1
        self.vertices = self.vertices + 1.0
        return EpochInfo(self.epoch, 1.0 / self.epoch, {}, 2, 4, 0.0, False)

    def save(self):
        self.saved += 1

    def finish(self):
        return {"epochs": self.epoch}


def test_worker_backpressure_and_order():
    run = _ScriptRun(50)
    w = RunWorker(lambda: run, queue_size=3).start()
    time.sleep(0.5)
    # nobody drains: the worker blocks on the full queue (started + 3 puts pending at most)
    assert run.epoch <= 4
    seen = []
    _wait(lambda: (seen.extend(w.poll()) or True) and not w.alive, 20)
    seen.extend(w.poll())
    eps = [u.epoch for u in seen if u.kind == "epoch"]
    assert eps == list(range(1, 51))
    assert [u.vertices[0, 0] for u in seen if u.kind == "epoch"] == [float(e) for e in eps]
    assert seen[-1].kind == "done" and seen[-1].summary == {"epochs": 50}


def test_worker_reports_errors_and_stop_never_deadlocks():
    w = RunWorker(lambda: _ScriptRun(10, fail_at=3)).start()
    ups = []
    _wait(lambda: (ups.extend(w.poll()) or True) and not w.alive, 10)
    ups.extend(w.poll())
    assert ups[-1].kind == "error" and "NaN geometry at epoch 3" in ups[-1].message and w.state == "error"
    run = _ScriptRun(10_000)
    w = RunWorker(lambda: run, queue_size=1).start()
    time.sleep(0.2)                 # queue full, worker blocked in put
    w.stop(timeout=5)
    assert not w.alive and run.saved == 1
    assert w.poll()[-1].kind == "stopped"


def test_bad_requests_are_refused_clearly(problem, tmp_path):
    d, mesh, sel = problem
    s = Session(mesh, tmp_path / "s")
    with pytest.raises(SelectionError, match="vertices"):
        s.new_edit("original", 0, selection=np.ones(5, bool), guidance="target", target="x.obj")
    with pytest.raises(SelectionError, match="empty"):
        s.new_edit("original", 0, selection=np.zeros(len(mesh.vertices), bool), guidance="target", target="x")
    with pytest.raises(RunError, match="target mesh"):
        s.new_edit("original", 0, selection=sel, guidance="target", target=None)
    with pytest.raises(RunError, match="already holds a session"):
        Session(mesh, tmp_path / "s")
    with pytest.raises(RunError, match="cannot open session"):
        Session.open(tmp_path / "nowhere")
    with pytest.raises(RunError, match="no edit"):
        s.geometry("edit-99")


def test_a_session_in_use_is_refused_to_another_process(grown):
    import subprocess
    import sys
    from pathlib import Path

    s = grown[0]
    code = ("import sys; from radmesh.session import Session; from radmesh.errors import RunLocked\n"
            f"try:\n    Session.open({str(s.directory)!r})\nexcept RunLocked as e:\n    print(e); sys.exit(3)")
    r = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 3 and f"in use by pid {__import__('os').getpid()}" in r.stdout
    # this process may reopen it (the viewer does), and the lock lasts until the last one closes
    again = Session.open(s.directory)
    again.close()
    r = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 3


def test_reopen_leaves_damaged_snapshots_out_of_the_timeline(grown, tmp_path):
    s, e1, _, _ = grown
    s.save()
    copy = tmp_path / "copy"
    shutil.copytree(s.directory, copy, ignore=shutil.ignore_patterns(".lock"))
    names = [t.name for t in s.timeline(e1.id)]
    snap = copy / "edits" / e1.id / "run" / "snapshots" / f"{names[1]}.npz"
    data = bytearray(snap.read_bytes())
    data[len(data) // 2] ^= 0xFF
    snap.write_bytes(bytes(data))
    with Session.open(copy) as r:
        assert [p.name for p, _ in r.damaged] == [snap.name] and "sha256" in r.damaged[0][1]
        assert [t.name for t in r.timeline(e1.id)] == [n for n in names if n != names[1]]
        assert np.array_equal(r.geometry(e1.id, -1).vertices, s.geometry(e1.id, -1).vertices)
        assert snap.read_bytes() == bytes(data)  # left as it was
