"""Headless PNG rendering of meshes, point clouds and the 2D space: a small vectorized software
renderer (no OpenGL or display) and the pictures made with it.

- ``camera``   ``Camera``, the per-category standard views, framing points
- ``raster``   the z-buffer rasterizer: ``render_mesh``, ``render_points``
- ``shading``  lights, crease-aware normals, screen-space outlines
- ``figures``  grids, filmstrips, PNG files, colors, the space map and its pixel transform

Conventions (the working frame of :mod:`shapespace.meshes`): y is up, objects face -z, shapes
are normalized into the unit box ``[-0.5, 0.5]^3``. ``size`` arguments are ``(width, height)``
in pixels (as in PIL); returned images are ``(height, width, 3)`` uint8 arrays.
"""

from shapespace.render.camera import Camera, default_camera, fit_camera
from shapespace.render.figures import (
                                       MapTransform,
                                       colormap,
                                       filmstrip,
                                       image_grid,
                                       landmark_palette,
                                       save_png,
                                       space_map,
                                       template_colors,
)
from shapespace.render.raster import render_mesh, render_points

__all__ = ["Camera", "MapTransform", "colormap", "default_camera", "filmstrip", "fit_camera", "image_grid",
           "landmark_palette", "render_mesh", "render_points", "save_png", "space_map", "template_colors"]
