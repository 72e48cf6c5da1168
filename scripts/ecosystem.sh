#!/usr/bin/env bash
# The Python package with the libraries MARL researchers use, checked for real:
# Stable-Baselines3 PPO through SuperSuit, a TorchRL rollout, and BenchMARL's
# MAPPO and IPPO on `swarmpilot.benchmarl`'s 3x8 task (each learning past random
# actions) and MASAC (runs). Not part of scripts/test.sh: torch from the package
# index is the ~5.7 GB CUDA build.
#
#   scripts/ecosystem.sh            (a venv in target/pyenv-eco, made here)
#
# Settings (environment): SWP_ECO_PYTHON a python that has them all already.
set -euo pipefail
cd "$(dirname "$0")/.."

py=${SWP_ECO_PYTHON:-}
if [ -z "$py" ]; then
  venv=target/pyenv-eco
  if ! "$venv/bin/python" -c "import torch, torchrl, benchmarl, stable_baselines3, supersuit" >/dev/null 2>&1; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q torch "benchmarl==1.5.2" "stable-baselines3==2.9.2" \
      "supersuit==3.11.0" torchrl "pettingzoo==1.28.*" "gymnasium==1.4.*"
  fi
  "$venv/bin/pip" install -q ./python
  py=$PWD/$venv/bin/python
fi
"$py" - <<'PY'
import importlib, json
mods = ["torch", "torchrl", "tensordict", "benchmarl", "stable_baselines3", "supersuit", "pettingzoo", "gymnasium"]
v = {}
for m in mods:
    mod = importlib.import_module(m)
    v[m] = getattr(mod, "__version__", None) or importlib.metadata.version(m)
print(json.dumps({"versions": v}))
PY
cd python/examples
"$py" -W ignore sb3_supersuit_ppo.py 120000 --check
"$py" -W ignore torchrl_rollout.py 2>/dev/null | grep '^{'
"$py" -W ignore benchmarl_mappo.py 60000 --check 2>/dev/null | grep '^{'
"$py" -W ignore benchmarl_mappo.py 60000 --algorithm ippo --check 2>/dev/null | grep '^{'
"$py" -W ignore benchmarl_mappo.py 8000 --algorithm masac 2>/dev/null | grep '^{'
echo "ecosystem: SB3 + SuperSuit, TorchRL and BenchMARL (MAPPO, IPPO, MASAC) ran on swarmpilot"
