"""Colouring the shown mesh: the selection, attribute layers with colour bars, the FQ heat map,
the correspondence view, and the input's texture kept outside the edits (with unwrap and
textured export). A mixin of :class:`app.viewer.Viewer` (main thread only)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from app.scene import (CMAPS, CORR, EDITED_RGB, LAYER_SELECTION, LAYER_TEXTURE, MESH, RANGES, SELECTED_RGB,
                       UNSELECTED_RGB)
from radmesh.errors import RadmeshError
from radmesh.run.layers import FACE_LAYERS as _FACE_LAYERS


class LayersView:
    """Layers, selection colours, correspondence and texture of the shown mesh."""

    @property
    def layer_choices(self) -> list[str]:
        """The combo's entries: selection colours, the texture (if any), every layer."""
        return [LAYER_SELECTION] + ([LAYER_TEXTURE] if self.shown.texture is not None else []) + self._all_layer_names

    @property
    def layer_shown(self) -> str:
        ch = self.layer_choices
        return ch[min(self.ui.layer_idx, len(ch) - 1)]

    def show_layer(self, name: str) -> None:
        """Colour the mesh by ``name`` (a layer, ``"texture"`` or ``"selection colours"``)."""
        ch = self.layer_choices
        if name not in ch:
            self.error(f"no layer {name!r}; choose from {ch}")
            return
        self.ui.layer_idx = ch.index(name)
        self._refresh_selection()
        self._refresh_texture()
        self._refresh_layers()

    def set_layers(self, layers: dict[str, np.ndarray] | None, original_xyz: np.ndarray | None = None) -> None:
        """Take new layer values (from the worker or a scrubbed snapshot) for the shown mesh.
        Layers whose length no longer fits the mesh are dropped; ``original_xyz (V,3)`` (user
        units) replaces the correspondence view when given."""
        nv, nf = len(self.shown.V), len(self.shown.F)
        keep = {k: v for k, v in self.shown.layers.items() if len(v) == (nf if k in _FACE_LAYERS else nv)}
        for k, v in (layers or {}).items():
            v = np.asarray(v, np.float64)
            if len(v) == (nf if k in _FACE_LAYERS else nv):
                keep[k] = v
        self.shown.layers = keep
        corr_changed = False
        if original_xyz is not None and len(original_xyz) == nv:
            self.shown.original_xyz = np.asarray(original_xyz, np.float64)
            corr_changed = True
        elif self.shown.original_xyz is not None and len(self.shown.original_xyz) != nv:
            self.shown.original_xyz, corr_changed = None, True
        self._refresh_layers(correspondence=corr_changed)

    def _refresh_layers(self, correspondence: bool = True) -> None:
        import polyscope as ps

        if not ps.has_surface_mesh(MESH):
            return
        t0 = time.perf_counter()
        m = ps.get_surface_mesh(MESH)
        name = self.layer_shown
        if name in self.shown.layers:
            vals = self.shown.layers[name]
            on = "faces" if name in _FACE_LAYERS else "vertices"
            kw: dict[str, Any] = {"cmap": CMAPS.get(name, "viridis"), "onscreen_colorbar_enabled": True}
            if name in RANGES:
                kw["vminmax"] = RANGES[name]
            m.add_scalar_quantity(f"layer {name}", vals, defined_on=on, enabled=not self.ui.fq_threshold_on, **kw)
        fq = self.shown.layers.get("face_quality")
        if self.ui.fq_threshold_on and fq is not None:
            col = np.where((fq < self.ui.fq_threshold)[:, None], [0.9, 0.1, 0.1], [0.85, 0.85, 0.85])
            m.add_color_quantity("FQ below threshold", col, defined_on="faces", enabled=True)
        if correspondence:
            self._refresh_correspondence()
        self.layer_refresh_seconds += time.perf_counter() - t0
        self.n_layer_refreshes += 1

    @property
    def fq_below(self) -> int:
        """How many faces of the shown mesh have FQ below the threshold slider."""
        fq = self.shown.layers.get("face_quality")
        return 0 if fq is None else int((fq < self.ui.fq_threshold).sum())

    def correspondence_vertices(self) -> np.ndarray | None:
        """The correspondence view's vertices: ``original_xyz`` shifted beside the mesh (so both
        stay visible), or None when no original-surface points are known."""
        if self.shown.original_xyz is None or len(self.shown.original_xyz) != len(self.shown.V):
            return None
        ext = np.ptp(self.shown.V, axis=0) if len(self.shown.V) else np.ones(3)
        return self.shown.original_xyz + np.array([1.25 * max(float(ext[0]), 1e-9), 0.0, 0.0])

    def _refresh_correspondence(self) -> None:
        import polyscope as ps

        Vc = self.correspondence_vertices() if self.ui.show_correspondence else None
        if Vc is None:
            if ps.has_surface_mesh(CORR):
                ps.remove_surface_mesh(CORR)
            return
        c = ps.register_surface_mesh(CORR, Vc, self.shown.F, smooth_shade=False, edge_width=1.0,
                                     color=(0.55, 0.7, 0.9))
        pres = self.shown.layers.get("preserved")
        if pres is not None:
            col = np.where(pres[:, None] > 0.5, [0.6, 0.75, 0.95], [0.98, 0.55, 0.1])
            c.add_color_quantity("preserved vs new", col, defined_on="faces", enabled=True)

    def _set_entry_uvs(self, node_id: str, index: int, n_faces: int) -> None:
        """The UVs to show for a timeline entry: the input's, kept outside every edit."""
        s = self.session
        self.shown.unwrapped = False
        if s is None or s.corner_uvs is None:
            self.shown.uv = self.shown.texture = self.shown.uv_kept = None
            return
        try:
            self.shown.uv, self.shown.uv_kept = s.kept_uvs(node_id, index)
        except RadmeshError as e:
            self.error(str(e))
            self.shown.uv = self.shown.uv_kept = None
        self.shown.texture = s.texture() if self.shown.uv is not None else None
        if self.shown.uv is not None and len(self.shown.uv) != n_faces:
            self.shown.uv = self.shown.uv_kept = None

    def _refresh_texture(self) -> None:
        import polyscope as ps

        if self.shown.uv is None or self.shown.texture is None or len(self.shown.uv) != len(self.shown.F) or not ps.has_surface_mesh(MESH):
            return
        m = ps.get_surface_mesh(MESH)
        m.add_parameterization_quantity("uv", self.shown.uv.reshape(-1, 2), defined_on="corners", enabled=False)
        img = np.asarray(self.shown.texture)[:, :, :3].astype(np.float32) / 255.0
        m.add_color_quantity("texture", img, defined_on="texture", param_name="uv", image_origin="upper_left",
                             enabled=self.layer_shown == LAYER_TEXTURE)

    def unwrap_new_geometry(self) -> bool:
        """"Unwrap new geometry": xatlas UVs for the faces made or moved by the edits of the shown
        entry, packed into a free region of the atlas; the result is shown textured."""
        if self.session is None:
            return False
        try:
            t = self.session.textured(self.shown.node_id, self.shown.tl_index)
        except RadmeshError as e:
            self.error(f"unwrap failed: {e}")
            return False
        if len(t.faces) != len(self.shown.F):
            self.error("the shown mesh changed while unwrapping; try again")
            return False
        self.shown.uv, self.shown.texture, self.shown.uv_kept, self.shown.unwrapped = t.corner_uvs, t.texture, t.kept, True
        self.show_layer(LAYER_TEXTURE)
        self.note(f"unwrapped {t.report.faces} faces into {t.report.charts} charts "
                  f"(atlas region {t.report.rect[3]}x{t.report.rect[2]} texels)")
        return True

    def export_textured(self) -> Path | None:
        """Write the shown entry as OBJ + MTL + PNG (the new geometry unwrapped)."""
        if self.session is None:
            return None
        try:
            obj, _, png = self.session.export_textured(self.shown.node_id, self.ui.export_tex_text, self.shown.tl_index)
        except (RadmeshError, OSError) as e:
            self.error(f"textured export failed: {e}")
            return None
        self.note(f"exported {obj} (+ .mtl, {png.name})")
        return obj

    def _refresh_selection(self) -> None:
        import polyscope as ps

        if not ps.has_surface_mesh(MESH):
            return
        col = np.where(self.shown.selection[:, None], SELECTED_RGB, UNSELECTED_RGB)
        mine = self.shown.node_selection
        if mine is not None and len(mine) == len(col) and not mine.all():   # a local edit: tint what it deforms
            col[mine & ~self.shown.selection] = EDITED_RGB
        on = self.layer_shown == LAYER_SELECTION or self.layer_shown not in self.shown.layers and self.layer_shown != LAYER_TEXTURE
        ps.get_surface_mesh(MESH).add_color_quantity("selection", col, defined_on="vertices", enabled=on)
