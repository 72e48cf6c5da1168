//! The bridge as a deployment runs it, against strict PX4 and strict
//! ArduCopter vehicles of `swarmpilot-sitl`, at two speedups, on loopback:
//!
//! - vehicles booted long before the bridge (streams already flowing);
//! - vehicles that come up after the bridge;
//! - the bridge killed mid-mission (while the swarm climbs, while it
//!   flies, while it returns) and restarted on its state file, taking the
//!   vehicles over where they are;
//! - a vehicle rebooted mid-mission (relaunched by the documented rule);
//! - a mixed PX4 + ArduCopter fleet;
//! - a lossy radio (10 % and 30 % loss, duplicates, reordering) between
//!   the two, through the relay of `swarmpilot_e2e::relay`;
//! - missions where nothing can fly end with their own exit status and the
//!   reason per vehicle.
//!
//! Every mission must end with every vehicle landed in the SITL's ground
//! truth, no vehicle at a zone (the safety filter and the geofence), the
//! bridge's outcome `completed` (exit 0), and the bridge's view
//! agreeing with the truth fault by fault: the same vehicle, or, in a
//! near-tie the bridge's late view of a lossy radio can flip, another
//! vehicle the truth shows in sensing range within a second. Each prints
//! one line (coverage of the truth, agreement) for the record.
//!
//! Ports (the tests run side by side, so no two share one): booted
//! 25000–25062, late 25100–25162, mixed 25200–25222, reboot 25300–25362,
//! restart 25400–25512, lossy 25600–26352 (relay front, bridge at +50),
//! no-fly and state files 27100–27162, fence 27300–27312.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use swarmpilot_e2e::relay::{Lossy, Relay};
use swarmpilot_e2e::{temp_dir, wait_bounded, workspace_bin, workspace_root};

/// The two speedups every case flies at.
const SPEEDUPS: [u32; 2] = [10, 20];
const AUTOPILOTS: [&str; 2] = ["px4", "ardupilot"];
const SCENARIO: &str = "3x8";
const N_UAVS: usize = 3;
/// How close in time two reports of one inspection, and the track of the
/// vehicle the bridge credits, must be for a near-tie (s).
const NEAR_TIE_S: f64 = 1.0;
/// Slack on the sensing range for a track sampled once a second and
/// interpolated in straight lines (m).
const TRACK_SLACK_M: f64 = 1.0;

/// Distance from `p` to the segment `a`–`b` (m).
fn segment_distance(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let u = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (cx, cy) = (a.0 + u * dx, a.1 + u * dy);
    ((p.0 - cx).powi(2) + (p.1 - cy).powi(2)).sqrt()
}

fn blob() -> PathBuf {
    workspace_root().join("tests/fixtures/demo-3x8.blob")
}

fn read_json(p: &Path) -> Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// One mission's setting.
struct Case<'a> {
    tag: String,
    autopilot: &'a str,
    speedup: u32,
    seed: u64,
    /// The SITL's base port; the bridge listens here too unless a relay
    /// sits between them (then on `port + 50`).
    port: u16,
    sitl_extra: Vec<String>,
    bridge_extra: Vec<String>,
    /// The policy the bridge flies.
    blob: PathBuf,
}

impl<'a> Case<'a> {
    fn new(tag: &str, autopilot: &'a str, speedup: u32, port: u16) -> Self {
        Case {
            tag: format!("{tag}-{}-x{speedup}", autopilot.replace(',', "+")),
            autopilot,
            speedup,
            seed: 3,
            port,
            sitl_extra: vec![],
            bridge_extra: vec![],
            blob: blob(),
        }
    }

    fn dir(&self) -> PathBuf {
        temp_dir(&format!("deploy-{}", self.tag))
    }

    fn sitl(&self, dir: &Path) -> Child {
        Command::new(workspace_bin("swarmpilot-sitl", "swarmpilot-bridge"))
            .args(["--scenario", SCENARIO, "--seed", &self.seed.to_string()])
            .args(["--autopilot", self.autopilot])
            .args(["--base-port", &self.port.to_string()])
            .args(["--speedup", &self.speedup.to_string()])
            .args(["--exit-when-done", "--max-time", "400"])
            .arg("--report")
            .arg(dir.join("truth.json"))
            .args(&self.sitl_extra)
            .stderr(Stdio::null())
            .spawn()
            .expect("start swarmpilot-sitl")
    }

    /// `[flag, value]` for the bridge unless the case sets `flag` itself.
    fn default_flag<'f>(&self, flag: &'f str, value: &'f str) -> Vec<&'f str> {
        if self.bridge_extra.iter().any(|a| a == flag) {
            vec![]
        } else {
            vec![flag, value]
        }
    }

    fn bridge(&self, dir: &Path, port: u16, name: &str) -> Command {
        let mut c = Command::new(workspace_bin("swarmpilot-bridge", "swarmpilot-bridge"));
        c.arg("--blob")
            .arg(&self.blob)
            .args(["--scenario", SCENARIO, "--seed", &self.seed.to_string()])
            .args(["--base-port", &port.to_string()])
            .args(["--rate", &self.speedup.to_string()])
            .args(["--stream-rate", &(10 * self.speedup).to_string()])
            .args(["--retry", "0.1"])
            .args(self.default_flag("--connect-timeout", "15"))
            .args(self.default_flag("--max-time", "90"))
            .arg("--report")
            .arg(dir.join(name))
            .args(&self.bridge_extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        c
    }
}

/// What a mission left behind.
struct Flight {
    truth: Value,
    bridge: Value,
    exit: Option<i32>,
}

impl Flight {
    fn summary(&self) -> String {
        let mut out = format!(
            "truth complete {} inspected {} | bridge {} exit {:?} inspected {}",
            self.truth["complete"],
            self.truth["inspected"],
            self.bridge["outcome"],
            self.exit,
            self.bridge["inspected"]
        );
        let empty = vec![];
        let tv = self.truth["vehicles"].as_array().unwrap_or(&empty);
        let bv = self.bridge["vehicles"].as_array().unwrap_or(&empty);
        for (t, b) in tv.iter().zip(bv) {
            out += &format!(
                "\n  vehicle {} ({}): {} {} events {} | bridge {} reason {}",
                t["system_id"],
                t["autopilot"],
                t["state"],
                t["mode"],
                t["events"],
                b["phase"],
                b["reason"]
            );
        }
        out
    }

    /// Every vehicle landed in the truth, the bridge completed with exit 0,
    /// and the two agree fault by fault, mean delays within 0.5 s. Prints
    /// the record line.
    fn check(&self, tag: &str) {
        self.check_within(tag, 0.5);
    }

    /// [`Flight::check`] with the mean delays within `delay_s`.
    fn check_within(&self, tag: &str, delay_s: f64) {
        self.check_excusing(tag, delay_s, None);
    }

    /// Whether truth fault `x`, credited by the bridge (`y`) to another
    /// vehicle, was a near-tie: both reports time it within
    /// [`NEAR_TIE_S`], and the truth's track of the vehicle the bridge
    /// names comes within the sensing range (plus the track's
    /// interpolation slack) of the fault within [`NEAR_TIE_S`] of the
    /// truth's inspection.
    fn near_tie(&self, x: &Value, y: &Value) -> bool {
        let (Some(tt), Some(tb), Some(by)) = (
            x["done_s"].as_f64(),
            y["done_s"].as_f64(),
            y["inspected_by"].as_u64(),
        ) else {
            return false;
        };
        if (tt - tb).abs() > NEAR_TIE_S {
            return false;
        }
        let Some(start) = self.truth["mission_start_s"].as_f64() else {
            return false;
        };
        let sc = swarmpilot_sim::Scenario::load(SCENARIO).expect("scenario");
        let reach = f64::from(sc.uav.sensing_range_m) + TRACK_SLACK_M;
        let f = (
            x["pos"][0].as_f64().unwrap_or(f64::NAN),
            x["pos"][1].as_f64().unwrap_or(f64::NAN),
        );
        let empty = vec![];
        let track = self.truth["vehicles"]
            .as_array()
            .unwrap_or(&empty)
            .iter()
            .find(|v| v["system_id"].as_u64() == Some(by))
            .and_then(|v| v["track"].as_array())
            .unwrap_or(&empty);
        let pts: Vec<[f64; 3]> = track
            .iter()
            .filter_map(|p| Some([p[0].as_f64()?, p[1].as_f64()?, p[2].as_f64()?]))
            .collect();
        let (lo, hi) = (start + tt - NEAR_TIE_S, start + tt + NEAR_TIE_S);
        pts.windows(2)
            .filter(|w| w[1][0] >= lo && w[0][0] <= hi)
            .any(|w| segment_distance(f, (w[0][1], w[0][2]), (w[1][1], w[1][2])) <= reach)
    }

    /// [`Flight::check_within`], except that a fault the truth has inspected
    /// within `blind` (mission time, s: no bridge was listening) may be
    /// another vehicle's in the bridge's view: a vehicle that passed it
    /// and left while no bridge listened leaves no trace the bridge could
    /// read.
    fn check_excusing(&self, tag: &str, delay_s: f64, blind: Option<(f64, f64)>) {
        let (t, b) = (&self.truth, &self.bridge);
        let s = self.summary();
        assert_eq!(self.exit, Some(0), "{tag}: {s}");
        assert_eq!(b["outcome"], "completed", "{tag}: {s}");
        assert_eq!(t["complete"], true, "{tag}: {s}");
        for v in t["vehicles"].as_array().unwrap() {
            assert_eq!(v["state"], "landed", "{tag}: {s}");
            // The geofence, uploaded and verified before arming, holds.
            assert!(
                v["fence_enforced"] == true || v["fence_items"] == 0,
                "{tag}: {s}"
            );
        }
        // The filter and, behind it, the autopilots' own fence keep every
        // vehicle out of the zones, however late the bridge's view. Not
        // while no bridge runs: the autopilot's own failsafe (RTL) flies
        // straight home, and the SITL, like the autopilots' RTL, does not
        // route around the zones (a zone in the way blocks it).
        if blind.is_none() {
            assert_eq!(t["zone_blocks"], 0, "{tag}: a vehicle met a zone: {s}");
        }
        let (ft, fb) = (
            t["faults"].as_array().unwrap(),
            b["faults"].as_array().unwrap(),
        );
        let agree = ft
            .iter()
            .zip(fb)
            .filter(|(x, y)| x["inspected_by"] == y["inspected_by"])
            .count();
        let unseen = |f: &Value| {
            blind.is_some_and(|(a, b)| f["done_s"].as_f64().is_some_and(|t| t >= a && t <= b))
        };
        let excused = ft
            .iter()
            .zip(fb)
            .filter(|(x, y)| x["inspected_by"] != y["inspected_by"] && unseen(x))
            .count();
        // A near-tie: two vehicles reach a fault within a report interval
        // of each other, and the bridge, which sees each position late by
        // however many reports the radio lost, credits the other one. Both
        // were truly there: the truth's track of the vehicle the bridge
        // names passes within sensing range of the fault within a second
        // of the truth's inspection, and both time it within a second.
        let contested = ft
            .iter()
            .zip(fb)
            .filter(|(x, y)| {
                x["inspected_by"] != y["inspected_by"] && !unseen(x) && self.near_tie(x, y)
            })
            .count();
        let unheard = ft.iter().filter(|x| unseen(x)).count();
        // Mean completion time over the faults a bridge could see taken
        // (all but those the truth has inside `blind`); never inspected
        // counts as the horizon, as in the reports.
        let horizon = t["horizon_s"].as_f64().unwrap();
        let done = |f: &Value| f["done_s"].as_f64().unwrap_or(horizon);
        let seen: Vec<(f64, f64)> = ft
            .iter()
            .zip(fb)
            .filter(|(x, _)| !unseen(x))
            .map(|(x, y)| (done(x), done(y)))
            .collect();
        let n = seen.len().max(1) as f64;
        let dt = (seen.iter().map(|p| p.0 - p.1).sum::<f64>() / n).abs();
        eprintln!(
            "record {tag}: truth coverage {:.3} ({}/{}), bridge {}/{}, agreement {agree}/{} faults ({unheard} taken while no bridge listened, {excused} of them another vehicle's in the bridge's view; {contested} near-ties credited to the other vehicle), delay truth {:.2} s bridge {:.2} s",
            t["coverage_rate"].as_f64().unwrap(),
            t["inspected"],
            ft.len(),
            b["inspected"],
            fb.len(),
            ft.len(),
            t["mean_inspection_delay_s"].as_f64().unwrap(),
            b["mean_inspection_delay_s"].as_f64().unwrap(),
        );
        assert_eq!(
            agree + excused + contested,
            ft.len(),
            "{tag}: faults disagree: {s}"
        );
        assert_eq!(t["inspected"], b["inspected"], "{tag}: {s}");
        assert!(
            dt < delay_s,
            "{tag}: mean completion times differ by {dt} s over {} faults: {s}",
            seen.len()
        );
    }
}

/// Which side starts first, and how long before the other.
enum Order {
    VehiclesFirst(Duration),
    BridgeFirst(Duration),
}

/// SITL and bridge on one port range, started in `order`.
fn fly(case: &Case, order: Order) -> Flight {
    let dir = case.dir();
    let (sitl, bridge) = match order {
        Order::VehiclesFirst(d) => {
            let sitl = case.sitl(&dir);
            std::thread::sleep(d);
            (sitl, case.bridge(&dir, case.port, "bridge.json").spawn())
        }
        Order::BridgeFirst(d) => {
            let bridge = case.bridge(&dir, case.port, "bridge.json").spawn();
            std::thread::sleep(d);
            (case.sitl(&dir), bridge)
        }
    };
    finish(
        case,
        &dir,
        sitl,
        bridge.expect("start swarmpilot-bridge"),
        "bridge.json",
    )
}

/// Waits for both (bounded) and reads both reports.
fn finish(case: &Case, dir: &Path, mut sitl: Child, mut bridge: Child, name: &str) -> Flight {
    let st = wait_bounded(&mut bridge, Duration::from_secs(100), "swarmpilot-bridge");
    let sst = wait_bounded(&mut sitl, Duration::from_secs(60), "swarmpilot-sitl");
    assert!(sst.success(), "{}: swarmpilot-sitl failed: {sst}", case.tag);
    Flight {
        truth: read_json(&dir.join("truth.json")),
        bridge: read_json(&dir.join(name)),
        exit: st.code(),
    }
}

#[test]
fn vehicles_booted_long_before_the_bridge() {
    for (k, ap) in AUTOPILOTS.iter().enumerate() {
        for (s, &x) in SPEEDUPS.iter().enumerate() {
            let mut c = Case::new("booted", ap, x, 25000 + 20 * (2 * k + s) as u16);
            // Up for a minute: boot timers elapsed, default streams flowing
            // for two wall seconds before the bridge starts.
            c.sitl_extra = vec!["--uptime".into(), "60".into()];
            let f = fly(&c, Order::VehiclesFirst(Duration::from_secs(2)));
            f.check(&c.tag);
        }
    }
}

#[test]
fn vehicles_that_come_up_after_the_bridge() {
    for (k, ap) in AUTOPILOTS.iter().enumerate() {
        for (s, &x) in SPEEDUPS.iter().enumerate() {
            let c = Case::new("late", ap, x, 25100 + 20 * (2 * k + s) as u16);
            let f = fly(&c, Order::BridgeFirst(Duration::from_millis(1500)));
            f.check(&c.tag);
        }
    }
}

#[test]
fn a_mixed_px4_and_ardupilot_fleet() {
    for (s, &x) in SPEEDUPS.iter().enumerate() {
        let c = Case::new("mixed", "px4,ardupilot", x, 25200 + 20 * s as u16);
        let f = fly(&c, Order::VehiclesFirst(Duration::from_millis(200)));
        f.check(&c.tag);
        let kinds: Vec<&Value> = f.bridge["vehicles"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| &v["autopilot"])
            .collect();
        assert_eq!(kinds, ["px4", "ardupilot", "px4"], "{}", f.summary());
    }
}

#[test]
fn a_vehicle_rebooted_mid_mission_is_relaunched() {
    for (k, ap) in AUTOPILOTS.iter().enumerate() {
        for (s, &x) in SPEEDUPS.iter().enumerate() {
            let mut c = Case::new("reboot", ap, x, 25300 + 20 * (2 * k + s) as u16);
            c.sitl_extra = vec!["--reboot".into(), "2@8".into()];
            let f = fly(&c, Order::VehiclesFirst(Duration::from_millis(200)));
            f.check(&c.tag);
            let (t2, b2) = (&f.truth["vehicles"][1], &f.bridge["vehicles"][1]);
            assert_eq!(t2["reboots"], 1, "{}", f.summary());
            assert_eq!(b2["reboots"], 1, "{}", f.summary());
            assert_eq!(b2["phase"], "landed", "{}", f.summary());
        }
    }
}

/// Where in the mission the first bridge is killed, read from its journal.
#[derive(Clone, Copy, Debug)]
enum KillAt {
    /// A vehicle has taken off, the mission has not started.
    Climbing,
    /// Mission time past 5 s.
    Flying,
    /// The swarm has been sent home.
    Returning,
}

impl KillAt {
    fn reached(self, j: &Value) -> bool {
        let took_off = j["vehicles"]
            .as_array()
            .is_some_and(|v| v.iter().any(|v| v["took_off"] == true));
        match self {
            KillAt::Climbing => took_off && j["mission_started"] == false,
            KillAt::Flying => j["mission_time_s"].as_f64().is_some_and(|t| t >= 5.0),
            KillAt::Returning => !j["send_home"].is_null(),
        }
    }
}

#[test]
fn a_bridge_restarted_mid_mission_takes_the_vehicles_over() {
    let mut port = 25400u16;
    for ap in AUTOPILOTS {
        for &x in &SPEEDUPS {
            for at in [KillAt::Climbing, KillAt::Flying, KillAt::Returning] {
                let tag = format!("restart-{at:?}").to_lowercase();
                let mut c = Case::new(&tag, ap, x, port);
                port += 10;
                let dir = c.dir();
                let state = dir.join("state.json");
                c.bridge_extra = vec!["--state".into(), state.to_string_lossy().into()];
                let sitl = c.sitl(&dir);
                let mut first = c.bridge(&dir, c.port, "bridge-1.json").spawn().unwrap();
                // Kill it (a companion computer rebooting) once its journal
                // shows the phase.
                let end = Instant::now() + Duration::from_secs(60);
                let killed_at = loop {
                    let journal = std::fs::read_to_string(&state)
                        .ok()
                        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
                        .filter(|j| at.reached(j));
                    if let Some(j) = journal {
                        // Mission time at the kill, if the mission ran.
                        break (j["mission_started"] == true)
                            .then(|| j["mission_time_s"].as_f64().unwrap_or(0.0));
                    }
                    assert!(Instant::now() < end, "{}: never reached {at:?}", c.tag);
                    assert!(
                        first.try_wait().unwrap().is_none(),
                        "{}: the first bridge ended before {at:?}",
                        c.tag
                    );
                    std::thread::sleep(Duration::from_millis(5));
                };
                first.kill().unwrap();
                first.wait().unwrap();
                // Down for 8 s of vehicle time: PX4 leaves OFFBOARD (1 s)
                // and returns on its GCS failsafe (5 s); ArduCopter holds.
                std::thread::sleep(Duration::from_secs_f64(8.0 / f64::from(x)));
                let second = c.bridge(&dir, c.port, "bridge.json").spawn().unwrap();
                let f = finish(&c, &dir, sitl, second, "bridge.json");
                // Faults taken while no bridge listened are dated when the
                // bridge hears their vehicle again, and may be another
                // vehicle's in its view: they are left out of the
                // comparison. The journal is at most a second of mission
                // time old when it is read.
                let blind = killed_at.map(|t| (t, t + 1.0 + 8.0 + 1.0));
                f.check_excusing(&c.tag, 0.5, blind);
                if !matches!(at, KillAt::Returning) {
                    let taken: u64 = f.bridge["vehicles"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|v| v["takeovers"].as_u64().unwrap())
                        .sum();
                    assert!(taken >= 1, "{}: no takeover: {}", c.tag, f.summary());
                }
            }
        }
    }
}

#[test]
fn missions_fly_through_a_lossy_radio() {
    let mut port = 25600u16;
    for ap in AUTOPILOTS {
        for &x in &SPEEDUPS {
            for loss in [0.1, 0.3] {
                let mut c = Case::new(&format!("lossy{}", (loss * 100.0) as u32), ap, x, port);
                port += 100;
                // The bridge declares a vehicle lost only after a second of
                // silence at this speedup's wall time.
                c.bridge_extra = vec!["--lost-after".into(), "1".into()];
                let dir = c.dir();
                let back = c.port + 50;
                let relay = Relay::start(
                    c.port,
                    back,
                    N_UAVS,
                    Lossy::loss(loss, u64::from(port)),
                    Duration::from_secs(150),
                )
                .expect("relay");
                let sitl = c.sitl(&dir);
                let bridge = c.bridge(&dir, back, "bridge.json").spawn().unwrap();
                let f = finish(&c, &dir, sitl, bridge, "bridge.json");
                let stats = relay.stop();
                eprintln!("record {}: relay {stats:?}", c.tag);
                assert!(stats.dropped > 0 && stats.duplicated > 0 && stats.reordered > 0);
                let rate = stats.dropped as f64 / stats.received as f64;
                assert!((rate - loss).abs() < 0.05, "{}: loss {rate}", c.tag);
                f.check(&c.tag);
            }
        }
    }
}

#[test]
fn a_mission_where_nothing_can_fly_exits_with_its_reason() {
    for (k, ap) in AUTOPILOTS.iter().enumerate() {
        // The GPS never gets its fix: arming is refused for good.
        let mut c = Case::new("nofly", ap, 10, 27100 + 10 * k as u16);
        c.sitl_extra = vec!["--boot-time".into(), "100000".into()];
        c.bridge_extra = vec!["--max-time".into(), "3".into()];
        let dir = c.dir();
        let mut sitl = c.sitl(&dir);
        let out = c.bridge(&dir, c.port, "bridge.json").output().unwrap();
        let _ = sitl.kill();
        let _ = sitl.wait();
        assert_eq!(out.status.code(), Some(3), "{}", c.tag);
        let b = read_json(&dir.join("bridge.json"));
        assert_eq!(b["outcome"], "nothing_flew");
        assert_eq!(b["exit_code"], 3);
        for v in b["vehicles"].as_array().unwrap() {
            let why = v["reason"].as_str().unwrap_or_default();
            // Without a GPS fix the vehicle has no EKF origin to give: the
            // reason names what the bridge waits for and the refusal.
            assert!(
                why.starts_with("never took off (phase Preparing, waiting for its EKF origin"),
                "{v}"
            );
            assert!(
                why.contains("MAV_CMD_REQUEST_MESSAGE answered MAV_RESULT_FAILED"),
                "{v}"
            );
        }
    }
    // No vehicle at all: exit 5, and still a report.
    let mut c = Case::new("novehicle", "px4", 10, 27150);
    c.bridge_extra = vec!["--connect-timeout".into(), "0.5".into()];
    let dir = c.dir();
    let out = c.bridge(&dir, c.port, "bridge.json").output().unwrap();
    assert_eq!(out.status.code(), Some(5));
    let b = read_json(&dir.join("bridge.json"));
    assert_eq!(b["outcome"], "no_vehicles");
    assert!(b["vehicles"][0]["reason"]
        .as_str()
        .unwrap()
        .starts_with("never heard on 127.0.0.1:27150"));
}

#[test]
fn a_state_file_of_another_mission_is_refused() {
    let c = Case::new("otherstate", "px4", 10, 27160);
    let dir = c.dir();
    let state = dir.join("state.json");
    let other = serde_json::json!({
        "version": 1, "scenario": "5x12", "seed": 3, "blob_crc32": 1, "complete": false,
        "mission_started": true, "mission_time_s": 1.0, "eval_ms": 0, "groups": null,
        "grouping_source": null, "grouping_error": null, "send_home": null,
        "done_t": [], "done_by": [], "control_ticks": 0, "setpoints": 0, "vehicles": []
    });
    std::fs::write(&state, other.to_string()).unwrap();
    for (content, needle) in [
        (None, "of another mission"),
        (
            Some(b"{ not json".as_slice()),
            "not a swarmpilot-bridge journal",
        ),
    ] {
        if let Some(bytes) = content {
            std::fs::write(&state, bytes).unwrap();
        }
        let kept = std::fs::read(&state).unwrap();
        let out = c
            .bridge(&dir, c.port, "bridge.json")
            .args(["--state", state.to_str().unwrap()])
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(needle), "{err}");
        assert_eq!(std::fs::read(&state).unwrap(), kept, "nothing overwritten");
    }
}

/// Whether the ray east from `p` meets a zone of `sc` (with the filter's
/// half-metre margin either side).
fn east_hits_a_zone(sc: &swarmpilot_sim::Scenario, p: [f32; 2]) -> bool {
    sc.zone_rects()
        .iter()
        .any(|z| p[1] > z.y0 - 0.5 && p[1] < z.y1 + 0.5 && z.x1 > p[0])
}

/// A policy that flies every vehicle straight east, whatever it sees,
/// without the filter (`--no-safety`): the autopilots' geofence, uploaded
/// by the bridge, stops every vehicle that meets a zone, on both
/// autopilots over UDP; the bridge reports each breach as the truth counts
/// it and sends the vehicle home.
#[test]
fn the_autopilots_fence_stops_a_policy_flying_at_a_zone() {
    use swarmpilot_runtime::actor::ActionHead;
    use swarmpilot_runtime::quant::{constant_actor, quantize_to_blob, synthetic_observations};
    let sc = swarmpilot_sim::Scenario::load(SCENARIO).unwrap();
    let seed = (0..100u64)
        .find(|&s| {
            let l = swarmpilot_sim::Layout::of_seed(&sc, s);
            l.uavs.iter().any(|&p| east_hits_a_zone(&sc, p))
        })
        .expect("a layout with a zone east of a launch point");
    let at_zone = swarmpilot_sim::Layout::of_seed(&sc, seed)
        .uavs
        .iter()
        .filter(|&&p| east_hits_a_zone(&sc, p))
        .count() as u64;
    let bytes = quantize_to_blob(
        &constant_actor([3.0, 0.0], ActionHead::Velocity),
        &synthetic_observations(1, 64),
    )
    .unwrap();
    for (k, ap) in AUTOPILOTS.iter().enumerate() {
        let mut c = Case::new("fence", ap, 10, 27300 + 10 * k as u16);
        c.seed = seed;
        // Not in the case's directory: `fly` empties that.
        c.blob = temp_dir(&format!("deploy-eastward-{ap}")).join("eastward.blob");
        std::fs::write(&c.blob, &bytes).unwrap();
        c.bridge_extra = vec!["--no-safety".into()];
        let f = fly(&c, Order::BridgeFirst(Duration::from_millis(500)));
        let (t, b) = (&f.truth, &f.bridge);
        let s = f.summary();
        assert_eq!(f.exit, Some(0), "{}: {s}", c.tag);
        assert_eq!(
            t["zone_blocks"], 0,
            "{}: a vehicle reached a zone: {s}",
            c.tag
        );
        let breaches = t["fence_breaches"].as_u64().unwrap();
        assert!(
            breaches >= at_zone,
            "{}: {breaches} breaches, {at_zone} vehicles facing a zone",
            c.tag
        );
        assert_eq!(
            b["fence_breaches"], t["fence_breaches"],
            "{}: reported as counted",
            c.tag
        );
        for (v, bv) in t["vehicles"]
            .as_array()
            .unwrap()
            .iter()
            .zip(b["vehicles"].as_array().unwrap())
        {
            assert_eq!(v["state"], "landed", "{}: {s}", c.tag);
            assert_eq!(bv["fence"]["state"], "verified", "{}: {s}", c.tag);
            if v["fence_breaches"].as_u64().unwrap() > 0 {
                assert_eq!(bv["return_reason"], "fence_breach", "{}: {s}", c.tag);
            }
        }
        eprintln!("record {}: seed {seed}, {breaches} fence breaches ({at_zone} vehicles facing a zone), 0 zone entries", c.tag);
    }
}

#[test]
fn a_near_tie_is_excused_only_for_a_vehicle_truly_at_the_fault_then() {
    use serde_json::json;
    let truth = json!({
        "mission_start_s": 10.0,
        "vehicles": [
            {"system_id": 1, "track": [[14.0, -10.0, 0.0], [15.0, 0.0, 0.0], [16.0, 10.0, 0.0]]},
            {"system_id": 2, "track": [[14.5, 5.0, -5.0], [15.5, 5.0, 5.0]]},
            {"system_id": 3, "track": [[14.0, 50.0, 50.0], [16.0, 50.0, 51.0]]},
            {"system_id": 4, "track": [[30.0, 0.0, 0.0], [31.0, 0.0, 1.0]]}
        ]
    });
    let f = Flight {
        truth,
        bridge: Value::Null,
        exit: Some(0),
    };
    let x = json!({"pos": [0.0, 0.0], "inspected_by": 1, "done_s": 5.0});
    let by = |sys: u64, t: f64| json!({"pos": [0.0, 0.0], "inspected_by": sys, "done_s": t});
    // In range (5 m off) in the same second: a near-tie.
    assert!(f.near_tie(&x, &by(2, 5.3)));
    // Never within range.
    assert!(!f.near_tie(&x, &by(3, 5.3)));
    // At the fault, but 15 s later.
    assert!(!f.near_tie(&x, &by(4, 5.3)));
    // The bridge times it 2 s apart.
    assert!(!f.near_tie(&x, &by(2, 7.0)));
    // The bridge never saw it inspected.
    assert!(!f.near_tie(
        &x,
        &json!({"pos": [0.0, 0.0], "inspected_by": null, "done_s": null})
    ));
}
