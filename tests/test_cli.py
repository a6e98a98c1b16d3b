import json
import subprocess
import sys
from dataclasses import asdict, fields, replace
from pathlib import Path

import pytest
import trimesh

from shapespace import __version__
from shapespace.cli import build_parser, main
from shapespace.cli.commands import eval_config
from shapespace.cli.options import device, setting_flag, space_config, space_settings
from shapespace.cli.text import SHOWN_NAMES, evaluation_text, names_phrase
from shapespace.deform.paths import WALK_STEPS
from shapespace.errors import InputError
from shapespace.evaluation import ClassifierTrainConfig, EvalConfig
from shapespace.evaluation.result import Evaluation
from shapespace.evaluation.shapeflow import ShapeFlowConfig
from shapespace.generators.train import TrainConfig
from shapespace.mapping.fem import FEMConfig
from shapespace.optim import LBFGSConfig
from shapespace.options import declared
from shapespace.render.video import read_video_info
from shapespace.shapes import CATEGORIES, export_family
from shapespace.space import SpaceConfig
from shapespace.store.schema import declaration, declared_in, scalar_type, settings


def run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "shapespace", *args], capture_output=True, text=True, **kw)


def test_help_and_version():
    r = run("--help")
    assert r.returncode == 0
    for cmd in ("shapes", "generator", "train-generator", "demo"):
        assert cmd in r.stdout
    r = run("--version")
    assert r.returncode == 0 and __version__ in r.stdout


def test_shapes_command_writes_objs_and_meta(tmp_path):
    out = tmp_path / "chairs"
    r = run("shapes", "chair", "-n", "3", "--seed", "5", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "wrote 3 chair meshes" in r.stdout
    meta = json.loads((out / "meta.json").read_text())
    assert meta["category"] == "chair" and len(meta["shapes"]) == 3
    for s in meta["shapes"]:
        m = trimesh.load(out / s["file"], process=False)
        assert len(m.faces) == s["n_faces"]


def test_user_errors_are_one_line_without_traceback(tmp_path):
    r = run("shapes", "sofa", "--out", str(tmp_path))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert "unknown category 'sofa'" in r.stderr
    r = run("generator", "info", str(tmp_path / "nope.pt"))
    assert r.returncode == 2 and "nope.pt" in r.stderr and "Traceback" not in r.stderr


def test_train_generator_refuses_to_clobber_a_training_state(tmp_path):
    out = tmp_path / "g.pt"
    (tmp_path / "g.pt.train.pt").write_bytes(b"x")
    r = run("train-generator", "chair", "--out", str(out), "--steps", "1")
    assert r.returncode == 2
    assert "pass --resume" in r.stderr and "Traceback" not in r.stderr


# -- presets and options: every option changes its own field and keeps the preset's others ------


def _build_args(*opts):
    return build_parser().parse_args(["build", "m/", "--out", "x.space", *opts])


@pytest.mark.parametrize("preset,flag", [(SpaceConfig.quick, "--quick"), (SpaceConfig.paper, "--paper"),
                                         (SpaceConfig, None)])
def test_every_build_option_keeps_the_rest_of_the_preset(preset, flag):
    base = preset()
    pre = [flag] if flag else []
    assert space_config(_build_args(*pre)) == base
    cases = {
        ("--restarts", "2"): lambda c: c.with_options(projection={"restarts": 2}),
        ("--iterations", "60"): lambda c: c.with_options(projection={
            "iterations": 60, "double_every": max(1, round(60 * c.projection.double_every / c.projection.iterations))}),
        ("--elements", "500"): lambda c: c.with_options(fem={"elements": 500}),
        ("--phi", "mlp"): lambda c: c.with_options(phi={"method": "mlp"}),
        ("--no-remap",): lambda c: c.with_options(remap=False),
        ("--smoothing", "30"): lambda c: c.with_options(flow={"smoothing": 30.0}),
    }
    for opt, want in cases.items():
        got = space_config(_build_args(*pre, *opt))
        assert asdict(got) == asdict(want(base)), opt
    # all of them at once
    all_opts = [a for opt in cases for a in opt]
    want = base
    for f in cases.values():
        want = f(want)
    assert asdict(space_config(_build_args(*pre, *all_opts))) == asdict(want)


def test_quick_with_restarts_keeps_the_quick_schedule_in_the_manifest(tmp_path):
    export_family("chair", 4, 3, tmp_path / "m")
    out = tmp_path / "q.space"
    assert main(["build", str(tmp_path / "m"), "--quick", "--restarts", "2", "--until", "meshes", "--out", str(out)]) == 0
    p = json.loads((out / "manifest.json").read_text())["config"]["projection"]
    q = SpaceConfig.quick().projection
    assert (p["iterations"], p["double_every"], p["restarts"]) == (q.iterations, q.double_every, 2)
    assert p["max_points"] == q.max_points


def test_config_file_with_options_and_conflicts(tmp_path):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps(SpaceConfig.quick().to_dict()))
    got = space_config(_build_args("--config", str(cfg), "--elements", "321"))
    assert got == SpaceConfig.quick().with_options(fem={"elements": 321})
    with pytest.raises(InputError, match="not both"):
        space_config(_build_args("--config", str(cfg), "--quick"))
    cfg.write_text(json.dumps({"fem": {"elements": "many"}}))
    with pytest.raises(InputError, match="fem.elements must be an integer"):
        space_config(_build_args("--config", str(cfg)))


def test_eval_options_keep_the_preset():
    quick = eval_config(build_parser().parse_args(["eval", "s.space", "--out", "r", "--quick", "--seed", "3"]))
    assert (quick.paths, quick.pairs, quick.remap_walks, quick.walks, quick.seed) == (8, 8, 4, 2, 3)
    assert quick.shapeflow.steps == 300
    assert (quick.sweep_pairs, quick.sweep_walks) == (2, 1)
    assert quick.path_nodes == EvalConfig().path_nodes and quick.geodesic == EvalConfig().geodesic
    plain = eval_config(build_parser().parse_args(["eval", "s.space", "--out", "r", "--seed", "3"]))
    assert asdict(plain) == asdict(EvalConfig(seed=3))
    none = eval_config(build_parser().parse_args(["eval", "s.space", "--out", "r", "--shapeflow-steps", "0"]))
    assert none.shapeflow is None
    more = eval_config(build_parser().parse_args(["eval", "s.space", "--out", "r", "--quick", "--shapeflow-steps", "50"]))
    assert more.shapeflow.steps == 50 and more.pairs == 8
    with pytest.raises(SystemExit):
        build_parser().parse_args(["eval", "s.space", "--out", "r", "--shapeflow-steps", "-3"])
    assert asdict(replace(quick, seed=0)) == asdict(EvalConfig.quick())  # the preset is the library's


def test_eval_prints_the_headline_numbers_of_its_evaluation():
    """What ``eval`` prints (``cli.text.evaluation_text``), here of a committed report's
    metrics.json, and of the same with a warp control."""
    d = json.loads((Path(__file__).resolve().parents[1] / "docs" / "evaluation_chairs22" / "metrics.json").read_text())
    lines = evaluation_text(Evaluation.from_dict(d, "m"), "chairs.space", "rep").split("\n")
    assert lines[:5] == [
        f"evaluated chairs.space -> {Path('rep') / 'index.md'}, {Path('rep') / 'metrics.json'}",
        "  local smoothness (mean path energy): ours 0.00290, harmonic 0.00305, barycentric 0.00360, z_linear "
        "0.00176, z_opt 0.00164",
        "  energy over the space: Phi 0.18995, harmonic 0.20124, barycentric 0.21020 (Phi / barycentric 0.904)",
        "  switch jump (Chamfer) along walks: with remapping mean 0.001934 max 0.005349 (64 switches); without mean "
        "0.001974 max 0.005473 (64)",
        "  shape to shape (EMD mean / coverage / KID [95% interval]): source 0.1060 / 0.00 / 0.0902 [-0.2944, 0.5410], "
        "ours 0.0866 / 0.18 / 0.0161 [-0.3171, 0.4042], z_linear 0.0864 / 0.18 / 0.0026 [-0.3300, 0.3880], "
        "generator_meshed 0.0783 / 0.24 / 0.0736 [-0.3225, 0.5182], shapeflow 0.0811 / 0.23 / 0.3421 [-0.0266, 0.7020], "
        "generator_target 0.0760 / 0.26 / 0.1322 [-0.2178, 0.4931]"]
    assert len(lines) == 6 and lines[5].startswith("  seconds per experiment: {'remap_sibling': 0.2, 'nodal_maps': 13.5")
    assert lines[5].endswith("'teaser': 0.4} (total 389 s)")
    d["control"] = {"warp": {"space": "w.space", "warp": {"couplings": 3}, "phi": d["phi"], "geodesics": d["geodesics"],
                             "local_smoothness": d["local_smoothness"], "energy": d["energy"]}}
    lines = evaluation_text(Evaluation.from_dict(d, "m"), "chairs.space", "rep").split("\n")
    assert lines[5] == ("  control warp (w.space): local smoothness ours 0.00290, harmonic 0.00305, barycentric 0.00360, "
                        "z_linear 0.00176, z_opt 0.00164; energy Phi / barycentric 0.904")


def test_eval_and_train_values_out_of_bounds_are_one_line_naming_the_option(tmp_path, capsys):
    """``eval`` and ``train-generator`` options are their settings' declarations: a value out of
    bounds is one line naming the option, and a training config file's bad setting one line
    naming the file and the setting, before any work."""
    out = str(tmp_path / "g.pt")
    for argv, want in (
            (["eval", "s.space", "--out", "r", "--shapeflow-steps", "200000"],
             "argument --shapeflow-steps: expected a whole number from 0 to 100000, got '200000'"),
            (["eval", "s.space", "--out", "r", "--seed", "-1"],
             "argument --seed: expected a whole number from 0 to 4294967295, got '-1'"),
            (["train-generator", "chair", "--out", out, "--batch-size", "0"],
             "argument --batch-size: expected a whole number from 1 to 4096, got '0'"),
            (["train-generator", "chair", "--out", out, "--objective", "diffusion"],
             "argument --objective: invalid choice: 'diffusion'")):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.strip().count("\n") == 0 and want in err, err
    cfg = tmp_path / "train.json"
    for text, want in (('{"steps": 10, "ema_decay": 2}', "Train ema_decay must be from 0 to 1, not 2"),
                       ('{"gan_loss": "wgan"}', "Train gan_loss must be one of ls, hinge, ns, not 'wgan'")):
        cfg.write_text(text)
        assert main(["train-generator", "chair", "--out", out, "--config", str(cfg)]) == 2
        err = capsys.readouterr().err
        assert err.strip().count("\n") == 0 and f"{cfg}: {want}" in err, err
    assert list(tmp_path.iterdir()) == [cfg]  # refused before the training data was made


def test_the_other_settings_are_declared_with_real_bounds():
    """Every field of the evaluation's, ShapeFlow's, the classifier's, L-BFGS's and the
    training's settings carries its declaration and help; every number has both bounds, its
    default within them."""
    for cls in (EvalConfig, ShapeFlowConfig, ClassifierTrainConfig, LBFGSConfig, TrainConfig):
        for f in fields(cls):
            assert "option" in f.metadata and declaration(f).help, (cls.__name__, f.name)
        for s in settings(cls):
            kind = scalar_type(s.type)
            if kind in (int, float):
                assert s.decl.lo is not None and s.decl.hi is not None, (cls.__name__, s.path)
                assert s.decl.problem(s.default) is None, (cls.__name__, s.path)
    assert declared_in(EvalConfig, "steps").default == declared("steps").default == WALK_STEPS
    assert {c for c in declared_in(TrainConfig, "gan_loss").decl.choices} == {"ls", "hinge", "ns"}


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
    return out


def _other_value(s, current):
    """A value of setting ``s`` other than ``current`` that its declaration allows."""
    if scalar_type(s.type) is bool:
        return not current
    if s.decl.choices:
        return next(c for c in s.decl.choices if c != current)
    lo, hi = s.decl.lo or 0, s.decl.hi or 2 * current + 2
    tries = [current + 1, current - 1] if isinstance(current, int) else [current * 1.5 or 0.5, current / 2, (lo + hi) / 2]
    return next(v for v in tries if v != current and s.decl.problem(v) is None)


def test_every_setting_of_a_space_is_a_build_option_of_its_own():
    """Each declared setting is reachable from the command line and changes its own field only
    (a new projection iteration count keeps the preset's schedule: double_every follows)."""
    assert {s.path for s in space_settings()} == {s.path for s in settings(SpaceConfig)} - {"flow.device"}
    assert len(space_settings()) > 60
    base = _flat(SpaceConfig().to_dict())
    for s in space_settings():
        v = _other_value(s, base[s.path])
        flag = setting_flag(s)
        arg = ([flag] if v else ["--no-" + flag[2:]]) if isinstance(v, bool) else [flag, repr(v) if isinstance(v, float) else str(v)]
        got = _flat(space_config(_build_args(*arg)).to_dict())
        assert got[s.path] == v, (arg, got[s.path])
        assert {k for k in got if got[k] != base[k]} <= {s.path, "projection.double_every"}, arg


def test_build_help_shows_the_chosen_presets_values(capsys):
    for preset, want in ((None, "(default 2400)"), ("--paper", "(with --paper: 15000)"),
                         ("--quick", "(with --quick: 800)")):
        assert main(["build", *([preset] if preset else []), "--help"]) == 0
        text = " ".join(capsys.readouterr().out.split())
        assert f"--elements N FEM elements over the space {want}" in text, preset
    main(["build", "--paper", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "how Phi is optimized (with --paper: mlp)" in text and "(with --paper: 4000)" in text  # the paper's fits


def test_the_explorers_check_reads_the_command_lines_declaration():
    """``check_option`` (what the explorer calls on a request's values) accepts what the CLI
    accepts and refuses the rest with one line naming where the value came from; a space
    setting is checked against its declaration by the same function of ``store.schema``."""
    from shapespace.options import check_option
    from shapespace.store.schema import check_setting

    def check(name, value, where=None):
        return check_setting(SpaceConfig, name, value, where) if "." in name else check_option(name, value, where)

    assert check("steps", 180) == 180 and check("flow.smoothing", 30) == 30.0
    for name, bad, msg in (("steps", 0, "from 1 to 10000"), ("steps", 10**9, "from 1 to 10000"),
                           ("blend", True, "must be an integer"), ("port", 70000, "from 0 to 65535"),
                           ("fem.elements", -5, "from 10 to 100000"), ("flow.smoothing", float("nan"), "finite")):
        with pytest.raises(InputError, match=msg):
            check(name, bad, "body.x")
    with pytest.raises(InputError, match=r"^body.steps: must be from 1 to 10000, not 0$"):
        check_option("steps", 0, "body.steps")


def test_conflicting_presets_are_refused():
    with pytest.raises(InputError, match="--quick or --paper, not both"):
        space_config(_build_args("--quick", "--paper"))


def test_help_strings_read_the_defaults():
    sub = build_parser()._subparsers._group_actions[0].choices["build"]
    helps = {a.dest: a.help for a in sub._actions}
    assert f"default {FEMConfig().elements}" in helps["elements"]
    assert f"default {SpaceConfig().flow.smoothing:g}" in helps["smoothing"]


def test_deform_offers_every_family_as_a_camera_preset():
    """``deform --category`` takes each procedural family (each has its own view: test_shapes.py)."""
    for category in CATEGORIES:
        args = build_parser().parse_args(["deform", "a.obj", "b.obj", "--out", "o", "--category", category])
        assert args.category == category


def test_bad_numbers_and_devices_are_one_line(tmp_path):
    for args in (["deform", "a.obj", "b.obj", "--out", str(tmp_path), "--filmstrip", "-2"],
                 ["deform", "a.obj", "b.obj", "--out", str(tmp_path), "--steps", "²"],
                 ["build", "m/", "--out", str(tmp_path / "x"), "--smoothing", "nan"]):
        r = run(*args)
        assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr, args
    r = run("shapes", "chair", "-n", "0", "--out", str(tmp_path))
    assert r.returncode == 2 and "expected a whole number" in r.stderr
    with pytest.raises(InputError, match="unknown device 'tpu'"):
        device("tpu")


def test_deform_video_mp4_gif_and_a_bad_suffix(chairs, tmp_path, capsys):
    space, _, _, out = chairs
    a, b = space.names[0], space.names[1]
    mp4 = tmp_path / "walk.mp4"
    assert main(["deform", str(out), "--from", a, "--to", b, "--steps", "8", "--out", str(tmp_path / "d"),
                 "--video", str(mp4), "--video-size", "96", "--fps", "12"]) == 0
    assert str(mp4) in capsys.readouterr().out
    assert mp4.read_bytes()[4:8] == b"ftyp"
    assert read_video_info(mp4) == (9, 96, 96, 12.0)  # every frame, not every 10th
    assert len(list((tmp_path / "d" / "frames").iterdir())) == 2
    # a walk with a cross-fade, as a GIF; an odd size stays odd in a GIF
    gif = tmp_path / "w" / "walk.gif"
    assert main(["deform", str(out), "--path", a, b, "--steps", "10", "--blend", "4", "--out", str(tmp_path / "w"),
                 "--video", str(gif), "--video-size", "65", "--fps", "10"]) == 0
    assert read_video_info(gif) == (11, 65, 65, 10.0)
    assert sorted(p.name for p in gif.parent.iterdir() if p.name.startswith(".")) == []  # no temporary left
    # a bad suffix, a bad size: one line naming it, exit 2, before any work
    r = run("deform", str(out), "--from", a, "--to", b, "--out", str(tmp_path / "x"), "--video", str(tmp_path / "v.avi"))
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert "v.avi: unknown video format '.avi'" in r.stderr and not (tmp_path / "x").exists()
    for opt, bad in (("--video-size", "8"), ("--fps", "0")):
        assert main(["deform", str(out), "--from", a, "--to", b, "--out", str(tmp_path / "x"),
                     "--video", str(mp4), opt, bad]) == 2
        err = capsys.readouterr().err
        assert err.strip().count("\n") == 0 and opt in err


def test_info_names_a_hundred_landmarks_on_one_short_line():
    """A space of 100 landmarks: `info` shows the first and last few names and the count, not
    100 names on one line; a small space lists them all."""
    names = [f"chair_{i:04d}" for i in range(100)]
    line = names_phrase(names)
    assert "chair_0000" in line and "chair_0099" in line and "(90 more)" in line and "100 in all" in line
    assert len(line) < 200 and "chair_0050" not in line
    few = names[:SHOWN_NAMES]
    assert names_phrase(few) == ", ".join(few)
