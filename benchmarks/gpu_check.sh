#!/usr/bin/env bash
# GPU check of the Warp backend (see mjrescue.train.bench.gpu_check and DEVELOPERS.md):
#   benchmarks/gpu_check.sh                          # cuda:0, 1k 4k 16k 64k copies, PPO
#   benchmarks/gpu_check.sh --device cpu --sizes 8,16 --dry   # the script's logic on CPU
# Makes sure torch (a CUDA build for a cuda device), warp-lang, mujoco-warp and vmas are
# importable: installs what is missing from the package registry, or from a folder of
# wheels (WHEELS=/path, pip --no-index) where the registry cannot be reached, and stops
# with one line saying what is missing otherwise. PYTHON picks the interpreter (default:
# .venv/bin/python when it exists, else python3).
set -uo pipefail
cd "$(dirname "$0")/.."
if [[ -z "${PYTHON:-}" ]]; then
  if [[ -x .venv/bin/python ]]; then PYTHON=.venv/bin/python; else PYTHON=python3; fi
fi
DEVICE=cuda:0
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
  [[ "${args[i]}" == "--device" ]] && DEVICE="${args[i + 1]:-}"
  [[ "${args[i]}" == --device=* ]] && DEVICE="${args[i]#--device=}"
done

missing() {  # the requirements that do not import (torch without CUDA counts on cuda)
  "$PYTHON" - "$DEVICE" <<'PY'
import importlib, sys
dev = sys.argv[1]
out = []
# warp-lang and mujoco-warp come with the project's warp extra, at the ranges
# pyproject.toml declares (MuJoCo Warp of MuJoCo's own minor release)
for mod, req in (("mjrescue", "."), ("warp", ".[warp]"),
                 ("mujoco_warp", ".[warp]"), ("vmas", "vmas>=1.5,<1.6")):
    try:
        importlib.import_module(mod)
    except Exception:
        out.append(req)
try:
    import torch
    if dev.startswith("cuda") and not torch.cuda.is_available():
        out.append("torch-cuda")
except Exception:
    out.append("torch-cuda" if dev.startswith("cuda") else "torch")
if ".[warp]" in out:  # the project with its extra covers the project
    out = [r for r in out if r != "."]
print(" ".join(dict.fromkeys(out)))
PY
}

if ! "$PYTHON" -c "pass" 2>/dev/null; then
  echo "gpu_check: no Python interpreter at PYTHON=$PYTHON" >&2; exit 2
fi
pip_install() {
  if [[ -n "${WHEELS:-}" ]]; then
    "$PYTHON" -m pip install -q --no-index --find-links "$WHEELS" "$@" >&2
  else
    "$PYTHON" -m pip install -q "$@" >&2
  fi
}

need=$(missing) || { echo "gpu_check: cannot run $PYTHON" >&2; exit 2; }
if [[ -n "$need" ]]; then
  pkgs=()
  for r in $need; do
    case "$r" in
      .) pkgs+=(-e .) ;;
      ".[warp]") pkgs+=(-e ".[warp]") ;;
      # PyPI's Linux torch wheels are the CUDA builds (the +cpu ones live elsewhere): the
      # same version again, without touching the other packages
      torch-cuda)
        tv=$("$PYTHON" -c "import torch; print(torch.__version__.split('+')[0])" 2>/dev/null)
        # (pip fetches the new build before it removes the old one: a failed fetch
        # leaves the CPU build in place; the second install brings its CUDA libraries)
        pip_install --force-reinstall --no-deps "torch${tv:+==$tv}" || true
        pkgs+=("torch${tv:+==$tv}") ;;
      *) pkgs+=("$r") ;;
    esac
  done
  echo "gpu_check: installing ${pkgs[*]}" >&2
  pip_install "${pkgs[@]}"
  need=$(missing)
  if [[ -n "$need" ]]; then
    echo "gpu_check: missing and not installable here: $need (no registry? set WHEELS=/folder/of/wheels)" >&2
    exit 2
  fi
fi
exec "$PYTHON" -m mjrescue.train.bench.gpu_check "$@"
