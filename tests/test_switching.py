"""Switch points: the least-jump t in [0.35, 0.65], and the remapping that puts it at 0.5."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shapespace.deform import FlowConfig, advect, walk_latent_path
from shapespace.deform.paths import path_clouds
from shapespace.deform.switching import SwitchConfig, remap_polyline, switch_point
from shapespace.generators import load_generator
from shapespace.geometry import chamfer_distance, sample_surface
from shapespace.landmarks.geodesics import linear_path
from shapespace.meshes import from_arrays
from shapespace.shapes import generate


@pytest.fixture(scope="module")
def two_chairs():
    """The shipped chair generator, two held-out chairs and their encoder latents (2, 128)."""
    G = load_generator("chair")
    shapes = [generate("chair", 5_000_000), generate("chair", 5_000_003)]
    meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in shapes]
    pts = torch.stack([torch.from_numpy(sample_surface(m.vertices, m.faces, 2048, seed=0)).float() for m in meshes])
    with torch.no_grad():
        z = G.encoder(pts)[0]
    return G, meshes, z


def test_remap_puts_the_switch_point_at_the_middle():
    line = torch.linspace(0, 1, 9)[:, None]  # a 1-d latent polyline from 0 to 1
    r = remap_polyline(line, 0.4)
    assert r.shape == line.shape
    torch.testing.assert_close(r[[0, 4, 8], 0], torch.tensor([0.0, 0.4, 1.0]))
    assert (r[1:, 0] > r[:-1, 0]).all()  # still monotone: the same curve, reparametrised
    torch.testing.assert_close(remap_polyline(line, 0.5), line)


def test_switch_point_between_two_chairs(two_chairs):
    G, meshes, z = two_chairs
    nodes = linear_path(z[:1], z[1:], 5)[0]
    cfg = SwitchConfig(steps=30, samples=1024)
    sp = switch_point(meshes[0], meshes[1], nodes, G, cfg, FlowConfig(centers=128, group=3))
    assert 0.35 <= sp.t_star <= 0.65
    assert sp.d_star <= sp.d_half + 1e-12 and sp.d_star == sp.d.min()
    assert len(sp.t) == len(sp.d) == 9  # t = 11/30 .. 19/30
    # the two deforming meshes are closer to each other in the middle than the meshes are
    a = torch.tensor(sample_surface(meshes[0].vertices, meshes[0].faces, 1024, seed=0)).float()
    b = torch.tensor(sample_surface(meshes[1].vertices, meshes[1].faces, 1024, seed=1)).float()
    assert sp.d_star < chamfer_distance(a, b).item()


@pytest.mark.parametrize("steps,group", [(30, 3), (31, 4), (24, 1)])
def test_switch_point_flows_only_as_far_as_the_range_and_finds_the_same_curve(two_chairs, steps, group):
    """Each mesh flows to the end of the search range, not along the whole edge: the Chamfer
    curve is the one of the whole edge's flows (step groups that straddle the range's end included)."""
    G, meshes, z = two_chairs
    nodes = linear_path(z[:1], z[1:], 5)[0]
    cfg, flow = SwitchConfig(steps=steps, samples=512), FlowConfig(centers=96, group=group)
    sp = switch_point(meshes[0], meshes[1], nodes, G, cfg, flow)
    clouds = path_clouds(G, nodes, steps)
    pi = sample_surface(meshes[0].vertices, meshes[0].faces, 512, seed=0)
    pj = sample_surface(meshes[1].vertices, meshes[1].faces, 512, seed=1)
    fwd = advect(pi, clouds, flow).float()
    bwd = advect(pj, clouds.flip(0), flow).float().flip(0)
    ks = np.round(sp.t * steps).astype(int)
    np.testing.assert_allclose(sp.d, chamfer_distance(fwd[ks], bwd[ks]).numpy(), rtol=1e-5)
    T = steps
    half = chamfer_distance(fwd[T // 2], bwd[T // 2]).item() if T % 2 == 0 else float(np.interp(0.5, ks / T, sp.d))
    assert sp.d_half == pytest.approx(half, rel=1e-5)


def test_walk_switches_meshes_once_and_continues_smoothly(two_chairs):
    G, meshes, z = two_chairs
    path = linear_path(z[:1], z[1:], 41)[0]
    segs = walk_latent_path(meshes, z, path, G, FlowConfig(centers=128, group=2), lead_in=20)
    assert [s.landmark for s in segs] == [0, 1]  # A's mesh, then B's: one switch
    assert segs[0].start == 0 and segs[0].stop == segs[1].start and segs[1].stop == 41
    assert all(s.frames.shape == (s.stop - s.start, len(meshes[s.landmark].vertices), 3) for s in segs)
    np.testing.assert_allclose(segs[0].frames[0].numpy(), meshes[0].vertices, atol=1e-5)  # A at its landmark
    np.testing.assert_allclose(segs[1].frames[-1].numpy(), meshes[1].vertices, atol=5e-3)  # B back home (the flow is nearly reversible)

    def cd(v, m):
        p = torch.tensor(sample_surface(v, m.faces, 2048, seed=0)).float()
        return p

    # across the switch the shape jumps less than between the two rest meshes
    last_a = cd(segs[0].frames[-1].numpy(), meshes[0])
    first_b = cd(segs[1].frames[0].numpy(), meshes[1])
    rest = chamfer_distance(cd(meshes[0].vertices, meshes[0]), cd(meshes[1].vertices, meshes[1])).item()
    assert chamfer_distance(last_a, first_b).item() < rest
