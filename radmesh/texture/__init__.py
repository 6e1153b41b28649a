"""Texture atlases for edited meshes: keep the UVs outside an edit, unwrap the new geometry into a
free region of the atlas with xatlas, and export OBJ + MTL + PNG. Pure library (no GUI)."""

from radmesh.texture.export import export_textured_obj, load_texture
from radmesh.texture.free_region import largest_free_rect
from radmesh.texture.raster import rasterize_uv, uv_occupancy
from radmesh.texture.unwrap import NEUTRAL_RGB, UnwrapReport, unwrap_new_faces

__all__ = ["unwrap_new_faces", "UnwrapReport", "export_textured_obj", "load_texture", "rasterize_uv",
           "uv_occupancy", "largest_free_rect", "NEUTRAL_RGB"]
