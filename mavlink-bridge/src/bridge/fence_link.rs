//! One vehicle's geofence, from the bridge's side: upload through the
//! mission protocol, read back and compared item by item, then the
//! parameters that make the autopilot enforce it, each confirmed by the
//! PARAM_VALUE it echoes. I/O-free like the machine: [`FenceLink::handle`]
//! takes the vehicle's messages, [`FenceLink::poll`] queues what is due.
//!
//! The stages, as the MAVLink mission protocol has them
//! (`mavlink.io/en/services/mission.html`), with `mission_type =
//! MAV_MISSION_TYPE_FENCE` throughout:
//!
//! 1. **Upload**: MISSION_COUNT; the vehicle asks for each item with
//!    MISSION_REQUEST_INT (or the deprecated MISSION_REQUEST), in any
//!    order and as often as it likes, and ends with MISSION_ACK. ACCEPTED
//!    moves on; any other result is a refusal, retried from the count
//!    (MAV_MISSION_UNSUPPORTED: not retried, the vehicle has no fence).
//! 2. **Read back**: MISSION_REQUEST_LIST; the count must match, then
//!    every MISSION_ITEM_INT must be what was sent: all are asked for at
//!    once, the missing ones again at each resend; a MISSION_ACK closes the
//!    transaction. A mismatch uploads again.
//! 3. **Parameters** ([`crate::fence::params`]): PARAM_SET each, until
//!    its PARAM_VALUE echoes the value.
//!
//! Whatever stalls is sent again after a quarter of the bridge's retry
//! interval ([`FENCE_RESENDS_PER_RETRY`]); after [`FENCE_MAX_TRIES`] sends
//! without progress the fence has failed and the vehicle is not armed.

use crate::fence::{decode_param, FenceItem, FenceParam, FenceSettings};
use crate::modes::Autopilot;
use mavlink::dialects::common::*;
use serde::Serialize;
use std::time::Duration;

/// Sends of one step without progress before the fence fails.
pub const FENCE_MAX_TRIES: u32 = 20;
/// Once the vehicle has asked for an item, the upload is the vehicle's to
/// drive (it asks again for what it lost): the count goes out again only
/// after this many resend intervals without a request.
pub const UPLOAD_STALL_RETRIES: u32 = 32;
/// The fence's requests go out again this many times per retry interval of
/// the bridge's commands: a transfer is a few dozen small round trips,
/// which a lossy radio should not stretch to minutes.
pub const FENCE_RESENDS_PER_RETRY: u32 = 4;

/// Where a vehicle's fence stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FenceState {
    /// No fence asked for (`--no-fence`).
    Off,
    /// Being uploaded, read back or armed.
    Pending,
    /// Uploaded, read back identical, and enforced by the parameters.
    Verified,
    /// Refused or unanswered for good: the vehicle is not armed.
    Failed,
}

/// The fence part of a vehicle's report.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct FenceReport {
    /// Where it stands.
    pub state: FenceState,
    /// Items (vertices) uploaded.
    pub items: usize,
    /// Uploads begun (more than one: a refusal or a read-back mismatch).
    pub uploads: u32,
    /// Messages sent again for want of an answer.
    pub resends: u32,
    /// Why it failed, or the last refusal.
    pub error: Option<String>,
    /// Breaches the vehicle reported (FENCE_STATUS, else its STATUSTEXT).
    pub breaches: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    Upload,
    ReadCount,
    ReadItems,
    Param(usize),
    Done,
    Failed,
    Off,
}

/// One vehicle's fence transaction (see the module documentation).
#[derive(Clone, Debug)]
pub struct FenceLink {
    items: Vec<FenceItem>,
    settings: Option<FenceSettings>,
    params: Vec<FenceParam>,
    stage: Stage,
    /// When the current step is sent (again).
    next_send: Duration,
    /// Sends of the current step since it last progressed.
    tries: u32,
    /// Sends of the current step in all.
    sends: u32,
    report: FenceReport,
    /// The resend interval.
    retry: Duration,
    /// Read-back items received, by sequence number.
    got: Vec<bool>,
    /// The vehicle sends FENCE_STATUS (ArduPilot): its breach count is the
    /// truth, STATUSTEXTs are not counted.
    status_seen: bool,
    /// Breaches counted before its last reboot (FENCE_STATUS counts from
    /// boot).
    breach_base: u32,
}

impl FenceLink {
    /// The fence of `items` enforced with `settings` (`None`: no fence),
    /// anything unanswered sent again after `retry` /
    /// [`FENCE_RESENDS_PER_RETRY`].
    pub fn new(items: Vec<FenceItem>, settings: Option<FenceSettings>, retry: Duration) -> Self {
        let on = settings.is_some();
        FenceLink {
            report: FenceReport {
                state: if on {
                    FenceState::Pending
                } else {
                    FenceState::Off
                },
                items: if on { items.len() } else { 0 },
                uploads: 0,
                resends: 0,
                error: None,
                breaches: 0,
            },
            items,
            settings,
            retry: retry / FENCE_RESENDS_PER_RETRY,
            got: Vec::new(),
            params: Vec::new(),
            stage: if on { Stage::Upload } else { Stage::Off },
            next_send: Duration::ZERO,
            tries: 0,
            sends: 0,
            status_seen: false,
            breach_base: 0,
        }
    }

    /// The report.
    pub fn report(&self) -> &FenceReport {
        &self.report
    }

    /// No fence asked for, or it is verified: the vehicle may arm.
    pub fn ready(&self) -> bool {
        matches!(self.stage, Stage::Done | Stage::Off)
    }

    /// The fence failed for good.
    pub fn failed(&self) -> bool {
        self.stage == Stage::Failed
    }

    /// The vehicle rebooted: its breach count starts again, and the fence
    /// is uploaded again (an autopilot keeps its fence, but the bridge
    /// checks rather than trusts).
    pub fn rebooted(&mut self, now: Duration) {
        self.breach_base = self.report.breaches;
        if self.stage != Stage::Off {
            self.report.state = FenceState::Pending;
            self.enter(Stage::Upload, now);
        }
    }

    /// A new step (a step answered, or one begun again): it goes out at
    /// the next poll.
    fn enter(&mut self, stage: Stage, now: Duration) {
        self.stage = stage;
        self.tries = 0;
        self.sends = 0;
        self.next_send = now;
    }

    fn fail(&mut self, why: String) {
        self.stage = Stage::Failed;
        self.report.state = FenceState::Failed;
        self.report.error = Some(why);
    }

    /// Queues what is due at bridge time `now` for vehicle `sys` flying
    /// `autopilot`.
    pub fn poll(
        &mut self,
        now: Duration,
        sys: u8,
        autopilot: Autopilot,
        out: &mut Vec<MavMessage>,
    ) {
        if matches!(self.stage, Stage::Done | Stage::Failed | Stage::Off) || now < self.next_send {
            return;
        }
        if self.tries >= FENCE_MAX_TRIES {
            let what = match self.stage {
                Stage::Upload => "the upload (MISSION_COUNT)",
                Stage::ReadCount => "the read-back (MISSION_REQUEST_LIST)",
                Stage::ReadItems => "the read-back's items (MISSION_REQUEST_INT)",
                _ => "a fence parameter (PARAM_SET)",
            };
            self.fail(format!("{what} unanswered after {FENCE_MAX_TRIES} sends"));
            return;
        }
        if self.sends > 0 {
            self.report.resends += 1;
        }
        self.sends += 1;
        if self.stage == Stage::Upload && self.tries == 0 {
            self.report.uploads += 1;
        }
        self.tries += 1;
        self.next_send = now + self.retry;
        let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
        let target_component = crate::sitl::COMPONENT_ID;
        match self.stage {
            Stage::Upload => {
                out.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: self.items.len() as u16,
                    target_system: sys,
                    target_component,
                    mission_type: fence,
                    opaque_id: 0,
                }));
            }
            Stage::ReadCount => {
                out.push(MavMessage::MISSION_REQUEST_LIST(
                    MISSION_REQUEST_LIST_DATA {
                        target_system: sys,
                        target_component,
                        mission_type: fence,
                    },
                ));
            }
            Stage::ReadItems => {
                // Every item still missing at once: one round trip per
                // resend, not one per item.
                for (seq, _) in self.got.iter().enumerate().filter(|(_, &g)| !g) {
                    out.push(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                        seq: seq as u16,
                        target_system: sys,
                        target_component,
                        mission_type: fence,
                    }));
                }
            }
            Stage::Param(k) => {
                let p = self.params_for(autopilot)[k];
                out.push(MavMessage::PARAM_SET(PARAM_SET_DATA {
                    param_value: p.wire_value(autopilot),
                    target_system: sys,
                    target_component,
                    param_id: p.id.into(),
                    param_type: p.ty,
                }));
            }
            Stage::Done | Stage::Failed | Stage::Off => {}
        }
    }

    fn params_for(&mut self, autopilot: Autopilot) -> &[FenceParam] {
        if self.params.is_empty() {
            if let Some(s) = self.settings {
                self.params = crate::fence::params(autopilot, s.action);
            }
        }
        &self.params
    }

    /// Reads one message of vehicle `sys` (flying `autopilot`) at bridge
    /// time `now`; replies (items asked for, the read-back's closing ACK)
    /// go to `out`. Returns whether the message was part of the fence's
    /// traffic.
    pub fn handle(
        &mut self,
        msg: &MavMessage,
        now: Duration,
        sys: u8,
        autopilot: Option<Autopilot>,
        out: &mut Vec<MavMessage>,
    ) -> bool {
        let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
        match msg {
            MavMessage::FENCE_STATUS(s) => {
                self.status_seen = true;
                self.report.breaches = self
                    .report
                    .breaches
                    .max(self.breach_base + u32::from(s.breach_count));
                true
            }
            MavMessage::STATUSTEXT(t) if !self.status_seen => {
                let text = t.text.to_str().unwrap_or("").to_ascii_lowercase();
                if is_breach_text(&text) {
                    self.report.breaches += 1;
                }
                false // the machine logs it as every STATUSTEXT
            }
            #[allow(deprecated)]
            MavMessage::MISSION_REQUEST(r) if r.mission_type == fence => {
                self.send_item(r.seq, now, sys, out);
                true
            }
            MavMessage::MISSION_REQUEST_INT(r) if r.mission_type == fence => {
                self.send_item(r.seq, now, sys, out);
                true
            }
            MavMessage::MISSION_ACK(a) if a.mission_type == fence => {
                if self.stage == Stage::Upload {
                    use MavMissionResult::*;
                    match a.mavtype {
                        MAV_MISSION_ACCEPTED => self.enter(Stage::ReadCount, now),
                        // What no retry changes: no fence support, no room,
                        // an item it will not take.
                        r @ (MAV_MISSION_UNSUPPORTED
                        | MAV_MISSION_NO_SPACE
                        | MAV_MISSION_UNSUPPORTED_FRAME
                        | MAV_MISSION_INVALID
                        | MAV_MISSION_INVALID_PARAM1
                        | MAV_MISSION_INVALID_PARAM2
                        | MAV_MISSION_INVALID_PARAM3
                        | MAV_MISSION_INVALID_PARAM4
                        | MAV_MISSION_INVALID_PARAM5_X
                        | MAV_MISSION_INVALID_PARAM6_Y
                        | MAV_MISSION_INVALID_PARAM7) => {
                            self.fail(format!("upload refused: MISSION_ACK {r:?}"))
                        }
                        r => {
                            let why = format!("upload refused: MISSION_ACK {r:?}");
                            self.report.error = Some(why.clone());
                            if self.report.uploads >= FENCE_MAX_TRIES {
                                self.fail(why);
                            } else {
                                self.enter(Stage::Upload, now);
                            }
                        }
                    }
                }
                true
            }
            MavMessage::MISSION_COUNT(c) if c.mission_type == fence => {
                if self.stage == Stage::ReadCount {
                    if usize::from(c.count) == self.items.len() {
                        if self.items.is_empty() {
                            self.close_read_back(now, sys, out);
                        } else {
                            self.got = vec![false; self.items.len()];
                            self.enter(Stage::ReadItems, now);
                        }
                    } else {
                        self.report.error = Some(format!(
                            "read back {} items, {} sent",
                            c.count,
                            self.items.len()
                        ));
                        self.enter(Stage::Upload, now);
                    }
                }
                true
            }
            MavMessage::MISSION_ITEM_INT(m) if m.mission_type == fence => {
                let k = usize::from(m.seq);
                if self.stage == Stage::ReadItems && k < self.got.len() {
                    let got = FenceItem::of_mission_item(m).ok();
                    if got.is_some() && got == self.items.get(k).copied() {
                        if !self.got[k] {
                            self.got[k] = true;
                            self.tries = 0; // progress
                        }
                        if self.got.iter().all(|&g| g) {
                            self.close_read_back(now, sys, out);
                        }
                    } else {
                        self.report.error = Some(format!(
                            "read-back item {} differs from the one sent",
                            m.seq
                        ));
                        self.enter(Stage::Upload, now);
                    }
                }
                true
            }
            MavMessage::PARAM_VALUE(v) => {
                let Stage::Param(k) = self.stage else {
                    return false;
                };
                let Some(ap) = autopilot else {
                    return false;
                };
                let p = self.params_for(ap)[k];
                let id = v.param_id.to_str().unwrap_or("");
                if id.trim_end_matches('\0') != p.id {
                    return false;
                }
                if decode_param(ap, p.ty, v.param_value) == p.value {
                    let next = k + 1;
                    if next == self.params.len() {
                        self.stage = Stage::Done;
                        self.report.state = FenceState::Verified;
                        self.report.error = None;
                    } else {
                        self.enter(Stage::Param(next), now);
                    }
                }
                true
            }
            _ => false,
        }
    }

    fn close_read_back(&mut self, now: Duration, sys: u8, out: &mut Vec<MavMessage>) {
        out.push(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: sys,
            target_component: crate::sitl::COMPONENT_ID,
            mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
            opaque_id: 0,
        }));
        self.enter(Stage::Param(0), now);
    }

    fn send_item(&mut self, seq: u16, now: Duration, sys: u8, out: &mut Vec<MavMessage>) {
        if self.stage != Stage::Upload {
            return;
        }
        if let Some(it) = self.items.get(usize::from(seq)) {
            out.push(MavMessage::MISSION_ITEM_INT(it.to_mission_item(seq, sys)));
            // The vehicle drives the upload and is answering: the count
            // goes out again only if it falls silent.
            self.next_send = now + self.retry * UPLOAD_STALL_RETRIES;
            self.tries = 0;
        }
    }
}

/// Whether a (lower-cased) STATUSTEXT announces a fence breach: ArduCopter
/// "Fence Breached", PX4 "Geofence violation" / "geofence breached".
pub fn is_breach_text(lower: &str) -> bool {
    lower.contains("fence") && (lower.contains("breach") || lower.contains("violat"))
}
