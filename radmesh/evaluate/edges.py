"""Edge-length statistics, absolute and relative to the remesher's target length."""

from __future__ import annotations

import numpy as np

from radmesh.mesh import edges


def edge_length_metrics(vertices: np.ndarray, faces: np.ndarray, target_length: float | None = None, *,
                        selection: np.ndarray | None = None) -> dict:
    """Edge lengths of the mesh (or of the edges with both ends selected, if ``selection (V,) bool``).

    Returns ``edge_mean``, ``edge_std``, ``edge_min``, ``edge_max``, ``edge_cv`` (std/mean) and, with a
    ``target_length`` L: ``edge_mean_rel`` (mean/L), ``edge_std_rel`` (std/L), ``edge_p05_rel`` /
    ``edge_p95_rel`` (percentiles / L) and ``edge_in_band`` (fraction of edges within the isotropic
    remesher's band [4/5·L, 4/3·L]).

    Example: a unit equilateral triangle with L = 1 gives ``edge_mean_rel == 1`` and ``edge_in_band == 1``.
    """
    V = np.asarray(vertices, np.float64)
    E = edges(faces)
    if selection is not None:
        sel = np.asarray(selection, bool)
        E = E[sel[E[:, 0]] & sel[E[:, 1]]]
    out: dict = {"edge_count": int(len(E)), "target_length": None if target_length is None else float(target_length)}
    if len(E) == 0:
        return out
    ln = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    out.update(edge_mean=float(ln.mean()), edge_std=float(ln.std()), edge_min=float(ln.min()),
               edge_max=float(ln.max()), edge_cv=float(ln.std() / ln.mean()) if ln.mean() > 0 else None)
    if target_length is not None and target_length > 0:
        L = float(target_length)
        p05, p95 = np.percentile(ln, [5, 95])
        out.update(edge_mean_rel=float(ln.mean() / L), edge_std_rel=float(ln.std() / L),
                   edge_p05_rel=float(p05 / L), edge_p95_rel=float(p95 / L),
                   edge_in_band=float(((ln >= 0.8 * L) & (ln <= 4.0 / 3.0 * L)).mean()))
    return out
