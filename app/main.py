"""``radmesh-viewer [MESH] [--session DIR]``: the interactive viewer.

With no display it prints how to proceed (``radmesh run`` or Xvfb/EGL) and exits with status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import radmesh  # noqa: F401 - first: sets OMP_WAIT_POLICY=PASSIVE before torch/numba load OpenMP

NO_DISPLAY_MESSAGE = (
    "radmesh-viewer needs a display, and none was found (DISPLAY / WAYLAND_DISPLAY are unset).\n"
    "  * To run an edit without a GUI, use `radmesh run`:  radmesh run MESH --prompt TEXT --select SEL.npy --out DIR\n"
    "  * To use the viewer on a headless machine, start a virtual X display (Xvfb), e.g.\n"
    "        xvfb-run -a -s \"-screen 0 1600x1000x24\" radmesh-viewer MESH\n"
    "    (apt-get install xvfb xauth libgl1 libgl1-mesa-dri), or render off-screen with EGL:\n"
    "        radmesh-viewer MESH --backend egl --frames N --screenshot shot.png"
)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="radmesh-viewer", description="RADmesh viewer: select, prompt, grow live, branch.")
    p.add_argument("mesh", nargs="?", default=None, help="mesh to open (default: assets/spot.obj)")
    p.add_argument("--session", default=None, metavar="DIR", help="session folder to open or create")
    p.add_argument("--backend", default="auto", choices=["auto", "glfw", "egl"],
                   help="polyscope backend (egl: off-screen, for scripted screenshots)")
    p.add_argument("--frames", type=int, default=None, help="quit after N frames")
    p.add_argument("--screenshot", default=None, help="write a screenshot (UI included) before quitting")
    p.add_argument("--fps", type=float, default=30.0, help="frame-rate cap while no run steps (default 30)")
    p.add_argument("--fps-running", type=float, default=30.0,
                   help="frame-rate cap while a run steps and you interact (default 30)")
    p.add_argument("--frame-budget", type=float, default=0.07,
                   help="while a run steps and you don't interact, draw frames for at most this fraction of the "
                        "time (default 0.07: polyscope holds the GIL while it draws; software GL ends up 3-5 fps)")
    p.add_argument("--window", default=None, metavar="WxH",
                   help="window size (default: 80%% of the primary monitor on a GPU; 960x600 under software GL, "
                        "which is fill-bound, or when the monitor is unknown)")
    p.add_argument("--refresh-ms", type=float, default=0.0,
                   help="while a run streams, update the shown mesh at most every this many ms (default 0: every "
                        "epoch, or as often as re-drawing within 4%% of the time allows)")
    p.add_argument("--worker", default=None, choices=["thread", "process"],
                   help="where the optimizer runs: a thread, or a spawned process (immune to the GUI holding the GIL); "
                        "default: the viewer's")
    return p.parse_args(argv)


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def init_polyscope(backend: str) -> None:
    """Initialise polyscope for the viewer (``backend``: auto|glfw|egl)."""
    import polyscope as ps

    ps.set_use_prefs_file(False)
    ps.set_program_name("RADmesh")
    ps.set_build_default_gui_panels(False)
    ps.set_open_imgui_window_for_user_callback(False)
    ps.set_frame_tick_limit_fps_mode("ignore_limits")
    ps.set_up_dir("y_up")
    ps.set_ground_plane_mode("shadow_only")
    ps.init({"auto": "auto", "glfw": "openGL3_glfw", "egl": "openGL3_egl"}[backend])


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    if a.backend != "egl" and not has_display():
        print(NO_DISPLAY_MESSAGE, file=sys.stderr)
        return 2
    try:
        init_polyscope(a.backend)
    except Exception as e:  # noqa: BLE001 - any failure to get a GL context: say what to do, no traceback
        print(f"radmesh-viewer: could not open an OpenGL window: {type(e).__name__}: {e}\n\n{NO_DISPLAY_MESSAGE}",
              file=sys.stderr)
        return 2
    from app.viewer import Viewer, ViewerOptions

    import polyscope as ps

    from app.window import default_window_size, gl_renderer, primary_monitor_size

    if a.window is None:
        w, h = default_window_size(gl_renderer(), primary_monitor_size())
    else:
        try:
            w, h = (int(x) for x in a.window.lower().split("x"))
            if w < 1 or h < 1:
                raise ValueError
        except ValueError:
            print(f"radmesh-viewer: --window must look like 960x600, got {a.window!r}", file=sys.stderr)
            return 2
    ps.set_window_size(w, h)
    try:
        opts = ViewerOptions(fps=a.fps, fps_running=a.fps_running, frame_budget=a.frame_budget,
                             mesh_refresh_s=a.refresh_ms / 1e3, **({"worker": a.worker} if a.worker else {}))
    except ValueError as e:
        print(f"radmesh-viewer: {e}", file=sys.stderr)
        return 2
    viewer = Viewer(Path(a.mesh) if a.mesh else None, a.session, opts)
    viewer.attach()
    try:
        viewer.loop(max_frames=a.frames)
        if a.screenshot:
            import polyscope as ps

            viewer.in_screenshot = True
            ps.screenshot(a.screenshot, transparent_bg=False, include_UI=True)
            viewer.in_screenshot = False
    finally:
        viewer.close()
    for e in viewer.errors:
        print(f"radmesh-viewer: {e}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
