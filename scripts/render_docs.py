"""Render the documentation pictures of the procedural shape families.

    .venv/bin/python scripts/render_docs.py            # writes docs/images/shapes_{category}.png

Each picture is a grid of the first 12 shapes of the family with seed 0 (the shapes that
``shapespace shapes CATEGORY -n 12 --seed 0`` writes), labelled with name, faces and parts.
It also prints the face and part ranges over 50 shapes that docs/shapes.md quotes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from shapespace.render import default_camera, image_grid, render_mesh, save_png
from shapespace.shapes import CATEGORIES, generate_family


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/images")
    ap.add_argument("-n", type=int, default=12)
    ap.add_argument("--size", type=int, default=240)
    args = ap.parse_args()
    for cat in CATEGORIES:
        shapes = generate_family(cat, args.n, seed=0)
        cam = default_camera(cat)
        tiles = [render_mesh(s.vertices, s.faces, camera=cam, size=(args.size, args.size)) for s in shapes]
        labels = [f"{s.name} {len(s.faces)}f {s.n_parts}p" for s in shapes]
        path = Path(args.out) / f"shapes_{cat}.png"
        save_png(path, image_grid(tiles, ncols=6, labels=labels))
        print(path)
        # the variety quoted in docs/shapes.md: over 50 shapes of the family with seed 0
        fam = generate_family(cat, 50, seed=0)
        faces, parts = [len(s.faces) for s in fam], [s.n_parts for s in fam]
        print(f"{cat}: over 50 shapes {min(faces)}-{max(faces)} faces, {min(parts)}-{max(parts)} parts "
              f"({len(set(parts))} distinct counts)")


if __name__ == "__main__":
    main()
