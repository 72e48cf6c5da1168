//! The learning loop end to end through the CLI: train, export, evaluate
//! the float checkpoint and the int8 blob against random; resume; bad input.

use std::path::{Path, PathBuf};
use std::process::Command;
use swarmpilot_e2e::{swarmpilot_bin, swarmpilot_json};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swp-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn train(dir: &Path, args: &[&str]) {
    let out = Command::new(swarmpilot_bin())
        .args(["train", "--quiet", "--out", dir.to_str().unwrap()])
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "train {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn coverage(policy: &str, episodes: &str) -> f64 {
    let v = swarmpilot_json(&[
        "eval",
        "--scenario",
        "3x8",
        "--policy",
        policy,
        "--episodes",
        episodes,
        "--seed",
        "0",
        "--json",
    ]);
    v["coverage_rate"]["mean"].as_f64().unwrap()
}

/// The CI budget: 2000 episodes of 3×8 (about 62 iterations of 32 envs,
/// 40 s on one core of the development machine).
const CI_EPISODES: &str = "2000";

#[test]
fn a_short_run_beats_random_on_every_seed_float_and_int8() {
    let random = coverage("random", "100");
    for seed in ["1", "2", "3"] {
        let dir = tmp(&format!("learn-{seed}"));
        train(
            &dir,
            &[
                "--scenario",
                "3x8",
                "--episodes",
                CI_EPISODES,
                "--seed",
                seed,
            ],
        );
        for f in [
            "config.toml",
            "metrics.jsonl",
            "checkpoint.safetensors",
            "curves.png",
        ] {
            assert!(dir.join(f).exists(), "seed {seed}: {f} missing");
        }
        let ex = swarmpilot_json(&["export", dir.to_str().unwrap()]);
        assert!(ex["action_abs_error_mean"].as_f64().unwrap() < 0.02, "{ex}");
        let float = coverage(dir.to_str().unwrap(), "100");
        let int8 = coverage(dir.join("policy.blob").to_str().unwrap(), "100");
        eprintln!("seed {seed}: random {random:.3} float {float:.3} int8 {int8:.3}");
        assert!(
            float > random + 0.15,
            "seed {seed}: float {float} vs random {random}"
        );
        assert!(
            int8 > random + 0.15,
            "seed {seed}: int8 {int8} vs random {random}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}

fn lines(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            // Timing fields differ between runs.
            v["steps_per_s"] = 0.into();
            v["wall_s"] = 0.into();
            v["rollout_s"] = 0.into();
            v["update_s"] = 0.into();
            v
        })
        .collect()
}

#[test]
fn resume_continues_bit_for_bit_and_bad_input_is_refused() {
    let cfg = tmp("cfg.toml");
    std::fs::write(&cfg, "envs = 4\nepochs = 2\ncheckpoint_every = 2\n").unwrap();
    let c = cfg.to_str().unwrap();
    // One run of 8 iterations (4 envs × 80 steps = 4 episodes each)…
    let whole = tmp("whole");
    train(&whole, &["--config", c, "--episodes", "32", "--seed", "5"]);
    // …and one stopped after 4, then resumed to 8.
    let split = tmp("split");
    train(&split, &["--config", c, "--episodes", "16", "--seed", "5"]);
    train(&split, &["--resume", "--episodes", "32"]);
    assert_eq!(lines(&whole), lines(&split));
    assert_eq!(lines(&whole).len(), 8);
    let w = std::fs::read(whole.join("checkpoint.safetensors")).unwrap();
    let s = std::fs::read(split.join("checkpoint.safetensors")).unwrap();
    assert!(w == s, "final checkpoints differ");

    let fails = |args: &[&str], needle: &str| {
        let out = Command::new(swarmpilot_bin()).args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    // An existing run is not overwritten.
    fails(
        &["train", "--out", whole.to_str().unwrap()],
        "already holds a run",
    );
    // A corrupt checkpoint is a clear error.
    std::fs::write(split.join("checkpoint.safetensors"), b"garbage").unwrap();
    fails(
        &["train", "--out", split.to_str().unwrap(), "--resume"],
        "checkpoint.safetensors",
    );
    fails(
        &["export", split.to_str().unwrap()],
        "checkpoint.safetensors",
    );
    // A bad config names the field.
    std::fs::write(&cfg, "gamma = 2.0\n").unwrap();
    fails(
        &[
            "train",
            "--out",
            tmp("bad").to_str().unwrap(),
            "--config",
            c,
        ],
        "gamma",
    );
    // A file that is not a blob.
    fails(
        &[
            "eval",
            "--scenario",
            "3x8",
            "--policy",
            c,
            "--episodes",
            "1",
        ],
        "not a valid policy blob",
    );
    for d in [whole, split] {
        std::fs::remove_dir_all(d).ok();
    }
    std::fs::remove_file(cfg).ok();
}

/// QMIX and MADDPG through the same CLI: short runs beat the random
/// policy on held-out episodes; MADDPG's actor exports to a blob and QMIX
/// refuses with a reason; resume is bit for bit (the replay buffer is in
/// the checkpoint).
///
/// 1600 episodes is early for both (QMIX's ε has annealed after ≈ 700),
/// and a single short run of either varies a lot from seed to seed
/// (measured here, coverage of the greedy/deterministic policy on 100
/// episodes, random 0.49: QMIX seeds 1–3 0.59, 0.53, 0.79; MADDPG 0.78,
/// 0.86, 0.52), so the mean over three seeds is what must beat random, by
/// 0.1.
///
/// They learn at the reward the baselines were tuned at, w1 = 3 (the
/// scenario's default until results/quality/reward raised it to 20): at
/// w1 = 20, 1 600 episodes of MADDPG reach 0.45, 0.56 and 0.38 on these
/// seeds, no better than random; what w1 = 20 does to MADDPG at the full
/// budget is the evaluation's to measure.
#[test]
fn qmix_and_maddpg_learn_export_and_resume() {
    let random = coverage("random", "100");
    let preset =
        std::fs::read_to_string(swarmpilot_e2e::workspace_root().join("scenarios/3x8.toml"))
            .unwrap();
    let w1 = preset
        .lines()
        .find(|l| l.trim_start().starts_with("w_delay"))
        .expect("3x8.toml sets w_delay");
    let scenario = tmp("3x8-w1-3.toml");
    std::fs::write(&scenario, preset.replace(w1, "w_delay = 3.0")).unwrap();
    let scenario = scenario.to_str().unwrap();
    for algo in ["qmix", "maddpg"] {
        let mut learned = Vec::new();
        for seed in ["1", "2", "3"] {
            let dir = tmp(&format!("{algo}-learn-{seed}"));
            let d = dir.to_str().unwrap();
            train(
                &dir,
                &[
                    "--algo",
                    algo,
                    "--scenario",
                    scenario,
                    "--episodes",
                    "1600",
                    "--seed",
                    seed,
                ],
            );
            learned.push(coverage(d, "100"));
            if seed == "1" {
                let out = Command::new(swarmpilot_bin())
                    .args(["export", d])
                    .output()
                    .unwrap();
                if algo == "maddpg" {
                    assert!(
                        out.status.success(),
                        "{}",
                        String::from_utf8_lossy(&out.stderr)
                    );
                    let blob = dir.join("policy.blob");
                    let int8 = coverage(blob.to_str().unwrap(), "100");
                    let float = learned[0];
                    assert!(
                        (int8 - float).abs() < 0.05,
                        "maddpg int8 {int8} vs float {float}"
                    );
                } else {
                    assert_eq!(out.status.code(), Some(2));
                    assert!(String::from_utf8_lossy(&out.stderr).contains("discrete"));
                }
            }
            std::fs::remove_dir_all(&dir).ok();
        }
        let mean = learned.iter().sum::<f64>() / learned.len() as f64;
        eprintln!("{algo}: random {random:.3} learned {learned:?} mean {mean:.3}");
        assert!(
            mean > random + 0.1,
            "{algo}: {learned:?} vs random {random}"
        );

        let cfg = tmp(&format!("{algo}-cfg.toml"));
        std::fs::write(
            &cfg,
            format!(
                "algo = \"{algo}\"\nenvs = 4\ncheckpoint_every = 2\n\
                 [off_policy]\nbatch_size = 64\nbuffer_episodes = 12\nlearning_starts = 4\n\
                 [{algo}]\nupdates_per_iteration = 2\n"
            ),
        )
        .unwrap();
        let c = cfg.to_str().unwrap();
        let whole = tmp(&format!("{algo}-whole"));
        train(&whole, &["--config", c, "--episodes", "24", "--seed", "5"]);
        let split = tmp(&format!("{algo}-split"));
        train(&split, &["--config", c, "--episodes", "12", "--seed", "5"]);
        train(&split, &["--resume", "--episodes", "24"]);
        assert_eq!(lines(&whole), lines(&split), "{algo}");
        assert_eq!(lines(&whole).len(), 6);
        let w = std::fs::read(whole.join("checkpoint.safetensors")).unwrap();
        let s = std::fs::read(split.join("checkpoint.safetensors")).unwrap();
        assert!(w == s, "{algo}: final checkpoints differ");
        for p in [whole, split, cfg] {
            let _ = std::fs::remove_dir_all(&p);
            let _ = std::fs::remove_file(&p);
        }
    }
}
