#!/usr/bin/env bash
# The CLI's speed figures, measured and kept raw: `swarmpilot bench` env,
# update and train on fixed settings, each report one JSON line with the
# binary's commit, the machine and the time, appended to OUT.jsonl; then a
# markdown table of what OUT.jsonl holds, on stdout (results/performance.md
# quotes it). Run it on an idle machine: the figures are wall-clock.
#
# Usage: scripts/performance.sh OUT.jsonl
# Builds the release binary of this checkout first (the full release
# profile), so each line's commit is the binary's.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: scripts/performance.sh OUT.jsonl}
bin=target/release/swarmpilot
cargo build --release -q -p swarmpilot-trainer --bin swarmpilot
command -v python3 >/dev/null || { echo "scripts/performance.sh needs python3" >&2; exit 2; }
commit=$(git rev-parse HEAD)
dirty=$([ -z "$(git status --porcelain --untracked-files=no)" ] && echo false || echo true)
cpu=$(lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1)
threads=$(nproc)

measure() { # the bench's arguments
  local report
  report=$("$bin" bench "$@")
  python3 - "$commit" "$dirty" "$cpu" "$threads" "$report" "$@" >>"$out" <<'EOF'
import json, sys, datetime
commit, dirty, cpu, threads, report, *args = sys.argv[1:]
print(json.dumps({
    "commit": commit, "dirty": dirty == "true", "cpu": cpu, "cpu_threads": int(threads),
    "utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    "command": "swarmpilot bench " + " ".join(args), "report": json.loads(report),
}))
EOF
  echo "measured: swarmpilot bench $*" >&2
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

python3 - "$out" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
print("| measured (UTC) | commit | command | figure |")
print("|---|---|---|---|")
for r in rows:
    b = r["report"]
    if b["bench"] == "env":
        fig = f"{b['agent_steps_per_s'] / 1e6:.2f} M agent-steps/s ({b['env_steps_per_s'] / 1e3:.0f} k env-steps/s)"
    elif b["bench"] == "update":
        fig = f"{b['us_per_sample']:.2f} µs per agent sample (best {b['best_us_per_sample']:.2f})"
    elif b["bench"] == "train":
        fig = f"{b['wall_s']:.2f} s wall (rollout {b['rollout_s']:.2f} s, update {b['update_s']:.2f} s), {b['iterations']} iterations"
    else:
        fig = json.dumps(b)
    dirty = " (dirty)" if r["dirty"] else ""
    print(f"| {r['utc']} | `{r['commit'][:7]}`{dirty} | `{r['command']}` | {fig} |")
EOF
