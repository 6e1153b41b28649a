"""Selection-restricted Botsch–Kobbelt remeshing with attribute transfer (numba).

``remesh(vertices, faces, target_length, *, iterations=2, selection=None, attributes=None,
smooth=True) -> RemeshResult``

What integrators can rely on:

- Vertices: surviving input vertices first, in input order, then new ones. Every unselected vertex,
  and every selected vertex that shares a face with an unselected one, is bit-identical
  (``vertex_origin >= 0``). Faces that touch an unselected vertex come back unchanged, in input
  order (``face_origin`` gives their input index, so per-corner data carries over as
  ``corner_data[face_origin]``).
- ``selection`` is exact: a vertex is selected iff it is a selected input vertex or was created inside
  the selected region.
- Every selected output vertex that moved lies on the input surface at ``(bary_face, bary)``; its
  attribute row is the barycentric interpolation there (attributes are never smoothed).
- ``target_length`` may be a float or a ``(V,)`` array (per-vertex sizing).
- The kernels are compiled with ``cache=True``: the first call in a fresh environment compiles for
  ~11 s; later processes load the cache in ~0.3 s.
"""
from radmesh.remesh._core import RemeshResult, remesh

__all__ = ["RemeshResult", "remesh"]
