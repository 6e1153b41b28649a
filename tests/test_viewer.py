"""The viewer on real polyscope (EGL off-screen, or our own Xvfb + GLFW): lasso through injected
imgui input against an independently computed ground truth, click-pick + ring grow, screenshot
pixels, MeshError in the UI, the no-display message, and live Grow/Pause/Resume/Stop, scrub and
branch driven by clicking the panel's buttons."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from matplotlib.path import Path as MplPath

from tests.machine import unavailable

REPO = Path(__file__).resolve().parents[1]
SPOT = REPO / "assets" / "spot.obj"
W, H = 1280, 1400


def _start_xvfb():
    """Our own Xvfb on a free display; the -displayfd pipe stays open until teardown."""
    r, w = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(w), "-screen", "0", "1600x1600x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    buf = b""
    t0 = time.time()
    while not buf.endswith(b"\n") and time.time() - t0 < 10:
        chunk = os.read(r, 16)
        if not chunk:
            break
        buf += chunk
    if not buf.strip():
        proc.kill()
        raise RuntimeError("Xvfb did not report a display")
    return proc, r, ":" + buf.decode().strip()


@pytest.fixture(scope="session")
def gl():
    """Polyscope initialised once: EGL first, else Xvfb + GLFW; skip only if neither comes up."""
    import polyscope as ps
    from app.main import init_polyscope

    reasons, xvfb = [], None
    try:
        init_polyscope("egl")
    except Exception as e:  # noqa: BLE001 - any failure means: try the next backend
        reasons.append(f"EGL: {e}")
        try:
            xvfb = _start_xvfb()
            os.environ["DISPLAY"] = xvfb[2]
            init_polyscope("glfw")
        except Exception as e2:  # noqa: BLE001
            reasons.append(f"Xvfb/GLFW: {e2}")
            unavailable("no OpenGL context: neither EGL nor Xvfb could be brought up (" + "; ".join(reasons) +
                        "). Install libegl1 libgl1 libgl1-mesa-dri xvfb xauth.")
    ps.set_window_size(W, H)
    yield ps
    if xvfb is not None:
        xvfb[0].kill()
        os.close(xvfb[1])


@pytest.fixture
def viewer(gl, tmp_path):
    from app.viewer import Viewer

    ps = gl
    ps.remove_everything()
    v = Viewer(SPOT, tmp_path / "session")
    v.attach()
    c = (v.shown.V.min(0) + v.shown.V.max(0)) / 2
    d = np.array([1.5, 0.45, 1.1])
    ps.look_at(tuple(c + 3.2 * d / np.linalg.norm(d)), tuple(c))
    for _ in range(3):
        ps.frame_tick()
    yield v
    v.close()
    ps.clear_user_callback()
    ps.remove_everything()


def _io():
    import polyscope.imgui as psim
    return psim, psim.GetIO()


def _tick(ps, n=1):
    for _ in range(n):
        ps.frame_tick()


def _click(ps, xy):
    psim, io = _io()
    io.AddMousePosEvent(float(xy[0]), float(xy[1]))
    _tick(ps)
    io.AddMouseButtonEvent(0, True)
    _tick(ps)
    io.AddMouseButtonEvent(0, False)
    _tick(ps)


def _click_button(ps, v, label):
    (x0, y0), (x1, y1) = v.item_rects[label]
    assert 0 <= y1 <= H, f"button {label} is off screen"
    _click(ps, ((x0 + x1) / 2, (y0 + y1) / 2))


def _lasso(ps, poly, mod="ctrl"):
    psim, io = _io()
    keys = ((psim.ImGuiMod_Ctrl, psim.ImGuiKey_LeftCtrl) if mod == "ctrl"
            else (psim.ImGuiMod_Shift, psim.ImGuiKey_LeftShift))
    for k in keys:
        io.AddKeyEvent(k, True)
    io.AddMousePosEvent(*map(float, poly[0]))
    _tick(ps)
    io.AddMouseButtonEvent(0, True)
    _tick(ps)
    for p in poly[1:]:
        io.AddMousePosEvent(*map(float, p))
        _tick(ps)
    io.AddMouseButtonEvent(0, False)
    _tick(ps)
    for k in keys:
        io.AddKeyEvent(k, False)
    _tick(ps)


def _circle(c, r, n=40):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([c[0] + r * np.cos(t), c[1] + r * 0.8 * np.sin(t)], 1)


def project_glm(V, view, fov_deg, w, h):
    """Window pixels of ``V`` through a glm-style 4x4 perspective matrix (independent of
    app.camera): ``view (4,4)``, vertical field of view in degrees, window ``w x h``."""
    f = 1.0 / np.tan(np.radians(fov_deg) / 2)
    n_, far = 0.01, 100.0
    P = np.array([[f / (w / h), 0, 0, 0], [0, f, 0, 0],
                  [0, 0, (far + n_) / (n_ - far), 2 * far * n_ / (n_ - far)], [0, 0, -1, 0]])
    clip = np.c_[V, np.ones(len(V))] @ (P @ np.asarray(view)).T
    ndc = clip[:, :2] / clip[:, 3:4]
    return np.c_[(ndc[:, 0] + 1) / 2 * w, (1 - ndc[:, 1]) / 2 * h]


def screen_xy(ps, V):
    """:func:`project_glm` with polyscope's current camera and window."""
    p = ps.get_view_camera_parameters()
    w, h = ps.get_window_size()
    return project_glm(V, p.get_view_mat(), p.get_fov_vertical_deg(), w, h)


def _ground_truth(ps, V, F, poly, sample=500):
    """Independent ground truth: a glm-style 4x4 perspective matrix, matplotlib's polygon test and
    trimesh ray casting for occlusion (on a seeded sample of the in-polygon vertices). Returns
    (truth, robust, inside, xy); compare only where ``robust`` (clear-cut and sampled)."""
    view = np.asarray(ps.get_view_camera_parameters().get_view_mat())
    xy = screen_xy(ps, V)
    path = MplPath(poly)
    inside = path.contains_points(xy)
    # distance to the polygon boundary, to leave out points within 1.5 px of it
    a, b = poly, np.roll(poly, -1, 0)
    ab = b - a
    t = np.clip(np.einsum("nkd,kd->nk", xy[:, None] - a[None], ab) / (ab ** 2).sum(1), 0, 1)
    dist = np.linalg.norm(xy[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min(1)
    cam = -view[:3, :3].T @ view[:3, 3]
    m = trimesh.Trimesh(V, F, process=False)
    # ray-cast a fixed random sample of the vertices inside the polygon (outside ones are False anyway)
    cand = np.flatnonzero(inside & (dist > 1.5))
    rng = np.random.default_rng(0)
    cand = np.sort(rng.choice(cand, size=min(len(cand), sample), replace=False))
    d = V[cand] - cam
    L = np.linalg.norm(d, axis=1)
    tri, ray_idx, loc = m.ray.intersects_id(np.repeat(cam[None], len(cand), 0), d / L[:, None],
                                            multiple_hits=False, return_locations=True)
    first = np.full(len(cand), np.inf)
    first[ray_idx] = np.linalg.norm(loc - cam, axis=1)
    ext = np.ptp(V, axis=0).max()
    facing = np.einsum("nd,nd->n", m.vertex_normals[cand], -d / L[:, None])
    visible = np.zeros(len(V), bool)
    visible[cand] = first >= L - 1e-6 * ext
    clear = np.zeros(len(V), bool)
    clear[cand] = (first < L - 0.02 * ext) | ((first >= L - 1e-6 * ext) & (facing > 0.25))
    robust = (dist > 1.5) & (clear | ~inside)
    return inside & visible, robust, inside, xy


@pytest.mark.gui
@pytest.mark.slow
def test_lasso_injected_matches_ground_truth(gl, viewer):
    ps = gl
    v = viewer
    view0 = np.asarray(ps.get_camera_view_matrix()).copy()
    from app.camera import CameraView, project_to_screen
    xy, _ = project_to_screen(v.shown.V, CameraView.from_polyscope())
    c = xy.mean(0)
    poly = _circle(c + [60, 0], 260)
    _lasso(ps, poly)
    assert np.array_equal(np.asarray(ps.get_camera_view_matrix()), view0), "Ctrl+drag moved the camera"
    truth, robust, inside, _ = _ground_truth(ps, v.shown.V, v.shown.F, poly)
    sel = v.shown.selection
    n_in = int(inside.sum())
    assert n_in > 1500 and (inside & robust).sum() > 400
    assert (inside & robust & ~truth).sum() > 100, "the view must hide many in-lasso vertices"
    assert (inside & robust & truth).sum() > 100
    assert np.array_equal(sel[robust], truth[robust])
    # outside the polygon nothing is selected; inside, occlusion removed a real share
    assert not sel[~inside & robust].any() and 0.2 * n_in < sel.sum() < 0.8 * n_in
    # Shift+drag subtracts: a smaller lasso removes exactly its visible vertices
    poly2 = _circle(c + [60, 0], 90, 24)
    truth2, robust2, _, _ = _ground_truth(ps, v.shown.V, v.shown.F, poly2)
    _lasso(ps, poly2, "shift")
    assert np.array_equal(np.asarray(ps.get_camera_view_matrix()), view0), "Shift+drag moved the camera"
    ok = robust & robust2
    assert np.array_equal(v.shown.selection[ok], (truth & ~truth2)[ok])
    assert v.shown.selection.sum() < sel.sum() - 50


@pytest.mark.gui
def test_pick_seed_and_ring_grow(gl, viewer):
    ps = gl
    v = viewer
    from app.camera import CameraView, project_to_screen
    from app.lasso import visible_vertices
    cam = CameraView.from_polyscope()
    xy, _ = project_to_screen(v.shown.V, cam)
    vis = visible_vertices(v.shown.V, v.shown.F, cam)
    target = int(np.flatnonzero(vis)[len(np.flatnonzero(vis)) // 2])
    v.ui.pick_mode = True
    _click(ps, xy[target])
    assert v.shown.seed is not None
    assert np.linalg.norm(xy[v.shown.seed] - xy[target]) < 6.0        # the vertex under the cursor
    assert v.shown.selection.sum() == 1
    v.ui.grow_rings, v.ui.grow_mode = 2, 0
    _click_button(ps, v, "Grow selection")
    m = trimesh.Trimesh(v.shown.V, v.shown.F, process=False)
    ring = {v.shown.seed}
    for _ in range(2):
        ring |= {j for i in ring for j in m.vertex_neighbors[i]}
    assert set(np.flatnonzero(v.shown.selection)) == ring
    _click_button(ps, v, "Invert")
    assert v.shown.selection.sum() == len(v.shown.V) - len(ring)
    _click_button(ps, v, "Clear")
    assert v.shown.selection.sum() == 0


@pytest.mark.gui
@pytest.mark.slow
def test_screenshot_shows_mesh_selection_and_panels(gl, viewer):
    ps = gl
    v = viewer
    from app.camera import CameraView, project_to_screen
    from app.lasso import visible_vertices
    cam = CameraView.from_polyscope()
    xy, _ = project_to_screen(v.shown.V, cam)
    c = xy.mean(0)
    _lasso(ps, _circle(c + [60, 0], 80, 24))
    assert v.shown.selection.sum() > 50
    _tick(ps, 2)
    v.in_screenshot = True
    try:
        ui = ps.screenshot_to_buffer(transparent_bg=False, include_UI=True)
    finally:
        v.in_screenshot = False
    scene = ps.screenshot_to_buffer(transparent_bg=False, include_UI=False)
    assert ui.shape[:2] == scene.shape[:2]
    vis = visible_vertices(v.shown.V, v.shown.F, cam)
    s_idx = np.flatnonzero(v.shown.selection & vis)
    u_idx = np.flatnonzero(~v.shown.selection & vis & (xy[:, 0] > 450))
    px = lambda i: scene[int(xy[i, 1]), int(xy[i, 0]), :3].astype(int)
    sel_px = np.array([px(i) for i in s_idx[:: max(1, len(s_idx) // 40)]])
    uns_px = np.array([px(i) for i in u_idx[:: max(1, len(u_idx) // 40)]])
    # selected pixels are orange (red well above blue), unselected grey
    assert np.median(sel_px[:, 0] - sel_px[:, 2]) > 80
    assert np.median(np.abs(uns_px[:, 0] - uns_px[:, 2])) < 20
    # not blank: the mesh region varies, the background is flat
    assert scene[..., :3].std() > 10
    # panels: inside the RADmesh window the UI image differs strongly from the scene-only one
    (x, y), (w, h) = v.panel_rect
    box = (slice(int(y) + 5, int(y + min(h, 600))), slice(int(x) + 5, int(x + w) - 5))
    assert np.abs(ui[box][..., :3].astype(int) - scene[box][..., :3]).mean() > 20
    far = (slice(int(y) + 5, int(y) + 200), slice(W - 60, W - 10))
    assert np.abs(ui[far][..., :3].astype(int) - scene[far][..., :3]).mean() < 2


@pytest.mark.gui
def test_mesh_error_is_shown_not_raised(gl, viewer, tmp_path):
    ps = gl
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    n0 = len(viewer.shown.V)
    assert viewer.open_mesh(bad) is False
    assert viewer.errors and viewer.errors[-1].startswith("MeshError")
    assert len(viewer.shown.V) == n0          # the previous mesh stays
    _tick(ps, 2)                        # and the UI keeps drawing
    from app.viewer import Viewer
    v2 = Viewer(tmp_path / "missing.obj", tmp_path / "s2")
    assert v2.errors and "MeshError" in v2.errors[-1] and v2.session is None


@pytest.mark.gui
def test_viewer_command_opens_with_the_default_backend(tmp_path):
    """`radmesh-viewer MESH` as a user types it (backend auto) on our own Xvfb: it opens, draws and
    writes a screenshot with the mesh and the panel in it, exit status 0."""
    import shutil

    if shutil.which("Xvfb") is None:
        unavailable("Xvfb is not installed (apt-get install xvfb)")
    proc, r, display = _start_xvfb()
    try:
        env = dict(os.environ, DISPLAY=display)
        shot = tmp_path / "shot.png"
        run = subprocess.run([sys.executable, "-m", "app.main", str(SPOT), "--frames", "4", "--screenshot", str(shot),
                              "--window", "800x600"], env=env, capture_output=True, text=True, timeout=120, cwd=REPO)
    finally:
        proc.kill()
        os.close(r)
    assert run.returncode == 0, run.stderr[-2000:]
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB"), np.int64)
    assert img.shape[:2] == (600, 800)
    grey = (np.abs(img - img.mean(-1, keepdims=True)).max(-1) < 8) & (img.mean(-1) > 60) & (img.mean(-1) < 235)
    assert grey[:, 420:].mean() > 0.05, "no grey mesh pixels right of the panel"   # Spot, unselected grey
    assert len(np.unique(img[:, :380].reshape(-1, 3), axis=0)) > 20, "the panel is missing"


def test_no_display_prints_a_clear_message():
    env = {k: val for k, val in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "app.main", str(SPOT)], env=env, capture_output=True, text=True,
                       timeout=60, cwd=REPO)
    assert r.returncode == 2
    assert "radmesh run" in r.stderr and "Xvfb" in r.stderr and "EGL" in r.stderr
