//! Every run records where it came from, and retrains bit for bit from its
//! own files: `swarmpilot train` writes `provenance.json` (binary commit,
//! command line, CPU, threads, start and end) and `scenario.toml` (every
//! key) beside `config.toml`, and `swarmpilot reproduce RUN` retrains the
//! run and compares every checkpoint tensor, the state and every metric.
//! Checked for MAPPO-LLM and for QMIX; a run whose files were edited does
//! not reproduce, and says what differs.

use serde_json::Value;
use std::path::Path;
use std::process::Command;
use swarmpilot_e2e::{swarmpilot_bin, temp_dir};

fn swarmpilot(args: &[&str]) -> std::process::Output {
    Command::new(swarmpilot_bin())
        .args(args)
        .output()
        .expect("run swarmpilot")
}

fn train(dir: &Path, algo: &str, episodes: &str) {
    let out = swarmpilot(&[
        "train",
        "--algo",
        algo,
        "--scenario",
        "3x8",
        "--episodes",
        episodes,
        "--seed",
        "5",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `swarmpilot reproduce RUN --out OUT`: its output and its JSON report
/// (`null` when it printed none).
fn reproduce(run: &Path, out: &Path) -> (std::process::Output, Value) {
    let o = swarmpilot(&[
        "reproduce",
        run.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let r = serde_json::from_slice(&o.stdout).unwrap_or(Value::Null);
    (o, r)
}

fn provenance(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("provenance.json")).unwrap()).unwrap()
}

#[test]
fn runs_record_their_provenance_and_reproduce_bit_for_bit() {
    let root = temp_dir("reproduce");
    for (algo, episodes) in [("mappo-llm", "48"), ("qmix", "16")] {
        let run = root.join(algo);
        train(&run, algo, episodes);
        let p = provenance(&run);
        assert_eq!(p["consistent"], true, "{p}");
        let s = &p["sessions"][0];
        let commit = s["build"]["git_commit"].as_str().unwrap();
        assert_eq!(commit.len(), 40, "a full commit hash: {commit}");
        assert!(s["build"]["git_dirty"].is_boolean());
        let cmd: Vec<&str> = s["command_line"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a.as_str().unwrap())
            .collect();
        assert!(cmd.contains(&"train") && cmd.contains(&algo), "{cmd:?}");
        assert!(!s["cpu_model"].as_str().unwrap().is_empty());
        assert!(s["threads"].as_u64().unwrap() >= 1);
        assert!(s["started_utc"].as_str().unwrap().ends_with('Z'));
        assert!(s["ended_utc"].as_str().unwrap() >= s["started_utc"].as_str().unwrap());
        assert!(s["to_iteration"].as_u64().unwrap() >= 1);
        // The resolved config and scenario, every key.
        assert_eq!(p["config"]["algo"], algo);
        assert_eq!(p["scenario"]["n_uavs"], 3);
        let scenario = std::fs::read_to_string(run.join("scenario.toml")).unwrap();
        for key in [
            "[world]",
            "[uav]",
            "[energy]",
            "[radio]",
            "[inspection]",
            "[reward]",
            "w_delay",
        ] {
            assert!(scenario.contains(key), "scenario.toml lacks {key}");
        }
        // Retrained from its own files: the same bit for bit.
        let again = root.join(format!("{algo}-again"));
        let (out, r) = reproduce(&run, &again);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{algo}: {err}");
        assert_eq!(r["identical"], true, "{r}");
        assert_eq!(r["differences"], serde_json::json!([]));
        assert!(err.contains("reproduced bit for bit"), "{err}");
        assert_eq!(provenance(&again)["consistent"], true);
    }
    // A run whose config was edited after training does not reproduce.
    let run = root.join("mappo-llm");
    let cpath = run.join("config.toml");
    let edited = std::fs::read_to_string(&cpath)
        .unwrap()
        .replace("seed = 5", "seed = 6");
    std::fs::write(&cpath, edited).unwrap();
    let (out, r) = reproduce(&run, &root.join("edited"));
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(r["identical"], false);
    let why = r["differences"].to_string();
    assert!(why.contains("tensor") && why.contains("config"), "{why}");
    // A missing run is bad input.
    let (out, _) = reproduce(&root.join("nope"), &root.join("x"));
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A published run keeps no checkpoint (`experiment --pack` leaves the
/// checkpoints, curves and logs out): moved elsewhere, it still retrains
/// bit for bit from its own files, its metrics, its evaluation in
/// `result.json` and its int8 blob compared; an edited result is caught.
#[test]
fn a_published_run_reproduces_from_its_own_files() {
    let root = temp_dir("reproduce-published");
    let d = root.join("exp");
    let out = swarmpilot(&[
        "experiment",
        "--budget",
        "smoke",
        "--scenarios",
        "3x8",
        "--algos",
        "mappo-llm",
        "--seeds",
        "1",
        "--ablations-on",
        "none",
        "--transfer-from",
        "none",
        "--out",
        d.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // What the archive holds of the run, somewhere else.
    let src = d.join("runs/3x8/mappo-llm/seed0");
    let run = root.join("published");
    std::fs::create_dir_all(&run).unwrap();
    for f in [
        "config.toml",
        "scenario.toml",
        "job.toml",
        "metrics.jsonl",
        "result.json",
        "provenance.json",
        "policy.blob",
    ] {
        std::fs::copy(src.join(f), run.join(f)).unwrap();
    }
    std::fs::remove_dir_all(&d).unwrap();
    let again = root.join("again");
    let (out, r) = reproduce(&run, &again);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert_eq!(r["identical"], true, "{r}");
    let compared = r["compared"].to_string();
    for what in ["metrics", "eval 3x8", "int8 blob"] {
        assert!(compared.contains(what), "{what} not compared: {compared}");
    }
    assert!(!compared.contains("checkpoint"), "{compared}");
    // A result edited after the fact does not reproduce.
    let rpath = run.join("result.json");
    let mut result: Value =
        serde_json::from_str(&std::fs::read_to_string(&rpath).unwrap()).unwrap();
    result["eval"]["3x8"]["mean_inspection_delay_s"]["mean"] = serde_json::json!(1.0);
    std::fs::write(&rpath, result.to_string()).unwrap();
    let (out, r) = reproduce(&run, &root.join("edited"));
    assert_eq!(out.status.code(), Some(1));
    assert!(
        r["differences"].to_string().contains("evaluation on 3x8"),
        "{r}"
    );
    std::fs::remove_dir_all(&root).ok();
}
