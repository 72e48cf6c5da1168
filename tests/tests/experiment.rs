//! `swarmpilot experiment` end to end on the smoke budget: plan, run some
//! runs by their own commands (as a cluster would), collect a partial
//! report, finish the rest locally (finished runs skipped), and the
//! complete report with every table and figure; bad input.

use std::path::Path;
use std::process::{Command, Output};
use swarmpilot_e2e::{swarmpilot_bin, temp_dir};

fn swarmpilot(args: &[&str]) -> Output {
    Command::new(swarmpilot_bin())
        .args(args)
        .output()
        .expect("run swarmpilot")
}

fn ok(args: &[&str]) -> String {
    let out = swarmpilot(args);
    assert!(
        out.status.success(),
        "swarmpilot {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn plan_partial_collect_resume_and_the_full_report() {
    let dir = temp_dir("experiment");
    let d = dir.to_str().unwrap();
    ok(&["experiment", "--budget", "smoke", "--plan", d]);
    let commands = std::fs::read_to_string(dir.join("commands.txt")).unwrap();
    let lines: Vec<&str> = commands.lines().collect();
    // 3 scenarios × 4 algorithms + 4 ablations, one seed.
    assert_eq!(lines.len(), 16, "{commands}");
    assert!(lines.iter().all(|l| l.contains("experiment --run-one")));
    let sbatch = std::fs::read_to_string(dir.join("slurm.sbatch")).unwrap();
    assert!(sbatch.contains("#SBATCH --array=1-16"), "{sbatch}");
    assert!(sbatch.contains("SLURM_ARRAY_TASK_ID"));
    // Three runs by their own commands, through a shell, as sbatch would.
    for line in &lines[..3] {
        let st = Command::new("sh").arg("-c").arg(line).status().unwrap();
        assert!(st.success(), "{line}");
    }
    ok(&["experiment", "--collect", d]);
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(report.contains("**3 of 16**"), "{report}");
    assert!(report.contains("Not finished yet (13)"));
    // The rest here: the three finished runs are skipped.
    let log = ok(&["experiment", "--budget", "smoke", "--out", d, "--jobs", "2"]);
    assert!(log.contains("16 runs, 3 finished, 13 to go"), "{log}");
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(report.contains("**16 of 16**"), "{report}");
    for section in [
        "Samples to reach a reward level (Table II)",
        "### 3x8 (R_rand",
        "## Final policies",
        "| greedy planner |",
        "| optimal planner |",
        "## Ablations of MAPPO-LLM on 5x12",
        "mappo-llm --no-gcn-message",
        "## int8 blob vs float policy",
        "## Swarm-size transfer (trained on 5x12)",
        "| 16x40 | mappo-llm trained on 5x12 |",
        "| 8x20 | qmix trained on 8x20 |",
    ] {
        assert!(
            report.contains(section),
            "report lacks {section:?}:\n{report}"
        );
    }
    assert!(!report.contains("Not finished yet"));
    for fig in [
        "reward_3x8.png",
        "delay_5x12.png",
        "coverage_8x20.png",
        "energy.png",
        "ablations_5x12.png",
    ] {
        let bytes = std::fs::read(dir.join("figures").join(fig)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{fig}");
    }
    // Each run: its config, the evaluation on the training scenario (and
    // the transfer targets for 5×12), a blob and its evaluation except
    // for QMIX.
    let r = json(&dir.join("runs/5x12/maddpg/seed0/result.json"));
    assert_eq!(r["algo"], "maddpg");
    for sc in ["5x12", "8x20", "16x40"] {
        let cov = r["eval"][sc]["coverage_rate"]["mean"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&cov), "{sc}: {cov}");
    }
    assert!(r["int8"]["coverage_rate"]["mean"].is_f64());
    assert!(dir.join("runs/5x12/maddpg/seed0/policy.blob").exists());
    let q = json(&dir.join("runs/3x8/qmix/seed0/result.json"));
    assert!(q["int8"].is_null() && q["eval"]["3x8"].is_object());
    let cfg =
        std::fs::read_to_string(dir.join("runs/5x12/mappo-llm--no-contrastive/seed0/config.toml"))
            .unwrap();
    assert!(cfg.contains("contrastive = false"), "{cfg}");
    // Running again does nothing new and gives the same report.
    ok(&["experiment", "--budget", "smoke", "--out", d]);
    assert_eq!(
        std::fs::read_to_string(dir.join("report.md")).unwrap(),
        report
    );
    // Another experiment in the same directory is refused.
    let out = swarmpilot(&[
        "experiment",
        "--budget",
        "smoke",
        "--seeds",
        "2",
        "--out",
        d,
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("holds another experiment"));
    std::fs::remove_dir_all(&dir).ok();
}

/// The runs run on threads of one process: one that fails is reported
/// (with its log) while the others finish.
#[test]
fn a_failed_run_is_reported_and_the_others_finish() {
    let dir = temp_dir("experiment-fail");
    let d = dir.to_str().unwrap();
    let plan = [
        "experiment",
        "--budget",
        "smoke",
        "--scenarios",
        "3x8",
        "--algos",
        "mappo",
        "--seeds",
        "2",
        "--ablations-on",
        "none",
        "--transfer-from",
        "none",
    ];
    ok(&[&plan[..], &["--plan", d]].concat());
    let broken = dir.join("runs/3x8/mappo/seed1");
    let cfg = std::fs::read_to_string(broken.join("config.toml")).unwrap();
    std::fs::write(broken.join("config.toml"), cfg + "lr = \n").unwrap();
    let out = swarmpilot(&[&plan[..], &["--out", d, "--jobs", "2"]].concat());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("1 run(s) failed") && err.contains("seed1"),
        "{err}"
    );
    assert!(
        dir.join("runs/3x8/mappo/seed0/result.json").exists(),
        "{err}"
    );
    assert!(!broken.join("result.json").exists());
    let log = std::fs::read_to_string(broken.join("log.txt")).unwrap();
    assert!(
        log.contains("config.toml") && log.contains("error"),
        "{log}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = temp_dir("experiment-bad");
    let d = dir.to_str().unwrap();
    let out = swarmpilot(&["experiment", "--collect", d]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("experiment.toml"));
    let out = swarmpilot(&[
        "experiment",
        "--budget",
        "smoke",
        "--scenarios",
        "9x99",
        "--plan",
        d,
    ]);
    assert_eq!(out.status.code(), Some(2));
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("job.toml"), "label = 3\n").unwrap();
    let out = swarmpilot(&["experiment", "--run-one", run.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("job.toml"));
    let out = swarmpilot(&["experiment"]);
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).ok();
}

/// The published evaluation (`results/`: its plan, its runs as one
/// archive and its README) rebuilds from that data alone: copied with
/// nothing else, collected, and its `report.md`, every figure and the
/// README's marked tables (`<!-- collect:NAME -->`) come out as committed.
#[test]
fn the_published_evaluations_rebuild_their_reports_and_readme_tables() {
    let results = swarmpilot_e2e::workspace_root().join("results");
    // Today's evaluation at the root; the one at w1 = 3 and the
    // 8 000-episode one beside it.
    for (k, published) in [
        results.clone(),
        results.join("headline-w3"),
        results.join("headline-8k"),
    ]
    .iter()
    .enumerate()
    {
        rebuilds(published, &format!("published-experiment-{k}"));
    }
}

/// Collects a copy of the published evaluation in `published` from its
/// archive alone and compares the report, the README and every figure.
fn rebuilds(published: &Path, tag: &str) {
    let name = published.display().to_string();
    let dir = temp_dir(tag);
    for f in ["experiment.toml", "runs.tar.gz", "README.md"] {
        std::fs::copy(published.join(f), dir.join(f)).unwrap_or_else(|e| panic!("{name}/{f}: {e}"));
    }
    ok(&["experiment", "--collect", dir.to_str().unwrap()]);
    for f in ["report.md", "README.md"] {
        let want = std::fs::read_to_string(published.join(f)).unwrap();
        let got = std::fs::read_to_string(dir.join(f)).unwrap();
        assert!(
            got == want,
            "{name}/{f} does not rebuild from its runs.tar.gz"
        );
    }
    // Every figure too, byte for byte (the episodes fly the runs' blobs).
    let mut figures = 0;
    for e in std::fs::read_dir(published.join("figures")).unwrap() {
        let file = e.unwrap().file_name();
        let want = std::fs::read(published.join("figures").join(&file)).unwrap();
        let got = std::fs::read(dir.join("figures").join(&file)).unwrap_or_default();
        assert!(
            got == want,
            "{name}/figures/{} does not rebuild from its runs.tar.gz",
            file.to_string_lossy()
        );
        figures += 1;
    }
    assert!(figures >= 10, "{name}/figures holds {figures} figures");
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    let plan = std::fs::read_to_string(dir.join("experiment.toml")).unwrap();
    let mut tables = vec!["final-policies", "table-ii", "int8", "transfer"];
    if !plan.contains("ablations_on = \"\"") {
        tables.push("ablations");
    }
    for table in tables {
        assert!(
            readme.contains(&format!("<!-- collect:{table} -->")),
            "{name}/README.md has no {table} table from the data"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
