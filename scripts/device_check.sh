#!/usr/bin/env bash
# The GPU paths on a CUDA machine, in at most 8 minutes (issue 14, section 2):
#   1. the device: nvidia-smi and torch.cuda.get_device_name
#   2. the `cuda` tests: pytest -m cuda tests/test_cuda.py (every stage on CUDA against the CPU)
#   3. the demo space on CUDA: shapespace shapes chair -n 8, then shapespace build --quick --device cuda
#   4. the generator benchmark on CUDA (benchmarks/bench_generators.py --device cuda)
#   5. the deformation benchmark on CUDA (benchmarks/bench_deform.py --device cuda): flow steps/s
#      beside the paper's 72 steps/s on an RTX 3090
# then a summary: each step's status and seconds, and the headline figures again.
#
# Every step has its own time limit, and all of them together end within 8 minutes (a step
# that would outrun the deadline gets the time left), so one slow step cannot eat the budget.
# A failed step does not stop the next ones; the exit status is 1 if any step failed.
#
#   bash scripts/device_check.sh                 # on a CUDA machine
#   bash scripts/device_check.sh --dry-run       # the same sequence on the CPU, tiny sizes (< 1 min; CI)
#   bash scripts/device_check.sh --wheels DIR    # install missing dependencies from wheels in DIR first
#   bash scripts/device_check.sh --fetch-wheels DIR   # (with network) download those wheels into DIR
#   options: --work DIR (scratch folder, default a new temporary one), --python PY
#
# Python: $PYTHON or --python if given, else the README's `make venv` environment (.venv), else
# python3 / python: the first whose torch sees CUDA (any torch for --dry-run). This checkout's
# src/ is put first on PYTHONPATH, so the check runs this tree's code even where nothing is
# installed (a machine without network: torch from its image, trimesh and imageio-ffmpeg from --wheels;
# ./.whl is used when present).
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT" || exit 2

DRY=0
WHEELS=""
WORK=""
FETCH=""
PY="${PYTHON:-}"
while [ $# -gt 0 ]; do
  case "$1" in
    --dry-run) DRY=1 ;;
    --wheels) WHEELS="${2:?--wheels needs a folder}"; shift ;;
    --work) WORK="${2:?--work needs a folder}"; shift ;;
    --fetch-wheels) FETCH="${2:?--fetch-wheels needs a folder}"; shift ;;
    --python) PY="${2:?--python needs an interpreter}"; shift ;;
    -h|--help) sed -n '2,28p' "$0"; exit 0 ;;
    *) echo "device_check: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done

# the dependencies a machine with torch, numpy, scipy, pillow, scikit-image and tqdm may lack
# (the GPU image of this workplace has those, and no network); versions as in this .venv
WHEEL_PKGS=(trimesh imageio-ffmpeg)

if [ -n "$FETCH" ]; then
  HOSTPY="$ROOT/.venv/bin/python"
  [ -x "$HOSTPY" ] || HOSTPY=python3
  PYVER="${FETCH_PYTHON_VERSION:-3.12}"
  specs=()
  for p in "${WHEEL_PKGS[@]}"; do
    v="$("$HOSTPY" -c "import importlib.metadata as m; print(m.version('$p'))" 2>/dev/null)"
    specs+=("$p${v:+==$v}")
  done
  echo "device_check: downloading ${specs[*]} for CPython $PYVER (x86-64 Linux) into $FETCH"
  exec "$HOSTPY" -m pip download --no-deps --only-binary=:all: --python-version "$PYVER" --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d "$FETCH" "${specs[@]}"
fi

T_START=$SECONDS
DEADLINE=470  # seconds: all steps together, inside the 8 minutes
export PYTHONUNBUFFERED=1 MPLBACKEND=Agg

header() { echo; echo "=== $1 ==="; }

# -- the interpreter ---------------------------------------------------------------------------
has_torch() {
  if [ "$DRY" = 1 ]; then
    "$1" -c "import torch" >/dev/null 2>&1
  else
    "$1" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)" >/dev/null 2>&1
  fi
}
if [ -z "$PY" ]; then
  for c in "$ROOT/.venv/bin/python" python3 python; do
    if command -v "$c" >/dev/null 2>&1 && has_torch "$c"; then PY="$c"; break; fi
  done
fi
if [ -z "$PY" ] || ! has_torch "$PY"; then
  if [ "$DRY" = 1 ]; then
    echo "device_check: no Python with torch found (run \`make venv\`, see README.md)" >&2
  else
    echo "device_check: no Python whose torch sees a CUDA device (tried \$PYTHON, .venv, python3, python);" \
         "this is a check for a CUDA machine: use --dry-run elsewhere" >&2
  fi
  exit 1
fi

if [ -z "$WORK" ]; then
  WORK="$(mktemp -d "${TMPDIR:-/tmp}/device_check.XXXXXX")"
fi
mkdir -p "$WORK" || exit 2
WORK="$(cd "$WORK" && pwd)"

export PYTHONPATH="$ROOT/src${PYTHONPATH:+:$PYTHONPATH}"
[ -z "$WHEELS" ] && [ -d "$ROOT/.whl" ] && WHEELS="$ROOT/.whl"
deps_ok() { "$PY" -c "import numpy, scipy, torch, tqdm, PIL, skimage, trimesh, imageio_ffmpeg, pytest" >/dev/null 2>&1; }
if ! deps_ok && [ -n "$WHEELS" ]; then
  echo "device_check: installing the wheels of $WHEELS into $WORK/site"
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$WORK/site" \
    "$WHEELS"/*.whl || true
  export PYTHONPATH="$PYTHONPATH:$WORK/site"
fi
if ! deps_ok; then
  "$PY" -c "import numpy, scipy, torch, tqdm, PIL, skimage, trimesh, imageio_ffmpeg, pytest" 2>&1 | tail -1 >&2
  echo "device_check: $PY lacks a dependency: run \`make venv\` (README.md), or pass --wheels DIR" \
       "(made by \`bash scripts/device_check.sh --fetch-wheels DIR\` on a machine with network)" >&2
  exit 1
fi

if [ "$DRY" = 1 ]; then
  DEV=cpu
  MODE="dry run: the sequence on the CPU with tiny sizes"
else
  DEV=cuda
  MODE="on CUDA"
fi
THREADS="$(nproc 2>/dev/null || echo 2)"
if [ "$DRY" = 1 ]; then
  # one thread: on a small shared CPU (CI) two threads of torch wait on each other (measured 7x
  # slower under load on 2 cores)
  THREADS=1
  export OMP_NUM_THREADS=1
fi
TIMEOUT_BIN="$(command -v timeout || true)"

declare -a NAMES STATUS SECS
FAILED=0
# run NAME LIMIT CMD...: the command with min(LIMIT, time left before the deadline); its
# output also goes to $RUN_LOG when that is set
RUN_LOG=""
run() {
  local name="$1" limit="$2"; shift 2
  local left=$((DEADLINE - (SECONDS - T_START)))
  [ "$limit" -gt "$left" ] && limit="$left"
  local t0=$SECONDS rc
  local -a limiter=()
  [ -n "$TIMEOUT_BIN" ] && limiter=("$TIMEOUT_BIN" --kill-after=5 "$limit")
  if [ "$limit" -le 0 ]; then
    echo "device_check: no time left for: $name"
    rc=124
  elif [ -n "$RUN_LOG" ]; then
    ${limiter[@]+"${limiter[@]}"} "$@" 2>&1 | tee "$RUN_LOG"
    rc=${PIPESTATUS[0]}
  else
    ${limiter[@]+"${limiter[@]}"} "$@"
    rc=$?
  fi
  local dt=$((SECONDS - t0)) st="ok"
  if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then st="TIMED OUT (limit ${limit} s)"; FAILED=1
  elif [ "$rc" -ne 0 ]; then st="FAILED (exit $rc)"; FAILED=1
  fi
  echo "--- $name: $st, $dt s"
  NAMES+=("$name"); STATUS+=("$st"); SECS+=("$dt")
  return 0
}

echo "device_check ($MODE): $ROOT, python $PY, work folder $WORK, $THREADS threads"

# -- 1. the device -----------------------------------------------------------------------------
header "1/5 device"
if command -v nvidia-smi >/dev/null 2>&1; then
  run "nvidia-smi" 20 nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
else
  echo "nvidia-smi: not on this machine"
fi
run "torch device" 30 "$PY" -c "
import platform, sys, torch
print('python', platform.python_version(), sys.executable)
print('torch', torch.__version__, 'built for CUDA', torch.version.cuda, '| cuda available:', torch.cuda.is_available())
if torch.cuda.is_available():
    p = torch.cuda.get_device_properties(0)
    print('device 0:', torch.cuda.get_device_name(0), f'{p.total_memory / 2**30:.1f} GiB, compute capability {p.major}.{p.minor}')
elif '$DEV' == 'cuda':
    sys.exit('no CUDA device')
"

# -- 2. the cuda tests -------------------------------------------------------------------------
header "2/5 tests: pytest -m cuda"
if [ "$DRY" = 1 ]; then
  # on the CPU: two of them with the CPU standing in for CUDA (the test module's own code runs),
  # the rest skipped as on any machine without a GPU
  run "pytest -m cuda" 40 env SHAPESPACE_CUDA_TESTS_ON_CPU=1 "$PY" -m pytest -m cuda tests/test_cuda.py \
    -p no:cacheprovider -rsxX -k "decode_and_hash or checkpoint_saved"
else
  run "pytest -m cuda" 150 "$PY" -m pytest -m cuda tests/test_cuda.py -p no:cacheprovider -rsxX --durations=5
fi

# -- 3. the demo space -------------------------------------------------------------------------
header "3/5 demo space build ($DEV)"
if [ "$DRY" = 1 ]; then
  N=4
  cat > "$WORK/tiny.json" <<'JSON'
{"projection": {"iterations": 3, "start_points": 256, "max_points": 256, "double_every": 10, "restarts": 1,
                "template_points": 128},
 "geodesics": {"init_nodes": 4, "max_nodes": 4, "subdivide_every": 10, "iterations": 2, "template_points": 128},
 "switch": {"steps": 6, "samples": 64},
 "fem": {"elements": 30},
 "phi": {"coarse_elements": 0, "iterations": 1, "template_points": 256},
 "flow": {"centers": 32}}
JSON
  PRESET=(--config "$WORK/tiny.json")
else
  N=8
  PRESET=(--quick)
fi
rm -rf "$WORK/chairs" "$WORK/chairs.space"
run "shapespace shapes chair -n $N" 30 "$PY" -m shapespace shapes chair -n "$N" --seed 0 --out "$WORK/chairs"
run "shapespace build ${PRESET[0]} --device $DEV" 150 "$PY" -m shapespace build "$WORK/chairs" --generator chair \
  --out "$WORK/chairs.space" "${PRESET[@]}" --device "$DEV" --threads "$THREADS"
run "stage seconds" 20 "$PY" -c "
import json, sys
m = json.load(open(sys.argv[1]))
st = m['stages']
print('stage seconds: ' + ', '.join(f\"{k} {v['seconds']}\" for k, v in st.items()) + f' (total {sum(v[\"seconds\"] for v in st.values()):.1f} s)')
" "$WORK/chairs.space/manifest.json"

# -- 4, 5. the benchmarks ----------------------------------------------------------------------
header "4/5 generator benchmark (benchmarks/bench_generators.py --device $DEV)"
if [ "$DRY" = 1 ]; then
  GEN_ARGS=(--batch 2 --repeats 1 --spgan-batch 1 --spgan-repeats 1 --spgan-points 256)
else
  GEN_ARGS=(--batch 64 --repeats 20 --spgan-batch 16 --spgan-repeats 5)
fi
RUN_LOG="$WORK/bench_generators.txt"
run "bench_generators" 50 "$PY" benchmarks/bench_generators.py --device "$DEV" --threads "$THREADS" "${GEN_ARGS[@]}"

header "5/5 deformation benchmark (benchmarks/bench_deform.py --device $DEV)"
if [ "$DRY" = 1 ]; then
  DEF_ARGS=(--steps 6 --scipy-steps 1 --subdivide 0 --cloud-points 256)
else
  DEF_ARGS=()
fi
RUN_LOG="$WORK/bench_deform.txt"
run "bench_deform" 100 "$PY" benchmarks/bench_deform.py --device "$DEV" --threads "$THREADS" ${DEF_ARGS[@]+"${DEF_ARGS[@]}"}
RUN_LOG=""

# -- summary -----------------------------------------------------------------------------------
header "summary"
for i in "${!NAMES[@]}"; do
  printf '%-48s %-28s %4s s\n' "${NAMES[$i]}" "${STATUS[$i]}" "${SECS[$i]}"
done
grep -h -E "^# generator forward|^(stylesphere|spgan)|^# flow advection|^flow steps/s on" \
  "$WORK/bench_generators.txt" "$WORK/bench_deform.txt" 2>/dev/null
echo "device_check: $((SECONDS - T_START)) s in all ($MODE); work folder $WORK"
exit "$FAILED"
