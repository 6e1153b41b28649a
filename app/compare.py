"""Side-by-side comparison of edits (siblings in the edit tree, or any marked nodes).

Each compared node's latest state is registered as its own polyscope mesh, ``compare: <id>``,
in a distinct colour, and moved beside the previous one along x with polyscope's structure
transform (the registered vertices are the node's own, untouched). A table lists each node's
prompt, status, epochs, face count and face quality. Only the main thread calls this.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

PREFIX = "compare: "
#: One colour per compared node, cycled (distinct hues, so screenshots can tell them apart).
PALETTE = ((0.93, 0.45, 0.13), (0.16, 0.50, 0.86), (0.25, 0.70, 0.30), (0.72, 0.30, 0.78),
           (0.85, 0.75, 0.15), (0.20, 0.75, 0.75))


@dataclass
class CompareRow:
    """One compared node. ``offset (3,)``: the translation it is shown with (user units)."""

    node_id: str
    label: str
    prompt: str
    status: str
    epoch: int
    total_epochs: int
    vertices: int
    faces: int
    fq_mean: float
    fq_min: float
    colour: tuple[float, float, float]
    offset: np.ndarray

    @property
    def structure(self) -> str:
        return PREFIX + self.node_id


def side_by_side_offsets(bounds: list[tuple[np.ndarray, np.ndarray]], gap: float = 0.15) -> np.ndarray:
    """Translations that put boxes in a row along +x, in the given order, without overlap.

    Parameters:
        bounds: per item ``(lo (3,), hi (3,))``, its axis-aligned bounding box.
        gap: space between neighbours, as a fraction of the widest box's x extent.

    Returns:
        ``(n,3) float64``: the first item stays where it is; item ``k`` is shifted along x only,
        so that its box starts ``gap * widest`` after item ``k-1``'s shifted box ends.

    Example:
        >>> side_by_side_offsets([(np.zeros(3), np.ones(3)), (np.zeros(3), np.ones(3))], gap=0.5)[1]
        array([1.5, 0. , 0. ])
    """
    if not bounds:
        return np.zeros((0, 3))
    widest = max(float(hi[0] - lo[0]) for lo, hi in bounds) or 1.0
    out = np.zeros((len(bounds), 3))
    right = float(bounds[0][1][0])
    for k in range(1, len(bounds)):
        lo, hi = bounds[k]
        out[k, 0] = right + gap * widest - float(lo[0])
        right = float(hi[0]) + out[k, 0]
    return out


class CompareView:
    """The comparison shown in the scene (empty when inactive)."""

    def __init__(self) -> None:
        self.rows: list[CompareRow] = []
        self.lo = np.zeros(3)      # (3,) bounding box of the row as shown
        self.hi = np.zeros(3)

    @property
    def active(self) -> bool:
        return bool(self.rows)

    def show(self, session: Any, node_ids: list[str]) -> list[CompareRow]:
        """Register the latest state of each node (in order, left to right). Raises the session's
        ``RadmeshError`` if a node has nothing to show; then the previous comparison stays."""
        import polyscope as ps

        from radmesh.mesh import face_quality

        geos = [session.geometry(nid, -1) for nid in node_ids]       # all or nothing
        self.clear()
        offsets = side_by_side_offsets([(g.vertices.min(0), g.vertices.max(0)) for g in geos])
        for k, (nid, g) in enumerate(zip(node_ids, geos)):
            node = session.nodes[nid]
            fq = face_quality(g.vertices, g.faces)
            colour = PALETTE[k % len(PALETTE)]
            row = CompareRow(nid, node.label(), node.prompt, node.status, int(g.epoch),
                             int(node.total_epochs), len(g.vertices), len(g.faces), float(fq.mean()),
                             float(fq.min()), colour, offsets[k])
            m = ps.register_surface_mesh(row.structure, g.vertices, g.faces, smooth_shade=True, color=colour,
                                         edge_width=0.0)
            m.translate(row.offset)
            self.rows.append(row)
        self.lo = np.min([g.vertices.min(0) + o for g, o in zip(geos, offsets)], axis=0)
        self.hi = np.max([g.vertices.max(0) + o for g, o in zip(geos, offsets)], axis=0)
        return self.rows

    def clear(self) -> None:
        import polyscope as ps

        for r in self.rows:
            if ps.has_surface_mesh(r.structure):
                ps.remove_surface_mesh(r.structure)
        self.rows = []

    def set_wireframe(self, on: bool) -> None:
        import polyscope as ps

        for r in self.rows:
            if ps.has_surface_mesh(r.structure):
                ps.get_surface_mesh(r.structure).set_edge_width(1.0 if on else 0.0)

    def panel(self, psim: Any) -> None:
        """The table: colour, edit, status, epochs, faces, FQ mean / min."""
        flags = psim.ImGuiTableFlags_Borders | psim.ImGuiTableFlags_RowBg
        if not psim.BeginTable("compare table", 6, flags):
            return
        for name in ("", "edit", "status", "faces", "FQ mean", "FQ min"):
            psim.TableSetupColumn(name)
        psim.TableHeadersRow()
        for r in self.rows:
            psim.TableNextRow()
            psim.TableNextColumn()
            psim.ColorButton(f"##c{r.node_id}", (*r.colour, 1.0), psim.ImGuiColorEditFlags_NoTooltip, (14, 14))
            psim.TableNextColumn()
            psim.Text(r.label)
            if r.prompt and psim.IsItemHovered():
                psim.SetTooltip(r.prompt)
            psim.TableNextColumn()
            psim.Text(f"{r.status} {r.epoch}/{r.total_epochs}" if r.total_epochs else r.status)
            psim.TableNextColumn()
            psim.Text(str(r.faces))
            psim.TableNextColumn()
            psim.Text(f"{r.fq_mean:.3f}")
            psim.TableNextColumn()
            psim.Text(f"{r.fq_min:.3f}")
        psim.EndTable()
