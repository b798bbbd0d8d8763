#!/usr/bin/env bash
# The CUDA check of drops (issue 19), one script for a fresh CUDA machine holding only this repository:
#
#   bash bench/gpu_check.sh [--out DIR] [--work DIR] [--wheels DIR] [--budget SECONDS] [--dry-run] [-- DRIVER ARGS]
#
# OUT (default outputs/gpu_check) gets gpu_check.json, gpu_check.md, gpu_check.log and gsplat_build.json; WORK
# (default OUT/work) the demo's artifact store and the parts' partial records.
# 1. preflight: nvidia-smi, python; without a GPU it says "no CUDA device" and dry-runs (no install).
# 2. install (pinned): torch $TORCH_PIN from the package registry (its Linux wheel is the CUDA 13.0 build) unless the
#    python already has a torch that sees the GPU (kept: reinstalling costs minutes; GPU_CHECK_TORCH=pin forces the
#    pin); gsplat $GSPLAT_PIN and whatever of requirements.txt (torch excluded) is not installed yet. --wheels DIR
#    installs from a folder of wheels instead (--no-index), for a machine without network; GPU_CHECK_PIP_TARGET=DIR
#    installs into DIR (put first on PYTHONPATH) where the python's site-packages cannot be written.
# 3. gsplat's CUDA extension: the registry's gsplat is a py3-none-any wheel whose kernels JIT-compile with nvcc at
#    first use (minutes, once; cached in ~/.cache/torch_extensions); built here, for this card's arch only, with a
#    timeout, and timed (OUT/gsplat_build.json). nvcc's CUDA major must match torch.version.cuda.
# 4. bench/gpu_check.py: env, cuda tests, gsplat vs CPU kernel, timings, the paper-profile demo, each part with its
#    own timeout inside the --budget (default 470 s from the start of this script); report OUT/gpu_check.{json,md}.
set -uo pipefail
cd "$(dirname "$0")/.." || exit 2

TORCH_PIN=2.11.0
GSPLAT_PIN=1.5.3
PY=${PYTHON:-python3}
OUT=outputs/gpu_check
WORK=
WHEELS=${GPU_CHECK_WHEELS:-}
BUDGET=470
BUILD_TIMEOUT=${GPU_CHECK_BUILD_TIMEOUT:-300}
DRY=0
DRIVER_ARGS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --out) OUT=$2; shift 2 ;;
    --work) WORK=$2; shift 2 ;;
    --wheels) WHEELS=$2; shift 2 ;;
    --budget) BUDGET=$2; shift 2 ;;
    --dry-run) DRY=1; shift ;;
    --) shift; DRIVER_ARGS=("$@"); break ;;
    *) echo "gpu_check.sh: unknown argument '$1' (see the header of bench/gpu_check.sh)" >&2; exit 2 ;;
  esac
done
T0=$(date +%s)
DEADLINE=$((T0 + BUDGET))
mkdir -p "$OUT"
WORK=${WORK:-$OUT/work}
exec > >(tee "$OUT/gpu_check.log") 2>&1
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
step() { echo "[gpu_check +$(( $(date +%s) - T0 ))s] $*"; }

TARGET=${GPU_CHECK_PIP_TARGET:-}  # a folder to install into (then on PYTHONPATH) where site-packages is read-only
[ -n "$TARGET" ] && export PYTHONPATH="$TARGET:$PYTHONPATH"
pip_install() {  # pip install ARGS..., from the wheel folder when one is given
  local opts=(-q)
  [ -n "$WHEELS" ] && opts+=(--no-index --find-links "$WHEELS")
  [ -n "$TARGET" ] && opts+=(--no-deps --target "$TARGET")  # --target ignores what is installed: no deps
  "$PY" -m pip install "${opts[@]}" "$@"
}

install_torch() {
  local have
  have=$("$PY" -c "import torch; print(torch.__version__ if torch.cuda.is_available() else '')" 2>/dev/null)
  if [ -n "$have" ] && [ "${GPU_CHECK_TORCH:-}" != "pin" ]; then
    step "torch $have sees the GPU: kept (GPU_CHECK_TORCH=pin installs torch==$TORCH_PIN instead)"
  else
    step "installing torch==$TORCH_PIN (CUDA build)"
    pip_install "torch==$TORCH_PIN" || step "torch install FAILED"
  fi
}

install_gsplat() {  # with its dependencies (ninja, jaxtyping, rich; the torch in place satisfies its "torch")
  if [ "$("$PY" -c "import importlib.metadata as m; print(m.version('gsplat'))" 2>/dev/null)" = "$GSPLAT_PIN" ]; then
    step "gsplat==$GSPLAT_PIN installed"
  else
    step "installing gsplat==$GSPLAT_PIN"
    pip_install "gsplat==$GSPLAT_PIN" || step "gsplat install FAILED"
  fi
}

install_missing_requirements() {  # the requirements.txt lines whose package is not installed (installed ones kept)
  local missing
  missing=$("$PY" - <<'EOF'
import importlib.metadata as md
out = []
for line in open("requirements.txt"):
    req = line.split("#")[0].strip()
    if not req or req.startswith("torch=="):
        continue
    try:
        md.version(req.partition("==")[0])
    except md.PackageNotFoundError:
        out.append(req)
print(" ".join(out))
EOF
  )
  [ -z "$missing" ] && { step "requirements.txt: all installed"; return; }
  step "installing the missing requirements: $missing"
  for req in $missing; do  # one at a time: a package with no wheel here does not stop the others
    pip_install --no-deps "$req" || step "  $req: not installed (the parts that need it will say so)"
  done
}

build_gsplat() {
  local left=$((DEADLINE - $(date +%s) - 120)) t
  t=$(( left < BUILD_TIMEOUT ? left : BUILD_TIMEOUT ))
  [ "$t" -lt 30 ] && t=30
  export TORCH_CUDA_ARCH_LIST=${TORCH_CUDA_ARCH_LIST:-$("$PY" -c \
    "import torch; print('%d.%d' % torch.cuda.get_device_capability())" 2>/dev/null)}
  export MAX_JOBS=${MAX_JOBS:-$(nproc)}
  step "building gsplat's CUDA extension (arch $TORCH_CUDA_ARCH_LIST, $MAX_JOBS jobs, timeout ${t}s)"
  timeout "$t" "$PY" - "$OUT/gsplat_build.json" <<'EOF'
import json, os, sys, time
rec = {"arch": os.environ.get("TORCH_CUDA_ARCH_LIST"), "max_jobs": os.environ.get("MAX_JOBS"), "ok": False}
t0 = time.time()
try:
    from gsplat.cuda._backend import _C
    rec["ok"] = _C is not None
    rec["message"] = "" if rec["ok"] else "gsplat found no CUDA toolkit (nvcc)"
except Exception as e:  # noqa: BLE001
    rec["message"] = f"{type(e).__name__}: {str(e)[-3000:]}"
rec["seconds"] = round(time.time() - t0, 1)
json.dump(rec, open(sys.argv[1], "w"))
print("gsplat build:", rec)
sys.exit(0 if rec["ok"] else 1)
EOF
  local rc=$?
  if [ $rc -eq 124 ]; then
    echo "{\"ok\": false, \"seconds\": $t, \"arch\": \"$TORCH_CUDA_ARCH_LIST\", \"message\": \"timed out after ${t}s\"}" \
      > "$OUT/gsplat_build.json"
    step "gsplat build timed out after ${t}s (the next start rebuilds from scratch: raise GPU_CHECK_BUILD_TIMEOUT)"
  fi
}

step "preflight: $("$PY" --version 2>&1), $(nproc) CPUs"
if [ $DRY -eq 0 ] && ! nvidia-smi -L >/dev/null 2>&1; then
  step "no CUDA device: nvidia-smi finds no GPU -> dry run (install skipped; CPU-side parts only)"
  DRY=1
fi
if [ $DRY -eq 0 ]; then
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
  command -v nvcc >/dev/null && nvcc --version | tail -1 || step "nvcc not on PATH: gsplat cannot JIT-compile"
  install_torch
  install_gsplat
  install_missing_requirements
  build_gsplat
  step "install done"
else
  step "install skipped (dry run)"
  DRIVER_ARGS=(--dry-run "${DRIVER_ARGS[@]}")
fi
"$PY" bench/gpu_check.py --out "$OUT" --work "$WORK" --deadline "$DEADLINE" "${DRIVER_ARGS[@]}"
rc=$?
step "done (exit $rc): $OUT/gpu_check.md"
exit $rc
