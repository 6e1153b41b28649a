"""Attribute layers in the viewer (real polyscope, real Run with target guidance): after every
remesh each layer has the mesh's length and FQ equals face_quality; scrubbing shows exactly the
layers a snapshot was saved with; the FQ threshold heat map and the correspondence view; a
textured OBJ shown textured, "Unwrap new geometry" and the OBJ+MTL+PNG export."""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

from radmesh.mesh import face_quality, load_mesh
from radmesh.run import load_snapshot
from radmesh.run.layers import ALL_LAYERS, COSTLY, FACE_LAYERS
from tests.test_texture import make_textured_sphere
from tests.test_viewer import _tick, gl  # noqa: F401 - the GL fixture
from tests.shapes import bump_cap

FAST = ("render.resolution=40; render.views=2; device=cpu; remesh.every=3; remesh.init_iterations=2; "
        "optim.lr=0.01; seed=5")
SCALE, OFFSET = 3.0, np.array([1.0, -2.0, 0.5])


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    d = tmp_path_factory.mktemp("layers")
    obj = make_textured_sphere(d)
    m = load_mesh(obj)
    # user units differ from the run's normalized frame
    from radmesh.mesh import save_mesh
    save_mesh(d / "big.obj", m.vertices * SCALE + OFFSET, m.faces, corner_uvs=m.corner_uvs,
              texture_path=m.texture_path)
    (d / "big.mtl").write_text("newmtl material0\nKd 1 1 1\nmap_Kd sphere.png\n")
    V = m.vertices
    T = bump_cap(V)
    trimesh.Trimesh(T * SCALE + OFFSET, m.faces, process=False).export(d / "target.obj")
    return d, V[:, 1] > 0.55


def _mesh_pixels(ps, v):
    """Scene-only screenshot (no UI) from the home view, and the mask of non-background pixels."""
    ps.reset_camera_to_home_view()
    _tick(ps, 2)
    img = ps.screenshot_to_buffer(transparent_bg=True, include_UI=False)
    return img[..., :3].astype(int), img[..., 3] > 0


@pytest.fixture(scope="module")
def grown(gl, case, tmp_path_factory):
    """One real live run from the viewer, with every frame's layer/mesh consistency recorded."""
    from app.viewer import Viewer, ViewerOptions

    ps = gl
    d, sel = case
    ps.remove_everything()
    ps.set_window_size(900, 700)
    v = Viewer(d / "big.obj", tmp_path_factory.mktemp("s") / "session",
               ViewerOptions(torch_threads=1, costly_layers_every=4, mesh_refresh_s=0.0,
                             render_budget=1.0))
    v.attach()
    _tick(ps, 2)
    v.set_selection(sel)
    v.ui.guidance_idx = v.guidance_kinds.index("target")
    v.ui.target_text = str(d / "target.obj")
    v.ui.epochs = 9
    v.ui.adv["extra"] = FAST
    v.show_layer("face_quality")
    assert v.start_grow(), v.errors
    record = []          # per frame: (epoch, n faces, layer lengths ok, costly present, layer names)
    updates = []         # every update the viewer consumed
    shown_ok = []        # after each frame: the viewer shows the newest published FQ
    poll = v.worker.poll

    def spy(max_items=None):
        ups = poll(max_items)
        updates.extend(ups)
        return ups

    v.worker.poll = spy
    t0 = time.perf_counter()
    while v.worker.alive or not v.worker.updates.empty():
        n = len(updates)
        ps.frame_tick()
        fq_pub = [u.layers["face_quality"] for u in updates[n:] if u.layers and "face_quality" in u.layers]
        if fq_pub:
            shown_ok.append(np.array_equal(v.shown.layers.get("face_quality"), fq_pub[-1]))
        if v.shown.layers:
            nv, nf = len(v.shown.V), len(v.shown.F)
            ok = all(len(a) == (nf if k in FACE_LAYERS else nv) for k, a in v.shown.layers.items())
            record.append((v.epoch, nf, ok, all(c in v.shown.layers for c in COSTLY), set(v.shown.layers)))
        time.sleep(0.02)
        assert time.perf_counter() - t0 < 300, v.errors
    v.drain()
    assert v.worker.error is None and not v.errors, (v.worker.error, v.errors)
    yield v, record, updates, shown_ok
    v.close()
    ps.clear_user_callback()
    ps.remove_everything()


@pytest.mark.gui
def test_layers_match_the_mesh_through_every_remesh(grown):
    v, record, updates, shown_ok = grown
    assert len(record) >= 5
    assert all(r[2] for r in record), "a layer did not match the shown mesh's size"
    face_counts = [r[1] for r in record]
    assert len(set(face_counts)) >= 2, "no remesh changed the face count"
    assert set(ALL_LAYERS) <= record[-1][4]
    # every update with new connectivity (start + each remesh) carries all layers, sized for the
    # new mesh, and its FQ layer is face_quality of exactly that mesh
    changed = [u for u in updates if u.faces is not None]
    assert len(changed) >= 3
    for u in changed:
        assert set(u.layers) == set(ALL_LAYERS)
        for k, a in u.layers.items():
            assert len(a) == (len(u.faces) if k in FACE_LAYERS else len(u.vertices)), k
        assert np.array_equal(u.layers["face_quality"], face_quality(u.vertices, u.faces))
        assert u.original_xyz is not None and u.original_xyz.shape == u.vertices.shape
    # between remeshes: the every-epoch layers each epoch, FQ/scale/rotation every 4th epoch
    from radmesh.session.worker import EVERY_EPOCH, PERIODIC
    for u in updates:
        if u.kind == "epoch" and u.faces is None:
            want = set(EVERY_EPOCH) | (set(PERIODIC) if u.epoch % 4 == 0 else set())
            assert set(u.layers) == want, (u.epoch, set(u.layers))
            if "face_quality" in u.layers:
                assert np.array_equal(u.layers["face_quality"], face_quality(u.vertices, _faces_at(updates, u)))
    assert shown_ok and all(shown_ok)                    # the viewer shows the newest published FQ
    assert v.worker.layer_seconds > 0 and v.worker.layer_seconds < v.worker.step_seconds


def _faces_at(updates, u):
    """The connectivity in force for update ``u`` (the latest faces published before or with it)."""
    F = None
    for x in updates:
        if x.faces is not None:
            F = x.faces
        if x is u:
            return F
    raise AssertionError("update not found")


@pytest.mark.gui
def test_scrubbed_snapshot_shows_its_saved_layers(grown):
    v = grown[0]
    node = v.worker_node
    run = v.worker.run
    snaps = run.snapshots
    assert len(snaps) >= 3
    tl = v.session.timeline(node)
    for i, s in enumerate(snaps):
        v.show_node(node, i)
        disk = load_snapshot(tl[i].path).layers
        assert set(v.shown.layers) == set(disk) == set(ALL_LAYERS)
        for k in ALL_LAYERS:
            assert np.array_equal(v.shown.layers[k], disk[k]), k
            assert np.array_equal(v.shown.layers[k], s.layers[k]), k
        assert len(v.shown.layers["face_quality"]) == len(v.shown.F) == s.n_faces
        assert np.array_equal(v.shown.layers["face_origin"], s.face_origin.astype(float))
        # the correspondence view of that snapshot: its original-surface points, in user units
        assert np.allclose(v.shown.original_xyz, run.normalization.inverse(s.original_xyz), atol=1e-12)
    # the last entry (the result) carries the final layers too
    v.show_node(node, -1)
    assert np.allclose(v.shown.layers["face_quality"], face_quality(v.shown.V, v.shown.F), atol=1e-9)
    assert len(v.shown.layers["scale"]) == len(v.shown.V)


@pytest.mark.gui
def test_fq_heat_map_and_correspondence_view(gl, grown):
    ps = gl
    v = grown[0]
    from app.viewer import CORR, MESH

    v.show_node(v.worker_node, -1)
    fq = v.shown.layers["face_quality"]
    v.ui.fq_threshold = float(np.quantile(fq, 0.3))
    assert v.fq_below == int((fq < v.ui.fq_threshold).sum()) > 0
    v.ui.fq_threshold, v.ui.fq_threshold_on = 1.01, True          # every face below: all red
    v._refresh_layers(correspondence=False)
    _tick(ps, 2)
    rgb, fg = _mesh_pixels(ps, v)
    px = rgb[fg]
    assert fg.sum() > 2000
    red = (px[:, 0] > px[:, 1] + 40) & (px[:, 0] > px[:, 2] + 40)
    assert red.mean() > 0.8
    v.ui.fq_threshold_on = False
    v.show_layer("preserved")
    v.ui.show_correspondence = True
    v._refresh_correspondence()
    assert ps.has_surface_mesh(CORR) and ps.has_surface_mesh(MESH)
    Vc = v.correspondence_vertices()
    assert Vc.shape == v.shown.V.shape
    shift = Vc - v.shown.original_xyz
    assert np.allclose(shift, shift[0]) and shift[0, 0] > np.ptp(v.shown.V[:, 0])
    # the correspondence mesh sits on the original (undeformed) surface: radius SCALE around OFFSET
    r = np.linalg.norm(v.shown.original_xyz - OFFSET, axis=1)
    assert np.abs(r - SCALE).max() < 0.03 * SCALE
    assert np.abs(np.linalg.norm(v.shown.V - OFFSET, axis=1) - SCALE).max() > 0.05 * SCALE   # the edit grew
    v.ui.show_correspondence = False
    v._refresh_correspondence()
    assert not ps.has_surface_mesh(CORR)


@pytest.mark.gui
def test_textured_display_unwrap_and_export(gl, grown, case, tmp_path):
    ps = gl
    v = grown[0]
    d, _ = case
    from radmesh.texture import load_texture

    # the original, textured: mesh pixels carry the checker's colours (not grey shading)
    v.show_node("original", 0)
    assert v.shown.uv is not None and v.shown.texture is not None
    v.show_layer("texture")
    _tick(ps, 2)
    rgb, fg = _mesh_pixels(ps, v)
    px = rgb[fg]
    spread = px.max(0) - px.min(0)
    assert fg.sum() > 2000 and spread.min() > 60
    v.show_layer("selection colours")
    _tick(ps, 2)
    rgb2, fg2 = _mesh_pixels(ps, v)
    # selection colours are grey/orange: far less red-vs-blue contrast than the checker texture
    assert np.abs(rgb2[fg2][:, 0] - rgb2[fg2][:, 2]).mean() < 0.5 * np.abs(px[:, 0] - px[:, 2]).mean()
    # the edit's result: kept UVs, then Unwrap new geometry gives every face UVs in [0,1]
    node = v.worker_node
    v.show_node(node, -1)
    kept = v.shown.uv_kept.copy()
    orig_uv = v.session.corner_uvs
    g = v.session.geometry(node, -1)
    assert np.array_equal(v.shown.uv[kept], orig_uv[g.uv_origin[kept]])
    assert v.unwrap_new_geometry(), v.errors
    assert v.shown.unwrapped and v.layer_shown == "texture"
    assert np.array_equal(v.shown.uv[kept], orig_uv[g.uv_origin[kept]])
    assert v.shown.uv.min() >= 0 and v.shown.uv.max() <= 1
    assert np.any(v.shown.texture != load_texture(d / "sphere.png"))
    v.ui.export_tex_text = str(tmp_path / "out.obj")
    obj = v.export_textured()
    assert obj is not None and (tmp_path / "out.mtl").exists() and (tmp_path / "out.png").exists()
    back = load_mesh(obj)
    assert np.array_equal(back.corner_uvs, v.shown.uv)
    assert np.allclose(back.vertices[back.faces], v.shown.V[v.shown.F], atol=1e-12)



@pytest.mark.gui
def test_throttled_refresh_still_shows_the_final_state(gl, case, tmp_path):
    """mesh_refresh_s bounds scene updates while streaming; the newest state is shown at the end."""
    from app.viewer import Viewer, ViewerOptions

    ps = gl
    d, sel = case
    ps.remove_everything()
    v = Viewer(d / "big.obj", tmp_path / "session", ViewerOptions(torch_threads=1, mesh_refresh_s=3600.0))
    v.attach()
    try:
        _tick(ps)
        v.set_selection(sel)
        v.ui.guidance_idx = v.guidance_kinds.index("target")
        v.ui.target_text = str(d / "target.obj")
        v.ui.epochs = 6
        v.ui.adv["extra"] = FAST
        assert v.start_grow(), v.errors
        regs, ups = v.n_registrations, v.n_updates
        t0 = time.perf_counter()
        seen_epochs = set()
        while v.worker.alive or not v.worker.updates.empty():
            ps.frame_tick()
            seen_epochs.add(v.epoch)
            time.sleep(0.02)
            assert time.perf_counter() - t0 < 300
        v.drain()
        assert len(seen_epochs) > 2                       # the counters stayed live
        assert v.n_updates == ups                         # but no streamed position was uploaded
        assert v.n_registrations - regs <= 2              # the start, then the final result
        run = v.worker.run
        assert np.allclose(v.shown.V, run.normalization.inverse(run.vertices), atol=1e-9)
        assert len(v.shown.F) == len(run.faces) and np.array_equal(v.shown.F, run.faces)
        assert np.allclose(v.shown.layers["face_quality"], face_quality(v.shown.V, v.shown.F), atol=1e-9)
    finally:
        v.close()
        ps.clear_user_callback()
        ps.remove_everything()


@pytest.mark.gui
def test_texture_orientation_matches_obj_convention(gl, tmp_path):
    """OBJ v=1 is the PNG's top row: a quad whose texture is red on top, blue below shows red in
    the upper half of the screen and blue in the lower half."""
    from PIL import Image

    from app.viewer import Viewer
    from radmesh.mesh import save_mesh

    ps = gl
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:32] = (230, 20, 20)
    tex[32:] = (20, 20, 230)
    Image.fromarray(tex).save(tmp_path / "q.png")
    V = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]])[F]
    save_mesh(tmp_path / "q.obj", V, F, corner_uvs=uv, texture_path=tmp_path / "q.png")
    (tmp_path / "q.mtl").write_text("newmtl material0\nKd 1 1 1\nmap_Kd q.png\n")
    ps.remove_everything()
    v = Viewer(tmp_path / "q.obj", tmp_path / "session")
    v.attach()
    try:
        v.show_layer("texture")
        ps.look_at((0.0, 0.0, 4.0), (0.0, 0.0, 0.0))
        _tick(ps, 3)
        img = ps.screenshot_to_buffer(transparent_bg=True, include_UI=False)
        rgb, fg = img[..., :3].astype(int), img[..., 3] > 0
        rows = np.flatnonzero(fg.any(1))
        mid = (rows.min() + rows.max()) // 2
        top, bot = rgb[:mid][fg[:mid]], rgb[mid + 1:][fg[mid + 1:]]
        assert len(top) > 1000 and len(bot) > 1000
        assert np.mean(top[:, 0] > top[:, 2] + 50) > 0.9       # red above
        assert np.mean(bot[:, 2] > bot[:, 0] + 50) > 0.9       # blue below
    finally:
        v.close()
        ps.clear_user_callback()
        ps.remove_everything()
