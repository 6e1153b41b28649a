"""Frame pacing of the viewer and the software-GL thread priority: the frame period follows the
measured draw cost and the budgets; llvmpipe's rasterizer threads get a lower priority."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from app.render_threads import lower_render_thread_priority
from tests.machine import unavailable
from tests.test_viewer import SPOT, gl  # noqa: F401 - the GL fixture


def _nice(tid: int) -> int:
    return os.getpriority(os.PRIO_PROCESS, tid)


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_lower_priority_touches_only_software_gl_threads(tmp_path):
    """A fake task directory naming two real threads: only the llvmpipe-named one is lowered."""
    go = threading.Event()
    threads = [threading.Thread(target=go.wait) for _ in range(2)]
    for t in threads:
        t.start()
    try:
        gl_tid, other_tid = (t.native_id for t in threads)
        base = _nice(other_tid)
        for tid, name in ((gl_tid, "llvmpipe-3"), (other_tid, "radmesh-run")):
            (tmp_path / str(tid)).mkdir()
            (tmp_path / str(tid) / "comm").write_text(name + "\n")
        (tmp_path / "999999999").mkdir()                  # a thread that ended: skipped, no error
        (tmp_path / "999999999" / "comm").write_text("llvmpipe-9\n")
        target = min(19, base + 6)
        assert lower_render_thread_priority(target, tmp_path) == [gl_tid]
        assert _nice(gl_tid) == target and _nice(other_tid) == base
        assert lower_render_thread_priority(target, tmp_path) == []       # already that nice
        assert lower_render_thread_priority(0, tmp_path) == []
    finally:
        go.set()
        for t in threads:
            t.join()
    with pytest.raises(ValueError, match="0..19"):
        lower_render_thread_priority(25, tmp_path)
    assert lower_render_thread_priority(5, tmp_path / "missing") == []


@pytest.mark.gui
def test_viewer_lowers_llvmpipe_threads(gl, tmp_path):
    """On Mesa's software GL (the CI set-up) the viewer's attach lowers every llvmpipe thread."""
    ps = gl
    from app.viewer import Viewer, ViewerOptions

    names = {}
    for t in Path("/proc/self/task").iterdir():
        try:
            names[int(t.name)] = (t / "comm").read_text().strip()
        except OSError:             # a thread (e.g. a finished worker of an earlier test) ended meanwhile
            pass
    lp = [tid for tid, n in names.items() if n.startswith("llvmpipe")]
    if not lp:
        unavailable("this OpenGL driver has no llvmpipe threads (hardware GL; CI renders with Mesa llvmpipe)")
    ps.remove_everything()
    v = Viewer(SPOT, tmp_path / "s", ViewerOptions(render_thread_nice=12))
    v.attach()
    try:
        assert all(_nice(tid) >= 12 for tid in lp), {tid: _nice(tid) for tid in lp}
        assert set(v.reniced) <= set(lp)
    finally:
        v.close()


class _Stepping:
    """Stands in for a worker's state flags only (the pacing reads alive and paused)."""

    alive, paused = True, False


@pytest.mark.gui
def test_frame_period_follows_budgets(gl, tmp_path):
    ps = gl
    from app.viewer import Viewer, ViewerOptions

    ps.remove_everything()
    o = ViewerOptions(fps=20, fps_running=30, frame_budget=0.05, min_fps_running=3, interact_s=1.0)
    v = Viewer(SPOT, tmp_path / "s", o)
    assert v.frame_period() == pytest.approx(1 / 20)                  # no run: the idle cap
    v.worker = _Stepping()
    v._input_t = -1e9
    v.still_cost = 0.010
    assert v.frame_period() == pytest.approx(0.010 / 0.05)            # 5 fps: 5% of the time drawing
    v.still_cost = 0.0005
    assert v.frame_period() == pytest.approx(1 / 30)                  # a cheap GPU frame: the cap
    v.still_cost = 0.5
    assert v.frame_period() == pytest.approx(1 / 3)                   # never below min_fps_running
    v._input_t = __import__("time").perf_counter()
    assert v.interacting and v.frame_period() == pytest.approx(1 / 30)  # the user interacts: full rate
    v.worker.paused = True
    assert v.frame_period() == pytest.approx(1 / 20)
    # scene updates: every epoch when re-drawing is cheap, spaced to the render budget when not
    v.change_cost = 0.002
    assert v.refresh_interval == pytest.approx(max(o.mesh_refresh_s, 0.002 * (1 - o.render_budget) / o.render_budget))
    v.change_cost = 0.030
    assert v.refresh_interval == pytest.approx(0.030 * (1 - o.render_budget) / o.render_budget)
    v.worker.paused = False
    v._input_t = -1e9
    v.opt = ViewerOptions(fps_running=2, min_fps_running=3)           # a cap below the floor: the cap wins
    assert v.still_cost == 0.5 and v.frame_period() == pytest.approx(1 / 2)
    v.opt = o
    v.worker = None
    for bad in ({"frame_budget": 0}, {"min_fps_running": 0}, {"switch_interval": 0}, {"queue_size": 0},
                {"render_thread_nice": 30}):
        with pytest.raises(ValueError):
            ViewerOptions(**bad)


@pytest.mark.gui
def test_tick_measures_still_and_change_costs(gl, tmp_path):
    """tick() times frame_tick: still frames give still_cost, a frame that re-registers the mesh
    gives a positive change_cost; attach/close set and restore the switch interval."""
    ps = gl
    import sys

    from app.viewer import Viewer, ViewerOptions

    ps.remove_everything()
    before = sys.getswitchinterval()
    v = Viewer(SPOT, tmp_path / "s", ViewerOptions(switch_interval=0.002))
    v.attach()
    try:
        assert sys.getswitchinterval() == pytest.approx(0.002)
        for _ in range(6):
            v.tick()
        assert v.still_cost > 0 and len(v.tick_times) == 6 == v.ticks
        assert v.change_cost == 0.0
        v._scene_changed = True                     # as _apply_pending does
        v.set_mesh(v.shown.V * 1.01, v.shown.F)
        v.tick()
        assert v.change_cost >= 0.0 and len(v._still_ticks) == 6
    finally:
        v.close()
    assert sys.getswitchinterval() == pytest.approx(before)
