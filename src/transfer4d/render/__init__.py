"""Rendering: exact z-buffer rasteriser (depth + triangle id + barycentrics)."""

from transfer4d.render.rasterize import Raster, face_normals_at_pixels, rasterize, rasterize_sequence

__all__ = ["Raster", "face_normals_at_pixels", "rasterize", "rasterize_sequence"]
