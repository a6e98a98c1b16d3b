"""The folder of a baked space (``space.bake``): what the static web page and the Blender file
read, written by ``write_bake`` and checked by ``read_bake``.

Shapes: n landmarks; for landmark k: N_k vertices of its file's mesh (``landmarks/K.glb``), m_k
modes (mode 0 is the mean displacement), a grid of (ny_k, nx_k) nodes.

The folder (``write_bake``)::

    space.json            the manifest below
    map.png               the space's map (``render.space_map``), drawn over ``map_bounds``
    thumbs/K.png          landmark K's thumbnail
    landmarks/K.glb       landmark K's mesh at its own place, in its file's frame (y up, as glTF
                          has it): one node with the identity transform per part of the file, its
                          materials, UVs and textures where the file had them, and its m_k modes as
                          morph targets (float32, named "mode_0" ... in the mesh's
                          extras.targetNames; mode 0 is the mean displacement)
    landmarks/K.bin       landmark K's coefficients (float32, little-endian, offsets in space.json)

``space.json``::

    {"format": "shapespace-bake", "version": 1, "space": NAME,
     "names": [n names], "positions": [[x, y] x n], "edges": [[i, j] ...], "triangles": [[i, j, k] ...],
     "hull": [[x, y] ...] (the space's outline, counter-clockwise), "diameter": D,
     "band": B (half-width of the baked blend band, a fraction of D: the largest blend a viewer offers),
     "map": "map.png", "map_bounds": [[xmin, ymin], [xmax, ymax]] (the 2D rectangle map.png shows),
     "budget": {"median": ..., "p99": ..., "max": ...},
     "error": {"median": ..., "p99": ..., "max": ..., "points": P}
              (vertex error against Space.mesh_at at P points that are not samples, as fractions of
              each mesh's bounding-box diagonal),
     "landmarks": [{
        "name": NAME, "glb": "landmarks/K.glb", "data": "landmarks/K.bin", "thumb": "thumbs/K.png",
        "vertices": N_k (of the GLB, all its parts), "modes": m_k,
        "grid": {"origin": [x0, y0], "step": h, "shape": [ny, nx], "offset": BYTES},
        "edges": [{"to": J, "samples": S, "offset": BYTES}, ...],
        "map": {"offset": BYTES, "count": N_k}, "normalization": {"rotation", "scale", "offset"}}, ...]}

``landmarks/K.bin``: ``grid`` float32 (ny, nx, m_k) at its offset, the weights of the modes at
node (r, c), whose point is ``origin + (c * h, r * h)``; per edge float32 (S, m_k) at its offset,
the weights at ``t = s / (S - 1)`` on the segment from landmark K's position to landmark J's
(shape to shape); int32 (N_k,) at the map's offset: the working-mesh vertex of each GLB vertex
(the vertices of every primitive of every mesh, in the GLB's order), so a GLB vertex i sits at
``normalization.invert(working vertex map[i])`` (the working frame: ``Space.mesh_at``'s).
Weights lie in [-1, 1] (modes are scaled so), as Blender's shape keys need.

The mesh landmark K shows at x: the GLB with its morph target weights set to the bilinear
interpolation of ``grid`` at x (x clamped to the grid). The landmark shown at x is the nearest
position (Voronoi). With a blend width b <= B (of D): where the distance d from x to the
bisector with the nearest other landmark J is below b*D, J's mesh at x shows too, with opacity
``0.5 * (1 - d / (b * D))``, and K's with one minus that (the explorer's rule).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from shapespace.errors import InputError
from shapespace.meshes.asset import _load_scene
from shapespace.meshes.gltf import encode, read_gltf, read_vec3
from shapespace.render import render_mesh, space_map
from shapespace.render.figures import MapTransform, png_bytes
from shapespace.space.bake import Bake, LandmarkBake, space_hull
from shapespace.space.space import Space
from shapespace.store.atomic import write_bytes, write_json
from shapespace.store.files import prepare_output_dir, read_json

FORMAT = "shapespace-bake"
VERSION = 1


def _file_scene(space: Space, k: int) -> trimesh.Scene:
    """Landmark k's file as a scene whose parts have the identity transform (file frame): its
    materials, UVs and textures where it had them; the working mesh in the file's frame if the
    file was not kept (STL)."""
    m = space.meshes[k]
    flat = trimesh.Scene()
    if m.asset is None:
        flat.add_geometry(trimesh.Trimesh(m.normalization.invert(m.vertices), m.faces, process=False),
                          geom_name=space.names[k])
        return flat
    scene = _load_scene(m.asset.files, m.asset.main)
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        g = scene.geometry[name]
        if isinstance(g, trimesh.Trimesh) and len(g.faces):
            g = g.copy()
            g.apply_transform(np.asarray(transform, dtype=np.float64))
            flat.add_geometry(g, geom_name=str(node))
    return flat


def landmark_glb(space: Space, k: int, lb: LandmarkBake) -> tuple[bytes, np.ndarray]:
    """(GLB bytes, vertex map (N,) int32) of landmark k: its file's scene (``_file_scene``) with
    the bake's modes as morph targets of every primitive (float32, in the file's frame) and
    weights that show the landmark's own mesh. The map gives each GLB vertex (every primitive
    of every mesh, in order) its working vertex."""
    m = space.meshes[k]
    g = read_gltf({"m.glb": _file_scene(space, k).export(file_type="glb")}, "m.glb")
    if g is None or len(g.buffers) != 1:  # trimesh writes one plain buffer
        raise InputError(space.names[k], "its mesh could not be written as a plain GLB")
    doc, binary = g.doc, g.buffers[0]
    to_file = m.normalization.rotation / m.normalization.scale  # a working displacement d -> d @ to_file
    tree = cKDTree(m.vertices)
    maps = []
    names = [f"mode_{i}" for i in range(len(lb.modes))]
    weights = [float(w) for w in lb.weights(space.positions[k][None])[0]]
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            pos = read_vec3(g, prim["attributes"]["POSITION"])
            _, idx = tree.query(m.normalization.apply(pos))
            maps.append(idx.astype(np.int32))
            targets = []
            for mode in lb.modes:
                d = (mode[idx] @ to_file).astype("<f4")
                binary += b"\0" * (-len(binary) % 4)
                doc["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": d.nbytes})
                binary += d.tobytes()
                doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5126,
                                         "count": int(len(d)), "type": "VEC3", "min": d.min(0).tolist(),
                                         "max": d.max(0).tolist()})
                targets.append({"POSITION": len(doc["accessors"]) - 1})
            prim["targets"] = targets
        mesh["weights"] = weights
        mesh.setdefault("extras", {})["targetNames"] = names
    doc["buffers"][0]["byteLength"] = len(binary)
    return encode(g, "m.glb")["m.glb"], (np.concatenate(maps) if maps else np.zeros(0, np.int32))


MAP_SIZE = 1024


def write_bake(space: Space, bake: Bake, out: str | Path, progress: bool = True) -> Path:
    """The bake's folder at ``out`` (see the module docstring); returns ``out/space.json``
    (written last: a folder without it is not a finished bake)."""
    out = prepare_output_dir(out)
    for sub in ("landmarks", "thumbs"):
        (out / sub).mkdir(exist_ok=True)
    tf = MapTransform.fit(space.positions, MAP_SIZE)
    write_bytes(out / "map.png", png_bytes(space_map(space, size=MAP_SIZE)))
    corners = tf.to_space(np.array([[0.0, MAP_SIZE], [MAP_SIZE, 0.0]]))
    records = []
    for k in tqdm(range(len(space.names)), desc="writing the bake", unit="landmark", disable=not progress, leave=False):
        lb, m = bake.landmarks[k], space.meshes[k]
        glb, vmap = landmark_glb(space, k, lb)
        write_bytes(out / "landmarks" / f"{k}.glb", glb)
        write_bytes(out / "thumbs" / f"{k}.png", png_bytes(render_mesh(m.vertices, m.faces, size=(128, 128),
                                                                       supersample=1)))
        chunks, at = [], 0

        def put(a: np.ndarray) -> int:
            nonlocal at
            off = at
            chunks.append(a.tobytes())
            at += a.nbytes
            return off

        grid = {"origin": lb.origin.tolist(), "step": lb.step, "shape": list(lb.grid.shape[:2]),
                "offset": put(lb.grid.astype("<f4"))}
        edges = [{"to": int(j), "samples": int(len(w)), "offset": put(w.astype("<f4"))} for j, w in lb.edges.items()]
        vmap_off = put(vmap.astype("<i4"))
        write_bytes(out / "landmarks" / f"{k}.bin", b"".join(chunks))
        records.append({"name": space.names[k], "glb": f"landmarks/{k}.glb", "data": f"landmarks/{k}.bin",
                        "thumb": f"thumbs/{k}.png", "vertices": int(len(vmap)), "modes": int(len(lb.modes)),
                        "grid": grid, "edges": edges, "map": {"offset": vmap_off, "count": int(len(vmap))},
                        "normalization": m.normalization.to_dict()})
    c = bake.config
    manifest = {"format": FORMAT, "version": VERSION, "space": space.path.name if space.path else "space",
                "names": list(space.names), "positions": space.positions.tolist(),
                "edges": np.asarray(space.edges).tolist(), "triangles": np.asarray(space.triangles).tolist(),
                "hull": space_hull(space).tolist(), "diameter": space.diameter, "band": c.band,
                "map": "map.png", "map_bounds": corners.tolist(),
                "budget": {"median": c.median, "p99": c.p99, "max": c.max}, "error": bake.error_summary(),
                "steps": [st / space.diameter for st in bake.steps], "seconds": round(bake.seconds, 2), "landmarks": records}
    write_json(out / "space.json", manifest)
    return out / "space.json"


def read_bake(folder: str | Path) -> dict:
    """A bake folder's manifest, checked for format and version; InputError naming it otherwise."""
    p = Path(folder) / "space.json"
    if not p.is_file():
        raise InputError(folder, "not a baked space (no space.json)")
    d = read_json(p, "bake manifest")
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise InputError(p, "not a shapespace bake")
    if d.get("version") != VERSION:
        raise InputError(p, f"bake version {d.get('version')!r}, this shapespace reads {VERSION}")
    return d


__all__ = ["FORMAT", "MAP_SIZE", "VERSION", "landmark_glb", "read_bake", "write_bake"]
