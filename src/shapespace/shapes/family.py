"""Shape families: seeded generation, whole families, and export to OBJ + meta.json."""

from __future__ import annotations

import dataclasses
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shapespace.errors import InputError
from shapespace.meshes import normalize_vertices
from shapespace.shapes.primitives import concat
from shapespace.store.atomic import atomic_open, write_json

from . import airplane, chair, table

CATEGORIES: tuple[str, ...] = ("chair", "table", "airplane")

_BUILDERS = {
    "chair": (chair.sample_params, chair.build_labeled),
    "table": (table.sample_params, table.build_labeled),
    "airplane": (airplane.sample_params, airplane.build_labeled),
}

#: per category, the names of the semantic part labels in ``ProceduralShape.face_labels``
PART_LABELS: dict[str, tuple[str, ...]] = {
    "chair": chair.PART_LABELS, "table": table.PART_LABELS, "airplane": airplane.PART_LABELS,
}


@dataclass
class ProceduralShape:
    """One generated shape.

    vertices (V, 3) float64 in the working frame (y up, -z forward, bounding box centered at the
    origin, longest side 1); faces (F, 3) int64; params: JSON-serialisable style choices and
    continuous parameters; n_parts: number of primitive parts (= connected components);
    face_labels: (F,) int64 semantic part of each face, an index into PART_LABELS[category].
    """

    vertices: np.ndarray
    faces: np.ndarray
    category: str
    seed: int
    params: dict
    n_parts: int
    name: str
    face_labels: np.ndarray | None = None


def _check_category(category: object) -> str:
    if category not in CATEGORIES:
        raise InputError("category", f"unknown category {category!r} (choose from {', '.join(CATEGORIES)})")
    return str(category)


def _check_int(value: object, what: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(what, f"must be an integer, not {value!r}")
    if value < minimum:
        raise InputError(what, f"must be at least {minimum}, not {value}")
    return int(value)


def _jsonable(obj: object) -> object:
    """Params dataclass fields -> plain JSON types (numpy scalars/arrays included)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    return obj


def generate(category: str, seed: int) -> ProceduralShape:
    """The shape of ``category`` for ``seed`` (a non-negative int); same seed -> identical mesh."""
    category = _check_category(category)
    seed = _check_int(seed, "seed", 0)
    sample, build = _BUILDERS[category]
    params = sample(np.random.default_rng(seed))
    parts, labels = build(params)
    v, f = concat(parts)
    face_labels = np.repeat(np.asarray(labels, dtype=np.int64), [len(pf) for _, pf in parts])
    v, _ = normalize_vertices(v)
    return ProceduralShape(
        vertices=v,
        faces=f,
        category=category,
        seed=seed,
        params=_jsonable(dataclasses.asdict(params)),
        n_parts=len(parts),
        name=f"{category}_{seed:04d}",
        face_labels=face_labels,
    )


def family_seed(seed: int, k: int) -> int:
    """The seed of shape k of the family with ``seed``: a 32-bit value mixed from (seed, k)."""
    return int(np.random.SeedSequence(entropy=int(seed), spawn_key=(int(k),)).generate_state(1)[0])


def generate_family(category: str, n: int, seed: int = 0) -> list[ProceduralShape]:
    """n shapes; shape k uses the seed ``family_seed(seed, k)`` and is named ``<category>_<k:04d>``."""
    category = _check_category(category)
    n = _check_int(n, "n", 1)
    seed = _check_int(seed, "seed", 0)
    shapes = []
    for k in range(n):
        s = generate(category, family_seed(seed, k))
        s.name = f"{category}_{k:04d}"
        shapes.append(s)
    return shapes


def obj_text(vertices: np.ndarray, faces: np.ndarray) -> str:
    """Wavefront OBJ text with plain ``v`` / ``f`` lines for (V, 3) vertices and (F, 3) faces."""
    buf = io.StringIO()
    np.savetxt(buf, np.asarray(vertices, dtype=np.float64), fmt="v %.6f %.6f %.6f")
    np.savetxt(buf, np.asarray(faces, dtype=np.int64) + 1, fmt="f %d %d %d")
    return buf.getvalue()


def export_family(category: str, n: int, seed: int, out_dir) -> list[Path]:
    """Write ``out_dir/<name>.obj`` for each of the family's n shapes and ``out_dir/meta.json``.

    meta.json: {"category", "seed", "n", "shapes": [{"name", "file", "seed", "n_parts",
    "n_vertices", "n_faces", "params"}]}. Every file is written atomically. Returns the OBJ paths.
    """
    shapes = generate_family(category, n, seed)
    out = Path(out_dir)
    paths, entries = [], []
    for s in shapes:
        path = out / f"{s.name}.obj"
        with atomic_open(path, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(f"# shapespace procedural {s.category}, seed {s.seed}, {s.n_parts} parts\n")
            fh.write(obj_text(s.vertices, s.faces))
        paths.append(path)
        entries.append(
            {
                "name": s.name,
                "file": path.name,
                "seed": s.seed,
                "n_parts": s.n_parts,
                "n_vertices": int(len(s.vertices)),
                "n_faces": int(len(s.faces)),
                "params": s.params,
            }
        )
    write_json(out / "meta.json", {"category": category, "seed": int(seed), "n": int(n), "shapes": entries})
    return paths
