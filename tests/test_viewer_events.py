"""The viewer on the GLFW backend with real X input (XTest on our own Xvfb, in a child process):
the lasso records the cursor path at the event rate (a dense star of mouse moves injected between
two frames selects what the star covers, checked against an independent projection and
matplotlib's polygon test), and the idle viewer draws only on input or at its low tick while any
input wakes it at once. Also the first window's size (GPU: 80% of the monitor; llvmpipe: small)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from tests.machine import unavailable
from tests.test_viewer import REPO, SPOT, _start_xvfb, project_glm, screen_xy

NO_XTEST = 3        # the child's exit status when libXtst cannot be loaded


# --------------------------------------------------------------------------------------- child
class _XTest:
    """Real X input through libXtst (what xdotool uses)."""

    def __init__(self) -> None:
        import ctypes

        self.c = ctypes
        self.x11 = ctypes.CDLL("libX11.so.6")
        self.xt = ctypes.CDLL("libXtst.so.6")
        self.x11.XOpenDisplay.restype, self.x11.XOpenDisplay.argtypes = ctypes.c_void_p, [ctypes.c_char_p]
        self.d = self.x11.XOpenDisplay(None)
        self.xt.XTestFakeMotionEvent.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                                                 ctypes.c_ulong]
        self.xt.XTestFakeButtonEvent.argtypes = [ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_ulong]
        self.xt.XTestFakeKeyEvent.argtypes = [ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_ulong]
        self.x11.XKeysymToKeycode.argtypes = [ctypes.c_void_p, ctypes.c_ulong]
        self.x11.XSync.argtypes = [ctypes.c_void_p, ctypes.c_int]

    def move(self, x: float, y: float) -> None:
        self.xt.XTestFakeMotionEvent(self.d, -1, int(round(x)), int(round(y)), 0)

    def button(self, down: bool) -> None:
        self.xt.XTestFakeButtonEvent(self.d, 1, int(down), 0)

    def ctrl(self, down: bool) -> None:
        self.xt.XTestFakeKeyEvent(self.d, self.x11.XKeysymToKeycode(self.d, 0xFFE3), int(down), 0)   # Control_L

    def sync(self) -> None:
        import time

        self.x11.XSync(self.d, 0)
        time.sleep(0.2)             # the X server has delivered them to the window's queue


def _window_origin() -> tuple[int, int]:
    import ctypes

    import polyscope_bindings

    lib = ctypes.CDLL(polyscope_bindings.__file__)
    lib.glfwGetCurrentContext.restype = ctypes.c_void_p
    lib.glfwGetWindowPos.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int)]
    x, y = ctypes.c_int(), ctypes.c_int()
    lib.glfwGetWindowPos(lib.glfwGetCurrentContext(), ctypes.byref(x), ctypes.byref(y))
    return x.value, y.value


def star(c, r_out, r_in, n_tips=5, step=3.0) -> np.ndarray:
    """A concave star's outline sampled every ``step`` pixels, (M,2)."""
    t = np.arange(2 * n_tips) * np.pi / n_tips - np.pi / 2
    r = np.where(np.arange(2 * n_tips) % 2 == 0, r_out, r_in)
    corners = np.c_[c[0] + r * np.cos(t), c[1] + r * np.sin(t)]
    pts = []
    for a, b in zip(corners, np.roll(corners, -1, 0)):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        pts += [a + (b - a) * i / k for i in range(k)]
    return np.asarray(pts)


def _child(scenario: str, out: str) -> int:
    import threading
    import time

    import polyscope as ps

    from app.main import init_polyscope
    from app.viewer import Viewer, ViewerOptions

    try:
        xt = _XTest()
    except OSError as e:
        print(f"no XTest: {e}", file=sys.stderr)
        return NO_XTEST
    init_polyscope("glfw")
    ps.set_window_size(1200, 900)
    ps.remove_everything()
    v = Viewer(SPOT, Path(out).parent / "session", ViewerOptions(idle_fps=1.0, interact_s=0.3))
    v.attach()
    assert v.events is not None, "no GLFW event stream"
    c = (v.shown.V.min(0) + v.shown.V.max(0)) / 2
    d = np.array([1.5, 0.45, 1.1])
    ps.look_at(tuple(c + 3.2 * d / np.linalg.norm(d)), tuple(c))
    for _ in range(3):
        ps.frame_tick()
    ox, oy = _window_origin()
    res: dict = {}
    if scenario == "lasso":
        v.ui.visible_only = False
        xy = screen_xy(ps, v.shown.V)
        poly = star(xy.mean(0) + [80, 0], 230, 95)
        xt.move(ox + poly[0, 0], oy + poly[0, 1])
        xt.ctrl(True)
        xt.sync()
        ps.frame_tick()
        xt.button(True)
        xt.sync()
        ps.frame_tick()
        assert v.lasso.active, "the gesture did not start"
        for p in poly[1:]:                          # the whole star between two frames
            xt.move(ox + p[0], oy + p[1])
        xt.sync()
        frames0 = v.frames
        ps.frame_tick()
        xt.button(False)
        xt.sync()
        ps.frame_tick()
        xt.ctrl(False)
        xt.sync()
        ps.frame_tick()
        p = ps.get_view_camera_parameters()
        np.savez(out, selection=v.shown.selection, V=v.shown.V, poly=poly, view=np.asarray(p.get_view_mat()),
                 fov=p.get_fov_vertical_deg(), wh=np.asarray(ps.get_window_size()))
        res["frames"] = v.frames - frames0
    elif scenario == "idle":
        t0 = time.perf_counter()
        n = v.loop(until=lambda: time.perf_counter() - t0 > 3.0)
        res["idle_frames"], res["idle_wakes"] = n, dict(v.wakes)
        # a tick so rare it never comes: only the input can end this wait
        v.opt = ViewerOptions(idle_fps=0.001, interact_s=0.3)
        v.wakes = {}
        fired = threading.Event()

        def poke():
            time.sleep(1.0)
            xt.move(ox + 700, oy + 400)
            xt.x11.XSync(xt.d, 0)
            fired.set()

        th = threading.Thread(target=poke)
        th.start()
        n2 = v.loop(until=lambda: fired.is_set() and v.wakes.get("input", 0) >= 1)
        th.join()
        res["woken_frames"], res["woken_wakes"] = n2, dict(v.wakes)
    v.close()
    Path(out).with_suffix(".json").write_text(json.dumps(res))
    return 0


# --------------------------------------------------------------------------------------- tests
def _run_child(scenario: str, tmp_path: Path) -> tuple[dict, Path]:
    if shutil.which("Xvfb") is None:
        unavailable("Xvfb is not installed (apt-get install xvfb)")
    proc, r, display = _start_xvfb()
    out = tmp_path / f"{scenario}.npz"
    try:
        run = subprocess.run([sys.executable, "-m", "tests.test_viewer_events", scenario, str(out)],
                             env=dict(os.environ, DISPLAY=display), capture_output=True, text=True, timeout=300,
                             cwd=REPO)
    finally:
        proc.kill()
        os.close(r)
    if run.returncode == NO_XTEST:
        unavailable("libXtst is not installed (apt-get install libxtst6, or xdotool which pulls it)")
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(out.with_suffix(".json").read_text()), out


@pytest.mark.gui
def test_lasso_keeps_a_dense_path_injected_between_two_frames(tmp_path):
    res, out = _run_child("lasso", tmp_path)
    z = np.load(out)
    V, poly, sel = z["V"], z["poly"], z["selection"]
    w, h = (int(x) for x in z["wh"])
    view, fov = z["view"], float(z["fov"])
    xy = project_glm(V, view, fov, w, h)
    inside = MplPath(poly).contains_points(xy)
    a, b = poly, np.roll(poly, -1, 0)
    ab = b - a
    t = np.clip(np.einsum("nkd,kd->nk", xy[:, None] - a[None], ab) / (ab ** 2).sum(1), 0, 1)
    dist = np.linalg.norm(xy[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min(1)
    robust = dist > 1.5
    # the star's five tips and five notches are all there: its area, not a triangle's
    hull_only = MplPath(poly[[0, len(poly) // 3, 2 * len(poly) // 3]]).contains_points(xy)
    assert inside.sum() > 800 and (inside != hull_only).sum() > 300
    assert res["frames"] == 3, res                          # all of it reached the viewer in one frame
    assert np.array_equal(sel[robust], inside[robust]), (int(sel.sum()), int(inside.sum()))


@pytest.mark.gui
@pytest.mark.slow
def test_idle_viewer_draws_on_input_and_its_low_tick_only(tmp_path):
    res, _ = _run_child("idle", tmp_path)
    # 3 s without input at idle_fps=1: about 3 frames (it was 30 a second), each one at the tick
    assert res["idle_frames"] <= 5, res
    # the 3 s are spent waiting for the 1 Hz idle tick (two whole ticks, then the loop's end). A
    # frame with a redraw still pending waits the frame period instead, which is a few ms: on a loaded
    # machine the first one or two frames after start-up do (seen in full runs)
    assert set(res["idle_wakes"]) <= {"tick", "until", "period"}, res
    assert res["idle_wakes"].get("tick", 0) >= 2, res
    # with a tick that never comes, a single X mouse move wakes the viewer and ends the loop
    assert res["woken_wakes"].get("input", 0) >= 1, res


def test_default_window_size():
    from app.window import SMALL_WINDOW, default_window_size, is_software_renderer

    assert default_window_size("NVIDIA GeForce RTX 4090/PCIe/SSE2", (2560, 1440)) == (2048, 1152)
    assert default_window_size("AMD Radeon RX 7900 XTX (radeonsi, navi31, LLVM 15.0.7, DRM 3.54)",
                               (1920, 1080)) == (1536, 864)
    for soft in ("llvmpipe (LLVM 15.0.6, 256 bits)", "softpipe", "Mesa X11 (Software Rasterizer)"):
        assert is_software_renderer(soft) and default_window_size(soft, (2560, 1440)) == SMALL_WINDOW
    assert default_window_size("NVIDIA H100", None) == SMALL_WINDOW          # EGL: no monitor
    assert default_window_size("", (2560, 1440)) == SMALL_WINDOW
    with pytest.raises(ValueError):
        default_window_size("NVIDIA", (100, 100), share=0)


@pytest.mark.gui
def test_viewer_command_window_default_under_llvmpipe_and_window_wins(tmp_path):
    """`radmesh-viewer` on Xvfb (llvmpipe): the small default; `--window` still wins."""
    if shutil.which("Xvfb") is None:
        unavailable("Xvfb is not installed (apt-get install xvfb)")
    from PIL import Image

    proc, r, display = _start_xvfb()
    try:
        env = dict(os.environ, DISPLAY=display)
        sizes = {}
        for name, extra in (("default", []), ("window", ["--window", "700x500"])):
            shot = tmp_path / f"{name}.png"
            run = subprocess.run([sys.executable, "-m", "app.main", str(SPOT), "--frames", "2", "--screenshot",
                                  str(shot), *extra], env=env, capture_output=True, text=True, timeout=120, cwd=REPO)
            assert run.returncode == 0, run.stderr[-2000:]
            sizes[name] = Image.open(shot).size
    finally:
        proc.kill()
        os.close(r)
    assert sizes == {"default": (960, 600), "window": (700, 500)}


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1], sys.argv[2]))
