"""Differentiable rendering with nvdiffrast's contract, on the CPU (numba) or with nvdiffrast.

Primitives: :func:`rasterize`, :func:`interpolate`, :func:`antialias`, :func:`topology_hash`.
Scene: :func:`sample_cameras`, :func:`orbit_cameras`, :func:`default_lights`,
:func:`render_views`, :func:`resize_images`, :func:`turntable`.

The CUDA backend is optional: ``pip install git+https://github.com/NVlabs/nvdiffrast.git
--no-build-isolation`` on a CUDA machine; ``backend="auto"`` then uses it for CUDA tensors.

What the CPU backend does not reproduce of nvdiffrast: range mode (``pos`` must be (B,V,4)),
gradients through ``rast_db`` (its values are computed), textures and depth peeling, and
near-plane clipping (triangles with a vertex at w <= 0 are skipped). Like nvdiffrast, antialias
only looks at the edges of the triangle covering a pixel, so a silhouette owned by a sliver
triangle that covers neither pixel centre of a pair is not blended.
"""

from radmesh.render.antialias import antialias
from radmesh.render.backend import NVDIFFRAST_INSTALL, nvdiffrast_status, resolve_backend
from radmesh.render.cameras import Cameras, look_at, orbit_cameras, perspective, sample_cameras
from radmesh.render.interpolate import interpolate
from radmesh.render.lights import Lights, camera_lights, default_lights
from radmesh.render.rasterize import rasterize, visibility_cpu
from radmesh.render.resize import resize_images
from radmesh.render.shading import render_views, vertex_normals
from radmesh.render.topology import TopologyHash, topology_hash, tri_fingerprint
from radmesh.render.turntable import turntable

__all__ = ["Cameras", "Lights", "NVDIFFRAST_INSTALL", "TopologyHash", "antialias",
           "camera_lights", "default_lights", "interpolate", "look_at", "nvdiffrast_status",
           "orbit_cameras", "perspective", "rasterize", "render_views", "resize_images",
           "resolve_backend", "sample_cameras", "topology_hash", "tri_fingerprint", "turntable",
           "vertex_normals", "visibility_cpu"]
