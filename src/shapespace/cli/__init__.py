"""Command-line interface: a thin layer over the library.

Every subcommand parses arguments, calls library functions and prints what they wrote
(``commands``; sentences in ``text``; options into settings in ``options``). Errors the user
can fix (:class:`~shapespace.errors.ShapespaceError`, bad arguments) print as one line,
``shapespace: error: WHERE: WHAT``, with exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys

from shapespace import __version__
from shapespace.cli import commands as c
from shapespace.cli.options import (
    add_declared,
    collection_args,
    device_arg,
    eval_args,
    fit_bound,
    mesh_input_args,
    out_path,
    preserve_detail_arg,
    preset_of,
    projection_args,
    ray_arg,
    run_option,
    space_args,
    steps_arg,
    threads,
    train_args,
)
from shapespace.errors import ShapespaceError
from shapespace.runtime import keep_freed_memory
from shapespace.space.bake import BakeConfig
from shapespace.space.build import STAGE_NAMES
from shapespace.store.schema import settings


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block): ``shapespace: error: ...``."""

    def error(self, message: str):  # type: ignore[override]
        print(f"shapespace: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def build_parser(preset: str = "default") -> argparse.ArgumentParser:
    """The parser of every subcommand; ``build``'s help shows the settings of ``preset``
    ("default", "quick" or "paper")."""
    p = _Parser(prog="shapespace",
                description="Explorable 2D mesh deformation spaces from pre-trained point-cloud generators.")
    p.add_argument("--version", action="version", version=f"shapespace {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    p.add_argument("--debug", action="store_true", help="show the traceback of an unexpected error")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    s = sub.add_parser("shapes", help="export a procedural shape family (OBJ + meta.json)")
    s.add_argument("category", help="chair, table or airplane")
    run_option(s, "shapes", "-n")
    run_option(s, "seed")
    s.add_argument("--out", type=out_path, required=True, help="output folder")
    s.set_defaults(func=c.cmd_shapes)

    g = sub.add_parser("generator", help="inspect or import generators")
    gsub = g.add_subparsers(dest="generator_command", metavar="ACTION", parser_class=_Parser)
    gi = gsub.add_parser("info", help="describe a generator (default name or checkpoint)")
    gi.add_argument("generator", help="chair, table, airplane or a checkpoint file")
    gi.set_defaults(func=c.cmd_generator_info)
    gs = gsub.add_parser("import-spgan", help="convert the SP-GAN authors' generator weights")
    gs.add_argument("file", help="their .pth checkpoint (state dict, or dict with G_model)")
    gs.add_argument("--template", help="their template/balls/N.xyz sphere sampling")
    gs.add_argument("--out", type=out_path, help="output checkpoint (default FILE.shapespace.pt)")
    gs.set_defaults(func=c.cmd_import_spgan)

    t = sub.add_parser("train-generator", help="train a generator on meshes or a procedural family")
    t.add_argument("source", help="a mesh folder/file, or a category: chair, table, airplane")
    t.add_argument("--out", type=out_path, required=True, help="output checkpoint (.pt)")
    train_args(t)  # TrainConfig's declared settings and --config
    t.add_argument("--resume", action="store_true", help="continue from OUT.train.pt")
    mesh_input_args(t)
    t.set_defaults(func=c.cmd_train_generator)

    def space_build_args(b: argparse.ArgumentParser) -> None:
        b.add_argument("meshes", nargs="+", help="mesh files and/or folders, searched recursively (>= 4 meshes); "
                                                 "PATH:AXIS gives one its own --forward")
        b.add_argument("--generator", default="chair", help="a default name or a checkpoint file")
        b.add_argument("--out", type=out_path, required=True,
                       help="the .space directory (resumed, or updated to new settings, if it exists)")
        space_args(b, preset)
        ray_arg(b)
        mesh_input_args(b)

    settings_usage = ("%(prog)s MESHES... --out DIR [--quick | --paper | --config FILE] [--generator G] [SETTING ...] "
                      "(--help lists every setting with its value under the preset given)")
    bd = sub.add_parser("build", help="build an exploration space (.space) from landmark meshes", usage=settings_usage)
    space_build_args(bd)
    bd.add_argument("--until", choices=STAGE_NAMES, help="stop after this stage (a later build finishes it)")
    bd.set_defaults(func=c.cmd_build)

    lm = sub.add_parser("landmarks", help="the landmark graph only: build --until geodesics", usage=settings_usage)
    space_build_args(lm)
    lm.set_defaults(func=c.cmd_landmarks)

    se = sub.add_parser("select", help="choose landmarks from a large collection (supplement A.8)")
    se.add_argument("collection", nargs="+",
                    help="folders (searched recursively, ShapeNet's layout included) or mesh files; PATH:AXIS "
                         "gives one its own --forward (e.g. real/chairs:+x)")
    se.add_argument("--start", required=True, help="comma-separated start shapes: file names, model ids or paths")
    run_option(se, "landmarks", "--n", help="landmarks to select (start shapes included)")
    run_option(se, "neighbors", "--k")
    run_option(se, "temperature")
    run_option(se, "seed")
    collection_args(se)
    se.add_argument("--generator", default="chair")
    se.add_argument("--out", type=out_path, required=True, help="output folder (its cache/ is resumed)")
    mesh_input_args(se)
    se.set_defaults(func=c.cmd_select)

    inf = sub.add_parser("info", help="summarize a .space (finished or not)")
    inf.add_argument("space")
    inf.add_argument("--json", action="store_true")
    inf.set_defaults(func=c.cmd_info)

    def on_space(name: str, help_: str) -> argparse.ArgumentParser:
        """A subcommand on a built .space that loads the generator it was built with."""
        q = sub.add_parser(name, help=help_)
        q.add_argument("space")
        q.add_argument("--generator", help="the generator the space was built with (default: its manifest's)")
        return q

    lo = on_space("locate", "where in a built .space a mesh sits, and how far from the space it is")
    lo.add_argument("mesh", help="a mesh file (PATH:AXIS: its own --forward)")
    lo.add_argument("--json", action="store_true")
    mesh_input_args(lo)
    lo.set_defaults(func=c.cmd_locate)

    ad = on_space("add", "add landmark meshes to a built .space without a rebuild")
    ad.add_argument("meshes", nargs="+", help="mesh files and/or folders, searched recursively; PATH:AXIS gives "
                                              "one its own --forward")
    ad.add_argument("--max-fit", type=fit_bound,
                    help="refuse a mesh whose projection fit (of the bbox diagonal) is above this (default: twice "
                         "the space's worst landmark fit)")
    mesh_input_args(ad)
    ad.set_defaults(func=c.cmd_add)

    rm = on_space("remove", "remove landmarks from a built .space without a rebuild")
    rm.add_argument("names", nargs="+", help="landmark names, file names or indices")
    device_arg(rm)
    rm.set_defaults(func=c.cmd_remove)

    df = sub.add_parser("deform", help="deform meshes: mesh to mesh, or along walks in a .space")
    df.add_argument("source", help="the mesh to deform, or a .space directory")
    df.add_argument("target", nargs="?", help="the mesh it deforms towards (mesh-to-mesh mode)")
    df.add_argument("--from", dest="from_", help=".space: the source landmark (name or index)")
    df.add_argument("--to", help=".space: the target, a landmark or a point x,y")
    df.add_argument("--path", nargs="+", help=".space: a free-form walk through points x,y (or landmarks)")
    df.add_argument("--generator", default="chair")
    df.add_argument("--out", type=out_path, required=True, help="output folder")
    steps_arg(df)
    run_option(df, "every")
    df.add_argument("--format", choices=["asset", "obj", "ply", "off", "stl", "glb"], default="asset",
                    help="frame files; asset (default): each in its mesh file's own format, vertex order, UVs, "
                         "materials and textures (OBJ for meshes without a file, or read from STL)")
    run_option(df, "filmstrip")
    df.add_argument("--category", choices=["chair", "table", "airplane"], help="camera preset")
    run_option(df, "blend", metavar="FRAMES",
               help=".space walks: cross-fade the two meshes over this many frames at each switch (in walk.glb, "
                    "the filmstrip and walk.npz; 0: the mesh switches at once)")
    preserve_detail_arg(df)
    df.add_argument("--video", metavar="FILE.mp4|FILE.gif",
                    help="also render every frame (not only every k-th) into a video: MP4 (H.264) or GIF, by suffix")
    run_option(df, "video_size", metavar="PIXELS")
    run_option(df, "fps")
    projection_args(df)
    mesh_input_args(df)
    df.set_defaults(func=c.cmd_deform)

    ex = sub.add_parser("explore", help="serve the interactive explorer of a .space (local web app)")
    ex.add_argument("space")
    run_option(ex, "port")
    ex.add_argument("--host", default="127.0.0.1",
                    help="address to bind (default loopback only; another one warns: the token is the only protection)")
    ex.add_argument("--open", action="store_true", help="open the page in the default browser")
    ex.set_defaults(func=c.cmd_explore)

    xp = sub.add_parser("export", help="a .space baked into a static web page (--web) or a Blender file (--blender)")
    xp.add_argument("space")
    xp.add_argument("--web", metavar="DIR", type=out_path,
                    help="write a static web page exploring the space (no server: any static host, or python -m "
                         "http.server)")
    xp.add_argument("--blender", metavar="FILE.blend", type=out_path,
                    help="write a Blender file: a 2D controller drives the landmarks' shape keys (needs Blender)")
    xp.add_argument("--blender-bin", metavar="PATH", help="the Blender to run (default: blender on PATH)")
    xp.add_argument("--walk", metavar="walk.json", help="--blender: keyframe the controller along this walk file")
    for s in settings(BakeConfig):
        add_declared(xp, s, "--bake-" + s.path.replace("_", "-"), dest="bake_" + s.path, default=None,
                     shown=s.default)
    xp.set_defaults(func=c.cmd_export)

    ev = sub.add_parser("eval", help="the paper's evaluations on a .space: report/index.md + metrics.json")
    ev.add_argument("space")
    ev.add_argument("--out", type=out_path, required=True, help="report folder")
    ev.add_argument("--generator", help="the generator the space was built with (default: its manifest's)")
    eval_args(ev)  # --seed, --quick, --shapeflow-steps
    ev.add_argument("--control", choices=["warp"],
                    help="also build the same landmarks under a warped generator G o f (a sibling .space) and "
                         "report both side by side")
    device_arg(ev)
    ev.set_defaults(func=c.cmd_eval)

    d = sub.add_parser("demo", help="run the main job on the embedded default")
    d.add_argument("--out", type=out_path, default="out/demo")
    run_option(d, "landmarks", "-n", default=12, help="shapes per category")
    run_option(d, "seed")
    d.add_argument("--explore", action="store_true", help="then serve the explorer of the demo space")
    run_option(d, "port")
    d.add_argument("--host", default="127.0.0.1")
    d.set_defaults(func=c.cmd_demo)
    return p


_POINT = re.compile(r"^-[\d.]")


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C before or after the command ran
        print("shapespace: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    keep_freed_memory()  # torch's large buffers are reused, not mapped and zeroed again every step
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(preset_of(argv))
    # "x,y" points with a negative x ("-0.3,0.1") would read as options; a leading space keeps
    # them values (points are parsed with surrounding spaces stripped)
    argv = [" " + a if _POINT.match(a) and "," in a else a for a in argv]
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not hasattr(args, "func"):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        threads(args)
        return int(args.func(args) or 0)
    except ShapespaceError as e:
        print(f"shapespace: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("shapespace: interrupted", file=sys.stderr)
        return 130
    except OSError as e:  # the disk is full, a file vanished, permissions changed mid-run
        if args.debug:
            raise
        where = e.filename or "shapespace"
        print(f"shapespace: error: {where}: {e.strerror or type(e).__name__}", file=sys.stderr)
        return 2
    except Exception as e:  # a bug: one line, and how to see more
        if args.debug:
            raise
        print(f"shapespace: error: unexpected {type(e).__name__}: {_one_line(e)} (run with --debug for the "
              "traceback)", file=sys.stderr)
        return 1


def _one_line(e: object, limit: int = 300) -> str:
    s = " ".join(str(e).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


__all__ = ["build_parser", "main"]
