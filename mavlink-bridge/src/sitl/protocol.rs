//! What a vehicle answers: commands, modes, parameters and setpoints,
//! as the autopilot it impersonates does (strict) or permissively.

use super::*;

/// The parameters an ArduCopter vehicle answers: its system id
/// (read-only), the two failsafe timeouts (s), its ground station's
/// system id, and the fence's enable, type and action (`AC_Fence`), which
/// PARAM_SET changes per vehicle.
pub const PARAMS: [(&str, MavParamType); 7] = [
    ("SYSID_THISMAV", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("GUID_TIMEOUT", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("FS_GCS_TIMEOUT", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("SYSID_MYGCS", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("FENCE_ENABLE", MavParamType::MAV_PARAM_TYPE_INT8),
    ("FENCE_TYPE", MavParamType::MAV_PARAM_TYPE_INT8),
    ("FENCE_ACTION", MavParamType::MAV_PARAM_TYPE_INT8),
];

/// The parameters a PX4 vehicle answers: MIS_TAKEOFF_ALT (the takeoff
/// altitude when NAV_TAKEOFF's param7 is NaN; MAVSDK's
/// `set_takeoff_altitude` sets it), COM_OF_LOSS_T (s) and GF_ACTION (the
/// geofence's action; an integer, carried bytewise as PX4 does).
pub const PX4_PARAMS: [(&str, MavParamType); 3] = [
    ("MIS_TAKEOFF_ALT", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("COM_OF_LOSS_T", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("GF_ACTION", MavParamType::MAV_PARAM_TYPE_INT32),
];

/// The parameter table of `autopilot`.
pub fn params_of(autopilot: Autopilot) -> &'static [(&'static str, MavParamType)] {
    match autopilot {
        Autopilot::Ardupilot => &PARAMS,
        Autopilot::Px4 => &PX4_PARAMS,
    }
}

/// Index in `table` of a 16-byte, NUL-padded parameter id.
fn param_index(table: &[(&str, MavParamType)], id: &[u8]) -> Option<usize> {
    let end = id.iter().position(|&b| b == 0).unwrap_or(id.len());
    let name = std::str::from_utf8(&id[..end]).ok()?;
    table.iter().position(|(n, _)| *n == name)
}

/// How [`Sitl::handle`] dealt with a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Handled {
    /// Acted on (or answered).
    Acted,
    /// Addressed to another system or component: ignored.
    Foreign,
    /// Not a message the vehicle acts on: ignored.
    Unhandled,
}

impl Sitl {
    /// Acts on a message vehicle `i` received from a ground station.
    pub fn handle(&mut self, i: usize, rx: &Received) -> Handled {
        let t = self.t;
        let sys = self.vehicles[i].sys;
        if rx.header.system_id == u32::from(sys) {
            return Handled::Foreign; // our own id from elsewhere: not a GCS
        }
        let for_us = |ts: u8, tc: u8| (ts == 0 || ts == sys) && (tc == 0 || tc == COMPONENT_ID);
        match &rx.msg {
            MavMessage::HEARTBEAT(_) => {
                let v = &mut self.vehicles[i];
                let strict_ap = self.cfg.strict && v.autopilot == Autopilot::Ardupilot;
                if strict_ap && rx.header.system_id != u32::from(v.sysid_mygcs) {
                    // ArduCopter: only SYSID_MYGCS is its ground station.
                    return Handled::Acted;
                }
                v.gcs_heard_t = Some(t);
                if v.gcs_lost {
                    v.gcs_lost = false;
                    v.text(MavSeverity::MAV_SEVERITY_INFO, "GCS link regained");
                }
                Handled::Acted
            }
            MavMessage::COMMAND_LONG(c) => {
                if !for_us(c.target_system, c.target_component) {
                    return Handled::Foreign;
                }
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                let r = self.command(i, c.command, p);
                self.vehicles[i].ack(c.command, r);
                Handled::Acted
            }
            MavMessage::COMMAND_INT(c) => {
                if !for_us(c.target_system, c.target_component) {
                    return Handled::Foreign;
                }
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                let r = self.command(i, c.command, p);
                self.vehicles[i].ack(c.command, r);
                Handled::Acted
            }
            // Deprecated since 2015 but still sent by ground stations
            // (pymavlink's set_mode on older firmware).
            #[allow(deprecated)]
            MavMessage::SET_MODE(m) => {
                if m.target_system != sys {
                    return Handled::Foreign;
                }
                let r = self.set_mode_custom(i, m.custom_mode);
                self.vehicles[i].ack(MavCmd::MAV_CMD_DO_SET_MODE, r);
                Handled::Acted
            }
            MavMessage::PARAM_REQUEST_LIST(r) => {
                if !for_us(r.target_system, r.target_component) {
                    return Handled::Foreign;
                }
                for k in 0..params_of(self.vehicles[i].autopilot).len() {
                    let m = self.param_value(i, k);
                    self.vehicles[i].outbox.push(Out::Msg(m));
                }
                Handled::Acted
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                if !for_us(r.target_system, r.target_component) {
                    return Handled::Foreign;
                }
                let k = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                        .filter(|&k| k < params_of(self.vehicles[i].autopilot).len())
                } else {
                    param_index(params_of(self.vehicles[i].autopilot), &r.param_id[..])
                };
                match k {
                    Some(k) => {
                        let m = self.param_value(i, k);
                        self.vehicles[i].outbox.push(Out::Msg(m));
                        Handled::Acted
                    }
                    None => Handled::Unhandled,
                }
            }
            MavMessage::PARAM_SET(p) => {
                if !for_us(p.target_system, p.target_component) {
                    return Handled::Foreign;
                }
                let table = params_of(self.vehicles[i].autopilot);
                let Some(k) = param_index(table, &p.param_id[..]) else {
                    return Handled::Unhandled;
                };
                let v = &mut self.vehicles[i];
                let x = crate::fence::decode_param(v.autopilot, table[k].1, p.param_value);
                let whole = x.is_finite() && x.fract() == 0.0;
                let seconds = x.is_finite() && x > 0.0 && x <= 3600.0;
                // Read-only or out of range: unchanged, and the reply says so.
                match table[k].0 {
                    "MIS_TAKEOFF_ALT" if seconds => v.takeoff_alt_m = x,
                    "COM_OF_LOSS_T" if seconds => v.offboard_loss_s = x,
                    "GUID_TIMEOUT" if seconds => v.setpoint_timeout_s = x,
                    "FS_GCS_TIMEOUT" if seconds => v.gcs_timeout_s = x,
                    "SYSID_MYGCS" if whole && (1.0..=255.0).contains(&x) => v.sysid_mygcs = x as u8,
                    "FENCE_ENABLE" if x == 0.0 || x == 1.0 => v.fence_enable = x == 1.0,
                    "FENCE_TYPE" if whole && (0.0..=15.0).contains(&x) => v.fence_type = x as u8,
                    "FENCE_ACTION" if whole && (0.0..=7.0).contains(&x) => v.fence_action = x,
                    "GF_ACTION" if whole && (0.0..=5.0).contains(&x) => v.gf_action = x as i32,
                    _ => {}
                }
                let m = self.param_value(i, k);
                self.vehicles[i].outbox.push(Out::Msg(m));
                Handled::Acted
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => {
                if !for_us(s.target_system, s.target_component) {
                    return Handled::Foreign;
                }
                self.position_target(i, s);
                Handled::Acted
            }
            m => self.mission_message(i, m).unwrap_or(Handled::Unhandled),
        }
    }

    /// Answers frames that passed the checks but did not decode: a command
    /// whose id is outside the dialect gets UNSUPPORTED, as an autopilot
    /// answers any command it does not know.
    pub fn handle_raw(&mut self, i: usize, f: &RawFrame) -> Handled {
        let sys = self.vehicles[i].sys;
        let (cmd_at, ts_at, tc_at) = match f.id {
            76 => (28, 30, 31), // COMMAND_LONG: 7 floats, command, targets
            75 => (28, 30, 31), // COMMAND_INT: 4 floats, x, y, z, command, targets
            _ => return Handled::Unhandled,
        };
        let byte = |k: usize| f.payload.get(k).copied().unwrap_or(0);
        let (ts, tc) = (byte(ts_at), byte(tc_at));
        if !((ts == 0 || ts == sys) && (tc == 0 || tc == COMPONENT_ID)) {
            return Handled::Foreign;
        }
        let cmd = [byte(cmd_at), byte(cmd_at + 1)];
        let unsupported = MavResult::MAV_RESULT_UNSUPPORTED as u8;
        self.vehicles[i]
            .outbox
            .push(Out::Raw(77, vec![cmd[0], cmd[1], unsupported]));
        Handled::Acted
    }

    /// Strict and vehicle `i` still booting: GPS, EKF origin and home not
    /// ready.
    pub(super) fn booting(&self, i: usize) -> bool {
        self.cfg.strict && self.t - self.vehicles[i].boot_t < self.cfg.boot_s
    }

    /// A COMMAND_LONG or COMMAND_INT to vehicle `i`, dispatched to its
    /// handler; the result its COMMAND_ACK carries.
    pub(super) fn command(&mut self, i: usize, cmd: MavCmd, p: [f32; 7]) -> MavResult {
        match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.arm_disarm(i, p),
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.takeoff(i, p),
            MavCmd::MAV_CMD_NAV_LAND => self.set_mode(i, FlightMode::Land),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self.set_mode(i, FlightMode::ReturnToLaunch),
            MavCmd::MAV_CMD_DO_SET_MODE => self.do_set_mode(i, p),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.set_message_interval(i, p),
            MavCmd::MAV_CMD_REQUEST_MESSAGE => self.request_message(i, p),
            // Superseded by REQUEST_MESSAGE, still what many GCSs send.
            #[allow(deprecated)]
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                let msg = self.autopilot_version(i);
                self.vehicles[i].outbox.push(Out::Msg(msg));
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// COMPONENT_ARM_DISARM: arming is refused while booting, without an
    /// offboard stream (strict PX4), outside the fence, in the air or with
    /// a flat battery; disarming in the air only with the force magic.
    fn arm_disarm(&mut self, i: usize, p: [f32; 7]) -> MavResult {
        use MavResult::*;
        let t = self.t;
        let px4 = self.vehicles[i].autopilot == Autopilot::Px4;
        let strict = self.cfg.strict;
        let booting = self.booting(i);
        let v = &mut self.vehicles[i];
        if p[0] >= 0.5 {
            let offboard_unfed = strict && px4 && v.mode == FlightMode::Guided && !v.streaming(t);
            if v.armed {
                MAV_RESULT_ACCEPTED
            } else if v.exhausted || v.airborne() {
                MAV_RESULT_DENIED
            } else if booting || offboard_unfed {
                if px4 {
                    let why = if booting {
                        "Preflight Fail: GPS fix and EKF origin not ready"
                    } else {
                        "Arming denied: no offboard setpoint stream"
                    };
                    v.text(MavSeverity::MAV_SEVERITY_CRITICAL, why);
                    MAV_RESULT_TEMPORARILY_REJECTED
                } else {
                    v.text(MavSeverity::MAV_SEVERITY_CRITICAL, "PreArm: Need 3D Fix");
                    MAV_RESULT_FAILED
                }
            } else if v.fence_enforced() && breaches(&v.fence, v.pos) {
                // Both refuse to arm outside their fence.
                if px4 {
                    v.text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Arming denied: vehicle outside geofence",
                    );
                    MAV_RESULT_DENIED
                } else {
                    v.text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "PreArm: Fence: vehicle outside fence",
                    );
                    MAV_RESULT_FAILED
                }
            } else {
                v.armed = true;
                v.ground_since_t = t;
                MAV_RESULT_ACCEPTED
            }
        } else if !v.airborne() {
            v.armed = false;
            MAV_RESULT_ACCEPTED
        } else if p[1] == FORCE_DISARM_MAGIC {
            // Motors off in the air: it falls.
            v.armed = false;
            v.alt = 0.0;
            v.takeoff_to = None;
            MAV_RESULT_ACCEPTED
        } else {
            MAV_RESULT_DENIED
        }
    }

    /// NAV_TAKEOFF: to param7 (PX4 strict: AMSL, NaN is MIS_TAKEOFF_ALT),
    /// from GUIDED (ArduCopter) or any mode (PX4).
    fn takeoff(&mut self, i: usize, p: [f32; 7]) -> MavResult {
        use MavResult::*;
        let px4 = self.vehicles[i].autopilot == Autopilot::Px4;
        let strict = self.cfg.strict;
        let h = self.sc.world.altitude_m;
        let ground_amsl = self.cfg.anchor.alt_m as f32;
        let v = &mut self.vehicles[i];
        // The altitude the estimate is to reach, above home.
        let to = if strict && px4 {
            // PX4: param7 is AMSL; NaN is MIS_TAKEOFF_ALT.
            if p[6].is_finite() {
                p[6] - ground_amsl
            } else {
                v.takeoff_alt_m
            }
        } else if p[6].is_finite() && p[6] > 0.0 {
            p[6]
        } else {
            h
        };
        // PX4 takes off from any mode (it switches to AUTO.TAKEOFF);
        // ArduCopter only in GUIDED.
        let mode_ok = (strict && px4) || v.mode == FlightMode::Guided;
        if !v.armed || v.airborne() || !mode_ok || v.exhausted || to <= 0.0 {
            MAV_RESULT_DENIED
        } else {
            if strict && px4 {
                v.mode = FlightMode::Hold; // AUTO.TAKEOFF, then AUTO.LOITER
            }
            // The vehicle holds its estimate at `to`: the truth is
            // off by the bias.
            let truth = to - v.alt_bias;
            v.takeoff_to = Some(truth);
            v.hold_alt = truth;
            v.target = None;
            MAV_RESULT_ACCEPTED
        }
    }

    /// DO_SET_MODE with a custom mode (each autopilot's numbering).
    fn do_set_mode(&mut self, i: usize, p: [f32; 7]) -> MavResult {
        use MavResult::*;
        let t = self.t;
        let px4 = self.vehicles[i].autopilot == Autopilot::Px4;
        let strict = self.cfg.strict;
        let booting = self.booting(i);
        // param1: base mode; its CUSTOM_MODE_ENABLED bit says param2
        // (and for PX4 param3) is the autopilot's custom mode.
        if (p[0] as u32) & 1 == 0 {
            return MAV_RESULT_DENIED;
        }
        if strict && px4 {
            // PX4 casts param2 (main mode) and param3 (sub mode) to
            // bytes: a packed custom_mode reads as main mode 0.
            let main = (p[1].max(0.0) as u32) as u8;
            let sub = (p[2].max(0.0) as u32) as u8;
            let custom = (u32::from(main) << 16) | (u32::from(sub) << 24);
            if (main, sub) == (4, 2) {
                // AUTO.TAKEOFF (what MAVSDK's takeoff asks PX4 for):
                // a takeoff to MIS_TAKEOFF_ALT.
                let nan = f32::NAN;
                return self.command(
                    i,
                    MavCmd::MAV_CMD_NAV_TAKEOFF,
                    [0.0, 0.0, 0.0, nan, nan, nan, nan],
                );
            }
            let Some(m) = Autopilot::Px4.mode_of(custom) else {
                let text = format!("unknown mode: main {main}, sub {sub}");
                self.vehicles[i].text(MavSeverity::MAV_SEVERITY_WARNING, &text);
                return MAV_RESULT_DENIED;
            };
            if m == FlightMode::Guided && !self.vehicles[i].streaming(t) {
                self.vehicles[i].text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Switching to Offboard is currently not available: no setpoint stream",
                );
                return MAV_RESULT_TEMPORARILY_REJECTED;
            }
            return self.set_mode(i, m);
        }
        if strict && booting && p[1] as u32 == 4 {
            // ArduCopter: GUIDED needs a position estimate.
            self.vehicles[i].text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Flight mode change failed",
            );
            return MAV_RESULT_FAILED;
        }
        self.set_mode_custom(i, p[1].max(0.0) as u32)
    }

    /// SET_MESSAGE_INTERVAL of one stream (0: its default, −1: off).
    fn set_message_interval(&mut self, i: usize, p: [f32; 7]) -> MavResult {
        use MavResult::*;
        let t = self.t;
        let strict = self.cfg.strict;
        let id = p[0] as u32;
        let Some(k) = STREAMS.iter().position(|&(s, _)| s == id) else {
            return MAV_RESULT_DENIED;
        };
        let us = p[1];
        if strict && us > 0.0 && us < TICK_S * 1e6 - 1.0 {
            // Faster than the physics tick: not a rate it can give.
            return MAV_RESULT_DENIED;
        }
        let v = &mut self.vehicles[i];
        v.intervals_us[k] = if us == 0.0 {
            STREAMS[k].1
        } else if us < 0.0 {
            -1
        } else {
            // At most one message per tick.
            (us as i64).max((TICK_S * 1e6) as i64)
        };
        v.next_due_t[k] = t;
        MAV_RESULT_ACCEPTED
    }

    /// REQUEST_MESSAGE: one AUTOPILOT_VERSION or stream message now.
    fn request_message(&mut self, i: usize, p: [f32; 7]) -> MavResult {
        use MavResult::*;
        let booting = self.booting(i);
        let id = p[0] as u32;
        if id == 148 {
            let msg = self.autopilot_version(i);
            self.vehicles[i].outbox.push(Out::Msg(msg));
            MAV_RESULT_ACCEPTED
        } else if matches!(id, 49 | 242) && booting {
            MAV_RESULT_FAILED // no EKF origin, no home yet
        } else if let Some(msg) = self.stream_message(i, id) {
            self.vehicles[i].outbox.push(Out::Msg(msg));
            MAV_RESULT_ACCEPTED
        } else {
            MAV_RESULT_DENIED
        }
    }

    /// PARAM_VALUE of parameter `k` of vehicle `i`.
    pub(super) fn param_value(&self, i: usize, k: usize) -> MavMessage {
        let v = &self.vehicles[i];
        let table = params_of(self.vehicles[i].autopilot);
        let (name, ty) = table[k];
        let value = match name {
            "MIS_TAKEOFF_ALT" => v.takeoff_alt_m,
            "COM_OF_LOSS_T" => v.offboard_loss_s,
            "SYSID_THISMAV" => f32::from(v.sys),
            "GUID_TIMEOUT" => v.setpoint_timeout_s,
            "SYSID_MYGCS" => f32::from(v.sysid_mygcs),
            "FENCE_ENABLE" => f32::from(u8::from(v.fence_enable)),
            "FENCE_TYPE" => f32::from(v.fence_type),
            "FENCE_ACTION" => v.fence_action,
            "GF_ACTION" => v.gf_action as f32,
            _ => v.gcs_timeout_s,
        };
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: crate::fence::encode_param(v.autopilot, ty, value),
            param_count: table.len() as u16,
            param_index: k as u16,
            param_id: name.into(),
            param_type: ty,
        })
    }

    pub(super) fn set_mode_custom(&mut self, i: usize, custom: u32) -> MavResult {
        match self.vehicles[i].autopilot.mode_of(custom) {
            Some(m) => self.set_mode(i, m),
            None => MavResult::MAV_RESULT_DENIED,
        }
    }

    pub(super) fn set_mode(&mut self, i: usize, m: FlightMode) -> MavResult {
        let v = &mut self.vehicles[i];
        if v.exhausted && v.airborne() && m != FlightMode::Land {
            return MavResult::MAV_RESULT_DENIED;
        }
        v.braking = false;
        if v.mode != m {
            v.mode = m;
            v.target = None;
            v.target_timed_out = false;
            if m != FlightMode::Guided {
                v.takeoff_to = None;
            }
            v.hold_alt = v.alt;
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn position_target(&mut self, i: usize, s: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let t = self.t;
        let v = &mut self.vehicles[i];
        // Every setpoint counts for PX4's offboard stream, in any mode.
        v.last_setpoint_t = t;
        if s.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
            v.text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "setpoint ignored: only MAV_FRAME_LOCAL_NED",
            );
            return;
        }
        if v.mode != FlightMode::Guided || !v.airborne() || v.takeoff_to.is_some() {
            return; // as ArduPilot: targets count in guided flight only
        }
        let m = s.type_mask.bits();
        let ignore = |bit: u16| m & bit != 0;
        let target = if !ignore(1) && !ignore(2) && s.x.is_finite() && s.y.is_finite() {
            let alt = (!ignore(4) && s.z.is_finite()).then_some(-s.z - v.alt_bias);
            let p = [v.origin[0] + s.y, v.origin[1] + s.x];
            Some(Target::Position { p, alt })
        } else if !ignore(8) && !ignore(16) && s.vx.is_finite() && s.vy.is_finite() {
            let climb = (!ignore(32) && s.vz.is_finite()).then_some(-s.vz);
            Some(Target::Velocity {
                v: [s.vy, s.vx],
                climb,
            })
        } else {
            None
        };
        if let Some(tg) = target {
            v.target = Some(tg);
            v.last_target_t = t;
            v.target_timed_out = false;
            // Mission time 0: the vehicle time the commander stamped on its
            // first setpoint that moves a vehicle horizontally (the bridge
            // stamps the telemetry time it acted on), or the time it
            // arrived if the stamp is 0 or in the future. Zero-velocity
            // setpoints, which a companion streams to hold before its
            // mission (PX4's OFFBOARD needs them), and climbs to the mission
            // altitude do not start it.
            let moves = match tg {
                Target::Velocity { v, .. } => v != [0.0; 2],
                Target::Position { .. } => true,
            };
            let stamp = v.boot_t + s.time_boot_ms as f32 / 1000.0;
            let start = if s.time_boot_ms > 0 && stamp <= t {
                stamp
            } else {
                t
            };
            if moves {
                self.mission_start_t.get_or_insert(start);
            }
        }
    }
}
