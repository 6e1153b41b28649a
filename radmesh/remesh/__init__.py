"""Selection-restricted Botsch–Kobbelt remeshing with attribute transfer (numba).

``remesh(vertices, faces, target_length, *, iterations=2, selection=None, attributes=None,
smooth=True) -> RemeshResult``
"""
from radmesh.remesh._core import RemeshResult, remesh

__all__ = ["RemeshResult", "remesh"]
