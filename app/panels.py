"""The viewer's imgui panels: Run, Selection, Timeline & edits (with the edit tree and the
comparison), Prompt, File, Layers & texture. A mixin of :class:`app.viewer.Viewer`; every
method runs on the main thread inside the polyscope frame callback."""

from __future__ import annotations

from typing import Any

import numpy as np

from app.scene import LAYER_SELECTION, LAYER_TEXTURE, MESH, PANEL_W
from app.state import Controls, Shown
from radmesh.errors import RadmeshError
from radmesh.selection import load_selection, save_selection


class Panels:
    """The panels (drawn every frame by :meth:`app.viewer.Viewer.frame`). Each panel method takes
    ``(psim, ui, shown)``: it edits the widget values in ``ui`` (:class:`app.state.Controls`),
    reads ``shown`` (:class:`app.state.Shown`) and changes the scene only through the viewer's
    actions (``show_node``, ``set_selection``, ``grow``, ``start_grow``, ...)."""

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
        # a side panel as tall as the window: set again whenever the window (or the viewer) is new,
        # else left to the user's resizing
        fit = self._panel_fit != (w, h)
        psim.SetNextWindowSize((PANEL_W, max(200, h - 16)), psim.ImGuiCond_Always if fit else psim.ImGuiCond_FirstUseEver)
        self._panel_fit = (w, h)
        psim.Begin("RADmesh", True)
        self.panel_rect = (psim.GetWindowPos(), psim.GetWindowSize())
        for e in self.errors:
            psim.TextColored((1.0, 0.35, 0.3, 1.0), e)
        if self.errors and self._button(psim, "Dismiss errors"):
            self.errors = []
        self.panel_text["status"] = self.status
        if self.status:
            psim.TextWrapped(self.status)
        open_flag = psim.ImGuiTreeNodeFlags_DefaultOpen
        if psim.CollapsingHeader("Run", open_flag):
            self._run_panel(psim, self.ui, self.shown)
        if psim.CollapsingHeader("Selection", open_flag):
            self._selection_panel(psim, self.ui, self.shown)
        if psim.CollapsingHeader("Timeline & edits", open_flag):
            self._timeline_panel(psim, self.ui, self.shown)
        if psim.CollapsingHeader("Prompt", open_flag):
            self._prompt_panel(psim, self.ui, self.shown)
        if psim.CollapsingHeader("File", open_flag):
            self._file_panel(psim, self.ui, self.shown)
        if psim.CollapsingHeader("Layers & texture", open_flag):
            self._layers_panel(psim, self.ui, self.shown)
        psim.End()

    def _layers_panel(self, psim: Any, ui: Controls, shown: Shown) -> None:
        ch = self.layer_choices
        changed, idx = psim.Combo("colour by", min(ui.layer_idx, len(ch) - 1), ch)
        self.item_rects["colour by"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
        if changed:
            self.show_layer(ch[idx])
        name = self.layer_shown
        if name in shown.layers:
            v = shown.layers[name]
            psim.Text(f"{name}: min {v.min():.4g}  mean {v.mean():.4g}  max {v.max():.4g}")
        elif name not in (LAYER_SELECTION, LAYER_TEXTURE):
            psim.TextDisabled(f"{name}: not published yet")
        c1, ui.fq_threshold_on = psim.Checkbox("FQ heat map below", ui.fq_threshold_on)
        psim.SameLine()
        c2, ui.fq_threshold = psim.SliderFloat("##fqthr", ui.fq_threshold, 0.0, 1.0)
        if c1 or (c2 and ui.fq_threshold_on):
            if not ui.fq_threshold_on:
                self.show_layer(name)
            self._refresh_layers(correspondence=False)
        if "face_quality" in shown.layers:
            psim.Text(f"{self.fq_below} / {len(shown.F)} faces with FQ < {ui.fq_threshold:.2f}")
        c3, ui.show_correspondence = psim.Checkbox("correspondence view (triangles on the original surface)",
                                                     ui.show_correspondence)
        if c3:
            self._refresh_correspondence()
        if self.session is not None and self.session.corner_uvs is not None:
            psim.Separator()
            kept = "" if shown.uv_kept is None else f"{int(shown.uv_kept.sum())}/{len(shown.uv_kept)} faces keep their UVs"
            psim.Text(kept + ("  (unwrapped)" if shown.unwrapped else ""))
            if self._button(psim, "Unwrap new geometry"):
                self.unwrap_new_geometry()
            _, ui.export_tex_text = psim.InputText("textured .obj", ui.export_tex_text)
            if self._button(psim, "Export OBJ+MTL+PNG"):
                self.export_textured()

    def _file_panel(self, psim: Any, ui: Controls, shown: Shown) -> None:
        _, ui.mesh_path_text = psim.InputText("mesh", ui.mesh_path_text)
        if self._button(psim, "Open mesh"):
            self.open_mesh(ui.mesh_path_text)
        psim.SameLine()
        ch, ui.wireframe = psim.Checkbox("wireframe", ui.wireframe)
        if ch:
            import polyscope as ps

            ps.get_surface_mesh(MESH).set_edge_width(1.0 if ui.wireframe else 0.0)
            self.compare.set_wireframe(ui.wireframe)
        _, ui.session_text = psim.InputText("session", ui.session_text)
        if self._button(psim, "Save session"):
            self.save_session()
        psim.SameLine()
        if self._button(psim, "Open session"):
            self.open_session(ui.session_text)
        _, ui.export_text = psim.InputText("export", ui.export_text)
        if self._button(psim, "Export OBJ/PLY"):
            self.export()

    def selection_lines(self) -> tuple[str, str]:
        """The Selection panel's two lines: whose selection the shown mesh carries (the shown
        edit's own, as remeshed, tinted blue), and the user's selection for the next edit (orange)."""
        nv = len(self.shown.V)
        node = self.session.nodes.get(self.shown.node_id) if self.session is not None else None
        mine = self.shown.node_selection
        if node is None or node.is_root:
            whose = "showing the original (no edit)"
        elif mine is None or len(mine) != nv:
            whose = f"{node.label()}: its selection is not known yet"
        elif mine.all():
            whose = f"{node.label()} is a global edit: it deforms all {nv} vertices"
        else:
            whose = f"{node.label()} deforms {int(mine.sum())} / {nv} vertices (its selection, as remeshed; blue)"
        n = int(self.shown.selection.sum())
        nxt = f"next edit: {n} / {nv} vertices selected" + ("  (none = a global edit)" if n == 0 else "  (orange)")
        return whose, nxt

    def _selection_panel(self, psim: Any, ui: Controls, shown: Shown) -> None:
        whose, nxt = self.panel_text["selection"] = self.selection_lines()
        psim.TextColored((0.55, 0.72, 0.95, 1.0), whose)
        psim.Text(nxt)
        psim.TextWrapped("Lasso: Ctrl+drag adds, Shift+drag subtracts.")
        _, ui.visible_only = psim.Checkbox("visible only", ui.visible_only)
        psim.SameLine()
        _, ui.pick_mode = psim.Checkbox("click to pick seed", ui.pick_mode)
        _, ui.grow_mode = psim.Combo("grow by", ui.grow_mode, ["rings", "geodesic radius"])
        if ui.grow_mode == 0:
            _, ui.grow_rings = psim.SliderInt("rings", ui.grow_rings, 1, 20)
        else:
            _, ui.grow_radius = psim.SliderFloat("radius (x size)", ui.grow_radius, 0.005, 0.5)
        if self._button(psim, "Grow selection"):
            self.grow()
        psim.SameLine()
        if self._button(psim, "Invert"):
            self.set_selection(~shown.selection, "inverted")
        psim.SameLine()
        if self._button(psim, "Clear"):
            self.set_selection(np.zeros(len(shown.V), bool), "cleared")
        psim.SameLine()
        if self._button(psim, "Select all"):
            self.set_selection(np.ones(len(shown.V), bool), "all")
        _, ui.npy_text = psim.InputText(".npy", ui.npy_text)
        if self._button(psim, "Save selection"):
            try:
                p = save_selection(ui.npy_text, shown.selection, self._selection_numbering(shown))
                self.note(f"saved {int(shown.selection.sum())} selected vertices to {p}")
            except (OSError, RadmeshError) as e:
                self.error(f"cannot save selection: {e}")
        psim.SameLine()
        if self._button(psim, "Load selection"):
            try:
                self.set_selection(load_selection(ui.npy_text, self._selection_numbering(shown) or len(shown.V),
                                                  require_nonempty=False))
                self.note(f"loaded {ui.npy_text}: {int(shown.selection.sum())} vertices selected")
            except RadmeshError as e:
                self.error(str(e))

    def _selection_numbering(self, shown: Shown) -> Any:
        """The loaded input mesh (with its weld map) while the original is shown, so selection
        files number the mesh file's vertices as ``radmesh run --select`` does; None for an edit's
        remeshed geometry, whose files number its own vertices."""
        mesh = self.input_mesh
        if shown.node_id == "original" and mesh is not None and len(mesh.vertices) == len(shown.V):
            return mesh
        return None

    def _prompt_panel(self, psim: Any, ui: Controls, shown: Shown) -> None:
        _, ui.prompt = psim.InputText("prompt", ui.prompt)
        self.item_rects["prompt"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
        _, ui.negative = psim.InputText("negative", ui.negative)
        _, ui.preset_idx = psim.Combo("preset", ui.preset_idx, ui.presets)
        kinds = self.guidance_kinds
        cur = kinds[ui.guidance_idx] if kinds else ""
        if psim.BeginCombo("guidance", cur):
            for i, k in enumerate(kinds):
                ok = self.guidance_ok(k)
                if psim.Selectable(k, i == ui.guidance_idx, 0 if ok else psim.ImGuiSelectableFlags_Disabled):
                    ui.guidance_idx = i
                if not ok and psim.IsItemHovered(psim.ImGuiHoveredFlags_AllowWhenDisabled):
                    psim.SetTooltip(str(self.guidance[k]))
            psim.EndCombo()
        if cur == "target":
            _, ui.target_text = psim.InputText("target mesh", ui.target_text)
            psim.SameLine()
            if self._button(psim, "Pick..."):
                self._pick_target_file()
        _, ui.epochs = psim.InputInt("epochs", ui.epochs)
        ui.epochs = max(1, ui.epochs)
        if psim.TreeNode("Advanced (0 / empty = preset)"):
            _, ui.adv["lr"] = psim.InputFloat("lr", ui.adv["lr"], 0.0, 0.0, "%.5f")
            _, ui.adv["lam"] = psim.InputFloat("lambda", ui.adv["lam"])
            _, ui.adv["remesh_every"] = psim.InputInt("remesh every", int(ui.adv["remesh_every"]))
            _, ui.adv["lr_schedule"] = psim.InputText("lr schedule", ui.adv["lr_schedule"])
            _, ui.adv["stage2_schedule"] = psim.InputText("stage-2 schedule", ui.adv["stage2_schedule"])
            _, ui.adv["extra"] = psim.InputText("overrides (a.b=1; c=2)", ui.adv["extra"])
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
                self.ui.target_text = p
        except Exception as e:
            self.error(f"no file dialog available ({type(e).__name__}); type the target path instead")

    def _run_panel(self, psim: Any, ui: Controls, shown: Shown) -> None:
        w = self.worker
        running = w is not None and w.alive
        if self._button(psim, "Grow", not running):
            self.start_grow()
        psim.SameLine()
        if self._button(psim, "Resume" if running and w.paused else "Pause", running):
            self.resume_run() if w.paused else self.pause_run()
        psim.SameLine()
        if self._button(psim, "Stop", running):
            self.stop_run()
        node = self.session.nodes.get(shown.node_id) if self.session else None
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

    def _timeline_panel(self, psim: Any, ui: Controls, shown: Shown) -> None:
        assert self.session is not None
        tl = self.session.timeline(shown.node_id)
        n = len(tl)
        psim.Text(f"showing {self.session.nodes[shown.node_id].label()}  ({len(shown.F)} faces)")
        if n > 1:
            ch, idx = psim.SliderInt("snapshot", shown.tl_index, 0, n - 1)
            self.item_rects["snapshot"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
            if ch:
                self.show_node(shown.node_id, idx)
                self.note(f"showing {self.session.nodes[shown.node_id].label()} at snapshot {shown.tl_index}")
        if n:
            e = tl[min(shown.tl_index, n - 1)]
            psim.Text(f"{e.name}  epoch {e.epoch}  faces {len(shown.F)}")
        if self._button(psim, "New edit from here"):
            shown.live = False
            self.set_selection(np.zeros(len(shown.V), bool))
            self.note(f"new edit from {self.session.nodes[shown.node_id].label()} at {shown.tl_index}: "
                      f"select a region, set the prompt and press Grow")
        psim.Separator()
        node = self.session.nodes[shown.node_id]
        n_sib = 0 if node.is_root else len(self.session.nodes[node.parent].children)
        if self._button(psim, "Compare siblings", n_sib >= 2):
            self.compare_siblings()
        psim.SameLine()
        if self._button(psim, f"Compare ticked ({len(ui.compare_marks)})", len(ui.compare_marks) >= 2):
            self.compare_nodes(ui.compare_marks)
        if self.compare.active:
            psim.SameLine()
            if self._button(psim, "End comparison"):
                self.end_compare()
            self.compare.panel(psim)
        psim.TextDisabled("tick edits to compare them side by side; click one to show it")
        self._tree_node(psim, ui, shown, "original")

    def _tree_node(self, psim: Any, ui: Controls, shown: Shown, nid: str) -> None:
        assert self.session is not None
        node = self.session.nodes[nid]
        flags = psim.ImGuiTreeNodeFlags_DefaultOpen | psim.ImGuiTreeNodeFlags_OpenOnArrow
        if not node.children:
            flags |= psim.ImGuiTreeNodeFlags_Leaf
        if nid == shown.node_id:
            flags |= psim.ImGuiTreeNodeFlags_Selected
        label = node.label() + ("" if node.is_root else f"  [{node.status} {node.epoch}/{node.total_epochs}]")
        ticked, on = psim.Checkbox(f"##cmp{nid}", nid in ui.compare_marks)
        self.item_rects[f"tick {nid}"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
        if ticked:
            ui.compare_marks = ([m for m in ui.compare_marks if m != nid] + ([nid] if on else []))
        psim.SameLine()
        opened = psim.TreeNodeEx(f"{label}##{nid}", flags)
        self.item_rects[f"node {nid}"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
        if psim.IsItemClicked():
            self.show_node(nid, -1)
            self.note(f"showing {node.label()}")
        if opened:
            for c in node.children:
                self._tree_node(psim, ui, shown, c)
            psim.TreePop()
