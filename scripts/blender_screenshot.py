"""The Blender screenshot of docs/export.md: export a bake folder's Blender file, put the
controller at a point, render the file's camera with Workbench in headless Blender, save the
picture as a 256-colour PNG.

    python scripts/blender_screenshot.py /tmp/bake22 docs/images/export_blender.png 0.05,0.1
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image

from shapespace.portable.blender import export_blender, find_blender

RENDER = """
import sys, bpy
blend, out, x, y = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.open_mainfile(filepath=blend)
scene = bpy.context.scene
bpy.data.objects["shapespace controller"].location = (float(x), float(y), 0.0)
scene.render.engine = "BLENDER_WORKBENCH"
scene.render.resolution_x, scene.render.resolution_y = 1280, 720
scene.render.filepath = out
bpy.ops.render.render(write_still=True)
"""


def main(bake: str, out: str, at: str = "0.05,0.1") -> None:
    x, y = (float(v) for v in at.split(","))
    blender = find_blender()
    with tempfile.TemporaryDirectory() as tmp:
        blend = export_blender(bake, Path(tmp) / "space.blend", blender)
        (Path(tmp) / "render.py").write_text(RENDER)
        png = Path(tmp) / "render.png"
        subprocess.run([blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python",
                        str(Path(tmp) / "render.py"), "--", str(blend), str(png), str(x), str(y)],
                       check=True, capture_output=True, timeout=600)
        im = Image.open(png).convert("RGB")
        im.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(out, optimize=True)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
