#!/usr/bin/env bash
# Copies what results/ keeps of an experiment directory (written by
# `swarmpilot experiment`): report.md, figures/, experiment.toml, and per
# run its config.toml, job.toml, result.json and, where the run wrote them,
# scenario.toml, metrics.jsonl, provenance.json and policy.blob (the
# numbers, what made them, and the int8 policy the episode figures fly;
# checkpoints, replay buffers and logs stay behind). Then
# `swarmpilot experiment --pack DEST` turns DEST/runs into runs.tar.gz.
#
# Usage: scripts/publish-results.sh EXPERIMENT_DIR [DEST]   (DEST: results)
set -euo pipefail
src=${1:?usage: scripts/publish-results.sh EXPERIMENT_DIR [DEST]}
dest=${2:-results}
[ -f "$src/experiment.toml" ] || { echo "$src holds no experiment.toml" >&2; exit 2; }
[ -f "$src/report.md" ] || { echo "$src has no report.md: run swarmpilot experiment --collect $src" >&2; exit 2; }
mkdir -p "$dest/figures"
cp "$src/report.md" "$src/experiment.toml" "$dest/"
cp "$src"/figures/*.png "$dest/figures/"
n=0
while IFS= read -r -d '' r; do
  d=${r%/result.json}
  rel=${d#"$src"/}
  mkdir -p "$dest/$rel"
  cp "$d/config.toml" "$d/job.toml" "$d/result.json" "$dest/$rel/"
  for f in scenario.toml metrics.jsonl provenance.json policy.blob; do
    if [ -f "$d/$f" ]; then cp "$d/$f" "$dest/$rel/"; fi
  done
  n=$((n + 1))
done < <(find "$src/runs" -name result.json -print0)
echo "published $n finished runs, report.md and figures/ into $dest"
