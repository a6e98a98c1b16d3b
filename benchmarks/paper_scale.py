"""The paper's protocol at its sizes, on the embedded default: chairs-100, tables-50, airplanes-25.

Each space is made as the paper made its own (supplement A.8): a large collection (here the
procedural families, ``shapespace shapes``, seeded, on seeds the shipped generators never saw in
training), landmarks picked from it by the retrieval routine (``shapespace select``: five start
shapes, then softmax sampling among the K nearest), a ``build`` with the defaults, then
``eval``. A fourth space mixes sources: the 2,000 procedural chairs plus the 22 real ones
(``FOLDER:+x``: they face +x, the procedural ones -z), 100 picked, built and drawn.

Every step runs as its own process and prints its wall seconds, CPU seconds and peak resident
memory (``wait4``); a finished step is recorded in ``OUT/steps.json`` and skipped on a rerun
(the script resumes after a kill: an unfinished ``select`` resumes its cache, an unfinished
``build`` its stages). Reports go to ``docs/evaluation_<space>/``.

    python benchmarks/paper_scale.py                       # all four, resumed
    python benchmarks/paper_scale.py --only chairs100 --until build
    python benchmarks/paper_scale.py --print               # the recorded steps only

Take the timings alone on the machine (two heavy jobs on two cores run 2-3x slower each).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REAL_CHAIRS = ROOT.parent / "shared" / "data" / "real" / "chairs"
#: held out: the shipped generators trained on seeds 0..1023
SEED = 1_000_000
STEPS = ("shapes", "select", "build", "eval")


@dataclass(frozen=True)
class Plan:
    """One space of the paper: its family, collection size, landmarks and the retrieval's K.

    K as a share of the collection follows the paper's (K over ShapeNet's category size: chairs
    2000 of 6,778, tables 1500 of 8,436, airplanes 5000 of 4,045, i.e. all of them)."""

    name: str
    category: str
    collection: int
    landmarks: int
    k: int
    real: bool = False  # add the 22 real chairs to the collection
    evaluate: bool = True


PLANS = (
    Plan("chairs100", "chair", 2000, 100, 590),
    Plan("tables50", "table", 1000, 50, 178),
    Plan("airplanes25", "airplane", 500, 25, 499),
    Plan("chairs100_real", "chair", 2000, 100, 590, real=True, evaluate=False),
)


def run_step(cmd: list[str], log: Path, threads: int) -> dict:
    """Run ``cmd`` to the end; its wall and CPU seconds and peak RSS (MB). Exits on failure."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "PYTHONPATH": str(ROOT / "src")}
    t = time.perf_counter()
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT)
        _, status, use = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        sys.exit(f"paper_scale: {' '.join(cmd)} failed (log {log}):\n{log.read_text(errors='replace')[-3000:]}")
    return {"wall_s": round(wall, 1), "cpu_s": round(use.ru_utime + use.ru_stime, 1),
            "peak_mb": round(use.ru_maxrss / 1024, 1), "command": cmd[2:], "finished": time.strftime("%Y-%m-%d %H:%M")}


def commands(plan: Plan, out: Path, threads: int, quick_eval: bool = False) -> dict[str, list[str]]:
    sh = [sys.executable, "-m", "shapespace"]
    coll = out / f"{plan.category}s{plan.collection}"
    picked = out / f"{plan.name}.select"
    space = out / f"{plan.name}.space"
    sources = [str(coll)] + ([f"{REAL_CHAIRS}:+x"] if plan.real else [])
    start = ",".join(f"{plan.category}_{i:04d}" for i in range(5))
    cmds = {
        "shapes": sh + ["shapes", plan.category, "-n", str(plan.collection), "--seed", str(SEED), "--out", str(coll)],
        "select": sh + ["select", *sources, "--start", start, "--n", str(plan.landmarks), "--k", str(plan.k),
                        "--generator", plan.category, "--threads", str(threads), "--out", str(picked)],
        "build": sh + ["build", str(picked / "meshes"), "--generator", plan.category, "--threads", str(threads),
                       "--out", str(space)],
    }
    if plan.evaluate:
        cmds["eval"] = sh + ["eval", str(space), "--threads", str(threads),
                             "--out", str(ROOT / "docs" / f"evaluation_{plan.name}")] + (["--quick"] if quick_eval else [])
    return cmds


def load(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def save(path: Path, record: dict) -> None:
    with tempfile.NamedTemporaryFile("w", dir=path.parent, delete=False, suffix=".tmp") as fh:
        json.dump(record, fh, indent=1)
    os.replace(fh.name, path)


def table(record: dict) -> str:
    rows = ["| space | step | wall s | CPU s | peak MB | finished |", "|---|---|---|---|---|---|"]
    for key, r in record.items():
        name, step = key.split("/")
        rows.append(f"| {name} | {step} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['peak_mb']:.0f} | {r['finished']} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "paper_scale")
    ap.add_argument("--only", help="comma-separated spaces: " + ",".join(p.name for p in PLANS))
    ap.add_argument("--until", choices=STEPS, help="stop each space after this step")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--redo", help="comma-separated SPACE/STEP records to run again")
    ap.add_argument("--print", action="store_true", help="print the recorded steps and stop")
    ap.add_argument("--quick-eval", help="comma-separated spaces whose eval runs with --quick")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rec_path = args.out / "steps.json"
    record = load(rec_path)
    if args.print:
        print(table(record))
        return
    only = set(args.only.split(",")) if args.only else {p.name for p in PLANS}
    unknown = only - {p.name for p in PLANS}
    if unknown:
        sys.exit(f"paper_scale: --only: unknown space {sorted(unknown)[0]!r}")
    redo = set(args.redo.split(",")) if args.redo else set()
    for plan in PLANS:
        if plan.name not in only:
            continue
        quick = plan.name in (args.quick_eval or "").split(",")
        for step, cmd in commands(plan, args.out, args.threads, quick).items():
            key = f"{plan.name}/{step}"
            if step == "shapes" and any(k.endswith("/shapes") and k != key and record[k]["command"] == cmd[2:]
                                        for k in record):
                continue  # the same collection, made for another space
            if key in record and key not in redo:
                continue
            if step == "build" and key in redo:
                shutil.rmtree(args.out / f"{plan.name}.space", ignore_errors=True)
            print(f"{key}: {' '.join(cmd[2:])}", flush=True)
            record[key] = run_step(cmd, args.out / f"{plan.name}.{step}.log", args.threads)
            save(rec_path, record)
            r = record[key]
            print(f"  {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU, peak {r['peak_mb']:.0f} MB", flush=True)
            if step == args.until:
                break
    print(table(record))
    for plan in PLANS:
        sel = args.out / f"{plan.name}.select" / "selection.json"
        if plan.real and plan.name in only and sel.exists():
            picked = json.loads(sel.read_text())["selected"]
            real = [e["name"] for e in picked if Path(e["source"]).resolve().is_relative_to(REAL_CHAIRS.resolve())]
            print(f"{plan.name}: {len(real)} of the {len(picked)} landmarks picked are real chairs"
                  + (f" ({', '.join(real)})" if real else ""))


if __name__ == "__main__":
    main()
