#!/usr/bin/env bash
# The peer cross-check: our MAPPO (`swarmpilot train --algo mappo`), a peer MAPPO
# in PyTorch (scripts/peer_mappo.py) and BenchMARL's MAPPO and IPPO
# (scripts/benchmarl_peer.py) on the same env, the same budget in env steps, five
# seeds, 3x8 and 5x12; every final policy on the same 100 evaluation episodes
# (seed 1000000), beside the planners. Writes OUT (default runs/peer)
# and, with scripts/peer_report.py, results/peer/README.md and its figures.
#
#   scripts/peer.sh [OUT]
#
# Resumable: a run with its result is skipped. Settings (environment):
#   SWP_PEER_SCENARIOS  scenarios           (default "3x8 5x12")
#   SWP_PEER_SEEDS      seeds               (default "0 1 2 3 4")
#   SWP_PEER_EPISODES   our training budget (default 40000 episodes, `swarmpilot train`'s)
#   SWP_PEER_JOBS       runs side by side   (default 2, each one thread)
#   SWP_PEER_BENCHMARL  BenchMARL's trainers (default "mappo ippo"; "" for none)
#   SWP_PEER_PYTHON     a python with torch and the swarmpilot package; default: a
#                       venv in target/pyenv-peer, made here (torch is ~5 GB)
#   SWP_PEER_SWARMPILOT the swarmpilot binary (default: built here, release)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/peer}
scenarios=${SWP_PEER_SCENARIOS:-"3x8 5x12"}
seeds=${SWP_PEER_SEEDS:-"0 1 2 3 4"}
episodes=${SWP_PEER_EPISODES:-40000}
jobs=${SWP_PEER_JOBS:-2}
benchmarl=${SWP_PEER_BENCHMARL-"mappo ippo"}

py=${SWP_PEER_PYTHON:-}
if [ -z "$py" ]; then
  venv=target/pyenv-peer
  if ! "$venv/bin/python" -c "import torch, matplotlib, swarmpilot, benchmarl" >/dev/null 2>&1; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check torch matplotlib \
      "torchrl==0.11.1" "benchmarl==1.5.2" ./python
  fi
  py=$PWD/$venv/bin/python
fi
exe=${SWP_PEER_SWARMPILOT:-}
if [ -z "$exe" ]; then
  cargo build --release --quiet -p swarmpilot-trainer --bin swarmpilot
  exe=$PWD/target/release/swarmpilot
fi
export RAYON_NUM_THREADS=1 OMP_NUM_THREADS=1

mkdir -p "$out/ref"
for sc in $scenarios; do
  for p in random greedy local-greedy; do
    f="$out/ref/$sc-$p.json"
    if [ ! -s "$f" ]; then
      "$exe" eval --scenario "$sc" --policy "$p" --episodes 100 --seed 1000000 --json > "$f.tmp"
      mv "$f.tmp" "$f"
    fi
  done
done

# One line per run: "SCENARIO SEED".
one_run() {
  local sc=$1 seed=$2
  local ours="$out/ours/$sc/seed$seed" peer="$out/peer/$sc/seed$seed"
  if [ ! -s "$ours/eval.json" ]; then
    rm -rf "$ours"
    mkdir -p "$(dirname "$ours")"
    "$exe" train --algo mappo --scenario "$sc" --seed "$seed" --episodes "$episodes" --out "$ours" > /dev/null 2> "$ours.log"
    "$exe" eval --scenario "$sc" --policy "$ours" --episodes 100 --seed 1000000 --json > "$ours/eval.json.tmp"
    mv "$ours/eval.json.tmp" "$ours/eval.json"
  fi
  # Every peer gets the env steps our run of this seed took.
  local steps
  steps=$(tail -n 1 "$ours/metrics.jsonl" | "$py" -c "import json,sys; print(json.load(sys.stdin)['env_steps'])")
  if [ ! -s "$peer/result.json" ]; then
    "$py" scripts/peer_mappo.py --scenario "$sc" --seed "$seed" --total-env-steps "$steps" --out "$peer" > "$peer.log" 2>&1 \
      || { mkdir -p "$peer"; mv "$peer.log" "$peer/failed.log"; echo "peer $sc seed $seed failed: $peer/failed.log" >&2; return 1; }
  fi
  local algo bm
  for algo in $benchmarl; do
    bm="$out/benchmarl-$algo/$sc/seed$seed"
    if [ ! -s "$bm/result.json" ]; then
      mkdir -p "$(dirname "$bm")"
      "$py" -W ignore scripts/benchmarl_peer.py --algorithm "$algo" --scenario "$sc" --seed "$seed" \
        --total-env-steps "$steps" --out "$bm" > "$bm.log" 2>&1 \
        || { mkdir -p "$bm"; mv "$bm.log" "$bm/failed.log"; echo "benchmarl $algo $sc seed $seed failed: $bm/failed.log" >&2; return 1; }
    fi
  done
  echo "done: $sc seed $seed"
}
export -f one_run
export out exe py episodes benchmarl
mkdir -p "$out/ours" "$out/peer"
for sc in $scenarios; do mkdir -p "$out/ours/$sc" "$out/peer/$sc"; done
for seed in $seeds; do for sc in $scenarios; do echo "$sc $seed"; done; done \
  | xargs -P "$jobs" -L 1 bash -c 'one_run "$0" "$1"'
"$py" scripts/peer_report.py "$out" results/peer
