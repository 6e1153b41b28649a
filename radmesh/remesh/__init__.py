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
- Faces it creates or changes are repaired towards face quality >= 0.5 by flips and moves on the input
  surface (bench/remesh_bench.py checks the minimum over them); the repair is local, so it can fall
  short next to slivers the input already had.
- The kernels are compiled with ``cache=True``: the first call in a fresh environment compiles them
  (78 s measured by bench/remesh_bench.py on a shared 2-core machine: the small helpers are inlined
  into every kernel that calls them, which costs compile time and saves a call per edge or vertex);
  later processes load the cache (first call 0.48 s there, after a 0.51 s import).
"""
from radmesh.remesh._core import RemeshResult, remesh

__all__ = ["RemeshResult", "remesh"]
