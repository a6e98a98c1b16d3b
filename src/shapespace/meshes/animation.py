"""Animated meshes as one glTF 2.0 binary (GLB) file that any glTF viewer plays.

A walk shows, frame after frame, one deformed mesh, or two fading into each other around a
switch. The frames that show one landmark's mesh in a row (a *run*) are one glTF mesh with
morph targets: its first frame is the base, every later frame a target (its offsets from the
base), and a weights animation turns each target on at its frame, linearly in between, so
Blender imports a run as one object with shape keys and three.js plays it with its
AnimationMixer. A node is shown only while its run is (a STEP scale channel: 1 inside, 0
outside). A cross-fade's opacity is a material's base-colour alpha (``alphaMode`` BLEND): the
frames of a run drawn at an opacity below 1 are extra nodes of the same run, one per opacity,
sharing its vertex and target data (glTF cannot animate a material's alpha without an
extension most readers lack), so a walk without cross-fades is exactly one object per run.

Shapes: V vertices, F faces of a mesh; a frame is a list of layers (vertices (V, 3), run key,
opacity).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Hashable, Sequence

import numpy as np

from shapespace.meshes.mesh import vertex_normals

#: one mesh shown in a frame: (vertices (V, 3), key of its run, opacity in (0, 1])
AnimationLayer = tuple[np.ndarray, Hashable, float]

_FLOAT, _UINT = 5126, 5125  # glTF component types
_ARRAY, _ELEMENTS = 34962, 34963  # buffer view targets


class _Buffer:
    """The GLB's binary chunk, its buffer views and accessors."""

    def __init__(self):
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, component: int, kind: str, target: int | None = None,
            bounds: bool = False) -> int:
        data = np.ascontiguousarray(array).tobytes()
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = (-len(data)) % 4
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        acc = {"bufferView": len(self.views) - 1, "componentType": component,
               "count": int(array.shape[0]), "type": kind}
        if bounds:
            a = array.reshape(len(array), -1)
            acc["min"], acc["max"] = a.min(0).tolist(), a.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _visibility(shown: Sequence[bool], times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """STEP keys (K,) and scales (K, 3) of a node shown at the frames where ``shown`` is True;
    frame t lasts from times[t] to times[t + 1], and the last frame stays after the end (a last
    key at the end time makes every node's track, so the clip, last the whole walk)."""
    keys, vals, prev = [], [], None
    for t, on in enumerate(shown):
        if on != prev:
            keys.append(times[t])
            vals.append([1.0, 1.0, 1.0] if on else [0.0, 0.0, 0.0])
            prev = on
    keys.append(times[len(shown)])
    vals.append(vals[-1])
    return np.asarray(keys, dtype=np.float32), np.asarray(vals, dtype=np.float32)


def _glb(doc: dict, buf: _Buffer) -> bytes:
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * ((-len(js)) % 4)
    binary = b"".join(buf.chunks)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<III", 0x46546C67, 2, total) + struct.pack("<II", len(js), 0x4E4F534A) + js
            + struct.pack("<II", len(binary), 0x004E4942) + binary)


def morph_glb(frames: Sequence[Sequence[AnimationLayer]], faces: dict[Hashable, np.ndarray], fps: float = 30.0,
              color: Sequence[float] = (0.75, 0.78, 0.85), names: dict[Hashable, str] | None = None,
              runs: Sequence[Hashable] | None = None, numbers: Sequence[int] | None = None) -> bytes:
    """The GLB bytes of an animation of ``len(frames)`` frames at ``fps``: frame t shows its
    layers (vertices (V, 3) float, run key, opacity). ``faces`` (F, 3) per run key, or per
    landmark with ``runs`` giving each run key's landmark (``runs[key]``: a key into ``faces``
    and ``names``); ``names``: the node name prefix of each landmark (default: the key).

    Each run becomes one mesh with ``n - 1`` morph targets for its ``n`` frames (see the module
    docstring); its mesh's ``extras.targetNames`` name them ``frame_XXXX``, XXXX the frame's entry
    in ``numbers`` (its number in the walk when only every k-th is animated; default: t)."""
    if not frames or any(not layers for layers in frames):
        raise ValueError("every frame needs at least one mesh")
    landmark_of = (lambda k: runs[k]) if runs is not None else (lambda k: k)
    buf = _Buffer()
    index_of: dict[Hashable, int] = {}
    times = np.arange(len(frames) + 1, dtype=np.float32) / float(fps)
    # each run's frames, in time order: (frame index, vertices, opacity)
    order: list[Hashable] = []
    seen: dict[Hashable, list[tuple[int, np.ndarray, float]]] = {}
    for t, layers in enumerate(frames):
        for v, key, opacity in layers:
            if key not in seen:
                seen[key] = []
                order.append(key)
            seen[key].append((t, np.asarray(v, dtype=np.float64).reshape(-1, 3), min(max(float(opacity), 0.0), 1.0)))
    materials: list[dict] = []
    material_of: dict[int, int] = {}

    def material(alpha: int) -> int:
        if alpha not in material_of:
            material_of[alpha] = len(materials)
            m = {"pbrMetallicRoughness": {"baseColorFactor": [*map(float, color), alpha / 255],
                                          "metallicFactor": 0.0, "roughnessFactor": 0.8},
                 "doubleSided": True}
            if alpha < 255:
                m["alphaMode"] = "BLEND"
            materials.append(m)
        return material_of[alpha]

    nodes, meshes, channels, samplers = [], [], [], []
    for r, key in enumerate(order):
        lm = landmark_of(key)
        if lm not in index_of:
            index_of[lm] = buf.add(np.asarray(faces[lm], dtype=np.uint32).reshape(-1), _UINT, "SCALAR", _ELEMENTS)
        f = np.asarray(faces[lm], dtype=np.int64)
        run = seen[key]
        base_v = run[0][1]
        base_n = vertex_normals(base_v, f)
        attributes = {"POSITION": buf.add(base_v.astype(np.float32), _FLOAT, "VEC3", _ARRAY, bounds=True),
                      "NORMAL": buf.add(base_n.astype(np.float32), _FLOAT, "VEC3", _ARRAY)}
        targets = []
        for _, v, _ in run[1:]:
            # glTF requires min/max on a POSITION target accessor
            targets.append({"POSITION": buf.add((v - base_v).astype(np.float32), _FLOAT, "VEC3", _ARRAY, bounds=True),
                            "NORMAL": buf.add((vertex_normals(v, f) - base_n).astype(np.float32), _FLOAT, "VEC3", _ARRAY)})
        weights_sampler = None
        if targets and len(frames) > 1:
            n_t = len(targets)
            w = np.zeros((len(run), n_t), dtype=np.float32)
            w[np.arange(1, len(run)), np.arange(n_t)] = 1.0  # frame j of the run: target j - 1 fully on
            inp = buf.add(np.asarray([times[t] for t, _, _ in run], dtype=np.float32), _FLOAT, "SCALAR", bounds=True)
            samplers.append({"input": inp, "output": buf.add(w.reshape(-1), _FLOAT, "SCALAR"), "interpolation": "LINEAR"})
            weights_sampler = len(samplers) - 1
        prefix = f"{(names or {}).get(lm, lm)}_run{r:02d}"
        # one node per opacity the run is drawn at: the opaque frames first
        alphas = sorted({int(round(255 * a)) for _, _, a in run}, reverse=True)
        for k, alpha in enumerate(alphas):
            at = {t for t, _, a in run if int(round(255 * a)) == alpha}
            prim = {"attributes": attributes, "indices": index_of[lm], "material": material(alpha)}
            mesh = {"name": prefix, "primitives": [prim]}
            if targets:
                prim["targets"] = targets
                mesh["weights"] = [0.0] * len(targets)
                mesh["extras"] = {"targetNames": [f"frame_{(numbers[t] if numbers else t):04d}" for t, _, _ in run[1:]]}
            node = len(nodes)
            nodes.append({"name": prefix if alpha == 255 else f"{prefix}_fade{k:02d}", "mesh": len(meshes),
                          # hidden outside its frames; a viewer without animation shows the first frame
                          "scale": [1.0, 1.0, 1.0] if 0 in at else [0.0, 0.0, 0.0]})
            meshes.append(mesh)
            if len(frames) > 1:
                keys, vals = _visibility([t in at for t in range(len(frames))], times)
                samplers.append({"input": buf.add(keys, _FLOAT, "SCALAR", bounds=True),
                                 "output": buf.add(vals, _FLOAT, "VEC3"), "interpolation": "STEP"})
                channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": "scale"}})
                if weights_sampler is not None:
                    channels.append({"sampler": weights_sampler, "target": {"node": node, "path": "weights"}})
    doc = {"asset": {"version": "2.0", "generator": "shapespace"}, "scene": 0,
           "scenes": [{"nodes": list(range(len(nodes)))}], "nodes": nodes, "meshes": meshes,
           "materials": materials, "accessors": buf.accessors, "bufferViews": buf.views,
           "buffers": [{"byteLength": buf.size}]}
    if channels:
        doc["animations"] = [{"name": "walk", "channels": channels, "samplers": samplers}]
    return _glb(doc, buf)


def read_glb_json(blob: bytes) -> dict:
    """The JSON chunk of GLB bytes (for checks and tests)."""
    magic, version, total = struct.unpack_from("<III", blob, 0)
    if magic != 0x46546C67 or version != 2 or total != len(blob):
        raise ValueError("not a glTF 2.0 binary")
    n, kind = struct.unpack_from("<II", blob, 12)
    if kind != 0x4E4F534A:
        raise ValueError("the first GLB chunk is not JSON")
    return json.loads(blob[20:20 + n])


__all__ = ["AnimationLayer", "morph_glb", "read_glb_json"]
