//! `swarmpilot study` end to end on a tiny spec: two trained arms (one with
//! a config key and a scenario override) and a planner arm, run here,
//! collected into a report with the comparison, the references and where
//! each policy's delay goes; a second run skips what is finished; bad specs
//! are clear errors (exit 2, naming what is wrong).

use std::process::{Command, Output};
use swarmpilot_e2e::{swarmpilot_bin, temp_dir};

fn swarmpilot(args: &[&str]) -> Output {
    Command::new(swarmpilot_bin())
        .args(args)
        .output()
        .expect("run swarmpilot")
}

const SPEC: &str = r#"
title = "A tiny study"
question = "Does more exploration help?"
seeds = 2
episodes = 64
eval_episodes = 10
references = ["greedy", "local-greedy"]

[[arm]]
name = "base"
scenario = "3x8"
note = "MAPPO"
config = { algo = "mappo" }

[[arm]]
name = "explore"
scenario = "3x8"
note = "MAPPO, log σ 0.5, w1 = 3"
compare_to = "base"
config = { algo = "mappo", log_std_init = 0.5 }
scenario_overrides = { reward = { w_delay = 3.0 } }

[[arm]]
name = "planner"
scenario = "3x8"
note = "the decentralised planner"
policy = "local-greedy"
"#;

#[test]
fn a_study_runs_resumes_and_reports_where_the_delay_goes() {
    let dir = temp_dir("study");
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, SPEC).unwrap();
    let out_dir = dir.join("out");
    let (s, o) = (spec.to_str().unwrap(), out_dir.to_str().unwrap());
    let out = swarmpilot(&["study", "--spec", s, "--out", o, "--jobs", "2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = std::fs::read_to_string(out_dir.join("report.md")).unwrap();
    for needle in [
        "# A tiny study",
        "## 3x8",
        "| base | MAPPO | 2 |",
        "| explore | MAPPO, log σ 0.5, w1 = 3 | 2 |",
        " vs base |",
        "| *local-greedy* | planner | – |",
        "### Where the delay goes",
        "until in view (s)",
        "curves-3x8-delay.png",
    ] {
        assert!(report.contains(needle), "{needle:?} not in\n{report}");
    }
    // The breakdown has a row per trained arm and per reference.
    let breakdown = &report[report.find("### Where the delay goes").unwrap()..];
    for row in ["| base | 2 |", "| explore | 2 |", "| *greedy* | – |"] {
        assert!(breakdown.contains(row), "{row:?} not in\n{breakdown}");
    }
    // The override reached the run's scenario, the config key its config.
    let sc = std::fs::read_to_string(out_dir.join("runs/explore/seed1/scenario.toml")).unwrap();
    assert!(sc.contains("w_delay = 3.0"), "{sc}");
    let cfg = std::fs::read_to_string(out_dir.join("runs/explore/seed1/config.toml")).unwrap();
    assert!(cfg.contains("log_std_init = 0.5"), "{cfg}");
    let result: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.join("runs/base/seed0/result.json")).unwrap(),
    )
    .unwrap();
    let ev = result["eval"].as_object().unwrap().values().next().unwrap();
    assert!(ev["diagnostics"]["discovery_s"]["mean"].is_f64(), "{ev}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["explore"]["seeds"], 2);

    // A second run trains nothing again.
    let again = swarmpilot(&["study", "--spec", s, "--out", o]);
    assert!(again.status.success());
    let log = String::from_utf8_lossy(&again.stderr);
    assert!(log.contains("4 runs, 4 finished, 0 to go"), "{log}");

    // Published: the runs in one archive, and the report rebuilt from it
    // alone, byte for byte.
    let summary_text = std::fs::read_to_string(out_dir.join("summary.json")).unwrap();
    let packed = swarmpilot(&["study", "--pack", o]);
    assert!(
        packed.status.success(),
        "{}",
        String::from_utf8_lossy(&packed.stderr)
    );
    assert!(!out_dir.join("runs").exists());
    assert!(out_dir.join("runs.tar.gz").is_file());
    for f in ["report.md", "summary.json", "curves-3x8-delay.png"] {
        std::fs::remove_file(out_dir.join(f)).unwrap();
    }
    let collected = swarmpilot(&["study", "--collect", o]);
    assert!(
        collected.status.success(),
        "{}",
        String::from_utf8_lossy(&collected.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(out_dir.join("report.md")).unwrap(),
        report
    );
    assert_eq!(
        std::fs::read_to_string(out_dir.join("summary.json")).unwrap(),
        summary_text
    );
    assert!(out_dir.join("curves-3x8-delay.png").is_file());
}

#[test]
fn bad_specs_are_clear_errors() {
    let dir = temp_dir("study-bad");
    let cases = [
        (
            "typo.toml",
            SPEC.replace("eval_episodes", "eval_episode"),
            "eval_episode",
        ),
        (
            "unknown-key.toml",
            SPEC.replace("log_std_init", "log_std_initial"),
            "log_std_initial",
        ),
        (
            "no-scenario.toml",
            SPEC.replace("\"3x8\"", "\"9x99\""),
            "9x99",
        ),
        (
            "not-toml.toml",
            "[[arm".to_string(),
            "not-toml.toml: TOML parse error",
        ),
    ];
    for (name, text, needle) in cases {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        let o = dir.join(format!("out-{name}"));
        let out = swarmpilot(&[
            "study",
            "--spec",
            p.to_str().unwrap(),
            "--out",
            o.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(needle), "{name}: {needle:?} not in {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
    }
}

/// Every published study folder of `results/` that holds its runs as an
/// archive (`swarmpilot study --pack`) rebuilds its report and summary
/// from that archive alone, byte for byte: copied with nothing but its
/// spec, archive and README, collected, compared with what is committed
/// (the README's marked tables included).
#[test]
fn published_studies_rebuild_their_reports_from_their_own_data() {
    let results = swarmpilot_e2e::workspace_root().join("results");
    let mut folders = Vec::new();
    let mut stack = vec![results.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n == "runs.tar.gz")
                && d.join("study.toml").is_file()
            {
                folders.push(d.clone());
            }
        }
    }
    folders.sort();
    assert!(folders.len() >= 4, "published studies: {folders:?}");
    let mut marked = 0;
    for (k, src) in folders.iter().enumerate() {
        let dir = temp_dir(&format!("published-{k}"));
        let readme = std::fs::read_to_string(src.join("README.md")).unwrap_or_default();
        marked += usize::from(readme.contains("<!-- collect:arms-"));
        for f in ["study.toml", "runs.tar.gz", "README.md"] {
            if src.join(f).is_file() {
                std::fs::copy(src.join(f), dir.join(f)).unwrap();
            }
        }
        let out = swarmpilot(&["study", "--collect", dir.to_str().unwrap()]);
        assert!(
            out.status.success(),
            "{}: {}",
            src.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        // The README's tables between `<!-- collect:… -->` markers are the
        // data's: the page comes out as committed.
        for f in ["report.md", "summary.json", "README.md"] {
            if !src.join(f).is_file() {
                continue;
            }
            let want = std::fs::read_to_string(src.join(f)).unwrap();
            let got = std::fs::read_to_string(dir.join(f)).unwrap();
            assert!(
                got == want,
                "{}/{f} does not rebuild from its runs.tar.gz",
                src.display()
            );
        }
    }
    assert!(
        marked >= 1,
        "no published study README has its tables from the data"
    );
}
