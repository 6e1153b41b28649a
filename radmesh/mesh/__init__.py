"""Mesh core: the Mesh container, IO, normalization, geometry operators and topology checks.

Everything takes numpy arrays (float64 (V,3) vertices, int64 (F,3) faces); the per-element
geometry functions (``face_areas``, ``face_normals``, ``vertex_normals``, ``face_quality``) also
take torch tensors and then return differentiable tensors.
"""

from radmesh.mesh.check_manifold import check_manifold
from radmesh.mesh.connected_components import connected_components
from radmesh.mesh.cot_laplacian import cot_laplacian
from radmesh.mesh.degenerate_faces import degenerate_faces
from radmesh.mesh.edges import edges
from radmesh.mesh.face_areas import face_areas
from radmesh.mesh.face_normals import face_normals
from radmesh.mesh.face_quality import face_quality
from radmesh.mesh.load_mesh import SUPPORTED_SUFFIXES, load_mesh, weld_vertices
from radmesh.mesh.manifold_report import manifold_report
from radmesh.mesh.mean_edge_length import mean_edge_length
from radmesh.mesh.mesh import Mesh
from radmesh.mesh.normalize import Normalization, normalize
from radmesh.mesh.principal_curvatures import principal_curvatures
from radmesh.mesh.save_mesh import save_mesh
from radmesh.mesh.vertex_normals import vertex_normals
from radmesh.mesh.voronoi_areas import voronoi_areas

__all__ = ["Mesh", "Normalization", "SUPPORTED_SUFFIXES", "check_manifold", "connected_components",
           "cot_laplacian", "degenerate_faces", "edges", "face_areas", "face_normals",
           "face_quality", "load_mesh", "manifold_report", "mean_edge_length", "normalize",
           "principal_curvatures", "save_mesh", "vertex_normals", "voronoi_areas", "weld_vertices"]
