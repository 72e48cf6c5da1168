#!/usr/bin/env bash
# The speed and memory figures, measured and kept raw: each report is one
# JSON line with the commit, the machine and the time, appended to OUT.jsonl.
# - `swarmpilot bench` env, update and train on fixed settings;
# - the batched env stepped from Python (python/bench/batched_env.py, in a
#   venv of its own with the package built from this checkout);
# - the actor on the host (criterion: `cargo bench -p swarmpilot-runtime
#   --features alloc --bench actor`, each bench's median);
# - the actor on a Cortex-M4 under QEMU (scripts/embedded-bench.sh: exact
#   instruction counts, stack, flash; skipped with a note without
#   qemu-system-arm).
# Then a markdown table of what OUT.jsonl holds, on stdout
# (scripts/performance_table.py; results/performance.md holds it between
# markers, and `performance_table.py --check results` in scripts/test.sh
# rebuilds it and checks the page's figures against it). Run it on an idle machine: all but
# the Cortex-M4's figures are wall-clock.
#
# Usage: scripts/performance.sh OUT.jsonl
# Builds the release binary of this checkout first (the full release
# profile), so each line's commit is the binary's.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: scripts/performance.sh OUT.jsonl}
bin=target/release/swarmpilot
command -v python3 >/dev/null || { echo "scripts/performance.sh needs python3" >&2; exit 2; }
cargo build --release -q -p swarmpilot-trainer --bin swarmpilot
commit=$(git rev-parse HEAD)
dirty=$([ -z "$(git status --porcelain --untracked-files=no)" ] && echo false || echo true)
cpu=$(lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1)
threads=$(nproc)

record() { # COMMAND REPORT_JSON: one line of OUT.jsonl
  python3 - "$commit" "$dirty" "$cpu" "$threads" "$1" "$2" >>"$out" <<'EOF'
import json, sys, datetime
commit, dirty, cpu, threads, command, report = sys.argv[1:]
print(json.dumps({
    "commit": commit, "dirty": dirty == "true", "cpu": cpu, "cpu_threads": int(threads),
    "utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    "command": command, "report": json.loads(report),
}))
EOF
  echo "measured: $1" >&2
}
measure() { # the bench's arguments
  record "swarmpilot bench $*" "$("$bin" bench "$@")"
}

for sc in 5x12 8x20; do
  for claims in true false; do
    measure env --scenario "$sc" --envs 1024 --steps 100 --repeats 5 --fault-claims "$claims"
  done
done
for algo in mappo mappo-llm; do
  measure update --scenario 5x12 --algo "$algo" --batch 4096 --reps 10
done
for algo in mappo mappo-llm; do
  measure train --scenario 5x12 --algo "$algo" --episodes 1600 --seed 0
done

# The env from Python.
pyenv=target/pyenv-perf
if ! "$pyenv/bin/python" -c "import swarmpilot, numpy" >/dev/null 2>&1; then
  rm -rf "$pyenv"
  python3 -m venv "$pyenv"
  "$pyenv/bin/pip" install --quiet --disable-pip-version-check ./python
fi
for sc in 5x12 8x20; do
  record "python python/bench/batched_env.py 1024 1000 $sc 1 --json" \
    "$("$pyenv/bin/python" python/bench/batched_env.py 1024 1000 "$sc" 1 --json)"
done

# The actor on the host: criterion's median of each bench.
cargo bench -q -p swarmpilot-runtime --features alloc --bench actor -- --noplot >/dev/null
criterion() { # ESTIMATES_JSON NAME UAVS
  python3 -c "import json, sys; e = json.load(open(sys.argv[1])); print(json.dumps({'bench': 'criterion', 'name': sys.argv[2], 'uavs': int(sys.argv[3]), 'median_ns': e['median']['point_estimate']}))" "$@"
}
for b in int8_policy_act_64_uavs f32_reference_forward_64_uavs int8_recurrent_step_64_uavs; do
  record "cargo bench -p swarmpilot-runtime --features alloc --bench actor -- $b" \
    "$(criterion "target/criterion/actor/$b/new/estimates.json" "$b" 64)"
done
record "cargo bench -p swarmpilot-runtime --features alloc --bench actor -- policy_from_bytes" \
  "$(criterion target/criterion/policy_from_bytes/new/estimates.json policy_from_bytes 1)"

# The actor on a Cortex-M4 (exact counts, so an idle machine is not needed).
if command -v qemu-system-arm >/dev/null 2>&1; then
  m4=$(scripts/embedded-bench.sh)
  record "scripts/embedded-bench.sh" \
    "$(python3 -c "import json, sys; r = json.loads(sys.argv[1]); r['bench'] = 'cortex-m4'; print(json.dumps(r))" "$m4")"
else
  echo "scripts/performance.sh: no qemu-system-arm, so no Cortex-M4 figures" >&2
fi

python3 scripts/performance_table.py "$out"
