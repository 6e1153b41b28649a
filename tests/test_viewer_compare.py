"""Comparing edits side by side in the viewer: siblings (branched from the same parent) or any
ticked nodes, each shown as its own mesh beside the previous one, with the numbers in a table;
driven through the panel's buttons and checked against the session and by screenshot pixels."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image

from app.camera import CameraView, framing_camera, project_to_screen
from app.compare import PALETTE, PREFIX, side_by_side_offsets
from radmesh.mesh import Mesh, face_quality
from radmesh.render import look_at
from radmesh.session import Session
from tests.edits import FAST, run_to_end
from tests.shapes import bump_cap
from tests.test_viewer import H, W, _click, _click_button, _tick, gl  # noqa: F401 - the GL fixture

def test_side_by_side_offsets_make_a_row_without_overlap():
    rng = np.random.default_rng(0)
    boxes = []
    for _ in range(4):
        lo = rng.normal(size=3)
        boxes.append((lo, lo + rng.uniform(0.5, 2.0, 3)))
    off = side_by_side_offsets(boxes, gap=0.2)
    widest = max(hi[0] - lo[0] for lo, hi in boxes)
    assert np.array_equal(off[0], np.zeros(3)) and np.all(off[:, 1:] == 0)
    for k in range(1, 4):
        prev_hi = boxes[k - 1][1][0] + off[k - 1, 0]
        assert boxes[k][0][0] + off[k, 0] == pytest.approx(prev_hi + 0.2 * widest)
    assert side_by_side_offsets([]).shape == (0, 3)


@pytest.mark.parametrize("w,h", [(1280, 1400), (1600, 500)])
def test_framing_camera_keeps_the_box_in_view(w, h):
    lo, hi = np.array([-0.5, -1.0, -1.0]), np.array([6.0, 1.3, 1.0])        # a wide row of meshes
    loc, target = framing_camera(lo, hi, 45.0, w / h)
    cam = CameraView(look_at(loc, target)[0], 45.0, w, h)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    xy, depth = project_to_screen(corners, cam)
    assert (depth > 0).all()
    assert (xy[:, 0] >= 0).all() and (xy[:, 0] <= w).all() and (xy[:, 1] >= 0).all() and (xy[:, 1] <= h).all()
    # and not absurdly far: the box spans at least a third of the limiting dimension
    span = np.ptp(xy, axis=0)
    assert max(span[0] / w, span[1] / h) > 0.33


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """original -> edit-1 (bump), edit-2 (same region, a taller bump target), edit-1 -> edit-3."""
    d = tmp_path_factory.mktemp("cmp")
    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    trimesh.Trimesh(bump_cap(V), F, process=False).export(d / "t1.obj")
    trimesh.Trimesh(bump_cap(V, height=0.6), F, process=False).export(d / "t2.obj")
    session = Session(Mesh(V, F), d / "session")
    sel = V[:, 1] > 0.55
    e1 = session.new_edit("original", 0, selection=sel, guidance="target", target=str(d / "t1.obj"), epochs=6,
                          overrides=FAST)
    run_to_end(session, e1.id, torch_threads=1)
    e2 = session.new_edit("original", 0, selection=sel, guidance="target", target=str(d / "t2.obj"), epochs=6,
                          overrides=FAST)
    run_to_end(session, e2.id, torch_threads=1)
    g1 = session.geometry(e1.id, -1)
    e3 = session.new_edit(e1.id, -1, selection=g1.vertices[:, 0] > 0.5, guidance="target",
                          target=str(d / "t2.obj"), epochs=3, overrides=FAST)
    run_to_end(session, e3.id, torch_threads=1)
    session.save()
    return d, session.directory, (e1.id, e2.id, e3.id)


@pytest.fixture
def viewer(gl, tree):
    ps = gl
    from app.viewer import Viewer, ViewerOptions

    ps.remove_everything()
    ps.set_window_size(W, H)
    v = Viewer(None, tree[1], ViewerOptions())
    v.attach()
    _tick(ps, 2)
    yield v
    v.close()
    ps.remove_everything()


@pytest.mark.gui
@pytest.mark.slow
def test_compare_siblings_from_the_panel(gl, viewer, tree):
    ps, v = gl, viewer
    _, _, (e1, e2, e3) = tree
    v.show_node(e1, -1)
    _tick(ps, 2)
    _click_button(ps, v, "Compare siblings")
    _tick(ps, 2)
    assert v.compare.active, v.errors
    rows = v.compare.rows
    assert [r.node_id for r in rows] == [e1, e2]            # the children of "original", in order
    assert not ps.get_surface_mesh("mesh").is_enabled()
    boxes = []
    for r in rows:
        g = v.session.geometry(r.node_id, -1)
        m = ps.get_surface_mesh(PREFIX + r.node_id)
        assert m.is_enabled() and m.n_vertices() == len(g.vertices) and m.n_faces() == len(g.faces)
        assert r.faces == len(g.faces) and r.vertices == len(g.vertices)
        fq = face_quality(g.vertices, g.faces)
        assert r.fq_mean == pytest.approx(fq.mean()) and r.fq_min == pytest.approx(fq.min())
        T = np.asarray(m.get_transform())
        assert np.allclose(T[:3, :3], np.eye(3)) and np.allclose(T[:3, 3], r.offset)
        boxes.append((g.vertices.min(0) + r.offset, g.vertices.max(0) + r.offset))
    assert boxes[0][1][0] < boxes[1][0][0], "the two edits overlap"
    assert rows[0].status == "done" and rows[0].epoch == 6
    # the two rows are two different shapes (edit-2 grows toward a taller target): showing one node
    # twice would give identical geometry. After 6 epochs at 40² the bumps' heights differ by only
    # 0.0004 to 0.014 (across remesher versions), so the check is on the geometry itself
    g1, g2 = (v.session.geometry(r.node_id, -1) for r in rows)
    assert len(g1.vertices) != len(g2.vertices) or np.abs(g1.vertices - g2.vertices).max() > 1e-3
    # End comparison: back to edit-1 alone
    _click_button(ps, v, "End comparison")
    _tick(ps)
    assert not v.compare.active and not any(ps.has_surface_mesh(PREFIX + n) for n in (e1, e2))
    assert ps.get_surface_mesh("mesh").is_enabled() and v.shown.node_id == e1
    assert len(v.shown.F) == len(v.session.geometry(e1, -1).faces)


@pytest.mark.gui
@pytest.mark.slow
def test_compare_ticked_nodes_and_screenshot(gl, viewer, tree, tmp_path):
    """Tick a parent and its grandchild in the tree (not siblings): both show, each in its own
    colour, left to right in tick order."""
    ps, v = gl, viewer
    _, _, (e1, e2, e3) = tree
    v.show_node(e3, -1)
    _tick(ps, 2)
    (px, py), (pw, ph) = v.panel_rect
    for nid in (e3, "original"):
        (x0, y0), (x1, y1) = v.item_rects[f"tick {nid}"]
        assert py <= y0 and y1 <= min(py + ph, H), f"the tick box of {nid} is outside the panel"
        _click(ps, ((x0 + x1) / 2, (y0 + y1) / 2))
    assert v.ui.compare_marks == [e3, "original"]
    _tick(ps)
    _click_button(ps, v, "Compare ticked (2)")
    _tick(ps, 3)
    assert [r.node_id for r in v.compare.rows] == [e3, "original"]
    shot = tmp_path / "compare.png"
    v.in_screenshot = True
    ps.screenshot(str(shot), transparent_bg=False, include_UI=False)
    v.in_screenshot = False
    img = np.asarray(Image.open(shot).convert("RGB"), np.float64) / 255.0
    import colorsys

    hsv = np.apply_along_axis(lambda p: colorsys.rgb_to_hsv(*p), -1, img[::2, ::2])
    cols = []
    for c in PALETTE[:2]:
        hue = colorsys.rgb_to_hsv(*c)[0]
        dh = np.abs((hsv[..., 0] - hue + 0.5) % 1.0 - 0.5)
        mask = (dh < 0.04) & (hsv[..., 1] > 0.3) & (hsv[..., 2] > 0.15)
        assert mask.sum() > 2000, f"colour {c} covers only {mask.sum()} pixels"
        cols.append(np.nonzero(mask.any(0))[0])
    # both meshes are wholly in view: no coloured pixel touches the image's left or right edge
    assert cols[0].min() > 0 and cols[1].max() < hsv.shape[1] - 1
    # the first ticked node is drawn left of the second, without overlap
    assert np.percentile(cols[0], 95) < np.percentile(cols[1], 5)
    # clicking a node in the tree ends the comparison and shows that node
    (x0, y0), (x1, y1) = v.item_rects[f"node {e2}"]
    _click(ps, ((x0 + x1) / 2 + 40, (y0 + y1) / 2))
    _tick(ps)
    assert not v.compare.active and v.shown.node_id == e2


@pytest.mark.gui
@pytest.mark.slow
def test_compare_refuses_without_siblings(gl, viewer, tree):
    ps, v = gl, viewer
    _, _, (e1, e2, e3) = tree
    assert not v.compare_siblings("original")
    assert "original has no siblings" in v.errors[-1]
    assert not v.compare_siblings(e3)                          # edit-3 is edit-1's only child
    assert "no siblings yet" in v.errors[-1] and "New edit from here" in v.errors[-1]
    assert not v.compare_nodes([e1])
    assert "at least two" in v.errors[-1]
    assert not v.compare.active and ps.get_surface_mesh("mesh").is_enabled()
