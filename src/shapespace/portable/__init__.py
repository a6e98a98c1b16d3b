"""Explore a baked space (``space.bake``) without shapespace: ``web.write_page`` adds a static
web page to a bake folder, so the folder is a whole site any static file host serves;
``blender`` makes a Blender file of the same bake."""

from shapespace.portable.web import write_page

__all__ = ["write_page"]
