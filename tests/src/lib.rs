//! End-to-end tests across the swarmpilot crates live in `tests/tests/`;
//! this library holds their shared helpers.

pub mod relay;

use std::path::PathBuf;
use std::process::Command;

/// The `swarmpilot` binary of this workspace's target directory, built on
/// demand (`SWARMPILOT_BIN` overrides it).
pub fn swarmpilot_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("SWARMPILOT_BIN") {
        return PathBuf::from(p);
    }
    workspace_bin("swarmpilot", "swarmpilot-trainer")
}

/// Workspace directories whose sources each package's binaries are built
/// from.
fn source_dirs(package: &str) -> &'static [&'static str] {
    match package {
        "swarmpilot-trainer" => &["trainer", "sim", "runtime/src"],
        "swarmpilot-bridge" => &["mavlink-bridge", "sim", "runtime/src"],
        _ => &[],
    }
}

/// Newest modification time of the `.rs` and `.toml` files under `dir`.
fn newest_source(dir: &std::path::Path) -> Option<std::time::SystemTime> {
    let mut newest = None;
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let p = e.path();
        let t = if p.is_dir() {
            newest_source(&p)
        } else if p.extension().is_some_and(|x| x == "rs" || x == "toml") {
            e.metadata().and_then(|m| m.modified()).ok()
        } else {
            None
        };
        newest = newest.max(t);
    }
    newest
}

/// Binary `name` of workspace package `package`, from the target directory
/// of this test executable. It is built (same profile) when missing or
/// older than its sources; a binary `cargo test --workspace` just built is
/// used as it is (building it again with one package's features would
/// relink it for nothing).
pub fn workspace_bin(name: &str, package: &str) -> PathBuf {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    // Test executables live in target/<profile>/deps/.
    let exe = std::env::current_exe().expect("current exe");
    let profile_dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>")
        .to_path_buf();
    let bin = profile_dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    let built = std::fs::metadata(&bin).and_then(|m| m.modified()).ok();
    let root = workspace_root();
    let sources = source_dirs(package)
        .iter()
        .filter_map(|d| newest_source(&root.join(d)))
        .max();
    let stale = match (built, sources) {
        (None, _) => true,
        (Some(b), Some(s)) => s > b,
        (Some(_), None) => false,
    };
    if stale {
        let release = profile_dir.file_name().is_some_and(|n| n == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "--quiet", "-p", package, "--bin", name]);
        if release {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build");
        assert!(status.success(), "building {name} failed");
    }
    bin
}

/// The workspace root (the parent of this crate's directory).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// A fresh, empty temporary directory for one test.
pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmpilot-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// Waits for `child` at most `timeout`; kills it and panics past that.
pub fn wait_bounded(
    child: &mut std::process::Child,
    timeout: std::time::Duration,
    what: &str,
) -> std::process::ExitStatus {
    let end = std::time::Instant::now() + timeout;
    loop {
        if let Some(st) = child.try_wait().expect("try_wait") {
            return st;
        }
        if std::time::Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {timeout:?}");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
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
