"""The table of results/performance.md, from the raw lines beside it.

Usage: python3 scripts/performance_table.py BENCH.jsonl
         prints the markdown table of every line scripts/performance.sh appended
       python3 scripts/performance_table.py --check DIR
         rebuilds the table from DIR/performance/bench.jsonl and compares it with
         DIR/performance.md between its `<!-- collect:performance -->` markers, and
         checks that every figure the page's "What the figures say" quotes is a
         figure of the table; exit 1 on any difference.

Standard library only.
"""

from __future__ import annotations

import json
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from safety_tables import between  # noqa: E402  (one definition of the markers)


def read_jsonl(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def figure(b):
    """One report's figure, as the table prints it."""
    kind = b.get("bench")
    if kind == "env":
        return f"{b['agent_steps_per_s'] / 1e6:.2f} M agent-steps/s ({b['env_steps_per_s'] / 1e3:.0f} k env-steps/s)"
    if kind == "update":
        return f"{b['us_per_sample']:.2f} µs per agent sample (best {b['best_us_per_sample']:.2f})"
    if kind == "train":
        return (f"{b['wall_s']:.2f} s wall (rollout {b['rollout_s']:.2f} s, update {b['update_s']:.2f} s), "
                f"{b['iterations']} iterations")
    if kind == "python":
        return f"{b['agent_steps_per_s'] / 1e6:.2f} M agent-steps/s from Python ({b['env_steps_per_s'] / 1e3:.0f} k env-steps/s)"
    if kind == "criterion" and b["uavs"] > 1:
        return f"{b['median_ns'] / 1e3 / b['uavs']:.2f} µs per UAV ({b['median_ns'] / 1e3:.1f} µs for {b['uavs']}, median)"
    if kind == "criterion":
        return f"{b['median_ns'] / 1e3:.2f} µs (median)"
    if kind == "cortex-m4":
        return (f"{b['instructions_per_inference']} instructions per inference, {b['instructions_per_mac']} per MAC "
                f"(every neighbour present: {b['worst_instructions_per_inference']}, {b['worst_instructions_per_mac']}); "
                f"recurrent step {b['recurrent_instructions_per_step']}, {b['recurrent_instructions_per_mac']} per MAC; "
                f"stack {b['stack_bytes']} B, flash {b['flash_bytes']} B, static RAM {b['ram_bytes']} B")
    return json.dumps(b)


def table(rows):
    lines = ["| measured (UTC) | commit | command | figure |", "|---|---|---|---|"]
    for r in rows:
        dirty = " (dirty)" if r["dirty"] else ""
        lines.append(f"| {r['utc']} | `{r['commit'][:7]}`{dirty} | `{r['command']}` | {figure(r['report'])} |")
    return "\n".join(lines) + "\n"


def figures(text):
    """The measured numbers of `text` as written: decimals, and integers of three or
    more digits with thin-space thousands joined (`25 099` → `25099`); small integers
    (`64 UAVs`, `format 3`) are labels, not measurements."""
    text = re.sub(r"(?<=\d) (?=\d{3}\b)", "", text)
    nums = re.findall(r"(?<![\w.:])\d+(?:\.\d+)?(?![\w.:]*\d)", text)
    return [n for n in nums if "." in n or len(n) >= 3]


def check(d):
    page = open(os.path.join(d, "performance.md")).read()
    want = table(read_jsonl(os.path.join(d, "performance", "bench.jsonl")))
    got = between(page, "performance")
    if got is None:
        print(f"{d}/performance.md has no <!-- collect:performance --> block", file=sys.stderr)
        return 1
    if got.strip() != want.strip():
        print(f"{d}/performance.md's table is not its data's:\n{want}", file=sys.stderr)
        return 1
    i = page.find("\n## What the figures say\n")
    j = page.find("\n## ", i + 1)
    if i < 0:
        print(f"{d}/performance.md has no \"What the figures say\"", file=sys.stderr)
        return 1
    said = page[i:j if j > 0 else len(page)]
    # Ratios and goals the prose works out are not lines of the table.
    known = set(figures(want))
    ratios = set(re.findall(r"(\d+(?:\.\d+)?)×", said)) | set(re.findall(r"≤ (\d+(?:\.\d+)?)", said))
    missing = sorted({n for n in figures(said) if n not in known} - ratios, key=float)
    if missing:
        print(f"{d}/performance.md quotes {missing}, which are no figure of its table", file=sys.stderr)
        return 1
    print(f"{d}: the performance table and its prose are the data's")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    if sys.argv[1] == "--check":
        sys.exit(check(sys.argv[2]))
    sys.stdout.write(table(read_jsonl(sys.argv[1])))
