"""Command-line interface: a thin layer over the library.

Every subcommand parses arguments, calls one library function and reports what it wrote.
Errors the user can fix (:class:`~shapespace.errors.ShapespaceError`) print as one line.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
from pathlib import Path

import numpy as np

from shapespace import __version__
from shapespace.errors import InputError, ShapespaceError


def _device(name: str) -> str:
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise InputError("--device", "CUDA was requested but is not available on this machine")
    return name


# -- landmarks -------------------------------------------------------------------------------


def cmd_landmarks(args: argparse.Namespace) -> int:
    from shapespace.generators import load_generator
    from shapespace.landmarks import LandmarkConfig, build_landmarks
    from shapespace.meshes import load_meshes

    meshes = load_meshes(args.meshes, up=args.up, forward=args.forward)
    G = load_generator(args.generator, device=_device(args.device))
    cfg = LandmarkConfig.paper() if args.paper else LandmarkConfig()
    graph = build_landmarks(meshes, G, args.out, cfg, generator_id=str(args.generator))
    g = graph.manifest["geodesics"]
    print(f"{len(meshes)} landmarks -> {args.out}: fit mean {graph.fit.mean():.4f} "
          f"(max {graph.fit.max():.4f}) of the bbox diagonal; {len(graph.embedding.triangles)} triangles, "
          f"{g['edges']} edges; geodesic/linear energy {g['ratio_mean']:.3f} (min {g['ratio_min']:.3f})")
    return 0


def cmd_select(args: argparse.Namespace) -> int:
    from shapespace.generators import load_generator
    from shapespace.meshes import load_meshes
    from shapespace.landmarks.selection import project_collection, select_landmarks, write_selection

    meshes = load_meshes(args.collection, up=args.up, forward=args.forward)
    names = [Path(m.source).name for m in meshes]
    start = []
    for s in args.start.split(","):
        s = s.strip()
        hits = [i for i, (n, m) in enumerate(zip(names, meshes)) if s in (n, m.name, m.source)]
        if not hits:
            raise InputError(s, f"start shape not found in {args.collection}")
        start.append(hits[0])
    G = load_generator(args.generator, device=_device(args.device))
    col = project_collection(meshes, G, Path(args.out) / "cache", _projection_config(args),
                             generator_id=str(args.generator))
    try:
        chosen = select_landmarks(col["distances"], start, args.n, args.k, args.temperature, args.seed)
    except ValueError as e:
        raise InputError("select", str(e)) from None
    settings = {"collection": str(args.collection), "start": args.start, "n": args.n, "k": args.k,
                "temperature": args.temperature, "seed": args.seed, "generator": str(args.generator)}
    mdir = write_selection(args.out, col, chosen, settings)
    print(f"selected {len(chosen)} of {len(meshes)} meshes -> {mdir} (list in {Path(args.out) / 'selection.json'})")
    return 0


def _write_frames(out: Path, frames: np.ndarray, faces, fmt: str, every: int, start: int = 0) -> int:
    """Every ``every``-th frame (T+1, V, 3) as out/frames/frame_XXXX.FMT; returns the count."""
    from shapespace.meshes import save_mesh

    written = 0
    for t in range(0, len(frames), max(1, every)):
        save_mesh(out / "frames" / f"frame_{start + t:04d}.{fmt}", frames[t], faces)
        written += 1
    return written


def cmd_deform(args: argparse.Namespace) -> int:
    args.steps_given = args.steps is not None
    if args.steps is None:
        args.steps = 180
    elif args.steps < 1:
        raise InputError("--steps", "must be at least 1")
    if Path(args.source).is_dir() and (Path(args.source) / "manifest.json").exists():
        return _deform_space(args)
    if args.target is None:
        raise InputError(args.source, "mesh-to-mesh deformation needs a TARGET mesh (or pass a .space directory)")
    if args.path or args.from_ or args.to:
        raise InputError(args.source, "--from/--to/--path need a .space directory as the first argument")
    from shapespace.store.atomic import write_npz
    from shapespace.deform import deform_between
    from shapespace.generators import load_generator
    from shapespace.meshes import load_mesh
    from shapespace.render import default_camera, filmstrip, fit_camera, render_mesh, save_png

    a = load_mesh(args.source, up=args.up, forward=args.forward)
    b = load_mesh(args.target, up=args.up, forward=args.forward)
    G = load_generator(args.generator, device=_device(args.device))
    d = deform_between(a, b, G, steps=args.steps, projection=_projection_config(args))
    out = Path(args.out)
    frames = d.original_frames()
    written = _write_frames(out, frames, d.faces, args.format, args.every)
    write_npz(out / "deformation.npz", frames=d.frames.numpy(), faces=d.faces, latent_path=d.path.numpy(),
              clouds=d.clouds.numpy().astype(np.float32))
    # filmstrip in the working frame: the chosen frames side by side, then the target
    pick = np.linspace(0, len(frames) - 1, args.filmstrip).round().astype(int)
    cam = default_camera(args.category) if args.category else fit_camera(d.frames.numpy().reshape(-1, 3))
    tiles = [render_mesh(d.frames[t].numpy(), d.faces, camera=cam, size=(240, 240)) for t in pick]
    tiles.append(render_mesh(b.vertices, b.faces, camera=cam, size=(240, 240)))
    labels = [f"t={t / (len(frames) - 1):.2f}" for t in pick] + ["target"]
    save_png(out / "filmstrip.png", filmstrip(tiles, labels))
    print(f"deformed {Path(args.source).name} towards {Path(args.target).name} in {args.steps} steps: "
          f"{written} {args.format.upper()} frames in {out / 'frames'}, {out / 'filmstrip.png'}, "
          f"{out / 'deformation.npz'}")
    return 0


def _deform_space(args: argparse.Namespace) -> int:
    from shapespace.space import Space
    from shapespace.space.export import export_deformation, export_walk

    space = Space.load(args.source)
    out = Path(args.out)
    kw = {"every": args.every, "fmt": args.format, "n_film": args.filmstrip}
    if args.path and len(args.path) == 1 and args.path[0].endswith(".json"):  # a walk file: replay it exactly
        from shapespace.space.export import read_walk

        if args.from_ or args.to:
            raise InputError("--path", "give either a walk file or --from/--to, not both")
        w = read_walk(args.path[0])
        if w["steps"] is not None and not args.steps_given:
            args.steps = w["steps"]
        space.fem.locate(w["points"])  # inside the space, or a clear error
        if w["source"] is not None:
            lines = export_deformation(space, w["source"], w["points"][-1], out, steps=args.steps, **kw)
        else:
            lines = export_walk(space, w["points"], out, steps=args.steps, **kw)
    elif args.path:
        if args.from_ or args.to:
            raise InputError("--path", "give either --path or --from/--to, not both")
        pts = [space.point(p) for p in args.path]
        if len(pts) < 2:
            raise InputError("--path", "needs at least two points (x,y or landmark names)")
        lines = export_walk(space, np.stack(pts), out, steps=args.steps, **kw)
    else:
        if not (args.from_ and args.to):
            raise InputError(args.source, "give --from LANDMARK and --to LANDMARK|x,y, or --path x,y x,y ...")
        target = args.to if "," not in args.to else space.point(args.to)
        lines = export_deformation(space, args.from_, target, out, steps=args.steps, **kw)
    for line in lines:
        print(line)
    return 0


# -- the exploration space -------------------------------------------------------------------


def cmd_build(args: argparse.Namespace) -> int:
    from shapespace.generators import load_generator
    from shapespace.meshes import load_meshes
    from shapespace.space import Space, SpaceConfig

    cfg = SpaceConfig.paper() if args.paper else SpaceConfig.quick() if args.quick else SpaceConfig()
    if args.config:
        cfg = SpaceConfig.from_dict(_read_json(args.config))
    if args.phi:
        cfg.phi.method = args.phi
    if args.elements is not None:
        if args.elements < 10:
            raise InputError("--elements", "must be at least 10")
        cfg.fem.elements = args.elements
    if args.no_remap:
        cfg.remap = False
    if args.smoothing is not None:
        cfg.flow.smoothing = cfg.switch.flow.smoothing = args.smoothing
    if args.iterations is not None or args.restarts is not None:
        p = _projection_config(args)
        cfg.projection.iterations, cfg.projection.double_every = p.iterations, p.double_every
        cfg.projection.restarts = p.restarts if args.restarts is not None else cfg.projection.restarts
    meshes = load_meshes(args.meshes, up=args.up, forward=args.forward)
    G = load_generator(args.generator, device=_device(args.device))
    space = Space.build(meshes, G, args.out, cfg, generator_id=str(args.generator))
    print(_info_text(space))
    return 0


def _read_json(path: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise InputError(path, f"unreadable JSON ({type(e).__name__})") from None


def _info_text(space) -> str:
    i = space.info()
    s = i["summary"]
    lines = [f"{i['path']}: {i['landmarks']} landmarks, generator {i['generator']['id']}, "
             f"{i['triangles']} facets, {i['edges']} edges, FEM {i['fem_nodes']} nodes / {i['fem_elements']} elements",
             f"  space x in [{i['bounds'][0][0]:.3f}, {i['bounds'][1][0]:.3f}], "
             f"y in [{i['bounds'][0][1]:.3f}, {i['bounds'][1][1]:.3f}]",
             f"  landmarks: {', '.join(i['names'])}"]
    if "projection" in s:
        lines.append(f"  projection fit mean {s['projection']['fit_mean']:.4f} (max {s['projection']['fit_max']:.4f}) "
                     f"of the bbox diagonal")
    if "geodesics" in s:
        lines.append(f"  geodesic/linear energy mean {s['geodesics']['ratio_mean']:.3f}")
    if "cache" in s:
        c = s["cache"]
        lines.append(f"  Dirichlet energy of Phi {c['energy']:.4g}, barycentric baseline {c['baseline_energy']:.4g} "
                     f"(ratio {c['energy_ratio']:.3f})")
    secs = ", ".join(f"{k} {v:.0f}s" for k, v in i["stage_seconds"].items() if v is not None)
    lines.append(f"  stage times: {secs}")
    return "\n".join(lines)


def cmd_info(args: argparse.Namespace) -> int:
    from shapespace.space import Space

    space = Space.load(args.space)
    print(json.dumps(space.info(), indent=2) if args.json else _info_text(space))
    return 0


def cmd_explore(args: argparse.Namespace) -> int:
    from shapespace.explorer.server import make_server
    from shapespace.space import Space

    space = Space.load(args.space)
    try:
        srv = make_server(space, args.host, args.port)
    except OSError as e:
        raise InputError(f"{args.host}:{args.port}", f"cannot listen ({e.strerror or e})") from None
    url = f"http://{args.host}:{srv.server_address[1]}/"
    print(f"shapespace explorer for {args.space}: {url} (Ctrl-C stops it)", flush=True)
    if args.open:
        import webbrowser

        webbrowser.open(url)
    try:
        srv.serve_forever()
    finally:
        srv.server_close()
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from shapespace.evaluation import EvalConfig, evaluate
    from shapespace.generators import available_defaults, load_generator
    from shapespace.space import Space, generator_hash

    space = Space.load(args.space)
    gid = args.generator or str(space.manifest["generator"]["id"])
    if args.generator is None and gid not in available_defaults():
        raise InputError(args.space, f"built with generator {gid!r}: pass it with --generator FILE")
    G = load_generator(gid, device=_device(args.device))
    if generator_hash(G) != space.manifest["generator"]["hash"]:
        raise InputError(gid, f"is not the generator {args.space} was built with (weights differ)")
    cfg = EvalConfig(seed=args.seed)
    if args.quick:
        cfg.paths, cfg.pairs, cfg.switch_edges, cfg.walks = 8, 4, 4, 2
    m = evaluate(space, G, args.out, cfg)
    ls, s2 = m["local_smoothness"], m["shape_to_shape"]
    print(f"evaluated {args.space} -> {Path(args.out) / 'index.md'}, {Path(args.out) / 'metrics.json'}")
    print(f"  local smoothness (mean path energy): ours {ls['ours']['mean']:.5f}, Z-opt {ls['z_opt']['mean']:.5f}, "
          f"Z-linear {ls['z_linear']['mean']:.5f}")
    print(f"  energy of Phi / barycentric baseline {m['energy']['ratio']:.3f}")
    print(f"  switch jump (Chamfer): remapped {m['remapping']['with_remapping']['mean']:.6f}, "
          f"at t=0.5 {m['remapping']['without_remapping']['mean']:.6f}")
    print(f"  shape to shape EMD: ours {s2['emd']['ours']['mean']:.4f}, linear {s2['emd']['z_linear']['mean']:.4f}, "
          f"meshed generator {s2['emd']['generator_meshed']['mean']:.4f}")
    print(f"  seconds per experiment: {m['seconds']} (total {sum(m['seconds'].values()):.0f} s)")
    return 0


# -- shapes ----------------------------------------------------------------------------------


def cmd_shapes(args: argparse.Namespace) -> int:
    from shapespace.shapes import export_family

    paths = export_family(args.category, args.n, args.seed, args.out)
    print(f"wrote {len(paths)} {args.category} meshes and meta.json to {args.out}")
    return 0


# -- generators ------------------------------------------------------------------------------


def cmd_generator_info(args: argparse.Namespace) -> int:
    from shapespace.generators import load_generator

    g = load_generator(args.generator)
    enc = getattr(g, "encoder", None)
    n_enc = sum(p.numel() for p in enc.parameters()) if enc is not None else 0
    n_params = sum(p.numel() for p in g.parameters()) - n_enc
    info = {
        "kind": g.kind,
        "n_points": g.n_points,
        "latent_shape": list(g.latent_shape),
        "latent_std": g.latent_std,
        "parameters": n_params,
        "encoder_parameters": n_enc,
        "config": g.config_dict(),
        "metadata": getattr(g, "metadata", {}),
    }
    print(json.dumps(info, indent=2))
    return 0


def cmd_import_spgan(args: argparse.Namespace) -> int:
    from shapespace.generators import import_spgan, save_generator

    g = import_spgan(args.file, template=args.template)
    out = Path(args.out) if args.out else Path(args.file).with_suffix(".shapespace.pt")
    save_generator(g, out, {"source": str(args.file), "imported_from": "SP-GAN"})
    print(f"imported SP-GAN generator ({g.n_points} points, latent {g.latent_dim}) -> {out}")
    return 0


def cmd_train_generator(args: argparse.Namespace) -> int:
    from shapespace.generators.train import TrainConfig, config_from_json, train_generator

    cfg = config_from_json(Path(args.config).read_text()) if args.config else TrainConfig()
    for name in ("objective", "architecture", "steps", "batch_size", "n_shapes", "seed", "checkpoint_every"):
        v = getattr(args, name)
        if v is not None:
            setattr(cfg, name, v)
    cfg.device = _device(args.device)
    command = "shapespace " + " ".join(sys.argv[1:])
    train_generator(args.source, args.out, cfg, resume=args.resume, up=args.up,
                    forward=args.forward, command=command)
    print(f"wrote generator {args.out} ({cfg.objective}, {cfg.steps} steps)")
    return 0


# -- demo ------------------------------------------------------------------------------------


def cmd_demo(args: argparse.Namespace) -> int:
    from shapespace.demo import run_demo

    for line in run_demo(args.out, n=args.n, seed=args.seed):
        print(line, flush=True)
    if args.explore:
        args.space, args.open = str(Path(args.out) / "chairs.space"), False
        return cmd_explore(args)
    return 0


# -- parser ----------------------------------------------------------------------------------


def _projection_config(args: argparse.Namespace):
    """ProjectionConfig with --iterations / --restarts applied (schedule kept at three levels)."""
    from shapespace.landmarks.projection import ProjectionConfig

    cfg = ProjectionConfig()
    if args.iterations is not None:
        if args.iterations < 1:
            raise InputError("--iterations", "must be at least 1")
        cfg.iterations, cfg.double_every = args.iterations, max(1, args.iterations // 3)
    if args.restarts is not None:
        if args.restarts < 1:
            raise InputError("--restarts", "must be at least 1")
        cfg.restarts = args.restarts
    return cfg


def _projection_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--iterations", type=int, help="projection iterations (default 300)")
    p.add_argument("--restarts", type=int, help="projection restarts (default 4)")


def _mesh_input_args(p: argparse.ArgumentParser) -> None:
    """--up, --forward (how input meshes are oriented) and --device, shared by the subcommands."""
    p.add_argument("--up", choices=["y", "z"], default="y", help="up axis of the input meshes")
    p.add_argument("--forward", choices=["-z", "+z", "+x", "-x"], default="-z",
                   help="the way the input meshes face once y is up (turned to -z)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="shapespace",
        description="Explorable 2D mesh deformation spaces from pre-trained point-cloud generators.",
    )
    p.add_argument("--version", action="version", version=f"shapespace {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("shapes", help="export a procedural shape family (OBJ + meta.json)")
    s.add_argument("category", help="chair, table or airplane")
    s.add_argument("-n", type=int, default=50, help="number of shapes (default 50)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True, help="output folder")
    s.set_defaults(func=cmd_shapes)

    g = sub.add_parser("generator", help="inspect or import generators")
    gsub = g.add_subparsers(dest="generator_command", metavar="ACTION")
    gi = gsub.add_parser("info", help="describe a generator (default name or checkpoint)")
    gi.add_argument("generator", help="chair, table, airplane or a checkpoint file")
    gi.set_defaults(func=cmd_generator_info)
    gs = gsub.add_parser("import-spgan", help="convert the SP-GAN authors' generator weights")
    gs.add_argument("file", help="their .pth checkpoint (state dict, or dict with G_model)")
    gs.add_argument("--template", help="their template/balls/N.xyz sphere sampling")
    gs.add_argument("--out", help="output checkpoint (default FILE.shapespace.pt)")
    gs.set_defaults(func=cmd_import_spgan)

    t = sub.add_parser("train-generator", help="train a generator on meshes or a procedural family")
    t.add_argument("source", help="a mesh folder/file, or a category: chair, table, airplane")
    t.add_argument("--out", required=True, help="output checkpoint (.pt)")
    t.add_argument("--objective", choices=["vae", "gan"], help="training objective (default vae)")
    t.add_argument("--architecture", choices=["stylesphere", "spgan"], help="generator (default stylesphere)")
    t.add_argument("--steps", type=int)
    t.add_argument("--batch-size", type=int)
    t.add_argument("--n-shapes", type=int, help="procedural families: training shapes to generate")
    t.add_argument("--seed", type=int)
    t.add_argument("--checkpoint-every", type=int)
    t.add_argument("--config", help="JSON file of TrainConfig fields")
    t.add_argument("--resume", action="store_true", help="continue from OUT.train.pt")
    _mesh_input_args(t)
    t.set_defaults(func=cmd_train_generator)

    lm = sub.add_parser("landmarks", help="project meshes, embed them in 2D, geodesics on every edge")
    lm.add_argument("meshes", nargs="+", help="mesh files and/or folders (>= 4 meshes)")
    lm.add_argument("--generator", default="chair", help="a default name or a checkpoint file")
    lm.add_argument("--out", required=True, help="stage directory (resumed if it exists)")
    lm.add_argument("--paper", action="store_true", help="the paper's (slow) iteration counts")
    _mesh_input_args(lm)
    lm.set_defaults(func=cmd_landmarks)

    se = sub.add_parser("select", help="choose landmarks from a large collection (supplement A.8)")
    se.add_argument("collection", help="a folder of meshes")
    se.add_argument("--start", required=True, help="comma-separated file names of hand-picked start shapes")
    se.add_argument("--n", type=int, default=50, help="landmarks to select (start shapes included)")
    se.add_argument("--k", type=int, default=200, help="retrieve among the k nearest of an anchor")
    se.add_argument("--temperature", type=float, default=1.0, help="softmax temperature gamma")
    se.add_argument("--seed", type=int, default=0)
    _projection_args(se)
    se.add_argument("--generator", default="chair")
    se.add_argument("--out", required=True, help="output folder (its cache/ is resumed)")
    _mesh_input_args(se)
    se.set_defaults(func=cmd_select)

    bd = sub.add_parser("build", help="build an exploration space (.space) from landmark meshes")
    bd.add_argument("meshes", nargs="+", help="mesh files and/or folders (>= 4 meshes)")
    bd.add_argument("--generator", default="chair", help="a default name or a checkpoint file")
    bd.add_argument("--out", required=True, help="the .space directory (resumed / updated if it exists)")
    bd.add_argument("--phi", choices=["nodal", "mlp"], help="how Phi is optimised (default nodal)")
    bd.add_argument("--elements", type=int, help="FEM elements over the space (default 2400)")
    bd.add_argument("--no-remap", action="store_true", help="keep the geodesics' own parametrisation")
    bd.add_argument("--smoothing", type=float, help="RBF smoothing lambda of the flow (default 15)")
    bd.add_argument("--quick", action="store_true", help="short fits and a coarse FEM (the demo's settings)")
    bd.add_argument("--paper", action="store_true", help="the paper's (slow) settings")
    bd.add_argument("--config", help="JSON file of a full SpaceConfig (as in a manifest's config)")
    _projection_args(bd)
    _mesh_input_args(bd)
    bd.set_defaults(func=cmd_build)

    inf = sub.add_parser("info", help="summarise a .space")
    inf.add_argument("space")
    inf.add_argument("--json", action="store_true")
    inf.set_defaults(func=cmd_info)

    df = sub.add_parser("deform", help="deform meshes: mesh to mesh, or along walks in a .space")
    df.add_argument("source", help="the mesh to deform, or a .space directory")
    df.add_argument("target", nargs="?", help="the mesh it deforms towards (mesh-to-mesh mode)")
    df.add_argument("--from", dest="from_", help=".space: the source landmark (name or index)")
    df.add_argument("--to", help=".space: the target, a landmark or a point x,y")
    df.add_argument("--path", nargs="+", help=".space: a free-form walk through points x,y (or landmarks)")
    df.add_argument("--generator", default="chair")
    df.add_argument("--out", required=True, help="output folder")
    df.add_argument("--steps", type=int, help="flow steps (default 180, or the walk file's)")
    df.add_argument("--every", type=int, default=10, help="write every k-th frame")
    df.add_argument("--format", choices=["obj", "ply", "off", "stl", "glb"], default="obj")
    df.add_argument("--filmstrip", type=int, default=6, help="frames in the filmstrip")
    df.add_argument("--category", choices=["chair", "table", "airplane"], help="camera preset")
    _projection_args(df)
    _mesh_input_args(df)
    df.set_defaults(func=cmd_deform)

    ex = sub.add_parser("explore", help="serve the interactive explorer of a .space (local web app)")
    ex.add_argument("space")
    ex.add_argument("--port", type=int, default=8080, help="0 picks a free port")
    ex.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    ex.add_argument("--open", action="store_true", help="open the page in the default browser")
    ex.set_defaults(func=cmd_explore)

    ev = sub.add_parser("eval", help="the paper's evaluations on a .space: report/index.md + metrics.json")
    ev.add_argument("space")
    ev.add_argument("--out", required=True, help="report folder")
    ev.add_argument("--generator", help="the generator the space was built with (default: its manifest's)")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--quick", action="store_true", help="fewer paths, pairs and edges")
    ev.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    ev.set_defaults(func=cmd_eval)

    d = sub.add_parser("demo", help="run the main job on the embedded default")
    d.add_argument("--out", default="out/demo")
    d.add_argument("-n", type=int, default=12, help="shapes per category")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--explore", action="store_true", help="then serve the explorer of the demo space")
    d.add_argument("--port", type=int, default=8080)
    d.add_argument("--host", default="127.0.0.1")
    d.set_defaults(func=cmd_demo)
    return p


_POINT = re.compile(r"^-[\d.]")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    # "x,y" points with a negative x ("-0.3,0.1") would read as options; a leading space keeps
    # them values (points are parsed with surrounding spaces stripped)
    argv = [" " + a if _POINT.match(a) and "," in a else a for a in argv]
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not hasattr(args, "func"):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args.func(args) or 0)
    except ShapespaceError as e:
        print(f"shapespace: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("shapespace: interrupted", file=sys.stderr)
        return 130
