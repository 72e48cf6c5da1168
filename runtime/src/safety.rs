//! The safety filter between the policy and the setpoint: it does not trust
//! the policy.
//!
//! A UAV's wanted velocity is kept if, flown for the next control interval
//! (the horizon `H`), it keeps the UAV at least `min_separation_m` from
//! every other UAV (each assumed to keep its own last known velocity), out
//! of every restricted zone (inflated by `zone_margin_m`) and inside the
//! area. Otherwise the filter flies the safe candidate nearest to the wanted
//! velocity, among [`HEADINGS`] headings at [`SPEEDS`] fractions of `v_max`
//! and hovering: a sampled velocity obstacle. When no candidate is safe
//! (two UAVs already too close, say) it flies the one that keeps the most
//! distance. Bounded work: `1 + HEADINGS·SPEEDS.len() + 1` candidates, each
//! checked against the UAVs and zones given, no allocation, `no_std`.
//!
//! The pair test is exact for straight flight: the closest approach of two
//! constant velocities over `[0, H]`. The zone test is the segment the UAV
//! flies (the rule the simulator enforces, `Rect::hits_segment`). A UAV
//! already closer than the separation to another may only fly apart
//! (its distance must not shrink).

use crate::geom::{Rect, Vec2};

/// Headings tried when the wanted velocity is not safe (evenly spaced,
/// starting east).
pub const HEADINGS: usize = 16;
/// Speed fractions of `v_max` tried at each heading.
pub const SPEEDS: [f32; 3] = [1.0, 0.6, 0.3];

/// The filter's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyConfig {
    /// Smallest distance kept between two UAVs (m). The simulator counts a
    /// collision below `collision_distance_m` (2 m).
    pub min_separation_m: f32,
    /// Look-ahead: the control interval (s).
    pub horizon_s: f32,
    /// Side `L` of the area `[0, L]²` (m).
    pub area_m: f32,
    /// Margin kept around every restricted zone (m).
    pub zone_margin_m: f32,
    /// Top speed (m/s).
    pub v_max_mps: f32,
}

/// Another UAV as the filter sees it: its last known position and velocity.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Traffic {
    /// Position (m).
    pub pos: Vec2,
    /// Velocity (m/s).
    pub vel: Vec2,
}

/// What the filter did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The wanted velocity was safe and is flown.
    Kept,
    /// The wanted velocity would leave the area (and was otherwise safe):
    /// the nearest safe velocity that stays in is flown.
    KeptIn,
    /// The wanted velocity was replaced by the nearest safe one.
    Changed,
    /// No candidate was safe; the one keeping the most distance is flown.
    BestEffort,
}

/// The closest distance between two points moving with constant relative
/// velocity `w` from relative position `r`, over `t ∈ [0, h]`.
fn closest_approach(r: Vec2, w: Vec2, h: f32) -> f32 {
    let ww = w[0] * w[0] + w[1] * w[1];
    let t = if ww > 0.0 {
        (-(r[0] * w[0] + r[1] * w[1]) / ww).clamp(0.0, h)
    } else {
        0.0
    };
    let dx = r[0] + w[0] * t;
    let dy = r[1] + w[1] * t;
    libm::sqrtf(dx * dx + dy * dy)
}

/// How safe velocity `v` is from `pos`: the smallest clearance to any
/// constraint (m; negative or below the separation is unsafe), whether it
/// is safe, and whether the area is the only constraint it breaks.
fn clearance(
    cfg: &SafetyConfig,
    pos: Vec2,
    v: Vec2,
    others: &[Traffic],
    zones: &[Rect],
) -> (f32, bool, bool) {
    let h = cfg.horizon_s;
    let to = [pos[0] + v[0] * h, pos[1] + v[1] * h];
    let mut worst = f32::INFINITY;
    let mut safe = true;
    for o in others {
        let r = [o.pos[0] - pos[0], o.pos[1] - pos[1]];
        let w = [o.vel[0] - v[0], o.vel[1] - v[1]];
        let d = closest_approach(r, w, h);
        if !d.is_finite() {
            continue;
        }
        worst = worst.min(d - cfg.min_separation_m);
        if d < cfg.min_separation_m {
            let now = libm::sqrtf(r[0] * r[0] + r[1] * r[1]);
            // Already too close: safe only if the distance does not shrink.
            let opening = r[0] * w[0] + r[1] * w[1] >= 0.0;
            if !(now < cfg.min_separation_m && opening) {
                safe = false;
            }
        }
    }
    for z in zones {
        let zi = z.inflate(cfg.zone_margin_m);
        if zi.hits_segment(pos, to) && !zi.contains(pos) {
            safe = false;
            worst = worst.min(-1.0);
        }
    }
    let l = cfg.area_m;
    let inside = |p: Vec2| p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= l && p[1] <= l;
    let area_only = safe && !inside(to) && inside(pos);
    if area_only {
        safe = false;
        worst = worst.min(-1.0);
    }
    (worst, safe, area_only)
}

/// The velocity to fly instead of `want` (m/s) from `pos`, and what the
/// filter did. Non-finite inputs are read as hovering.
pub fn safe_velocity(
    cfg: &SafetyConfig,
    pos: Vec2,
    want: Vec2,
    others: &[Traffic],
    zones: &[Rect],
) -> (Vec2, Verdict) {
    let want = if want[0].is_finite() && want[1].is_finite() {
        want
    } else {
        [0.0, 0.0]
    };
    let (_, safe, area_only) = clearance(cfg, pos, want, others, zones);
    if safe {
        return (want, Verdict::Kept);
    }
    let mut best_safe: Option<(f32, Vec2)> = None;
    let mut best_effort = ([0.0f32, 0.0], f32::NEG_INFINITY);
    let mut consider = |v: Vec2| {
        let (c, safe, _) = clearance(cfg, pos, v, others, zones);
        if safe {
            let dx = v[0] - want[0];
            let dy = v[1] - want[1];
            let d2 = dx * dx + dy * dy;
            if best_safe.is_none_or(|(b, _)| d2 < b) {
                best_safe = Some((d2, v));
            }
        } else if c > best_effort.1 {
            best_effort = (v, c);
        }
    };
    for k in 0..HEADINGS {
        let th = k as f32 * (2.0 * core::f32::consts::PI / HEADINGS as f32);
        let (s, c) = libm::sincosf(th);
        for f in SPEEDS {
            let sp = f * cfg.v_max_mps;
            consider([sp * c, sp * s]);
        }
    }
    consider([0.0, 0.0]);
    match best_safe {
        Some((_, v)) if area_only => (v, Verdict::KeptIn),
        Some((_, v)) => (v, Verdict::Changed),
        None => (best_effort.0, Verdict::BestEffort),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: SafetyConfig = SafetyConfig {
        min_separation_m: 4.0,
        horizon_s: 1.0,
        area_m: 100.0,
        zone_margin_m: 1.0,
        v_max_mps: 10.0,
    };

    #[test]
    fn a_clear_velocity_is_kept() {
        let (v, k) = safe_velocity(&CFG, [50.0, 50.0], [10.0, 0.0], &[], &[]);
        assert_eq!((v, k), ([10.0, 0.0], Verdict::Kept));
    }

    #[test]
    fn head_on_traffic_is_avoided_with_the_nearest_safe_velocity() {
        // Another UAV 12 m east, flying west at 10 m/s: flying east at 10 m/s
        // closes 20 m in the interval.
        let other = [Traffic {
            pos: [62.0, 50.0],
            vel: [-10.0, 0.0],
        }];
        let (v, k) = safe_velocity(&CFG, [50.0, 50.0], [10.0, 0.0], &other, &[]);
        assert_eq!(k, Verdict::Changed);
        let d = closest_approach([12.0, 0.0], [-10.0 - v[0], -v[1]], CFG.horizon_s);
        assert!(d >= CFG.min_separation_m, "{v:?}: {d}");
    }

    #[test]
    fn zones_and_the_area_edge_are_kept_out() {
        let zone = [Rect::from_corners([55.0, 40.0], [70.0, 60.0])];
        let (v, k) = safe_velocity(&CFG, [50.0, 50.0], [10.0, 0.0], &[], &zone);
        assert_eq!(k, Verdict::Changed);
        let to = [50.0 + v[0], 50.0 + v[1]];
        assert!(
            !zone[0].inflate(1.0).hits_segment([50.0, 50.0], to),
            "{v:?}"
        );
        let (v, k) = safe_velocity(&CFG, [95.0, 50.0], [10.0, 0.0], &[], &[]);
        assert_eq!(k, Verdict::KeptIn);
        assert!(95.0 + v[0] <= 100.0, "{v:?}");
    }

    #[test]
    fn too_close_already_may_only_open_the_distance() {
        let other = [Traffic {
            pos: [52.0, 50.0],
            vel: [0.0, 0.0],
        }];
        let (v, k) = safe_velocity(&CFG, [50.0, 50.0], [10.0, 0.0], &other, &[]);
        assert_ne!(k, Verdict::Kept);
        assert!(v[0] <= 0.0, "moves away: {v:?}");
    }

    #[test]
    fn nonfinite_wishes_hover() {
        let (v, k) = safe_velocity(&CFG, [50.0, 50.0], [f32::NAN, 1.0], &[], &[]);
        assert_eq!((v, k), ([0.0, 0.0], Verdict::Kept));
    }
}
