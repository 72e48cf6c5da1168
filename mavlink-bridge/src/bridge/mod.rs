//! The companion-computer side: fly MAVLink vehicles with the runtime.
//!
//! [`Bridge`] is the whole logic as an I/O-free state machine (see
//! [`machine`]); [`run`] is its driver, in the style of rust-mavlink's
//! examples: one UDP link per vehicle, one loop that polls the links into
//! [`Bridge::handle`], calls [`Bridge::tick`] and sends what it returns.
//!
//! The actor runs per flying vehicle on an observation built from
//! telemetry only and streams velocity setpoints (type_mask 0x0DC7). The
//! bridge's view of the mission is its own: a fault counts as inspected
//! when the telemetry puts a vehicle at mission altitude within sensing
//! range, by the simulator's rule [`assign_inspections`] (9b)–(9c) on the
//! reported positions; mission time comes from the vehicles'
//! `time_boot_ms`, so it does not depend on how fast the vehicles' clock
//! runs. Energy comes from BATTERY_STATUS.
//!
//! A vehicle silent for `lost_after` is marked lost: its neighbours stop
//! seeing it and the rest fly on. When it is heard again it rejoins (back
//! to guided if it was flying).
//!
//! [`assign_inspections`]: swarmpilot_sim::physics::assign_inspections

pub mod fence_link;
pub mod machine;
mod types;

pub use types::{
    mission_grouping, BridgeConfig, BridgeReport, BridgeVehicle, Outcome, Phase, SafetyReport,
    BRIDGE_COMPONENT_ID, BRIDGE_SYSTEM_ID,
};

pub use crate::fence::FenceSettings;
pub use fence_link::{FenceReport, FenceState, FENCE_MAX_TRIES};
pub use machine::{
    Bridge, Handled, JournalError, Report, Status, Vehicle, AIRBORNE_M, AT_ALTITUDE_M,
    AUTOPILOT_COMPONENT, CLIMB_TIMEOUT_S, CLIMB_TIMEOUT_TOLERANCE, HOME_RADIUS_M, JOURNAL_VERSION,
    MAX_BACKOFF_RETRIES, POSITION_INTERVAL_US, REBOOT_CLOCK_JUMP_MS, RELAUNCH_MIN_ENERGY,
    RESERVE_DESCENT_MPS, STATUS_INTERVAL_US, TAKEOVER_CLIMB_GAIN, TAKEOVER_CLIMB_MAX_MPS,
    VELOCITY_TYPE_MASK,
};

use crate::link::{Link, LinkStats, Received};
use crate::report::write_json_atomic;
use mavlink::dialects::common::MavMessage;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use swarmpilot_runtime::policy::Policy;
use swarmpilot_sim::grouping::Grouper;
use swarmpilot_sim::Scenario;

/// Errors that stop the bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// A socket could not be opened.
    #[error("cannot listen on 127.0.0.1:{port}: {err}")]
    Bind {
        /// The port.
        port: u16,
        /// Why.
        err: std::io::Error,
    },
    /// The state file cannot be used.
    #[error(transparent)]
    State(#[from] JournalError),
    /// The state file could not be written.
    #[error("cannot write the state file: {0}")]
    StateWrite(std::io::Error),
    /// The report could not be written.
    #[error("cannot write the report: {0}")]
    Report(std::io::Error),
}

/// Flies the vehicles of `sc` (layout of `seed`) with `policy`, grouped by
/// `grouper` at mission start, until every vehicle has landed or is lost,
/// `stop` is set, or `max_wall` passes: [`Bridge`] over one UDP link per
/// vehicle (`127.0.0.1:base_port + i`).
pub fn run(
    policy: &Policy<'_>,
    grouper: &mut dyn Grouper,
    sc: &Scenario,
    seed: u64,
    cfg: &BridgeConfig,
    stop: &AtomicBool,
) -> Result<BridgeReport, BridgeError> {
    let mut links = Vec::with_capacity(sc.n_uavs);
    for i in 0..sc.n_uavs {
        let port = cfg.base_port + i as u16;
        let bind: SocketAddr = ([127, 0, 0, 1], port).into();
        let mut link = Link::udpin(bind, cfg.system_id, BRIDGE_COMPONENT_ID)
            .map_err(|err| BridgeError::Bind { port, err })?;
        if let Some(k) = cfg.signing_key {
            link = link.with_signing(k, i as u8);
        }
        links.push(link);
    }
    let mut bridge = Bridge::new(policy, sc, seed, cfg);
    if let Some(p) = &cfg.state {
        bridge.resume_state(p)?;
    }
    let started = Instant::now();
    let mut rx: Vec<Received> = Vec::new();
    let mut out: Vec<(usize, MavMessage)> = Vec::new();
    let outcome = loop {
        let now = started.elapsed();
        for (i, link) in links.iter_mut().enumerate() {
            rx.clear();
            link.poll(&mut rx);
            let _ = link.take_undecodable();
            for m in &rx {
                match bridge.handle(i, &m.header, &m.msg, now) {
                    Handled::Used => {}
                    Handled::Unhandled => link.count_unhandled(),
                    Handled::Foreign => link.count_foreign(),
                }
            }
        }
        out.clear();
        bridge.tick(now, grouper, &mut out);
        for (i, msg) in &out {
            // A link has a peer once its vehicle has been heard.
            if links[*i].peer().is_some() {
                links[*i].send(msg);
            }
        }
        if cfg.verbose {
            for line in bridge.take_log() {
                eprintln!("swarmpilot-bridge: [{:8.3} s] {line}", now.as_secs_f64());
            }
        } else {
            bridge.take_log();
        }
        let status = bridge.status(now);
        if let Some(p) = &cfg.state {
            if bridge.state_due(now) {
                bridge
                    .save_state(p, status == Status::Complete)
                    .map_err(BridgeError::StateWrite)?;
            }
        }
        if status != Status::Running {
            break bridge.outcome(status, false);
        }
        if stop.load(Ordering::SeqCst) {
            break bridge.outcome(status, true);
        }
        let wait = bridge
            .next_wake()
            .saturating_sub(started.elapsed())
            .min(Duration::from_millis(1));
        std::thread::sleep(wait);
    };
    if let Some(p) = &cfg.state {
        bridge
            .save_state(p, outcome == Outcome::Completed)
            .map_err(BridgeError::StateWrite)?;
    }
    let stats: Vec<LinkStats> = links.iter().map(Link::stats).collect();
    let report = bridge.report(outcome, &stats);
    if let Some(p) = &cfg.report {
        write_json_atomic(p, &report).map_err(BridgeError::Report)?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmpilot_runtime::Vec2;
    use swarmpilot_sim::grouping::GroupNumbering;
    use swarmpilot_sim::grouping::HeuristicGrouper;
    use swarmpilot_sim::UavSnapshot;

    #[test]
    fn mission_grouping_sees_the_telemetry_positions() {
        let sc = Scenario::load("5x12").unwrap();
        let layout = swarmpilot_sim::Layout::of_seed(&sc, 3);
        let (uavs, faults) = (layout.uavs, layout.faults);
        let snap = |p: &[Vec2]| -> Vec<UavSnapshot> {
            p.iter()
                .map(|&pos| UavSnapshot {
                    pos,
                    energy_frac: 1.0,
                    active: true,
                    ..Default::default()
                })
                .collect()
        };
        let g = mission_grouping(&mut HeuristicGrouper, &sc, &faults, &snap(&uavs), 3, 0).unwrap();
        assert_eq!(g, HeuristicGrouper::group_points(&uavs, &faults));
        // A policy trained on two groups is flown with at most two, and
        // spatial numbering is applied.
        let two =
            mission_grouping(&mut HeuristicGrouper, &sc, &faults, &snap(&uavs), 2, 1).unwrap();
        assert!(two.n_groups() <= 2);
        let want = HeuristicGrouper::group_points_into(&uavs, &faults, 2).numbered(
            GroupNumbering::Spatial,
            &uavs,
            [50.0, 50.0],
        );
        assert_eq!(two, want);
        // A position in a zone is refused, not grouped.
        let mut bad = uavs.clone();
        bad[0] = sc.zone_rects()[0].nearest_point([0.0, 0.0]);
        bad[0] = [bad[0][0] + 1.0, bad[0][1] + 1.0];
        assert!(mission_grouping(&mut HeuristicGrouper, &sc, &faults, &snap(&bad), 4, 0).is_none());
    }

    /// The LLM grouper at mission start, against an OpenAI-compatible
    /// server on 127.0.0.1 that answers one fixed partition.
    #[cfg(feature = "llm")]
    #[test]
    fn llm_grouping_at_mission_start() {
        use std::io::{Read, Write};
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let server = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            let mut req = Vec::new();
            let mut buf = [0u8; 4096];
            // Headers, then the body of Content-Length bytes.
            loop {
                let n = s.read(&mut buf).unwrap();
                req.extend_from_slice(&buf[..n]);
                let text = String::from_utf8_lossy(&req);
                if let Some(h) = text.find("\r\n\r\n") {
                    let len = text[..h]
                        .lines()
                        .find_map(|l| {
                            l.to_ascii_lowercase()
                                .strip_prefix("content-length:")
                                .map(|v| v.trim().parse::<usize>().unwrap())
                        })
                        .unwrap_or(0);
                    if req.len() >= h + 4 + len || n == 0 {
                        break;
                    }
                }
            }
            // The default per-UAV reply: UAVs 0 and 2 in one group.
            let content = r#"{\"uav_0\": 0, \"uav_1\": 1, \"uav_2\": 0}"#;
            let body = format!(
                r#"{{"choices":[{{"message":{{"role":"assistant","content":"{content}"}}}}]}}"#
            );
            write!(
                s,
                "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            )
            .unwrap();
        });
        let cfg = swarmpilot_llm::LlmConfig {
            base_url: format!("http://{addr}/v1"),
            api_key_env: String::new(),
            timeout_s: 5.0,
            ..Default::default()
        };
        let mut g = swarmpilot_llm::LlmGrouper::new(cfg).unwrap();
        let sc = Scenario::load("3x8").unwrap();
        let layout = swarmpilot_sim::Layout::of_seed(&sc, 0);
        let uavs: Vec<UavSnapshot> = layout
            .uavs
            .iter()
            .map(|&pos| UavSnapshot {
                pos,
                energy_frac: 1.0,
                active: true,
                ..Default::default()
            })
            .collect();
        let faults = layout.faults;
        let grouping = mission_grouping(&mut g, &sc, &faults, &uavs, 4, 0).unwrap();
        server.join().unwrap();
        assert_eq!(grouping.groups(), vec![vec![0, 2], vec![1]]);
        assert_eq!(g.last_outcome().source.name(), "llm");
    }
}
