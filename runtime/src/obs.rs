//! The observation of one UAV, eq. (11) of the paper, in a fixed-size layout.
//!
//! `o_j = [own state, K_NEIGHBOURS nearest neighbours, K_FAULTS nearest
//! uninspected faults, K_ZONES nearest restricted zones]`, every slot with a
//! presence mask and every value normalised to `[−1, 1]`. The capacities are
//! compile-time constants, so the actor's input size does not depend on the
//! size of the swarm: a policy trained on 5 UAVs runs on 20.
//!
//! | offset | length | content |
//! |---|---|---|
//! | 0 | 5 | own `x`, `y` (`2·p/L − 1`), own `vx`, `vy` (`v / v_max`), remaining energy (`2·E_rem/E_max − 1`) |
//! | 5 | 4 × 5 | per neighbour, nearest first: mask, `Δx`, `Δy` (`/ comm_range`), `Δvx`, `Δvy` (`/ 2·v_max`) |
//! | 25 | 5 × 3 | per uninspected fault, nearest first: mask, `Δx`, `Δy` (`/ obs_radius`) |
//! | 40 | 2 × 3 | per restricted zone, nearest first: mask, offset to the zone's nearest point (`/ obs_radius`) |
//!
//! With fault claims ([`ObsEncoder::with_claims`], recorded in a policy's
//! flags) the fault slots hold the same nearest faults, but those an
//! observed neighbour is strictly closer to come after the others and carry
//! the mask [`CLAIMED`] (−1): local-greedy's split rule, written into the
//! observation. The paper's layout (no claims) is the encoder's default.
//!
//! Neighbours are the other UAVs within communication range (they are the
//! nodes of the actor's ego graph); faults and zones are those within the
//! observation radius. Absent slots are all zeros. Ties in distance are broken
//! by the order in which candidates are given, so the encoding is a pure
//! function of its inputs. Non-finite inputs never produce non-finite
//! outputs: a candidate with a NaN position is skipped, and every output is
//! clamped to `[−1, 1]` with NaN mapped to 0.

use crate::geom::{Rect, Vec2};

/// Neighbour slots: the nearest other UAVs within communication range.
pub const K_NEIGHBOURS: usize = 4;
/// Fault slots: the nearest uninspected faults within the observation radius.
pub const K_FAULTS: usize = 5;
/// Zone slots: the nearest restricted zones within the observation radius.
pub const K_ZONES: usize = 2;

/// Values describing the UAV itself.
pub const SELF_DIM: usize = 5;
/// Values per neighbour slot: mask, Δx, Δy, Δvx, Δvy.
pub const NEIGHBOUR_SLOT: usize = 5;
/// Values per fault slot: mask, Δx, Δy.
pub const FAULT_SLOT: usize = 3;
/// Values per zone slot: mask, Δx, Δy to the zone's nearest point.
pub const ZONE_SLOT: usize = 3;

/// The mask of a fault slot whose fault an observed neighbour is closer to,
/// when the encoder writes claims ([`ObsEncoder::with_claims`]): such slots
/// come after the open ones and read `−1` instead of `1`. The rule is
/// local-greedy's target rule (a UAV leaves a fault to a neighbour that is
/// closer to it), computed from the same neighbour slots the observation
/// holds; a present slot is still any non-zero mask.
pub const CLAIMED: f32 = -1.0;

/// Offset of the first neighbour slot.
pub const NEIGHBOURS_AT: usize = SELF_DIM;
/// Offset of the first fault slot.
pub const FAULTS_AT: usize = NEIGHBOURS_AT + K_NEIGHBOURS * NEIGHBOUR_SLOT;
/// Offset of the first zone slot.
pub const ZONES_AT: usize = FAULTS_AT + K_FAULTS * FAULT_SLOT;
/// Length of one observation vector.
pub const OBS_DIM: usize = ZONES_AT + K_ZONES * ZONE_SLOT;

/// Whether neighbour slot `k < K_NEIGHBOURS` of `obs` holds a neighbour
/// (its mask is set: above ½, so any value written as 1 counts and a NaN
/// does not). Slots beyond the capacity are absent.
#[inline]
pub fn neighbour_present(obs: &[f32; OBS_DIM], k: usize) -> bool {
    k < K_NEIGHBOURS && obs[NEIGHBOURS_AT + k * NEIGHBOUR_SLOT] > 0.5
}

/// The physical scales that normalise an observation. They come from the
/// scenario (simulator, trainer) or from the mission (bridge).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObsScale {
    /// Side `L` of the square inspection area (m).
    pub area_m: f32,
    /// Maximum speed `v_max` (m/s).
    pub v_max_mps: f32,
    /// Radius within which faults and zones are observed (m).
    pub obs_radius_m: f32,
    /// Radius within which other UAVs are neighbours (m).
    pub comm_range_m: f32,
}

/// The UAV's own state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Ego {
    /// Position (m).
    pub pos: Vec2,
    /// Velocity (m/s).
    pub vel: Vec2,
    /// Remaining energy as a fraction of `E_max`, in `[0, 1]`.
    pub energy_frac: f32,
}

/// Another UAV as this one sees it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Neighbour {
    /// Position (m).
    pub pos: Vec2,
    /// Velocity (m/s).
    pub vel: Vec2,
}

/// The indices of the `K` nearest candidates within a radius, kept sorted,
/// no allocation.
#[derive(Clone, Copy)]
struct Nearest<const K: usize> {
    d2: [f32; K],
    idx: [u32; K],
    len: usize,
}

impl<const K: usize> Nearest<K> {
    fn new() -> Self {
        Nearest {
            d2: [0.0; K],
            idx: [0; K],
            len: 0,
        }
    }

    /// Offers candidate `idx` at squared distance `d2`; keeps it if it is
    /// within `r2` and among the `K` nearest. Equal distances keep the
    /// earlier one.
    #[inline(always)]
    fn offer(&mut self, d2: f32, r2: f32, idx: u32) {
        // Written so that NaN is rejected too.
        let in_range = d2 <= r2;
        if !in_range || K == 0 {
            return;
        }
        if self.len == K && d2 >= self.d2[K - 1] {
            return;
        }
        let mut i = if self.len < K { self.len } else { K - 1 };
        while i > 0 && self.d2[i - 1] > d2 {
            self.d2[i] = self.d2[i - 1];
            self.idx[i] = self.idx[i - 1];
            i -= 1;
        }
        self.d2[i] = d2;
        self.idx[i] = idx;
        if self.len < K {
            self.len += 1;
        }
    }

    /// Offers every candidate of `items`, at squared distance `d2_of(item)`.
    /// The range test is done branch-free in blocks of [`SCAN_BLOCK`] (it is
    /// the unpredictable branch of the encoding); only candidates in range
    /// reach the sorted insertion. `buf` is scratch space shared by the
    /// scans of one encoding.
    #[inline(always)]
    fn scan<T>(
        &mut self,
        items: &[T],
        r2: f32,
        buf: &mut ScanBuf,
        d2_of: impl Fn(usize, &T) -> f32,
    ) {
        for (b, block) in items.chunks(SCAN_BLOCK).enumerate() {
            let mut m = 0;
            for (i, (item, d)) in block.iter().zip(&mut buf.d2).enumerate() {
                *d = d2_of(b * SCAN_BLOCK + i, item);
            }
            for (i, &d) in buf.d2[..block.len()].iter().enumerate() {
                buf.idx[m] = i as u32;
                m += usize::from(d <= r2);
            }
            let base = (b * SCAN_BLOCK) as u32;
            for t in 0..m {
                let i = buf.idx[t] as usize;
                self.offer(buf.d2[i], r2, base + i as u32);
            }
        }
    }

    fn indices(&self) -> &[u32] {
        &self.idx[..self.len]
    }
}

/// Candidates range-tested per block by the encoder.
const SCAN_BLOCK: usize = 32;

/// Scratch space of one encoding's range tests (256 bytes of stack).
struct ScanBuf {
    d2: [f32; SCAN_BLOCK],
    idx: [u32; SCAN_BLOCK],
}

/// UAVs [`ObsEncoder::encode_swarm`] processes together (one block of
/// SIMD-friendly lanes).
pub const SWARM_LANES: usize = 8;
/// Fewest UAVs [`ObsEncoder::encode_swarm`] puts through a block of lanes;
/// fewer are encoded one at a time.
pub const SWARM_MIN_LANES: usize = 6;

/// Why [`ObsEncoder::encode_swarm`] refused its arguments.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObsError {
    /// `flying` or `out` does not match the number of UAVs.
    Shape,
}

/// Row `j` of a flat `[n · OBS_DIM]` observation buffer.
#[inline(always)]
fn obs_row(out: &mut [f32], j: usize) -> Result<&mut [f32; OBS_DIM], ObsError> {
    out.get_mut(j * OBS_DIM..(j + 1) * OBS_DIM)
        .and_then(|r| r.try_into().ok())
        .ok_or(ObsError::Shape)
}

/// Swarm member `i` seen as a neighbour.
#[inline(always)]
fn neighbour_of(uavs: &[Ego]) -> impl Fn(u32) -> Neighbour + '_ {
    move |i| {
        let u = &uavs[i as usize];
        Neighbour {
            pos: u.pos,
            vel: u.vel,
        }
    }
}

/// Squared distances from `p` to every lane.
#[inline(always)]
fn lane_d2<const L: usize>(px: &[f32; L], py: &[f32; L], p: Vec2) -> [f32; L] {
    let mut d2 = [0.0f32; L];
    for l in 0..L {
        let dx = p[0] - px[l];
        let dy = p[1] - py[l];
        d2[l] = dx * dx + dy * dy;
    }
    d2
}

/// Candidates merged per round by [`lane_select`] (its working array is
/// `(K_MAX + SELECT_BLOCK) × SWARM_LANES` distances, 0.9 KiB of stack).
const SELECT_BLOCK: usize = 24;
/// The largest `K` [`lane_select`] serves.
const K_MAX: usize = 5;

/// For every lane at once, the `K` nearest of `count` candidates within
/// `r2` (`fill(n, d2)` writes candidate `n`'s squared distance to each lane;
/// +∞ excludes it). The same result as [`Nearest::offer`] in candidate
/// order — ascending distance, ties to the earlier candidate — computed
/// without data-dependent branches: per round, the current best `K` and a
/// block of candidates (in index order) are merged by `K` passes of
/// lane-parallel minimum selection, which vectorises.
#[inline(always)]
fn lane_select<const K: usize>(
    count: usize,
    r2: f32,
    mut fill: impl FnMut(usize, &mut [f32; SWARM_LANES]),
) -> [Nearest<K>; SWARM_LANES] {
    const L: usize = SWARM_LANES;
    const { assert!(K <= K_MAX) };
    let mut top_d = [[f32::INFINITY; L]; K_MAX];
    let mut top_i = [[0u32; L]; K_MAX];
    // Row `p` of a round holds the best-so-far `p` for `p < K`, else
    // candidate `n0 + p − K`.
    let mut d = [[f32::INFINITY; L]; K_MAX + SELECT_BLOCK];
    let mut n0 = 0;
    while n0 < count {
        let n1 = (n0 + SELECT_BLOCK).min(count);
        let width = K + (n1 - n0);
        // The first round has no best-so-far to merge: its rows start at K.
        let from = if n0 == 0 { K } else { 0 };
        d[..K].copy_from_slice(&top_d[..K]);
        let prev_i = top_i;
        for (row, n) in d[K..width].iter_mut().zip(n0..n1) {
            fill(n, row);
            for v in row.iter_mut() {
                // NaN and out-of-range become +∞.
                *v = if *v <= r2 { *v } else { f32::INFINITY };
            }
        }
        let mut gone = [u32::MAX; L];
        for k in 0..K {
            let (best, at) = lane_argmin(&mut d[..width], from, &gone);
            top_d[k] = best;
            for l in 0..L {
                let a = at[l] as usize;
                top_i[k][l] = if a < K {
                    prev_i[a][l]
                } else {
                    (n0 + a - K) as u32
                };
            }
            gone = at;
        }
        n0 = n1;
    }
    let mut out = [Nearest::<K>::new(); L];
    for (l, sel) in out.iter_mut().enumerate() {
        for k in 0..K {
            sel.d2[k] = top_d[k][l];
            sel.idx[k] = top_i[k][l];
            sel.len += usize::from(top_d[k][l] < f32::INFINITY);
        }
    }
    out
}

/// Per lane, the smallest value of `rows[from..]` and the first row that
/// holds it (`from` where every value is +∞), after first striking out
/// (setting to +∞, in place) the entry of each lane's row `gone[l]`: the
/// previous pass's pick. Striking out with vector selects rather than one
/// scalar store per lane keeps the rows' wide loads from waiting on narrow
/// stores. On x86-64 with SSE4.1 the eight lanes are two explicit SSE
/// registers (the compiler's vectoriser does not find this reliably);
/// elsewhere the portable loop, which gives the same result.
#[inline(always)]
fn lane_argmin(
    rows: &mut [[f32; SWARM_LANES]],
    from: usize,
    gone: &[u32; SWARM_LANES],
) -> ([f32; SWARM_LANES], [u32; SWARM_LANES]) {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse4.1"))]
    {
        sse41::lane_argmin(rows, from, gone)
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse4.1")))]
    {
        lane_argmin_portable(rows, from, gone)
    }
}

/// [`lane_argmin`] in plain Rust.
#[cfg(any(test, not(all(target_arch = "x86_64", target_feature = "sse4.1"))))]
#[inline(always)]
fn lane_argmin_portable<const L: usize>(
    rows: &mut [[f32; L]],
    from: usize,
    gone: &[u32; L],
) -> ([f32; L], [u32; L]) {
    let mut best = [f32::INFINITY; L];
    let mut at = [from as u32; L];
    for (p, row) in rows.iter_mut().enumerate().skip(from) {
        let p = p as u32;
        for l in 0..L {
            let v = if gone[l] == p { f32::INFINITY } else { row[l] };
            row[l] = v;
            let lt = v < best[l];
            best[l] = if lt { v } else { best[l] };
            at[l] = if lt { p } else { at[l] };
        }
    }
    (best, at)
}

#[cfg(all(target_arch = "x86_64", target_feature = "sse4.1"))]
#[allow(unsafe_code)]
mod sse41 {
    use super::SWARM_LANES;
    use core::arch::x86_64::*;

    const _: () = assert!(SWARM_LANES == 8);

    /// [`super::lane_argmin`] for eight lanes, as two SSE registers.
    #[inline(always)]
    pub fn lane_argmin(
        rows: &mut [[f32; 8]],
        from: usize,
        gone: &[u32; 8],
    ) -> ([f32; 8], [u32; 8]) {
        let mut best = [0.0f32; 8];
        let mut at = [0u32; 8];
        // SAFETY: SSE4.1 is enabled at compile time (the cfg above), and
        // every load and store stays inside the eight-element array whose
        // reference it comes from (offsets 0 and 4, four elements each).
        unsafe {
            let inf = _mm_set1_ps(f32::INFINITY);
            let g0 = _mm_loadu_si128(gone.as_ptr().cast());
            let g1 = _mm_loadu_si128(gone.as_ptr().add(4).cast());
            let (mut b0, mut b1) = (inf, inf);
            let mut t0 = _mm_set1_ps(f32::from_bits(from as u32));
            let mut t1 = t0;
            for (p, row) in rows.iter_mut().enumerate().skip(from) {
                let pi = _mm_set1_epi32(p as i32);
                let r = row.as_mut_ptr();
                let v0 = _mm_blendv_ps(
                    _mm_loadu_ps(r),
                    inf,
                    _mm_castsi128_ps(_mm_cmpeq_epi32(g0, pi)),
                );
                let v1 = _mm_blendv_ps(
                    _mm_loadu_ps(r.add(4)),
                    inf,
                    _mm_castsi128_ps(_mm_cmpeq_epi32(g1, pi)),
                );
                _mm_storeu_ps(r, v0);
                _mm_storeu_ps(r.add(4), v1);
                // MINPS keeps its second operand unless the first is
                // smaller: strict, so the earlier row wins a tie.
                let lt0 = _mm_cmplt_ps(v0, b0);
                let lt1 = _mm_cmplt_ps(v1, b1);
                b0 = _mm_min_ps(v0, b0);
                b1 = _mm_min_ps(v1, b1);
                let pf = _mm_castsi128_ps(pi);
                t0 = _mm_blendv_ps(t0, pf, lt0);
                t1 = _mm_blendv_ps(t1, pf, lt1);
            }
            _mm_storeu_ps(best.as_mut_ptr(), b0);
            _mm_storeu_ps(best.as_mut_ptr().add(4), b1);
            _mm_storeu_si128(at.as_mut_ptr().cast(), _mm_castps_si128(t0));
            _mm_storeu_si128(at.as_mut_ptr().add(4).cast(), _mm_castps_si128(t1));
        }
        (best, at)
    }
}

/// Squared distance between two points.
#[inline(always)]
fn d2(a: Vec2, b: Vec2) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    dx * dx + dy * dy
}

/// Clamps a value known not to be NaN to `[−1, 1]` (two instructions).
#[inline(always)]
fn clamp1(v: f32) -> f32 {
    let v = if v < -1.0 { -1.0 } else { v };
    if v > 1.0 {
        1.0
    } else {
        v
    }
}

/// Clamps to `[−1, 1]` and maps NaN to 0.
#[inline]
fn unit(v: f32) -> f32 {
    if v.is_nan() {
        0.0
    } else {
        v.clamp(-1.0, 1.0)
    }
}

/// Writes observations in the layout of this module.
#[derive(Clone, Copy, Debug)]
pub struct ObsEncoder {
    scale: ObsScale,
    claims: bool,
    inv_area: f32,
    inv_vmax: f32,
    inv_obs: f32,
    inv_comm: f32,
}

impl ObsEncoder {
    /// An encoder for the given scales. Non-positive scales are replaced by
    /// 1 m (or 1 m/s) so that the encoder stays total.
    pub fn new(scale: ObsScale) -> Self {
        let pos = |v: f32| if v > 0.0 && v.is_finite() { v } else { 1.0 };
        ObsEncoder {
            scale,
            claims: false,
            inv_area: 1.0 / pos(scale.area_m),
            inv_vmax: 1.0 / pos(scale.v_max_mps),
            inv_obs: 1.0 / pos(scale.obs_radius_m),
            inv_comm: 1.0 / pos(scale.comm_range_m),
        }
    }

    /// The same encoder, with fault claims ([`CLAIMED`]) on or off.
    pub fn with_claims(mut self, claims: bool) -> Self {
        self.claims = claims;
        self
    }

    /// The encoder a policy with these flags reads: claims as
    /// [`ActorFlags::fault_claims`](crate::actor::ActorFlags) says.
    pub fn for_flags(scale: ObsScale, flags: crate::actor::ActorFlags) -> Self {
        Self::new(scale).with_claims(flags.fault_claims)
    }

    /// Whether the fault slots carry claims ([`ObsEncoder::with_claims`]).
    pub fn claims(&self) -> bool {
        self.claims
    }

    /// The scales this encoder normalises with.
    pub fn scale(&self) -> ObsScale {
        self.scale
    }

    /// Encodes one UAV's observation into `out`.
    ///
    /// `neighbours` are the other UAVs (any number; those beyond
    /// communication range are ignored), `faults` the positions of the
    /// uninspected faults, `zones` the restricted zones. Candidates are
    /// ranked by distance; equal distances keep the order given.
    pub fn encode(
        &self,
        ego: &Ego,
        neighbours: &[Neighbour],
        faults: &[Vec2],
        zones: &[Rect],
        out: &mut [f32; OBS_DIM],
    ) {
        let p = ego.pos;
        let mut buf = ScanBuf {
            d2: [0.0; SCAN_BLOCK],
            idx: [0; SCAN_BLOCK],
        };
        let mut nb: Nearest<K_NEIGHBOURS> = Nearest::new();
        nb.scan(neighbours, self.comm2(), &mut buf, |_, n| {
            let dx = n.pos[0] - p[0];
            let dy = n.pos[1] - p[1];
            dx * dx + dy * dy
        });
        let (fa, zo) = self.select_faults_zones(p, faults, zones, &mut buf);
        self.write(
            ego,
            &nb,
            |i| neighbours[i as usize],
            &fa,
            faults,
            &zo,
            zones,
            out,
        );
    }

    /// Encodes the observation of every UAV of a swarm at once, into
    /// `out = [uavs.len() · OBS_DIM]`: the same result, bit for bit, as
    /// [`ObsEncoder::encode`] for each UAV `j` with the other flying UAVs in
    /// index order as its neighbours. UAVs are processed
    /// [`SWARM_LANES`] at a time so that distances vectorise; stack use is
    /// independent of the swarm size.
    pub fn encode_swarm(
        &self,
        uavs: &[Ego],
        flying: &[bool],
        faults: &[Vec2],
        zones: &[Rect],
        out: &mut [f32],
    ) -> Result<(), ObsError> {
        let n = uavs.len();
        if flying.len() != n || out.len() != n * OBS_DIM {
            return Err(ObsError::Shape);
        }
        let rc2 = self.comm2();
        // Blocks of SWARM_LANES UAVs go through the lane-parallel
        // selection; a remainder of fewer than SWARM_MIN_LANES UAVs (all of a
        // small swarm) is encoded one UAV at a time, where padding lanes
        // would cost more than they save.
        let mut c0 = 0;
        while n - c0 >= SWARM_MIN_LANES {
            c0 += self.encode_lanes(uavs, flying, faults, zones, c0, out)?;
        }
        let mut buf = ScanBuf {
            d2: [0.0; SCAN_BLOCK],
            idx: [0; SCAN_BLOCK],
        };
        for j in c0..n {
            let p = uavs[j].pos;
            let mut nb: Nearest<K_NEIGHBOURS> = Nearest::new();
            nb.scan(uavs, rc2, &mut buf, |m, u| {
                if m == j || !flying[m] {
                    f32::INFINITY
                } else {
                    let dx = u.pos[0] - p[0];
                    let dy = u.pos[1] - p[1];
                    dx * dx + dy * dy
                }
            });
            let (fa, zo) = self.select_faults_zones(p, faults, zones, &mut buf);
            let o = obs_row(out, j)?;
            self.write(
                &uavs[j],
                &nb,
                neighbour_of(uavs),
                &fa,
                faults,
                &zo,
                zones,
                o,
            );
        }
        Ok(())
    }

    /// The nearest faults and zones of a UAV at `p` (one UAV at a time).
    fn select_faults_zones(
        &self,
        p: Vec2,
        faults: &[Vec2],
        zones: &[Rect],
        buf: &mut ScanBuf,
    ) -> (Nearest<K_FAULTS>, Nearest<K_ZONES>) {
        let mut fa: Nearest<K_FAULTS> = Nearest::new();
        fa.scan(faults, self.obs2(), buf, |_, f| {
            let dx = f[0] - p[0];
            let dy = f[1] - p[1];
            dx * dx + dy * dy
        });
        let mut zo: Nearest<K_ZONES> = Nearest::new();
        zo.scan(zones, self.obs2(), buf, |_, z| {
            let q = z.nearest_point(p);
            let dx = q[0] - p[0];
            let dy = q[1] - p[1];
            dx * dx + dy * dy
        });
        (fa, zo)
    }

    /// Encodes UAVs `c0..c0 + SWARM_LANES` (fewer at the end) of the
    /// swarm; returns how many.
    fn encode_lanes(
        &self,
        uavs: &[Ego],
        flying: &[bool],
        faults: &[Vec2],
        zones: &[Rect],
        c0: usize,
        out: &mut [f32],
    ) -> Result<usize, ObsError> {
        const L: usize = SWARM_LANES;
        let n = uavs.len();
        let (rc2, ro2) = (self.comm2(), self.obs2());
        let lanes = (n - c0).min(L);
        // Padding lanes sit at infinity: their distances are never in
        // range, so they need no special case.
        let mut px = [f32::INFINITY; L];
        let mut py = [f32::INFINITY; L];
        for l in 0..lanes {
            px[l] = uavs[c0 + l].pos[0];
            py[l] = uavs[c0 + l].pos[1];
        }
        let nb = lane_select::<K_NEIGHBOURS>(n, rc2, |m, d2| {
            *d2 = lane_d2(&px, &py, uavs[m].pos);
            if !flying[m] {
                *d2 = [f32::INFINITY; L];
            } else if (c0..c0 + lanes).contains(&m) {
                d2[m - c0] = f32::INFINITY;
            }
        });
        let fa = lane_select::<K_FAULTS>(faults.len(), ro2, |i, d2| {
            *d2 = lane_d2(&px, &py, faults[i]);
        });
        let zo = lane_select::<K_ZONES>(zones.len(), ro2, |i, d2| {
            let z = &zones[i];
            for l in 0..L {
                let dx = px[l].clamp(z.x0, z.x1) - px[l];
                let dy = py[l].clamp(z.y0, z.y1) - py[l];
                d2[l] = dx * dx + dy * dy;
            }
        });
        for l in 0..lanes {
            let j = c0 + l;
            let o = obs_row(out, j)?;
            self.write(
                &uavs[j],
                &nb[l],
                neighbour_of(uavs),
                &fa[l],
                faults,
                &zo[l],
                zones,
                o,
            );
        }
        Ok(lanes)
    }

    fn comm2(&self) -> f32 {
        self.scale.comm_range_m * self.scale.comm_range_m
    }

    fn obs2(&self) -> f32 {
        self.scale.obs_radius_m * self.scale.obs_radius_m
    }

    /// Writes the layout from the selected candidates.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn write(
        &self,
        ego: &Ego,
        nb: &Nearest<K_NEIGHBOURS>,
        neighbour: impl Fn(u32) -> Neighbour,
        fa: &Nearest<K_FAULTS>,
        faults: &[Vec2],
        zo: &Nearest<K_ZONES>,
        zones: &[Rect],
        out: &mut [f32; OBS_DIM],
    ) {
        let p = ego.pos;
        out[0] = unit(2.0 * p[0] * self.inv_area - 1.0);
        out[1] = unit(2.0 * p[1] * self.inv_area - 1.0);
        out[2] = unit(ego.vel[0] * self.inv_vmax);
        out[3] = unit(ego.vel[1] * self.inv_vmax);
        out[4] = unit(2.0 * ego.energy_frac - 1.0);
        out[SELF_DIM..].fill(0.0);
        // Offsets of candidates that passed the range test are finite (a NaN
        // distance fails it), so their slots only need clamping against
        // rounding; velocities may still be NaN and keep the full check.
        let slots = &mut out[NEIGHBOURS_AT..FAULTS_AT];
        let half_inv_vmax = 0.5 * self.inv_vmax;
        for (slot, &i) in slots.chunks_exact_mut(NEIGHBOUR_SLOT).zip(nb.indices()) {
            let n = neighbour(i);
            slot[0] = 1.0;
            slot[1] = clamp1((n.pos[0] - p[0]) * self.inv_comm);
            slot[2] = clamp1((n.pos[1] - p[1]) * self.inv_comm);
            slot[3] = unit((n.vel[0] - ego.vel[0]) * half_inv_vmax);
            slot[4] = unit((n.vel[1] - ego.vel[1]) * half_inv_vmax);
        }
        let slots = &mut out[FAULTS_AT..ZONES_AT];
        if self.claims {
            // Local-greedy's rule: a fault is claimed when an observed
            // neighbour is strictly closer to it. Open ones first, each
            // part nearest first.
            let mut claimed = [false; K_FAULTS];
            for (c, &i) in claimed.iter_mut().zip(fa.indices()) {
                let f = faults[i as usize];
                let mine = d2(f, p);
                *c = nb.indices().iter().any(|&n| d2(f, neighbour(n).pos) < mine);
            }
            let order = fa
                .indices()
                .iter()
                .zip(claimed)
                .filter(|&(_, c)| !c)
                .chain(fa.indices().iter().zip(claimed).filter(|&(_, c)| c));
            for (slot, (&i, c)) in slots.chunks_exact_mut(FAULT_SLOT).zip(order) {
                let f = faults[i as usize];
                slot[0] = if c { CLAIMED } else { 1.0 };
                slot[1] = clamp1((f[0] - p[0]) * self.inv_obs);
                slot[2] = clamp1((f[1] - p[1]) * self.inv_obs);
            }
        } else {
            for (slot, &i) in slots.chunks_exact_mut(FAULT_SLOT).zip(fa.indices()) {
                let f = faults[i as usize];
                slot[0] = 1.0;
                slot[1] = clamp1((f[0] - p[0]) * self.inv_obs);
                slot[2] = clamp1((f[1] - p[1]) * self.inv_obs);
            }
        }
        let slots = &mut out[ZONES_AT..OBS_DIM];
        for (slot, &i) in slots.chunks_exact_mut(ZONE_SLOT).zip(zo.indices()) {
            let q = zones[i as usize].nearest_point(p);
            slot[0] = 1.0;
            slot[1] = clamp1((q[0] - p[0]) * self.inv_obs);
            slot[2] = clamp1((q[1] - p[1]) * self.inv_obs);
        }
    }

    /// The offset (m) of neighbour slot `k` from the UAV, if the slot is
    /// present: the inverse of the encoding, used to build the ego graph.
    pub fn neighbour_offset_m(&self, obs: &[f32; OBS_DIM], k: usize) -> Option<Vec2> {
        if !neighbour_present(obs, k) {
            return None;
        }
        let s = NEIGHBOURS_AT + k * NEIGHBOUR_SLOT;
        let r = self.scale.comm_range_m;
        Some([obs[s + 1] * r, obs[s + 2] * r])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const SCALE: ObsScale = ObsScale {
        area_m: 100.0,
        v_max_mps: 10.0,
        obs_radius_m: 30.0,
        comm_range_m: 50.0,
    };

    fn encode(ego: Ego, nb: &[Neighbour], faults: &[Vec2], zones: &[Rect]) -> [f32; OBS_DIM] {
        let mut out = [f32::NAN; OBS_DIM];
        ObsEncoder::new(SCALE).encode(&ego, nb, faults, zones, &mut out);
        out
    }

    #[test]
    fn layout_is_documented_size() {
        assert_eq!(OBS_DIM, 46);
        assert_eq!(FAULTS_AT, 25);
        assert_eq!(ZONES_AT, 40);
    }

    #[test]
    fn own_state_is_normalised() {
        let ego = Ego {
            pos: [25.0, 100.0],
            vel: [5.0, -10.0],
            energy_frac: 0.25,
        };
        let o = encode(ego, &[], &[], &[]);
        assert_eq!(&o[..5], &[-0.5, 1.0, 0.5, -1.0, -0.5]);
        assert!(o[5..].iter().all(|&v| v == 0.0), "empty slots are zero");
    }

    #[test]
    fn slots_are_nearest_first_and_ranged() {
        let ego = Ego {
            pos: [50.0, 50.0],
            ..Default::default()
        };
        let faults = [
            [50.0, 75.0], // 25 m
            [60.0, 50.0], // 10 m
            [90.0, 90.0], // out of range
            [50.0, 30.0], // 20 m
        ];
        let o = encode(ego, &[], &faults, &[]);
        let f = &o[FAULTS_AT..ZONES_AT];
        let want = [
            1.0,
            10.0 / 30.0,
            0.0,
            1.0,
            0.0,
            -20.0 / 30.0,
            1.0,
            0.0,
            25.0 / 30.0,
        ];
        for (got, want) in f[..9].iter().zip(want) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
        assert!(f[9..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn only_k_nearest_neighbours_are_kept() {
        let ego = Ego {
            pos: [0.0, 0.0],
            vel: [1.0, 0.0],
            energy_frac: 1.0,
        };
        let nb: [Neighbour; 6] = core::array::from_fn(|i| Neighbour {
            pos: [0.0, 45.0 - 5.0 * i as f32],
            vel: [1.0, 2.0],
        });
        let o = encode(ego, &nb, &[], &[]);
        let enc = ObsEncoder::new(SCALE);
        for k in 0..K_NEIGHBOURS {
            let off = enc.neighbour_offset_m(&o, k).unwrap();
            assert!((off[1] - (20.0 + 5.0 * k as f32)).abs() < 1e-4);
            let s = NEIGHBOURS_AT + k * NEIGHBOUR_SLOT;
            assert_eq!(o[s + 3], 0.0);
            assert_eq!(o[s + 4], 2.0 / 20.0);
        }
    }

    #[test]
    fn zones_use_their_nearest_point() {
        let ego = Ego {
            pos: [10.0, 10.0],
            ..Default::default()
        };
        let zones = [
            Rect::from_corners([20.0, 0.0], [30.0, 40.0]),
            Rect::from_corners([80.0, 80.0], [90.0, 90.0]),
        ];
        let o = encode(ego, &[], &[], &zones);
        assert_eq!(&o[ZONES_AT..], &[1.0, 10.0 / 30.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn claims_put_a_neighbours_faults_last() {
        let ego = Ego {
            pos: [50.0, 50.0],
            vel: [0.0, 0.0],
            energy_frac: 1.0,
        };
        // Fault a: 5 m east of me, 10 m from the neighbour: mine. Fault b:
        // 8 m west of me, 2 m from the neighbour: claimed. Fault c: 20 m
        // north of me, 22 m from the neighbour: mine.
        let nb = [Neighbour {
            pos: [40.0, 50.0],
            vel: [0.0, 0.0],
        }];
        let faults = [[55.0, 50.0], [42.0, 50.0], [50.0, 70.0]];
        let plain = encode(ego, &nb, &faults, &[]);
        let mut o = [f32::NAN; OBS_DIM];
        ObsEncoder::new(SCALE)
            .with_claims(true)
            .encode(&ego, &nb, &faults, &[], &mut o);
        let slot = |o: &[f32; OBS_DIM], k: usize| {
            let s = FAULTS_AT + k * FAULT_SLOT;
            [o[s], o[s + 1] * 30.0, o[s + 2] * 30.0]
        };
        // Plain: nearest first, a, b, c, all masks 1.
        assert_eq!(slot(&plain, 0), [1.0, 5.0, 0.0]);
        assert_eq!(slot(&plain, 1), [1.0, -8.0, 0.0]);
        // Claims: a, c (open, nearest first), then b with mask −1.
        assert_eq!(slot(&o, 0), [1.0, 5.0, 0.0]);
        assert_eq!(slot(&o, 1), [1.0, 0.0, 20.0]);
        assert_eq!(slot(&o, 2), [CLAIMED, -8.0, 0.0]);
        assert_eq!(slot(&o, 3), [0.0, 0.0, 0.0]);
        // Everything else is the plain layout.
        assert_eq!(o[..FAULTS_AT], plain[..FAULTS_AT]);
        assert_eq!(o[ZONES_AT..], plain[ZONES_AT..]);
        // Without a neighbour in range nothing is claimed.
        let far = [Neighbour {
            pos: [0.0, 0.0],
            vel: [0.0, 0.0],
        }];
        let mut o = [f32::NAN; OBS_DIM];
        ObsEncoder::new(SCALE)
            .with_claims(true)
            .encode(&ego, &far, &faults, &[], &mut o);
        assert_eq!(o, encode(ego, &far, &faults, &[]));
        assert!(ObsEncoder::for_flags(
            SCALE,
            crate::actor::ActorFlags {
                fault_claims: true,
                ..crate::actor::ActorFlags::ALL
            }
        )
        .claims());
    }

    /// `encode_swarm` equals `encode` for each UAV, bit for bit, with the
    /// other flying UAVs in index order as its neighbours.
    fn swarm_equals_one_by_one(
        egos: &[Ego],
        flying: &[bool],
        faults: &[Vec2],
        zones: &[Rect],
    ) -> Result<(), TestCaseError> {
        for claims in [false, true] {
            swarm_equals_one_by_one_with(egos, flying, faults, zones, claims)?;
        }
        Ok(())
    }

    fn swarm_equals_one_by_one_with(
        egos: &[Ego],
        flying: &[bool],
        faults: &[Vec2],
        zones: &[Rect],
        claims: bool,
    ) -> Result<(), TestCaseError> {
        let enc = ObsEncoder::new(SCALE).with_claims(claims);
        let mut all = std::vec![0.0f32; egos.len() * OBS_DIM];
        enc.encode_swarm(egos, flying, faults, zones, &mut all)
            .unwrap();
        for j in 0..egos.len() {
            let nb: std::vec::Vec<Neighbour> = (0..egos.len())
                .filter(|&m| m != j && flying[m])
                .map(|m| Neighbour {
                    pos: egos[m].pos,
                    vel: egos[m].vel,
                })
                .collect();
            let mut one = [f32::NAN; OBS_DIM];
            enc.encode(&egos[j], &nb, faults, zones, &mut one);
            let a: std::vec::Vec<u32> = all[j * OBS_DIM..(j + 1) * OBS_DIM]
                .iter()
                .map(|v| v.to_bits())
                .collect();
            let b: std::vec::Vec<u32> = one.iter().map(|v| v.to_bits()).collect();
            prop_assert_eq!(a, b);
        }
        Ok(())
    }

    proptest! {
        #[test]
        fn swarm_encoding_equals_one_by_one(
            uavs in proptest::collection::vec((0.0f32..100.0, 0.0f32..100.0, -10.0f32..10.0, any::<bool>()), 0..20),
            faults in proptest::collection::vec((0.0f32..100.0, 0.0f32..100.0), 0..30),
        ) {
            let egos: std::vec::Vec<Ego> = uavs.iter().map(|&(x, y, v, _)| Ego { pos: [x, y], vel: [v, -v], energy_frac: 0.5 }).collect();
            let flying: std::vec::Vec<bool> = uavs.iter().map(|u| u.3).collect();
            let faults: std::vec::Vec<Vec2> = faults.iter().map(|&(x, y)| [x, y]).collect();
            let zones = [Rect::from_corners([10.0, 10.0], [20.0, 30.0]), Rect::from_corners([60.0, 60.0], [70.0, 65.0]), Rect::from_corners([40.0, 0.0], [45.0, 5.0])];
            swarm_equals_one_by_one(&egos, &flying, &faults, &zones)?;
            let enc = ObsEncoder::new(SCALE);
            let mut all = std::vec![0.0f32; egos.len() * OBS_DIM];
            prop_assert_eq!(enc.encode_swarm(&egos, &flying[..flying.len().saturating_sub(1)], &faults, &zones, &mut all).is_err(), !egos.is_empty());
        }

        #[test]
        fn swarm_encoding_breaks_ties_like_one_by_one(
            uavs in proptest::collection::vec((0u8..6, 0u8..6, any::<bool>()), 0..20),
            faults in proptest::collection::vec((0u8..6, 0u8..6), 0..60),
        ) {
            // Points on a coarse grid: many candidates at equal distances,
            // and up to three selection rounds. Each UAV's velocity is its
            // index, so that neighbour slots taken in the wrong order show.
            let at = |x: u8, y: u8| [f32::from(x) * 9.0 + 3.0, f32::from(y) * 9.0 + 3.0];
            let egos: std::vec::Vec<Ego> = uavs.iter().enumerate().map(|(m, &(x, y, _))| Ego { pos: at(x, y), vel: [m as f32, 0.0], energy_frac: 0.5 }).collect();
            let flying: std::vec::Vec<bool> = uavs.iter().map(|u| u.2).collect();
            let faults: std::vec::Vec<Vec2> = faults.iter().map(|&(x, y)| at(x, y)).collect();
            let zones = [Rect::from_corners([12.0, 12.0], [21.0, 21.0]), Rect::from_corners([30.0, 12.0], [39.0, 21.0])];
            swarm_equals_one_by_one(&egos, &flying, &faults, &zones)?;
        }

        #[test]
        fn lane_argmin_equals_its_portable_form(
            rows in proptest::collection::vec(proptest::array::uniform8(prop_oneof![Just(f32::INFINITY), (0u8..4).prop_map(f32::from)]), 0..30),
            from in 0usize..6,
            gone in proptest::array::uniform8(0u32..32),
        ) {
            // Small integer values: ties everywhere. (On targets without
            // SSE4.1 both sides are the portable loop.)
            let mut a = rows.clone();
            let mut b = rows;
            let from = from.min(a.len());
            let x = lane_argmin(&mut a, from, &gone);
            let y = lane_argmin_portable(&mut b, from, &gone);
            prop_assert_eq!(x.1, y.1);
            prop_assert_eq!(x.0.map(f32::to_bits), y.0.map(f32::to_bits));
            prop_assert_eq!(a, b);
        }

        #[test]
        fn outputs_are_finite_and_in_range(
            px in proptest::num::f32::ANY, py in proptest::num::f32::ANY,
            vx in -100.0f32..100.0, e in proptest::num::f32::ANY,
            nb in proptest::collection::vec((-200.0f32..200.0, -200.0f32..200.0), 0..10),
            faults in proptest::collection::vec((proptest::num::f32::ANY, -200.0f32..200.0), 0..10),
        ) {
            let ego = Ego { pos: [px, py], vel: [vx, -vx], energy_frac: e };
            let nb: std::vec::Vec<Neighbour> = nb.iter().map(|&(x, y)| Neighbour { pos: [x, y], vel: [x, y] }).collect();
            let faults: std::vec::Vec<Vec2> = faults.iter().map(|&(x, y)| [x, y]).collect();
            let zones = [Rect::from_corners([10.0, 10.0], [20.0, 20.0])];
            let o = encode(ego, &nb, &faults, &zones);
            for v in o {
                prop_assert!(v.is_finite() && (-1.0..=1.0).contains(&v));
            }
        }
    }
}
