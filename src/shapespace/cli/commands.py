"""The subcommands: each parses its arguments into library calls and prints what was written."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import webbrowser
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from shapespace.cli import text
from shapespace.cli.options import (
    check_out,
    collection_projection,
    device,
    ingest_options,
    mesh_inputs,
    projection_options,
    space_config,
    train_config,
)
from shapespace.deform.flow import FlowConfig
from shapespace.deform.paths import deform_between
from shapespace.demo import run_demo
from shapespace.errors import InputError
from shapespace.evaluation import EvalConfig, evaluate
from shapespace.explorer.server import make_server
from shapespace.generators import import_spgan, load_generator, save_generator
from shapespace.generators.train import train_generator
from shapespace.landmarks.collection import collection_name, find_mesh_inputs, mesh_input
from shapespace.landmarks.projection import ProjectionConfig, has_encoder
from shapespace.landmarks.selection import project_collection, select_landmarks, selection_starts, write_selection
from shapespace.meshes import load_mesh
from shapespace.options import declared
from shapespace.portable.blender import export_blender, find_blender
from shapespace.portable.web import write_page
from shapespace.render import default_camera, fit_camera
from shapespace.render.video import check_video
from shapespace.shapes import export_family
from shapespace.space.bake import BakeConfig, bake_space
from shapespace.space.bake_folder import write_bake
from shapespace.space.build import STAGE_NAMES, build_space, check_space_out, space_dir
from shapespace.space.export import export_deformation, export_walk, read_walk, write_deformation
from shapespace.space.space import Space
from shapespace.space.storage.inputs import generator_hash, space_generator
from shapespace.space.update import add_landmarks, remove_landmarks
from shapespace.store.executors import make_executor
from shapespace.store.files import prepare_output_dir, prepare_output_file

log = logging.getLogger(__name__)

# -- landmarks and spaces ----------------------------------------------------------------------


def cmd_build(args: argparse.Namespace) -> int:
    cfg = space_config(args)
    device(cfg.flow.device, f"{args.config}: flow.device")  # a config file's device: this machine has it
    inputs = mesh_inputs(args, args.meshes)  # PATH:AXIS: a bad axis is refused before any work
    check_out(args.out, [str(p) for p, _ in inputs])
    check_space_out(args.out)
    prepare_output_dir(args.out)  # before any long work
    meshes = _space_meshes(args, inputs)
    G = load_generator(args.generator, device=device(args.device))
    # the meshes of a `select` output: their projections refine the collection's latents
    starts = selection_starts([m.source for m in meshes], generator_hash(G))
    if starts is not None:
        log.info("projection: refining the collection latents of %d selected meshes", len(meshes))
    executor = make_executor(getattr(args, "ray", None))
    try:
        man = build_space(meshes, G, args.out, cfg, generator_id=str(args.generator), until=args.until,
                          executor=executor, other_inputs=False, starts=starts)
    finally:
        executor.close()
    if args.until is not None and args.until != "cache":
        print(text.partial_text(args.out, man))
    else:
        print(text.space_text(Space.load(args.out)))
    return 0


def cmd_landmarks(args: argparse.Namespace) -> int:
    """The old landmark stage: ``build --until geodesics`` (a partial .space)."""
    args.until = "geodesics"
    return cmd_build(args)


def cmd_info(args: argparse.Namespace) -> int:
    man = space_dir(args.space).read_manifest()
    if man.stages and not set(STAGE_NAMES) <= set(man.stages) and not args.json:
        print(text.partial_text(args.space, man))  # unfinished: say what is there and what is not
        return 0
    space = Space.load(args.space)  # finished: checked completely, every problem named
    info = space.info()
    print(json.dumps(info.to_dict(), indent=2) if args.json else text.info_text(info))
    return 0


def _space_meshes(args: argparse.Namespace, inputs: list[tuple[Path, str]]) -> list:
    """The meshes of ``inputs`` (``mesh_inputs``: each with its forward axis), folders searched
    recursively, each mesh named by ``collection_name`` (ShapeNet's model files are all called
    model_normalized: they are named by model)."""
    meshes = [load_mesh(f, up=args.up, forward=fw) for f, fw in find_mesh_inputs(inputs)]
    for m in meshes:
        m.name = collection_name(m.source)
    return meshes


def cmd_locate(args: argparse.Namespace) -> int:
    path, forward = mesh_input(args.mesh, args.forward)
    space = Space.load(args.space)
    mesh = load_mesh(path, up=args.up, forward=forward)
    G = space_generator(space.manifest.generator, args.space, args.generator, device=device(args.device))
    loc = space.locate(mesh, G)
    print(json.dumps(loc.to_dict(), indent=2) if args.json else text.location_text(args.mesh, loc))
    return 0


def cmd_add(args: argparse.Namespace) -> int:
    inputs = mesh_inputs(args, args.meshes)
    man = space_dir(args.space).read_manifest()
    meshes = _space_meshes(args, inputs)
    G = space_generator(man.generator, args.space, args.generator, device=device(args.device))
    man = add_landmarks(args.space, meshes, G, max_fit=args.max_fit)
    print(text.update_text(args.space, man.history[-1]))
    print(text.space_text(Space.load(args.space)))
    return 0


def cmd_remove(args: argparse.Namespace) -> int:
    man = space_dir(args.space).read_manifest()
    G = space_generator(man.generator, args.space, args.generator, device=device(args.device))
    man = remove_landmarks(args.space, args.names, G)
    print(text.update_text(args.space, man.history[-1]))
    print(text.space_text(Space.load(args.space)))
    return 0


def cmd_select(args: argparse.Namespace) -> int:
    inputs = mesh_inputs(args, args.collection)  # PATH:AXIS: a bad axis is refused before any work
    check_out(args.out, [str(p) for p, _ in inputs], "the selection", inside=True)
    prepare_output_dir(args.out)
    items = find_mesh_inputs(inputs)  # (file, its forward axis): the axis travels with the file
    files = [f for f, _ in items]
    keys = [{f.name, f.stem, collection_name(f), str(f), f.as_posix()} for f in files]
    start_files = []
    for s in args.start.split(","):
        s = s.strip()
        hits = [i for i, k in enumerate(keys) if s in k or (s and str(files[i]).endswith("/" + s))]
        if not hits:
            raise InputError(s, f"start shape not found in {', '.join(args.collection)}")
        start_files.append(str(files[hits[0]]))
    G = load_generator(args.generator, device=device(args.device))
    executor = make_executor(args.ray)
    try:
        col = project_collection([(str(f), fw) for f, fw in items], G, Path(args.out) / "cache",
                                 collection_projection(args, G),
                                 chunk=args.chunk, generator_id=str(args.generator), ingest=ingest_options(args),
                                 executor=executor)
    finally:
        executor.close()
    for sk in col["skipped"]:
        if sk["source"] in start_files:
            raise InputError(sk["source"], f"start shape cannot be used: {sk['reason']}")
    start = [col["sources"].index(f) for f in start_files]
    try:
        chosen = select_landmarks(col["distances"], start, args.n, args.k, args.temperature, args.seed)
    except ValueError as e:
        raise InputError("select", str(e)) from None
    settings = {"collection": [str(c) for c in args.collection], "start": args.start, "n": args.n, "k": args.k,
                "temperature": args.temperature, "seed": args.seed, "generator": str(args.generator),
                "generator_hash": generator_hash(G), "up": args.up, "forward": args.forward,
                "projection": args.projection if has_encoder(G) else "full"}
    mdir = write_selection(args.out, col, chosen, settings)
    print(text.selection_text(len(chosen), len(files), col["skipped"], mdir, Path(args.out)))
    return 0


# -- deformations ------------------------------------------------------------------------------


def cmd_deform(args: argparse.Namespace) -> int:
    device(args.device)  # a bad device is refused before any work, with a space or two meshes
    # PATH:AXIS meshes (a .space directory exists: it is taken whole); a bad axis refused here
    inputs = mesh_inputs(args, [t for t in (args.source, args.target) if t is not None])
    args.steps_given = args.steps is not None
    if args.steps is None:
        args.steps = declared("steps").default
    if args.video is not None:  # a bad name or option fails before any work
        check_video(args.video, args.fps, (args.video_size, args.video_size))
    prepare_output_dir(args.out)
    if Path(args.source).is_dir() and space_dir(args.source).exists():
        return _deform_space(args)
    if args.target is None:
        raise InputError(args.source, "mesh-to-mesh deformation needs a TARGET mesh (or pass a .space directory)")
    if args.path or args.from_ or args.to:
        raise InputError(args.source, "--from/--to/--path need a .space directory as the first argument")
    (src, src_fw), (dst, dst_fw) = inputs
    a = load_mesh(src, up=args.up, forward=src_fw)
    b = load_mesh(dst, up=args.up, forward=dst_fw)
    G = load_generator(args.generator, device=device(args.device))
    flow = FlowConfig(preserve_detail=args.preserve_detail)
    d = deform_between(a, b, G, steps=args.steps, flow=flow, projection=projection_options(args, ProjectionConfig()))
    out = Path(args.out)
    # the filmstrip in the working frame: the chosen frames side by side, then the target
    cam = default_camera(args.category) if args.category else fit_camera(d.frames.numpy().reshape(-1, 3))
    ex = write_deformation(d, out, cam, args.every, args.format, args.filmstrip, target=(b, "target"),
                           video=args.video, video_size=(args.video_size, args.video_size), fps=args.fps, progress=True)
    video = f", {args.video}" if args.video is not None else ""
    print(f"deformed {Path(args.source).name} towards {Path(args.target).name} in {args.steps} steps: "
          f"{text.frames_phrase(len(ex.frames), args.format)} in {out / 'frames'}, {ex.files['filmstrip']}, "
          f"{ex.files['npz']}{video}")
    return 0


def _deform_space(args: argparse.Namespace) -> int:
    space = Space.load(args.source)
    if args.device is not None:  # where the flow runs (how the space is shown, not what it is)
        space.config = space.config.with_options(flow={"device": device(args.device)})
    kw = {"every": args.every, "fmt": args.format, "n_film": args.filmstrip, "video": args.video,
          "video_size": (args.video_size, args.video_size), "fps": args.fps, "progress": True}
    if args.path and len(args.path) == 1 and args.path[0].endswith(".json"):  # a walk file: replay it exactly
        if args.from_ or args.to:
            raise InputError("--path", "give either a walk file or --from/--to, not both")
        w = read_walk(args.path[0])
        steps = w["steps"] if w["steps"] is not None and not args.steps_given else args.steps
        space.fem.locate(w["points"])  # inside the space, or a clear error
        if w["source"] is not None:
            ex = export_deformation(space, w["source"], w["points"][-1], args.out, steps=steps, **kw)
            print(text.deformation_text(ex, _point_name(w["points"][-1]), args.format))
        else:
            ex = export_walk(space, w["points"], args.out, steps=steps, blend=args.blend, **kw)
            print(text.walk_text(ex, len(w["points"]), args.format))
    elif args.path:
        if args.from_ or args.to:
            raise InputError("--path", "give either --path or --from/--to, not both")
        pts = [space.point(p) for p in args.path]
        if len(pts) < 2:
            raise InputError("--path", "needs at least two points (x,y or landmark names)")
        ex = export_walk(space, np.stack(pts), args.out, steps=args.steps, blend=args.blend, **kw)
        print(text.walk_text(ex, len(pts), args.format))
    else:
        if not (args.from_ and args.to):
            raise InputError(args.source, "give --from LANDMARK and --to LANDMARK|x,y, or --path x,y x,y ...")
        point, k = space.resolve(args.to)
        ex = export_deformation(space, args.from_, args.to, args.out, steps=args.steps, **kw)
        print(text.deformation_text(ex, space.names[k] if k is not None else _point_name(point), args.format))
    return 0


def _point_name(p) -> str:
    return f"({p[0]:.3f}, {p[1]:.3f})"


# -- handing a space on -------------------------------------------------------------------------


def cmd_export(args: argparse.Namespace) -> int:
    if not (args.web or args.blender):
        raise InputError("export", "give --web DIR and/or --blender FILE.blend")
    if args.walk and not args.blender:
        raise InputError("--walk", "keyframes the Blender file's controller: give --blender too")
    blender = find_blender(args.blender_bin) if args.blender else None  # before any work
    walk = read_walk(args.walk) if args.walk else None
    if args.blender:
        if not args.blender.endswith(".blend"):
            raise InputError(args.blender, "a Blender file's name ends in .blend")
        prepare_output_file(args.blender)
    space = Space.load(args.space)
    if walk is not None:
        space.fem.locate(walk["points"])  # inside the space, or a clear error
    if args.web:
        web = Path(args.web)
        check_space_out(web)  # not inside a space (its updates replace files)
        if web.resolve() == Path(args.space).resolve():
            raise InputError("--web", f"{web} is the space itself: give the page a folder of its own")
        if web.is_dir() and any(web.iterdir()) and not (web / "space.json").is_file():
            raise InputError("--web", f"{web} holds other files: give the page an empty folder (or an earlier page's)")
    cfg = BakeConfig(**{k[5:]: v for k, v in vars(args).items() if k.startswith("bake_") and v is not None})
    bake = bake_space(space, cfg)
    with tempfile.TemporaryDirectory(prefix="shapespace-bake-") as tmp:
        folder = Path(args.web) if args.web else Path(tmp) / "bake"
        write_bake(space, bake, folder)
        e = bake.error_summary()
        budget = "within" if bake.within_budget() else "OVER"
        print(f"baked {args.space} in {bake.seconds:.0f} s (grid steps {min(bake.steps) / space.diameter:.4f}-"
              f"{max(bake.steps) / space.diameter:.4f} of the diameter): vertex error median {100 * e['median']:.3f}%, 99th percentile {100 * e['p99']:.3f}%, "
              f"max {100 * e['max']:.3f}% of the bounding-box diagonal at {e['points']} points ({budget} the "
              f"budget {100 * cfg.median:g}% / {100 * cfg.p99:g}% / {100 * cfg.max:g}%)")
        if args.web:
            write_page(folder)
            size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
            print(f"web page: {folder / 'index.html'} ({size / 2**20:.1f} MB; serve the folder with any static "
                  f"host, e.g. python -m http.server -d {folder})")
        if args.blender:
            out = export_blender(folder, args.blender, blender, walk=walk)
            print(f"Blender file: {out} (move the controller empty over the map)")
    return 0


# -- the explorer and the evaluation -----------------------------------------------------------


def cmd_explore(args: argparse.Namespace) -> int:
    if not getattr(args, "threads", None):
        # the browser drawing the page shares this machine: torch leaves it a core (on 2 cores a
        # drag's server time is lower with 1 thread than with 2 fighting the browser's)
        torch.set_num_threads(max(1, torch.get_num_threads() - 1))
    space = Space.load(args.space)
    try:
        srv = make_server(space, args.host, args.port)
    except OSError as e:
        raise InputError(f"{args.host}:{args.port}", f"cannot listen ({e.strerror or e})") from None
    url = srv.url  # with the launch's token, which the page's API requires
    print(f"shapespace explorer for {args.space}: {url} (Ctrl-C stops it)", flush=True)
    if srv.warning:
        print(f"shapespace: warning: {srv.warning}", file=sys.stderr, flush=True)
    if args.open:
        webbrowser.open(url)
    try:
        srv.serve_forever()
    finally:
        srv.server_close()
    return 0


def eval_config(args: argparse.Namespace) -> EvalConfig:
    """The evaluation preset (``--quick``: ``EvalConfig.quick``, fewer paths, pairs, walks,
    lambda-sweep runs and ShapeFlow steps) with the options."""
    cfg = EvalConfig.quick() if args.quick else EvalConfig()
    steps = getattr(args, "shapeflow_steps", None)
    if steps is not None:
        cfg = replace(cfg, shapeflow=replace(cfg.shapeflow, steps=steps) if steps > 0 else None)
    return replace(cfg, seed=args.seed)


def cmd_eval(args: argparse.Namespace) -> int:
    space = Space.load(args.space)
    G = space_generator(space.manifest.generator, args.space, args.generator, device=device(args.device))
    ev = evaluate(space, G, args.out, eval_config(args), control=args.control)
    print(text.evaluation_text(ev, args.space, args.out))
    return 0


# -- shapes and generators ---------------------------------------------------------------------


def cmd_shapes(args: argparse.Namespace) -> int:
    prepare_output_dir(args.out)
    paths = export_family(args.category, args.n, args.seed, args.out)
    print(f"wrote {len(paths)} {args.category} meshes and meta.json to {args.out}")
    return 0


def cmd_generator_info(args: argparse.Namespace) -> int:
    g = load_generator(args.generator)
    enc = getattr(g, "encoder", None)
    n_enc = sum(p.numel() for p in enc.parameters()) if enc is not None else 0
    info = {
        "kind": g.kind,
        "n_points": g.n_points,
        "latent_shape": list(g.latent_shape),
        "latent_std": g.latent_std,
        "parameters": sum(p.numel() for p in g.parameters()) - n_enc,
        "encoder_parameters": n_enc,
        "config": g.config_dict(),
        "metadata": getattr(g, "metadata", {}),
    }
    print(json.dumps(info, indent=2))
    return 0


def cmd_import_spgan(args: argparse.Namespace) -> int:
    g = import_spgan(args.file, template=args.template)
    out = prepare_output_file(args.out if args.out else Path(args.file).with_suffix(".shapespace.pt"))
    save_generator(g, out, {"source": str(args.file), "imported_from": "SP-GAN"})
    print(f"imported SP-GAN generator ({g.n_points} points, latent {g.latent_dim}) -> {out}")
    return 0


def cmd_train_generator(args: argparse.Namespace) -> int:
    source, forward = mesh_input(args.source, args.forward)  # a category name is no path: kept as it is
    cfg = train_config(args)  # the --config file's (or the defaults) with the options given
    # --device if given, else the config file's (checked by the same rule)
    dev = device(args.device) if args.device is not None else device(cfg.device, f"{args.config}: device")
    cfg = replace(cfg, device=dev)
    prepare_output_file(args.out)
    command = "shapespace " + " ".join(sys.argv[1:])
    trainer = train_generator(str(source), args.out, cfg, resume=args.resume, up=args.up, forward=forward,
                              command=command)
    if trainer.is_main:  # under torchrun, process 0 wrote it
        print(f"wrote generator {args.out} ({cfg.objective}, {cfg.steps} steps)")
    return 0


# -- demo --------------------------------------------------------------------------------------


def cmd_demo(args: argparse.Namespace) -> int:
    prepare_output_dir(args.out)
    for line in text.demo_lines(run_demo(args.out, n=args.n, seed=args.seed)):
        print(line, flush=True)
    if args.explore:
        args.space, args.open = str(Path(args.out) / "chairs.space"), False
        return cmd_explore(args)
    return 0
