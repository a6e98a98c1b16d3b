"""The ``.space`` manifest, typed: what a space was made from, checked once when it is read
(``Manifest.parse``) and upgraded from older versions in the same place.

  key            field                                    holds
  format         Manifest.format                          "shapespace-space"
  version        Manifest.version                         VERSION
  generator      GeneratorRecord                          id, weights hash, point count, latent shape
  config         Manifest.config                          the SpaceConfig as stored: the stage hashes
                                                          are of this JSON (``space_config()`` parses it)
  landmarks      LandmarkRecord (n,)                      name, source file, mesh hash, sizes,
                                                          normalization, the file's asset record,
                                                          the hash of its projection's start latent
  provenance     Manifest.provenance                      versions, argv, torch threads, last write
  stages         StageRecord per finished stage           hash, seconds, time, sha256 of its file
  summary        SpaceSummary: a record per finished stage  fit, embedding quality, geodesic ratios,
                                                          energies (``space.storage.summary``)
  history        UpdateRecord per update                  landmarks added or removed (``space.update``)
  derived_from   DerivedFrom                              the space a sibling was derived from
  upgraded_from  Manifest.upgraded_from                   the version a build upgraded it from

Version history: 1 (shapespace 0.1, stage hashes listed by hand, the flow's ``centres`` and a
second flow inside the switch settings); 2 (hashes derived from the stage table). A version-1
manifest is read as version 2 (in memory: loading never writes; the next build writes it).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from shapespace.errors import InputError
from shapespace.meshes.asset import safe_name
from shapespace.meshes.mesh import Normalization
from shapespace.space.config import SpaceConfig, identity_config, migrate_config
from shapespace.space.storage.summary import SpaceSummary
from shapespace.store.stages import StageManifest, StageTable, json_hash

FORMAT = "shapespace-space"
VERSION = 2


def need(ok: bool, where: object, problem: str) -> None:
    """InputError(where, problem) unless ``ok``."""
    if not ok:
        raise InputError(where, problem)


def is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True)
class GeneratorRecord:
    """The generator a space was built with: its id (a shipped name or a file), the hash of
    its weights (``space.inputs.generator_hash``), its point count N and latent shape S."""

    id: str
    hash: str
    n_points: int
    latent_shape: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "hash": self.hash, "n_points": self.n_points, "latent_shape": list(self.latent_shape)}

    @classmethod
    def from_dict(cls, g: object, where: object) -> GeneratorRecord:
        need(isinstance(g, dict), where, "damaged manifest (generator is not an object)")
        need(isinstance(g.get("id"), str), where, "damaged manifest (generator.id is not a string)")
        need(isinstance(g.get("hash"), str), where, "damaged manifest (generator.hash is not a string)")
        need(is_int(g.get("n_points")) and g["n_points"] > 0, where, "damaged manifest (generator.n_points)")
        ls = g.get("latent_shape")
        need(isinstance(ls, list) and ls and all(is_int(x) and x > 0 for x in ls), where,
             "damaged manifest (generator.latent_shape is not a list of sizes)")
        return cls(g["id"], g["hash"], g["n_points"], tuple(ls))


@dataclass(frozen=True, eq=False)  # eq=False: a Normalization holds arrays
class LandmarkRecord:
    """A landmark: its name, source file, mesh hash (``space.inputs.mesh_hash``), vertex and
    face counts, the transform from its file's frame to the working frame, and where it has one
    the record of its file's asset ({"main", "files"}: ``meshes.asset.asset_arrays``)."""

    name: str
    source: str
    hash: str
    n_vertices: int
    n_faces: int
    normalization: Normalization
    asset: dict[str, Any] | None = None
    #: the hash of the latent its projection started from (a ``select`` output's), None: projected from scratch
    start: str | None = None

    def to_dict(self) -> dict[str, Any]:
        rec = {"name": self.name, "source": self.source, "hash": self.hash, "n_vertices": self.n_vertices,
               "n_faces": self.n_faces, "normalization": self.normalization.to_dict()}
        if self.asset is not None:
            rec["asset"] = self.asset
        if self.start is not None:
            rec["start"] = self.start
        return rec

    @classmethod
    def from_dict(cls, m: object, where: object, i: int) -> LandmarkRecord:
        at = f"damaged manifest (landmark {i}"
        need(isinstance(m, dict), where, f"{at} is not an object)")
        for key, ok in (("name", isinstance(m.get("name"), str)), ("source", isinstance(m.get("source"), str)),
                        ("hash", isinstance(m.get("hash"), str)),
                        ("n_vertices", is_int(m.get("n_vertices")) and m["n_vertices"] > 0),
                        ("n_faces", is_int(m.get("n_faces")) and m["n_faces"] > 0),
                        ("normalization", isinstance(m.get("normalization"), dict))):
            need(ok, where, f"{at} has no valid {key})")
        try:
            n = Normalization.from_dict(m["normalization"])
            ok = n.rotation.shape == (3, 3) and n.offset.shape == (3,) and np.isfinite(n.rotation).all() \
                and np.isfinite(n.offset).all() and np.isfinite(n.scale) and n.scale > 0
        except (KeyError, TypeError, ValueError):
            ok = False
        need(ok, where, f"{at} has a damaged normalization)")
        a = m.get("asset")
        if a is not None:  # the file as made; its names are written into export folders: relative only
            names = a.get("files") if isinstance(a, dict) else None
            need(isinstance(names, list) and names and all(isinstance(x, str) and safe_name(x) == x for x in names)
                 and a.get("main") == names[0], where, f"{at} asset)")
        need(m.get("start") is None or isinstance(m["start"], str), where, f"{at} has no valid start)")
        return cls(m["name"], m["source"], m["hash"], m["n_vertices"], m["n_faces"], n, a, m.get("start"))


@dataclass(frozen=True)
class UpdateRecord:
    """One update of a space (``space.update``): "add" or "remove" of the landmarks ``names``,
    when, in how many seconds, the landmark count after it, edges new and kept, facets solved
    and kept; an add also records the files and projection fits of the meshes it added."""

    op: str
    names: tuple[str, ...]
    at: str
    seconds: float
    landmarks: int
    edges_new: int
    edges_kept: int
    facets_solved: int
    facets_kept: int
    sources: tuple[str, ...] | None = None
    fit: tuple[float, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items() if v is not None}

    @classmethod
    def from_dict(cls, h: object, where: object, i: int) -> UpdateRecord:
        try:
            if not isinstance(h, dict) or h.get("op") not in ("add", "remove"):
                raise TypeError
            lists = {k: tuple(h[k]) for k in ("names", "sources", "fit") if h.get(k) is not None}
            return cls(**{**h, **lists})
        except (KeyError, TypeError):
            raise InputError(where, f"damaged manifest (history entry {i})") from None


@dataclass(frozen=True)
class DerivedFrom:
    """The space a sibling was derived from (``space.build.derive_space``), and the stages it kept."""

    space: str
    kept: tuple[str, ...]


@dataclass(kw_only=True)
class Manifest(StageManifest):
    """A ``.space``'s manifest (see the module docstring). ``upgraded``: this read upgraded it
    from an older version (in memory; not stored)."""

    generator: GeneratorRecord
    config: dict[str, Any]
    landmarks: list[LandmarkRecord]
    summary: SpaceSummary = field(default_factory=SpaceSummary)  # typed (the stage directory's is JSON)
    provenance: dict[str, Any] = field(default_factory=dict)
    history: list[UpdateRecord] = field(default_factory=list)
    derived_from: DerivedFrom | None = None
    upgraded_from: int | None = None
    upgraded: bool = field(default=False, compare=False)

    @classmethod
    def parse(cls, man: dict, where: Path, table: StageTable) -> Manifest:
        """The manifest of a stored one whose format and version were checked
        (``store.files.read_manifest``): an older version upgraded, every field checked,
        including that the stages of ``table`` can be hashed (InputError at ``where``)."""
        out = _upgrade(man, where, table) if man["version"] < VERSION else cls.from_dict(man, where)
        try:
            out.stage_hashes(table)
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise InputError(where, f"damaged manifest ({type(e).__name__}: {e})") from None
        return out

    @classmethod
    def from_dict(cls, man: dict, where: object) -> Manifest:
        """A current-version manifest, every field checked (InputError at ``where``)."""
        need(isinstance(man.get("config"), dict), where, "damaged manifest (config is not an object)")
        lms = man.get("landmarks")
        need(isinstance(lms, list) and len(lms) >= 4, where, "damaged manifest (landmarks is not a list of >= 4)")
        hist, prov, dfrom = man.get("history", []), man.get("provenance") or {}, man.get("derived_from")
        need(isinstance(hist, list), where, "damaged manifest (history is not a list)")
        need(isinstance(prov, dict), where, "damaged manifest (provenance is not an object)")
        need(dfrom is None or (isinstance(dfrom, dict) and isinstance(dfrom.get("space"), str)
                               and isinstance(dfrom.get("kept"), list)), where, "damaged manifest (derived_from)")
        need(man.get("upgraded_from") is None or is_int(man["upgraded_from"]), where,
             "damaged manifest (upgraded_from is not an integer)")
        parsed = StageManifest.parse_stages(man, where)
        parsed["summary"] = SpaceSummary.from_dict(parsed["summary"], where)
        out = cls(**parsed, generator=GeneratorRecord.from_dict(man.get("generator"), where),
                  config=man["config"], landmarks=[LandmarkRecord.from_dict(m, where, i) for i, m in enumerate(lms)],
                  provenance=prov, history=[UpdateRecord.from_dict(h, where, i) for i, h in enumerate(hist)],
                  derived_from=None if dfrom is None else DerivedFrom(dfrom["space"], tuple(dfrom["kept"])),
                  upgraded_from=man.get("upgraded_from"))
        out.space_config(str(where))  # the settings parse (each field checked): once, here
        return out

    def to_dict(self) -> dict[str, Any]:
        d = {**super().to_dict(), "generator": self.generator.to_dict(), "config": self.config,
             "landmarks": [m.to_dict() for m in self.landmarks], "provenance": self.provenance}
        if self.history:
            d["history"] = [h.to_dict() for h in self.history]
        if self.derived_from is not None:
            d["derived_from"] = {"space": self.derived_from.space, "kept": list(self.derived_from.kept)}
        if self.upgraded_from is not None:
            d["upgraded_from"] = self.upgraded_from
        return d

    def space_config(self, where: str = "manifest.json") -> SpaceConfig:
        """The settings the space was built with (``SpaceConfig.from_manifest``)."""
        return SpaceConfig.from_manifest(self.config, where)

    @property
    def names(self) -> list[str]:
        """The landmarks' names (n,)."""
        return [m.name for m in self.landmarks]

    @property
    def input_hash(self) -> str:
        """The hash of a space's inputs: its landmark meshes' hashes, in order (with the hash of
        the start latent of those projected from one: they project to other latents)."""
        return json_hash([m.hash if m.start is None else [m.hash, m.start] for m in self.landmarks])

    def stage_hashes(self, table: StageTable) -> dict[str, str]:
        """Each stage's hash: its stored config, generator hash and landmark hashes, through the
        stage table's declarations."""
        # display settings enter at their defaults: changing one reruns nothing (``identity_config``)
        return table.hashes(identity_config(self.config), self.generator.hash, self.input_hash)

    def summary_dict(self) -> dict[str, dict[str, Any]]:
        return self.summary.to_dict()

    def set_summary(self, stage: str, value: Any) -> None:
        self.summary = self.summary.with_stage(stage, value)

    def derive(self, config: SpaceConfig, generator: GeneratorRecord, source: str, kept: tuple[str, ...]) -> Manifest:
        """The manifest of a sibling: these landmarks (and their history) under ``config`` and
        ``generator``, holding this manifest's records and summaries of the stages ``kept``
        (their files are copied by ``space.build.derive_space``)."""
        return replace(self, version=VERSION, config=config.to_dict(), generator=generator,
                       landmarks=list(self.landmarks), provenance=dict(self.provenance), history=list(self.history),
                       derived_from=DerivedFrom(source, tuple(kept)), stages={k: self.stages[k] for k in kept},
                       summary=self.summary.only(kept), upgraded=False)


def _v1_hashes(man: dict) -> dict[str, str]:
    """Stage hashes as version 1 listed them by hand (to recognise its finished stages)."""
    c, g = man["config"], man["generator"]["hash"]
    h = {"meshes": json_hash([m["hash"] for m in man["landmarks"]])}
    h["projection"] = json_hash([h["meshes"], g, c["projection"], c["projection_chunk"]])
    h["distances"] = json_hash([h["projection"]])
    h["embedding"] = json_hash([h["distances"], c["embedding"]])
    h["geodesics"] = json_hash([h["embedding"], h["projection"], c["geodesics"], c["geodesic_chunk"]])
    h["switch"] = json_hash([h["geodesics"], h["meshes"], c["switch"], c["remap"]])
    h["fem"] = json_hash([h["embedding"], c["fem"]])
    h["phi"] = json_hash([h["fem"], h["switch"], c["phi"]])
    h["cache"] = json_hash([h["phi"], g])
    return h


def _upgrade(man: dict, where: Path, table: StageTable) -> Manifest:
    """A version-1 manifest as version 2: the config under today's names, and every stage that
    was up to date under version 1 recorded with its version-2 hash (files are unchanged).

    The switch points were computed with the switch settings' own flow; when that flow
    differed from the space's flow (possible only through a hand-written config), the switch
    stage and those after it are left to rerun."""
    try:
        old = _v1_hashes(man)
        cfg = man["config"]
        new_cfg = SpaceConfig.from_manifest(cfg, str(where)).to_dict()
        same_flow = migrate_config({"flow": cfg["switch"].get("flow", cfg["flow"])})["flow"] == \
            migrate_config({"flow": cfg["flow"]})["flow"]
    except (KeyError, TypeError, AttributeError) as e:
        raise InputError(where, f"damaged version-1 manifest ({type(e).__name__}: {e})") from None
    up = Manifest.from_dict({**man, "version": VERSION, "config": new_cfg, "upgraded_from": man["version"]}, where)
    new = up.stage_hashes(table)
    stages = {}
    for name in table.names:
        rec = up.stages.get(name)
        if rec is None or rec.hash != old[name] or (name == "switch" and not same_flow):
            break  # this stage and everything after it reruns
        stages[name] = replace(rec, hash=new[name])
    up.stages = stages
    up.upgraded = True
    return up


__all__ = ["FORMAT", "VERSION", "DerivedFrom", "GeneratorRecord", "LandmarkRecord", "Manifest", "UpdateRecord"]
