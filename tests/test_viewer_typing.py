"""Typing while a run steps: a focused text field counts as interaction (full frame rate, as for
the mouse) for as long as it has the keyboard focus, and every character typed between two frames
shows in the next one (imgui would otherwise spread a typist's key events over several frames,
which at the few frames a second of a loaded machine put characters seconds behind)."""

from __future__ import annotations

import time

import pytest

from tests.test_viewer import SPOT, _click_button, _io, _tick, gl  # noqa: F401 - the GL fixture
from tests.test_viewer_pacing import _Stepping


@pytest.mark.gui
def test_focused_text_field_keeps_the_full_frame_rate(gl, tmp_path):
    ps = gl
    from app.viewer import Viewer, ViewerOptions

    ps.remove_everything()
    o = ViewerOptions(fps_running=30, frame_budget=0.05, min_fps_running=3, interact_s=0.2)
    v = Viewer(SPOT, tmp_path / "s", o)
    v.attach()
    try:
        _tick(ps, 2)
        v.still_cost = 0.1                     # a slow still frame: 0.1 / 0.05 -> the 3 fps floor

        def period_while_stepping():
            v.worker = _Stepping()             # the pacing reads only a worker's alive/paused flags
            try:
                return v.frame_period()
            finally:
                v.worker = None
        time.sleep(0.3)
        _tick(ps)
        assert not v.interacting and period_while_stepping() == pytest.approx(1 / 3)
        _click_button(ps, v, "prompt")         # focus the prompt field
        psim, io = _io()
        time.sleep(0.3)                        # longer than interact_s, no key pressed
        _tick(ps)
        assert io.WantTextInput and v.interacting and period_while_stepping() == pytest.approx(1 / 30)
        # a typist's key presses queued between two frames, as the window delivers them (key
        # down, its character, key up): all of them show in the next frame, not one per frame
        for ch in "spiky horn":
            key = psim.ImGuiKey_Space if ch == " " else getattr(psim, f"ImGuiKey_{ch.upper()}")
            io.AddKeyEvent(key, True)
            io.AddInputCharactersUTF8(ch)
            io.AddKeyEvent(key, False)
        _tick(ps)
        assert v.ui.prompt == "spiky horn"
        io.AddKeyEvent(psim.ImGuiKey_Enter, True)
        _tick(ps)
        io.AddKeyEvent(psim.ImGuiKey_Enter, False)
        _tick(ps)
        time.sleep(0.3)                        # the field lost the focus: back to the budget
        _tick(ps)
        assert not io.WantTextInput and not v.interacting and period_while_stepping() == pytest.approx(1 / 3)
        assert v.ui.prompt == "spiky horn"
    finally:
        v.close()
        ps.clear_user_callback()
        ps.remove_everything()
