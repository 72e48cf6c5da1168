//! The autopilot logic of the simulated vehicles, without sockets.

use super::*;
use mavlink::{MavHeader, MavlinkVersion};
use swarmpilot_sim::VecEnv;

fn gcs(msg: MavMessage) -> Received {
    Received {
        header: MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        },
        msg,
        version: MavlinkVersion::V2,
    }
}

fn long(target: u8, command: MavCmd, p: [f32; 7]) -> Received {
    gcs(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: target,
        target_component: 1,
        confirmation: 0,
    }))
}

fn acks(s: &mut Sitl, i: usize) -> Vec<(MavCmd, MavResult)> {
    s.drain(i)
        .into_iter()
        .filter_map(|o| match o {
            Out::Msg(MavMessage::COMMAND_ACK(a)) => Some((a.command, a.result)),
            _ => None,
        })
        .collect()
}

fn texts(s: &mut Sitl, i: usize) -> Vec<String> {
    s.drain(i)
        .into_iter()
        .filter_map(|o| match o {
            Out::Msg(MavMessage::STATUSTEXT(t)) => Some(
                t.text
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_string(),
            ),
            _ => None,
        })
        .collect()
}

fn world() -> Sitl {
    let sc = Scenario::load("3x8").unwrap();
    Sitl::new(&sc, 0, SitlConfig::default())
}

fn velocity(target: u8, north: f32, east: f32) -> Received {
    gcs(MavMessage::SET_POSITION_TARGET_LOCAL_NED(
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            vx: north,
            vy: east,
            type_mask: PositionTargetTypemask::from_bits_truncate(0x0DC7),
            target_system: target,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        },
    ))
}

/// Steps past the strict vehicles' boot (GPS fix, EKF origin).
fn booted(s: &mut Sitl) {
    while s.time_s() < SitlConfig::default().boot_s + TICK_S {
        s.step();
    }
}

/// Guided, armed and at mission altitude (after the boot).
fn airborne(s: &mut Sitl, i: usize) {
    booted(s);
    let sys = (i + 1) as u8;
    s.handle(
        i,
        &long(
            sys,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 0., 0., 0., 0., 0.],
        ),
    );
    s.handle(
        i,
        &long(
            sys,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    s.handle(i, &long(sys, MavCmd::MAV_CMD_NAV_TAKEOFF, [0.; 7]));
    let r = acks(s, i);
    assert!(
        r.iter()
            .all(|&(_, res)| res == MavResult::MAV_RESULT_ACCEPTED),
        "{r:?}"
    );
    for _ in 0..60 {
        s.step();
    }
    // The estimate is at altitude; the truth is off by the bias.
    let h = s.scenario().world.altitude_m;
    let v = &s.vehicles[i];
    assert!(
        (v.alt + v.alt_bias - h).abs() < 0.06,
        "alt {} bias {}",
        v.alt,
        v.alt_bias
    );
    s.drain(i);
}

#[test]
fn arms_takes_off_and_follows_velocity_setpoints() {
    let mut s = world();
    airborne(&mut s, 1);
    let p0 = s.vehicles[1].pos;
    let e0 = s.vehicles[1].energy_used_j;
    for _ in 0..10 {
        s.handle(1, &velocity(2, 2.0, 0.0));
        s.step();
    }
    let p1 = s.vehicles[1].pos;
    assert!(
        (p1[1] - p0[1] - 2.0).abs() < 0.05,
        "north by 2 m: {p0:?} -> {p1:?}"
    );
    assert!((p1[0] - p0[0]).abs() < 1e-3);
    // One second at 2 m/s costs eq. (3) at 2 m/s.
    let pw = PowerModel::new(&s.scenario().energy).power(2.0);
    assert!((s.vehicles[1].energy_used_j - e0 - pw).abs() < 1.0);
    // Vehicle 1 never moved.
    assert_eq!(s.vehicles[0].alt, 0.0);
}

#[test]
fn takeoff_needs_guided_and_armed() {
    let mut s = world();
    s.handle(0, &long(1, MavCmd::MAV_CMD_NAV_TAKEOFF, [0.; 7]));
    assert_eq!(
        acks(&mut s, 0),
        vec![(MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_DENIED)]
    );
}

#[test]
fn unknown_commands_are_unsupported_and_other_targets_ignored() {
    let mut s = world();
    s.handle(0, &long(1, MavCmd::MAV_CMD_DO_SET_SERVO, [0.; 7]));
    assert_eq!(
        acks(&mut s, 0),
        vec![(
            MavCmd::MAV_CMD_DO_SET_SERVO,
            MavResult::MAV_RESULT_UNSUPPORTED
        )]
    );
    assert_eq!(
        s.handle(0, &long(2, MavCmd::MAV_CMD_DO_SET_SERVO, [0.; 7])),
        Handled::Foreign
    );
    let mut other_comp = long(1, MavCmd::MAV_CMD_DO_SET_SERVO, [0.; 7]);
    if let MavMessage::COMMAND_LONG(c) = &mut other_comp.msg {
        c.target_component = 42;
    }
    assert_eq!(s.handle(0, &other_comp), Handled::Foreign);
    let mut broadcast = long(0, MavCmd::MAV_CMD_DO_SET_SERVO, [0.; 7]);
    if let MavMessage::COMMAND_LONG(c) = &mut broadcast.msg {
        c.target_component = 0;
    }
    assert_eq!(s.handle(0, &broadcast), Handled::Acted);
    // A command id outside the dialect, as raw bytes.
    let mut p = vec![0u8; 33];
    p[28..30].copy_from_slice(&31337u16.to_le_bytes());
    p[30] = 1;
    p[31] = 1;
    let f = RawFrame {
        header: MavHeader::default(),
        id: 76,
        payload: p,
    };
    s.drain(0);
    assert_eq!(s.handle_raw(0, &f), Handled::Acted);
    match s.drain(0).as_slice() {
        [Out::Raw(77, b)] => assert_eq!(b.as_slice(), &[0x69, 0x7a, 3]),
        other => panic!("{other:?}"),
    }
}

#[test]
fn setpoint_timeout_holds_position() {
    let mut s = world();
    airborne(&mut s, 0);
    s.handle(0, &velocity(1, 0.0, 1.0));
    for _ in 0..29 {
        s.step();
    }
    assert!(s.vehicles[0].vel[0] > 0.9, "still following");
    for _ in 0..3 {
        s.step();
    }
    assert_eq!(s.vehicles[0].vel, [0.0, 0.0]);
    assert!(s.vehicles[0]
        .events
        .iter()
        .any(|e| e.kind == EventKind::SetpointTimeout));
    assert!(texts(&mut s, 0).iter().any(|t| t.contains("holding")));
}

#[test]
fn lost_gcs_heartbeat_returns_to_launch_and_lands() {
    let mut s = world();
    airborne(&mut s, 0);
    // Move away from home first, with heartbeats.
    for _ in 0..20 {
        s.handle(0, &gcs(MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())));
        s.handle(0, &velocity(1, 3.0, 0.0));
        s.step();
    }
    for _ in 0..(5.0 / TICK_S) as usize + 2 {
        s.handle(0, &velocity(1, 3.0, 0.0));
        s.step();
    }
    assert_eq!(s.vehicles[0].mode, FlightMode::ReturnToLaunch);
    assert!(s.vehicles[0]
        .events
        .iter()
        .any(|e| e.kind == EventKind::GcsLost));
    for _ in 0..400 {
        s.step();
    }
    let v = &s.vehicles[0];
    assert_eq!(v.alt, 0.0);
    assert!(!v.armed, "disarmed on touchdown");
    assert!((v.pos[0] - v.home[0]).abs() < 0.6 && (v.pos[1] - v.home[1]).abs() < 0.6);
    assert!(s.done());
}

#[test]
fn empty_battery_lands_where_it_is() {
    let mut s = world();
    airborne(&mut s, 2);
    s.vehicles[2].energy_used_j = s.scenario().uav.e_max_j - 10.0;
    s.handle(2, &velocity(3, 5.0, 0.0));
    s.step();
    let v = &s.vehicles[2];
    assert_eq!(v.mode, FlightMode::Land);
    assert!(v
        .events
        .iter()
        .any(|e| e.kind == EventKind::BatteryExhausted));
    // Denied: it may only land now.
    s.handle(
        2,
        &long(
            3,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 0., 0., 0., 0., 0.],
        ),
    );
    assert!(acks(&mut s, 2).contains(&(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_DENIED)));
    for _ in 0..100 {
        s.step();
    }
    assert_eq!(s.vehicles[2].alt, 0.0);
    assert!(!s.vehicles[2].armed);
}

#[test]
fn zones_are_never_entered_and_say_so() {
    let sc = Scenario::load("3x8").unwrap();
    let mut s = Sitl::new(&sc, 0, SitlConfig::default());
    // Put vehicle 0 just south of zone 0 ([20,35]×[60,75]) and fly north.
    s.vehicles[0].pos = [27.0, 57.0];
    s.vehicles[0].home = [27.0, 57.0];
    airborne(&mut s, 0);
    for _ in 0..40 {
        s.handle(0, &velocity(1, 5.0, 0.0));
        s.step();
    }
    let z = sc.zone_rects()[0];
    assert!(!z.contains(s.vehicles[0].pos), "{:?}", s.vehicles[0].pos);
    assert!(s.vehicles[0].zone_blocks > 0);
    assert!(texts(&mut s, 0)
        .iter()
        .any(|t| t.contains("restricted zone")));
}

#[test]
fn message_interval_changes_the_stream_rate() {
    let mut s = world();
    let count = |s: &mut Sitl| {
        s.drain(0)
            .iter()
            .filter(|o| matches!(o, Out::Msg(MavMessage::LOCAL_POSITION_NED(_))))
            .count()
    };
    s.drain(0);
    for _ in 0..10 {
        s.step();
    }
    assert_eq!(count(&mut s), 10, "10 Hz by default");
    s.handle(
        0,
        &long(
            1,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, 500_000.0, 0., 0., 0., 0., 0.],
        ),
    );
    s.drain(0);
    for _ in 0..20 {
        s.step();
    }
    let n = count(&mut s);
    assert!((4..=5).contains(&n), "2 Hz over 2 s: {n}");
    s.handle(
        0,
        &long(
            1,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, -1.0, 0., 0., 0., 0., 0.],
        ),
    );
    s.drain(0);
    for _ in 0..20 {
        s.step();
    }
    assert_eq!(count(&mut s), 0, "disabled");
    s.handle(
        0,
        &long(
            1,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    let out = s.drain(0);
    assert!(out
        .iter()
        .any(|o| matches!(o, Out::Msg(MavMessage::AUTOPILOT_VERSION(_)))));
}

#[test]
fn inspections_follow_the_simulator_rule() {
    let mut s = world();
    airborne(&mut s, 0);
    // Fly vehicle 1 straight over fault 0 with position targets.
    let f = s.faults()[0];
    // Targets are in the vehicle's own frame, from where it booted.
    let o = s.vehicles[0].origin;
    assert_eq!(
        o, s.vehicles[0].home,
        "strict: the origin is the boot point"
    );
    let f = [f[0] - o[0], f[1] - o[1]];
    for _ in 0..400 {
        s.handle(
            0,
            &gcs(MavMessage::SET_POSITION_TARGET_LOCAL_NED(
                SET_POSITION_TARGET_LOCAL_NED_DATA {
                    x: f[1],
                    y: f[0],
                    z: -10.0,
                    type_mask: PositionTargetTypemask::from_bits_truncate(0x0DF8),
                    target_system: 1,
                    target_component: 1,
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    ..Default::default()
                },
            )),
        );
        s.step();
        if s.report().faults[0].inspected_by.is_some() {
            break;
        }
    }
    let r = s.report();
    assert_eq!(r.faults[0].inspected_by, Some(1));
    assert!(r.inspected >= 1 && r.coverage_rate > 0.0);
    assert!(s.vehicles[0].workload_s > 0.0);
}

#[test]
fn kill_injection_silences_a_vehicle() {
    let sc = Scenario::load("3x8").unwrap();
    let cfg = SitlConfig {
        injections: vec![Injection::Kill { sys: 2, at_s: 1.0 }],
        ..Default::default()
    };
    let mut s = Sitl::new(&sc, 0, cfg);
    for _ in 0..30 {
        s.step();
    }
    assert!(s.link_up(1), "mission time runs from the first setpoint");
    airborne(&mut s, 0);
    s.handle(0, &velocity(1, 1.0, 0.0));
    for _ in 0..5 {
        s.step();
    }
    assert!(s.link_up(1));
    for _ in 0..10 {
        s.step();
    }
    assert!(!s.link_up(1));
    assert_eq!(s.report().vehicles[1].state, "killed");
}

#[test]
fn layout_is_the_simulators_episode_zero() {
    let sc = Scenario::load("3x8").unwrap();
    let s = Sitl::new(&sc, 7, SitlConfig::default());
    let mut env = VecEnv::new(&sc, 4, 1).unwrap();
    env.reset(7);
    let view = env.view(0);
    for (j, v) in s.vehicles.iter().enumerate() {
        assert_eq!(v.pos, view.uav_pos(j));
    }
    for (i, f) in s.faults().iter().enumerate() {
        assert_eq!(*f, view.fault_pos(i));
    }
}

#[test]
fn parameters_list_read_and_set() {
    let mut s = world();
    s.drain(1);
    let params = |s: &mut Sitl| -> Vec<(String, f32)> {
        s.drain(1)
            .into_iter()
            .filter_map(|o| match o {
                Out::Msg(MavMessage::PARAM_VALUE(p)) => Some((
                    p.param_id
                        .to_str()
                        .unwrap()
                        .trim_end_matches('\0')
                        .to_string(),
                    p.param_value,
                )),
                _ => None,
            })
            .collect()
    };
    s.handle(
        1,
        &gcs(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 2,
            target_component: 1,
        })),
    );
    let all = params(&mut s);
    assert_eq!(
        all,
        vec![
            ("SYSID_THISMAV".to_string(), 2.0),
            ("GUID_TIMEOUT".to_string(), 3.0),
            ("FS_GCS_TIMEOUT".to_string(), 5.0),
            ("SYSID_MYGCS".to_string(), 255.0),
            ("FENCE_ENABLE".to_string(), 0.0),
            ("FENCE_TYPE".to_string(), 7.0),
            ("FENCE_ACTION".to_string(), 1.0),
        ]
    );
    s.handle(
        1,
        &gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 1.5,
            target_system: 2,
            target_component: 1,
            param_id: "GUID_TIMEOUT".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })),
    );
    assert_eq!(params(&mut s), vec![("GUID_TIMEOUT".to_string(), 1.5)]);
    assert_eq!(s.vehicles[1].setpoint_timeout_s, 1.5);
    assert_eq!(s.vehicles[0].setpoint_timeout_s, 3.0, "per vehicle");
    // Read-only and out-of-range values do not change.
    for (id, x) in [("SYSID_THISMAV", 7.0), ("FS_GCS_TIMEOUT", -1.0)] {
        s.handle(
            1,
            &gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: x,
                target_system: 2,
                target_component: 1,
                param_id: id.into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            })),
        );
    }
    assert_eq!(
        params(&mut s),
        vec![
            ("SYSID_THISMAV".to_string(), 2.0),
            ("FS_GCS_TIMEOUT".to_string(), 5.0)
        ]
    );
    let unknown = gcs(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 2,
        target_component: 1,
        param_id: "NOPE".into(),
    }));
    assert_eq!(s.handle(1, &unknown), Handled::Unhandled);
}

// ---- Strict: each old failure mode of a ground side is refused. ----

fn px4_world() -> Sitl {
    let sc = Scenario::load("3x8").unwrap();
    let cfg = SitlConfig {
        autopilot: Autopilot::Px4,
        ..SitlConfig::default()
    };
    Sitl::new(&sc, 0, cfg)
}

fn command(s: &mut Sitl, i: usize, cmd: MavCmd, p: [f32; 7]) -> MavResult {
    s.drain(i);
    s.handle(i, &long((i + 1) as u8, cmd, p));
    let r = acks(s, i);
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!(r[0].0, cmd);
    r[0].1
}

const ARM: [f32; 7] = [1.0, 0., 0., 0., 0., 0., 0.];

#[test]
fn arming_before_the_pre_arm_checks_pass_is_refused() {
    use MavResult::*;
    let arm = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
    let mut px4 = px4_world();
    assert_eq!(
        command(&mut px4, 0, arm, ARM),
        MAV_RESULT_TEMPORARILY_REJECTED
    );
    let mut ap = world();
    let guided = [1.0, 4.0, 0., 0., 0., 0., 0.];
    assert_eq!(
        command(&mut ap, 0, MavCmd::MAV_CMD_DO_SET_MODE, guided),
        MAV_RESULT_FAILED
    );
    assert_eq!(command(&mut ap, 0, arm, ARM), MAV_RESULT_FAILED);
    ap.handle(0, &long(1, arm, ARM));
    assert!(texts(&mut ap, 0).iter().any(|t| t.starts_with("PreArm:")));
    // SYS_STATUS says so, and the origin is not available yet.
    let health = |s: &Sitl| match s.stream_message(0, 1) {
        Some(MavMessage::SYS_STATUS(x)) => x
            .onboard_control_sensors_health
            .contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK),
        m => panic!("{m:?}"),
    };
    assert!(!health(&ap));
    let origin = [49.0, 0., 0., 0., 0., 0., 0.];
    assert_eq!(
        command(&mut ap, 0, MavCmd::MAV_CMD_REQUEST_MESSAGE, origin),
        MAV_RESULT_FAILED
    );
    booted(&mut ap);
    booted(&mut px4);
    assert!(health(&ap));
    assert_eq!(
        command(&mut ap, 0, MavCmd::MAV_CMD_REQUEST_MESSAGE, origin),
        MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        command(&mut ap, 0, MavCmd::MAV_CMD_DO_SET_MODE, guided),
        MAV_RESULT_ACCEPTED
    );
    assert_eq!(command(&mut ap, 0, arm, ARM), MAV_RESULT_ACCEPTED);
    assert_eq!(command(&mut px4, 0, arm, ARM), MAV_RESULT_ACCEPTED);
}

#[test]
fn px4_refuses_a_packed_mode_and_offboard_without_a_stream() {
    use MavResult::*;
    let mut s = px4_world();
    booted(&mut s);
    let set_mode = MavCmd::MAV_CMD_DO_SET_MODE;
    // OFFBOARD packed into param2 (6 << 16) reads as main mode 0.
    let packed = [1.0, (6u32 << 16) as f32, 0., 0., 0., 0., 0.];
    assert_eq!(command(&mut s, 0, set_mode, packed), MAV_RESULT_DENIED);
    let offboard = [1.0, 6.0, 0., 0., 0., 0., 0.];
    assert_eq!(
        command(&mut s, 0, set_mode, offboard),
        MAV_RESULT_TEMPORARILY_REJECTED
    );
    // A 1 Hz stream is not a stream.
    for k in 0..30 {
        if k % 10 == 0 {
            s.handle(0, &velocity(1, 0.0, 0.0));
        }
        s.step();
    }
    assert_eq!(
        command(&mut s, 0, set_mode, offboard),
        MAV_RESULT_TEMPORARILY_REJECTED
    );
    // 10 Hz for a second is.
    for _ in 0..10 {
        s.handle(0, &velocity(1, 0.0, 0.0));
        s.step();
    }
    assert_eq!(command(&mut s, 0, set_mode, offboard), MAV_RESULT_ACCEPTED);
    // AUTO.LOITER as main 4, sub 3.
    let hold = [1.0, 4.0, 3.0, 0., 0., 0., 0.];
    assert_eq!(command(&mut s, 0, set_mode, hold), MAV_RESULT_ACCEPTED);
    assert_eq!(s.vehicles[0].mode, FlightMode::Hold);
}

#[test]
fn px4_takes_off_to_an_amsl_altitude_and_leaves_offboard_when_the_stream_stops() {
    use MavResult::*;
    let mut s = px4_world();
    booted(&mut s);
    let ground = SitlConfig::default().anchor.alt_m as f32;
    let h = s.scenario().world.altitude_m;
    assert_eq!(
        command(&mut s, 0, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM),
        MAV_RESULT_ACCEPTED
    );
    // From POSCTL (no GUIDED needed), param7 AMSL, NaN lat/lon.
    let nan = f32::NAN;
    let takeoff = [0., 0., 0., nan, nan, nan, ground + h];
    assert_eq!(
        command(&mut s, 0, MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff),
        MAV_RESULT_ACCEPTED
    );
    for _ in 0..60 {
        s.step();
    }
    let v = &s.vehicles[0];
    assert!(
        (v.alt + v.alt_bias - h).abs() < 0.06,
        "alt {} bias {}",
        v.alt,
        v.alt_bias
    );
    assert_eq!(v.mode, FlightMode::Hold, "AUTO.LOITER after AUTO.TAKEOFF");
    // Offboard with a stream, then the stream stops: Hold after COM_OF_LOSS_T.
    for _ in 0..12 {
        s.handle(0, &velocity(1, 1.0, 0.0));
        s.step();
    }
    let offboard = [1.0, 6.0, 0., 0., 0., 0., 0.];
    assert_eq!(
        command(&mut s, 0, MavCmd::MAV_CMD_DO_SET_MODE, offboard),
        MAV_RESULT_ACCEPTED
    );
    s.handle(0, &velocity(1, 1.0, 0.0));
    for _ in 0..5 {
        s.step();
    }
    assert_eq!(s.vehicles[0].mode, FlightMode::Guided);
    for _ in 0..10 {
        s.step();
    }
    assert_eq!(s.vehicles[0].mode, FlightMode::Hold);
    assert!(s.vehicles[0]
        .events
        .iter()
        .any(|e| e.kind == EventKind::OffboardLost));
}

#[test]
fn each_vehicle_reports_from_its_own_origin() {
    let mut s = world();
    booted(&mut s);
    let a = SitlConfig::default().anchor;
    let mut origins = Vec::new();
    for i in 0..3 {
        match s.stream_message(i, 32) {
            Some(MavMessage::LOCAL_POSITION_NED(p)) => {
                assert!(p.x.abs() < 1e-4 && p.y.abs() < 1e-4)
            }
            m => panic!("{m:?}"),
        }
        match s.stream_message(i, 49) {
            Some(MavMessage::GPS_GLOBAL_ORIGIN(o)) => {
                let p = a.mission_of_geodetic(
                    f64::from(o.latitude) * 1e-7,
                    f64::from(o.longitude) * 1e-7,
                );
                let home = s.vehicles[i].home;
                assert!((p[0] - home[0]).abs() < 0.02 && (p[1] - home[1]).abs() < 0.02);
                origins.push(p);
            }
            m => panic!("{m:?}"),
        }
    }
    assert!(
        origins[0] != origins[1] && origins[1] != origins[2],
        "booted apart"
    );
    // Lenient: one shared origin, the area's corner.
    let sc = Scenario::load("3x8").unwrap();
    let l = Sitl::new(&sc, 0, SitlConfig::lenient(Autopilot::Ardupilot));
    match l.stream_message(1, 32) {
        Some(MavMessage::LOCAL_POSITION_NED(p)) => {
            assert_eq!([p.y, p.x], l.vehicles[1].home);
        }
        m => panic!("{m:?}"),
    }
}

#[test]
fn a_stream_faster_than_the_vehicle_can_give_is_refused() {
    use MavResult::*;
    let fast = [32.0, 50_000.0, 0., 0., 0., 0., 0.]; // 20 Hz
    let ok = [32.0, 100_000.0, 0., 0., 0., 0., 0.];
    let mut s = world();
    assert_eq!(
        command(&mut s, 0, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, fast),
        MAV_RESULT_DENIED
    );
    assert_eq!(
        command(&mut s, 0, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, ok),
        MAV_RESULT_ACCEPTED
    );
    let sc = Scenario::load("3x8").unwrap();
    let mut l = Sitl::new(&sc, 0, SitlConfig::lenient(Autopilot::Ardupilot));
    assert_eq!(
        command(&mut l, 0, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, fast),
        MAV_RESULT_ACCEPTED
    );
}

#[test]
fn ardupilot_counts_only_sysid_mygcs_heartbeats() {
    let from_245 = Received {
        header: MavHeader {
            system_id: 245,
            component_id: 191,
            sequence: 0,
        },
        msg: MavMessage::HEARTBEAT(Default::default()),
        version: MavlinkVersion::V2,
    };
    let mut s = world();
    airborne(&mut s, 0);
    s.handle(0, &from_245);
    for _ in 0..80 {
        s.step();
    }
    assert!(
        s.vehicles[0]
            .events
            .iter()
            .all(|e| e.kind != EventKind::GcsLost),
        "not its GCS"
    );
    // SYSID_MYGCS = 245: now the bridge's silence is a lost GCS.
    let mut name = [0u8; 16];
    name[..11].copy_from_slice(b"SYSID_MYGCS");
    s.handle(
        0,
        &gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 245.0,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })),
    );
    s.handle(0, &from_245);
    for _ in 0..80 {
        s.step();
    }
    assert!(s.vehicles[0]
        .events
        .iter()
        .any(|e| e.kind == EventKind::GcsLost));
}

/// The time_boot_ms of vehicle `i`'s next LOCAL_POSITION_NED, and what
/// BATTERY_STATUS says it consumed (hJ), from one tick's telemetry.
fn clock_and_consumption(s: &mut Sitl, i: usize) -> (Option<u32>, Option<i32>) {
    let (mut ms, mut hj) = (None, None);
    for o in s.drain(i) {
        match o {
            Out::Msg(MavMessage::LOCAL_POSITION_NED(p)) => ms = Some(p.time_boot_ms),
            Out::Msg(MavMessage::BATTERY_STATUS(b)) => hj = Some(b.energy_consumed),
            _ => {}
        }
    }
    (ms, hj)
}

#[test]
fn a_reboot_puts_the_vehicle_down_silent_then_boots_it_anew() {
    let sc = Scenario::load("3x8").unwrap();
    let cfg = SitlConfig {
        injections: vec![Injection::Reboot { sys: 1, at_s: 1.0 }],
        ..Default::default()
    };
    let mut s = Sitl::new(&sc, 0, cfg);
    airborne(&mut s, 0);
    s.handle(0, &velocity(1, 0.0, 2.0));
    for _ in 0..9 {
        s.step();
    }
    s.drain(0);
    let before = s.vehicles[0].time_boot_ms(s.time_s());
    assert!(before > 5_000, "{before}");
    for _ in 0..3 {
        s.step();
    }
    let v = &s.vehicles[0];
    assert!(!v.armed && !v.airborne() && v.mode == FlightMode::Manual);
    assert_eq!(v.events.last().map(|e| e.kind), Some(EventKind::Rebooted));
    let spot = v.pos;
    assert_eq!(
        (v.home, v.origin),
        (spot, spot),
        "new home and EKF origin where it is"
    );
    // Silent while rebooting: no telemetry, the link down.
    assert!(!s.link_up(0));
    assert_eq!(clock_and_consumption(&mut s, 0), (None, None));
    while !s.link_up(0) {
        s.step();
    }
    s.step();
    let (ms, hj) = clock_and_consumption(&mut s, 0);
    assert!(ms.is_some_and(|ms| ms < 500), "clock from zero: {ms:?}");
    assert_eq!(hj, Some(0), "consumption counts since boot");
    assert!(
        s.vehicles[0].energy_used_j > 0.0,
        "the truth keeps what it spent"
    );
    // Booting again: arming is refused until the boot timer has run.
    s.handle(
        0,
        &long(
            1,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    assert_eq!(
        acks(&mut s, 0),
        [(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_FAILED
        )]
    );
    assert_eq!(s.report().vehicles[0].reboots, 1);
}

#[test]
fn a_mixed_fleet_and_vehicles_up_before_the_sitl_started() {
    let sc = Scenario::load("3x8").unwrap();
    let cfg = SitlConfig {
        fleet: vec![Autopilot::Px4, Autopilot::Ardupilot],
        uptime_s: 60.0,
        ..Default::default()
    };
    let mut s = Sitl::new(&sc, 0, cfg);
    s.step();
    let kinds: Vec<Autopilot> = s.vehicles.iter().map(|v| v.autopilot).collect();
    assert_eq!(
        kinds,
        [Autopilot::Px4, Autopilot::Ardupilot, Autopilot::Px4]
    );
    for i in 0..3 {
        let (ms, _) = clock_and_consumption(&mut s, i);
        assert!(ms.is_some_and(|ms| ms >= 60_000), "{ms:?}");
    }
    // Booted a minute ago: arming is accepted at once, each by its own
    // rules (PX4 from any mode; ArduCopter too, its GUIDED not needed to arm).
    for i in 0..3 {
        let sys = (i + 1) as u8;
        s.handle(
            i,
            &long(
                sys,
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0., 0., 0., 0., 0., 0.],
            ),
        );
        assert_eq!(
            acks(&mut s, i),
            [(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                MavResult::MAV_RESULT_ACCEPTED
            )]
        );
    }
    // Each answers its own mode numbering: PX4's OFFBOARD as main 6 is
    // refused without a stream; ArduCopter's GUIDED (4) is taken.
    s.handle(
        0,
        &long(
            1,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 6.0, 0., 0., 0., 0., 0.],
        ),
    );
    s.handle(
        1,
        &long(
            2,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 0., 0., 0., 0., 0.],
        ),
    );
    assert_eq!(
        acks(&mut s, 0),
        [(
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        )]
    );
    assert_eq!(
        acks(&mut s, 1),
        [(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED)]
    );
}
