"""The viewer's imgui panels: Run, Selection, Timeline & edits (with the edit tree and the
comparison), Prompt, File, Layers & texture. A mixin of :class:`app.viewer.Viewer`; every
method runs on the main thread inside the polyscope frame callback."""

from __future__ import annotations

from typing import Any

import numpy as np

from app.scene import LAYER_SELECTION, LAYER_TEXTURE, MESH, PANEL_W
from radmesh.errors import RadmeshError
from radmesh.selection import load_selection, save_selection


class Panels:
    """The panels (drawn every frame by :meth:`app.viewer.Viewer.frame`)."""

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

    def selection_lines(self) -> tuple[str, str]:
        """The Selection panel's two lines: whose selection the shown mesh carries (the shown
        edit's own, as remeshed, tinted blue), and the user's selection for the next edit (orange)."""
        nv = len(self.V)
        node = self.session.nodes.get(self.node_id) if self.session is not None else None
        mine = self.node_selection
        if node is None or node.is_root:
            shown = "showing the original (no edit)"
        elif mine is None or len(mine) != nv:
            shown = f"{node.label()}: its selection is not known yet"
        elif mine.all():
            shown = f"{node.label()} is a global edit: it deforms all {nv} vertices"
        else:
            shown = f"{node.label()} deforms {int(mine.sum())} / {nv} vertices (its selection, as remeshed; blue)"
        n = int(self.selection.sum())
        nxt = f"next edit: {n} / {nv} vertices selected" + ("  (none = a global edit)" if n == 0 else "  (orange)")
        return shown, nxt

    def _selection_panel(self, psim: Any) -> None:
        shown, nxt = self.panel_text["selection"] = self.selection_lines()
        psim.TextColored((0.55, 0.72, 0.95, 1.0), shown)
        psim.Text(nxt)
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
            self.set_selection(~self.selection, "inverted")
        psim.SameLine()
        if self._button(psim, "Clear"):
            self.set_selection(np.zeros(len(self.V), bool), "cleared")
        psim.SameLine()
        if self._button(psim, "Select all"):
            self.set_selection(np.ones(len(self.V), bool), "all")
        _, self.npy_text = psim.InputText(".npy", self.npy_text)
        if self._button(psim, "Save selection"):
            try:
                p = save_selection(self.npy_text, self.selection)
                self.note(f"saved {int(self.selection.sum())} selected vertices to {p}")
            except (OSError, RadmeshError) as e:
                self.error(f"cannot save selection: {e}")
        psim.SameLine()
        if self._button(psim, "Load selection"):
            try:
                self.set_selection(load_selection(self.npy_text, len(self.V), require_nonempty=False))
                self.note(f"loaded {self.npy_text}: {int(self.selection.sum())} vertices selected")
            except RadmeshError as e:
                self.error(str(e))

    def _prompt_panel(self, psim: Any) -> None:
        _, self.prompt = psim.InputText("prompt", self.prompt)
        self.item_rects["prompt"] = (psim.GetItemRectMin(), psim.GetItemRectMax())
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
            self.resume_run() if w.paused else self.pause_run()
        psim.SameLine()
        if self._button(psim, "Stop", running):
            self.stop_run()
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
                self.note(f"showing {self.session.nodes[self.node_id].label()} at snapshot {self.tl_index}")
        if n:
            e = tl[min(self.tl_index, n - 1)]
            psim.Text(f"{e.name}  epoch {e.epoch}  faces {len(self.F)}")
        if self._button(psim, "New edit from here"):
            self.live = False
            self.set_selection(np.zeros(len(self.V), bool))
            self.note(f"new edit from {self.session.nodes[self.node_id].label()} at {self.tl_index}: "
                      f"select a region, set the prompt and press Grow")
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
            self.note(f"showing {node.label()}")
        if opened:
            for c in node.children:
                self._tree_node(psim, c)
            psim.TreePop()
