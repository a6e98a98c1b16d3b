"""The settings of one run that are not part of a space (``RunOptions``: steps, blend, port,
...), declared once as a space's are (``store.schema.option``).

``check_option(name, value, where)`` checks a value a user sent (a request's JSON field, a
parsed argument) against the declaration of ``name`` (``store.schema.check_setting``, which
checks a space setting by its dotted path the same way). The command line derives its
arguments from the same declarations (``cli.options``), so the CLI and the explorer accept the
same values. This module stands below ``space``: it knows no space setting.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from shapespace.deform.paths import WALK_STEPS
from shapespace.render.video import FPS_RANGE, SIZE_RANGE, VIDEO_SIZE
from shapespace.store.schema import MAX_ITERATIONS, MAX_SEED, Setting, check_setting, declared_in, option

#: Upper bounds of counts, each the largest that still fits in memory and ends in hours:
#: flow steps of a deformation or walk (its frames are kept: 10 000 steps of a 20 000-vertex
#: mesh are 2.4 GB in float32; a minute at 60 frames per second is 3600); filmstrip tiles (240
#: pixels each, side by side: 7680 pixels); torch's CPU threads (more than the largest machines'
#: cores only slow it down, and a thread count in the millions crashes the OpenMP runtime);
#: shapes a procedural family exports; landmarks of one space (the paper's largest has 100;
#: a space's geodesics grow with its Delaunay edges, about 3 a landmark).
MAX_STEPS = 10_000
MAX_FILMSTRIP = 32
MAX_THREADS = 256
MAX_SHAPES = 10_000
MAX_LANDMARKS = 1000
#: points of a walk (a walk file's, an exported walk's): a minute of drawing at 60 moves a
#: second is 3600; each point is located in the FEM and resampled along the path
MAX_WALK_POINTS = 10_000


@dataclass(frozen=True)
class RunOptions:
    """One run's settings beside the space's; the defaults are the command line's."""

    steps: int = option(WALK_STEPS, lo=1, hi=MAX_STEPS, help="flow steps")
    every: int = option(10, lo=1, hi=MAX_STEPS, help="write every k-th frame (and the last)")
    filmstrip: int = option(6, lo=1, hi=MAX_FILMSTRIP, help="frames in the filmstrip")
    blend: int = option(0, lo=0, hi=MAX_STEPS,
                        help="walks: cross-fade the two meshes over this many frames at each switch (0: the mesh "
                             "switches at once)")
    video_size: int = option(VIDEO_SIZE[0], lo=SIZE_RANGE[0], hi=SIZE_RANGE[1], help="the video's width and height")
    fps: int = option(30, lo=FPS_RANGE[0], hi=FPS_RANGE[1], help="the video's frames per second")
    port: int = option(8080, lo=0, hi=65535, help="the explorer's port (0 picks a free port)")
    threads: int | None = option(None, lo=1, hi=MAX_THREADS, help="CPU threads for torch")
    shapes: int = option(50, lo=1, hi=MAX_SHAPES, help="number of shapes")
    landmarks: int = option(50, lo=1, hi=MAX_LANDMARKS, help="landmarks")
    neighbors: int = option(200, lo=1, hi=100_000, help="retrieve among the k nearest of an anchor")
    temperature: float = option(1.0, lo=0, hi=1e6, above=True, help="softmax temperature gamma")
    chunk: int = option(32, lo=1, hi=10_000, help="meshes per resumable chunk")
    refine_steps: int = option(10, lo=0, hi=MAX_ITERATIONS,
                               help="refinement steps after the encoder (0: the encoder alone)")
    seed: int = option(0, lo=0, hi=MAX_SEED, help="random seed")


def declared(name: str) -> Setting:
    """The declaration of the run option ``name`` ("steps")."""
    return declared_in(RunOptions, name)


def check_option(name: str, value: object, where: str | None = None) -> Any:
    """``value`` if the declaration of the run option ``name`` allows it, else an InputError
    naming ``where`` (``store.schema.check_setting``; a space setting: ``check_setting(SpaceConfig, ...)``)."""
    return check_setting(RunOptions, name, value, where)


__all__ = ["MAX_FILMSTRIP", "MAX_LANDMARKS", "MAX_WALK_POINTS", "MAX_SHAPES", "MAX_STEPS", "MAX_THREADS", "RunOptions", "check_option",
           "declared"]
