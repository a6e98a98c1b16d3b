"""Typed records (store.records) and the space's typed stage summaries (space.storage.summary)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from shapespace.cli import main
from shapespace.errors import InputError
from shapespace.space import Space
from shapespace.space.storage.summary import CacheSummary, EmbeddingSummary, PhiSummary, SpaceSummary

DATA = Path(__file__).parent / "data"


def test_a_summary_round_trips_and_says_which_field_is_wrong():
    s = SpaceSummary.from_dict({"cache": {"energy": 1.0, "baseline_energy": 2, "energy_ratio": 0.5},
                                "phi": {"method": "nodal", "levels": [{"level": "fine", "iterations": 3,
                                                                       "stopped": "converged",
                                                                       "relative_decrease": None}]}}, "m.json")
    assert isinstance(s.cache, CacheSummary) and s.cache.baseline_energy == 2.0 and s.cache.harmonic_energy is None
    assert isinstance(s.phi, PhiSummary) and s.phi.levels[0].iterations == 3 and s.projection is None
    assert SpaceSummary.from_dict(s.to_dict(), "again") == s  # None fields left out, then read back as None
    for bad, field in (({"cache": {"energy": "high", "baseline_energy": 1.0, "energy_ratio": 1.0}}, "summary.cache.energy"),
                       ({"cache": {"energy": 1.0, "energy_ratio": 1.0}}, "summary.cache.baseline_energy"),
                       ({"phi": {"method": "nodal", "levels": [{"level": "fine"}]}}, "summary.phi.levels[0].iterations"),
                       ({"fem": {"nodes": 3.5, "elements": 1, "boundary_nodes": 1, "element_area": 1.0}}, "summary.fem.nodes"),
                       ({"cache": {"energy": float("nan"), "baseline_energy": 1.0, "energy_ratio": 1.0}}, "summary.cache.energy"),
                       ({"stranger": {}}, "summary.stranger")):
        with pytest.raises(InputError, match=rf"^m.json: damaged manifest \({field.replace('[', '.').replace(']', '.')}"):
            SpaceSummary.from_dict(bad, "m.json")


def test_the_embedding_reports_quality_as_the_summary_declares_it():
    q = {"triangles": 4, "min_angle_deg": 30.0, "mean_min_angle_deg": 40.0, "area_cv": 0.1, "slivers_below_20deg": 0,
         "knn_preserved": 0.5, "snapped_to_hull": [1, 2],
         "before_regularization": {"triangles": 4, "min_angle_deg": 10.0, "mean_min_angle_deg": 20.0, "area_cv": 0.9,
                                   "slivers_below_20deg": 2},
         "regularization": {"steps": 400, "backtracks": 0, "loss_start": 2.0, "loss_end": 1.0}}
    e = EmbeddingSummary.of(q)
    assert e.snapped_to_hull == (1, 2) and e.before_regularization.min_angle_deg == 10.0 and e.placed is None


def test_a_space_whose_summary_is_damaged_is_refused_in_one_line(tmp_path, capsys):
    copy = tmp_path / "v1.space"
    shutil.copytree(DATA / "space_v1.space", copy)
    assert Space.load(copy).manifest.summary.cache is not None  # an old space's summaries read typed
    man = json.loads((copy / "manifest.json").read_text())
    man["summary"]["cache"]["energy"] = "lots"
    (copy / "manifest.json").write_text(json.dumps(man))
    assert main(["info", str(copy)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "summary.cache.energy" in err and "manifest.json" in err
