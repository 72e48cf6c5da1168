//! End-to-end tests across the swarmpilot crates live in `tests/tests/`;
//! this library holds their shared helpers.

use std::path::PathBuf;
use std::process::Command;

/// The `swarmpilot` binary of this workspace's target directory, built on
/// demand (`SWARMPILOT_BIN` overrides it).
pub fn swarmpilot_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("SWARMPILOT_BIN") {
        return PathBuf::from(p);
    }
    // Test executables live in target/<profile>/deps/.
    let exe = std::env::current_exe().expect("current exe");
    let profile_dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>")
        .to_path_buf();
    let bin = profile_dir.join(format!("swarmpilot{}", std::env::consts::EXE_SUFFIX));
    if !bin.exists() {
        let release = profile_dir.file_name().is_some_and(|n| n == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "-p", "swarmpilot-trainer", "--bin", "swarmpilot"]);
        if release {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build");
        assert!(status.success(), "building swarmpilot failed");
    }
    bin
}

/// Runs `swarmpilot ARGS…`, requires success and parses stdout as one JSON
/// value.
pub fn swarmpilot_json(args: &[&str]) -> serde_json::Value {
    let out = Command::new(swarmpilot_bin())
        .args(args)
        .output()
        .expect("run swarmpilot");
    assert!(
        out.status.success(),
        "swarmpilot {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON value on stdout")
}
