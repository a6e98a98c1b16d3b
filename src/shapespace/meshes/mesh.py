"""The working frame and the mesh type: normalizing a mesh into the frame, and back.

The working frame is y-up, -z forward, the axis-aligned bounding box centered at the origin
with its longest side of length 1 (so every shape fits in [-0.5, 0.5]^3). The transform is
kept (``Normalization``) so results can be written back in the mesh's original frame.

Shapes: V vertices, F faces.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import PurePosixPath

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from shapespace.errors import InputError

# Rotation taking a z-up frame to y-up (x stays, z -> y, y -> -z).
_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

# Rotations about y taking a (y-up) mesh's forward axis to the working frame's -z.
FORWARD_AXES = ("-z", "+z", "+x", "-x")
_FORWARD_TO_MINUS_Z = {
    "-z": np.eye(3),
    "+z": np.diag([-1.0, 1.0, -1.0]),
    "+x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
    "-x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
}


def check_axes(up: str, forward: str) -> None:
    if up not in ("y", "z"):
        raise InputError("up", f"must be 'y' or 'z', not {up!r}")
    if forward not in FORWARD_AXES:
        raise InputError("forward", f"must be one of {', '.join(FORWARD_AXES)}, not {forward!r}")


@dataclass(frozen=True)
class Normalization:
    """Similarity transform original frame -> working frame: ``x' = scale * (R @ x) - offset``.

    rotation: (3, 3) orthonormal; scale: float; offset: (3,).
    """

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    scale: float = 1.0
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) original-frame points -> (..., 3) working-frame points."""
        p = np.asarray(points, dtype=np.float64)
        return self.scale * (p @ self.rotation.T) - self.offset

    def invert(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) working-frame points -> (..., 3) original-frame points."""
        p = np.asarray(points, dtype=np.float64)
        return ((p + self.offset) / self.scale) @ self.rotation

    def to_dict(self) -> dict:
        return {
            "rotation": np.asarray(self.rotation).tolist(),
            "scale": float(self.scale),
            "offset": np.asarray(self.offset).tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Normalization":
        return cls(np.asarray(d["rotation"], float), float(d["scale"]), np.asarray(d["offset"], float))


def axes_rotation(up: str = "y", forward: str = "-z") -> np.ndarray:
    """(3, 3) the rotation taking a mesh of this up and forward axis to the working frame's axes
    (y up, -z forward): a signed permutation (each row one +-1). ValueError for other axes."""
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', not {up!r}")
    if forward not in FORWARD_AXES:
        raise ValueError(f"forward must be one of {', '.join(FORWARD_AXES)}, not {forward!r}")
    return _FORWARD_TO_MINUS_Z[forward] @ (np.eye(3) if up == "y" else _Z_UP_TO_Y_UP)


def normalization_for(vertices: np.ndarray, up: str = "y", forward: str = "-z") -> Normalization:
    """The Normalization that maps ``vertices`` (V, 3) into the working frame.

    up: ``"y"`` (no rotation) or ``"z"`` (rotate z-up to y-up).
    forward: the way the mesh faces once y is up (``"-z"``, ``"+z"``, ``"+x"``, ``"-x"``);
    it is turned about y to face -z.
    """
    rot = axes_rotation(up, forward)
    v = np.asarray(vertices, dtype=np.float64) @ rot.T
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent = float((hi - lo).max())
    if not np.isfinite(extent) or extent <= 0:
        raise ValueError("cannot normalize a mesh with zero extent")
    scale = 1.0 / extent
    offset = scale * (lo + hi) / 2.0
    return Normalization(rot, scale, offset)


def axes_of(rotation: np.ndarray) -> tuple[str, str] | None:
    """The (up, forward) a normalization's (3, 3) rotation was made from (None: neither)."""
    for up in ("y", "z"):
        for fw in FORWARD_AXES:
            rot = _FORWARD_TO_MINUS_Z[fw] @ (np.eye(3) if up == "y" else _Z_UP_TO_Y_UP)
            if np.allclose(rot, rotation, atol=1e-9):
                return up, fw
    return None


def normalize_vertices(vertices: np.ndarray, up: str = "y",
                       forward: str = "-z") -> tuple[np.ndarray, Normalization]:
    """Normalize (V, 3) vertices into the working frame; returns (V', normalization)."""
    norm = normalization_for(vertices, up, forward)
    return norm.apply(vertices), norm


# --------------------------------------------------------------------------------------------
# Loading real meshes
# --------------------------------------------------------------------------------------------


@dataclass
class Asset:
    """A mesh file as made: ``files`` maps names to bytes, ``main`` (the mesh file) first, then the
    files it refers to by relative name; ``vertex_map`` (N,) int64 gives the working vertex of
    each of the file's vertices (-1: none, e.g. a vertex no face uses; it stays where it was)."""

    main: str
    files: dict[str, bytes]
    vertex_map: np.ndarray

    @property
    def suffix(self) -> str:
        return PurePosixPath(self.main).suffix.lower()

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertex_map))


@dataclass
class Mesh:
    """A triangle mesh in the working frame (see the module docstring).

    vertices: (V, 3) float64, working frame; faces: (F, 3) int64 indices into ``vertices``.
    name: file stem (or the name given to ``from_arrays``); source: the path it came from,
    ``""`` if built in memory; normalization: original frame -> working frame; asset: the file
    as made (UVs, materials, vertex order; read and written by ``meshes.asset``), None for
    arrays or STL.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"
    source: str = ""
    normalization: Normalization = field(default_factory=Normalization)
    asset: Asset | None = field(default=None, repr=False, compare=False)

    def original_vertices(self) -> np.ndarray:
        """(V, 3) vertices back in the frame (axes and units) of the file they came from."""
        return self.normalization.invert(self.vertices)

    @property
    def n_parts(self) -> int:
        """Number of connected components (vertices joined by face edges)."""
        return _count_components(len(self.vertices), self.faces)

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertices))

    @property
    def n_faces(self) -> int:
        return int(len(self.faces))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (V, 3) of (V, 3) vertices and (F, 3) faces, unit length
    (0 for a vertex no face with area uses)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for c in range(3):
        np.add.at(n, f[:, c], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def _count_components(n_vertices: int, faces: np.ndarray) -> int:

    if n_vertices == 0:
        return 0
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    rows = f.ravel()
    cols = f[:, [1, 2, 0]].ravel()
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_vertices,) * 2)
    n, _ = connected_components(graph, directed=False)
    return int(n)
