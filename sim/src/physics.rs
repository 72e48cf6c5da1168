//! The system model of the paper's §III, one function per equation.
//!
//! Transcendental functions come from the `libm` crate (pure Rust), not from
//! the platform's C library, so the same seed gives the same bits on every
//! machine.

use crate::scenario::{Energy, Radio, Wall};
use swarmpilot_runtime::geom::segment_crossing;
use swarmpilot_runtime::{Rect, Vec2};

/// Speed of light (m/s), for the free-space loss.
pub const SPEED_OF_LIGHT_MPS: f64 = 299_792_458.0;

/// The paper's action `(σ¹, σ²)` that flies the velocity `u·v_max`, `u` a
/// fraction of the top speed in each axis (east, north): heading
/// `atan2(u₁, u₀)` (as the runtime's velocity head writes it) and speed
/// fraction `σ² = min(|u|, 1)`. `u = 0` hovers. The Python env's
/// `action="velocity"` interface, so that a policy over the box `[−1, 1]²`
/// reaches full speed in every direction.
pub fn velocity_fraction_action(u: [f32; 2]) -> [f32; 2] {
    let s1 = swarmpilot_runtime::actor::velocity_action(&u)[0];
    let speed = libm::sqrtf(u[0] * u[0] + u[1] * u[1]);
    [s1, if speed < 1.0 { speed } else { 1.0 }]
}

/// Heading and speed of an action `a = (σ¹, σ²)`: `θ = (σ¹ + 1)·π` and
/// `v = σ²·v_max` (§III-A, the mapping before eq. 1). Out-of-range values are
/// clamped to `σ¹ ∈ [−1, 1]`, `σ² ∈ [0, 1]` and NaN reads as 0, so no action
/// can exceed the per-step displacement bound (9d).
#[inline]
pub fn heading_and_speed(sigma1: f32, sigma2: f32, v_max: f32) -> (f32, f32) {
    let s1 = if sigma1.is_nan() {
        0.0
    } else {
        sigma1.clamp(-1.0, 1.0)
    };
    let s2 = if sigma2.is_nan() {
        0.0
    } else {
        sigma2.clamp(0.0, 1.0)
    };
    ((s1 + 1.0) * core::f32::consts::PI, s2 * v_max)
}

/// Position update, eq. (1)–(2): `x' = x + v·cos θ·Δt`, `y' = y + v·sin θ·Δt`,
/// clamped to the area `[0, L]²` (constraints 9e, 9f).
#[inline]
pub fn motion_step(pos: Vec2, theta: f32, v: f32, dt: f32, size: f32) -> Vec2 {
    let (sin, cos) = libm::sincosf(theta);
    let x = pos[0] + v * cos * dt;
    let y = pos[1] + v * sin * dt;
    [x.clamp(0.0, size), y.clamp(0.0, size)]
}

/// Enforces the restricted zones on a move `from → to`: a move whose segment
/// touches a zone is blocked. The UAV then slides along the blocking edge
/// (keeps the longer of the move's x-only and y-only parts that touches no
/// zone) or, if both do, stays put. Returns the position reached and whether
/// an entry was blocked (penalised in eq. 10, counted as a zone violation).
///
/// A UAV that starts outside every zone therefore never touches one.
pub fn resolve_zone_entry(from: Vec2, to: Vec2, zones: &[Rect]) -> (Vec2, bool) {
    let free = |a: Vec2, b: Vec2| zones.iter().all(|z| !z.hits_segment(a, b));
    if free(from, to) {
        return (to, false);
    }
    let x_only = [to[0], from[1]];
    let y_only = [from[0], to[1]];
    let dx = (to[0] - from[0]).abs();
    let dy = (to[1] - from[1]).abs();
    let (first, second) = if dx >= dy {
        (x_only, y_only)
    } else {
        (y_only, x_only)
    };
    for cand in [first, second] {
        if cand != from && free(from, cand) {
            return (cand, true);
        }
    }
    (from, true)
}

/// Rotary-wing propulsion power at horizontal speed `V`, eq. (3) (ref. 23):
///
/// `P(V) = P0·(1 + 3V²/U_tip²) + Pi·(√(1 + V⁴/(4v0⁴)) − V²/(2v0²))^½ + ½·d0·ρ·s·A·V³`.
///
/// `P(0) = P0 + Pi`; with Table I's values that is 168.49 W, and
/// `P(10 m/s) = 126.03 W`. For many evaluations build a [`PowerModel`] once.
#[inline]
pub fn propulsion_power(v: f32, e: &Energy) -> f32 {
    PowerModel::new(e).power(v)
}

/// Eq. (3) with its constant factors folded once per scenario (the step's
/// hot path evaluates it for every UAV at every step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PowerModel {
    p0: f32,
    pi: f32,
    /// `3 / U_tip²`.
    blade_k: f32,
    /// `1 / (4·v0⁴)`.
    v4_k: f32,
    /// `1 / (2·v0²)`.
    v2_k: f32,
    /// `½·d0·ρ·s·A`.
    parasite_k: f32,
}

impl PowerModel {
    /// Folds the constants of `e`.
    pub fn new(e: &Energy) -> Self {
        let v0_2 = e.v0_mps * e.v0_mps;
        PowerModel {
            p0: e.p0_w,
            pi: e.pi_w,
            blade_k: 3.0 / (e.u_tip_mps * e.u_tip_mps),
            v4_k: 1.0 / (4.0 * v0_2 * v0_2),
            v2_k: 1.0 / (2.0 * v0_2),
            parasite_k: 0.5 * e.d0 * e.rho_kg_m3 * e.solidity * e.rotor_area_m2,
        }
    }

    /// `P(V)` of eq. (3), in W.
    #[inline]
    pub fn power(&self, v: f32) -> f32 {
        let v2 = v * v;
        let blade = self.p0 * (1.0 + self.blade_k * v2);
        let inner = libm::sqrtf(1.0 + v2 * v2 * self.v4_k) - v2 * self.v2_k;
        // `inner` is positive in exact arithmetic; guard the rounding at high V.
        let induced = self.pi * libm::sqrtf(inner.max(0.0));
        blade + induced + self.parasite_k * v2 * v
    }
}

/// Energy of one step, the summand of eq. (4): `E_j = Σ_t P(V_t)·Δt`.
#[inline]
pub fn step_energy_j(power_w: f32, dt: f32) -> f32 {
    power_w * dt
}

/// One UAV's move over one step of length `dt`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Flight {
    /// Position reached.
    pub to: Vec2,
    /// Mean velocity over the step, `(to − from)/Δt` (m/s).
    pub vel: Vec2,
    /// Horizontal speed flown, `|to − from|/Δt` (m/s), what eq. (3) is
    /// evaluated at.
    pub speed: f32,
    /// Propulsion power at that speed, eq. (3) (W).
    pub power_w: f32,
    /// Energy spent in this step, eq. (4) (J); at most the energy left.
    pub energy_j: f32,
    /// An entry into a restricted zone was blocked.
    pub blocked: bool,
    /// The battery ran out during this step.
    pub exhausted: bool,
}

/// One UAV's step: motion (1)–(2) at heading `θ` and speed `v`, clamped to
/// the area, blocked zone entries ([`resolve_zone_entry`]), and the energy
/// (3)–(4) the move costs out of `energy_left_j`. A battery that runs out
/// during the step pays for the part of the move it can; the UAV stops
/// there (`exhausted`).
///
/// The simulator's [`VecEnv`](crate::VecEnv) and the MAVLink SITL vehicles
/// both fly with this function.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn fly(
    from: Vec2,
    theta: f32,
    v: f32,
    dt: f32,
    size: f32,
    zones: &[Rect],
    power: &PowerModel,
    energy_left_j: f32,
) -> Flight {
    let to = motion_step(from, theta, v, dt, size);
    let (mut to, blocked) = resolve_zone_entry(from, to, zones);
    let mut disp = [to[0] - from[0], to[1] - from[1]];
    let speed = libm::sqrtf(disp[0] * disp[0] + disp[1] * disp[1]) / dt;
    let power_w = power.power(speed);
    let need = step_energy_j(power_w, dt);
    let (energy_j, exhausted) = if need >= energy_left_j {
        let frac = if need > 0.0 {
            (energy_left_j / need).max(0.0)
        } else {
            0.0
        };
        disp = [disp[0] * frac, disp[1] * frac];
        to = [from[0] + disp[0], from[1] + disp[1]];
        (energy_left_j.max(0.0), true)
    } else {
        (need, false)
    };
    Flight {
        to,
        vel: [disp[0] / dt, disp[1] / dt],
        speed,
        power_w,
        energy_j,
        blocked,
        exhausted,
    }
}

/// 3-D distance between a UAV at altitude `H` and a device on the ground,
/// eq. (8): `d = √((x_j − x_i)² + (y_j − y_i)² + H²)`.
#[inline]
pub fn link_distance_m(uav: Vec2, device: Vec2, altitude: f32) -> f64 {
    let dx = (uav[0] - device[0]) as f64;
    let dy = (uav[1] - device[1]) as f64;
    let h = altitude as f64;
    libm::sqrt(dx * dx + dy * dy + h * h)
}

/// Whether any wall cuts the straight line from the device (on the ground)
/// to the UAV (at altitude `H`): the line crosses a wall's footprint at a
/// fraction `s` of the way up and is then at height `s·H`; it is cut when
/// that is below the wall's top.
pub fn wall_blocks_link(uav: Vec2, device: Vec2, altitude: f32, walls: &[Wall]) -> bool {
    walls.iter().any(|w| {
        segment_crossing(device, uav, [w.x0, w.y0], [w.x1, w.y1])
            .is_some_and(|s| s * altitude < w.height_m)
    })
}

/// LoS probability of a link: the scenario's `Pr_LoS` where no wall cuts it,
/// 0 where one does (the term `Pr_LoS` of eq. 7).
pub fn los_probability(uav: Vec2, device: Vec2, altitude: f32, walls: &[Wall], pr_los: f64) -> f64 {
    if wall_blocks_link(uav, device, altitude, walls) {
        0.0
    } else {
        pr_los
    }
}

/// Linear power ratio of a loss in dB.
#[inline]
fn db_to_linear(db: f64) -> f64 {
    libm::pow(10.0, db / 10.0)
}

/// Free-space path loss `(4π·d·f/c)²` (linear), the base of `L_LoS` and
/// `L_NLoS`.
#[inline]
pub fn free_space_loss(d: f64, carrier_hz: f64) -> f64 {
    let k = 4.0 * core::f64::consts::PI * d * carrier_hz / SPEED_OF_LIGHT_MPS;
    k * k
}

/// Mean path loss, eq. (7): `L = Pr_LoS·L_LoS(d) + (1 − Pr_LoS)·L_NLoS(d)`,
/// with `L_LoS = FSPL·η_LoS` and `L_NLoS = FSPL·η_NLoS` (linear).
pub fn path_loss(d: f64, pr_los: f64, r: &Radio) -> f64 {
    let fspl = free_space_loss(d, r.carrier_hz);
    fspl * (pr_los * db_to_linear(r.eta_los_db) + (1.0 - pr_los) * db_to_linear(r.eta_nlos_db))
}

/// Signal-to-noise ratio, eq. (6): `Γ = P_t / (L·σ²)`.
#[inline]
pub fn snr(path_loss: f64, r: &Radio) -> f64 {
    r.tx_power_w / (path_loss * r.noise_w)
}

/// Achievable rate, eq. (5): `R = B·log2(1 + Γ)` (bit/s).
#[inline]
pub fn rate_bps(snr: f64, r: &Radio) -> f64 {
    r.bandwidth_hz * libm::log2(1.0 + snr)
}

/// Rate of the link between a UAV and a device, eq. (5)–(8) together.
pub fn link_rate_bps(uav: Vec2, device: Vec2, altitude: f32, walls: &[Wall], r: &Radio) -> f64 {
    let d = link_distance_m(uav, device, altitude);
    let pr = los_probability(uav, device, altitude, walls, r.pr_los);
    rate_bps(snr(path_loss(d, pr, r), r), r)
}

/// Time to upload one fault's inspection data, `M0 / R` (s).
#[inline]
pub fn inspection_time_s(data_bits: f64, rate_bps: f64) -> f32 {
    (data_bits / rate_bps) as f32
}

/// Pairs of active UAVs closer than the collision distance `d` (a
/// collision each, penalised in eq. 10).
#[inline]
pub fn count_collisions(ux: &[f32], uy: &[f32], active: &[bool], d: f32) -> u32 {
    let n = ux.len().min(uy.len()).min(active.len());
    let d2 = d * d;
    let mut coll = 0u32;
    for j in 0..n {
        if !active[j] {
            continue;
        }
        let (xj, yj) = (ux[j], uy[j]);
        for m in j + 1..n {
            let dx = xj - ux[m];
            let dy = yj - uy[m];
            coll += u32::from(active[m] & (dx * dx + dy * dy < d2));
        }
    }
    coll
}

/// The inspections of one step, constraints (9b)–(9c): every fault not yet
/// inspected (`done_t` infinite) that has an active UAV within sensing range
/// is inspected by the nearest such UAV whose workload stays within
/// `T_max` after the upload time `M0/R` of that link (eq. 5–8, walls
/// included); ties go to the lower UAV index. A UAV that takes several
/// faults in one step uploads them one after the other: fault `i`'s
/// inspection completes at `t_end` plus that UAV's queue. Writes the
/// completion time into `done_t`, adds the upload time to the UAV's
/// `workload`, calls `assigned(fault, uav)` for each, and returns how many
/// faults were inspected.
///
/// The simulator's [`VecEnv`](crate::VecEnv), the MAVLink SITL and the
/// bridge's own view of the mission all use this rule.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn assign_inspections(
    sc: &crate::scenario::Scenario,
    ux: &[f32],
    uy: &[f32],
    active: &[bool],
    workload: &mut [f32],
    fx: &[f32],
    fy: &[f32],
    done_t: &mut [f32],
    t_end: f32,
    mut assigned: impl FnMut(usize, usize),
) -> usize {
    let nu = ux.len().min(uy.len()).min(active.len()).min(workload.len());
    let (ux, uy, active) = (&ux[..nu], &uy[..nu], &active[..nu]);
    let rs2 = sc.uav.sensing_range_m * sc.uav.sensing_range_m;
    let mut queue = [0.0f32; crate::scenario::MAX_UAVS];
    let mut newly = 0usize;
    for (f, ((&x, &y), done)) in fx.iter().zip(fy).zip(done_t.iter_mut()).enumerate() {
        if done.is_finite() {
            continue;
        }
        let fp = [x, y];
        // Branch-free test first: most faults have no UAV in range.
        let mut any = false;
        for ((&ax, &ay), &a) in ux.iter().zip(uy).zip(active) {
            let dx = ax - fp[0];
            let dy = ay - fp[1];
            any |= a & (dx * dx + dy * dy <= rs2);
        }
        if !any {
            continue;
        }
        let mut best: Option<(f32, usize, f32)> = None;
        for j in 0..nu {
            let dx = ux[j] - fp[0];
            let dy = uy[j] - fp[1];
            let d2 = dx * dx + dy * dy;
            if !active[j] || d2 > rs2 || best.is_some_and(|(bd, _, _)| d2 >= bd) {
                continue;
            }
            let rate = link_rate_bps(
                [ux[j], uy[j]],
                fp,
                sc.world.altitude_m,
                &sc.walls,
                &sc.radio,
            );
            let tau = inspection_time_s(sc.inspection.data_bits, rate);
            if workload[j] + tau <= sc.inspection.t_max_s {
                best = Some((d2, j, tau));
            }
        }
        if let Some((_, j, tau)) = best {
            queue[j] += tau;
            workload[j] += tau;
            *done = t_end + queue[j];
            assigned(f, j);
            newly += 1;
        }
    }
    newly
}

/// Team reward of one step, eq. (10): `r_t = −w1·T_t + w2·ΔC_t − w3·CP_t`.
///
/// `T_t = (faults still uninspected)·Δt / N_f` is the step's share of the
/// mean inspection delay (summed over an episode it is that metric, to the
/// step); `ΔC_t` the number of faults inspected this step; `CP_t` the
/// collisions plus blocked zone entries of this step.
#[inline]
pub fn step_reward(
    w: &crate::scenario::Reward,
    uninspected: usize,
    n_faults: usize,
    dt: f32,
    newly_inspected: usize,
    penalties: u32,
) -> f32 {
    let delay = uninspected as f32 * dt / n_faults as f32;
    -w.w_delay * delay + w.w_coverage * newly_inspected as f32 - w.w_penalty * penalties as f32
}

/// Coverage rate, from the indicators of (9g): `Σ_i C_i / N_f` with
/// `C_i = min(1, Σ_j x_ji)` (a fault counts once however many UAVs saw it).
#[inline]
pub fn coverage_rate(inspected: usize, n_faults: usize) -> f32 {
    inspected.min(n_faults) as f32 / n_faults as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{Radio, Reward};

    #[test]
    fn velocity_fraction_flies_the_velocity_it_names() {
        for (u, heading, speed) in [
            ([1.0f32, 0.0], 0.0f32, 10.0f32),
            ([0.0, -0.5], 1.5 * core::f32::consts::PI, 5.0),
            ([-0.6, 0.8], (0.8f32).atan2(-0.6), 10.0),
            ([-1.0, 1.0], 0.75 * core::f32::consts::PI, 10.0),
        ] {
            let a = velocity_fraction_action(u);
            let (th, v) = heading_and_speed(a[0], a[1], 10.0);
            let d = (th - heading).rem_euclid(2.0 * core::f32::consts::PI);
            assert!(d.min(2.0 * core::f32::consts::PI - d) < 1e-5, "{u:?}: {th}");
            assert!((v - speed).abs() < 1e-5, "{u:?}: {v}");
        }
        assert_eq!(velocity_fraction_action([0.0, 0.0])[1], 0.0);
    }

    #[test]
    fn hover_power_is_p0_plus_pi() {
        let e = Energy::default();
        assert!((propulsion_power(0.0, &e) - 168.49).abs() < 1e-3);
    }

    #[test]
    fn power_at_ten_mps() {
        // Hand computation with Table I: blade 79.86·(1 + 300/14400) = 81.524,
        // induced 88.63·(√10.47807 − 3.07865)^½ = 35.267, parasite
        // ½·0.6·1.225·0.05·0.503·1000 = 9.243 → 126.034 W.
        let p = propulsion_power(10.0, &Energy::default());
        assert!((p - 126.034).abs() < 0.01, "{p}");
        assert_eq!(step_energy_j(p, 1.0), p);
    }

    #[test]
    fn motion_step_and_clamping() {
        // θ = (σ¹ + 1)π: σ¹ = −1 → east, σ¹ = −0.5 → north.
        let (th, v) = heading_and_speed(-1.0, 0.5, 10.0);
        assert_eq!((th, v), (0.0, 5.0));
        let p = motion_step([10.0, 10.0], th, v, 1.0, 100.0);
        assert!((p[0] - 15.0).abs() < 1e-6 && (p[1] - 10.0).abs() < 1e-6);
        let (th, v) = heading_and_speed(-0.5, 1.0, 10.0);
        let p = motion_step([10.0, 10.0], th, v, 1.0, 100.0);
        assert!((p[0] - 10.0).abs() < 1e-5 && (p[1] - 20.0).abs() < 1e-5);
        // σ¹ = 0 → west, clamped at x = 0.
        let (th, v) = heading_and_speed(0.0, 1.0, 10.0);
        let p = motion_step([3.0, 50.0], th, v, 1.0, 100.0);
        assert_eq!(p[0], 0.0);
        // Out-of-range and NaN actions are clamped.
        assert_eq!(
            heading_and_speed(f32::NAN, 7.0, 10.0),
            (core::f32::consts::PI, 10.0)
        );
    }

    #[test]
    fn zones_block_and_slide() {
        let z = [Rect::from_corners([10.0, 10.0], [20.0, 20.0])];
        // Straight into the zone from the west: blocked, the y part is zero,
        // so the UAV stays.
        let (p, blocked) = resolve_zone_entry([5.0, 15.0], [12.0, 15.0], &z);
        assert!(blocked);
        assert_eq!(p, [5.0, 15.0]);
        // Diagonally into it: slides along the west edge (keeps the y part).
        let (p, blocked) = resolve_zone_entry([8.0, 5.0], [11.0, 12.0], &z);
        assert!(blocked);
        assert_eq!(p, [8.0, 12.0]);
        // Jumping over a corner is blocked too (the segment is checked).
        let (_, blocked) = resolve_zone_entry([5.0, 15.0], [25.0, 15.0], &z);
        assert!(blocked);
        let (p, blocked) = resolve_zone_entry([5.0, 5.0], [5.0, 30.0], &z);
        assert!(!blocked);
        assert_eq!(p, [5.0, 30.0]);
    }

    #[test]
    fn wall_turns_link_nlos() {
        let wall = [Wall {
            x0: 50.0,
            y0: 0.0,
            x1: 50.0,
            y1: 100.0,
            height_m: 6.0,
        }];
        let r = Radio::default();
        // Device at x = 45, UAV at x = 55: the line crosses the wall halfway
        // up, at 5 m < 6 m: cut.
        assert!(wall_blocks_link([55.0, 50.0], [45.0, 50.0], 10.0, &wall));
        assert_eq!(
            los_probability([55.0, 50.0], [45.0, 50.0], 10.0, &wall, 0.7),
            0.0
        );
        // Device at x = 49, UAV at x = 51: crosses at 0.5·10 = 5 m: cut.
        // Device at x = 40, UAV at x = 51: crosses at 10/11·10 = 9.1 m: clear.
        assert!(!wall_blocks_link([51.0, 50.0], [40.0, 50.0], 10.0, &wall));
        // Same side: clear.
        assert_eq!(
            los_probability([40.0, 50.0], [45.0, 50.0], 10.0, &wall, 0.7),
            0.7
        );
        let clear = link_rate_bps([40.0, 50.0], [45.0, 50.0], 10.0, &wall, &r);
        let cut = link_rate_bps([55.0, 50.0], [45.0, 50.0], 10.0, &wall, &r);
        assert!(cut < clear);
    }

    #[test]
    fn rate_and_inspection_time_by_hand() {
        // d = √(10² + 10²) = 14.142 m; FSPL = (4π·14.142·2.4e9/c)² = 2.02409e6;
        // L = FSPL·(0.7·10^0.1 + 0.3·10^2) = FSPL·30.8812 = 6.25066e7;
        // Γ = 0.1 / (L·1e-18) = 1.59983e9; R = 1e6·log2(1 + Γ) = 30.5753 Mbit/s;
        // M0 / R = 1e7 / 30.5753e6 = 0.32706 s.
        let r = Radio::default();
        let d = link_distance_m([10.0, 0.0], [0.0, 0.0], 10.0);
        assert!((d - 200f64.sqrt()).abs() < 1e-5);
        let l = path_loss(d, 0.7, &r);
        assert!((l / 6.25066e7 - 1.0).abs() < 1e-5, "{l}");
        let g = snr(l, &r);
        assert!((g / 1.59983e9 - 1.0).abs() < 1e-5, "{g}");
        let rate = rate_bps(g, &r);
        assert!((rate - 30.5753e6).abs() < 100.0, "{rate}");
        let t = inspection_time_s(1e7, rate);
        assert!((t - 0.32706).abs() < 1e-5, "{t}");
    }

    #[test]
    fn reward_and_coverage() {
        let w = Reward::default();
        // 2 faults inspected this step, 4 of 8 left, 1 penalty:
        // −20·4·1/8 + 10·2 − 1 = 9.
        assert!((step_reward(&w, 4, 8, 1.0, 2, 1) - 9.0).abs() < 1e-5);
        // The first reading's w1 = 0.1: −0.1·4·1/8 + 10·2 − 1 = 18.95.
        let first = Reward {
            w_delay: 0.1,
            ..Reward::default()
        };
        assert!((step_reward(&first, 4, 8, 1.0, 2, 1) - 18.95).abs() < 1e-5);
        assert_eq!(coverage_rate(6, 8), 0.75);
        assert_eq!(coverage_rate(9, 8), 1.0);
    }
}
