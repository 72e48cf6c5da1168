#!/usr/bin/env python3
"""The int8 blobs of a study's arms against their float policies.

For every run `STUDY/runs/ARM/seedK` of the arms named, exports the run's
actor to an int8 blob (`swarmpilot export RUN --out DIR/blobs/ARM-K.blob`,
its default calibration) and evaluates the blob through the runtime on the
run's own evaluation episodes (`swarmpilot eval --scenario RUN/scenario.toml
--policy BLOB --episodes N --seed S --json`, N and S from the run's
`result.json`). The float policy's delay is the run's own evaluation, on the
same episodes.

Writes `OUT/summary.json` (per arm: the float and int8 delays per seed, the
int8 coverage per seed and the pooled gap, `100·(mean int8 / mean float − 1)`)
and `OUT/exports.jsonl` (one export report per run), and prints one line per
arm. Blobs are not kept in OUT.

    scripts/int8-arms.py STUDY ARM [ARM ...] --out DIR

Needs a built `swarmpilot` (target/release/swarmpilot, or $SWARMPILOT).
Standard library only.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def swarmpilot() -> str:
    exe = os.environ.get("SWARMPILOT", str(ROOT / "target/release/swarmpilot"))
    if not Path(exe).is_file():
        sys.exit(f"int8-arms: no swarmpilot binary at {exe} (cargo build --release, or set SWARMPILOT)")
    return exe


def run_json(cmd: list) -> dict:
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"int8-arms: {' '.join(cmd)} failed:\n{out.stderr.strip()}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def own_evaluation(result: dict) -> dict:
    """The run's evaluation on its own scenario (the only one a study job has)."""
    evals = result.get("eval") or {}
    if len(evals) != 1:
        sys.exit(f"int8-arms: expected one evaluation, found {sorted(evals)}")
    return next(iter(evals.values()))


def mean(xs: list) -> float:
    return sum(xs) / len(xs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", type=Path, help="a study directory with runs/ARM/seedK")
    ap.add_argument("arms", nargs="+", help="the arms whose runs to export")
    ap.add_argument("--out", type=Path, required=True, help="where summary.json and exports.jsonl go")
    a = ap.parse_args()
    exe = swarmpilot()
    summary, exports = {}, []
    with tempfile.TemporaryDirectory() as blobs:
        for arm in a.arms:
            runs = sorted((a.study / "runs" / arm).glob("seed*"), key=lambda p: int(p.name[4:]))
            runs = [r for r in runs if (r / "result.json").is_file()]
            if not runs:
                sys.exit(f"int8-arms: {arm}: no finished runs under {a.study / 'runs' / arm}")
            row = {"float_delay_s": [], "int8_delay_s": [], "int8_coverage": []}
            for run in runs:
                result = json.loads((run / "result.json").read_text())
                own = own_evaluation(result)
                blob = Path(blobs) / f"{arm}-{run.name}.blob"
                report = run_json([exe, "export", str(run), "--out", str(blob)])
                report.pop("blob", None)
                report["run"] = f"{arm}-{run.name[4:]}"
                exports.append(report)
                got = run_json([
                    exe, "eval", "--scenario", str(run / "scenario.toml"), "--policy", str(blob),
                    "--episodes", str(result["eval_episodes"]), "--seed", str(result["eval_seed"]), "--json",
                ])
                row["float_delay_s"].append(own["mean_inspection_delay_s"]["mean"])
                row["int8_delay_s"].append(got["mean_inspection_delay_s"]["mean"])
                row["int8_coverage"].append(got["coverage_rate"]["mean"])
            row["pooled_gap_pct"] = 100.0 * (mean(row["int8_delay_s"]) / mean(row["float_delay_s"]) - 1.0)
            summary[arm] = row
            print(
                f"{arm}: int8 {mean(row['int8_delay_s']):.3f} s against float "
                f"{mean(row['float_delay_s']):.3f} s ({row['pooled_gap_pct']:+.2f} %), "
                f"{len(runs)} seeds, int8 coverage {mean(row['int8_coverage']):.3f}"
            )
    a.out.mkdir(parents=True, exist_ok=True)
    for name, text in [
        ("summary.json", json.dumps(summary, indent=1) + "\n"),
        ("exports.jsonl", "".join(json.dumps(e) + "\n" for e in exports)),
    ]:
        tmp = a.out / f".{name}.tmp"
        tmp.write_text(text)
        tmp.replace(a.out / name)


if __name__ == "__main__":
    main()
