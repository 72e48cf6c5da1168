//! Interoperability with an independent MAVLink implementation: a pymavlink
//! ground station (`tests/python/gcs_interop.py`) against swarmpilot-sitl.
//!
//! The Python interpreter is `SWARMPILOT_PYTHON` (the test script makes a
//! venv with pymavlink and sets it), else `python3`. Without pymavlink the
//! test says so and passes, unless `SWARMPILOT_REQUIRE_PYMAVLINK` is set
//! (as in `scripts/test.sh`), where it fails.

use std::process::{Command, Stdio};
use std::time::Duration;
use swarmpilot_e2e::{temp_dir, wait_bounded, workspace_bin, workspace_root};

fn python() -> Option<String> {
    let py = std::env::var("SWARMPILOT_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import pymavlink"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        Some(py)
    } else if std::env::var_os("SWARMPILOT_REQUIRE_PYMAVLINK").is_some() {
        panic!("{py} cannot import pymavlink (SWARMPILOT_REQUIRE_PYMAVLINK is set)");
    } else {
        eprintln!("SKIPPED: {py} has no pymavlink; scripts/test.sh installs it");
        None
    }
}

#[test]
fn a_pymavlink_ground_station_flies_vehicle_2() {
    let Some(py) = python() else { return };
    let dir = temp_dir("pymavlink");
    let truth = dir.join("truth.json");
    let base = "24600";
    let speedup = "4";
    let mut sitl = Command::new(workspace_bin("swarmpilot-sitl", "swarmpilot-bridge"))
        .args(["--scenario", "3x8", "--seed", "5", "--base-port", base])
        .args([
            "--speedup",
            speedup,
            "--max-time",
            "400",
            "--exit-when-done",
        ])
        .arg("--report")
        .arg(&truth)
        .stderr(Stdio::null())
        .spawn()
        .expect("start swarmpilot-sitl");
    let out = Command::new(&py)
        .arg(workspace_root().join("tests/python/gcs_interop.py"))
        .args([base, "3", speedup])
        .output()
        .expect("run the pymavlink ground station");
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    if !out.status.success() {
        let _ = sitl.kill();
        panic!("pymavlink ground station failed:\n{stdout}");
    }
    assert!(stdout.contains("OK"));
    // It landed vehicle 2: the SITL's mission ends and the report says so.
    let st = wait_bounded(&mut sitl, Duration::from_secs(30), "swarmpilot-sitl");
    assert!(st.success());
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
    assert_eq!(r["complete"], true);
    assert_eq!(r["vehicles"][1]["state"], "landed");
    assert_eq!(r["vehicles"][0]["state"], "on_ground");
    assert!(r["vehicles"][1]["link"]["messages"].as_u64().unwrap() > 10);
}
