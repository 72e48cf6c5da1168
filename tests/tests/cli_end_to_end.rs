//! The README's main command and a user-written scenario, end to end
//! through the `swarmpilot` binary.

use serde_json::Value;
use swarmpilot_e2e::swarmpilot_json;

#[test]
fn readme_main_command_runs_and_greedy_covers_the_faults() {
    let v = swarmpilot_json(&[
        "eval",
        "--scenario",
        "3x8",
        "--policy",
        "greedy",
        "--json",
        "--episodes",
        "20",
    ]);
    assert!(v["coverage_rate"]["mean"].as_f64().unwrap() > 0.95);
}

#[test]
fn a_user_scenario_file_with_its_own_layout_runs() {
    let dir = std::env::temp_dir().join(format!("swarmpilot-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("hangar.toml");
    std::fs::write(
        &path,
        r#"
name = "hangar"
n_uavs = 2
n_faults = 5
[world]
size_m = 60.0
episode_steps = 50
[uav]
sensing_range_m = 8.0
[[zones]]
x0 = 20.0
y0 = 20.0
x1 = 40.0
y1 = 40.0
[[walls]]
x0 = 30.0
y0 = 0.0
x1 = 30.0
y1 = 15.0
height_m = 4.0
"#,
    )
    .unwrap();
    let scenario = path.to_str().unwrap();
    let run = |policy: &str| -> Value {
        swarmpilot_json(&[
            "eval",
            "--scenario",
            scenario,
            "--policy",
            policy,
            "--episodes",
            "20",
            "--json",
            "--seed",
            "4",
        ])
    };
    let g = run("greedy");
    assert_eq!(g["scenario"], "hangar");
    let o = run("optimal");
    let bound = o["delay_lower_bound_s"]["mean"].as_f64().unwrap();
    assert!(bound <= g["mean_inspection_delay_s"]["mean"].as_f64().unwrap());
    assert_eq!(g["zone_violations"]["mean"].as_f64().unwrap(), 0.0);
    std::fs::remove_dir_all(dir).unwrap();
}
