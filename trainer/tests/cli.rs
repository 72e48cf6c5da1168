//! The `swarmpilot` binary as a user runs it: output formats, traces and
//! errors.

use serde_json::Value;
use std::path::PathBuf;
use std::process::{Command, Output};

fn swarmpilot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_swarmpilot"))
        .args(args)
        .output()
        .expect("run swarmpilot")
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmpilot-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn eval_json(scenario: &str, policy: &str, episodes: &str) -> Value {
    let out = swarmpilot(&[
        "eval",
        "--scenario",
        scenario,
        "--policy",
        policy,
        "--episodes",
        episodes,
        "--seed",
        "3",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

#[test]
fn eval_json_has_every_key_and_greedy_beats_random() {
    let g = eval_json("3x8", "greedy", "30");
    assert_eq!(g["scenario"], "3x8");
    assert_eq!(g["policy"], "greedy");
    assert_eq!(g["episodes"], 30);
    assert_eq!(g["seed"], 3);
    for k in [
        "coverage_rate",
        "mean_inspection_delay_s",
        "energy_j",
        "collisions",
        "zone_violations",
    ] {
        assert!(g[k]["mean"].is_f64(), "{k}");
        assert!(g[k]["ci95"].as_f64().unwrap() >= 0.0, "{k}");
    }
    let r = eval_json("3x8", "random", "30");
    let cov = |v: &Value| v["coverage_rate"]["mean"].as_f64().unwrap();
    let delay = |v: &Value| v["mean_inspection_delay_s"]["mean"].as_f64().unwrap();
    assert!(
        cov(&g) > cov(&r) + 0.3,
        "greedy {} random {}",
        cov(&g),
        cov(&r)
    );
    assert!(delay(&g) < delay(&r));
    let o = eval_json("3x8", "optimal", "30");
    let bound = o["delay_lower_bound_s"]["mean"].as_f64().unwrap();
    assert!(bound <= delay(&o) && bound <= delay(&g));
    // Where the delay goes: the two parts add up to the delay (every fault
    // is inspected, so none counts as the episode length in either).
    let d = |v: &Value, k: &str| v["diagnostics"][k]["mean"].as_f64().unwrap();
    let parts = d(&g, "discovery_s") + d(&g, "view_to_inspected_s");
    assert!((parts - delay(&g)).abs() < 1e-3, "{parts} vs {}", delay(&g));
    assert!(d(&g, "approach_full_speed_share") > d(&r, "approach_full_speed_share"));
    assert!(d(&g, "heading_error_deg") < d(&r, "heading_error_deg"));
    let sectors = g["heading_error_by_bearing"]["mean_deg"]
        .as_array()
        .unwrap();
    assert_eq!(sectors.len(), 8);
}

#[test]
fn eval_table_is_readable() {
    let out = swarmpilot(&[
        "eval",
        "--scenario",
        "5x12",
        "--policy",
        "greedy",
        "--episodes",
        "5",
    ]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("coverage_rate") && text.contains("±"),
        "{text}"
    );
}

#[test]
fn trace_has_layout_then_one_line_per_uav_per_step() {
    let dir = tmpdir("trace");
    let path = dir.join("t.jsonl");
    let out = swarmpilot(&[
        "eval",
        "--scenario",
        "3x8",
        "--policy",
        "greedy",
        "--episodes",
        "2",
        "--trace",
        path.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut i = 0;
    let mut inspected_total = 0;
    for ep in 0..2u64 {
        let layout = &lines[i];
        assert_eq!(layout["episode"], ep);
        assert_eq!(layout["faults"].as_array().unwrap().len(), 8);
        assert_eq!(layout["uavs"].as_array().unwrap().len(), 3);
        assert_eq!(layout["zones"].as_array().unwrap().len(), 2);
        assert_eq!(layout["walls"].as_array().unwrap().len(), 2);
        i += 1;
        let mut last_energy = [0.0f64; 3];
        let mut t_expected = 1;
        assert_eq!(layout["policy"], "greedy");
        assert_eq!(layout["dt_s"], 1.0);
        while i < lines.len() && lines[i].get("t").is_some() {
            for uav in 0..3u64 {
                let l = &lines[i];
                assert_eq!(l["episode"], ep);
                assert_eq!(l["t"], t_expected);
                assert_eq!(l["uav"], uav);
                let e = l["energy_j"].as_f64().unwrap();
                let p = l["power_w"].as_f64().unwrap();
                // Energy is cumulative: it grows by P·Δt each step (Δt = 1 s).
                assert!((e - last_energy[uav as usize] - p).abs() < 1e-2, "{l}");
                last_energy[uav as usize] = e;
                let x = l["x"].as_f64().unwrap();
                assert!((0.0..=100.0).contains(&x));
                inspected_total += l["inspected"].as_array().unwrap().len();
                i += 1;
            }
            t_expected += 1;
        }
        // The episode closes with its metrics.
        assert_eq!(lines[i]["episode"], ep);
        assert_eq!(lines[i]["metrics"]["coverage"], 1.0);
        assert!(lines[i]["metrics"]["delay_s"].as_f64().unwrap() > 0.0);
        i += 1;
    }
    assert_eq!(i, lines.len());
    assert_eq!(
        inspected_total, 16,
        "greedy inspects every fault of both episodes"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn bench_env_prints_throughput_json() {
    let out = swarmpilot(&[
        "bench",
        "env",
        "--scenario",
        "3x8",
        "--envs",
        "16",
        "--steps",
        "10",
        "--threads",
        "2",
        "--repeats",
        "3",
    ]);
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let rate = v["agent_steps_per_s"].as_f64().unwrap();
    assert!(rate > 0.0);
    assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["threads"], 2);
    let windows: Vec<f64> = v["windows_agent_steps_per_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_f64().unwrap())
        .collect();
    assert_eq!(windows.len(), 3);
    // The reported rate is the median window's, between the extremes.
    let (lo, hi) = (
        v["agent_steps_per_s_min"].as_f64().unwrap(),
        v["agent_steps_per_s_max"].as_f64().unwrap(),
    );
    assert!(lo <= rate && rate <= hi);
    assert!(windows.contains(&rate));
}

#[test]
fn bench_update_prints_time_per_sample_for_both_kernels() {
    for kernels in ["fused", "reference"] {
        let out = swarmpilot(&[
            "bench",
            "update",
            "--batch",
            "96",
            "--reps",
            "3",
            "--kernels",
            kernels,
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["bench"], "update");
        assert_eq!(v["batch"], 96);
        assert_eq!(v["reps"], 3);
        let want = if kernels == "fused" {
            "Fused"
        } else {
            "Reference"
        };
        assert_eq!(v["kernels"], want);
        let (us, best) = (
            v["us_per_sample"].as_f64().unwrap(),
            v["best_us_per_sample"].as_f64().unwrap(),
        );
        assert!(best > 0.0 && best <= us, "{v}");
    }
}

fn assert_input_error(args: &[&str], needle: &str) {
    let out = swarmpilot(args);
    assert_eq!(out.status.code(), Some(2), "{args:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_input_exits_2_with_a_message_naming_it() {
    let dir = tmpdir("bad");
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let neg = write(
        "neg.toml",
        "n_uavs = 3\nn_faults = 8\n[uav]\nv_max_mps = -4.0\n",
    );
    assert_input_error(
        &["eval", "--scenario", &neg, "--policy", "greedy"],
        "uav.v_max_mps",
    );
    let typo = write(
        "typo.toml",
        "n_uavs = 3\nn_faults = 8\n[radio]\nbandwith_hz = 1e6\n",
    );
    assert_input_error(
        &["eval", "--scenario", &typo, "--policy", "greedy"],
        "bandwith_hz",
    );
    let ty = write("type.toml", "n_uavs = \"three\"\nn_faults = 8\n");
    assert_input_error(&["eval", "--scenario", &ty, "--policy", "greedy"], "n_uavs");
    let garbage = write("garbage.toml", "\u{0}\u{1}[[[ not toml");
    assert_input_error(
        &["eval", "--scenario", &garbage, "--policy", "greedy"],
        "invalid scenario",
    );
    assert_input_error(
        &["eval", "--scenario", "9x99", "--policy", "greedy"],
        "unknown scenario",
    );
    assert_input_error(
        &["eval", "--scenario", "3x8", "--policy", "telepathy"],
        "telepathy",
    );
    assert_input_error(
        &[
            "eval",
            "--scenario",
            "3x8",
            "--policy",
            "greedy",
            "--episodes",
            "0",
        ],
        "episodes",
    );
    assert_input_error(
        &["eval", "--scenario", "8x20", "--policy", "optimal"],
        "at most 3 UAVs",
    );
    assert_input_error(&["bench", "env", "--envs", "0"], "--envs");
    assert_input_error(
        &[
            "eval",
            "--scenario",
            "3x8",
            "--policy",
            "greedy",
            "--action-jitter",
            "2",
        ],
        "--action-jitter",
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn inspect_prints_the_blob_and_rejects_bad_ones_with_exit_2() {
    let golden = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../runtime/tests/golden/policy.blob"
    );
    let out = swarmpilot(&["inspect", golden]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "format version  2",
        "action head velocity",
        "trained groups  4",
        "crc32",
        "mlp_1",
        "58 -> 64",
        "MACs/inference",
        "parameters",
    ] {
        assert!(text.contains(needle), "{needle}: {text}");
    }
    let out = swarmpilot(&["inspect", golden, "--json"]);
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["format_version"], 2);
    assert_eq!(v["flags"]["action_head"], "velocity");
    assert_eq!(v["trained_groups"], 4);
    assert_eq!(v["layers"].as_array().unwrap().len(), 7);
    let dir = tmpdir("inspect");
    let mut bytes = std::fs::read(golden).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 0x40;
    let bad = dir.join("bad.blob");
    std::fs::write(&bad, &bytes).unwrap();
    assert_input_error(&["inspect", bad.to_str().unwrap()], "checksum mismatch");
    std::fs::write(&bad, &bytes[..100]).unwrap();
    assert_input_error(&["inspect", bad.to_str().unwrap()], "truncated");
    std::fs::write(&bad, b"hello").unwrap();
    assert_input_error(&["inspect", bad.to_str().unwrap()], "bad magic");
    assert_input_error(&["inspect", "/nonexistent.blob"], "cannot read");
    let err = String::from_utf8(swarmpilot(&["inspect", bad.to_str().unwrap()]).stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "one-line error: {err}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn render_draws_traces_and_policies_and_rejects_bad_input_with_exit_2() {
    let dir = tmpdir("render");
    let trace = dir.join("t.jsonl");
    let ok = |args: &[&str]| {
        let out = swarmpilot(args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let t = trace.to_str().unwrap();
    ok(&[
        "eval",
        "--scenario",
        "3x8",
        "--policy",
        "greedy",
        "--episodes",
        "3",
        "--trace",
        t,
    ]);
    let png = dir.join("a.png");
    let said = ok(&[
        "render",
        "--trace",
        t,
        "--episode",
        "2",
        "--scenario",
        "3x8",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(said.contains("greedy on 3x8 episode 2"), "{said}");
    assert!(said.contains("coverage 1.000"), "{said}");
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    let gif = dir.join("b.gif");
    let said = ok(&[
        "render",
        "--compare",
        "local-greedy",
        "greedy",
        "--scenario",
        "3x8",
        "--seed",
        "5",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert_eq!(said.lines().count(), 2, "{said}");
    assert_eq!(&std::fs::read(&gif).unwrap()[..3], b"GIF");
    // A trace cut mid-line, a trace of another scenario, an episode it
    // does not hold, an unknown policy: one line each, exit 2.
    let text = std::fs::read_to_string(&trace).unwrap();
    let cut = dir.join("cut.jsonl");
    std::fs::write(&cut, &text[..text.len() / 2]).unwrap();
    let out = dir.join("x.png");
    let o = out.to_str().unwrap();
    assert_input_error(
        &[
            "render",
            "--trace",
            cut.to_str().unwrap(),
            "--episode",
            "1",
            "--out",
            o,
        ],
        "not JSON",
    );
    assert_input_error(
        &["render", "--trace", t, "--scenario", "5x12", "--out", o],
        "is a trace of scenario 3x8, not 5x12",
    );
    assert_input_error(
        &["render", "--trace", t, "--episode", "9", "--out", o],
        "no episode 9 (it holds 3)",
    );
    assert_input_error(
        &[
            "render",
            "--policy",
            "no-such-policy",
            "--scenario",
            "3x8",
            "--out",
            o,
        ],
        "no-such-policy",
    );
    assert_input_error(
        &["render", "--policy", "greedy", "--out", o],
        "need --scenario",
    );
    std::fs::remove_dir_all(dir).unwrap();
}
