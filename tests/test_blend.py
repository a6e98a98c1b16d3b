"""Switches without a pop (deform.paths blend windows, space.export, meshes.animation), on real chairs."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from shapespace.deform import FlowConfig, blend_layers, walk_clouds
from shapespace.geometry import chamfer_distance, sample_surface
from shapespace.meshes import load_mesh
from shapespace.meshes.animation import morph_glb, read_glb_json
from shapespace.render import fit_camera
from shapespace.space.export import render_layers

CHAIRS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "chairs"
pytestmark = pytest.mark.skipif(not CHAIRS.is_dir(), reason=f"the real chairs are not here ({CHAIRS})")

FLOW = FlowConfig(centers=128)
T, SWITCH = 40, 20  # frames 0..T; landmark 0 shown before SWITCH, landmark 1 from it on


@pytest.fixture(scope="module")
def chairs():
    """Two real chairs with thin legs (ChairNoArms1: 738 vertices; ChairNoArms2: 753)."""
    return [load_mesh(CHAIRS / f"ChairNoArms{i}.obj", forward="+x") for i in (1, 2)]


@pytest.fixture(scope="module")
def clouds(chairs):
    """(T+1, 512, 3) corresponding clouds: samples of the first chair under a growing twist."""
    s = sample_surface(chairs[0].vertices, chairs[0].faces, 512, seed=0)
    out = []
    for t in np.linspace(0, 1, T + 1):
        x, y, z = s.T
        a = 0.6 * t * y
        out.append(np.stack([x * np.cos(a) - z * np.sin(a), y, x * np.sin(a) + z * np.cos(a)], 1))
    return torch.tensor(np.stack(out), dtype=torch.float32)


def walk(chairs, clouds, blend):
    nearest = np.r_[np.zeros(SWITCH, int), np.ones(T + 1 - SWITCH, int)]

    def lead(k, s):  # from the walk's start to frame s: each landmark starts as itself
        return torch.stack([clouds[0] + (clouds[s] - clouds[0]) * u for u in np.linspace(0, 1, 11)])

    return walk_clouds(chairs, clouds, nearest, lead, FLOW, blend=blend)


def test_blend_window_cross_fades_between_the_two_meshes(chairs, clouds):
    plain, blended = walk(chairs, clouds, 0), walk(chairs, clouds, 8)
    assert [(s.landmark, s.start, s.stop) for s in blended] == [(s.landmark, s.start, s.stop) for s in plain]
    assert plain[0].fade_out is None and plain[1].fade_in is None
    assert len(blended[0].fade_out) == 4 and len(blended[1].fade_in) == 4
    layers = blend_layers(blended)
    assert len(layers) == T + 1
    for t, ls in enumerate(layers):
        assert sum(a for _, _, a in ls) == pytest.approx(1.0)
        assert len(ls) == (2 if SWITCH - 4 <= t < SWITCH + 4 else 1), t
    incoming = [ls[1][2] for ls in layers[SWITCH - 4:SWITCH + 4]]
    assert np.all(np.diff(incoming) > 0) and incoming[0] > 0 and incoming[-1] < 1
    # the outgoing mesh is the same walk until the switch, and keeps following the flow after it
    for t in range(SWITCH):
        np.testing.assert_allclose(blended[0].frames[t].numpy(), plain[0].frames[t].numpy(), atol=1e-4)
    last, nxt = blended[0].frames[-1], blended[0].fade_out[0]
    step = (blended[0].frames[-1] - blended[0].frames[-2]).norm(dim=1).mean()
    assert (nxt - last).norm(dim=1).mean() < 3 * step + 1e-6
    pop = chamfer_distance(plain[1].frames[0], plain[0].frames[-1], squared=False, reduction="mean")
    assert pop > 10 * step  # what the blend spreads out: the two chairs differ far more than a step


def test_blend_lowers_the_image_jump_at_the_switch(chairs, clouds):
    cam = fit_camera(np.concatenate([m.vertices for m in chairs]))

    def jumps(segs):
        layers = blend_layers(segs)
        imgs = [render_layers(chairs, segs, layers[t], cam, (96, 96)).astype(float) / 255
                for t in range(SWITCH - 6, SWITCH + 6)]
        return [np.abs(a - b).mean() for a, b in zip(imgs[:-1], imgs[1:])]

    plain, blended = jumps(walk(chairs, clouds, 0)), jumps(walk(chairs, clouds, 8))
    assert max(plain) == plain[5]  # the pop: from frame SWITCH-1 to SWITCH
    assert max(blended) < 0.4 * max(plain), (max(blended), max(plain))


def test_animated_glb_carries_the_blend(chairs, clouds):
    segs = walk(chairs, clouds, 8)
    layers = blend_layers(segs)
    frames = [[(v.numpy(), i, a) for i, v, a in ls] for ls in layers]
    blob = morph_glb(frames, {k: chairs[k].faces for k in (0, 1)}, fps=30, runs=[s.landmark for s in segs])
    doc = read_glb_json(blob)
    # one node per run and opacity: the opaque frames of each segment, then one per fade level
    alphas = {i: {round(255 * a) for ls in layers for j, _, a in ls if j == i} for i in range(len(segs))}
    assert len(doc["nodes"]) == len(doc["meshes"]) == sum(len(a) for a in alphas.values())
    # faces stored once per landmark; a run's nodes share its positions and morph targets
    assert len({m["primitives"][0]["indices"] for m in doc["meshes"]}) == 2
    assert len({m["primitives"][0]["attributes"]["POSITION"] for m in doc["meshes"]}) == len(segs)
    for i, s in enumerate(segs):
        n_frames = sum(1 for ls in layers for j, _, _ in ls if j == i)
        mesh = next(m for m in doc["meshes"] if m["name"].endswith(f"_run{i:02d}"))
        assert len(mesh["primitives"][0]["targets"]) == n_frames - 1
    mats = doc["materials"]
    opacity = sorted({m["pbrMetallicRoughness"]["baseColorFactor"][3] for m in mats})
    assert opacity[-1] == 1.0 and len(opacity) > 4
    assert all(m.get("alphaMode") == "BLEND" for m in mats if m["pbrMetallicRoughness"]["baseColorFactor"][3] < 1)
    anim = doc["animations"][0]
    paths = [c["target"]["path"] for c in anim["channels"]]
    assert paths.count("scale") == len(doc["nodes"]) and paths.count("weights") == len(doc["nodes"])
    interp = {c["target"]["path"]: anim["samplers"][c["sampler"]]["interpolation"] for c in anim["channels"]}
    assert interp == {"scale": "STEP", "weights": "LINEAR"}
    # only the first frame is visible without the animation
    assert sum(n["scale"] == [1.0, 1.0, 1.0] for n in doc["nodes"]) == len(layers[0])
    # another reader sees every node's mesh with its vertices
    scene = trimesh.load(io.BytesIO(blob), file_type="glb")
    assert len(scene.geometry) == len(doc["nodes"])
    counts = sorted({len(g.vertices) for g in scene.geometry.values()})
    assert counts == sorted({len(chairs[0].vertices), len(chairs[1].vertices)})

