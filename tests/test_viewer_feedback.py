"""What the screen says, driven through the real viewer's buttons (injected imgui input) with a
real Run: the Selection panel names whose selection the shown mesh carries (a running or
finished edit's own, as remeshed, tinted on screen) apart from the user's next selection, and the
status line always reads the latest event."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_viewer import H, _click_button, _tick, gl  # noqa: F401 - the GL fixture
from tests.test_viewer_grow import _frames_until, sphere_case  # noqa: F401 - fixture

FAST = ("render.resolution=40; render.views=2; device=cpu; remesh.every=3; remesh.init_iterations=2; "
        "optim.lr=0.01; seed=3")


def _blue_pixels(ps) -> int:
    """Mesh pixels in the edited-region tint (blue well above red) in a scene-only screenshot."""
    img = ps.screenshot_to_buffer(transparent_bg=False, include_UI=False)[..., :3].astype(int)
    return int(((img[..., 2] - img[..., 0]) > 60).sum())


@pytest.mark.gui
@pytest.mark.slow
def test_selection_panel_and_status_follow_the_run(gl, sphere_case):
    ps = gl
    from app.viewer import Viewer, ViewerOptions

    d = sphere_case
    ps.remove_everything()
    ps.set_window_size(1024, 900)
    v = Viewer(d / "sphere.obj", d / "session", ViewerOptions(torch_threads=1, mesh_refresh_s=0.0, render_budget=1.0))
    v.attach()
    try:
        _tick(ps, 2)
        n_sel = int(np.load(d / "sel.npy").sum())
        v.ui.npy_text = str(d / "sel.npy")
        _tick(ps)
        _click_button(ps, v, "Load selection")
        _tick(ps)
        assert v.panel_text["status"] == f"loaded {d / 'sel.npy'}: {n_sel} vertices selected"
        shown, nxt = v.panel_text["selection"]
        assert shown == "showing the original (no edit)"
        assert nxt == f"next edit: {n_sel} / {len(v.shown.V)} vertices selected  (orange)"
        assert _blue_pixels(ps) < 20                     # the original carries no edit's selection
        v.ui.guidance_idx = v.guidance_kinds.index("target")
        v.ui.target_text = str(d / "target.obj")
        v.ui.epochs = 7
        v.ui.adv["extra"] = FAST
        _tick(ps)
        _click_button(ps, v, "Grow")
        assert v.worker is not None, v.errors
        v.drain = lambda: 0                              # hold the stream for one frame: read the status first
        _tick(ps)
        del v.drain
        assert v.panel_text["status"].startswith("starting edit 1")
        statuses: list[str] = []

        def watch():
            statuses.append(v.panel_text.get("status", ""))
            return False

        _frames_until(ps, v, lambda: watch() or (v.shown.node_selection is not None and v.epoch >= 1), 300)
        _tick(ps)
        # during the run: the edit's own selection (as remeshed, not the loaded file's count),
        # and an empty next selection, each labelled
        mine = v.shown.node_selection
        assert len(mine) == len(v.shown.V) and 0 < mine.sum() < len(v.shown.V)
        shown, nxt = v.panel_text["selection"]
        assert shown.startswith('edit 1 "target') and shown.endswith(
            f"deforms {int(mine.sum())} / {len(v.shown.V)} vertices (its selection, as remeshed; blue)"), shown
        assert nxt == f"next edit: 0 / {len(v.shown.V)} vertices selected  (none = a global edit)"
        assert not v.panel_text["status"].startswith("starting"), v.panel_text["status"]
        ps.reset_camera_to_home_view()
        _tick(ps)
        assert _blue_pixels(ps) > 200                    # its region is tinted on screen
        _frames_until(ps, v, lambda: watch() or not v.worker.alive, 300)
        _tick(ps, 2)
        watch()
        assert any(s.startswith("edit-1 running: epoch 0/7, ") and s.endswith(" selected vertices")
                   for s in statuses), statuses
        assert any(s.startswith("edit-1 remeshed at epoch 3: ") for s in statuses), statuses
        assert v.panel_text["status"] == "edit-1 done at epoch 7/7"
        shown, _ = v.panel_text["selection"]
        assert "deforms" in shown and v.shown.node_selection is not None and 0 < v.shown.node_selection.sum() < len(v.shown.V)
        # the next event replaces it
        _click_button(ps, v, "Select all")
        _tick(ps)
        assert v.panel_text["status"] == f"selection all: {len(v.shown.V)} / {len(v.shown.V)} vertices"
        # an error is the latest event too
        v.ui.npy_text = str(d / "missing.npy")
        _tick(ps)
        _click_button(ps, v, "Load selection")
        _tick(ps)
        assert v.panel_text["status"].startswith("error: ") and "missing.npy" in v.panel_text["status"]
    finally:
        v.close()
        ps.set_window_size(1280, H)
        ps.clear_user_callback()
        ps.remove_everything()
