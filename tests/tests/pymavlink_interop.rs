//! Interoperability with independent MAVLink implementations against
//! strict swarmpilot-sitl vehicles: a pymavlink ground station
//! (`tests/python/gcs_interop.py`) and a MAVSDK one
//! (`tests/python/mavsdk_interop.py`).
//!
//! The Python interpreter is `SWARMPILOT_PYTHON` (the test script makes a
//! venv with pymavlink and MAVSDK and sets it), else `python3`. Without the
//! module a test says so and passes, unless `SWARMPILOT_REQUIRE_PYMAVLINK`
//! / `SWARMPILOT_REQUIRE_MAVSDK` is set (as in `scripts/test.sh`), where it
//! fails.

use std::process::{Command, Stdio};
use std::time::Duration;
use swarmpilot_e2e::{temp_dir, wait_bounded, workspace_bin, workspace_root};

/// The Python that can import `module`, or `None` (the test is skipped)
/// unless `require` names a set environment variable.
fn python_with(module: &str, require: &str) -> Option<String> {
    let py = std::env::var("SWARMPILOT_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", &format!("import {module}")])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        Some(py)
    } else if std::env::var_os(require).is_some() {
        panic!("{py} cannot import {module} ({require} is set)");
    } else {
        eprintln!("SKIPPED: {py} has no {module}; scripts/test.sh installs it");
        None
    }
}

/// A strict SITL of `autopilot` on `base..` at `speedup`, 3×8 seed 5,
/// writing its ground truth to `truth` and exiting when the mission is done.
fn spawn_sitl(
    autopilot: &str,
    base: u16,
    speedup: &str,
    truth: &std::path::Path,
) -> std::process::Child {
    Command::new(workspace_bin("swarmpilot-sitl", "swarmpilot-bridge"))
        .args(["--scenario", "3x8", "--seed", "5", "--autopilot", autopilot])
        .args(["--base-port", &base.to_string(), "--speedup", speedup])
        .args(["--max-time", "400", "--exit-when-done"])
        .arg("--report")
        .arg(truth)
        .stderr(Stdio::null())
        .spawn()
        .expect("start swarmpilot-sitl")
}

fn python() -> Option<String> {
    python_with("pymavlink", "SWARMPILOT_REQUIRE_PYMAVLINK")
}

#[test]
fn a_pymavlink_ground_station_flies_vehicle_2() {
    let Some(py) = python() else { return };
    let dir = temp_dir("pymavlink");
    let truth = dir.join("truth.json");
    let base = "24600";
    let speedup = "4";
    let mut sitl = spawn_sitl("ardupilot", base.parse().unwrap(), speedup, &truth);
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

/// MAVSDK (the Dronecode SDK's C++ core through its Python bindings) flies
/// vehicle 2 of a strict SITL of each autopilot: it waits for a global
/// position and home, arms, takes off (PX4: AUTO.TAKEOFF to
/// MIS_TAKEOFF_ALT; ArduCopter: GUIDED and NAV_TAKEOFF), flies offboard
/// with its own setpoint stream, stops offboard (ArduCopter: BRAKE) and
/// lands.
#[test]
fn mavsdk_flies_a_strict_vehicle_of_each_autopilot() {
    let Some(py) = python_with("mavsdk", "SWARMPILOT_REQUIRE_MAVSDK") else {
        return;
    };
    for (autopilot, base) in [("ardupilot", 24650u16), ("px4", 24660)] {
        let dir = temp_dir(&format!("mavsdk-{autopilot}"));
        let truth = dir.join("truth.json");
        let speedup = "4";
        let mut sitl = spawn_sitl(autopilot, base, speedup, &truth);
        let out = Command::new(&py)
            .arg(workspace_root().join("tests/python/mavsdk_interop.py"))
            .args([&(base + 1).to_string(), speedup])
            .output()
            .expect("run the MAVSDK ground station");
        let stdout = String::from_utf8_lossy(&out.stdout);
        if !out.status.success() {
            let _ = sitl.kill();
            panic!(
                "{autopilot}: MAVSDK ground station failed:\n{stdout}{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        assert!(stdout.contains("OK"), "{stdout}");
        let st = wait_bounded(&mut sitl, Duration::from_secs(30), "swarmpilot-sitl");
        assert!(st.success());
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
        assert_eq!(r["vehicles"][1]["state"], "landed", "{autopilot}");
        assert_eq!(r["vehicles"][0]["state"], "on_ground", "{autopilot}");
    }
}
