import json

import numpy as np
import pytest
import torch

from conftest import tiny_space_config
from shapespace.cli import main
from shapespace.evaluation import EvalConfig, evaluate, mesh_cloud
from shapespace.evaluation.classifier import features, frechet_distance, load_classifier
from shapespace.generators import load_generator
from shapespace.geometry import chamfer_distance, sample_surface
from shapespace.meshes import from_arrays
from shapespace.shapes import generate, generate_family
from shapespace.space import Space


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    meshes = [from_arrays(s.vertices, s.faces, name=s.name) for s in generate_family("chair", 5, 31)]
    G = load_generator("chair")
    out = tmp_path_factory.mktemp("eval") / "chairs.space"
    return Space.build(meshes, G, out, tiny_space_config(), generator_id="chair", progress=False), G


def test_classifier_separates_categories_and_frechet_behaves():
    clf = load_classifier()
    clouds = {c: np.stack([sample_surface(s.vertices, s.faces, 1024, seed=0) for s in
                           [generate(c, 2_000_000 + i) for i in range(12)]]) for c in ("chair", "table", "airplane")}
    with torch.no_grad():
        logits = {c: clf(torch.as_tensor(v, dtype=torch.float32)).argmax(1).numpy() for c, v in clouds.items()}
    for c, pred in logits.items():  # held-out shapes are classified into their own category
        assert np.mean([clf.classes[k].startswith(c) for k in pred]) > 0.8
    f = {c: features(clf, v) for c, v in clouds.items()}
    same = frechet_distance(f["chair"][:6], f["chair"][6:])
    other = frechet_distance(f["chair"], f["airplane"])
    assert other > 3 * same and frechet_distance(f["table"], f["table"]) < 1e-6


def test_mesh_cloud_reconstructs_a_surface():
    s = generate("table", 2_000_001)
    pts = sample_surface(s.vertices, s.faces, 4096, seed=0)
    v, f = mesh_cloud(pts, grid=48)
    back = sample_surface(v, f, 2048, seed=1)
    d = float(chamfer_distance(back[None], pts[None], squared=False, reduction="mean")[0])
    assert len(f) > 500 and d < 0.06  # the splat blurs by about a voxel


def test_evaluate_writes_the_report(built, tmp_path):
    space, G = built
    cfg = EvalConfig(paths=4, pairs=2, switch_edges=2, walks=1, steps=30, samples=256, grid=32)
    m = evaluate(space, G, tmp_path / "report", cfg, progress=False)
    for f in ("index.md", "metrics.json", "energy_maps.png", "shape_to_shape.png", "walks.png", "teaser.png",
              "point_clouds.png"):
        assert (tmp_path / "report" / f).stat().st_size > 200, f
    ls = m["local_smoothness"]
    # an optimised geodesic is never worse than the straight latent path it started from
    assert ls["z_opt"]["mean"] <= ls["z_linear"]["mean"] + 1e-9
    assert all(np.isfinite(v["mean"]) for k, v in m["shape_to_shape"]["emd"].items())
    saved = json.loads((tmp_path / "report" / "metrics.json").read_text())
    assert saved["energy"]["ratio"] == pytest.approx(m["energy"]["ratio"])
    text = (tmp_path / "report" / "index.md").read_text()
    assert "table 2" in text and "![energy maps](energy_maps.png)" in text
    # the same seeds give the same numbers
    again = evaluate(space, G, tmp_path / "again", cfg, progress=False)
    assert again["local_smoothness"]["ours"] == ls["ours"]


def test_eval_cli_checks_the_generator(built, tmp_path, capsys):
    space, G = built
    other = tmp_path / "other.pt"
    from shapespace.generators.checkpoint import save_generator

    G2 = load_generator("table")
    save_generator(G2, other)
    assert main(["eval", str(space.path), "--out", str(tmp_path / "r"), "--generator", str(other)]) == 2
    assert "not the generator" in capsys.readouterr().err
