"""Deformation engine: q (V,6) → deformed vertices by a one-step spokes-and-rims Procrustes local
step (official or textbook convention) and a prefactored, hard-pinned ARAP global solve.

Example
-------
>>> from radmesh.deform import Deformer, ScaleClamp
>>> d = Deformer(V, F, selection, scale_clamp=ScaleClamp.preset("local"))   # doctest: +SKIP
>>> q = d.initial_quantity().requires_grad_()                                # doctest: +SKIP
>>> X = d(q)                                                                 # doctest: +SKIP
"""

from radmesh.deform.deformer import ROTATIONS, Deformer
from radmesh.deform.procrustes import ProcrustesRotation, axis_angle_rotation, procrustes_rotations
from radmesh.deform.scale_clamp import ScaleClamp
from radmesh.deform.solver import SPDSolver, SymmetricSolve

__all__ = ["Deformer", "ProcrustesRotation", "ROTATIONS", "SPDSolver", "ScaleClamp",
           "SymmetricSolve", "axis_angle_rotation", "procrustes_rotations"]
