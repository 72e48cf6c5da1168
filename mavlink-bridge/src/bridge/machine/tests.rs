//! The bridge machine's unit tests: scripted vehicles, no sockets.

use super::*;
use crate::geo::Anchor;
use swarmpilot_runtime::quant::{quantize_to_blob, random_actor};
use swarmpilot_sim::grouping::HeuristicGrouper;
use swarmpilot_sim::VecEnv;

fn blob(sc: &Scenario) -> Vec<u8> {
    let mut env = VecEnv::new(sc, 2, 1).unwrap();
    let obs = env.reset(1).to_vec();
    let calib: Vec<([f32; OBS_DIM], swarmpilot_runtime::GroupLabel)> = obs
        .chunks_exact(OBS_DIM)
        .map(|o| (o.try_into().unwrap(), 0))
        .collect();
    quantize_to_blob(&random_actor(3), &calib).unwrap()
}

/// The bridge's settings for the scripted vehicles, which speak no mission
/// protocol: no geofence (the fence is tested against the SITL's vehicles,
/// `closed_loop_tests`).
fn scripted_cfg() -> BridgeConfig {
    BridgeConfig {
        fence: None,
        ..BridgeConfig::default()
    }
}

fn from(sys: u8, comp: u8) -> MavHeader {
    MavHeader {
        system_id: u32::from(sys),
        component_id: comp,
        sequence: 0,
    }
}

fn heartbeat_of(ap: Autopilot, custom_mode: u32, armed: bool) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: ap.mav_autopilot(),
        base_mode: if armed {
            MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
        } else {
            MavModeFlag::empty()
        },
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
    heartbeat_of(Autopilot::Ardupilot, custom_mode, armed)
}

fn local(ne: [f32; 2], alt: f32, ms: u32) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: ms,
        x: ne[0],
        y: ne[1],
        z: -alt,
        ..Default::default()
    })
}

fn origin_at(anchor: &Anchor, p: Vec2) -> MavMessage {
    let (lat, lon) = anchor.geodetic_of_mission(p);
    MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
        latitude: (lat * 1e7).round() as i32,
        longitude: (lon * 1e7).round() as i32,
        altitude: (anchor.alt_m * 1000.0) as i32,
        ..Default::default()
    })
}

fn ack(cmd: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: cmd,
        result,
        ..Default::default()
    })
}

fn commands(out: &[(usize, MavMessage)], i: usize) -> Vec<COMMAND_LONG_DATA> {
    out.iter()
        .filter(|(j, _)| *j == i)
        .filter_map(|(_, m)| match m {
            MavMessage::COMMAND_LONG(c) => Some(c.clone()),
            _ => None,
        })
        .collect()
}

fn setpoints(out: &[(usize, MavMessage)], i: usize) -> Vec<SET_POSITION_TARGET_LOCAL_NED_DATA> {
    out.iter()
        .filter(|(j, _)| *j == i)
        .filter_map(|(_, m)| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some(s.clone()),
            _ => None,
        })
        .collect()
}

/// A scripted swarm of one autopilot kind: each vehicle booted at its
/// launch point (its own origin) and answers every command ACCEPTED,
/// doing at once what it asks.
struct Script {
    ap: Autopilot,
    anchor: Anchor,
    boot: Vec<Vec2>,
    mode: Vec<u32>,
    armed: Vec<bool>,
    alt: Vec<f32>,
    ne: Vec<[f32; 2]>,
    acks: Vec<(usize, MavCmd)>,
}

impl Script {
    fn new(sc: &Scenario, ap: Autopilot) -> Self {
        let n = sc.n_uavs;
        Script {
            ap,
            anchor: Anchor::default(),
            boot: Layout::of_seed(sc, 0).uavs,
            mode: vec![0; n],
            armed: vec![false; n],
            alt: vec![0.0; n],
            ne: vec![[0.0; 2]; n],
            acks: Vec::new(),
        }
    }

    fn obey(&mut self, out: &[(usize, MavMessage)], h: f32, ground_amsl: f32) {
        for (i, m) in out {
            let MavMessage::COMMAND_LONG(c) = m else {
                continue;
            };
            match c.command {
                MavCmd::MAV_CMD_DO_SET_MODE => {
                    self.mode[*i] = match self.ap {
                        Autopilot::Ardupilot => c.param2 as u32,
                        Autopilot::Px4 => ((c.param2 as u32) << 16) | ((c.param3 as u32) << 24),
                    }
                }
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.armed[*i] = c.param1 == 1.0,
                MavCmd::MAV_CMD_NAV_TAKEOFF => {
                    self.alt[*i] = match self.ap {
                        Autopilot::Ardupilot => c.param7,
                        Autopilot::Px4 => c.param7 - ground_amsl,
                    };
                    if self.ap == Autopilot::Px4 {
                        self.mode[*i] = self.ap.custom_mode(FlightMode::Hold, false);
                    }
                }
                MavCmd::MAV_CMD_NAV_LAND => {
                    self.alt[*i] = 0.0;
                    self.armed[*i] = false;
                }
                _ => {}
            }
            let _ = h;
            self.acks.push((*i, c.command));
        }
    }

    fn report(&mut self, b: &mut Bridge<'_>, now: Duration) {
        let ms = now.as_millis() as u32;
        for i in 0..self.mode.len() {
            let sys = (i + 1) as u8;
            let a = from(sys, 1);
            b.handle(
                i,
                &a,
                &heartbeat_of(self.ap, self.mode[i], self.armed[i]),
                now,
            );
            b.handle(i, &a, &origin_at(&self.anchor, self.boot[i]), now);
            b.handle(i, &a, &local(self.ne[i], self.alt[i], ms), now);
        }
        for (i, cmd) in self.acks.drain(..) {
            let sys = (i + 1) as u8;
            b.handle(
                i,
                &from(sys, 1),
                &ack(cmd, MavResult::MAV_RESULT_ACCEPTED),
                now,
            );
        }
    }
}

/// Runs the scripted swarm against the bridge every 50 ms until `until`
/// holds or `limit` passes; returns the bridge time reached.
fn drive(
    b: &mut Bridge<'_>,
    s: &mut Script,
    from_t: Duration,
    limit: Duration,
    until: impl Fn(&Bridge<'_>) -> bool,
) -> Duration {
    let h = b.sc.world.altitude_m;
    let ground = s.anchor.alt_m as f32;
    let mut now = from_t;
    let mut out = Vec::new();
    while now < limit && !until(b) {
        s.report(b, now);
        out.clear();
        b.tick(now, &mut HeuristicGrouper, &mut out);
        s.obey(&out, h, ground);
        now += Duration::from_millis(50);
    }
    now
}

fn flies_the_swarm_up(ap: Autopilot) {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let cfg = scripted_cfg();
    let mut b = Bridge::new(&policy, &sc, 0, &cfg);
    assert_eq!(b.faults(), Layout::of_seed(&sc, 0).faults.as_slice());
    let mut s = Script::new(&sc, ap);
    let now = drive(
        &mut b,
        &mut s,
        Duration::ZERO,
        Duration::from_secs(30),
        |b| b.groups().is_some(),
    );
    let g = b
        .groups()
        .expect("the mission starts once all are at altitude");
    // Each vehicle reports (0, 0) from its own origin: the bridge places
    // it at its launch point in the mission frame.
    for (v, p) in b.vehicles().iter().zip(&s.boot) {
        assert!(
            (v.pos[0] - p[0]).abs() < 0.05 && (v.pos[1] - p[1]).abs() < 0.05,
            "{v:?}"
        );
        assert_eq!(v.autopilot, Some(ap));
    }
    assert_eq!(
        g,
        &HeuristicGrouper::group_points_into(&s.boot, b.faults(), policy.groups())
    );
    assert!(b
        .vehicles()
        .iter()
        .all(|v| v.phase == Phase::Flying && v.armed));
    assert_eq!(s.alt, vec![sc.world.altitude_m; 3]);
    assert!(s
        .mode
        .iter()
        .all(|&m| ap.mode_of(m) == Some(FlightMode::Guided)));
    // The next control tick decides, and the stream sends each vehicle
    // its velocity at once.
    let mut out = Vec::new();
    b.tick(b.next_wake().max(now), &mut HeuristicGrouper, &mut out);
    for i in 0..3 {
        assert_eq!(setpoints(&out, i).len(), 1, "vehicle {i}: {out:?}");
    }
    let log = b.take_log();
    assert!(
        log.iter().any(|l| l.starts_with("mission start")),
        "{log:?}"
    );
    assert!(b.take_log().is_empty());
}

#[test]
fn takes_ardupilot_vehicles_from_the_ground_to_the_mission() {
    flies_the_swarm_up(Autopilot::Ardupilot);
}

#[test]
fn takes_px4_vehicles_from_the_ground_to_the_mission() {
    flies_the_swarm_up(Autopilot::Px4);
}

#[test]
fn px4_gets_its_modes_as_main_and_sub_and_a_stream_before_offboard() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let cfg = scripted_cfg();
    let mut b = Bridge::new(&policy, &sc, 0, &cfg);
    let mut s = Script::new(&sc, Autopilot::Px4);
    let mut sent = Vec::new();
    let h = sc.world.altitude_m;
    let mut now = Duration::ZERO;
    while now < Duration::from_secs(20) && b.groups().is_none() {
        s.report(&mut b, now);
        let mut out = Vec::new();
        b.tick(now, &mut HeuristicGrouper, &mut out);
        s.obey(&out, h, s.anchor.alt_m as f32);
        sent.extend(out.into_iter().map(|(i, m)| (now, i, m)));
        now += Duration::from_millis(50);
    }
    let of0: Vec<&(Duration, usize, MavMessage)> =
        sent.iter().filter(|(_, i, _)| *i == 0).collect();
    let takeoff = of0
        .iter()
        .find_map(|(_, _, m)| match m {
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_NAV_TAKEOFF => {
                Some(c.clone())
            }
            _ => None,
        })
        .unwrap();
    assert_eq!(takeoff.param7, s.anchor.alt_m as f32 + h, "AMSL");
    assert!(takeoff.param5.is_nan() && takeoff.param6.is_nan());
    let (t_mode, mode) = of0
        .iter()
        .find_map(|(t, _, m)| match m {
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                Some((*t, c.clone()))
            }
            _ => None,
        })
        .unwrap();
    assert_eq!(
        (mode.param1, mode.param2, mode.param3),
        (1.0, 6.0, 0.0),
        "OFFBOARD"
    );
    // Before asking for OFFBOARD, setpoints streamed at `stream_hz`.
    let before: Vec<Duration> = of0
        .iter()
        .filter(|(t, _, m)| {
            *t < t_mode && matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))
        })
        .map(|(t, _, _)| *t)
        .collect();
    let last_second = before
        .iter()
        .filter(|&&t| t + Duration::from_secs(1) >= t_mode)
        .count();
    assert!(
        last_second >= 9,
        "{last_second} setpoints in the second before OFFBOARD"
    );
}

#[test]
fn refusals_back_off_and_unanswered_commands_are_retransmitted() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let cfg = scripted_cfg();
    let r = cfg.retry;
    let mut b = Bridge::new(&policy, &sc, 0, &cfg);
    let a = Anchor::default();
    let v1 = from(1, 1);
    let mut t = Duration::from_millis(10);
    let mut out = Vec::new();
    let step = |b: &mut Bridge<'_>, t: Duration, out: &mut Vec<(usize, MavMessage)>| {
        out.clear();
        b.handle(0, &v1, &heartbeat(0, false), t);
        b.tick(t, &mut HeuristicGrouper, out);
        commands(out, 0)
    };
    step(&mut b, t, &mut out); // Waiting -> Preparing
    let first = step(&mut b, t, &mut out);
    assert_eq!(first.len(), 1);
    assert_eq!(first[0].command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
    assert_eq!((first[0].param1, first[0].confirmation), (32.0, 0));
    // No ACK: the same command again after `retry`, confirmation 1.
    assert!(step(&mut b, t + r / 2, &mut out).is_empty());
    t += r;
    let again = step(&mut b, t, &mut out);
    assert_eq!((again[0].param1, again[0].confirmation), (32.0, 1));
    assert_eq!(b.vehicles()[0].retransmissions, 1);
    // The stream and the origin arrive: the bridge moves on to GUIDED.
    b.handle(0, &v1, &local([0.0; 2], 0.0, 1), t);
    b.handle(0, &v1, &origin_at(&a, [10.0, 20.0]), t);
    b.handle(
        0,
        &v1,
        &ack(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavResult::MAV_RESULT_UNSUPPORTED,
        ),
        t,
    );
    for _ in 0..4 {
        t += r * 32;
        step(&mut b, t, &mut out);
    }
    assert_eq!(
        b.vehicles()[0].phase,
        Phase::SetGuided,
        "{:?}",
        b.vehicles()[0]
    );
    // GUIDED refused as not ready yet (TEMPORARILY_REJECTED): no resend
    // within the back-off, which doubles with each refusal.
    t += r * 32;
    let asked = step(&mut b, t, &mut out);
    assert_eq!(asked[0].command, MavCmd::MAV_CMD_DO_SET_MODE);
    let mut waits = Vec::new();
    let refused_before = b.vehicles()[0].refusals;
    for _ in 0..3 {
        b.handle(
            0,
            &v1,
            &ack(
                MavCmd::MAV_CMD_DO_SET_MODE,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            ),
            t,
        );
        let refused_at = t;
        loop {
            t += r / 4;
            let c = step(&mut b, t, &mut out);
            if !c.is_empty() {
                assert_eq!(c[0].confirmation, 0, "a new attempt, not a retransmission");
                break;
            }
        }
        waits.push(t - refused_at);
    }
    assert!(
        waits[0] >= r && waits[1] >= 2 * r && waits[2] >= 4 * r,
        "{waits:?}"
    );
    assert_eq!(b.vehicles()[0].refusals, refused_before + 3);
    assert!(b
        .take_log()
        .iter()
        .any(|l| l.contains("TEMPORARILY_REJECTED")));
    // IN_PROGRESS: no resend for ten retry intervals, then asked again.
    b.handle(
        0,
        &v1,
        &ack(
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavResult::MAV_RESULT_IN_PROGRESS,
        ),
        t,
    );
    let answered = t;
    loop {
        t += r / 4;
        if !step(&mut b, t, &mut out).is_empty() {
            break;
        }
    }
    assert!(t - answered >= 10 * r, "{:?}", t - answered);
    assert_eq!(
        b.vehicles()[0].refusals,
        refused_before + 3,
        "not a refusal"
    );
}

#[test]
fn vehicles_booted_apart_share_the_mission_frame() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    // An area rotated by 90°: its y axis points east.
    let anchor = Anchor {
        rotation_deg: 90.0,
        ..Anchor::default()
    };
    let cfg = BridgeConfig {
        anchor,
        ..scripted_cfg()
    };
    let mut b = Bridge::new(&policy, &sc, 0, &cfg);
    let t = Duration::from_millis(5);
    // Vehicle 1 booted at (10, 20), vehicle 2 at (80, 60); both report
    // 3 m north and 4 m east of their origins.
    for (i, p) in [(0usize, [10.0f32, 20.0]), (1, [80.0, 60.0])] {
        let h = from((i + 1) as u8, 1);
        b.handle(i, &h, &local([0.0; 2], 0.0, 1), t);
        assert!(!b.vehicles()[i].have_pos, "no origin, no position");
        b.handle(i, &h, &origin_at(&anchor, p), t);
        b.handle(i, &h, &local([3.0, 4.0], 0.0, 2), t);
        let v = &b.vehicles()[i];
        // North is the area's −x, east its +y.
        let want = [p[0] - 3.0, p[1] + 4.0];
        assert!(
            (v.pos[0] - want[0]).abs() < 0.01 && (v.pos[1] - want[1]).abs() < 0.01,
            "{:?} vs {want:?}",
            v.pos
        );
    }
    // A mission-frame velocity along +y goes out as east.
    let en = anchor.mission_to_enu([0.0, 2.0]);
    assert!((en[0] - 2.0).abs() < 1e-9 && en[1].abs() < 1e-9);
}

#[test]
fn only_the_autopilots_heartbeat_states_mode_and_arming() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut b = Bridge::new(&policy, &sc, 0, &scripted_cfg());
    let t = Duration::from_millis(10);
    assert_eq!(
        b.handle(0, &from(1, 1), &heartbeat(4, true), t),
        Handled::Used
    );
    assert!(b.vehicles()[0].armed);
    // A camera (component 100) of the same system, disarmed, mode 0.
    b.handle(0, &from(1, 100), &heartbeat(0, false), t);
    let mut gimbal = heartbeat(0, false);
    if let MavMessage::HEARTBEAT(h) = &mut gimbal {
        h.autopilot = MavAutopilot::MAV_AUTOPILOT_INVALID;
    }
    b.handle(0, &from(1, 1), &gimbal, t);
    let v = &b.vehicles()[0];
    assert!(v.armed && v.mode() == Some(FlightMode::Guided), "{v:?}");
    // Another system on the link is foreign; a message the bridge does
    // not read is unhandled; both still say nothing of the state.
    assert_eq!(
        b.handle(0, &from(7, 1), &heartbeat(0, false), t),
        Handled::Foreign
    );
    let other = MavMessage::VFR_HUD(Default::default());
    assert_eq!(b.handle(0, &from(1, 1), &other, t), Handled::Unhandled);
    assert!(b.vehicles()[0].armed);
}

#[test]
fn lost_vehicles_rejoin_and_silence_ends_the_wait() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let cfg = scripted_cfg();
    let mut b = Bridge::new(&policy, &sc, 0, &cfg);
    let mut out = Vec::new();
    assert_eq!(
        b.status(cfg.connect_timeout + Duration::from_millis(1)),
        Status::NoVehicles
    );
    let t0 = Duration::from_secs(1);
    b.handle(1, &from(2, 1), &heartbeat(0, false), t0);
    b.tick(t0, &mut HeuristicGrouper, &mut out);
    assert!(!b.vehicles()[1].lost);
    let silent = t0 + cfg.lost_after + Duration::from_millis(1);
    b.tick(silent, &mut HeuristicGrouper, &mut out);
    assert!(b.vehicles()[1].lost);
    assert_eq!(b.vehicles()[1].lost_events, 1);
    b.handle(1, &from(2, 1), &heartbeat(0, false), silent);
    b.tick(silent, &mut HeuristicGrouper, &mut out);
    let v = &b.vehicles()[1];
    assert!(!v.lost && v.rejoins == 1);
    assert!(b.take_log().iter().any(|l| l == "vehicle 2 rejoined"));
    assert_eq!(b.status(silent), Status::Running);
    assert_eq!(
        b.status(cfg.max_wall + Duration::from_secs(1)),
        Status::TimedOut
    );
}

#[test]
fn low_energy_flies_a_vehicle_home_and_lands_it() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut b = Bridge::new(&policy, &sc, 0, &scripted_cfg());
    let mut s = Script::new(&sc, Autopilot::Ardupilot);
    let mut now = drive(
        &mut b,
        &mut s,
        Duration::ZERO,
        Duration::from_secs(30),
        |b| b.groups().is_some(),
    );
    // Vehicle 3 is 12 m north-east of home and reports its battery all
    // but spent (hectojoules).
    s.ne[2] = [12.0, 12.0];
    s.report(&mut b, now);
    let spent = MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
        energy_consumed: (sc.uav.e_max_j / 100.0) as i32,
        battery_remaining: 1,
        ..Default::default()
    });
    b.handle(2, &from(3, 1), &spent, now);
    let mut out = Vec::new();
    b.tick(now, &mut HeuristicGrouper, &mut out);
    let v = &b.vehicles()[2];
    assert_eq!(
        (v.phase, v.return_reason),
        (Phase::Returning, Some("low_energy"))
    );
    // Its setpoints point home (south-west), at most v_max.
    now += Duration::from_millis(200);
    out.clear();
    b.tick(now, &mut HeuristicGrouper, &mut out);
    let sp = setpoints(&out, 2);
    let last = sp.last().expect("streams the way home");
    assert!(last.vx < 0.0 && last.vy < 0.0, "{last:?}");
    assert!(last.vx.hypot(last.vy) <= sc.uav.v_max_mps + 1e-4);
    assert_eq!(b.vehicles()[0].phase, Phase::Flying, "the others fly on");
    // Home: it lands, then has landed once disarmed.
    s.ne[2] = [0.2, 0.1];
    s.report(&mut b, now);
    out.clear();
    b.tick(now, &mut HeuristicGrouper, &mut out);
    assert_eq!(b.vehicles()[2].phase, Phase::Landing);
    out.clear();
    b.tick(now, &mut HeuristicGrouper, &mut out);
    assert_eq!(commands(&out, 2)[0].command, MavCmd::MAV_CMD_NAV_LAND);
    s.obey(&out, 0.0, 0.0);
    s.report(&mut b, now);
    b.tick(now, &mut HeuristicGrouper, &mut out);
    assert_eq!(b.vehicles()[2].phase, Phase::Landed);
    assert_eq!(
        b.report(Outcome::Stopped, &[]).vehicles[2].return_reason,
        Some("low_energy")
    );
}

#[test]
fn a_climb_that_settles_off_target_ends_after_its_timeout() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut b = Bridge::new(&policy, &sc, 0, &scripted_cfg());
    let mut s = Script::new(&sc, Autopilot::Ardupilot);
    let h = sc.world.altitude_m;
    // Vehicle 1's estimate settles 0.6 m low: beyond AT_ALTITUDE_M.
    let mut now = Duration::ZERO;
    let mut out = Vec::new();
    let climbing = |b: &Bridge<'_>| b.vehicles()[0].phase == Phase::Climbing;
    while now < Duration::from_secs(10) && !climbing(&b) {
        s.report(&mut b, now);
        out.clear();
        b.tick(now, &mut HeuristicGrouper, &mut out);
        s.obey(&out, h, 0.0);
        s.alt[0] = s.alt[0].min(h - 0.6);
        now += Duration::from_millis(50);
    }
    assert!(climbing(&b));
    let entered = now;
    while now < entered + Duration::from_secs(40) && climbing(&b) {
        s.report(&mut b, now);
        out.clear();
        b.tick(now, &mut HeuristicGrouper, &mut out);
        now += Duration::from_millis(50);
    }
    let waited = (now - entered).as_secs_f32();
    assert!(!climbing(&b), "still climbing after {waited} s");
    assert!(waited >= CLIMB_TIMEOUT_S - 0.1, "{waited}");
}

/// Positions and an origin that arrive before any heartbeat (streams
/// already flowing when the bridge starts): no mode or arming command goes
/// out until the autopilot's heartbeat says which autopilot it is, and then
/// its own numbering is used.
#[test]
fn no_mode_or_arming_command_before_the_autopilots_heartbeat() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut b = Bridge::new(&policy, &sc, 0, &scripted_cfg());
    let s = Script::new(&sc, Autopilot::Px4);
    let mut out = Vec::new();
    let mut now = Duration::ZERO;
    for k in 0..40u32 {
        for i in 0..sc.n_uavs {
            let a = from((i + 1) as u8, 1);
            b.handle(i, &a, &origin_at(&s.anchor, s.boot[i]), now);
            b.handle(i, &a, &local([0.0; 2], 0.0, 100 * k), now);
            // A camera's heartbeat of the same system says nothing.
            b.handle(i, &from((i + 1) as u8, 100), &heartbeat(0, false), now);
        }
        b.tick(now, &mut HeuristicGrouper, &mut out);
        now += Duration::from_millis(100);
    }
    assert!(commands(&out, 0).is_empty(), "{:?}", commands(&out, 0));
    assert!(b.vehicles().iter().all(|v| v.phase == Phase::Waiting));
    // PX4's heartbeat: the vehicle prepares and then arms as a PX4 (no
    // GUIDED first, as ArduCopter would get).
    let mut s = Script::new(&sc, Autopilot::Px4);
    drive(&mut b, &mut s, now, now + Duration::from_secs(5), |b| {
        b.vehicles()[0].phase == Phase::Arm
    });
    assert_eq!(b.vehicles()[0].autopilot, Some(Autopilot::Px4));
    assert_eq!(b.vehicles()[0].phase, Phase::Arm);
}

/// A vehicle found flying (a restarted bridge), PX4 in Hold after its
/// offboard loss, below the mission altitude: taken over, streamed to (a
/// climb toward the mission altitude, no horizontal motion), switched to
/// OFFBOARD once the stream has run a second, and flown.
#[test]
fn a_vehicle_found_in_the_air_is_taken_over_where_it_is() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut b = Bridge::new(&policy, &sc, 0, &scripted_cfg());
    let mut s = Script::new(&sc, Autopilot::Px4);
    let h = sc.world.altitude_m;
    for i in 0..sc.n_uavs {
        s.armed[i] = true;
        s.alt[i] = h - 3.0;
        s.ne[i] = [4.0, -2.0];
        s.mode[i] = Autopilot::Px4.custom_mode(FlightMode::Hold, false);
    }
    let now = drive(
        &mut b,
        &mut s,
        Duration::ZERO,
        Duration::from_secs(5),
        |b| b.vehicles()[0].phase == Phase::Takeover,
    );
    let v = &b.vehicles()[0];
    assert_eq!(
        (v.phase, v.takeovers, v.took_off),
        (Phase::Takeover, 1, true)
    );
    let mut out = Vec::new();
    b.tick(
        now + Duration::from_millis(200),
        &mut HeuristicGrouper,
        &mut out,
    );
    let sp = setpoints(&out, 0);
    assert!(!sp.is_empty());
    let last = sp.last().unwrap();
    assert_eq!((last.vx, last.vy), (0.0, 0.0));
    assert!(last.vz < 0.0, "climbs (NED: up is negative): {}", last.vz);
    // Nothing but the mode switch: no arming, no takeoff in the air.
    let sent: Vec<MavCmd> = commands(&out, 0).iter().map(|c| c.command).collect();
    assert!(
        sent.iter().all(|c| *c == MavCmd::MAV_CMD_DO_SET_MODE),
        "{sent:?}"
    );
    // The script climbs it to the altitude it was asked for and obeys the
    // switch: the mission starts and it flies.
    for i in 0..sc.n_uavs {
        s.alt[i] = h;
    }
    drive(&mut b, &mut s, now, now + Duration::from_secs(10), |b| {
        b.groups().is_some()
    });
    assert!(b.groups().is_some());
    assert!(b.vehicles().iter().all(|v| v.phase == Phase::Flying));
    assert!(b.vehicles().iter().all(|v| v.home == Some(v.pos)));
}

/// A vehicle whose clock runs back has rebooted: it prepares again (its
/// streams and origin asked for anew), keeps the energy it spent, and is
/// relaunched while the mission runs; with too little energy left it stays
/// down.
#[test]
fn a_rebooted_vehicle_prepares_again_and_is_relaunched_by_the_rule() {
    let sc = Scenario::load("3x8").unwrap();
    let bytes = blob(&sc);
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut b = Bridge::new(&policy, &sc, 0, &scripted_cfg());
    let mut s = Script::new(&sc, Autopilot::Ardupilot);
    let now = drive(
        &mut b,
        &mut s,
        Duration::ZERO,
        Duration::from_secs(30),
        |b| b.groups().is_some(),
    );
    let a = from(2, 1);
    let battery = |used_hj: i32| {
        MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
            energy_consumed: used_hj,
            battery_remaining: 50,
            ..Default::default()
        })
    };
    // 3×8's battery holds 10 kJ: vehicle 2 has spent 2 kJ, vehicle 3 8 kJ.
    b.handle(1, &a, &battery(20), now);
    b.handle(2, &from(3, 1), &battery(80), now);
    b.handle(1, &a, &local([0.0; 2], sc.world.altitude_m, 60_000), now);
    // Back on the ground with a clock of 500 ms.
    s.armed[1] = false;
    s.alt[1] = 0.0;
    b.handle(1, &a, &heartbeat(0, false), now);
    b.handle(1, &a, &local([0.0; 2], 0.0, 500), now);
    let v = &b.vehicles()[1];
    assert_eq!(
        (v.reboots, v.phase, v.have_pos),
        (1, Phase::Preparing, false)
    );
    b.handle(1, &a, &battery(5), now);
    assert_eq!(b.vehicles()[1].energy_spent_j(), Some(2_500.0));
    // Vehicle 3 reboots too, with 20 % left: below RELAUNCH_MIN_ENERGY.
    let a3 = from(3, 1);
    s.armed[2] = false;
    s.alt[2] = 0.0;
    b.handle(2, &a3, &local([0.0; 2], sc.world.altitude_m, 60_000), now);
    b.handle(2, &a3, &local([0.0; 2], 0.0, 500), now);
    b.handle(2, &a3, &battery(0), now);
    // A reordered, older position is dropped, not taken for a reboot.
    b.handle(1, &a, &local([9.0; 2], 0.0, 400), now);
    assert_eq!(b.vehicles()[1].reboots, 1);
    // Relaunched: it arms and climbs again (the script's clock is the
    // bridge's, so it runs on from here).
    drive(&mut b, &mut s, now, now + Duration::from_secs(20), |b| {
        b.vehicles()[1].phase == Phase::Flying
    });
    assert_eq!(b.vehicles()[1].phase, Phase::Flying);
    assert!(b.vehicles()[1].clock_offset_ms.is_some());
    let v3 = &b.vehicles()[2];
    assert_eq!(
        (v3.phase, v3.return_reason),
        (Phase::Landed, Some("low_energy"))
    );
    assert_eq!(v3.energy_spent_j(), Some(8_000.0));
}
