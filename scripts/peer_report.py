"""The peer cross-check's report: results/peer/'s tables and figures from the runs
scripts/peer.sh made.

Usage: python scripts/peer_report.py RUNS OUT_DIR   (needs numpy and matplotlib)
         RUNS is peer.sh's directory or a runs.tar.gz this script wrote: from a
         directory it also publishes OUT_DIR/runs.tar.gz, every file the report
         reads (each run's metrics.jsonl and evaluation, the planners'), so
         `peer_report.py OUT_DIR/runs.tar.gz OUT_DIR` rebuilds it
       python scripts/peer_report.py --check OUT_DIR   (needs numpy only)
         rebuilds OUT_DIR/tables.md, summary.json and README.md's peer-tables
         block from OUT_DIR/runs.tar.gz and fails on any difference
       python scripts/peer_report.py --levels STUDY_DIR SCENARIO
         (a `swarmpilot study` directory, its runs/ or its published runs.tar.gz:
         each arm's env steps to the same levels, from its runs' metrics.jsonl
         and the study's random and greedy references)
"""

from __future__ import annotations

import gzip
import io
import json
import math
import os
import platform
import sys
import tarfile
import tempfile

import numpy as np

METRICS = [
    ("coverage_rate", "coverage", 3),
    ("mean_inspection_delay_s", "delay (s)", 2),
    ("energy_j", "energy (J)", 0),
    ("episode_return", "return", 1),
]
LEVELS = [0.5, 0.75, 0.9, 1.0]
#: The rows of the report: an id, the directory peer.sh writes the runs to, the
#: evaluation's key in their result.json (ours: `swarmpilot eval`'s eval.json), the
#: table's, short and curve names (no curve: None) and the curve's colour.
TRAINERS = [
    ("ours", "ours", None, "swarmpilot MAPPO (ours)", "ours", "swarmpilot MAPPO", "tab:blue"),
    ("peer", "peer", "eval", "peer MAPPO (PyTorch)", "peer", "peer MAPPO (PyTorch)", "tab:orange"),
    ("benchmarl-mappo", "benchmarl-mappo", "eval", "BenchMARL MAPPO", "BenchMARL MAPPO", "BenchMARL MAPPO", "tab:green"),
    ("benchmarl-mappo-sampled", "benchmarl-mappo", "eval_sampled", "BenchMARL MAPPO, actions sampled",
     "BenchMARL MAPPO, sampled", None, None),
    ("benchmarl-ippo", "benchmarl-ippo", "eval", "BenchMARL IPPO", "BenchMARL IPPO", "BenchMARL IPPO", "tab:red"),
    ("benchmarl-ippo-sampled", "benchmarl-ippo", "eval_sampled", "BenchMARL IPPO, actions sampled",
     "BenchMARL IPPO, sampled", None, None),
]


def betainc(a, b, x):
    """Regularised incomplete beta I_x(a, b) (Lentz's continued fraction)."""
    if x <= 0:
        return 0.0
    if x >= 1:
        return 1.0
    if x > (a + 1) / (a + b + 2):
        return 1.0 - betainc(b, a, 1 - x)
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log(1 - x)) / a
    f, c, d = 1.0, 1.0, 0.0
    for i in range(400):
        m = i // 2
        if i == 0:
            num = 1.0
        elif i % 2 == 0:
            num = m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m))
        else:
            num = -((a + m) * (a + b + m) * x) / ((a + 2 * m) * (a + 2 * m + 1))
        d = 1.0 + num * d
        d = 1.0 / (d if abs(d) > 1e-30 else 1e-30)
        c = 1.0 + num / c
        c = c if abs(c) > 1e-30 else 1e-30
        f *= c * d
        if abs(1.0 - c * d) < 1e-12:
            break
    return front * (f - 1.0)


def t_sf2(t, df):
    """Two-sided p of Student's t."""
    return betainc(df / 2, 0.5, df / (df + t * t))


def t_quantile(df, q=0.975):
    lo, hi = 0.0, 100.0
    for _ in range(100):
        mid = (lo + hi) / 2
        if 1 - t_sf2(mid, df) / 2 < q:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def mean_ci(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    n = len(xs)
    if n == 0:
        return float("nan"), float("nan"), 0
    m = float(np.mean(xs))
    if n == 1:
        return m, float("nan"), 1
    return m, t_quantile(n - 1) * float(np.std(xs, ddof=1)) / math.sqrt(n), n


def welch_p(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2 or len(b) < 2:
        return float("nan")
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    if va + vb == 0:
        return 1.0 if a.mean() == b.mean() else 0.0
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    return t_sf2(abs(t), df)


def fmt(m, ci, n, prec):
    if not math.isfinite(m):
        return "–"
    return f"{m:.{prec}f} ± {ci:.{prec}f}" if n > 1 and math.isfinite(ci) else f"{m:.{prec}f}"


def fmt_p(p):
    """A p-value as swarmpilot's reports print it: three decimals, "< 0.001" below."""
    if not math.isfinite(p):
        return "–"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def read_jsonl(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def samples_to_reach(metrics, level, window=5):
    """Env steps at the first iteration where the moving mean (5 iterations) of the
    training return reaches `level` (the rule of swarmpilot experiment's Table II)."""
    pts = [(m["env_steps"], m["reward"]) for m in metrics if m.get("reward") is not None]
    for i in range(len(pts)):
        w = pts[max(0, i - window + 1) : i + 1]
        if np.mean([p[1] for p in w]) >= level:
            return pts[i][0]
    return None


class Runs:
    """peer.sh's run directory, or the archive of what the report read from one.
    Every file read is remembered (`read`), so it can be published."""

    def __init__(self, path):
        self.files = {}
        if os.path.isdir(path):
            self.root = path
        else:
            self.root = None
            with tarfile.open(path, "r:gz") as t:
                for m in t.getmembers():
                    if m.isfile():
                        self.files[m.name] = t.extractfile(m).read()
        self.read = {}

    def text(self, rel):
        """The file's text, or None when it is absent."""
        if self.root is None:
            data = self.files.get(rel)
        else:
            p = os.path.join(self.root, rel)
            data = open(p, "rb").read() if os.path.isfile(p) else None
        if data is not None:
            self.read[rel] = data
        return None if data is None else data.decode()

    def seeds(self, rel):
        """The seedK directories under rel."""
        if self.root is None:
            names = {n[len(rel) + 1 :].split("/")[0] for n in self.files if n.startswith(rel + "/")}
        else:
            d = os.path.join(self.root, rel)
            names = {x for x in os.listdir(d) if os.path.isdir(os.path.join(d, x))} if os.path.isdir(d) else set()
        return sorted(x for x in names if x.startswith("seed"))

    def publish(self, path):
        """Writes every file read as a reproducible archive (sorted, no times)."""
        raw = io.BytesIO()
        with tarfile.open(fileobj=raw, mode="w", format=tarfile.PAX_FORMAT) as t:
            for name in sorted(self.read):
                info = tarfile.TarInfo(name)
                info.size, info.mtime, info.mode = len(self.read[name]), 0, 0o644
                t.addfile(info, io.BytesIO(self.read[name]))
        with open(path + ".tmp", "wb") as f:
            with gzip.GzipFile(fileobj=f, mode="wb", mtime=0, filename="") as g:
                g.write(raw.getvalue())
        os.replace(path + ".tmp", path)


def parse_jsonl(text):
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def load(runs, sc):
    out = {}
    for who, d, key, *_ in TRAINERS:
        rs = []
        for s in runs.seeds(f"{d}/{sc}"):
            rd = f"{d}/{sc}/{s}"
            ev_text = runs.text(f"{rd}/eval.json" if key is None else f"{rd}/result.json")
            if ev_text is None:
                continue
            ev = json.loads(ev_text)
            ev = ev if key is None else ev.get(key)
            if ev is None:
                continue
            ev = {k: ev[k]["mean"] for k, _, _ in METRICS}
            metrics = parse_jsonl(runs.text(f"{rd}/metrics.jsonl"))
            # Published with the rest: what trained it (binary, config, times).
            for f in ("provenance.json", "config.toml", "scenario.toml"):
                runs.text(f"{rd}/{f}")
            rs.append({"seed": s, "eval": ev, "metrics": metrics})
        out[who] = rs
    refs = {}
    for p in ("random", "greedy", "local-greedy"):
        v = runs.text(f"ref/{sc}-{p}.json")
        if v is not None:
            v = json.loads(v)
            refs[p] = {k: v[k]["mean"] for k, _, _ in METRICS}
    return out, refs


def curve(ax, runs, key, label, colour):
    if not runs:
        return
    grid = np.array([m["env_steps"] for m in runs[0]["metrics"]])
    ys = []
    for r in runs:
        xs = np.array([m["env_steps"] for m in r["metrics"]])
        y = np.array([np.nan if m.get(key) is None else m[key] for m in r["metrics"]], float)
        ys.append(np.interp(grid, xs, y))
    ys = np.array(ys)
    m = np.nanmean(ys, axis=0)
    ax.plot(grid, m, color=colour, label=f"{label} ({len(runs)} seeds)")
    if len(runs) > 1:
        ci = t_quantile(len(runs) - 1) * np.nanstd(ys, axis=0, ddof=1) / math.sqrt(len(runs))
        ax.fill_between(grid, m - ci, m + ci, color=colour, alpha=0.2)


def cpu_model():
    """The CPU's model name (Linux), else what platform says."""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(runs_path, out_dir, figures=True, echo=True):
    os.makedirs(out_dir, exist_ok=True)
    runs = Runs(runs_path)
    if figures:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    md = []
    summary = {}
    # The machine the runs trained on, kept in the archive.
    host = runs.text("host.txt")
    if host is None:
        host = cpu_model()
        runs.read["host.txt"] = host.encode()
    for sc in ("3x8", "5x12"):
        data, refs = load(runs, sc)
        if not any(data.values()):
            continue
        md.append(f"### {sc}\n")
        md.append("| trainer | seeds | env steps | train (s) | " + " | ".join(h for _, h, _ in METRICS) + " |")
        md.append("|---|---|---|---|" + "---|" * len(METRICS))
        rows = {}
        for who, _, _, name, *_ in TRAINERS:
            rs = data[who]
            if not rs:
                continue
            steps = [r["metrics"][-1]["env_steps"] for r in rs]
            wall = [r["metrics"][-1]["wall_s"] for r in rs]
            cells = []
            for k, _, prec in METRICS:
                m, ci, n = mean_ci([r["eval"][k] for r in rs])
                cells.append(fmt(m, ci, n, prec))
            rows[who] = {k: [r["eval"][k] for r in rs] for k, _, _ in METRICS}
            md.append(f"| {name} | {len(rs)} | {np.mean(steps):,.0f} | {np.mean(wall):.0f} | " + " | ".join(cells) + " |")
        for p in ("local-greedy", "greedy", "random"):
            if p in refs:
                md.append(f"| *{p}* (planner) | – | – | – | " + " | ".join(f"{refs[p][k]:.{prec}f}" for k, _, prec in METRICS) + " |")
        md.append("")
        if "ours" in rows and len(rows) > 1:
            entry = {"ours": rows["ours"], "references": refs}
            for who, _, _, _, short, *_ in TRAINERS[1:]:
                if who not in rows:
                    continue
                p_d = welch_p(rows["ours"]["mean_inspection_delay_s"], rows[who]["mean_inspection_delay_s"])
                p_r = welch_p(rows["ours"]["episode_return"], rows[who]["episode_return"])
                against = "the peer" if who == "peer" else short
                md.append(f"Welch's p, ours against {against}: delay {fmt_p(p_d)}, return {fmt_p(p_r)}.\n")
                key = "" if who == "peer" else f"_{who}"
                entry[who] = rows[who]
                entry[f"p_delay{key}"], entry[f"p_return{key}"] = p_d, p_r
            # The key order of the first report (ours, peer, its p, references).
            order = ["ours", "peer", "p_delay", "p_return", "references"]
            summary[sc] = {k: entry[k] for k in order if k in entry} | {k: v for k, v in entry.items() if k not in order}
        if "random" in refs and "greedy" in refs:
            rr, rg = refs["random"]["episode_return"], refs["greedy"]["episode_return"]
            md.append(f"Env steps until the training return (moving mean over 5 iterations) reaches L(p) = R_rand + p·(R_greedy − R_rand), R_rand = {rr:.1f}, R_greedy = {rg:.1f} (Table II's levels; mean ± 95 % CI over the seeds that reached it):\n")
            md.append("| trainer | " + " | ".join(f"L({p}) = {rr + p * (rg - rr):.1f}" for p in LEVELS) + " |")
            md.append("|---|" + "---|" * len(LEVELS))
            # The training curve is one per run: the sampled rows have none of their own.
            for who, _, _, _, name, label, _ in TRAINERS:
                rs = data[who]
                if not rs or label is None:
                    continue
                cells = []
                for p in LEVELS:
                    xs = [samples_to_reach(r["metrics"], rr + p * (rg - rr)) for r in rs]
                    got = [x for x in xs if x is not None]
                    if not got:
                        cells.append(f"not reached (0/{len(rs)})")
                    else:
                        m, ci, n = mean_ci(got)
                        cells.append(f"{fmt(m, ci, n, 0)} ({n}/{len(rs)})")
                md.append(f"| {name} | " + " | ".join(cells) + " |")
            md.append("")
        png = f"curves-{sc}.png"
        md.append(f"![{sc} learning curves]({png})\n")
        if not figures:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        for ax, (key, title) in zip(axes, (("delay", "inspection delay (s)"), ("reward", "return"))):
            for who, _, _, _, _, label, colour in TRAINERS:
                if label is not None:
                    curve(ax, data[who], key, label, colour)
            rkey = "mean_inspection_delay_s" if key == "delay" else "episode_return"
            for p, ls in (("local-greedy", "--"), ("greedy", ":")):
                if p in refs:
                    ax.axhline(refs[p][rkey], color="grey", ls=ls, label=p)
            ax.set_xlabel("env steps")
            ax.set_title(f"{sc}: training episodes' {title}")
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, png), dpi=90)
        plt.close(fig)
    write(os.path.join(out_dir, "tables.md"), "\n".join(md) + "\n")
    fill_readme(os.path.join(out_dir, "README.md"), "\n".join(md) + "\n")
    write(os.path.join(out_dir, "summary.json"), json.dumps({"host": host, **summary}, indent=1))
    if runs.root is not None:
        runs.publish(os.path.join(out_dir, "runs.tar.gz"))
    if echo:
        print("\n".join(md))


MARK = ("<!-- collect:peer-tables -->\n", "<!-- /collect:peer-tables -->")


def fill_readme(path, tables):
    """Copies the tables into the README between its peer-tables markers."""
    if not os.path.isfile(path):
        return
    text = open(path).read()
    i, j = text.find(MARK[0]), text.find(MARK[1])
    if i < 0 or j < i:
        return
    write(path, text[: i + len(MARK[0])] + tables + text[j:])


def write(path, text):
    with open(path + ".tmp", "w") as f:
        f.write(text)
    os.replace(path + ".tmp", path)


def check(out_dir):
    """Rebuilds the tables and summary from out_dir's archive; 1 on a difference."""
    with tempfile.TemporaryDirectory() as tmp:
        with open(os.path.join(out_dir, "README.md")) as src, open(os.path.join(tmp, "README.md"), "w") as dst:
            dst.write(src.read())
        main(os.path.join(out_dir, "runs.tar.gz"), tmp, figures=False, echo=False)
        bad = [f for f in ("tables.md", "summary.json", "README.md")
               if open(os.path.join(tmp, f)).read() != open(os.path.join(out_dir, f)).read()]
    for f in bad:
        print(f"{out_dir}/{f} does not rebuild from its runs.tar.gz", file=sys.stderr)
    if not bad:
        print(f"{out_dir}: tables.md, summary.json and the README's tables rebuild from runs.tar.gz")
    return 1 if bad else 0


def levels(study, sc):
    """Each arm of a study: env steps until its training return reaches L(p)."""
    import glob

    summary = json.load(open(os.path.join(study, "summary.json")))
    rr = summary[f"{sc}/random"]["episode_return"]["mean"]
    rg = summary[f"{sc}/greedy"]["episode_return"]["mean"]
    print(f"{study}: R_rand = {rr:.1f}, R_greedy = {rg:.1f}\n")
    print("| arm | delay (s) | " + " | ".join(f"L({p}) = {rr + p * (rg - rr):.1f}" for p in LEVELS) + " |")
    print("|---|---|" + "---|" * len(LEVELS))
    import tomllib

    spec = tomllib.load(open(os.path.join(study, "study.toml"), "rb"))
    # The runs: runs/ in the study, else its published runs.tar.gz.
    archive = os.path.join(study, "runs.tar.gz")
    packed = None
    if not os.path.isdir(os.path.join(study, "runs")) and os.path.isfile(archive):
        import tarfile

        packed = tarfile.open(archive, "r:gz")
    for arm in [a["name"] for a in spec["arm"] if a["scenario"] == sc and "policy" not in a]:
        if packed is None:
            runs = sorted(glob.glob(os.path.join(study, "runs", arm, "*", "metrics.jsonl")))
            ms = [read_jsonl(r) for r in runs]
        else:
            names = sorted(
                n for n in packed.getnames() if n.startswith(f"runs/{arm}/") and n.endswith("/metrics.jsonl")
            )
            ms = [[json.loads(l) for l in packed.extractfile(n).read().decode().splitlines() if l.strip()] for n in names]
        if not ms or arm not in summary:
            continue
        d = summary[arm]["mean_inspection_delay_s"]
        cells = []
        for p in LEVELS:
            got = [x for x in (samples_to_reach(m, rr + p * (rg - rr)) for m in ms) if x is not None]
            if got:
                m, ci, n = mean_ci(got)
                cells.append(f"{fmt(m, ci, n, 0)} ({n}/{len(ms)})")
            else:
                cells.append(f"not reached (0/{len(ms)})")
        print(f"| {arm} | {fmt(d['mean'], d['ci95'], len(ms), 2)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    if sys.argv[1] == "--levels":
        levels(sys.argv[2], sys.argv[3])
    elif sys.argv[1] == "--check":
        sys.exit(check(sys.argv[2]))
    else:
        main(sys.argv[1], sys.argv[2])
