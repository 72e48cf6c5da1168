//! The mission's geofence as both autopilots take it: the area as an
//! inclusion polygon and each restricted zone as an exclusion polygon,
//! uploaded through the MAVLink mission protocol with
//! `mission_type = MAV_MISSION_TYPE_FENCE`, one MISSION_ITEM_INT per
//! vertex (`MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION` /
//! `_EXCLUSION`, `param1` the polygon's vertex count, `x`/`y` latitude and
//! longitude in degrees·10⁷, `MAV_FRAME_GLOBAL`), and the parameters that
//! arm it on each autopilot:
//!
//! - **ArduCopter** (`AC_Fence`): `FENCE_TYPE` = 4 (polygon),
//!   `FENCE_ACTION` (0 report only, 1 RTL or land, 4 brake or land) and
//!   `FENCE_ENABLE` = 1, set last;
//! - **PX4** (`geofence_params.c`): `GF_ACTION` (1 warning, 2 hold mode,
//!   3 return mode); PX4 checks an uploaded fence whenever the action is
//!   not 0.
//!
//! Shared by the bridge (which uploads, reads back and arms it) and the
//! SITL (which accepts, validates and enforces it), so the two cannot
//! disagree on the encoding. Geometry: [`Polygon::contains`] (even-odd
//! ray casting) in the mission frame, through the mission's [`Anchor`].

use crate::geo::Anchor;
use crate::modes::Autopilot;
use mavlink::dialects::common::*;
use serde::Serialize;
use swarmpilot_runtime::Vec2;
use swarmpilot_sim::Scenario;

/// How far the exclusion polygons lie outside each zone by default (m):
/// the zone's own edge, plus the rounding of the mission items (10⁻⁷° of
/// latitude and longitude, about 1 cm) with room to spare. An autopilot
/// that checks its fence ahead of the vehicle (PX4's GF_PREDICT, and the
/// SITL) then stops it just short of the zone; give a wider margin for one
/// that notices a breach only once across. The runtime's separation filter keeps setpoints 0.5 m off the
/// zones (`swarmpilot_runtime::safety`), so a filtered policy meets the
/// fence only when its view of a vehicle is that far behind the vehicle.
pub const DEFAULT_FENCE_MARGIN_M: f32 = 0.05;
/// How far the inclusion polygon lies outside the area (m): a real
/// vehicle has no wall at the area's edge, and one that drifts a little
/// past it is no danger; the SITL's world ends at the edge.
pub const AREA_FENCE_MARGIN_M: f32 = 2.0;
/// Most vertices a fence may have (the SITL refuses a larger upload with
/// MAV_MISSION_NO_SPACE, as an autopilot out of fence storage does;
/// ArduCopter's default storage holds far more than a scenario needs).
pub const MAX_FENCE_ITEMS: usize = 256;

/// What the autopilot does when the fence is breached.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum FenceAction {
    /// Stop where it is: PX4 Hold mode (`GF_ACTION` 2), ArduCopter Brake
    /// (`FENCE_ACTION` 4).
    #[default]
    Hold,
    /// Return to launch: PX4 Return mode (`GF_ACTION` 3), ArduCopter RTL
    /// (`FENCE_ACTION` 1).
    Rtl,
    /// Report the breach only: PX4 warning (`GF_ACTION` 1), ArduCopter
    /// report only (`FENCE_ACTION` 0).
    Report,
}

impl FenceAction {
    /// ArduCopter's `FENCE_ACTION` for this action.
    pub fn ardupilot(self) -> f32 {
        match self {
            FenceAction::Hold => 4.0,
            FenceAction::Rtl => 1.0,
            FenceAction::Report => 0.0,
        }
    }

    /// PX4's `GF_ACTION` for this action.
    pub fn px4(self) -> i32 {
        match self {
            FenceAction::Hold => 2,
            FenceAction::Rtl => 3,
            FenceAction::Report => 1,
        }
    }

    /// The action an ArduCopter `FENCE_ACTION` value means (`None`: one
    /// this imitation does not fly: always land, SmartRTL, guided).
    pub fn of_ardupilot(v: f32) -> Option<Self> {
        match v as i32 {
            0 => Some(FenceAction::Report),
            1 => Some(FenceAction::Rtl),
            4 => Some(FenceAction::Hold),
            _ => None,
        }
    }

    /// The action a PX4 `GF_ACTION` value means (`None` for 0, no action,
    /// and for terminate and land, which this imitation does not fly).
    pub fn of_px4(v: i32) -> Option<Self> {
        match v {
            1 => Some(FenceAction::Report),
            2 => Some(FenceAction::Hold),
            3 => Some(FenceAction::Rtl),
            _ => None,
        }
    }
}

/// How the bridge fences the vehicles in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FenceSettings {
    /// What the autopilot does at a breach.
    pub action: FenceAction,
    /// How far the polygons lie outside the area and around the zones (m).
    pub margin_m: f32,
}

impl Default for FenceSettings {
    fn default() -> Self {
        FenceSettings {
            action: FenceAction::Hold,
            margin_m: DEFAULT_FENCE_MARGIN_M,
        }
    }
}

/// One polygon of the fence, in the mission frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Polygon {
    /// Inclusion (the vehicle must stay inside) or exclusion (outside).
    pub inclusion: bool,
    /// Its vertices, in order (m).
    pub vertices: Vec<Vec2>,
}

impl Polygon {
    /// Whether `p` is inside (even-odd rule; a point on an edge may fall
    /// either side).
    pub fn contains(&self, p: Vec2) -> bool {
        let v = &self.vertices;
        let mut inside = false;
        let mut j = v.len().wrapping_sub(1);
        for i in 0..v.len() {
            let (a, b) = (v[i], v[j]);
            if (a[1] > p[1]) != (b[1] > p[1]) {
                let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
                if p[0] < x {
                    inside = !inside;
                }
            }
            j = i;
        }
        inside
    }
}

/// Whether position `p` breaches `fence`: outside an inclusion polygon or
/// inside an exclusion one.
pub fn breaches(fence: &[Polygon], p: Vec2) -> bool {
    fence.iter().any(|poly| poly.contains(p) != poly.inclusion)
}

/// The fence of scenario `sc`: the area grown by [`AREA_FENCE_MARGIN_M`]
/// as the inclusion polygon, then each restricted zone grown by
/// `margin_m` as an exclusion polygon (counter-clockwise from the
/// south-west corner).
pub fn of_scenario(sc: &Scenario, margin_m: f32) -> Vec<Polygon> {
    let s = sc.world.size_m;
    let rect = |x0: f32, y0: f32, x1: f32, y1: f32, inclusion| Polygon {
        inclusion,
        vertices: vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]],
    };
    let a = AREA_FENCE_MARGIN_M;
    let m = margin_m;
    let mut out = vec![rect(-a, -a, s + a, s + a, true)];
    for z in sc.zone_rects() {
        out.push(rect(z.x0 - m, z.y0 - m, z.x1 + m, z.y1 + m, false));
    }
    out
}

/// One vertex of the fence as the mission protocol carries it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct FenceItem {
    /// Inclusion or exclusion vertex.
    pub inclusion: bool,
    /// Vertices of its polygon (`param1`).
    pub vertex_count: u16,
    /// Latitude (degrees·10⁷).
    pub lat_e7: i32,
    /// Longitude (degrees·10⁷).
    pub lon_e7: i32,
}

impl FenceItem {
    /// The mission command of this vertex.
    pub fn command(&self) -> MavCmd {
        if self.inclusion {
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
        } else {
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        }
    }

    /// This vertex as MISSION_ITEM_INT number `seq` for system
    /// `target_system`.
    pub fn to_mission_item(&self, seq: u16, target_system: u8) -> MISSION_ITEM_INT_DATA {
        MISSION_ITEM_INT_DATA {
            param1: f32::from(self.vertex_count),
            param2: 0.0, // inclusion group: one group
            param3: 0.0,
            param4: 0.0,
            x: self.lat_e7,
            y: self.lon_e7,
            z: 0.0,
            seq,
            command: self.command(),
            target_system,
            target_component: crate::sitl::COMPONENT_ID,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            current: 0,
            autocontinue: 0,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
        }
    }

    /// The vertex a MISSION_ITEM_INT carries, or why it is not a fence
    /// vertex (the MAV_MISSION_RESULT an autopilot answers).
    #[allow(deprecated)] // older ground stations still send the *_INT frames
    pub fn of_mission_item(m: &MISSION_ITEM_INT_DATA) -> Result<Self, MavMissionResult> {
        use MavCmd::*;
        let inclusion = match m.command {
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION => true,
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => false,
            _ => return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED),
        };
        let global = matches!(
            m.frame,
            MavFrame::MAV_FRAME_GLOBAL
                | MavFrame::MAV_FRAME_GLOBAL_INT
                | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        );
        if !global {
            return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
        }
        let n = m.param1;
        if !(n.is_finite() && n.fract() == 0.0 && (3.0..=MAX_FENCE_ITEMS as f32).contains(&n)) {
            return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM1);
        }
        if m.x.unsigned_abs() > 900_000_000 {
            return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
        }
        if m.y.unsigned_abs() > 1_800_000_000 {
            return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y);
        }
        Ok(FenceItem {
            inclusion,
            vertex_count: n as u16,
            lat_e7: m.x,
            lon_e7: m.y,
        })
    }
}

/// The items of `fence`, placed on Earth by `anchor`.
pub fn to_items(fence: &[Polygon], anchor: &Anchor) -> Vec<FenceItem> {
    let mut out = Vec::new();
    for poly in fence {
        for &v in &poly.vertices {
            let (lat, lon) = anchor.geodetic_of_mission(v);
            out.push(FenceItem {
                inclusion: poly.inclusion,
                vertex_count: poly.vertices.len() as u16,
                lat_e7: (lat * 1e7).round() as i32,
                lon_e7: (lon * 1e7).round() as i32,
            });
        }
    }
    out
}

/// The polygons a list of items describes, in the mission frame of
/// `anchor`; an error (the MAV_MISSION_RESULT an autopilot answers) if
/// they do not form whole polygons: each run of one kind of vertex must
/// be as long as its `param1` says.
pub fn of_items(items: &[FenceItem], anchor: &Anchor) -> Result<Vec<Polygon>, MavMissionResult> {
    let mut out = Vec::new();
    let mut k = 0;
    while k < items.len() {
        let first = items[k];
        let n = usize::from(first.vertex_count);
        let run = items
            .get(k..k + n)
            .ok_or(MavMissionResult::MAV_MISSION_INVALID_PARAM1)?;
        if run
            .iter()
            .any(|it| it.inclusion != first.inclusion || it.vertex_count != first.vertex_count)
        {
            return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM1);
        }
        out.push(Polygon {
            inclusion: first.inclusion,
            vertices: run
                .iter()
                .map(|it| {
                    anchor.mission_of_geodetic(
                        f64::from(it.lat_e7) * 1e-7,
                        f64::from(it.lon_e7) * 1e-7,
                    )
                })
                .collect(),
        });
        k += n;
    }
    Ok(out)
}

/// One parameter that arms the fence: its id, the value, its type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FenceParam {
    /// Parameter id.
    pub id: &'static str,
    /// Its value.
    pub value: f32,
    /// Its MAVLink type.
    pub ty: MavParamType,
}

impl FenceParam {
    /// `param_value` as this autopilot carries it in PARAM_SET and
    /// PARAM_VALUE: ArduPilot casts every value to a float; PX4 copies an
    /// integer's bytes into the float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
    pub fn wire_value(&self, autopilot: Autopilot) -> f32 {
        encode_param(autopilot, self.ty, self.value)
    }
}

/// A parameter's value as `autopilot` carries it on the wire (see
/// [`FenceParam::wire_value`]).
pub fn encode_param(autopilot: Autopilot, ty: MavParamType, value: f32) -> f32 {
    match (autopilot, ty) {
        (Autopilot::Px4, MavParamType::MAV_PARAM_TYPE_INT32) => f32::from_bits(value as i32 as u32),
        _ => value,
    }
}

/// The value of a parameter `autopilot` sent as `wire` (the inverse of
/// [`encode_param`]).
pub fn decode_param(autopilot: Autopilot, ty: MavParamType, wire: f32) -> f32 {
    match (autopilot, ty) {
        (Autopilot::Px4, MavParamType::MAV_PARAM_TYPE_INT32) => wire.to_bits() as i32 as f32,
        _ => wire,
    }
}

/// The parameters that enforce the fence with `action` on `autopilot`, in
/// the order they are set (ArduCopter: enabled last, once the type and
/// action are in place).
pub fn params(autopilot: Autopilot, action: FenceAction) -> Vec<FenceParam> {
    use MavParamType::*;
    match autopilot {
        Autopilot::Ardupilot => vec![
            FenceParam {
                id: "FENCE_TYPE",
                value: 4.0,
                ty: MAV_PARAM_TYPE_INT8,
            },
            FenceParam {
                id: "FENCE_ACTION",
                value: action.ardupilot(),
                ty: MAV_PARAM_TYPE_INT8,
            },
            FenceParam {
                id: "FENCE_ENABLE",
                value: 1.0,
                ty: MAV_PARAM_TYPE_INT8,
            },
        ],
        Autopilot::Px4 => vec![FenceParam {
            id: "GF_ACTION",
            value: action.px4() as f32,
            ty: MAV_PARAM_TYPE_INT32,
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scenarios_fence_round_trips_through_the_mission_items() {
        let sc = Scenario::load("8x20").unwrap();
        let anchor = Anchor {
            rotation_deg: 30.0,
            ..Anchor::default()
        };
        let fence = of_scenario(&sc, 0.25);
        assert_eq!(fence.len(), 1 + sc.zones.len());
        let items = to_items(&fence, &anchor);
        assert_eq!(items.len(), 4 * fence.len());
        let wire: Vec<FenceItem> = items
            .iter()
            .enumerate()
            .map(|(k, it)| FenceItem::of_mission_item(&it.to_mission_item(k as u16, 1)).unwrap())
            .collect();
        assert_eq!(wire, items);
        let back = of_items(&wire, &anchor).unwrap();
        for (a, b) in fence.iter().zip(&back) {
            assert_eq!(a.inclusion, b.inclusion);
            for (p, q) in a.vertices.iter().zip(&b.vertices) {
                // 1e-7 degrees is about 1 cm.
                assert!(
                    (p[0] - q[0]).abs() < 0.02 && (p[1] - q[1]).abs() < 0.02,
                    "{p:?} {q:?}"
                );
            }
        }
        // Inside the area and clear of the zones: no breach; in a zone or
        // outside the area: a breach.
        let z = sc.zone_rects()[0];
        let centre = [(z.x0 + z.x1) / 2.0, (z.y0 + z.y1) / 2.0];
        assert!(breaches(&back, centre));
        assert!(
            breaches(&back, [z.x0 - 0.1, centre[1]]),
            "within the margin"
        );
        assert!(!breaches(&back, [z.x0 - 0.5, centre[1]]));
        assert!(!breaches(&back, [-1.0, 1.0]), "within the area's margin");
        assert!(breaches(&back, [-3.0, 1.0]));
        assert!(!breaches(&back, [0.0, 0.0]), "the area's corner is inside");
    }

    #[test]
    fn items_that_do_not_form_polygons_are_refused() {
        let anchor = Anchor::default();
        let v = |inclusion, n| FenceItem {
            inclusion,
            vertex_count: n,
            lat_e7: 473_977_420,
            lon_e7: 85_455_940,
        };
        assert!(of_items(&[v(true, 3), v(true, 3)], &anchor).is_err());
        assert!(of_items(&[v(true, 3), v(true, 3), v(false, 3)], &anchor).is_err());
        assert!(of_items(&[v(true, 3), v(true, 3), v(true, 3)], &anchor).is_ok());
        let mut m = v(true, 3).to_mission_item(0, 1);
        m.param1 = 2.0;
        assert_eq!(
            FenceItem::of_mission_item(&m),
            Err(MavMissionResult::MAV_MISSION_INVALID_PARAM1)
        );
        m.param1 = 3.0;
        m.frame = MavFrame::MAV_FRAME_LOCAL_NED;
        assert_eq!(
            FenceItem::of_mission_item(&m),
            Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME)
        );
        m.frame = MavFrame::MAV_FRAME_GLOBAL;
        m.command = MavCmd::MAV_CMD_NAV_WAYPOINT;
        assert_eq!(
            FenceItem::of_mission_item(&m),
            Err(MavMissionResult::MAV_MISSION_UNSUPPORTED)
        );
    }

    #[test]
    fn px4_integers_travel_bytewise_and_ardupilots_as_floats() {
        use MavParamType::*;
        let w = encode_param(Autopilot::Px4, MAV_PARAM_TYPE_INT32, 2.0);
        assert_eq!(w.to_bits(), 2);
        assert_eq!(decode_param(Autopilot::Px4, MAV_PARAM_TYPE_INT32, w), 2.0);
        assert_eq!(
            encode_param(Autopilot::Ardupilot, MAV_PARAM_TYPE_INT8, 4.0),
            4.0
        );
        for ap in [Autopilot::Ardupilot, Autopilot::Px4] {
            for a in [FenceAction::Hold, FenceAction::Rtl, FenceAction::Report] {
                let last = *params(ap, a).last().unwrap();
                let back = match ap {
                    Autopilot::Ardupilot => FenceAction::of_ardupilot(params(ap, a)[1].value),
                    Autopilot::Px4 => FenceAction::of_px4(last.value as i32),
                };
                assert_eq!(back, Some(a));
            }
        }
    }
}
