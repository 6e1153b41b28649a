"""The RADmesh viewer: polyscope + its bundled imgui.

One :class:`Viewer` owns the polyscope scene and is driven by :meth:`Viewer.frame` (the user
callback). Only the main thread touches polyscope; the optimizer runs in a
:class:`radmesh.session.RunWorker` thread and its updates are drained from a bounded queue every
frame. The loop paces itself with ``time.sleep`` because polyscope never releases the GIL.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.camera import CameraView, framing_camera
from app.compare import CompareView
from app.lasso import LassoTool, lasso_select
from app.render_threads import lower_render_thread_priority
from app.selection_ops import grow_geodesic, grow_rings, load_selection, save_selection
from radmesh.errors import RadmeshError
from radmesh.run.layers import FACE_LAYERS as _FACE_LAYERS
from radmesh.session import RunWorker, Session

MESH = "mesh"
CORR = "on original surface"
LAYER_SELECTION = "selection colours"
LAYER_TEXTURE = "texture"
CMAPS = {"selection": "blues", "displacement": "viridis", "displacement_original": "viridis",
         "scale": "coolwarm", "rotation_angle": "magma", "optimizer_activity": "inferno",
         "face_quality": "turbo", "face_origin": "rainbow", "preserved": "coolwarm"}
RANGES = {"selection": (0.0, 1.0), "preserved": (0.0, 1.0), "face_quality": (0.0, 1.0)}
SELECTED_RGB = np.array([0.95, 0.30, 0.08])
UNSELECTED_RGB = np.array([0.78, 0.78, 0.78])
PANEL_W = 380


@dataclass
class ViewerOptions:
    """Viewer settings.

    Frame pacing (polyscope holds the GIL, and software GL a core, for every frame it draws):
    ``fps`` caps the frame rate while no run steps. While one steps, ``fps_running`` caps it when
    the user interacts (mouse, wheel, keys or an active widget within the last ``interact_s``
    seconds); otherwise frames are spaced so drawing them takes at most ``frame_budget`` of the
    wall time (the draw cost of a still frame is measured by :meth:`Viewer.tick`), but never fewer
    than ``min_fps_running`` a second. On a GPU that is ``fps_running``; under llvmpipe 3-5 fps.

    Live mesh: while a run streams, the shown mesh and layers are updated every epoch unless
    re-drawing the changed scene (measured: ``Viewer.change_cost``) would take more than
    ``render_budget`` of the wall time; then as often as that allows, and never more often than
    every ``mesh_refresh_s`` seconds (0: no floor). The newest state is always the one shown, and
    the end of a run is shown at once. ``ground_shadow``: polyscope's ground shadow while idle; it
    is suspended while a run streams (its shadow map is recomputed at every geometry change, which
    doubles the cost of an update under software GL). ``render_thread_nice``: under software GL
    (Mesa llvmpipe) the rasterizer threads get this nice value, so drawing yields the CPU to the
    optimizer (0: leave them; a GPU has no such threads). ``switch_interval``: the interpreter's
    thread switch interval while the viewer is attached (``sys.setswitchinterval``; Python's
    default is 5 ms). Each time the GUI's frame callback and the worker thread hand the GIL back
    and forth, the waiting side waits up to this long; 1 ms keeps frames short (restored by
    :meth:`Viewer.close`).

    ``torch_threads``: threads for the worker; ``costly_layers_every``: the worker publishes the
    periodic layers (scale, rotation angle, face quality) every this many epochs (cheap ones every
    epoch). ``queue_size``: bound of the worker's update queue (the GUI drains it every frame and
    shows only the newest state; at 3 fps and 15 epochs/s a small queue would make the run wait).
    ``worker``: ``"thread"`` steps the run in a thread of the viewer's process;
    ``"process"`` in a spawned child process (immune to the GIL, competes only for CPU).
    ``stop_timeout``: seconds closing the viewer waits for a running edit to stop and save before
    a process worker is terminated."""

    fps: float = 30.0
    fps_running: float = 30.0
    frame_budget: float = 0.07
    min_fps_running: float = 3.0
    interact_s: float = 1.0
    torch_threads: int | None = 1
    costly_layers_every: int = 5
    mesh_refresh_s: float = 0.0
    render_budget: float = 0.04
    ground_shadow: bool = True
    render_thread_nice: int = 10
    switch_interval: float = 0.001
    queue_size: int = 16
    worker: str = "thread"
    stop_timeout: float = 60.0
    default_mesh: Path = field(default_factory=lambda: Path(__file__).resolve().parent.parent / "assets" / "spot.obj")

    def __post_init__(self) -> None:
        if self.fps <= 0 or self.fps_running <= 0 or self.min_fps_running <= 0:
            raise ValueError("fps, fps_running and min_fps_running must be positive")
        if self.min_fps_running > self.fps_running:
            raise ValueError("min_fps_running must not exceed fps_running")
        if not 0 < self.frame_budget <= 1:
            raise ValueError("frame_budget must be in (0, 1]")
        if self.interact_s < 0:
            raise ValueError("interact_s must be >= 0")
        if self.costly_layers_every < 1:
            raise ValueError("costly_layers_every must be >= 1")
        if self.mesh_refresh_s < 0:
            raise ValueError("mesh_refresh_s must be >= 0")
        if not 0 < self.render_budget <= 1:
            raise ValueError("render_budget must be in (0, 1]")
        if self.worker not in ("thread", "process"):
            raise ValueError(f"worker must be 'thread' or 'process', got {self.worker!r}")
        if self.stop_timeout <= 0:
            raise ValueError("stop_timeout must be positive")
        if self.queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        if not 0 < self.switch_interval <= 0.1:
            raise ValueError("switch_interval must be in (0, 0.1] seconds")
        if not 0 <= self.render_thread_nice <= 19:
            raise ValueError("render_thread_nice must be in 0..19")


class Viewer:
    """State and panels of the viewer.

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
        self.errors: list[str] = []
        self.status = ""
        self.V = np.zeros((0, 3))
        self.F = np.zeros((0, 3), np.int64)
        self.selection = np.zeros(0, bool)
        self.node_id = "original"
        self.tl_index = 0
        self.live = True            # follow the running edit's newest state
        self.lasso = LassoTool()
        self.visible_only = True
        self.pick_mode = False
        self.seed: int | None = None
        self.grow_mode = 0          # 0 rings, 1 geodesic
        self.grow_rings = 2
        self.grow_radius = 0.1
        self.wireframe = False
        self.mesh_path_text = str(mesh_path or self.opt.default_mesh)
        self.session_text = str(session_dir or "")
        self.npy_text = "selection.npy"
        self.export_text = "edited.obj"
        self.prompt = ""
        self.negative = ""
        self.preset_idx = 0
        self.presets = ["local", "global"]
        self.guidance: dict[str, str] = {}
        self.guidance_kinds: list[str] = []
        self.guidance_idx = 0
        self.target_text = ""
        self.epochs = 30
        self.adv = {"lr": 0.0, "lam": 0.0, "remesh_every": 0, "lr_schedule": "", "stage2_schedule": "",
                    "extra": ""}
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
        self.n_registrations = 0
        self.n_updates = 0
        self._want_mouse = False
        # attribute layers, texture, correspondence view
        from radmesh.run.layers import ALL_LAYERS

        self.layers: dict[str, np.ndarray] = {}
        self.original_xyz: np.ndarray | None = None      # (V,3) user units, current faces
        self.layer_idx = 0
        self.fq_threshold = 0.3
        self.fq_threshold_on = False
        self.show_correspondence = False
        self.uv: np.ndarray | None = None                # (F,3,2) shown corner UVs
        self.texture: np.ndarray | None = None           # (H,W,C) uint8 shown atlas
        self.uv_kept: np.ndarray | None = None
        self.unwrapped = False
        self.export_tex_text = "edited_textured.obj"
        self._all_layer_names = list(ALL_LAYERS)
        self.layer_refresh_seconds = 0.0
        self.n_layer_refreshes = 0
        self._pending: dict | None = None     # newest streamed state not yet shown
        self._scene_t = 0.0                   # when the scene last changed from a stream
        self._scene_changed = False           # this frame changed the scene
        self._last_changed = False
        self.tick_times: list[float] = []     # seconds of the latest ticks (frame_tick, GIL held)
        self._still_ticks: list[float] = []   # ... of those that changed nothing in the scene
        self.still_cost = 0.0                 # measured seconds of a still frame (median)
        self.change_cost = 0.0                # measured extra seconds of a frame that re-renders
        self._input_t = -1e9                  # when the user last gave input
        self._streaming = False               # a run streams (ground shadow suspended)
        self.reniced: list[int] = []          # software-GL threads whose priority was lowered
        self._old_switch: float | None = None  # sys.getswitchinterval() before attach
        self.compare = CompareView()          # side-by-side comparison of edits
        self.compare_marks: list[str] = []    # nodes ticked in the edit tree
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
        self.compare_marks = []
        self.mesh_path_text = str(path)
        self.show_node("original", 0)
        self.status = f"opened {path} ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces)"
        self._home = True
        return True

    def open_session(self, directory: str | Path) -> bool:
        try:
            s = Session.open(directory)
        except RadmeshError as e:
            self.error(f"{type(e).__name__}: {e}")
            return False
        self._stop_worker()
        self.session = s
        self.compare_marks = []
        self.session_text = str(directory)
        self.show_node(s.current, -1)
        self.status = f"opened session {directory} ({len(s.nodes)} nodes)"
        return True

    def error(self, msg: str) -> None:
        self.errors.append(msg)
        self.errors = self.errors[-5:]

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
        self.guidance_idx = (pref or ok or [0])[0] if self.guidance_kinds else 0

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
        self.node_id, self.tl_index = node_id, index
        self.live = index == len(tl) - 1
        self.layers, self.original_xyz = {}, None
        self._pending = None
        self._set_entry_uvs(node_id, index, len(g.faces))
        self.set_mesh(g.vertices, g.faces, np.zeros(len(g.vertices), bool))
        self.shown_selection_of_run = g.selection
        self.set_layers(g.layers, g.original_xyz)

    def set_mesh(self, V: np.ndarray, F: np.ndarray, selection: np.ndarray | None = None) -> None:
        """Register new connectivity (re-registers the polyscope mesh and its quantities)."""
        import polyscope as ps

        self.V = np.asarray(V, np.float64)
        self.F = np.asarray(F, np.int64)
        self.selection = np.zeros(len(V), bool) if selection is None else np.asarray(selection, bool).copy()
        self.seed = None
        m = ps.register_surface_mesh(MESH, self.V, self.F, smooth_shade=True,
                                     edge_width=1.0 if self.wireframe else 0.0)
        m.set_selection_mode("vertices_only")
        m.set_enabled(not self.compare.active)
        self.n_registrations += 1
        self._refresh_selection()
        self._refresh_texture()
        self._refresh_layers()

    def update_positions(self, V: np.ndarray) -> None:
        import polyscope as ps

        self.V = np.asarray(V, np.float64)
        ps.get_surface_mesh(MESH).update_vertex_positions(self.V)
        self.n_updates += 1

    # ------------------------------------------------------------------------------ layers
    @property
    def layer_choices(self) -> list[str]:
        """The combo's entries: selection colours, the texture (if any), every layer."""
        return [LAYER_SELECTION] + ([LAYER_TEXTURE] if self.texture is not None else []) + self._all_layer_names

    @property
    def layer_shown(self) -> str:
        ch = self.layer_choices
        return ch[min(self.layer_idx, len(ch) - 1)]

    def show_layer(self, name: str) -> None:
        """Colour the mesh by ``name`` (a layer, ``"texture"`` or ``"selection colours"``)."""
        ch = self.layer_choices
        if name not in ch:
            self.error(f"no layer {name!r}; choose from {ch}")
            return
        self.layer_idx = ch.index(name)
        self._refresh_selection()
        self._refresh_texture()
        self._refresh_layers()

    def set_layers(self, layers: dict[str, np.ndarray] | None, original_xyz: np.ndarray | None = None) -> None:
        """Take new layer values (from the worker or a scrubbed snapshot) for the shown mesh.
        Layers whose length no longer fits the mesh are dropped; ``original_xyz (V,3)`` (user
        units) replaces the correspondence view when given."""
        nv, nf = len(self.V), len(self.F)
        keep = {k: v for k, v in self.layers.items() if len(v) == (nf if k in _FACE_LAYERS else nv)}
        for k, v in (layers or {}).items():
            v = np.asarray(v, np.float64)
            if len(v) == (nf if k in _FACE_LAYERS else nv):
                keep[k] = v
        self.layers = keep
        corr_changed = False
        if original_xyz is not None and len(original_xyz) == nv:
            self.original_xyz = np.asarray(original_xyz, np.float64)
            corr_changed = True
        elif self.original_xyz is not None and len(self.original_xyz) != nv:
            self.original_xyz, corr_changed = None, True
        self._refresh_layers(correspondence=corr_changed)

    def _refresh_layers(self, correspondence: bool = True) -> None:
        import polyscope as ps

        if not ps.has_surface_mesh(MESH):
            return
        t0 = time.perf_counter()
        m = ps.get_surface_mesh(MESH)
        name = self.layer_shown
        if name in self.layers:
            vals = self.layers[name]
            on = "faces" if name in _FACE_LAYERS else "vertices"
            kw: dict[str, Any] = {"cmap": CMAPS.get(name, "viridis"), "onscreen_colorbar_enabled": True}
            if name in RANGES:
                kw["vminmax"] = RANGES[name]
            m.add_scalar_quantity(f"layer {name}", vals, defined_on=on, enabled=not self.fq_threshold_on, **kw)
        fq = self.layers.get("face_quality")
        if self.fq_threshold_on and fq is not None:
            col = np.where((fq < self.fq_threshold)[:, None], [0.9, 0.1, 0.1], [0.85, 0.85, 0.85])
            m.add_color_quantity("FQ below threshold", col, defined_on="faces", enabled=True)
        if correspondence:
            self._refresh_correspondence()
        self.layer_refresh_seconds += time.perf_counter() - t0
        self.n_layer_refreshes += 1

    @property
    def fq_below(self) -> int:
        """How many faces of the shown mesh have FQ below the threshold slider."""
        fq = self.layers.get("face_quality")
        return 0 if fq is None else int((fq < self.fq_threshold).sum())

    def correspondence_vertices(self) -> np.ndarray | None:
        """The correspondence view's vertices: ``original_xyz`` shifted beside the mesh (so both
        stay visible), or None when no original-surface points are known."""
        if self.original_xyz is None or len(self.original_xyz) != len(self.V):
            return None
        ext = np.ptp(self.V, axis=0) if len(self.V) else np.ones(3)
        return self.original_xyz + np.array([1.25 * max(float(ext[0]), 1e-9), 0.0, 0.0])

    def _refresh_correspondence(self) -> None:
        import polyscope as ps

        Vc = self.correspondence_vertices() if self.show_correspondence else None
        if Vc is None:
            if ps.has_surface_mesh(CORR):
                ps.remove_surface_mesh(CORR)
            return
        c = ps.register_surface_mesh(CORR, Vc, self.F, smooth_shade=False, edge_width=1.0,
                                     color=(0.55, 0.7, 0.9))
        pres = self.layers.get("preserved")
        if pres is not None:
            col = np.where(pres[:, None] > 0.5, [0.6, 0.75, 0.95], [0.98, 0.55, 0.1])
            c.add_color_quantity("preserved vs new", col, defined_on="faces", enabled=True)

    # ------------------------------------------------------------------------------ texture
    def _set_entry_uvs(self, node_id: str, index: int, n_faces: int) -> None:
        """The UVs to show for a timeline entry: the input's, kept outside every edit."""
        s = self.session
        self.unwrapped = False
        if s is None or s.corner_uvs is None:
            self.uv = self.texture = self.uv_kept = None
            return
        try:
            self.uv, self.uv_kept = s.kept_uvs(node_id, index)
        except RadmeshError as e:
            self.error(str(e))
            self.uv = self.uv_kept = None
        self.texture = s.texture() if self.uv is not None else None
        if self.uv is not None and len(self.uv) != n_faces:
            self.uv = self.uv_kept = None

    def _refresh_texture(self) -> None:
        import polyscope as ps

        if self.uv is None or self.texture is None or len(self.uv) != len(self.F) or not ps.has_surface_mesh(MESH):
            return
        m = ps.get_surface_mesh(MESH)
        m.add_parameterization_quantity("uv", self.uv.reshape(-1, 2), defined_on="corners", enabled=False)
        img = np.asarray(self.texture)[:, :, :3].astype(np.float32) / 255.0
        m.add_color_quantity("texture", img, defined_on="texture", param_name="uv", image_origin="upper_left",
                             enabled=self.layer_shown == LAYER_TEXTURE)

    def unwrap_new_geometry(self) -> bool:
        """"Unwrap new geometry": xatlas UVs for the faces made or moved by the edits of the shown
        entry, packed into a free region of the atlas; the result is shown textured."""
        if self.session is None:
            return False
        try:
            t = self.session.textured(self.node_id, self.tl_index)
        except RadmeshError as e:
            self.error(f"unwrap failed: {e}")
            return False
        if len(t.faces) != len(self.F):
            self.error("the shown mesh changed while unwrapping; try again")
            return False
        self.uv, self.texture, self.uv_kept, self.unwrapped = t.corner_uvs, t.texture, t.kept, True
        self.show_layer(LAYER_TEXTURE)
        self.status = (f"unwrapped {t.report.faces} faces into {t.report.charts} charts "
                       f"(atlas region {t.report.rect[3]}x{t.report.rect[2]} texels)")
        return True

    def export_textured(self) -> Path | None:
        """Write the shown entry as OBJ + MTL + PNG (the new geometry unwrapped)."""
        if self.session is None:
            return None
        try:
            obj, _, png = self.session.export_textured(self.node_id, self.export_tex_text, self.tl_index)
        except (RadmeshError, OSError) as e:
            self.error(f"textured export failed: {e}")
            return None
        self.status = f"exported {obj} (+ .mtl, {png.name})"
        return obj

    def _refresh_selection(self) -> None:
        import polyscope as ps

        if not ps.has_surface_mesh(MESH):
            return
        col = np.where(self.selection[:, None], SELECTED_RGB, UNSELECTED_RGB)
        on = self.layer_shown == LAYER_SELECTION or self.layer_shown not in self.layers and self.layer_shown != LAYER_TEXTURE
        ps.get_surface_mesh(MESH).add_color_quantity("selection", col, defined_on="vertices", enabled=on)

    def set_selection(self, mask: np.ndarray) -> None:
        self.selection = np.asarray(mask, bool).copy()
        if self.layer_shown != LAYER_SELECTION:       # editing the selection: show it
            self.layer_idx = 0
            self.fq_threshold_on = False
        self._refresh_selection()

    # ------------------------------------------------------------------------------ selection
    def apply_lasso(self, polygon: np.ndarray, mode: str, cam: CameraView | None = None) -> int:
        """Add (or subtract) the visible vertices inside ``polygon`` (window pixels). Returns the
        number of vertices the lasso hit."""
        cam = cam or CameraView.from_polyscope()
        hit = lasso_select(self.V, self.F, polygon, cam, visible_only=self.visible_only)
        sel = self.selection | hit if mode == "add" else self.selection & ~hit
        self.set_selection(sel)
        self.status = f"lasso {mode}: {int(hit.sum())} vertices; {int(sel.sum())} selected"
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
            idx = int(self.F[idx][int(np.argmax(b))])
        elif d.get("element_type") != "vertex":
            return None
        self.seed = idx
        self.set_selection(self.selection | (np.arange(len(self.V)) == idx))
        self.status = f"seed vertex {idx}"
        return idx

    def grow(self) -> None:
        seeds = self.selection if self.selection.any() else (np.array([self.seed]) if self.seed is not None else None)
        if seeds is None:
            self.error("pick a seed vertex (enable 'Click to pick seed' and click the mesh) or lasso first")
            return
        if self.grow_mode == 0:
            sel = grow_rings(self.F, len(self.V), seeds, self.grow_rings)
        else:
            scale = float(np.ptp(self.V, axis=0).max())
            sel = grow_geodesic(self.V, self.F, seeds, self.grow_radius * scale)
        self.set_selection(sel)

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
            self._before_compare = (self.node_id, self.tl_index, self.live)
        self.live = False
        self.compare.set_wireframe(self.wireframe)
        for name in (MESH, CORR):
            if ps.has_surface_mesh(name):
                ps.get_surface_mesh(name).set_enabled(False)
        cam = CameraView.from_polyscope()
        ps.look_at(*framing_camera(self.compare.lo, self.compare.hi, cam.fov_deg, cam.aspect))
        self.status = "comparing " + ", ".join(r.node_id for r in rows)
        return True

    def compare_siblings(self, node_id: str | None = None) -> bool:
        """Compare an edit with its siblings (the other edits branched from the same parent)."""
        assert self.session is not None
        nid = node_id or self.node_id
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
        if self.adv["lr"] > 0:
            out.append(f"optim.lr={self.adv['lr']}")
        if self.adv["lam"] > 0:
            out.append(f"deform.lam={self.adv['lam']}")
        if self.adv["remesh_every"] > 0:
            out.append(f"remesh.every={int(self.adv['remesh_every'])}")
        if self.adv["lr_schedule"].strip():
            out.append(f"optim.lr_schedule={self.adv['lr_schedule'].strip()}")
        if self.adv["stage2_schedule"].strip():
            out.append(f"guidance.stage2_schedule={self.adv['stage2_schedule'].strip()}")
        out += [o.strip() for o in self.adv["extra"].split(";") if o.strip()]
        return out

    def start_grow(self, guidance_factory: Any = None) -> bool:
        """Make a child edit of the displayed state with the current selection and prompt, and
        start it in a worker thread. An empty selection means a global deformation."""
        assert self.session is not None
        if self.worker is not None and self.worker.alive:
            self.error("a run is already going: Stop it first (or wait for it to finish)")
            return False
        kind = self.guidance_kinds[self.guidance_idx] if self.guidance_kinds else "target"
        if not self.guidance_ok(kind):
            self.error(f"guidance {kind!r} cannot run here: {self.guidance.get(kind)}")
            return False
        sel = self.selection if self.selection.any() and not self.selection.all() else None
        preset = self.presets[self.preset_idx] if sel is not None else "global"
        try:
            node = self.session.new_edit(self.node_id, self.tl_index, selection=sel, prompt=self.prompt,
                                         negative_prompt=self.negative, preset=preset, guidance=kind,
                                         target=self.target_text or None, epochs=int(self.epochs),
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
        self.node_id, self.tl_index, self.live = node.id, 0, True
        self.losses, self.epoch, self.total_epochs = [], 0, int(self.epochs)
        self.status = f"starting {node.label()}"
        return True

    def resume_node(self) -> bool:
        assert self.session is not None
        try:
            self.worker = self.session.resume(self.node_id, torch_threads=self.opt.torch_threads,
                                              queue_size=self.opt.queue_size,
                                              costly_layers_every=self.opt.costly_layers_every,
                                              worker=self.opt.worker)
        except RadmeshError as e:
            self.error(f"{type(e).__name__}: {e}")
            return False
        self.worker_node, self.worker_norm, self.live = self.node_id, None, True
        return True

    def _stop_worker(self) -> None:
        if self.worker is not None and self.worker.alive:
            self.worker.stop(wait=True, timeout=self.opt.stop_timeout)   # a process worker is terminated after it
            self.drain()

    def drain(self) -> int:
        """Consume the worker's queued updates (main thread). Returns how many were consumed."""
        w = self.worker
        if w is None:
            return 0
        ups = w.poll()
        force = False
        for u in ups:
            if u.kind == "error":
                self.error(f"run failed: {u.message.splitlines()[0]}")
                if self.session is not None and self.worker_node:
                    self.session.mark_error(self.worker_node, u.message)
                continue
            if self.worker_norm is None and w.run is not None:
                self.worker_norm = w.run.normalization
            if u.info is not None:
                self.losses.append(float(u.info.loss))
            self.epoch, self.total_epochs = u.epoch, u.total_epochs
            if u.renders is not None:
                self.renders, self._renders_dirty = u.renders, True
            if u.kind in ("stopped", "done"):
                self.status = f"{self.worker_node} {u.kind} at epoch {u.epoch}"
                if self.live and self.node_id == self.worker_node:
                    self.show_node(self.worker_node, -1)
                continue
            if u.vertices is None or not (self.live and self.node_id == self.worker_node):
                continue
            inv = self.worker_norm.inverse if self.worker_norm is not None else (lambda x: x)
            Vu = inv(u.vertices)
            full = u.faces is not None or u.kind == "started" or (self._pending is None and len(Vu) != len(self.V))
            if full:
                self._pending = {"full": True, "V": Vu, "F": u.faces if u.faces is not None else self.F,
                                 "sel": u.selection, "layers": dict(u.layers or {}),
                                 "oxyz": None if u.original_xyz is None else inv(u.original_xyz)}
                force = force or u.kind == "started"
            elif self._pending is None:
                self._pending = {"full": False, "V": Vu, "layers": dict(u.layers or {})}
            else:
                self._pending["V"] = Vu
                self._pending["layers"].update(u.layers or {})
        if self._pending is not None and (force or w is None or not w.alive
                                          or time.perf_counter() - self._scene_t >= self.refresh_interval):
            self._apply_pending()
        if ups and self.live and self.session is not None and self.node_id == self.worker_node:
            self.tl_index = max(0, len(self.session.timeline(self.node_id)) - 1)
        return len(ups)

    @property
    def refresh_interval(self) -> float:
        """Seconds between scene updates while a run streams: at least ``mesh_refresh_s``, and
        long enough that re-rendering the changed scene (``change_cost`` seconds per change,
        measured; the GIL is held meanwhile) takes at most ``render_budget`` of the wall time."""
        b = self.opt.render_budget
        return max(self.opt.mesh_refresh_s, self.change_cost * (1.0 - b) / b)

    def _apply_pending(self) -> None:
        p, self._pending = self._pending, None
        if p is None:
            return
        if p["full"]:
            self.layers, self.original_xyz = {}, None
            self._live_uvs(p["F"], p["layers"], p["sel"])
            self.set_mesh(p["V"], p["F"], np.zeros(len(p["V"]), bool))
            self.shown_selection_of_run = p["sel"]
            self.set_layers(p["layers"], p["oxyz"])
        else:
            self.update_positions(p["V"])
            if p["layers"]:
                self.set_layers(p["layers"])
        self._scene_t = time.perf_counter()
        self._scene_changed = True

    def _live_uvs(self, F: np.ndarray, layers: dict, selection: np.ndarray | None) -> None:
        """Kept input UVs for a live mesh (from the update's face_origin layer and selection)."""
        s = self.session
        self.unwrapped = False
        if s is None or s.corner_uvs is None or "face_origin" not in layers or selection is None:
            self.uv = self.uv_kept = None
            return
        try:
            self.uv, self.uv_kept = s.live_uvs(self.worker_node, np.asarray(F), layers["face_origin"], selection)
            self.texture = s.texture()
        except RadmeshError as e:
            self.error(str(e))
            self.uv = self.uv_kept = None

    def _show_renders(self) -> None:
        import polyscope as ps

        if (not self._renders_dirty or self.renders is None
                or time.perf_counter() - self._renders_t < max(1.0, self.refresh_interval)):
            return
        imgs = np.asarray(self.renders)[-8:]
        n, H, W = imgs.shape[:3]
        step = max(1, int(np.ceil(H / 96)))
        strip = np.concatenate(list(imgs[:, ::step, ::step, :3]), axis=1).astype(np.float32) / 255.0
        ps.add_color_image_quantity("latest renders", strip, enabled=True, show_fullscreen=False,
                                    show_in_imgui_window=True)
        self._renders_dirty, self._renders_t = False, time.perf_counter()
        self._scene_changed = True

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

    def _note_input(self, psim: Any) -> None:
        """Remember when the user last moved or pressed anything (frames run at full rate then)."""
        io = psim.GetIO()
        moved = psim.IsMousePosValid() and any(abs(float(d)) > 0.0 for d in io.MouseDelta)
        if (moved or psim.IsAnyMouseDown() or io.MouseWheel != 0.0 or io.MouseWheelH != 0.0
                or psim.IsAnyItemActive() or io.KeyCtrl or io.KeyShift or io.KeyAlt):
            self._input_t = time.perf_counter()

    @property
    def interacting(self) -> bool:
        """The user gave input within the last ``interact_s`` seconds."""
        return time.perf_counter() - self._input_t < self.opt.interact_s

    @property
    def stepping(self) -> bool:
        """A run is stepping (alive and not paused)."""
        return self.worker is not None and self.worker.alive and not self.worker.paused

    def frame_period(self) -> float:
        """Seconds from one frame's start to the next (see :class:`ViewerOptions`)."""
        o = self.opt
        if not self.stepping:
            return 1.0 / o.fps
        if self.interacting:
            return 1.0 / o.fps_running
        return min(1.0 / o.min_fps_running, max(1.0 / o.fps_running, self.still_cost / o.frame_budget))

    def _handle_mouse(self, psim: Any) -> None:
        io = psim.GetIO()
        if not psim.IsMousePosValid():
            return
        pos = tuple(io.MousePos)
        over_ui = bool(io.WantCaptureMouse) and not self.lasso.active
        res = self.lasso.feed(pos, bool(psim.IsMouseDown(0)), ctrl=bool(io.KeyCtrl), shift=bool(io.KeyShift),
                              over_ui=over_ui)
        if self.lasso.active:
            psim.SetNextFrameWantCaptureMouse(True)      # keep Shift+drag from panning
            pts = np.asarray(self.lasso.points + [pos], np.float32)
            if len(pts) >= 2:
                dl = psim.GetForegroundDrawList()
                col = psim.IM_COL32(255, 140, 0, 230) if self.lasso.mode == "add" else psim.IM_COL32(60, 160, 255, 230)
                dl.AddPolyline(pts, col, psim.ImDrawFlags_Closed, 2.0)
        if res is not None:
            self.apply_lasso(*res)
        elif (self.pick_mode and psim.IsMouseReleased(0) and not io.WantCaptureMouse and not io.KeyCtrl
              and not io.KeyShift):
            dx, dy = psim.GetMouseDragDelta(0, 0.0)
            if abs(dx) + abs(dy) < 3:
                self.pick_seed(pos)

    def _button(self, psim: Any, label: str, enabled: bool = True) -> bool:
        if not enabled:
            psim.BeginDisabled(True)
        hit = psim.Button(label)
        self.item_rects[label] = (psim.GetItemRectMin(), psim.GetItemRectMax())
        if not enabled:
            psim.EndDisabled()
        return hit and enabled

    def _panel(self, psim: Any) -> None:
        import polyscope as ps

        w, h = ps.get_window_size()
        psim.SetNextWindowPos((8, 8), psim.ImGuiCond_Always if self.in_screenshot else psim.ImGuiCond_FirstUseEver)
        psim.SetNextWindowSize((PANEL_W, max(200, h - 16)), psim.ImGuiCond_FirstUseEver)
        psim.Begin("RADmesh", True)
        self.panel_rect = (psim.GetWindowPos(), psim.GetWindowSize())
        for e in self.errors:
            psim.TextColored((1.0, 0.35, 0.3, 1.0), e)
        if self.errors and self._button(psim, "Dismiss errors"):
            self.errors = []
        if self.status:
            psim.TextWrapped(self.status)
        open_flag = psim.ImGuiTreeNodeFlags_DefaultOpen
        if psim.CollapsingHeader("Run", open_flag):
            self._run_panel(psim)
        if psim.CollapsingHeader("Selection", open_flag):
            self._selection_panel(psim)
        if psim.CollapsingHeader("Timeline & edits", open_flag):
            self._timeline_panel(psim)
        if psim.CollapsingHeader("Prompt", open_flag):
            self._prompt_panel(psim)
        if psim.CollapsingHeader("File", open_flag):
            self._file_panel(psim)
        if psim.CollapsingHeader("Layers & texture", open_flag):
            self._layers_panel(psim)
        psim.End()

    def _layers_panel(self, psim: Any) -> None:
        ch = self.layer_choices
        changed, idx = psim.Combo("colour by", min(self.layer_idx, len(ch) - 1), ch)
        self.item_rects["colour by"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
        if changed:
            self.show_layer(ch[idx])
        name = self.layer_shown
        if name in self.layers:
            v = self.layers[name]
            psim.Text(f"{name}: min {v.min():.4g}  mean {v.mean():.4g}  max {v.max():.4g}")
        elif name not in (LAYER_SELECTION, LAYER_TEXTURE):
            psim.TextDisabled(f"{name}: not published yet")
        c1, self.fq_threshold_on = psim.Checkbox("FQ heat map below", self.fq_threshold_on)
        psim.SameLine()
        c2, self.fq_threshold = psim.SliderFloat("##fqthr", self.fq_threshold, 0.0, 1.0)
        if c1 or (c2 and self.fq_threshold_on):
            if not self.fq_threshold_on:
                self.show_layer(name)
            self._refresh_layers(correspondence=False)
        if "face_quality" in self.layers:
            psim.Text(f"{self.fq_below} / {len(self.F)} faces with FQ < {self.fq_threshold:.2f}")
        c3, self.show_correspondence = psim.Checkbox("correspondence view (triangles on the original surface)",
                                                     self.show_correspondence)
        if c3:
            self._refresh_correspondence()
        if self.session is not None and self.session.corner_uvs is not None:
            psim.Separator()
            kept = "" if self.uv_kept is None else f"{int(self.uv_kept.sum())}/{len(self.uv_kept)} faces keep their UVs"
            psim.Text(kept + ("  (unwrapped)" if self.unwrapped else ""))
            if self._button(psim, "Unwrap new geometry"):
                self.unwrap_new_geometry()
            _, self.export_tex_text = psim.InputText("textured .obj", self.export_tex_text)
            if self._button(psim, "Export OBJ+MTL+PNG"):
                self.export_textured()

    def _file_panel(self, psim: Any) -> None:
        _, self.mesh_path_text = psim.InputText("mesh", self.mesh_path_text)
        if self._button(psim, "Open mesh"):
            self.open_mesh(self.mesh_path_text)
        psim.SameLine()
        ch, self.wireframe = psim.Checkbox("wireframe", self.wireframe)
        if ch:
            import polyscope as ps

            ps.get_surface_mesh(MESH).set_edge_width(1.0 if self.wireframe else 0.0)
            self.compare.set_wireframe(self.wireframe)
        _, self.session_text = psim.InputText("session", self.session_text)
        if self._button(psim, "Save session"):
            self.save_session()
        psim.SameLine()
        if self._button(psim, "Open session"):
            self.open_session(self.session_text)
        _, self.export_text = psim.InputText("export", self.export_text)
        if self._button(psim, "Export OBJ/PLY"):
            self.export()

    def save_session(self) -> None:
        assert self.session is not None
        try:
            d = self.session.save(self.session_text.strip() or None)
            self.session_text = str(d)
            self.status = f"session saved to {d}"
        except RadmeshError as e:
            self.error(str(e))

    def export(self) -> None:
        assert self.session is not None
        try:
            p = self.session.export(self.node_id, self.export_text, self.tl_index)
            self.status = f"exported {p}"
        except (RadmeshError, OSError) as e:
            self.error(f"export failed: {e}")

    def _selection_panel(self, psim: Any) -> None:
        n = int(self.selection.sum())
        psim.Text(f"{n} / {len(self.V)} vertices selected" + ("  (none = global)" if n == 0 else ""))
        psim.TextWrapped("Lasso: Ctrl+drag adds, Shift+drag subtracts.")
        _, self.visible_only = psim.Checkbox("visible only", self.visible_only)
        psim.SameLine()
        _, self.pick_mode = psim.Checkbox("click to pick seed", self.pick_mode)
        _, self.grow_mode = psim.Combo("grow by", self.grow_mode, ["rings", "geodesic radius"])
        if self.grow_mode == 0:
            _, self.grow_rings = psim.SliderInt("rings", self.grow_rings, 1, 20)
        else:
            _, self.grow_radius = psim.SliderFloat("radius (x size)", self.grow_radius, 0.005, 0.5)
        if self._button(psim, "Grow selection"):
            self.grow()
        psim.SameLine()
        if self._button(psim, "Invert"):
            self.set_selection(~self.selection)
        psim.SameLine()
        if self._button(psim, "Clear"):
            self.set_selection(np.zeros(len(self.V), bool))
        psim.SameLine()
        if self._button(psim, "Select all"):
            self.set_selection(np.ones(len(self.V), bool))
        _, self.npy_text = psim.InputText(".npy", self.npy_text)
        if self._button(psim, "Save selection"):
            try:
                save_selection(self.npy_text, self.selection)
                self.status = f"saved {self.npy_text}"
            except OSError as e:
                self.error(f"cannot save selection: {e}")
        psim.SameLine()
        if self._button(psim, "Load selection"):
            try:
                self.set_selection(load_selection(self.npy_text, len(self.V)))
            except RadmeshError as e:
                self.error(str(e))

    def _prompt_panel(self, psim: Any) -> None:
        _, self.prompt = psim.InputText("prompt", self.prompt)
        _, self.negative = psim.InputText("negative", self.negative)
        _, self.preset_idx = psim.Combo("preset", self.preset_idx, self.presets)
        kinds = self.guidance_kinds
        cur = kinds[self.guidance_idx] if kinds else ""
        if psim.BeginCombo("guidance", cur):
            for i, k in enumerate(kinds):
                ok = self.guidance_ok(k)
                if psim.Selectable(k, i == self.guidance_idx, 0 if ok else psim.ImGuiSelectableFlags_Disabled):
                    self.guidance_idx = i
                if not ok and psim.IsItemHovered(psim.ImGuiHoveredFlags_AllowWhenDisabled):
                    psim.SetTooltip(str(self.guidance[k]))
            psim.EndCombo()
        if cur == "target":
            _, self.target_text = psim.InputText("target mesh", self.target_text)
            psim.SameLine()
            if self._button(psim, "Pick..."):
                self._pick_target_file()
        _, self.epochs = psim.InputInt("epochs", self.epochs)
        self.epochs = max(1, self.epochs)
        if psim.TreeNode("Advanced (0 / empty = preset)"):
            _, self.adv["lr"] = psim.InputFloat("lr", self.adv["lr"], 0.0, 0.0, "%.5f")
            _, self.adv["lam"] = psim.InputFloat("lambda", self.adv["lam"])
            _, self.adv["remesh_every"] = psim.InputInt("remesh every", int(self.adv["remesh_every"]))
            _, self.adv["lr_schedule"] = psim.InputText("lr schedule", self.adv["lr_schedule"])
            _, self.adv["stage2_schedule"] = psim.InputText("stage-2 schedule", self.adv["stage2_schedule"])
            _, self.adv["extra"] = psim.InputText("overrides (a.b=1; c=2)", self.adv["extra"])
            psim.TreePop()

    def _pick_target_file(self) -> None:
        """A native file dialog when tkinter is present; else the typed path stays."""
        try:
            import tkinter
            from tkinter import filedialog

            root = tkinter.Tk()
            root.withdraw()
            p = filedialog.askopenfilename(title="Target mesh", filetypes=[("meshes", "*.obj *.ply *.off *.stl")])
            root.destroy()
            if p:
                self.target_text = p
        except Exception as e:
            self.error(f"no file dialog available ({type(e).__name__}); type the target path instead")

    def _run_panel(self, psim: Any) -> None:
        w = self.worker
        running = w is not None and w.alive
        if self._button(psim, "Grow", not running):
            self.start_grow()
        psim.SameLine()
        if self._button(psim, "Resume" if running and w.paused else "Pause", running):
            w.resume() if w.paused else w.pause()
        psim.SameLine()
        if self._button(psim, "Stop", running):
            w.stop(wait=False)
        node = self.session.nodes.get(self.node_id) if self.session else None
        if node is not None and node.status in ("stopped", "interrupted") and not running:
            psim.SameLine()
            if self._button(psim, "Continue"):
                self.resume_node()
        total = max(self.total_epochs, 1)
        frac = min(1.0, self.epoch / total)
        psim.ProgressBar(frac, (-1.0, 0.0), f"epoch {self.epoch}/{self.total_epochs}")
        if w is not None:
            el = w.elapsed
            done = max(w.epochs_stepped, 0)
            eta = (el / done) * (self.total_epochs - self.epoch) if done else float("nan")
            state = w.state
            psim.Text(f"{state}  elapsed {el:6.1f}s  ETA {eta:6.1f}s" if done else f"{state}  elapsed {el:6.1f}s")
        if self.losses:
            vals = np.asarray(self.losses[-400:], np.float32)
            psim.PlotLines("loss", vals, 0, f"{vals[-1]:.4g}", graph_size=(0, 60))

    def _timeline_panel(self, psim: Any) -> None:
        assert self.session is not None
        tl = self.session.timeline(self.node_id)
        n = len(tl)
        psim.Text(f"showing {self.session.nodes[self.node_id].label()}  ({len(self.F)} faces)")
        if n > 1:
            ch, idx = psim.SliderInt("snapshot", self.tl_index, 0, n - 1)
            self.item_rects["snapshot"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
            if ch:
                self.show_node(self.node_id, idx)
        if n:
            e = tl[min(self.tl_index, n - 1)]
            psim.Text(f"{e.name}  epoch {e.epoch}  faces {len(self.F)}")
        if self._button(psim, "New edit from here"):
            self.live = False
            self.set_selection(np.zeros(len(self.V), bool))
            self.status = "new edit: select a region, set the prompt and press Grow"
        psim.Separator()
        node = self.session.nodes[self.node_id]
        n_sib = 0 if node.is_root else len(self.session.nodes[node.parent].children)
        if self._button(psim, "Compare siblings", n_sib >= 2):
            self.compare_siblings()
        psim.SameLine()
        if self._button(psim, f"Compare ticked ({len(self.compare_marks)})", len(self.compare_marks) >= 2):
            self.compare_nodes(self.compare_marks)
        if self.compare.active:
            psim.SameLine()
            if self._button(psim, "End comparison"):
                self.end_compare()
            self.compare.panel(psim)
        psim.TextDisabled("tick edits to compare them side by side; click one to show it")
        self._tree_node(psim, "original")

    def _tree_node(self, psim: Any, nid: str) -> None:
        assert self.session is not None
        node = self.session.nodes[nid]
        flags = psim.ImGuiTreeNodeFlags_DefaultOpen | psim.ImGuiTreeNodeFlags_OpenOnArrow
        if not node.children:
            flags |= psim.ImGuiTreeNodeFlags_Leaf
        if nid == self.node_id:
            flags |= psim.ImGuiTreeNodeFlags_Selected
        label = node.label() + ("" if node.is_root else f"  [{node.status} {node.epoch}/{node.total_epochs}]")
        ticked, on = psim.Checkbox(f"##cmp{nid}", nid in self.compare_marks)
        self.item_rects[f"tick {nid}"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
        if ticked:
            self.compare_marks = ([m for m in self.compare_marks if m != nid] + ([nid] if on else []))
        psim.SameLine()
        opened = psim.TreeNodeEx(f"{label}##{nid}", flags)
        self.item_rects[f"node {nid}"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
        if psim.IsItemClicked():
            self.show_node(nid, -1)
        if opened:
            for c in node.children:
                self._tree_node(psim, c)
            psim.TreePop()

    # ------------------------------------------------------------------------------ loop
    def attach(self) -> None:
        import polyscope as ps

        ps.set_user_callback(self.frame)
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

    def tick(self) -> float:
        """One frame (main thread). Measures it: the median still frame gives ``still_cost``, a
        frame that changed the scene, minus that, updates ``change_cost``. Returns its seconds."""
        import polyscope as ps

        self._set_streaming(self.worker is not None and self.worker.alive)
        t0 = time.perf_counter()
        ps.frame_tick()
        dt = time.perf_counter() - t0
        if len(self.tick_times) == 1:           # render threads some drivers start at the first draw
            self.reniced += lower_render_thread_priority(self.opt.render_thread_nice)
        self.tick_times = (self.tick_times + [dt])[-600:]
        if not self.in_screenshot:
            if self._last_changed:
                self.change_cost = 0.5 * self.change_cost + 0.5 * max(0.0, dt - self.still_cost)
            else:
                self._still_ticks = (self._still_ticks + [dt])[-30:]
                self.still_cost = float(np.median(self._still_ticks))
        return dt

    def _set_streaming(self, on: bool) -> None:
        """Suspend the ground shadow while a run streams (see ``ViewerOptions.ground_shadow``)."""
        import polyscope as ps

        if on == self._streaming:
            return
        self._streaming = on
        ps.set_ground_plane_mode("shadow_only" if self.opt.ground_shadow and not on else "none")

    def loop(self, max_frames: int | None = None, until: Any = None) -> int:
        """Run frames until the window closes, ``max_frames`` were drawn or ``until()`` is true,
        sleeping (in Python: polyscope never releases the GIL) to :meth:`frame_period`.
        Stops a running edit when the window closes. Returns the number of frames."""
        import polyscope as ps

        k = 0
        while (not ps.window_requests_close() and (max_frames is None or k < max_frames)
               and (until is None or not until())):
            t0 = time.perf_counter()
            self.tick()
            k += 1
            time.sleep(max(0.002, self.frame_period() - (time.perf_counter() - t0)))
        if until is None or ps.window_requests_close():
            self._stop_worker()
        return k

    def close(self) -> None:
        self._stop_worker()
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None
