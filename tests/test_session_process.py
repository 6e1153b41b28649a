"""The process worker (``Session.start(..., worker="process")``): the run is built and stepped in a
spawned child; updates, autosave, Pause/Resume/Stop and errors behave as with the thread worker.
Driven with the real Run and the offline target guidance on a small sphere."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
import trimesh

from radmesh.errors import RunError
from radmesh.mesh import Mesh
from radmesh.run import load_snapshot
from radmesh.session import ProcessRunWorker, RunMirror, Session
from tests.edits import FAST, OFFSET, SCALE, run_to_end, wait_until as _wait
from tests.shapes import bump_cap


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:        # a zombie (exited, not yet reaped) counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


# picklable run factories for the error paths (the child imports this module by name)
class _Raise:
    def __call__(self):
        raise ValueError("bad target mesh: boom")


class _Exit:
    def __call__(self):
        os._exit(3)


class _Sleep:
    def __call__(self):
        time.sleep(600)


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    d = tmp_path_factory.mktemp("psess")
    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    T = bump_cap(V)
    trimesh.Trimesh(T * SCALE + OFFSET, F, process=False).export(d / "target.obj")
    return d, Mesh(V * SCALE + OFFSET, F), V[:, 1] > 0.55


def test_process_worker_matches_thread_worker(problem, tmp_path):
    """Same edit, same seed, one thread in both: the child's run is the thread's run, bit for bit,
    and the session's bookkeeping (session.json, result.npz) written in the parent is the same."""
    d, mesh, sel = problem
    res = {}
    for kind in ("thread", "process"):
        s = Session(mesh, tmp_path / kind)
        e = s.new_edit("original", 0, selection=sel, guidance="target", target=str(d / "target.obj"),
                       epochs=6, overrides=FAST)
        w, ups = run_to_end(s, e.id, torch_threads=1, worker=kind)
        res[kind] = (s, e, w, ups)
    (st, et, wt, ut), (sp, ep, wp, up) = res["thread"], res["process"]
    assert isinstance(wp, ProcessRunWorker) and isinstance(wp.run, RunMirror)
    assert [u.kind for u in up] == [u.kind for u in ut] == ["started"] + ["epoch"] * 6 + ["done"]
    assert wp.epochs_stepped == 6 and wp.state == "done" and wp.step_seconds > 0 and wp.layer_seconds > 0
    assert not _pid_alive(wp.pid)
    # every streamed update carries the same numbers
    for a, b in zip(ut, up):
        assert a.epoch == b.epoch
        if a.kind == "epoch":
            assert a.info.loss == b.info.loss and np.array_equal(a.vertices, b.vertices)
            assert (a.faces is None) == (b.faces is None) and (a.snapshot is None) == (b.snapshot is None)
            assert set(a.layers) == set(b.layers)
            for k in a.layers:
                assert np.array_equal(a.layers[k], b.layers[k]), k
    # the parent's autosave: session.json and result.npz identical to the thread worker's
    nt = json.loads((st.directory / "session.json").read_text())["nodes"]
    np_ = json.loads((sp.directory / "session.json").read_text())["nodes"]
    strip = lambda ns: [{k: v for k, v in n.items() if k != "seconds"} for n in ns]   # noqa: E731
    assert strip(nt) == strip(np_)
    assert sp.nodes[ep.id].status == "done" and sp.nodes[ep.id].snapshots == [
        "rmsh0-epoch0.npz", "rmsh1-epoch3.npz", "rmsh2-epoch6.npz"]
    with np.load(st.node_dir(et.id) / "result.npz") as zt, np.load(sp.node_dir(ep.id) / "result.npz") as zp:
        assert sorted(zt.files) == sorted(zp.files)
        for k in zt.files:
            assert np.array_equal(zt[k], zp[k]), k
    # the run folder (snapshots) was written by the child, identical to the thread run's
    for name in sp.nodes[ep.id].snapshots:
        a = load_snapshot(st.run_dir(et.id) / "snapshots" / name)
        b = load_snapshot(sp.run_dir(ep.id) / "snapshots" / name)
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    # the mirror holds the final state of the run
    m = wp.run
    assert np.array_equal(m.vertices, wt.run.vertices) and np.array_equal(m.faces, wt.run.faces)
    assert [x.name for x in m.snapshots] == [x.name for x in wt.run.snapshots]
    assert np.array_equal(m.original_vertices, wt.run.original_vertices)
    assert m.normalization.to_dict() == wt.run.normalization.to_dict()
    assert m.epoch == 6 and m.done
    assert np.array_equal(m.layers(["face_quality"])["face_quality"], wt.run.layers(["face_quality"])["face_quality"])


def test_process_pause_resume_stop_and_continue(problem, tmp_path):
    d, mesh, sel = problem
    s = Session(mesh, tmp_path / "session")
    e = s.new_edit("original", 0, selection=sel, guidance="target", target=str(d / "target.obj"),
                   epochs=200, overrides=FAST)
    w = s.start(e.id, queue_size=2, torch_threads=1, worker="process")
    got = []
    _wait(lambda: (got.extend(w.poll()) or True) and w.epochs_stepped >= 4, 120)
    w.pause()
    _wait(lambda: (got.extend(w.poll()) or True) and w.waiting, 30)
    got.extend(w.poll())
    n0 = w.epochs_stepped
    assert got[-1].epoch == n0                    # the waiting flag arrives after the last epoch
    for _ in range(10):
        time.sleep(0.1)
        got.extend(w.poll())
    assert w.epochs_stepped == n0 and w.state == "paused" and got[-1].epoch == n0
    w.resume()
    _wait(lambda: (got.extend(w.poll()) or True) and w.epochs_stepped > n0 + 1, 60)
    assert not w.waiting
    w.stop()
    got.extend(w.poll())
    assert not w.alive and got[-1].kind == "stopped" and not _pid_alive(w.pid)
    assert w.updates.maxsize == 2
    assert s.nodes[e.id].status == "stopped" and s.nodes[e.id].epoch == got[-1].epoch
    assert (s.run_dir(e.id) / "checkpoint.npz").is_file()
    stopped_at = got[-1].epoch
    # Continue in a process too: it begins where Stop left it
    r = Session.open(s.directory)
    w2 = r.resume(e.id, torch_threads=1, worker="process")
    got2 = []
    _wait(lambda: (got2.extend(w2.poll()) or True) and (any(u.kind == "started" for u in got2) or not w2.alive), 60)
    assert w2.run is not None, w2.error
    assert next(u for u in got2 if u.kind == "started").epoch == stopped_at == w2.run.epoch
    assert len(w2.run.snapshots) == len(s.nodes[e.id].snapshots)
    w2.stop()
    assert not w2.alive and r.nodes[e.id].status == "stopped"


def test_process_errors_come_back_as_updates():
    # an exception in the child's run factory
    w = ProcessRunWorker(_Raise()).start()
    _wait(lambda: not w.alive, 60)
    ups = w.poll()
    assert [u.kind for u in ups] == ["error"] and "ValueError: bad target mesh: boom" in ups[0].message
    assert w.state == "error" and w.error == "ValueError: bad target mesh: boom"
    # a child that dies without a word
    w = ProcessRunWorker(_Exit()).start()
    _wait(lambda: not w.alive, 60)
    ups = w.poll()
    assert [u.kind for u in ups] == ["error"] and "exit code 3" in ups[0].message and w.state == "error"
    # closures cannot cross to a process: an actionable error at start, before any child exists
    with pytest.raises(RunError, match="picklable"):
        ProcessRunWorker(lambda: None).start()


def test_process_stop_timeout_terminates_a_hung_child():
    w = ProcessRunWorker(_Sleep()).start()
    pid = w.pid
    t0 = time.perf_counter()
    w.stop(timeout=1.0)
    assert time.perf_counter() - t0 < 20
    assert not w.alive and not _pid_alive(pid)
    ups = w.poll()
    assert ups and ups[-1].kind == "error" and w.state == "error"
    # a child that never builds its run is ended after start_timeout
    w = ProcessRunWorker(_Sleep(), start_timeout=1.0).start()
    _wait(lambda: not w.alive, 30)
    assert "did not build the run within 1 s" in w.poll()[-1].message and not _pid_alive(w.pid)


def test_session_process_worker_unpicklable_factory_fails_cleanly(problem, tmp_path):
    d, mesh, sel = problem
    s = Session(mesh, tmp_path / "session")
    e = s.new_edit("original", 0, selection=sel, guidance="target", target=str(d / "target.obj"),
                   epochs=3, overrides=FAST)
    with pytest.raises(RunError, match="picklable"):
        s.start(e.id, guidance_factory=lambda cfg: None, worker="process")
    assert s.nodes[e.id].status == "failed" and "picklable" in s.nodes[e.id].error
    with pytest.raises(RunError, match="worker must be one of"):
        s.start(e.id, worker="fork")
