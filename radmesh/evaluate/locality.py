"""Locality metrics: did the unselected region stay put, and how far did the selection grow?"""

from __future__ import annotations

import numpy as np

from radmesh.errors import SelectionError


def unselected_drift(reference_vertices: np.ndarray, reference_selection: np.ndarray, vertices: np.ndarray,
                     selection: np.ndarray) -> dict:
    """Drift of the unselected rows between two states of a run.

    The unselected vertices (rows where the selection is False), taken in order, must be the same
    points in both states. Returns ``drift_max`` / ``drift_mean`` (Euclidean, in the units of the
    vertices given: ``eval`` compares a final export with the input in the user's units),
    ``drift_exact`` (bit-identical coordinates) and ``unselected`` (the row count compared).
    Raises ``SelectionError`` if the two states have different numbers of unselected vertices.

    Example: ``unselected_drift(V0, s0, V0 + d*s0[:,None], s0)["drift_max"] == 0``.
    """
    A = np.asarray(reference_vertices, np.float64)[~np.asarray(reference_selection, bool)]
    B = np.asarray(vertices, np.float64)[~np.asarray(selection, bool)]
    if len(A) != len(B):
        raise SelectionError(f"unselected region changed size: {len(A)} rows in the reference, {len(B)} now; "
                             "the remesher must keep every unselected vertex and its order")
    if len(A) == 0:
        return {"drift_max": 0.0, "drift_mean": 0.0, "drift_exact": True, "unselected": 0}
    d = np.linalg.norm(A - B, axis=1)
    return {"drift_max": float(d.max()), "drift_mean": float(d.mean()),
            "drift_exact": bool(np.array_equal(A, B)), "unselected": int(len(A))}


def _box_excess(P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance of each point outside the axis-aligned box [lo, hi] (0 inside)."""
    return np.linalg.norm(np.maximum(lo - P, 0.0) + np.maximum(P - hi, 0.0), axis=1)


def selected_area(vertices: np.ndarray, faces: np.ndarray, selection: np.ndarray) -> float:
    """Total area of the faces whose three vertices are all selected."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    s = np.asarray(selection, bool)
    Fs = F[s[F].all(1)]
    if len(Fs) == 0:
        return 0.0
    return float(0.5 * np.linalg.norm(np.cross(V[Fs[:, 1]] - V[Fs[:, 0]], V[Fs[:, 2]] - V[Fs[:, 0]]), axis=1).sum())


def growth_metrics(original_vertices: np.ndarray, original_faces: np.ndarray, original_selection: np.ndarray,
                   vertices: np.ndarray, faces: np.ndarray, selection: np.ndarray) -> dict:
    """How the selected region grew relative to the original selection.

    Returns ``selected_area_original`` / ``selected_area`` / ``area_ratio`` (faces with all three
    vertices selected), ``selection_bbox_original`` / ``selection_bbox`` (``[[min xyz], [max xyz]]``),
    ``extent_ratio`` (per-axis bbox extent, now / original), ``growth_max`` and ``growth_mean``
    (distance of the selected vertices outside the original selection's bounding box; 0 inside) and
    ``outside_fraction`` (share of selected vertices outside it).
    """
    V0 = np.asarray(original_vertices, np.float64)
    s0 = np.asarray(original_selection, bool)
    V1 = np.asarray(vertices, np.float64)
    s1 = np.asarray(selection, bool)
    if len(s0) != len(V0) or len(s1) != len(V1):
        raise SelectionError(f"selection lengths ({len(s0)}, {len(s1)}) do not match the vertex counts "
                             f"({len(V0)}, {len(V1)})")
    if not s0.any() or not s1.any():
        raise SelectionError("growth metrics need a non-empty selection in both states")
    lo, hi = V0[s0].min(0), V0[s0].max(0)
    lo1, hi1 = V1[s1].min(0), V1[s1].max(0)
    ex = _box_excess(V1[s1], lo, hi)
    a0 = selected_area(V0, original_faces, s0)
    a1 = selected_area(V1, faces, s1)
    ext0 = hi - lo
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(ext0 > 0, (hi1 - lo1) / np.where(ext0 > 0, ext0, 1.0), np.nan)
    return {"selected_area_original": a0, "selected_area": a1, "area_ratio": a1 / a0 if a0 > 0 else None,
            "selection_bbox_original": [lo.tolist(), hi.tolist()], "selection_bbox": [lo1.tolist(), hi1.tolist()],
            "extent_ratio": [None if not np.isfinite(r) else float(r) for r in ratio],
            "growth_max": float(ex.max()), "growth_mean": float(ex.mean()),
            "outside_fraction": float((ex > 0).mean())}
