"""What a stage may keep of the space it replaces: the one way the stages of ``space.build``
reuse stored work when landmarks are added or removed (``space.update``).

A :class:`Prior` is the space before the change (its ``SpaceDir``) and, for every landmark
after it, its index before (-1: added; kept landmarks come first, in their old order). From it
each stage finds what is still valid:

  stage       keeps                                        (method)
  projection  the kept landmarks' latents                  ``kept`` / ``added``
  embedding   the kept landmarks' positions                ``positions``
  geodesics   every edge whose two ends stay an edge       ``edge_reuse``
  switch      the same edges' switch points and remapping  ``edge_reuse``
  fem         the nominal element area (kept facets mesh   ``element_area``
              bit for bit as before)
  phi         nodal latents of the facets whose corners    ``kept_facets``, ``node_match``
              all stay (the others are solved alone)
  cache       clouds of nodes with the same place and      ``node_match``, ``element_match``
              latent, energy densities of kept elements

(The MLP Phi is one network over the whole space: with it every facet is solved again.)

Shapes: n landmarks after the change, E edges, T facets, V FEM nodes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from shapespace.mapping.fem import FEMConfig, FEMesh, element_area
from shapespace.space.storage.directory import SpaceDir


@dataclass(eq=False)
class Prior:
    """The space before a change (``directory``) and each landmark's index in it (``origin``
    (n,), -1: added; increasing where >= 0, the added ones last)."""

    directory: SpaceDir
    origin: np.ndarray

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, dtype=np.int64)
        kept = self.origin[self.origin >= 0]
        if np.any(np.diff(kept) <= 0) or np.any(self.origin[len(kept):] >= 0):
            raise ValueError("Prior: kept landmarks first, in their old order, then the added ones")
        self._arrays: dict[str, dict[str, np.ndarray]] = {}

    def arrays(self, stage: str) -> dict[str, np.ndarray]:
        """The arrays the space before stored for ``stage`` (read once)."""
        if stage not in self._arrays:
            self._arrays[stage] = self.directory.arrays(stage)
        return self._arrays[stage]

    @property
    def kept(self) -> np.ndarray:
        """(k,) new indices of the kept landmarks (0..k-1)."""
        return np.flatnonzero(self.origin >= 0)

    @property
    def added(self) -> np.ndarray:
        """(m,) new indices of the added landmarks (the last m)."""
        return np.flatnonzero(self.origin < 0)

    @functools.cached_property
    def _new_of_old(self) -> dict[int, int]:
        return {int(o): i for i, o in enumerate(self.origin) if o >= 0}

    def positions(self) -> np.ndarray:
        """(k, 2) the kept landmarks' positions before."""
        return self.arrays("embedding")["positions"][self.origin[self.kept]]

    def edge_reuse(self, edges: np.ndarray) -> np.ndarray:
        """(E,) each edge's index among the old geodesics' edges, -1 where it is new."""
        m = self._new_of_old
        old = {(m[int(a)], m[int(b)]): k for k, (a, b) in enumerate(self.arrays("geodesics")["edges"])
               if int(a) in m and int(b) in m}
        return np.array([old.get((int(i), int(j)), -1) for i, j in edges], dtype=np.int64)

    def element_area(self, config: FEMConfig) -> float:
        """The nominal FEM element area the space was meshed at (spaces that did not store it:
        the area ``config`` gives its facets)."""
        f = self.arrays("fem")
        if "element_area" in f:
            return float(f["element_area"])
        e = self.arrays("embedding")
        return element_area(e["positions"], e["triangles"], config)

    def old_fem(self) -> FEMesh:
        return FEMesh.from_arrays(self.arrays("fem"))

    def node_match(self, fem: FEMesh) -> np.ndarray:
        """(V,) each node of ``fem``'s index among the old FEM's nodes at exactly the same
        place, -1 where there is none."""
        old = {p.tobytes(): i for i, p in enumerate(np.ascontiguousarray(self.old_fem().nodes, dtype=np.float64))}
        return np.array([old.get(p.tobytes(), -1) for p in np.ascontiguousarray(fem.nodes, dtype=np.float64)],
                        dtype=np.int64)

    def kept_facets(self, triangles: np.ndarray, fem: FEMesh, match: np.ndarray) -> np.ndarray:
        """(T,) each facet's index among the old facets where its three corners are the same
        landmarks and its nodes all kept their places (``match``), -1 where it must be solved."""
        m = self._new_of_old
        old = {frozenset(m.get(int(v), -1 - k) for k, v in enumerate(t)): f
               for f, t in enumerate(self.arrays("embedding")["triangles"])}
        of = np.array([old.get(frozenset(int(v) for v in t), -1) for t in triangles], dtype=np.int64)
        for f in np.flatnonzero(of >= 0):  # a kept facet whose nodes moved (cannot happen) is solved again
            if (match[np.unique(fem.elements[fem.facet == f])] < 0).any():
                of[f] = -1
        return of

    def element_match(self, fem: FEMesh, elements: np.ndarray, match: np.ndarray) -> np.ndarray:
        """(len(elements),) each of ``elements``' index among the old FEM's elements with the
        same (matched) nodes, -1 where there is none."""
        key = {tuple(sorted(t)): k for k, t in enumerate(self.old_fem().elements.tolist())}
        return np.array([key.get(tuple(sorted(match[fem.elements[e]].tolist())), -1) for e in elements],
                        dtype=np.int64)


def merge_rows(reuse: np.ndarray, old: dict[str, np.ndarray], new: dict[str, np.ndarray] | None,
               keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Per-row arrays (E, ...): row i is ``old[k][reuse[i]]`` where ``reuse[i]`` >= 0, else the
    next row of ``new[k]`` (the rows computed, in order; None when none were)."""
    fresh, kept = np.flatnonzero(reuse < 0), reuse >= 0
    out = {}
    for k in keys:
        a = np.empty((len(reuse),) + old[k].shape[1:], dtype=old[k].dtype)
        a[kept] = old[k][reuse[kept]]
        if len(fresh):
            a[fresh] = new[k]
        out[k] = a
    return out


__all__ = ["Prior", "merge_rows"]
