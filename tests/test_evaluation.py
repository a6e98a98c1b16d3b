import json
import re
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.linalg import sqrtm

from shapespace.cli import main
from shapespace.deform.paths import WALK_STEPS
from shapespace.errors import InputError
from shapespace.evaluation import ClassifierTrainConfig, EvalConfig, evaluate, mesh_cloud
from shapespace.evaluation.classifier import features, frechet_distance, load_classifier
from shapespace.evaluation.distribution import FoldSet, kernel_inception_distance, kid_table
from shapespace.evaluation.report import report_markdown
from shapespace.evaluation.result import Evaluation
from shapespace.evaluation.shape_to_shape import SHAPE_TO_SHAPE_METHODS, fold_pairs, landmark_pairs
from shapespace.evaluation.shapeflow import ShapeFlowConfig, shapeflow_path, train_shapeflow
from shapespace.generators import load_generator
from shapespace.generators.checkpoint import save_generator
from shapespace.geometry import chamfer_distance, sample_surface
from shapespace.landmarks.geodesics import GeodesicConfig
from shapespace.shapes import generate
from shapespace.space import Space
from shapespace.store.schema import dataclass_from_dict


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


def test_frechet_distance_matches_the_matrix_square_root_and_takes_small_sets():
    r = np.random.default_rng(0)
    a, b = r.normal(size=(400, 32)), 1.3 * r.normal(size=(400, 32)) + 0.2
    sa, sb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    ref = ((a.mean(0) - b.mean(0)) ** 2).sum() + np.trace(sa + sb - 2 * sqrtm(sa @ sb).real)
    assert frechet_distance(a, b) == pytest.approx(ref, rel=1e-9)
    # fewer samples than feature dimensions (rank-deficient covariances): finite, >= 0, and 0 on itself
    small = r.normal(size=(6, 256))
    assert np.isfinite(frechet_distance(small, small[::-1] + 1.0)) and abs(frechet_distance(small, small)) < 1e-6
    assert np.isnan(frechet_distance(small[:1], small))  # one sample: no covariance, no distance
    with pytest.raises(ValueError, match="NaN"):
        frechet_distance(np.full((4, 3), np.nan), a[:, :3])


def test_mesh_cloud_reconstructs_a_surface():
    s = generate("table", 2_000_001)
    pts = sample_surface(s.vertices, s.faces, 4096, seed=0)
    v, f = mesh_cloud(pts, grid=48)
    back = sample_surface(v, f, 2048, seed=1)
    d = float(chamfer_distance(back[None], pts[None], squared=False, reduction="mean")[0])
    assert len(f) > 500 and d < 0.06  # the splat blurs by about a voxel


SMALL = EvalConfig(paths=3, pairs=4, remap_walks=2, walks=1, steps=30, samples=256, grid=32, sweep_pairs=1,
                   sweep_walks=1, switch_samples=256, blend_walks=1, blend_frames=8, resamples=200,
                   shapeflow=ShapeFlowConfig(steps=30, batch=4, points=128, samples=1024, checkpoint_every=10),
                   path_nodes=8, geodesic=GeodesicConfig(iterations=8, subdivide_every=5, init_nodes=5, max_nodes=9))


def test_eval_settings_are_checked_where_written_and_read():
    """Every setting of the evaluation is declared with its bounds: a bad value is a ValueError
    naming it where the config is written, and a dict of settings (``dataclass_from_dict``)
    names its source and the setting; the lambdas of the sweep have the flow's bounds."""
    for kw, msg in (({"paths": 0}, "Eval paths must be from 1 to 10000, not 0"),
                    ({"steps": 10**6}, "Eval steps must be from 1 to 10000, not 1000000"),
                    ({"path_scale": 0.0}, "Eval path_scale must be above 0 and at most 10, not 0.0"),
                    ({"lambdas": (5.0, -1.0)}, "Eval lambdas must be from 0 to 1000000, not -1.0")):
        with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
            EvalConfig(**kw)
    with pytest.raises(ValueError, match="ShapeFlow ode_steps must be from 1 to 1000, not 0"):
        ShapeFlowConfig(ode_steps=0)
    with pytest.raises(ValueError, match="ClassifierTrain lr must be above 0 and at most 1, not 0"):
        ClassifierTrainConfig(lr=0)
    for d, msg in (({"grid": 4}, "eval.json: Eval grid must be from 8 to 512, not 4"),
                   ({"shapeflow": {"steps": 0}}, "eval.json: shapeflow: ShapeFlow steps must be from 1 to 100000, not 0"),
                   ({"walks": "3"}, "eval.json: walks must be an integer, not '3'")):
        with pytest.raises(InputError, match=f"^{re.escape(msg)}$"):
            dataclass_from_dict(EvalConfig, d, "eval.json")
    assert dataclass_from_dict(EvalConfig, {"fd_dim": 4}, "eval.json") == EvalConfig(fd_dim=4)
    assert EvalConfig().steps == WALK_STEPS and EvalConfig.quick().steps == WALK_STEPS


@pytest.fixture(scope="module")
def report(chairs, tmp_path_factory):
    """The report with the warp control, once for the tests below."""
    space, _, G, _ = chairs
    out = tmp_path_factory.mktemp("report")
    return evaluate(space, G, out, SMALL, progress=False, control="warp"), out


def test_evaluate_writes_the_report(chairs, report, tmp_path):
    space, _, G, _ = chairs
    m, out = report
    for f in ("index.md", "metrics.json", "energy_maps.png", "shape_to_shape.png", "walks.png", "teaser.png",
              "point_clouds.png"):
        assert (out / f).stat().st_size > 200, f
    assert isinstance(m, Evaluation)
    ls = m.local_smoothness
    # an optimised geodesic is never worse than the straight latent path it started from
    assert ls.z_opt.mean <= ls.z_linear.mean + 1e-9
    assert all(np.isfinite(m.shape_to_shape.row(k).emd_mean) for k in SHAPE_TO_SHAPE_METHODS)
    assert m.phi.method == space.manifest.summary.phi.method and m.geodesics == space.manifest.summary.geodesics
    assert m.config == json.loads(json.dumps(asdict(SMALL)))
    text = (out / "index.md").read_text()
    assert "table 2" in text and "![energy maps](energy_maps.png)" in text
    # the same seeds give the same numbers (the siblings are reused, not rebuilt)
    cfg = replace(SMALL, remap_walks=1, pairs=2, lambdas=(), sweep_pairs=1)
    again = evaluate(space, G, tmp_path / "again", cfg, progress=False)
    assert again.local_smoothness.ours == ls.ours and again.control is None


def test_local_smoothness_scores_every_method_on_the_same_nodes(report):
    m, _ = report
    ls = m.local_smoothness
    assert ls.path_nodes == ls.z_opt_nodes == SMALL.path_nodes + 1
    for k in ("ours", "harmonic", "barycentric", "z_linear", "z_opt"):
        r = ls.method(k)
        assert 0 < r.mean <= r.max and np.isfinite(r.mean_ratio_to_own_chord) and np.isfinite(r.mean_ratio_to_linear), k
    assert ls.z_linear.mean_ratio_to_own_chord == pytest.approx(1.0)
    d = ls.diagnosis
    for c in (d.ours, d.harmonic, d.barycentric):
        # energy >= length^2 along any path, with equality at constant speed
        assert c.speed_factor >= 1 - 1e-9 and c.chord_speed_factor >= 1 - 1e-9
    assert None not in (d.ours_decoded, d.ours_fine_path, d.barycentric_decoded, d.ours_unremapped)


def test_energy_reports_phi_harmonic_and_barycentric(chairs, report):
    space = chairs.space
    en = report[0].energy
    assert en.harmonic is not None and en.phi_over_harmonic is not None
    assert en.ratio == pytest.approx(en.phi / en.barycentric)
    # the stored cache says the same (the manifest's summary, what `info` prints)
    c = space.manifest.summary.cache
    assert c.energy == pytest.approx(en.phi) and c.harmonic_energy == pytest.approx(en.harmonic, rel=1e-5)
    # Phi starts at the harmonic extension and only lowers its energy
    assert en.phi <= en.harmonic * (1 + 1e-6)


def test_remapping_compares_two_built_spaces_along_walks(chairs, report):
    space = chairs.space
    rm = report[0].remapping
    for side in (rm.with_, rm.without):
        assert side.switches == len(side.distances)
    assert rm.with_.switches == rm.without.switches  # same layout, same walks: same switch frames
    assert rm.spaces.with_ == str(space.path)
    other = Space.load(rm.spaces.without)
    assert other.config.remap is False and np.array_equal(other.positions, space.positions)
    assert np.allclose(other.switch_points()["t_star"], 0.5)


def test_switch_blend_lowers_the_visible_jump(report):
    sb = report[0].switch_blend
    assert sb.with_.switches == sb.without.switches > 0  # the same walks switch at the same frames
    assert sb.with_.blend_frames == 8 and sb.without.blend_frames == 0
    for k, w, wo in (("image", sb.with_.image, sb.without.image), ("chamfer", sb.with_.chamfer, sb.without.chamfer)):
        assert len(w.jumps) == sb.with_.switches
        # spread over the window, the jump a viewer sees between two frames is smaller
        assert w.mean < 0.7 * wo.mean, k
        # ... and not far above what the dissolve alone gives (the fading meshes change little)
        assert w.mean < 3 * w.predicted + w.motion, k
    assert "Switches with a cross-fade" in (report[1] / "index.md").read_text()


def test_shape_to_shape_has_its_bounds_and_scores_against_other_landmarks(chairs, report):
    space = chairs.space
    m, out = report
    s2 = m.shape_to_shape
    assert s2.methods == SHAPE_TO_SHAPE_METHODS and list(s2.rows()) == list(SHAPE_TO_SHAPE_METHODS)
    for k, r in s2.rows().items():
        assert r.kid_ci[0] <= r.kid_ci[1] and np.isfinite(r.kid)
        assert r.emd_mean <= r.emd_max
        assert r.fd is None and r.fd_ci is None  # folds of 2 and 3 landmarks: no FD is defined
        assert (r.kid_minus_ours is None) == (k == "ours")
    assert s2.distribution.fd_defined is False and s2.distribution.fd_dim is None
    # the undeformed source covers nothing; the flows through the generator cover some (the 30
    # steps of ShapeFlow here need not: its own test trains it)
    assert s2.source.coverage == pytest.approx(0.0)
    for k in ("ours", "z_linear"):
        assert s2.row(k).coverage > 0 and s2.row(k).emd_mean < s2.source.emd_mean, k
    # no pair's source or target is in the reference fold it is scored against
    a, b = (set(f) for f in s2.folds)
    for i, j in s2.pairs:
        assert {i, j} <= a or {i, j} <= b
    assert m.shapeflow.steps == SMALL.shapeflow.steps and (shapeflow_path(space.path) / "model.pt").is_file()
    text = (out / "index.md").read_text()
    assert "ShapeFlow (trained on the landmarks)" in text and "not comparable" in text and "31.6" in text


def test_shapeflow_lowers_the_chamfer_distance_of_its_training_pairs(chairs, tmp_path):
    space = chairs.space
    cfg = ShapeFlowConfig(steps=250, batch=4, points=192, samples=2048, checkpoint_every=50)
    meshes = space.meshes
    part, _ = train_shapeflow(meshes, tmp_path / "sf", replace(cfg, steps=100), progress=False)
    model, info = train_shapeflow(meshes, tmp_path / "sf", cfg, progress=False)
    assert info["resumed_at"] == 100 and info["steps"] == 250  # the second call resumed the first
    cd = lambda a, b: float(chamfer_distance(torch.from_numpy(a)[None].float(), torch.from_numpy(b)[None].float())[0])  # noqa: E731
    before, after = [], []
    for i, j in [(0, 1), (1, 0), (2, 4), (3, 2)]:
        mi, mj = meshes[i], meshes[j]
        end = model.frames(mi.vertices, i, j, [0.5, 1.0])[-1]
        tgt = sample_surface(mj.vertices, mj.faces, 2048, seed=5)
        before.append(cd(sample_surface(mi.vertices, mi.faces, 2048, seed=5), tgt))
        after.append(cd(sample_surface(end, mi.faces, 2048, seed=5), tgt))
    assert np.mean(after) < 0.7 * np.mean(before), (before, after)  # 0.53 here; untrained: 1
    # i -> hub -> i comes back: the two legs are inverse flows
    v = meshes[0].vertices
    back = model.leg(model.leg(torch.from_numpy(v).float()[None], model.codes[:1], 1.0, 0.0, 16), model.codes[:1],
                     0.0, 1.0, 16)[0].numpy()
    assert np.abs(back - v).max() < 1e-3
    # a killed training resumed from its checkpoint takes the same steps as one that was not
    small = ShapeFlowConfig(steps=24, batch=2, points=64, samples=512, checkpoint_every=12)
    whole, _ = train_shapeflow(meshes, None, small, progress=False)
    train_shapeflow(meshes, tmp_path / "sf2", replace(small, steps=12), progress=False)
    resumed, _ = train_shapeflow(meshes, tmp_path / "sf2", small, progress=False)
    assert torch.equal(whole.codes, resumed.codes) and torch.equal(whole.net[0].weight, resumed.net[0].weight)


def test_kid_table_intervals_tell_apart_what_differs():
    rng = np.random.default_rng(1)
    ref = [rng.normal(size=(12, 16)), rng.normal(size=(12, 16))]
    pair = np.repeat(np.arange(15), 2)
    sets = {"ours": [FoldSet(rng.normal(size=(30, 16)), pair, r) for r in ref],
            "same": [FoldSet(rng.normal(size=(30, 16)), pair, r) for r in ref],
            "far": [FoldSet(rng.normal(size=(30, 16)) + 1.5, pair, r) for r in ref]}
    t = kid_table(sets, resamples=300, fd_dim=8)
    assert t["ours"]["kid_ci"][0] < 0.02 < t["far"]["kid_ci"][0]
    assert t["far"]["kid_minus_ours"]["excludes_zero"] and not t["same"]["kid_minus_ours"]["excludes_zero"]
    assert t["far"]["fd"] > t["same"]["fd"] and t["_settings"]["fd_defined"]
    small = kid_table({"ours": [FoldSet(s.scored, s.pair, s.reference[:6]) for s in sets["ours"]]}, resamples=10)
    assert small["ours"]["fd"] is None and small["_settings"]["fd_defined"] is False


def test_fold_pairs_stay_inside_their_fold():
    rng = np.random.default_rng(0)
    fs, fp = fold_pairs(22, 32, rng)
    assert sorted(np.concatenate(fs).tolist()) == list(range(22)) and {len(f) for f in fs} == {11}
    for f, pairs in zip(fs, fp):
        assert len(pairs) == 16 and all(i in f and j in f and i != j for i, j in pairs)


def test_landmark_pairs_are_all_pairs_for_small_spaces():
    rng = np.random.default_rng(0)
    assert len(landmark_pairs(5, 32, rng)) == 20 and len(set(landmark_pairs(5, 32, rng))) == 20
    big = landmark_pairs(22, 32, rng)
    assert len(big) == len(set(big)) == 32 and all(i != j for i, j in big)


def test_kid_is_unbiased_and_separates_sets():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(40, 16)), rng.normal(size=(40, 16))
    same = kernel_inception_distance(a, b)["kid"]
    other = kernel_inception_distance(a, b + 1.0)["kid"]
    assert abs(same) < 0.05 and other > 10 * abs(same)


def test_warp_control_reports_the_warped_space(chairs, report):
    space = chairs.space
    w = report[0].warp
    assert w is report[0].control.warp and w.warp == {"couplings": 3, "alpha": 1.0, "beta": 3.0, "seed": 0}
    for k in ("ours", "harmonic", "barycentric", "z_linear", "z_opt"):
        assert 0 < w.local_smoothness.method(k).mean <= w.local_smoothness.method(k).max
    assert w.energy.harmonic is not None and w.energy.ratio == pytest.approx(w.energy.phi / w.energy.barycentric)
    ws = Space.load(w.space)
    assert w.phi.method == ws.manifest.summary.phi.method and w.geodesics == ws.manifest.summary.geodesics
    assert ws.manifest.generator.hash != space.manifest.generator.hash
    assert "warp" in (report[1] / "index.md").read_text()


def test_lambda_sweep_converts_the_frame(report):
    sw = report[0].lambda_sweep
    assert sw.r2 > 0 and any(r.is_space_default for r in sw.rows)
    for r in sw.rows:
        assert r.lambda_spgan == pytest.approx(r.lambda_ / sw.r2)
        assert np.isfinite(r.emd_mean) and r.chamfer_left > 0


def test_metrics_json_reads_back_as_the_evaluation(report):
    """metrics.json is the Evaluation's JSON: read back (``Evaluation.read``) it is the same
    record, written again the same text, and it gives the same report."""
    m, out = report
    text = (out / "metrics.json").read_text()
    back = Evaluation.read(out / "metrics.json")
    assert json.dumps(back.to_dict(), indent=2) + "\n" == text == json.dumps(m.to_dict(), indent=2) + "\n"
    assert back.local_smoothness == m.local_smoothness and back.shape_to_shape == m.shape_to_shape
    assert back.warp.local_smoothness == m.warp.local_smoothness and back.seconds == m.seconds
    assert report_markdown(back) == (out / "index.md").read_text()
    # the JSON as it was when the result was a dict: fields that say "undefined" are null, parts
    # that did not run are absent
    saved = json.loads(text)
    assert saved["shape_to_shape"]["ours"]["fd"] is None and "kid_minus_ours" not in saved["shape_to_shape"]["ours"]
    assert list(saved["remapping"]) == ["with", "without", "spaces", "switches_lower_with", "t_star"]
    assert list(saved["lambda_sweep"]["rows"][0])[0] == "lambda"


def test_a_committed_report_reads_back_and_nan_reads_where_nothing_was_measured():
    """A metrics.json of the docs (written before the result was typed) reads, with the same
    content written back; NaN (nothing measured: no switch) reads where an experiment writes it."""
    path = Path(__file__).resolve().parents[1] / "docs" / "evaluation_chairs22" / "metrics.json"
    d = json.loads(path.read_text())
    assert Evaluation.from_dict(d, path).to_dict() == d
    none = json.loads(json.dumps(d))
    none["remapping"]["with"].update(mean=float("nan"), max=float("nan"), switches=0, distances=[])
    back = Evaluation.from_dict(json.loads(json.dumps(none)), "m")
    assert np.isnan(back.remapping.with_.mean) and back.remapping.with_.switches == 0
    assert json.dumps(back.to_dict(), sort_keys=True) == json.dumps(none, sort_keys=True)


@pytest.mark.parametrize("damage,field", [
    (lambda d: d["shape_to_shape"]["ours"].update(kid_ci="[0, 1]"), "metrics.shape_to_shape.ours.kid_ci"),
    (lambda d: d["remapping"].pop("with"), "metrics.remapping.with"),
    (lambda d: d["remapping"]["without"].update(switches=2.5), "metrics.remapping.without.switches"),
    (lambda d: d["energy"].update(phi=float("nan")), "metrics.energy.phi"),
    (lambda d: d["lambda_sweep"]["rows"][0].pop("lambda"), "metrics.lambda_sweep.rows[0].lambda"),
    (lambda d: d["local_smoothness"]["ours"].update(typo=1.0), "metrics.local_smoothness.ours.typo"),
])
def test_a_damaged_metrics_json_is_one_line_naming_the_field(tmp_path, damage, field):
    d = json.loads((Path(__file__).resolve().parents[1] / "docs" / "evaluation_chairs22" / "metrics.json").read_text())
    damage(d)
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps(d))
    with pytest.raises(InputError) as e:
        Evaluation.read(path)
    assert str(e.value) == f"{path}: damaged metrics ({field} is missing or of the wrong type)"
    path.write_text("{")
    with pytest.raises(InputError, match=r"^.*metrics.json: unreadable JSON \(.*\)$"):
        Evaluation.read(path)


def test_eval_cli_checks_the_generator(chairs, tmp_path, capsys):
    space, _, G, _ = chairs
    other = tmp_path / "other.pt"
    G2 = load_generator("table")
    save_generator(G2, other)
    assert main(["eval", str(space.path), "--out", str(tmp_path / "r"), "--generator", str(other)]) == 2
    assert "not the generator" in capsys.readouterr().err


def test_phi_convergence_is_in_the_manifest_and_info_compares_the_maps(chairs, capsys):
    space = chairs.space
    ph = space.manifest.summary.phi
    (lv,) = ph.levels  # the tiny config has no coarse level
    assert lv.stopped in ("converged", "budget") and lv.iterations <= lv.max_iterations
    assert all(v is not None for v in (lv.tol, lv.patience, lv.energy_start, lv.energy_end, lv.seconds))
    assert main(["info", str(space.path)]) == 0
    out = capsys.readouterr().out
    assert "Phi (nodal, fine level" in out and lv.stopped in out
    assert "harmonic extension" in out and "barycentric baseline" in out and "Phi / harmonic" in out
