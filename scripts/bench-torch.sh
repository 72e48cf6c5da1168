#!/usr/bin/env bash
# Optional: the PyTorch side of `swarmpilot bench update`, run side by side.
# Makes its own venv (target/bench-torch-venv, CPU wheels of torch), then
# prints both benchmarks' JSON. Set TORCH_PYTHON to use an existing Python
# with torch instead. Not part of scripts/test.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
batch="${1:-4096}"
py="${TORCH_PYTHON:-}"
if [ -z "$py" ]; then
  venv=target/bench-torch-venv
  if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q --index-url https://download.pytorch.org/whl/cpu torch \
      || "$venv/bin/pip" install -q torch
  fi
  py="$venv/bin/python"
fi
cargo build --release -q -p swarmpilot-trainer
for _ in 1 2; do
  target/release/swarmpilot bench update --batch "$batch"
  "$py" scripts/bench_torch.py --batch "$batch" --threads 1
done
