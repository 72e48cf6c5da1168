"""The tables of results/safety/README.md, from the data beside them.

Usage: python3 scripts/safety_tables.py sitl MISSIONS.jsonl   (scripts/sitl-sweep.sh's table)
       python3 scripts/safety_tables.py eval EVAL.jsonl       (eval --safety against without)
       python3 scripts/safety_tables.py --check DIR
         rebuilds both tables from DIR/sitl/missions.jsonl and DIR/eval.jsonl and
         compares them with DIR/README.md between its `<!-- collect:safety-sitl -->`
         and `<!-- collect:safety-eval -->` markers; exit 1 on any difference.

Standard library only.
"""

from __future__ import annotations

import json
import os
import statistics
import sys


def read_jsonl(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def sitl_table(rows):
    """Per scenario and setting, summed over the seeds and both autopilots."""
    lines = [
        "| scenario | filter | fence | missions | completed | collisions | zone entries | fence breaches | coverage | delay (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    scenarios = sorted({r["scenario"] for r in rows if "scenario" in r}, key=lambda s: int(s.split("x")[0]))
    for sc in scenarios:
        for on, fence in ((True, True), (False, True), (False, False)):
            g = [r for r in rows if r.get("scenario") == sc and r["safety_filter"] == on and r["fence"] == fence]
            if not g:
                continue
            total = lambda k: sum(r["truth"][k] for r in g)  # noqa: E731
            mean = lambda k: total(k) / len(g)  # noqa: E731
            lines.append(
                f"| {sc} | {'on' if on else 'off'} | {'on' if fence else 'off'} | {len(g)} | "
                f"{sum(r['outcome'] == 'completed' for r in g)} | {total('collisions')} | {total('zone_blocks')} | "
                f"{total('fence_breaches')} | {mean('coverage_rate'):.3f} | {mean('mean_inspection_delay_s'):.2f} |"
            )
    return "\n".join(lines) + "\n"


def family(policy):
    """A learned policy's seeds are one row: `S-claims/seedK` is MAPPO,
    `S-llm-claims/seedK` MAPPO-LLM; planners by their names."""
    if "-llm-claims/" in policy:
        return "MAPPO-LLM"
    if "-claims/" in policy:
        return "MAPPO"
    return policy


def eval_table(rows):
    """Each policy with and without the filter: means over its seeds of the
    per-episode means, the filter's shares likewise, best effort summed."""
    lines = [
        "| scenario | policy | delay (s) | collisions / episode | zone entries / episode | changed | kept in | best effort |",
        "|---|---|---|---|---|---|---|---|",
    ]
    mean = statistics.mean
    scenarios = sorted({r["scenario"] for r in rows}, key=lambda s: int(s.split("x")[0]))
    for sc in scenarios:
        for fam in ("MAPPO", "MAPPO-LLM", "local-greedy", "greedy"):
            off = [r for r in rows if r["scenario"] == sc and family(r["policy"]) == fam and not r["safety"]]
            on = [r for r in rows if r["scenario"] == sc and family(r["policy"]) == fam and r["safety"]]
            if not off or not on:
                continue
            f = [r["filter"] for r in on]
            zoff, zon = mean(r["zone_entries"] for r in off), mean(r["zone_entries"] for r in on)
            zones = "0 → 0" if zoff == 0 and zon == 0 else f"{zoff:.2f} → {zon:.2f}"
            kept = mean(x["kept_in_share"] for x in f)
            lines.append(
                f"| {sc.replace('x', '×')} | {fam} | {mean(r['delay'] for r in off):.3f} → {mean(r['delay'] for r in on):.3f} | "
                f"{mean(r['collisions'] for r in off):.2f} → {mean(r['collisions'] for r in on):.2f} | {zones} | "
                f"{100 * mean(x['changed_share'] for x in f):.1f} % | {'0' if kept == 0 else f'{100 * kept:.1f} %'} | "
                f"{sum(x['best_effort'] for x in f)} |"
            )
    return "\n".join(lines) + "\n"


def between(text, name):
    """The README's block between `<!-- collect:NAME -->` and its closing marker."""
    start, end = f"<!-- collect:{name} -->\n", f"<!-- /collect:{name} -->"
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        return None
    return text[i + len(start) : j]


def check(d):
    readme = open(os.path.join(d, "README.md")).read()
    want = {
        "safety-sitl": sitl_table(read_jsonl(os.path.join(d, "sitl", "missions.jsonl"))),
        "safety-eval": eval_table(read_jsonl(os.path.join(d, "eval.jsonl"))),
    }
    bad = 0
    for name, table in want.items():
        got = between(readme, name)
        if got is None:
            print(f"{d}/README.md has no <!-- collect:{name} --> block", file=sys.stderr)
            bad += 1
        elif got.strip() != table.strip():
            print(f"{d}/README.md's {name} table is not its data's:\n{table}", file=sys.stderr)
            bad += 1
    if not bad:
        print(f"{d}: both tables are their data's")
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("sitl", "eval", "--check"):
        sys.exit(__doc__)
    if sys.argv[1] == "--check":
        sys.exit(check(sys.argv[2]))
    rows = read_jsonl(sys.argv[2])
    sys.stdout.write(sitl_table(rows) if sys.argv[1] == "sitl" else eval_table(rows))
