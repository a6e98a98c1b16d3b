"""Headless PNG rendering of meshes, point clouds and the 2D space: a small vectorized software
renderer (no OpenGL or display) and the pictures made with it.

- ``camera``   ``Camera``, the per-category standard views, framing points
- ``raster``   the z-buffer rasterizer: ``render_mesh``, ``render_points``
- ``shading``  lights, crease-aware normals, screen-space outlines
- ``figures``  grids, filmstrips, PNG files, colors, the space map and its pixel transform
- ``video``    MP4 (H.264) and GIF files of rendered frames (``render.video.write_video``)

Conventions (the working frame of :mod:`shapespace.meshes`): y is up, objects face -z, shapes
are normalized into the unit box ``[-0.5, 0.5]^3``. ``size`` arguments are ``(width, height)``
in pixels (as in PIL); returned images are ``(height, width, 3)`` uint8 arrays.
"""

from shapespace.render.camera import Camera, default_camera, fit_camera
from shapespace.render.figures import (
                                       MapTransform,
                                       colormap,
                                       filmstrip,
                                       html_figure,
                                       image_grid,
                                       landmark_palette,
                                       png_bytes,
                                       save_png,
                                       space_map,
                                       template_colors,
)
from shapespace.render.raster import render_mesh, render_points

__all__ = ["Camera", "MapTransform", "colormap", "default_camera", "filmstrip", "fit_camera", "html_figure",
           "image_grid", "landmark_palette", "png_bytes", "render_mesh", "render_points", "save_png", "space_map",
           "template_colors"]
