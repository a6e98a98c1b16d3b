"""Where a mesh sits in a built space (``space.locate``)."""

from __future__ import annotations

import numpy as np

from shapespace.meshes import from_arrays
from shapespace.shapes import generate_family


def test_each_landmark_lands_in_its_own_cell(chairs):
    space, meshes, G, _ = chairs
    for i, m in enumerate(space.meshes):
        loc = space.locate(m)
        assert loc.landmark == i, (m.name, loc.name, loc.point)
        assert loc.inside and loc.ratio < 1.5
        assert loc.projection_fit is None  # no generator given: no projection


def test_a_deformed_landmark_lands_near_its_point(chairs):
    space, meshes, G, _ = chairs
    d = space.deform(0, 2, steps=20)
    k = 12  # a frame past the middle of the way
    frame = from_arrays(d.frames[k].numpy(), d.faces, name="frame")  # normalized as a user's file would be
    loc = space.locate(frame)
    gap = np.linalg.norm(loc.point - d.points[k])
    start = np.linalg.norm(space.positions[0] - d.points[k])
    assert gap < 0.5 * start, (loc.point, d.points[k])  # nearer its point than the mesh it started from
    assert loc.inside


def test_a_mesh_of_another_category_is_far_from_the_space(chairs):
    space, meshes, G, _ = chairs
    s = generate_family("airplane", 1, 3)[0]
    loc = space.locate(from_arrays(s.vertices, s.faces, name="plane"), G)
    assert not loc.inside and loc.ratio > 3
    assert loc.projection_fit is not None and loc.projection_fit > 0
