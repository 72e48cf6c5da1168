#!/usr/bin/env python3
"""How far an int8 blob flies from its float policy, against the noise floor.

For every run directory under RUNS that holds a float checkpoint and its
exported `policy.blob`, evaluates on the same episodes (`--episodes`,
`--seed`):

  - the float policy,
  - the int8 blob,
  - the float policy with every action value jittered by up to 1e-4, 1e-3
    and 1e-2 (`swarmpilot eval --action-jitter`),

and prints, per variant, the distribution over runs of the gap to the float
policy: mean inspection delay (relative) and coverage (percentage points),
and how many runs are within 2 % / 1 pp. The jittered rows are the noise
floor: the closed loop is chaotic (a UAV's path, once moved, meets faults
and zones at other steps), so two policies whose actions differ by 1e-4
already give different episodes, and a per-run gap on a finite number of
episodes mostly measures sampling noise.

    scripts/int8-closed-loop.py runs/experiment [--episodes 200] [--json OUT]

Needs a built `swarmpilot` (target/release/swarmpilot, or $SWARMPILOT).
Standard library only.
"""

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
from pathlib import Path

VARIANTS = [
    ("int8", "int8 blob", None),
    ("jitter_1e-4", "float, actions jittered by 1e-4", "0.0001"),
    ("jitter_1e-3", "float, actions jittered by 1e-3", "0.001"),
    ("jitter_1e-2", "float, actions jittered by 1e-2", "0.01"),
]


def swarmpilot() -> str:
    exe = os.environ.get("SWARMPILOT")
    if exe:
        return exe
    root = Path(__file__).resolve().parent.parent
    exe = root / "target" / "release" / "swarmpilot"
    if not exe.exists():
        sys.exit(f"{exe} not found: build it (cargo build --release -p swarmpilot-trainer) or set SWARMPILOT")
    return str(exe)


def scenario_of(run: Path) -> str:
    for line in (run / "config.toml").read_text().splitlines():
        key, _, value = line.partition("=")
        if key.strip() == "scenario":
            return value.strip().strip('"')
    sys.exit(f"{run}/config.toml names no scenario")


def evaluate(exe: str, scenario: str, policy: Path, episodes: int, seed: int, jitter=None):
    cmd = [exe, "eval", "--scenario", scenario, "--policy", str(policy),
           "--episodes", str(episodes), "--seed", str(seed), "--json"]
    if jitter:
        cmd += ["--action-jitter", jitter]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{out.stderr}")
    d = json.loads(out.stdout)
    return d["coverage_rate"]["mean"], d["mean_inspection_delay_s"]["mean"]


def t95(dof: int) -> float:
    # Two-sided 95 % quantile of Student's t (table; 1.96 beyond 120).
    table = {1: 12.71, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365,
             8: 2.306, 9: 2.262, 10: 2.228, 15: 2.131, 20: 2.086, 30: 2.042,
             40: 2.021, 60: 2.000, 120: 1.980}
    if dof <= 0:
        return float("nan")
    for k in sorted(table):
        if dof <= k:
            return table[k]
    return 1.96


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", type=Path, help="a directory searched for run directories with policy.blob")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1_000_000)
    ap.add_argument("--json", type=Path, help="write every run's figures here")
    a = ap.parse_args()
    exe = swarmpilot()
    runs = sorted(p.parent for p in a.runs.rglob("policy.blob") if (p.parent / "config.toml").exists())
    if not runs:
        sys.exit(f"no run directory with policy.blob and config.toml under {a.runs}")
    rows = []
    for i, run in enumerate(runs):
        sc = scenario_of(run)
        row = {"run": str(run), "scenario": sc,
               "float": evaluate(exe, sc, run, a.episodes, a.seed)}
        row["int8"] = evaluate(exe, sc, run / "policy.blob", a.episodes, a.seed)
        for key, _, jitter in VARIANTS[1:]:
            row[key] = evaluate(exe, sc, run, a.episodes, a.seed, jitter)
        rows.append(row)
        print(f"[{i + 1}/{len(runs)}] {run}", file=sys.stderr)
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    n = len(rows)
    print(f"{n} runs, {a.episodes} episodes each, seed {a.seed}; gap to the float policy:")
    print(f"| variant | delay gap: mean (95 % CI) | s.d. | range | coverage gap: mean abs, max | within 2 % and 1 pp |")
    print("|---|---|---|---|---|---|")
    for key, label, _ in VARIANTS:
        d = [(r[key][1] - r["float"][1]) / r["float"][1] * 100 for r in rows]
        c = [(r[key][0] - r["float"][0]) * 100 for r in rows]
        sd = statistics.stdev(d) if n > 1 else float("nan")
        ci = t95(n - 1) * sd / math.sqrt(n)
        ok = sum(1 for x, y in zip(d, c) if abs(x) <= 2 and abs(y) <= 1)
        print(f"| {label} | {statistics.mean(d):+.2f} % (± {ci:.2f}) | {sd:.2f} % | "
              f"{min(d):+.1f} … {max(d):+.1f} % | {statistics.mean(abs(x) for x in c):.2f}, "
              f"{max(abs(x) for x in c):.2f} pp | {ok} / {n} |")


if __name__ == "__main__":
    main()
