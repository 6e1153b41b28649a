"""The run's preprocessing in one call: volume, inflation amount and inflation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radmesh.config import RunConfig
from radmesh.errors import SelectionError
from radmesh.preprocess._ops import as_faces, as_selection, as_vertices, mean_edge_length
from radmesh.preprocess.inflation import inflate, inflation_amount
from radmesh.preprocess.volume import selection_volume
from radmesh.selection import erode_selection


@dataclass(frozen=True)
class Preprocessed:
    """What :func:`preprocess` returns.

    ``vertices (V,3) float64`` the (inflated) vertices to remesh initially; ``faces (F,3) int64``;
    ``selection (V,) bool`` (all True in global mode); ``original_vertices (V,3) float64`` the input
    vertices (pre-inflation: the run's "original surface"); ``avglen`` the input's mean edge length;
    ``volume`` the hole-closed selection volume; ``inflation`` the push length used (0.0 when
    inflation is off); ``core (V,) bool`` the eroded mask that was pushed; ``global_mode`` whether
    everything is selected.
    """

    vertices: np.ndarray
    faces: np.ndarray
    selection: np.ndarray
    original_vertices: np.ndarray
    avglen: float
    volume: float
    inflation: float
    core: np.ndarray
    global_mode: bool


def preprocess(V, F, selection, config: RunConfig) -> Preprocessed:
    """Preprocess a (normalized) mesh for a run, before the initial remesh.

    Computes the mean edge length and the hole-closed selection volume, then, when
    ``config.inflate.enabled`` and only part of the mesh is selected, inflates the eroded
    selection by ``config.inflate.amount`` or ``inflation_amount(volume, a, b, cap)``. Inflation is
    skipped in global mode (everything selected), as in the official whole-mesh configuration.
    Normalization is the caller's job (``radmesh.mesh.normalize``); the initial remesh then uses
    ``remesh_target_length(config.remesh, -1, avglen)`` and ``remesh_iterations(config.remesh, -1)``.

    Parameters
    ----------
    V : (V,3) float vertices. F : (F,3) int faces. selection : (V,) bool or None (whole mesh).
    config : the run configuration.

    Returns
    -------
    :class:`Preprocessed`.

    Raises
    ------
    SelectionError for an empty selection; MeshError for bad geometry or a non-manifold selection.

    Example
    -------
    >>> pre = preprocess(V, F, sel, RunConfig.preset("local"))  # doctest: +SKIP
    >>> pre.inflation, pre.volume  # doctest: +SKIP
    """
    V = as_vertices(V)
    F = as_faces(F, V.shape[0])
    sel = as_selection(selection, V.shape[0])
    if not sel.any():
        raise SelectionError("the selection is empty; select at least one vertex, or pass no "
                             "selection to deform the whole mesh")
    global_mode = bool(sel.all())
    avglen = mean_edge_length(V, F)
    volume = selection_volume(V, F, sel)
    inf = config.inflate
    amount = 0.0
    core = np.zeros(V.shape[0], dtype=bool)
    out = np.array(V, copy=True)
    if inf.enabled and not global_mode:
        amount = inf.amount if inf.amount is not None else inflation_amount(volume, inf.a, inf.b, inf.cap)
        core = erode_selection(F, sel, inf.erode_iters, inf.erode_lambda, 0.99)
        out = inflate(V, F, sel, amount, erode_iters=inf.erode_iters, erode_lambda=inf.erode_lambda,
                      offset_smooth_iters=inf.offset_smooth_iters, offset_lambda=inf.offset_lambda)
    return Preprocessed(vertices=out, faces=F.copy(), selection=sel.copy(), original_vertices=V.copy(),
                        avglen=avglen, volume=volume, inflation=float(amount), core=core,
                        global_mode=global_mode)
