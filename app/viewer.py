"""The RADmesh viewer: polyscope + its bundled imgui.

One :class:`Viewer` owns the polyscope scene and is driven by :meth:`Viewer.frame` (the user
callback). Only the main thread touches polyscope; the optimizer runs in a
:class:`radmesh.session.RunWorker` thread and its updates are drained from a bounded queue every
frame. The loop paces itself with ``time.sleep`` because polyscope never releases the GIL.

This module holds opening, display, selection, comparison and runs; the rest is mixed in:
:mod:`app.panels` (the imgui panels), :mod:`app.layers_view` (layers, selection colours, texture),
:mod:`app.live` (streaming a running edit and the frame loop). Settings: :mod:`app.options`.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from app.camera import CameraView, framing_camera
from app.compare import CompareView
from app.lasso import LassoTool, lasso_select
from app.layers_view import LayersView
from app.live import LiveDisplay
from app.options import ViewerOptions
from app.panels import Panels
from app.render_threads import lower_render_thread_priority
from app.scene import CORR, LAYER_SELECTION, MESH
from app.state import Controls, Shown
from app.selection_ops import grow_geodesic
from app.window import WindowEvents
from radmesh.errors import RadmeshError
from radmesh.selection import grow_selection
from radmesh.session import RunWorker, Session

__all__ = ["Viewer", "ViewerOptions"]


class Viewer(Panels, LayersView, LiveDisplay):
    """State and panels of the viewer (the panels, layers and live display live in their mixins).

    The UI state is in two records (:mod:`app.state`): ``ui`` (:class:`Controls`, the panels'
    widget values) and ``shown`` (:class:`Shown`, what the scene shows); each panel receives both.

    Args:
        mesh_path: the mesh to open (None: the default mesh, unless ``session_dir`` holds a session).
        session_dir: a session folder to open (if it holds ``session.json``) or to create.
        options: :class:`ViewerOptions`.

    Polyscope must be initialised before :meth:`attach` (``app.main`` does that).
    """

    def __init__(self, mesh_path: str | Path | None = None, session_dir: str | Path | None = None,
                 options: ViewerOptions | None = None) -> None:
        self.opt = options or ViewerOptions()
        self.session: Session | None = None
        # The mesh as loaded from its file (with its weld map), while the session is the one opened
        # from that file: selection files of the original number the file's vertices.
        self.input_mesh: Any = None
        self.errors: list[str] = []
        self.status = ""
        self.ui = Controls(mesh_path_text=str(mesh_path or self.opt.default_mesh),
                           session_text=str(session_dir or ""))
        self.shown = Shown()
        self.lasso = LassoTool()
        self.guidance: dict[str, str] = {}
        self.guidance_kinds: list[str] = []
        self.worker: RunWorker | None = None
        self.worker_node: str | None = None
        self.worker_norm: Any = None
        self.losses: list[float] = []
        self.epoch = 0
        self.total_epochs = 0
        self.renders: np.ndarray | None = None
        self._renders_dirty = False
        self._renders_t = 0.0
        self.frames = 0
        self.frame_times: list[float] = []
        self.in_screenshot = False
        self.item_rects: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {}
        self.panel_text: dict[str, Any] = {}      # what the panels last wrote (status, selection lines)
        self.panel_rect: tuple[Any, Any] = ((0.0, 0.0), (0.0, 0.0))   # the side panel's position and size
        self.n_registrations = 0
        self.n_updates = 0
        # attribute layers, texture, correspondence view
        from radmesh.run.layers import ALL_LAYERS

        self._all_layer_names = list(ALL_LAYERS)
        self.layer_refresh_seconds = 0.0
        self.n_layer_refreshes = 0
        self._pending: dict | None = None     # newest streamed state not yet shown
        self._scene_t = 0.0                   # when the scene last changed from a stream
        self._scene_changed = False           # this frame changed the scene
        self._last_changed = False
        self.ticks = 0                        # frames drawn by tick()
        self.tick_times: deque[float] = deque(maxlen=600)   # seconds of the latest ticks (GIL held)
        self._still_ticks: deque[float] = deque(maxlen=30)  # ... of those that changed nothing
        self.still_cost = 0.0                 # measured seconds of a still frame (median)
        self.change_cost = 0.0                # measured extra seconds of a frame that re-renders
        self._input_t = -1e9                  # when the user last gave input
        self.events: WindowEvents | None = None   # GLFW's event stream (None under EGL)
        self._events_seen = 0                 # events.events at the last frame
        self._worker_alive = False            # worker.alive when the loop last drew
        self.wake_reason = ""                 # why the loop drew its latest frame
        self.wakes: dict[str, int] = {}       # ... counted per reason
        self._streaming = False               # a run streams (ground shadow suspended)
        self.reniced: list[int] = []          # software-GL threads whose priority was lowered
        self._old_switch: float | None = None  # sys.getswitchinterval() before attach
        self._panel_fit: tuple[int, int] | None = None   # window size the panel was fitted to
        self.compare = CompareView()          # side-by-side comparison of edits
        self._before_compare: tuple[str, int, bool] | None = None
        self._load_guidance_list()
        self._open_initial(mesh_path, session_dir)

    # ------------------------------------------------------------------------------ opening
    def _open_initial(self, mesh_path: str | Path | None, session_dir: str | Path | None) -> None:
        if session_dir is not None and (Path(session_dir) / "session.json").exists():
            self.open_session(session_dir)
        else:
            self.open_mesh(mesh_path or self.opt.default_mesh, session_dir)

    def open_mesh(self, path: str | Path, session_dir: str | Path | None = None) -> bool:
        """Load a mesh into a fresh session. On failure the error is shown in the UI; returns ok."""
        from radmesh.mesh import load_mesh

        try:
            mesh = load_mesh(path)
            session = Session(mesh, session_dir)
        except (RadmeshError, OSError) as e:
            self.error(f"{type(e).__name__}: {e}")
            return False
        self._stop_worker()
        self.session = session
        self.input_mesh = mesh
        self.ui.compare_marks = []
        self.ui.mesh_path_text = str(path)
        self.show_node("original", 0)
        weld = mesh.weld_note() if hasattr(mesh, "weld_note") else None
        self.note(f"opened {path} ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces)"
                  + (f"; {weld}" if weld else ""))
        return True

    def open_session(self, directory: str | Path) -> bool:
        try:
            s = Session.open(directory)
        except RadmeshError as e:
            self.error(f"{type(e).__name__}: {e}")
            return False
        self._stop_worker()
        self.session = s
        self.input_mesh = None
        self.ui.compare_marks = []
        self.ui.session_text = str(directory)
        self.show_node(s.current, -1)
        self.note(f"opened session {directory} ({len(s.nodes)} nodes)")
        return True

    def note(self, msg: str) -> None:
        """Show ``msg`` on the status line: it always reads the latest event."""
        self.status = msg

    def error(self, msg: str) -> None:
        """Show an error (red, until dismissed); the status line reads it too, as the latest event."""
        self.errors.append(msg)
        self.errors = self.errors[-5:]
        self.status = f"error: {msg.splitlines()[0] if msg else msg}"

    def _load_guidance_list(self) -> None:
        try:
            from radmesh.guidance import available_guidance

            self.guidance = dict(available_guidance())
        except Exception as e:  # the panel must open even if guidance discovery fails
            self.guidance = {"target": "ok"}
            self.error(f"guidance discovery failed: {type(e).__name__}: {e}")
        self.guidance_kinds = list(self.guidance)
        ok = [i for i, k in enumerate(self.guidance_kinds) if self.guidance_ok(k)]
        pref = [i for i in ok if self.guidance_kinds[i] == "target"]
        self.ui.guidance_idx = (pref or ok or [0])[0] if self.guidance_kinds else 0

    def guidance_ok(self, kind: str) -> bool:
        """Whether ``available_guidance()`` reported the kind as runnable here."""
        r = self.guidance.get(kind)
        if isinstance(r, tuple):
            return bool(r[0])
        if isinstance(r, bool):
            return r
        text = str(r or "").strip().lower()
        return text in ("", "ok", "available", "yes", "true") or text.startswith(("ok", "available"))

    # ------------------------------------------------------------------------------ display
    def show_node(self, node_id: str, index: int = -1) -> None:
        """Display timeline entry ``index`` of a node (keeps running edits running)."""
        assert self.session is not None
        tl = self.session.timeline(node_id)
        if not tl:
            self.error(f"{node_id} has no snapshot yet")
            return
        self._end_compare_scene()
        index = index % len(tl)
        try:
            g = self.session.geometry(node_id, index)
        except RadmeshError as e:
            self.error(str(e))
            return
        self.shown.node_id, self.shown.tl_index = node_id, index
        self.shown.live = index == len(tl) - 1
        self.shown.layers, self.shown.original_xyz = {}, None
        self._pending = None
        self._set_entry_uvs(node_id, index, len(g.faces))
        self.shown.node_selection = None if self.session.nodes[node_id].is_root else np.asarray(g.selection, bool)
        self.set_mesh(g.vertices, g.faces, np.zeros(len(g.vertices), bool))
        self.set_layers(g.layers, g.original_xyz)

    def set_mesh(self, V: np.ndarray, F: np.ndarray, selection: np.ndarray | None = None) -> None:
        """Register new connectivity (re-registers the polyscope mesh and its quantities)."""
        import polyscope as ps

        self.shown.V = np.asarray(V, np.float64)
        self.shown.F = np.asarray(F, np.int64)
        self.shown.selection = np.zeros(len(V), bool) if selection is None else np.asarray(selection, bool).copy()
        self.shown.seed = None
        m = ps.register_surface_mesh(MESH, self.shown.V, self.shown.F, smooth_shade=True,
                                     edge_width=1.0 if self.ui.wireframe else 0.0)
        m.set_selection_mode("vertices_only")
        m.set_enabled(not self.compare.active)
        self.n_registrations += 1
        self._refresh_selection()
        self._refresh_texture()
        self._refresh_layers()

    def update_positions(self, V: np.ndarray) -> None:
        import polyscope as ps

        self.shown.V = np.asarray(V, np.float64)
        ps.get_surface_mesh(MESH).update_vertex_positions(self.shown.V)
        self.n_updates += 1

    # ------------------------------------------------------------------------------ layers

    # ------------------------------------------------------------------------------ texture

    def set_selection(self, mask: np.ndarray, event: str | None = None) -> None:
        """Set the next edit's selection; ``event`` (e.g. "cleared") goes to the status line with
        the count."""
        self.shown.selection = np.asarray(mask, bool).copy()
        if event:
            self.note(f"selection {event}: {int(self.shown.selection.sum())} / {len(self.shown.selection)} vertices")
        if self.layer_shown != LAYER_SELECTION:       # editing the selection: show it
            self.ui.layer_idx = 0
            self.ui.fq_threshold_on = False
        self._refresh_selection()

    # ------------------------------------------------------------------------------ selection
    def apply_lasso(self, polygon: np.ndarray, mode: str, cam: CameraView | None = None) -> int:
        """Add (or subtract) the visible vertices inside ``polygon`` (window pixels). Returns the
        number of vertices the lasso hit."""
        cam = cam or CameraView.from_polyscope()
        hit = lasso_select(self.shown.V, self.shown.F, polygon, cam, visible_only=self.ui.visible_only)
        sel = self.shown.selection | hit if mode == "add" else self.shown.selection & ~hit
        self.set_selection(sel)
        self.note(f"lasso {mode}: {int(hit.sum())} vertices; {int(sel.sum())} selected")
        return int(hit.sum())

    def pick_seed(self, xy: tuple[float, float]) -> int | None:
        import polyscope as ps

        r = ps.pick(screen_coords=(float(xy[0]), float(xy[1])))
        if not r.is_hit or r.structure_name != MESH:
            return None
        d = r.structure_data
        idx = int(d["index"])
        if d.get("element_type") == "face":
            b = np.asarray(d.get("bary_coords", [1, 0, 0]))
            idx = int(self.shown.F[idx][int(np.argmax(b))])
        elif d.get("element_type") != "vertex":
            return None
        self.shown.seed = idx
        self.set_selection(self.shown.selection | (np.arange(len(self.shown.V)) == idx))
        self.note(f"seed vertex {idx}")
        return idx

    def grow(self) -> None:
        seeds = self.shown.selection.copy()
        if not seeds.any() and self.shown.seed is not None:
            seeds[self.shown.seed] = True
        if not seeds.any():
            self.error("pick a seed vertex (enable 'Click to pick seed' and click the mesh) or lasso first")
            return
        if self.ui.grow_mode == 0:
            sel = grow_selection(self.shown.F, seeds, self.ui.grow_rings)
        else:
            scale = float(np.ptp(self.shown.V, axis=0).max())
            sel = grow_geodesic(self.shown.V, self.shown.F, seeds, self.ui.grow_radius * scale)
        self.set_selection(sel, "grown")

    # ------------------------------------------------------------------------------ compare
    def compare_nodes(self, node_ids: list[str]) -> bool:
        """Show the latest state of each node side by side (left to right, in this order), each
        in its own colour, with a table of their numbers; the main mesh is hidden meanwhile."""
        import polyscope as ps

        assert self.session is not None
        ids = list(dict.fromkeys(node_ids))
        if len(ids) < 2:
            self.error("pick at least two edits to compare (tick them in the edit tree)")
            return False
        try:
            rows = self.compare.show(self.session, ids)
        except RadmeshError as e:
            self.error(f"cannot compare: {e}")
            return False
        if self._before_compare is None:
            self._before_compare = (self.shown.node_id, self.shown.tl_index, self.shown.live)
        self.shown.live = False
        self.compare.set_wireframe(self.ui.wireframe)
        for name in (MESH, CORR):
            if ps.has_surface_mesh(name):
                ps.get_surface_mesh(name).set_enabled(False)
        cam = CameraView.from_polyscope()
        ps.look_at(*framing_camera(self.compare.lo, self.compare.hi, cam.fov_deg, cam.aspect))
        self.note("comparing " + ", ".join(r.node_id for r in rows))
        return True

    def compare_siblings(self, node_id: str | None = None) -> bool:
        """Compare an edit with its siblings (the other edits branched from the same parent)."""
        assert self.session is not None
        nid = node_id or self.shown.node_id
        node = self.session.nodes[nid]
        if node.is_root:
            self.error("the original has no siblings: show an edit, then compare it with its siblings")
            return False
        sibs = [c.id for c in self.session.children(node.parent)]
        if len(sibs) < 2:
            self.error(f"{nid} has no siblings yet: branch another edit from {node.parent} ('New edit from here')")
            return False
        return self.compare_nodes(sibs)

    def end_compare(self) -> None:
        """Back to the single view the comparison started from."""
        before = self._before_compare
        self._end_compare_scene()
        if before is not None:
            nid, index, live = before
            self.show_node(nid, -1 if live else index)

    def _end_compare_scene(self) -> None:
        import polyscope as ps

        if not self.compare.active:
            return
        self.compare.clear()
        self._before_compare = None
        if ps.has_surface_mesh(MESH):
            ps.get_surface_mesh(MESH).set_enabled(True)
        self._refresh_correspondence()
        ps.reset_camera_to_home_view()

    # ------------------------------------------------------------------------------ runs
    def overrides(self) -> list[str]:
        out = []
        if self.ui.adv["lr"] > 0:
            out.append(f"optim.lr={self.ui.adv['lr']}")
        if self.ui.adv["lam"] > 0:
            out.append(f"deform.lam={self.ui.adv['lam']}")
        if self.ui.adv["remesh_every"] > 0:
            out.append(f"remesh.every={int(self.ui.adv['remesh_every'])}")
        if self.ui.adv["lr_schedule"].strip():
            out.append(f"optim.lr_schedule={self.ui.adv['lr_schedule'].strip()}")
        if self.ui.adv["stage2_schedule"].strip():
            out.append(f"guidance.stage2_schedule={self.ui.adv['stage2_schedule'].strip()}")
        out += [o.strip() for o in self.ui.adv["extra"].split(";") if o.strip()]
        return out

    def start_grow(self, guidance_factory: Any = None) -> bool:
        """Make a child edit of the displayed state with the current selection and prompt, and
        start it in a worker thread. An empty selection means a global deformation."""
        assert self.session is not None
        if self.worker is not None and self.worker.alive:
            self.error("a run is already going: Stop it first (or wait for it to finish)")
            return False
        kind = self.guidance_kinds[self.ui.guidance_idx] if self.guidance_kinds else "target"
        if not self.guidance_ok(kind):
            self.error(f"guidance {kind!r} cannot run here: {self.guidance.get(kind)}")
            return False
        sel = self.shown.selection if self.shown.selection.any() and not self.shown.selection.all() else None
        preset = self.ui.presets[self.ui.preset_idx] if sel is not None else "global"
        try:
            node = self.session.new_edit(self.shown.node_id, self.shown.tl_index, selection=sel, prompt=self.ui.prompt,
                                         negative_prompt=self.ui.negative, preset=preset, guidance=kind,
                                         target=self.ui.target_text or None, epochs=int(self.ui.epochs),
                                         overrides=self.overrides())
            self.worker = self.session.start(node.id, guidance_factory=guidance_factory,
                                             torch_threads=self.opt.torch_threads,
                                             queue_size=self.opt.queue_size,
                                             costly_layers_every=self.opt.costly_layers_every,
                                             worker=self.opt.worker)
        except RadmeshError as e:
            self.error(f"{type(e).__name__}: {e}")
            return False
        self.worker_node = node.id
        self.worker_norm = None
        self.shown.node_id, self.shown.tl_index, self.shown.live = node.id, 0, True
        self.losses, self.epoch, self.total_epochs = [], 0, int(self.ui.epochs)
        self.note(f"starting {node.label()}")
        return True

    def resume_node(self) -> bool:
        assert self.session is not None
        try:
            self.worker = self.session.resume(self.shown.node_id, torch_threads=self.opt.torch_threads,
                                              queue_size=self.opt.queue_size,
                                              costly_layers_every=self.opt.costly_layers_every,
                                              worker=self.opt.worker)
        except RadmeshError as e:
            self.error(f"{type(e).__name__}: {e}")
            return False
        self.worker_node, self.worker_norm, self.shown.live = self.shown.node_id, None, True
        self.note(f"continuing {self.session.nodes[self.shown.node_id].label()}")
        return True

    def pause_run(self) -> None:
        """Pause the running edit after its current epoch."""
        if self.worker is not None and self.worker.alive and not self.worker.paused:
            self.worker.pause()
            self.note(f"{self.worker_node} paused at epoch {self.epoch}/{self.total_epochs}")

    def resume_run(self) -> None:
        if self.worker is not None and self.worker.alive and self.worker.paused:
            self.worker.resume()
            self.note(f"{self.worker_node} running again from epoch {self.epoch}/{self.total_epochs}")

    def stop_run(self) -> None:
        """Ask the running edit to stop after its epoch and save a checkpoint (does not wait)."""
        if self.worker is not None and self.worker.alive:
            self.worker.stop(wait=False)
            self.note(f"stopping {self.worker_node} after epoch {self.epoch}: saving a checkpoint")

    def _stop_worker(self) -> None:
        if self.worker is not None and self.worker.alive:
            self.worker.stop(wait=True, timeout=self.opt.stop_timeout)   # a process worker is terminated after it
            self.drain()

    # ------------------------------------------------------------------------------ the frame
    def frame(self) -> None:
        """The polyscope user callback: input, queue, panels."""
        import polyscope.imgui as psim

        t0 = time.perf_counter()
        self.frames += 1
        self.drain()
        if not self.in_screenshot:
            self._show_renders()
            self._note_input(psim)
            self._handle_mouse(psim)
        self._panel(psim)
        self.frame_times.append(time.perf_counter() - t0)
        self.frame_times = self.frame_times[-600:]
        self._last_changed, self._scene_changed = self._scene_changed, False

    def _handle_mouse(self, psim: Any) -> None:
        io = psim.GetIO()
        # the cursor path between frames, at the event rate (GLFW), with the left button's state
        drag = [(x, y) for x, y, down in (self.events.take_trail() if self.events is not None else []) if down]
        if not psim.IsMousePosValid():
            return
        pos = tuple(io.MousePos)
        was_active = self.lasso.active
        if was_active and drag:
            self.lasso.extend(drag)
            pos = drag[-1]                               # the latest sample, not imgui's merged one
        over_ui = bool(io.WantCaptureMouse) and not self.lasso.active
        res = self.lasso.feed(pos, bool(psim.IsMouseDown(0)), ctrl=bool(io.KeyCtrl), shift=bool(io.KeyShift),
                              over_ui=over_ui)
        if self.lasso.active and not was_active and drag:
            self.lasso.extend(drag)                      # moves after the press, before this frame
        if self.lasso.active:
            psim.SetNextFrameWantCaptureMouse(True)      # keep Shift+drag from panning
            pts = np.asarray(self.lasso.points + [pos], np.float32)
            if len(pts) >= 2:
                dl = psim.GetForegroundDrawList()
                col = psim.IM_COL32(255, 140, 0, 230) if self.lasso.mode == "add" else psim.IM_COL32(60, 160, 255, 230)
                dl.AddPolyline(pts, col, psim.ImDrawFlags_Closed, 2.0)
        if res is not None:
            self.apply_lasso(*res)
        elif (self.ui.pick_mode and psim.IsMouseReleased(0) and not io.WantCaptureMouse and not io.KeyCtrl
              and not io.KeyShift):
            dx, dy = psim.GetMouseDragDelta(0, 0.0)
            if abs(dx) + abs(dy) < 3:
                self.pick_seed(pos)

    def save_session(self) -> None:
        assert self.session is not None
        try:
            d = self.session.save(self.ui.session_text.strip() or None)
            self.ui.session_text = str(d)
            self.note(f"session saved to {d}")
        except RadmeshError as e:
            self.error(str(e))

    def export(self) -> None:
        assert self.session is not None
        try:
            p = self.session.export(self.shown.node_id, self.ui.export_text, self.shown.tl_index)
            self.note(f"exported {p}")
        except (RadmeshError, OSError) as e:
            self.error(f"export failed: {e}")

    # ------------------------------------------------------------------------------ loop
    def attach(self) -> None:
        import polyscope as ps

        ps.set_user_callback(self.frame)
        if self.events is None:
            self.events = WindowEvents.attach()
        self.reniced = lower_render_thread_priority(self.opt.render_thread_nice)
        if self._old_switch is None:
            self._old_switch = sys.getswitchinterval()
        sys.setswitchinterval(self.opt.switch_interval)
        self._streaming = False
        ps.set_ground_plane_mode("shadow_only" if self.opt.ground_shadow else "none")
        ps.set_files_dropped_callback(self._dropped)

    def _dropped(self, paths: list[str]) -> None:
        if paths:
            self.open_mesh(paths[0])

    def close(self) -> None:
        self._stop_worker()
        if self.events is not None:
            self.events.detach()
            self.events = None
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None
