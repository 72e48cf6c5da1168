//! What a vehicle streams: its telemetry messages at their intervals.

use super::*;

/// The telemetry streams and their default intervals (µs of simulated
/// time); MAV_CMD_SET_MESSAGE_INTERVAL changes them per vehicle.
pub const STREAMS: [(u32, i64); 7] = [
    (0, 1_000_000),   // HEARTBEAT
    (1, 1_000_000),   // SYS_STATUS
    (147, 1_000_000), // BATTERY_STATUS
    (32, 100_000),    // LOCAL_POSITION_NED
    (33, 200_000),    // GLOBAL_POSITION_INT
    (30, 100_000),    // ATTITUDE
    (245, 1_000_000), // EXTENDED_SYS_STATE
];

impl Sitl {
    pub(super) fn queue_streams(&mut self) {
        let t = self.t;
        for i in 0..self.vehicles.len() {
            if self.vehicles[i].killed || self.vehicles[i].rebooting(t) {
                continue;
            }
            let v = &self.vehicles[i];
            if v.autopilot == Autopilot::Ardupilot
                && v.fence_enforced()
                && t + 1e-4 >= v.next_fence_status_t
            {
                let m = self.fence_status(i);
                let v = &mut self.vehicles[i];
                v.next_fence_status_t = t + FENCE_STATUS_PERIOD_S;
                v.outbox.push(Out::Msg(m));
            }
            for (k, &(id, _)) in STREAMS.iter().enumerate() {
                let iv = self.vehicles[i].intervals_us[k];
                if iv <= 0 || t + 1e-4 < self.vehicles[i].next_due_t[k] {
                    continue;
                }
                let period = iv as f32 * 1e-6;
                let next = self.vehicles[i].next_due_t[k] + period;
                self.vehicles[i].next_due_t[k] = if next < t { t + period } else { next };
                if let Some(m) = self.stream_message(i, id) {
                    self.vehicles[i].outbox.push(Out::Msg(m));
                }
            }
        }
    }

    pub(super) fn energy_frac(&self, v: &Vehicle) -> f32 {
        (1.0 - v.energy_used_j / self.sc.uav.e_max_j).clamp(0.0, 1.0)
    }

    pub(super) fn pack(&self, v: &Vehicle) -> (f32, f32) {
        let f = self.energy_frac(v);
        let volts = PACK_V.1 + (PACK_V.0 - PACK_V.1) * f;
        let power = if v.airborne() {
            self.power
                .power((v.vel[0] * v.vel[0] + v.vel[1] * v.vel[1]).sqrt())
        } else {
            0.0
        };
        (volts, power / volts)
    }

    /// The current value of stream message `id` for vehicle `i`.
    pub(super) fn stream_message(&self, i: usize, id: u32) -> Option<MavMessage> {
        let v = &self.vehicles[i];
        let ms = self.time_boot_ms(i);
        let pct = (self.energy_frac(v) * 100.0).round() as i8;
        Some(match id {
            0 => self.heartbeat(v),
            1 => {
                let (volts, amps) = self.pack(v);
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
                    | MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
                let health = if self.booting(i) {
                    MavSysStatusSensor::empty()
                } else {
                    sensors
                };
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: health,
                    voltage_battery: (volts * 1000.0) as u16,
                    current_battery: (amps * 100.0) as i16,
                    battery_remaining: pct,
                    ..Default::default()
                })
            }
            147 => {
                let (volts, amps) = self.pack(v);
                let mut voltages = [u16::MAX; 10];
                voltages[0] = (volts * 1000.0) as u16;
                // Consumption counts since boot, as autopilots count it.
                let since_boot_j = v.energy_used_j - v.energy_at_boot_j;
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: (since_boot_j / PACK_V.0 / 3.6) as i32,
                    energy_consumed: (since_boot_j / 100.0).round() as i32,
                    temperature: i16::MAX,
                    voltages,
                    current_battery: (amps * 100.0) as i16,
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                    battery_remaining: pct,
                    ..Default::default()
                })
            }
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: ms,
                x: v.pos[1] - v.origin[1],
                y: v.pos[0] - v.origin[0],
                z: -v.alt_estimate(ms, self.cfg.alt_noise_m),
                vx: v.vel[1],
                vy: v.vel[0],
                vz: -v.climb,
            }),
            33 => {
                let a = &self.cfg.anchor;
                let (lat, lon) = a.geodetic_of_mission(v.pos);
                let alt = v.alt_estimate(ms, self.cfg.alt_noise_m);
                let hdg = if v.vel == [0.0; 2] {
                    u16::MAX
                } else {
                    let deg = libm::atan2f(v.vel[0], v.vel[1])
                        .to_degrees()
                        .rem_euclid(360.0);
                    ((deg * 100.0).round() as u16) % 36000
                };
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: ms,
                    lat: (lat * 1e7).round() as i32,
                    lon: (lon * 1e7).round() as i32,
                    alt: ((a.alt_m + f64::from(alt)) * 1000.0).round() as i32,
                    relative_alt: (alt * 1000.0).round() as i32,
                    vx: (v.vel[1] * 100.0) as i16,
                    vy: (v.vel[0] * 100.0) as i16,
                    vz: (-v.climb * 100.0) as i16,
                    hdg,
                })
            }
            49 => {
                let a = &self.cfg.anchor;
                let (lat, lon) = a.geodetic_of_mission(v.origin);
                MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                    latitude: (lat * 1e7).round() as i32,
                    longitude: (lon * 1e7).round() as i32,
                    altitude: (a.alt_m * 1000.0).round() as i32,
                    ..Default::default()
                })
            }
            242 => {
                let a = &self.cfg.anchor;
                let (lat, lon) = a.geodetic_of_mission(v.home);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: (lat * 1e7).round() as i32,
                    longitude: (lon * 1e7).round() as i32,
                    altitude: (a.alt_m * 1000.0).round() as i32,
                    x: v.home[1] - v.origin[1],
                    y: v.home[0] - v.origin[0],
                    z: 0.0,
                    q: [1.0, 0.0, 0.0, 0.0],
                    ..Default::default()
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: if !v.airborne() {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND
                } else if v.takeoff_to.is_some() {
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF
                } else if v.mode == FlightMode::Land || v.exhausted {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                } else {
                    MavLandedState::MAV_LANDED_STATE_IN_AIR
                },
            }),
            30 => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: ms,
                yaw: if v.vel == [0.0; 2] {
                    0.0
                } else {
                    libm::atan2f(v.vel[0], v.vel[1])
                },
                ..Default::default()
            }),
            _ => return None,
        })
    }

    pub(super) fn heartbeat(&self, v: &Vehicle) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if v.mode == FlightMode::Guided {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        if v.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let system_status = if v.exhausted || v.gcs_lost {
            MavState::MAV_STATE_CRITICAL
        } else if v.armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            // ArduCopter holds a fence breach in Brake (mode 17).
            custom_mode: if v.braking && v.mode == FlightMode::Hold {
                17
            } else {
                v.autopilot.custom_mode(v.mode, v.takeoff_to.is_some())
            },
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: v.autopilot.mav_autopilot(),
            base_mode: base,
            system_status,
            mavlink_version: 3,
        })
    }

    pub(super) fn autopilot_version(&self, i: usize) -> MavMessage {
        let version = |s: &str| s.parse::<u32>().unwrap_or(0);
        let (maj, min, pat) = (
            version(env!("CARGO_PKG_VERSION_MAJOR")),
            version(env!("CARGO_PKG_VERSION_MINOR")),
            version(env!("CARGO_PKG_VERSION_PATCH")),
        );
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
            uid: u64::from(self.vehicles[i].sys),
            // major.minor.patch, type 255 = official release.
            flight_sw_version: (maj << 24) | (min << 16) | (pat << 8) | 255,
            ..Default::default()
        })
    }
}
