//! The MAVLink loop end to end, on loopback: `swarmpilot-sitl` (vehicles in
//! the simulator's physics) and `swarmpilot-bridge` (the runtime flying
//! them), as two processes, with the demo's trained blob.
//!
//! The SITL runs 20× faster than real time and the bridge at 20 control
//! ticks per wall second, i.e. one decision per simulated second, the Δt
//! the policy was trained at, with setpoints streamed at 10 Hz of vehicle
//! time. The vehicles are strict (the SITL's default): each boots at its
//! own launch point with its own local origin, passes its pre-arm checks
//! only after a boot delay, reports a biased and noisy altitude, and takes
//! PX4's or ArduCopter's mode numbers and takeoff semantics.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use swarmpilot_bridge::link::Link;
use swarmpilot_e2e::{swarmpilot_json, temp_dir, wait_bounded, workspace_bin, workspace_root};

const SPEEDUP: &str = "20";
const RATE: &str = "20";
const STREAM_RATE: &str = "200";

fn blob() -> PathBuf {
    workspace_root().join("tests/fixtures/demo-3x8.blob")
}

fn read_json(p: &Path) -> Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).expect("report is JSON")
}

struct Flight {
    truth: Value,
    bridge: Value,
    bridge_ok: bool,
}

/// One mission: SITL and bridge on `base_port..`, both reports read back.
fn fly(tag: &str, seed: u64, base_port: u16, sitl_extra: &[&str], bridge_extra: &[&str]) -> Flight {
    let dir = temp_dir(&format!("mav-{tag}-{seed}"));
    let truth_p = dir.join("truth.json");
    let bridge_p = dir.join("bridge.json");
    let (seed_s, port_s) = (seed.to_string(), base_port.to_string());
    // Both binaries first: building one (cargo test does not build another
    // package's binaries) must not eat into the other's mission time.
    let sitl_bin = workspace_bin("swarmpilot-sitl", "swarmpilot-bridge");
    let bridge_bin = workspace_bin("swarmpilot-bridge", "swarmpilot-bridge");
    let mut sitl = Command::new(sitl_bin)
        .args([
            "--scenario",
            "3x8",
            "--seed",
            &seed_s,
            "--base-port",
            &port_s,
        ])
        .args(["--speedup", SPEEDUP, "--exit-when-done"])
        .args(default_arg(sitl_extra, "--max-time", "300"))
        .arg("--report")
        .arg(&truth_p)
        .args(sitl_extra)
        .stderr(Stdio::null())
        .spawn()
        .expect("start swarmpilot-sitl");
    let bridge = Command::new(bridge_bin)
        .arg("--blob")
        .arg(blob())
        .args([
            "--scenario",
            "3x8",
            "--seed",
            &seed_s,
            "--base-port",
            &port_s,
        ])
        .args(["--rate", RATE, "--stream-rate", STREAM_RATE])
        .args(["--connect-timeout", "10", "--retry", "0.1"])
        .args(default_arg(bridge_extra, "--max-time", "40"))
        .arg("--report")
        .arg(&bridge_p)
        .args(bridge_extra)
        .output()
        .expect("run swarmpilot-bridge");
    let st = wait_bounded(&mut sitl, Duration::from_secs(30), "swarmpilot-sitl");
    assert!(st.success(), "swarmpilot-sitl failed: {st}");
    Flight {
        truth: read_json(&truth_p),
        bridge: if bridge_p.exists() {
            read_json(&bridge_p)
        } else {
            Value::Null
        },
        bridge_ok: bridge.status.success(),
    }
}

/// `[flag, value]` unless `extra` sets `flag` itself.
fn default_arg<'a>(extra: &[&str], flag: &'a str, value: &'a str) -> Vec<&'a str> {
    if extra.contains(&flag) {
        vec![]
    } else {
        vec![flag, value]
    }
}

/// Both reports in one line per vehicle, for failure messages.
fn summary(f: &Flight) -> String {
    let mut out = format!(
        "truth complete {} t {} start {:?}; bridge complete {}",
        f.truth["complete"],
        f.truth["sim_time_s"],
        f.truth["mission_start_s"],
        f.bridge["complete"]
    );
    for (t, b) in f.truth["vehicles"]
        .as_array()
        .into_iter()
        .flatten()
        .zip(f.bridge["vehicles"].as_array().into_iter().flatten())
    {
        out += &format!(
            "\n  vehicle {}: {} {} armed {} events {} | bridge {} lost {}",
            t["system_id"], t["state"], t["mode"], t["armed"], t["events"], b["phase"], b["lost"]
        );
    }
    out
}

fn f64_of(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("{k} missing in {v}"))
}

#[test]
fn bridge_flies_the_sitl_mission_as_the_simulator_does() {
    flies_as_the_simulator_does("ardupilot", 24000);
}

#[test]
fn bridge_flies_px4_vehicles_as_the_simulator_does() {
    flies_as_the_simulator_does("px4", 24100);
}

/// Seeds 0–5 against strict vehicles of `autopilot`: every vehicle lands,
/// the bridge's view matches the ground truth fault by fault, and the
/// coverage matches the in-process simulator's.
fn flies_as_the_simulator_does(autopilot: &str, port0: u16) {
    let seeds = 0..6u64;
    let mut sitl_cov = Vec::new();
    let mut sim_cov = Vec::new();
    for seed in seeds.clone() {
        let base = port0 + 10 * seed as u16;
        // Noise on the bridge's ports while it flies: garbage datagrams and a
        // valid heartbeat from a system it does not talk to.
        let spam = std::thread::spawn(move || {
            let noise = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            let mut foreign = Link::udpout(([127, 0, 0, 1], base).into(), 99, 1).unwrap();
            let end = Instant::now() + Duration::from_millis(1500);
            while Instant::now() < end {
                let _ = noise.send_to(b"\xfe\x05not mavlink at all", ("127.0.0.1", base));
                foreign.send(
                    &swarmpilot_bridge::mavlink::dialects::common::MavMessage::HEARTBEAT(
                        Default::default(),
                    ),
                );
                std::thread::sleep(Duration::from_millis(100));
            }
        });
        let f = fly(
            &format!("loop-{autopilot}"),
            seed,
            base,
            &["--autopilot", autopilot],
            &[],
        );
        spam.join().unwrap();
        assert!(f.bridge_ok, "bridge failed on seed {seed}: {}", summary(&f));
        let (t, b) = (&f.truth, &f.bridge);
        assert_eq!(t["complete"], true, "seed {seed}: every vehicle landed");
        assert_eq!(b["complete"], true);
        for v in t["vehicles"].as_array().unwrap() {
            assert_eq!(v["state"], "landed", "seed {seed}: {v}");
        }
        // Both reports carry each vehicle's track, ending where the truth
        // says the vehicle is (the bridge's within its view's lag).
        for (vt, vb) in t["vehicles"]
            .as_array()
            .unwrap()
            .iter()
            .zip(b["vehicles"].as_array().unwrap())
        {
            let (tt, tb) = (
                vt["track"].as_array().unwrap(),
                vb["track"].as_array().unwrap(),
            );
            assert!(
                tt.len() >= 3 && tb.len() >= 3,
                "seed {seed}: tracks {} and {}",
                tt.len(),
                tb.len()
            );
            let last = tt.last().unwrap();
            let pos = &vt["pos"];
            for k in 0..2 {
                let d = (last[k + 1].as_f64().unwrap() - pos[k].as_f64().unwrap()).abs();
                assert!(d < 10.0, "seed {seed}: track ends {d} m from the vehicle");
            }
        }
        // The bridge's own view matches the ground truth, fault by fault.
        assert_eq!(t["inspected"], b["inspected"], "seed {seed}");
        for (ft, fb) in t["faults"]
            .as_array()
            .unwrap()
            .iter()
            .zip(b["faults"].as_array().unwrap())
        {
            assert_eq!(ft["inspected_by"], fb["inspected_by"], "seed {seed}");
        }
        let dd =
            (f64_of(t, "mean_inspection_delay_s") - f64_of(b, "mean_inspection_delay_s")).abs();
        assert!(dd < 0.5, "seed {seed}: delays differ by {dd} s");
        let link0 = &b["vehicles"][0]["link"];
        assert!(
            link0["garbage"].as_u64().unwrap() > 0,
            "garbage counted: {link0}"
        );
        assert!(
            link0["foreign"].as_u64().unwrap() > 0,
            "foreign counted: {link0}"
        );
        sitl_cov.push(f64_of(t, "coverage_rate"));
        // The same blob in the in-process simulator, same layout.
        let ev = swarmpilot_json(&[
            "eval",
            "--policy",
            blob().to_str().unwrap(),
            "--scenario",
            "3x8",
            "--seed",
            &seed.to_string(),
            "--episodes",
            "1",
            "--json",
        ]);
        sim_cov.push(ev["coverage_rate"]["mean"].as_f64().unwrap());
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (m_sitl, m_sim) = (mean(&sitl_cov), mean(&sim_cov));
    eprintln!("coverage over seeds {seeds:?}: SITL {sitl_cov:?} (mean {m_sitl:.3}), in-process {sim_cov:?} (mean {m_sim:.3})");
    assert!(
        (m_sitl - m_sim).abs() <= 0.05,
        "SITL coverage {m_sitl:.3} vs in-process {m_sim:.3}"
    );
}

#[test]
fn a_killed_vehicle_is_reported_lost_and_the_others_finish() {
    let f = fly(
        "kill",
        1,
        24200,
        &["--kill", "2@8"],
        &["--lost-after", "0.5"],
    );
    assert!(f.bridge_ok, "{}", summary(&f));
    let (t, b) = (&f.truth, &f.bridge);
    assert_eq!(t["complete"], true, "{}", summary(&f));
    let states: Vec<&str> = t["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["state"].as_str().unwrap())
        .collect();
    assert_eq!(states, ["landed", "killed", "landed"]);
    let vb = b["vehicles"].as_array().unwrap();
    assert_eq!(vb[1]["lost"], true, "{}", vb[1]);
    assert!(vb[1]["lost_events"].as_u64().unwrap() >= 1);
    for k in [0, 2] {
        assert_eq!(vb[k]["phase"], "landed", "{}", vb[k]);
        assert_eq!(vb[k]["lost"], false);
    }
    assert_eq!(t["inspected"], b["inspected"]);
    assert!(t["inspected"].as_u64().unwrap() > 0);
}

#[test]
fn a_vehicle_back_from_a_link_outage_rejoins() {
    // Vehicle 3's radio is down for 4 simulated seconds mid-mission: the
    // bridge loses it, then flies it again.
    let f = fly(
        "outage",
        0,
        24300,
        &["--outage", "3@4-8"],
        &["--lost-after", "0.1"],
    );
    assert!(f.bridge_ok, "{}", summary(&f));
    let v3 = &f.bridge["vehicles"][2];
    assert!(v3["lost_events"].as_u64().unwrap() >= 1, "{v3}");
    assert!(v3["rejoins"].as_u64().unwrap() >= 1, "{v3}");
    assert_eq!(v3["lost"], false);
    assert_eq!(f.truth["complete"], true);
    assert_eq!(f.truth["vehicles"][2]["state"], "landed");
}

#[test]
fn signing_keys_must_match() {
    let dir = temp_dir("mav-keys");
    let key = dir.join("swarm.key");
    std::fs::write(&key, [0x5a; 32]).unwrap();
    let k = key.to_str().unwrap();
    // Both signed with the same key: the mission flies. (The vehicles
    // impersonate PX4 here: the bridge reads the autopilot id from the
    // heartbeat and uses PX4's mode numbers.)
    let f = fly(
        "signed",
        2,
        24400,
        &["--signing-key", k, "--autopilot", "px4"],
        &["--signing-key", k],
    );
    assert!(f.bridge_ok);
    assert_eq!(f.truth["complete"], true);
    assert_eq!(f.truth["inspected"], f.bridge["inspected"]);
    let refused: u64 = f.truth["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            v["link"]["unsigned_refused"].as_u64().unwrap()
                + v["link"]["bad_signature"].as_u64().unwrap()
        })
        .sum();
    assert_eq!(refused, 0);

    // A bridge without the key: its commands are unsigned, the vehicles
    // refuse and count them and never arm.
    let f = fly(
        "unsigned",
        2,
        24450,
        &["--signing-key", k, "--max-time", "40"],
        &["--max-time", "1.5"],
    );
    assert_eq!(f.bridge["complete"], false);
    assert!(
        !f.bridge_ok,
        "a mission where nothing flew is not a success"
    );
    assert_eq!(f.bridge["outcome"], "nothing_flew");
    assert_eq!(f.bridge["exit_code"], 3);
    for v in f.truth["vehicles"].as_array().unwrap() {
        assert_eq!(v["state"], "on_ground", "{v}");
        assert!(v["link"]["unsigned_refused"].as_u64().unwrap() > 0, "{v}");
    }
}

#[test]
fn bad_inputs_are_one_line_errors() {
    let sitl = workspace_bin("swarmpilot-sitl", "swarmpilot-bridge");
    let bridge = workspace_bin("swarmpilot-bridge", "swarmpilot-bridge");
    let dir = temp_dir("mav-bad");
    let junk = dir.join("junk.blob");
    std::fs::write(&junk, b"not a blob").unwrap();
    let cases: Vec<(PathBuf, Vec<String>, &str)> = vec![
        (
            sitl.clone(),
            vec!["--scenario".into(), "nope".into()],
            "nope",
        ),
        (
            sitl.clone(),
            vec!["--kill".into(), "9@1".into()],
            "no vehicle 9",
        ),
        (
            sitl.clone(),
            vec!["--speedup".into(), "0".into()],
            "--speedup",
        ),
        (
            sitl.clone(),
            vec!["--signing-key".into(), junk.to_string_lossy().into()],
            "signing key",
        ),
        (
            bridge.clone(),
            vec!["--blob".into(), junk.to_string_lossy().into()],
            "not a valid policy blob",
        ),
        (
            bridge.clone(),
            vec![
                "--blob".into(),
                dir.join("missing").to_string_lossy().into(),
            ],
            "cannot read",
        ),
    ];
    for (bin, args, needle) in cases {
        let out = Command::new(&bin).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
}

#[test]
fn a_mavlink1_ground_station_on_the_gcs_port_sees_every_vehicle() {
    use swarmpilot_bridge::mavlink::dialects::common::*;
    use swarmpilot_bridge::mavlink::MavlinkVersion;
    let gcs_port = 24520u16;
    let mut gcs = Link::udpin(([127, 0, 0, 1], gcs_port).into(), 255, 190).unwrap();
    gcs.set_version(MavlinkVersion::V1);
    let dir = temp_dir("mav-gcs");
    let mut sitl = Command::new(workspace_bin("swarmpilot-sitl", "swarmpilot-bridge"))
        .args(["--base-port", "24500", "--gcs-port", &gcs_port.to_string()])
        .args(["--speedup", "10", "--max-time", "30"])
        .arg("--report")
        .arg(dir.join("truth.json"))
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut rx = Vec::new();
    let mut seen = std::collections::BTreeSet::new();
    let end = Instant::now() + Duration::from_secs(10);
    while seen.len() < 3 && Instant::now() < end {
        gcs.recv_timeout(Duration::from_millis(100), &mut rx);
        for m in rx.drain(..) {
            if matches!(m.msg, MavMessage::HEARTBEAT(_)) {
                seen.insert(m.header.system_id);
            }
        }
    }
    assert_eq!(seen.into_iter().collect::<Vec<_>>(), [1, 2, 3]);
    // A MAVLink 1 request, broadcast: the vehicle it reaches answers in
    // MAVLink 1.
    let req = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 148.0,
        command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
        target_system: 0,
        target_component: 0,
        ..Default::default()
    });
    let mut answered = None;
    let end = Instant::now() + Duration::from_secs(10);
    while answered.is_none() && Instant::now() < end {
        gcs.send(&req);
        gcs.recv_timeout(Duration::from_millis(200), &mut rx);
        answered = rx
            .drain(..)
            .find(|m| matches!(m.msg, MavMessage::AUTOPILOT_VERSION(_)));
    }
    let a = answered.expect("AUTOPILOT_VERSION over MAVLink 1");
    assert_eq!(a.version, MavlinkVersion::V1);
    let _ = sitl.kill();
    let _ = sitl.wait();
}

#[test]
fn sigterm_writes_the_report_before_exiting() {
    let dir = temp_dir("mav-term");
    let report = dir.join("truth.json");
    let mut sitl = Command::new(workspace_bin("swarmpilot-sitl", "swarmpilot-bridge"))
        .args(["--base-port", "24540", "--speedup", "5"])
        .arg("--report")
        .arg(&report)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    assert!(!report.exists(), "nothing flew: no report yet");
    let st = Command::new("kill")
        .args(["-TERM", &sitl.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let st = wait_bounded(
        &mut sitl,
        Duration::from_secs(10),
        "swarmpilot-sitl after SIGTERM",
    );
    assert!(st.success(), "{st}");
    let r = read_json(&report);
    assert_eq!(r["complete"], false);
    assert!(f64_of(&r, "sim_time_s") > 1.0);
}
