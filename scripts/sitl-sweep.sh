#!/usr/bin/env bash
# SITL missions in three safety settings: the bridge's defaults (safety
# filter and geofence), `--no-safety` (the fence alone), and `--no-safety
# --no-fence` (neither): scenarios × seeds × autopilots, each flown by
# swarmpilot-sitl (the ground truth) and swarmpilot-bridge on loopback.
# Writes one JSON line per mission (truth and bridge side by side) to
# OUT/missions.jsonl and a table to OUT/README-table.md.
#
# Usage: scripts/sitl-sweep.sh BLOB OUT [SCENARIOS] [SEEDS] [JOBS]
#   SCENARIOS default "5x12 8x20 16x40", SEEDS default "0 1 2 3 4", JOBS 2.
# Needs the release binaries: cargo build --release --bins -p swarmpilot-bridge
set -euo pipefail
cd "$(dirname "$0")/.."
blob=${1:?blob}
out=${2:?out dir}
scenarios=${3:-"5x12 8x20 16x40"}
seeds=${4:-"0 1 2 3 4"}
jobs=${5:-2}
speedup=10
sitl=target/release/swarmpilot-sitl
bridge=target/release/swarmpilot-bridge
for b in "$sitl" "$bridge"; do
  [ -x "$b" ] || { echo "missing $b: cargo build --release --bins -p swarmpilot-bridge" >&2; exit 2; }
done
mkdir -p "$out/runs"

one() { # scenario seed autopilot mode port
  local sc=$1 seed=$2 ap=$3 mode=$4 port=$5
  local dir="$out/runs/$sc-s$seed-$ap-$mode"
  mkdir -p "$dir"
  local extra=()
  [ "$mode" = "no-safety" ] && extra=(--no-safety)
  [ "$mode" = "none" ] && extra=(--no-safety --no-fence)
  "$sitl" --scenario "$sc" --seed "$seed" --autopilot "$ap" --base-port "$port" \
    --speedup $speedup --exit-when-done --max-time 600 --report "$dir/truth.json" 2>/dev/null &
  local sp=$!
  "$bridge" --blob "$blob" --scenario "$sc" --seed "$seed" --base-port "$port" \
    --rate $speedup --stream-rate $((10 * speedup)) --retry 0.1 --connect-timeout 20 \
    --max-time 300 --report "$dir/bridge.json" "${extra[@]}" >/dev/null 2>"$dir/bridge.log" || true
  wait "$sp" || true
}

n=0
port=20000  # below the ephemeral range (32768+), where a bound port may be taken
for sc in $scenarios; do
  for seed in $seeds; do
    for ap in px4 ardupilot; do
      for mode in safety no-safety none; do
        one "$sc" "$seed" "$ap" "$mode" "$port" &
        port=$((port + 100))
        n=$((n + 1))
        if [ $((n % jobs)) -eq 0 ]; then wait; fi
      done
    done
  done
done
wait

python3 - "$out" "$blob" <<'EOF'
import json, os, sys, subprocess
out, blob = sys.argv[1], sys.argv[2]
crc = None
rows = []
for name in sorted(os.listdir(os.path.join(out, "runs"))):
    d = os.path.join(out, "runs", name)
    try:
        t = json.load(open(os.path.join(d, "truth.json")))
        b = json.load(open(os.path.join(d, "bridge.json")))
    except (OSError, ValueError) as e:
        rows.append({"mission": name, "error": str(e)})
        continue
    sc, seed, ap, mode = name.split("-", 3)
    crc = b["blob_crc32"]
    rows.append({
        "mission": name, "scenario": sc, "seed": int(seed[1:]), "autopilot": ap,
        "safety_filter": mode == "safety", "fence": mode != "none", "outcome": b["outcome"],
        "truth": {k: t[k] for k in ("coverage_rate", "mean_inspection_delay_s", "collisions",
                                    "zone_blocks", "fence_breaches", "mission_start_s")},
        "bridge": {"fence_breaches": b["fence_breaches"], "safety": b["safety"],
                   "fence": [v["fence"]["state"] for v in b["vehicles"]]},
    })
with open(os.path.join(out, "missions.jsonl"), "w") as f:
    for r in rows:
        f.write(json.dumps(r) + "\n")
rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
sys.path.insert(0, "scripts")
from safety_tables import sitl_table  # the README's table, checked by scripts/test.sh
lines = [f"Commit {rev}, blob {blob} (crc32 {crc:08x}), speedup 10; per scenario and filter, summed over seeds and both autopilots.", "",
         sitl_table(rows).rstrip()]
open(os.path.join(out, "README-table.md"), "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
EOF
