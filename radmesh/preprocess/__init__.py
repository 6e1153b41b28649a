"""Preprocessing before a run's initial remesh (docs/method.md, "Remeshing" and "Preprocessing").

- :func:`selection_volume`: hole-closed volume of the selected surface;
- :func:`inflation_amount` and :func:`inflate`: the initial inflation of the local preset;
- :func:`remesh_target_length`, :func:`remesh_iterations`, :func:`reference_avglen`: the remesh
  targets by remesh index (when to remesh is the run loop's rule, ``radmesh.run.Run.step``);
- :func:`mean_edge_length`, :func:`area_weighted_normals`: helpers.

Example
-------
>>> from radmesh.config import RunConfig
>>> round(remesh_target_length(RunConfig.preset("local").remesh, -1, 1.0), 4)
1.7444
"""

from radmesh.preprocess._ops import area_weighted_normals, mean_edge_length
from radmesh.preprocess.inflation import inflate, inflation_amount
from radmesh.preprocess.targets import reference_avglen, remesh_iterations, remesh_target_length
from radmesh.preprocess.volume import selection_volume

__all__ = ["selection_volume", "inflation_amount", "inflate", "remesh_target_length",
           "remesh_iterations", "reference_avglen", "mean_edge_length", "area_weighted_normals"]
