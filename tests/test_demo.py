import json

from shapespace.cli.text import demo_lines
from shapespace.demo import run_demo
from shapespace.testing import tiny_space_config


def test_demo_builds_a_space_and_exports_a_deformation_and_a_walk(tmp_path):
    result = run_demo(tmp_path, n=5, progress=False, config=tiny_space_config())
    lines = demo_lines(result)  # what `shapespace demo` prints
    chair = tmp_path / "chair"
    for f in ("shapes.png", "generator_samples.png", "space_map.png", "deformation/filmstrip.png",
              "deformation/map.png", "walk/filmstrip.png", "walk/map.png", "walk/walk.json"):
        assert (chair / f).stat().st_size > (50 if f.endswith(".json") else 500), f
    assert len(list((chair / "deformation" / "frames").glob("*.obj"))) == 7  # 180 steps, every 30th
    assert (tmp_path / "chairs.space" / "manifest.json").exists()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["space"]["landmarks"] == 5
    assert any("walked" in line for line in lines) and any("energy of Phi" in line for line in lines)
