"""Meshes: the working frame and the mesh type (``mesh``), reading and writing files (``io``)."""

from shapespace.meshes.io import MESH_SUFFIXES, from_arrays, load_mesh, load_meshes, mesh_bytes, save_mesh
from shapespace.meshes.mesh import FORWARD_AXES, Mesh, Normalization, normalization_for, normalize_vertices

__all__ = ["FORWARD_AXES", "MESH_SUFFIXES", "Mesh", "Normalization", "from_arrays", "load_mesh", "load_meshes",
           "mesh_bytes", "normalization_for", "normalize_vertices", "save_mesh"]
