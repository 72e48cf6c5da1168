//! The geofence as the vehicles keep it: the mission protocol for
//! `MAV_MISSION_TYPE_FENCE` (upload, download, clear), its validation,
//! and the breach check of each step. See the module documentation,
//! "Geofence", for what is imitated.

use super::vehicle::Upload;
use super::*;

/// An upload asks again for the item it waits for after this long (s of
/// simulated time), ...
pub const UPLOAD_ASK_AGAIN_S: f32 = 0.5;
/// ... and gives up (MISSION_ACK OPERATION_CANCELLED) after this many asks
/// without an answer.
pub const UPLOAD_MAX_ASKS: u32 = 8;
/// Points along a step at which the fence is checked.
pub const FENCE_CHECK_POINTS: usize = 8;
/// FENCE_STATUS period while ArduCopter enforces a fence (s).
pub const FENCE_STATUS_PERIOD_S: f32 = 1.0;

impl Sitl {
    /// The mission-protocol messages: `Some` if `msg` was one, for vehicle
    /// `i` (addressed to it) or for another system.
    pub(super) fn mission_message(&mut self, i: usize, msg: &MavMessage) -> Option<Handled> {
        let sys = self.vehicles[i].sys;
        let for_us = |ts: u8, tc: u8| (ts == 0 || ts == sys) && (tc == 0 || tc == COMPONENT_ID);
        let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
        let t = self.t;
        match msg {
            MavMessage::MISSION_COUNT(c) => {
                if !for_us(c.target_system, c.target_component) {
                    return Some(Handled::Foreign);
                }
                if c.mission_type != fence {
                    self.mission_ack(i, c.mission_type, MavMissionResult::MAV_MISSION_UNSUPPORTED);
                } else if usize::from(c.count) > crate::fence::MAX_FENCE_ITEMS {
                    self.mission_ack(i, fence, MavMissionResult::MAV_MISSION_NO_SPACE);
                } else if c.count == 0 {
                    self.store_fence(i, Vec::new());
                    self.mission_ack(i, fence, MavMissionResult::MAV_MISSION_ACCEPTED);
                } else {
                    // A new count starts the upload again, as both do.
                    self.vehicles[i].upload = Some(Upload {
                        items: Vec::with_capacity(usize::from(c.count)),
                        count: c.count,
                        asked_t: t,
                        asks: 1,
                    });
                    self.request_item(i, 0);
                }
                Some(Handled::Acted)
            }
            MavMessage::MISSION_ITEM_INT(m) => {
                if !for_us(m.target_system, m.target_component) {
                    return Some(Handled::Foreign);
                }
                if m.mission_type != fence {
                    return Some(Handled::Unhandled);
                }
                let Some(up) = self.vehicles[i].upload.as_mut() else {
                    return Some(Handled::Unhandled); // no upload: ignored
                };
                let next = up.items.len() as u16;
                if m.seq != next {
                    // A repeat of an item it has, or one ahead: ask for the
                    // one it needs.
                    self.request_item(i, next);
                    return Some(Handled::Acted);
                }
                match FenceItem::of_mission_item(m) {
                    Err(r) => {
                        self.vehicles[i].upload = None;
                        self.mission_ack(i, fence, r);
                    }
                    Ok(item) => {
                        let up = self.vehicles[i].upload.as_mut().expect("checked above");
                        up.items.push(item);
                        up.asked_t = t;
                        up.asks = 1;
                        if up.items.len() < usize::from(up.count) {
                            let next = up.items.len() as u16;
                            self.request_item(i, next);
                        } else {
                            let items = self.vehicles[i].upload.take().expect("checked").items;
                            match crate::fence::of_items(&items, &self.cfg.anchor) {
                                Ok(_) => {
                                    self.store_fence(i, items);
                                    self.mission_ack(
                                        i,
                                        fence,
                                        MavMissionResult::MAV_MISSION_ACCEPTED,
                                    );
                                }
                                Err(r) => self.mission_ack(i, fence, r),
                            }
                        }
                    }
                }
                Some(Handled::Acted)
            }
            MavMessage::MISSION_REQUEST_LIST(r) => {
                if !for_us(r.target_system, r.target_component) {
                    return Some(Handled::Foreign);
                }
                if r.mission_type != fence {
                    return Some(Handled::Unhandled);
                }
                let count = self.vehicles[i].fence_items.len() as u16;
                let target = self.gcs_target();
                self.vehicles[i]
                    .outbox
                    .push(Out::Msg(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                        count,
                        target_system: target,
                        target_component: 0,
                        mission_type: fence,
                        opaque_id: 0,
                    })));
                Some(Handled::Acted)
            }
            MavMessage::MISSION_REQUEST_INT(r) => {
                if !for_us(r.target_system, r.target_component) {
                    return Some(Handled::Foreign);
                }
                if r.mission_type != fence {
                    return Some(Handled::Unhandled);
                }
                let target = self.gcs_target();
                let v = &mut self.vehicles[i];
                match v.fence_items.get(usize::from(r.seq)) {
                    Some(it) => {
                        let mut m = it.to_mission_item(r.seq, target);
                        m.target_component = 0;
                        v.outbox.push(Out::Msg(MavMessage::MISSION_ITEM_INT(m)));
                    }
                    None => {
                        self.mission_ack(i, fence, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)
                    }
                }
                Some(Handled::Acted)
            }
            MavMessage::MISSION_CLEAR_ALL(c) => {
                if !for_us(c.target_system, c.target_component) {
                    return Some(Handled::Foreign);
                }
                let all = c.mission_type == MavMissionType::MAV_MISSION_TYPE_ALL;
                if c.mission_type == fence || all {
                    self.vehicles[i].upload = None;
                    self.store_fence(i, Vec::new());
                    self.mission_ack(i, c.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED);
                } else {
                    self.mission_ack(i, c.mission_type, MavMissionResult::MAV_MISSION_UNSUPPORTED);
                }
                Some(Handled::Acted)
            }
            MavMessage::MISSION_ACK(a) => {
                if !for_us(a.target_system, a.target_component) {
                    return Some(Handled::Foreign);
                }
                // A ground station's ACK ends a download (nothing to do) or
                // cancels an upload.
                if a.mission_type == fence && self.vehicles[i].upload.is_some() {
                    self.vehicles[i].upload = None;
                }
                Some(Handled::Acted)
            }
            _ => None,
        }
    }

    /// The system id replies of the mission protocol go to (the ground
    /// station the vehicles answer: 0, broadcast, on a point-to-point link).
    fn gcs_target(&self) -> u8 {
        0
    }

    fn store_fence(&mut self, i: usize, items: Vec<FenceItem>) {
        let polys = crate::fence::of_items(&items, &self.cfg.anchor).unwrap_or_default();
        let v = &mut self.vehicles[i];
        v.fence_items = items;
        v.fence = polys;
        v.in_breach = false;
    }

    fn request_item(&mut self, i: usize, seq: u16) {
        self.vehicles[i]
            .outbox
            .push(Out::Msg(MavMessage::MISSION_REQUEST_INT(
                MISSION_REQUEST_INT_DATA {
                    seq,
                    target_system: 0,
                    target_component: 0,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
                },
            )));
    }

    pub(super) fn mission_ack(&mut self, i: usize, ty: MavMissionType, r: MavMissionResult) {
        self.vehicles[i]
            .outbox
            .push(Out::Msg(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: 0,
                target_component: 0,
                mavtype: r,
                mission_type: ty,
                opaque_id: 0,
            })));
    }

    /// Uploads waiting for an item: asked again, or given up.
    pub(super) fn upload_timeouts(&mut self) {
        let t = self.t;
        for i in 0..self.vehicles.len() {
            let Some(up) = self.vehicles[i].upload.as_mut() else {
                continue;
            };
            if t - up.asked_t < UPLOAD_ASK_AGAIN_S {
                continue;
            }
            if up.asks >= UPLOAD_MAX_ASKS {
                self.vehicles[i].upload = None;
                self.mission_ack(
                    i,
                    MavMissionType::MAV_MISSION_TYPE_FENCE,
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                );
                continue;
            }
            up.asks += 1;
            up.asked_t = t;
            let next = up.items.len() as u16;
            self.request_item(i, next);
        }
    }

    /// FENCE_STATUS of vehicle `i` (ArduCopter sends it while a fence is
    /// enabled, and at once at a breach).
    pub(super) fn fence_status(&self, i: usize) -> MavMessage {
        let v = &self.vehicles[i];
        MavMessage::FENCE_STATUS(FENCE_STATUS_DATA {
            breach_time: v.time_boot_ms(self.t),
            breach_count: v.fence_breaches.min(u32::from(u16::MAX)) as u16,
            breach_status: u8::from(v.in_breach),
            breach_type: if v.fence_breaches > 0 {
                FenceBreach::FENCE_BREACH_BOUNDARY
            } else {
                FenceBreach::FENCE_BREACH_NONE
            },
            breach_mitigation: FenceMitigate::FENCE_MITIGATE_UNKNOWN,
        })
    }
}

/// What the fence makes of a move of vehicle `v` from its position by
/// `hv` over `dt` at time `t`: `true` if the move may be made. A move that
/// would cross the fence (out of an inclusion polygon, into an exclusion
/// one) in guided flight is a breach: announced (STATUSTEXT, and
/// ArduCopter's FENCE_STATUS), counted, and answered with the action of the
/// vehicle's parameters (hold or RTL: the move is not made; report only:
/// it is, once per entry).
pub(super) fn fence_check(v: &mut Vehicle, hv: Vec2, dt: f32, t: f32) -> bool {
    if !v.fence_enforced() || v.mode != FlightMode::Guided || v.takeoff_to.is_some() {
        v.in_breach = false;
        return true;
    }
    // Along the whole step, not only where it ends: a step that cuts a
    // zone's corner crosses the fence too.
    let breach = (1..=FENCE_CHECK_POINTS).any(|k| {
        let f = k as f32 / FENCE_CHECK_POINTS as f32 * dt;
        breaches(&v.fence, [v.pos[0] + hv[0] * f, v.pos[1] + hv[1] * f])
    });
    let rising = breach && !v.in_breach;
    v.in_breach = breach;
    if !breach {
        return true;
    }
    let action = v.fence_action().unwrap_or(FenceAction::Hold);
    if rising || action != FenceAction::Report {
        v.fence_breaches += 1;
        v.fence_breaches_total += 1;
        v.event(t, EventKind::FenceBreach);
        let (severity, text) = match (v.autopilot, action) {
            (Autopilot::Ardupilot, _) => (MavSeverity::MAV_SEVERITY_NOTICE, "Fence Breached"),
            (Autopilot::Px4, FenceAction::Hold) => (
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Geofence violation: holding position",
            ),
            (Autopilot::Px4, FenceAction::Rtl) => (
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Geofence violation: returning to launch",
            ),
            (Autopilot::Px4, FenceAction::Report) => {
                (MavSeverity::MAV_SEVERITY_CRITICAL, "Geofence violation")
            }
        };
        v.text(severity, text);
        if v.autopilot == Autopilot::Ardupilot {
            v.next_fence_status_t = t; // FENCE_STATUS at once
        }
    }
    match action {
        FenceAction::Report => true,
        FenceAction::Hold => {
            v.mode = FlightMode::Hold;
            v.braking = v.autopilot == Autopilot::Ardupilot;
            v.target = None;
            v.hold_alt = v.alt;
            false
        }
        FenceAction::Rtl => {
            v.mode = FlightMode::ReturnToLaunch;
            v.target = None;
            v.hold_alt = v.alt;
            false
        }
    }
}
