"""Attribute layers a run publishes next to its mesh, for the viewer and for snapshots.

Every layer is a float64 array over the current mesh's vertices ``(V,)`` or faces ``(F,)``:

==========================  ======  ==========================================================
name                        over    meaning
==========================  ======  ==========================================================
selection                   V       1 where deformable / remeshable
displacement                V       ‖x − base‖: motion since the last remesh
displacement_original       V       ‖x − original-surface point‖: total growth from the input
scale                       V       ‖clamp(q_scale)‖/√3 (1 at rest)
rotation_angle              V       angle of the local rotation R, degrees
optimizer_activity          V       ‖Adam exp_avg‖: where the shape is still moving
face_quality                F       FQ = 4√3·A/Σℓ²
face_origin                 F       the original face index, -1 for faces made by remeshing
preserved                   F       1 for faces kept from the input, 0 for remesh-made faces
==========================  ======  ==========================================================

``COSTLY`` lists the layers that need the local step (an SVD per vertex); publish them every few
epochs rather than every epoch.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np
import torch

VERTEX_LAYERS = ("selection", "displacement", "displacement_original", "scale", "rotation_angle",
                 "optimizer_activity")
FACE_LAYERS = ("face_quality", "face_origin", "preserved")
ALL_LAYERS = VERTEX_LAYERS + FACE_LAYERS
COSTLY = ("scale", "rotation_angle")


def compute_layers(run: Any, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """The named layers (default: all) of ``run``'s current state. See the module docstring."""
    from radmesh.mesh import face_quality

    names = ALL_LAYERS if names is None else tuple(names)
    unknown = [n for n in names if n not in ALL_LAYERS]
    if unknown:
        raise ValueError(f"unknown layer(s) {unknown}; choose from {list(ALL_LAYERS)}")
    out: dict[str, np.ndarray] = {}
    x = run.vertices
    for n in names:
        if n == "selection":
            out[n] = run.selection.astype(np.float64)
        elif n == "displacement":
            out[n] = np.linalg.norm(x - run.base_vertices, axis=1)
        elif n == "displacement_original":
            out[n] = np.linalg.norm(x - run.original_xyz, axis=1)
        elif n == "optimizer_activity":
            out[n] = run.adam.exp_avg.detach().norm(dim=1).cpu().numpy().astype(np.float64)
        elif n == "face_quality":
            out[n] = np.asarray(face_quality(x, run.faces), dtype=np.float64)
        elif n == "face_origin":
            out[n] = run.face_origin.astype(np.float64)
        elif n == "preserved":
            out[n] = (run.face_origin >= 0).astype(np.float64)
    if "scale" in names or "rotation_angle" in names:
        with torch.no_grad():
            q = run.q.detach()
            if "scale" in names:
                out["scale"] = (run.deformer.scales(q).double().norm(dim=1) / np.sqrt(3.0)).cpu().numpy()
            if "rotation_angle" in names:
                R = run.deformer.rotations(q).double()
                tr = R.diagonal(dim1=1, dim2=2).sum(-1)
                ang = torch.rad2deg(torch.arccos(((tr - 1) / 2).clamp(-1, 1)))
                out["rotation_angle"] = ang.cpu().numpy()
    return {n: out[n] for n in names}
