//! One tick of one vehicle ([`step_vehicle`]): on the ground, its
//! failsafes, what its flight mode commands, the geofence, and the flight
//! itself (the simulator's step, energy included), then the vertical
//! motion and touchdown.

use super::geofence;
use super::vehicle::{EventKind, Target, Vehicle};
use super::{
    AUTO_DISARM_S, CLIMB_MPS, DESCENT_MPS, HOME_RADIUS_M, TAKEOFF_DONE_M, ZONE_TEXT_PERIOD_S,
};
use crate::modes::{Autopilot, FlightMode};
use mavlink::dialects::common::MavSeverity;
use swarmpilot_runtime::{Rect, Vec2};
use swarmpilot_sim::navigation::Navigator;
use swarmpilot_sim::physics::{fly, PowerModel};

/// What a vehicle's tick reads of the world.
pub(super) struct World<'a> {
    /// Shortest paths around the zones (lenient RTL).
    pub nav: &'a Navigator,
    /// The restricted zones.
    pub zones: &'a [Rect],
    /// The rotary-wing power model.
    pub power: &'a PowerModel,
    /// Top speed (m/s).
    pub vmax: f32,
    /// Battery (J).
    pub emax: f32,
    /// The area's side (m).
    pub size: f32,
    /// Strict autopilot behaviour (`SitlConfig::strict`).
    pub strict: bool,
}

/// Advances vehicle `v` by `dt` to time `t`.
pub(super) fn step_vehicle(v: &mut Vehicle, w: &World<'_>, t: f32, dt: f32) {
    if !v.airborne() && on_ground(v, t) {
        return;
    }
    failsafes(v, t, w.strict && v.autopilot == Autopilot::Px4);
    let (mut hv, mut climb) = commanded(v, w, dt);
    let (vmax, emax, size) = (w.vmax, w.emax, w.size);
    if v.exhausted {
        hv = [0.0; 2];
        climb = -DESCENT_MPS;
    } else {
        let s = (hv[0] * hv[0] + hv[1] * hv[1]).sqrt();
        let k = if s > vmax { vmax / s } else { 1.0 };
        if !geofence::fence_check(v, [hv[0] * k, hv[1] * k], dt, t) {
            hv = [0.0; 2];
        }
    }
    // Horizontal motion and energy: the simulator's flight step.
    let speed = (hv[0] * hv[0] + hv[1] * hv[1]).sqrt().min(vmax);
    let theta = libm::atan2f(hv[1], hv[0]);
    if !v.exhausted {
        let f = fly(
            v.pos,
            theta,
            speed,
            dt,
            size,
            w.zones,
            w.power,
            emax - v.energy_used_j,
        );
        if f.blocked {
            v.zone_blocks += 1;
            if t - v.last_zone_text_t >= ZONE_TEXT_PERIOD_S {
                v.last_zone_text_t = t;
                v.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "restricted zone ahead: entry blocked",
                );
            }
        }
        v.distance_m += f.speed * dt;
        v.pos = f.to;
        v.track.record(t, v.pos);
        v.vel = f.vel;
        if f.exhausted {
            v.energy_used_j = emax;
            v.exhausted = true;
            v.mode = FlightMode::Land;
            v.takeoff_to = None;
            v.target = None;
            v.event(t, EventKind::BatteryExhausted);
            v.text(
                MavSeverity::MAV_SEVERITY_EMERGENCY,
                "failsafe: battery exhausted, landing",
            );
        } else {
            v.energy_used_j += f.energy_j;
        }
    } else {
        v.vel = [0.0; 2];
    }
    fly_vertical(v, climb, t, dt);
}

/// The vertical motion: the climb, the end of a takeoff, and touchdown
/// (landing modes disarm, as autopilots do).
fn fly_vertical(v: &mut Vehicle, climb: f32, t: f32, dt: f32) {
    v.alt = (v.alt + climb * dt).max(0.0);
    v.climb = climb;
    if let Some(to) = v.takeoff_to {
        if (to - v.alt).abs() < TAKEOFF_DONE_M {
            v.takeoff_to = None; // guided setpoints count from now on
            v.hold_alt = to;
        }
    }
    if v.alt > 0.0 {
        v.flew = true;
    } else if v.flew {
        v.alt = 0.0;
        v.climb = 0.0;
        v.vel = [0.0; 2];
        v.takeoff_to = None;
        if matches!(v.mode, FlightMode::Land | FlightMode::ReturnToLaunch) || v.exhausted {
            v.armed = false;
            v.text(MavSeverity::MAV_SEVERITY_INFO, "landed, disarmed");
        }
        v.ground_since_t = t;
    }
}

/// A vehicle on the ground: it stays put, and disarms itself after
/// `AUTO_DISARM_S`. Whether it stays on the ground this tick (no takeoff
/// under way, or disarmed).
fn on_ground(v: &mut Vehicle, t: f32) -> bool {
    v.vel = [0.0; 2];
    v.climb = 0.0;
    if v.armed && v.takeoff_to.is_none() && t - v.ground_since_t >= AUTO_DISARM_S {
        v.armed = false;
        v.event(t, EventKind::AutoDisarm);
        v.text(
            MavSeverity::MAV_SEVERITY_INFO,
            "auto-disarmed on the ground",
        );
    }
    if v.takeoff_to.is_none() || !v.armed {
        return true;
    }
    false
}

/// The GCS-heartbeat, offboard-loss (strict PX4) and setpoint-timeout
/// failsafes.
fn failsafes(v: &mut Vehicle, t: f32, strict_px4: bool) {
    if let Some(heard) = v.gcs_heard_t {
        let flying_mode = !matches!(v.mode, FlightMode::ReturnToLaunch | FlightMode::Land);
        if v.airborne() && !v.gcs_lost && t - heard > v.gcs_timeout_s && flying_mode {
            v.gcs_lost = true;
            v.mode = FlightMode::ReturnToLaunch;
            v.takeoff_to = None;
            v.failsafe(
                t,
                EventKind::GcsLost,
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "failsafe: GCS heartbeat lost, returning to launch",
            );
        }
    }
    let last_setpoint = v.last_setpoint_t;
    if strict_px4
        && v.mode == FlightMode::Guided
        && v.airborne()
        && t - last_setpoint > v.offboard_loss_s
    {
        v.mode = FlightMode::Hold;
        v.failsafe(
            t,
            EventKind::OffboardLost,
            MavSeverity::MAV_SEVERITY_CRITICAL,
            "Failsafe: offboard control lost, holding",
        );
    }
    if v.mode == FlightMode::Guided
        && v.target.is_some()
        && !v.target_timed_out
        && t - v.last_target_t > v.setpoint_timeout_s
    {
        v.target_timed_out = true;
        v.failsafe(
            t,
            EventKind::SetpointTimeout,
            MavSeverity::MAV_SEVERITY_WARNING,
            "failsafe: no setpoint, holding position",
        );
    }
}

/// What the flight mode asks for: the horizontal velocity and the vertical
/// rate.
fn commanded(v: &mut Vehicle, w: &World<'_>, dt: f32) -> (Vec2, f32) {
    let (vmax, strict) = (w.vmax, w.strict);
    let mut hv: Vec2 = [0.0; 2];
    let climb: f32;
    let toward_alt = |alt: f32, goal: f32| ((goal - alt) / dt).clamp(-DESCENT_MPS, CLIMB_MPS);
    match v.mode {
        FlightMode::Guided => {
            if let Some(to) = v.takeoff_to {
                climb = toward_alt(v.alt, to);
            } else {
                match v.target {
                    Some(Target::Velocity { v: vel, climb: c }) => {
                        hv = vel;
                        match c {
                            Some(c) => {
                                climb = c.clamp(-DESCENT_MPS, CLIMB_MPS);
                                v.hold_alt = v.alt + climb * dt;
                            }
                            None => climb = toward_alt(v.alt, v.hold_alt),
                        }
                    }
                    Some(Target::Position { p, alt }) => {
                        let d = [p[0] - v.pos[0], p[1] - v.pos[1]];
                        let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
                        if dist > 1e-3 {
                            let s = (dist / dt).min(vmax) / dist;
                            hv = [d[0] * s, d[1] * s];
                        }
                        if let Some(a) = alt {
                            v.hold_alt = a.max(0.5);
                        }
                        climb = toward_alt(v.alt, v.hold_alt);
                    }
                    None => climb = toward_alt(v.alt, v.hold_alt),
                }
            }
        }
        FlightMode::Manual | FlightMode::Hold => climb = toward_alt(v.alt, v.hold_alt),
        FlightMode::ReturnToLaunch => {
            let d = [v.home[0] - v.pos[0], v.home[1] - v.pos[1]];
            let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
            if dist <= HOME_RADIUS_M {
                v.mode = FlightMode::Land;
                climb = -DESCENT_MPS;
            } else {
                // Strict: straight home, as both autopilots fly it
                // (a zone in the way blocks it); lenient: on the
                // shortest path around the zones.
                let wp = if strict {
                    v.home
                } else {
                    w.nav.route(v.pos, v.home).1
                };
                let d = [wp[0] - v.pos[0], wp[1] - v.pos[1]];
                let dist = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-6);
                let s = (dist / dt).min(vmax) / dist;
                hv = [d[0] * s, d[1] * s];
                climb = toward_alt(v.alt, v.hold_alt);
            }
        }
        FlightMode::Land => climb = -DESCENT_MPS,
    }
    (hv, climb)
}
