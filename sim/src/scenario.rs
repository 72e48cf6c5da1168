//! Scenario files: every parameter of the world, with the paper's Table I
//! as defaults; where the table is garbled or silent, the field's doc says
//! how it is read (docs/simulator.md gathers the readings).
//!
//! A scenario is a TOML file. Every table and field is optional except
//! `n_uavs` and `n_faults`; unknown fields are errors (a typo must not
//! silently fall back to a default). See `scenarios/3x8.toml` for a file
//! that spells out every field.

use serde::{Deserialize, Serialize};
use std::path::Path;
use swarmpilot_runtime::Rect;

/// Why a scenario could not be loaded. Every message names the field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario file {path}: {source}")]
    Io {
        /// The path given.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML did not parse or a field has the wrong type or is unknown.
    #[error("invalid scenario {origin}: {message}")]
    Parse {
        /// File path or built-in name.
        origin: String,
        /// The parser's message (names the key and the line).
        message: String,
    },
    /// A field parsed but its value is out of range.
    #[error("invalid scenario {origin}: field `{field}` {problem}")]
    Invalid {
        /// File path or built-in name.
        origin: String,
        /// Dotted path of the field, e.g. `uav.v_max_mps`.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A name that is neither a built-in scenario nor an existing file.
    #[error(
        "unknown scenario `{0}`: not a file, and the built-in scenarios are 3x8, 5x12, 8x20, 16x40"
    )]
    Unknown(String),
}

/// The world: area, altitude, time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct World {
    /// Side `L` of the square inspection area (m). Paper: 100.
    pub size_m: f32,
    /// Flight altitude `H` (m), fixed.
    pub altitude_m: f32,
    /// Duration `Δt` of one control step (s).
    pub dt_s: f32,
    /// Episode length `T` in steps.
    pub episode_steps: u32,
}

impl Default for World {
    fn default() -> Self {
        World {
            size_m: 100.0,
            altitude_m: 10.0,
            dt_s: 1.0,
            episode_steps: 80,
        }
    }
}

/// The UAVs: speed, battery, sensing and radio ranges.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Uav {
    /// Maximum speed `v_max` (m/s). Table I: 10.
    pub v_max_mps: f32,
    /// Initial energy `E_max` (J). Table I: 10 000.
    pub e_max_j: f32,
    /// Horizontal distance within which a UAV inspects a fault (m).
    pub sensing_range_m: f32,
    /// Radius within which faults and zones are observed (m).
    pub obs_radius_m: f32,
    /// The fault map is known (the paper's reading of eq. (11): relative
    /// positions to the fault points, no radius; in factory inspection the
    /// grouping prompt lists every open fault too). When true the
    /// observation radius is the area's diagonal `L·√2`, so the nearest
    /// open faults (and zones) are observed at any distance, normalised by
    /// that diagonal; `obs_radius_m` is then not used.
    pub fault_map_known: bool,
    /// Radius within which other UAVs are neighbours (m).
    pub comm_range_m: f32,
    /// Two UAVs closer than this collide (m).
    pub collision_distance_m: f32,
}

impl Default for Uav {
    fn default() -> Self {
        Uav {
            v_max_mps: 10.0,
            e_max_j: 10_000.0,
            sensing_range_m: 10.0,
            obs_radius_m: 30.0,
            fault_map_known: false,
            comm_range_m: 50.0,
            collision_distance_m: 2.0,
        }
    }
}

/// Rotary-wing propulsion model (Zeng, Xu, Zhang 2019; the paper's ref. 23).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Energy {
    /// Blade profile power in hover `P0` (W).
    pub p0_w: f32,
    /// Induced power in hover `Pi` (W).
    pub pi_w: f32,
    /// Rotor blade tip speed `U_tip` (m/s).
    pub u_tip_mps: f32,
    /// Mean rotor induced velocity in hover `v0` (m/s). The OCR reads 3; 4.03
    /// is ref. 23's value and the one consistent with `Pi`.
    pub v0_mps: f32,
    /// Fuselage drag ratio `d0`.
    pub d0: f32,
    /// Air density `ρ` (kg/m³).
    pub rho_kg_m3: f32,
    /// Rotor solidity `s`.
    pub solidity: f32,
    /// Rotor disc area `A` (m²).
    pub rotor_area_m2: f32,
}

impl Default for Energy {
    fn default() -> Self {
        Energy {
            p0_w: 79.86,
            pi_w: 88.63,
            u_tip_mps: 120.0,
            v0_mps: 4.03,
            d0: 0.6,
            rho_kg_m3: 1.225,
            solidity: 0.05,
            rotor_area_m2: 0.503,
        }
    }
}

/// UAV-to-device radio link, eq. (5)–(8).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Radio {
    /// Bandwidth `B` (Hz). Table I: 1 MHz.
    pub bandwidth_hz: f64,
    /// Transmit power `P_t` (W). Table I: 0.1.
    pub tx_power_w: f64,
    /// Noise power `σ²` (W). Table I as read: 1e-18.
    pub noise_w: f64,
    /// LoS probability `Pr_LoS` of a link no wall cuts. Table I: 0.7.
    pub pr_los: f64,
    /// Carrier frequency of the free-space loss (Hz). The paper is silent.
    pub carrier_hz: f64,
    /// Excess loss over free space in LoS, `η_LoS` (dB; Al-Hourani et al.).
    pub eta_los_db: f64,
    /// Excess loss over free space in NLoS, `η_NLoS` (dB).
    pub eta_nlos_db: f64,
}

impl Default for Radio {
    fn default() -> Self {
        Radio {
            bandwidth_hz: 1e6,
            tx_power_w: 0.1,
            noise_w: 1e-18,
            pr_los: 0.7,
            carrier_hz: 2.4e9,
            eta_los_db: 1.0,
            eta_nlos_db: 20.0,
        }
    }
}

/// Inspection data and workload.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Inspection {
    /// Data `M0` uploaded per inspected fault (bit). Table I's "1 × 10⁴" is
    /// read as kbit (10 Mbit): as bits an upload would take well under a
    /// millisecond and the inspection time (9c) would vanish; 10 Mbit takes
    /// ≈ 0.3 s at the sensing range.
    pub data_bits: f64,
    /// Per-UAV cap `T_max` on accumulated inspection time, (9c) (s).
    pub t_max_s: f32,
}

impl Default for Inspection {
    fn default() -> Self {
        Inspection {
            data_bits: 1e7,
            t_max_s: 20.0,
        }
    }
}

/// Reward (10) weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Reward {
    /// `w1`, per second of pending inspection delay averaged over faults
    /// (the paper gives no value): 20.0, since results/quality/reward (it
    /// cut MAPPO's delay by 2–4 % against 3.0, the default from
    /// results/quality, which had cut it by 12–18 % against 0.1, the first
    /// reading, where a fault's bonus w2 dwarfed the time taken).
    pub w_delay: f32,
    /// `w2`, per fault newly inspected.
    pub w_coverage: f32,
    /// `w3`, per collision and per blocked zone entry.
    pub w_penalty: f32,
}

impl Default for Reward {
    fn default() -> Self {
        Reward {
            w_delay: 20.0,
            w_coverage: 10.0,
            w_penalty: 1.0,
        }
    }
}

/// A restricted high-voltage zone: an axis-aligned rectangle UAVs may not
/// enter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Zone {
    /// West edge (m).
    pub x0: f32,
    /// South edge (m).
    pub y0: f32,
    /// East edge (m).
    pub x1: f32,
    /// North edge (m).
    pub y1: f32,
}

impl Zone {
    /// The zone as a rectangle.
    pub fn rect(&self) -> Rect {
        Rect::from_corners([self.x0, self.y0], [self.x1, self.y1])
    }
}

/// A wall between workshops: a vertical segment from `(x0, y0)` to
/// `(x1, y1)`, `height_m` tall. UAVs fly over it at altitude `H` (a wall at
/// least `H` tall is rejected); it cuts the line of sight of a UAV-device link
/// whose straight path passes below its top.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wall {
    /// First end, x (m).
    pub x0: f32,
    /// First end, y (m).
    pub y0: f32,
    /// Second end, x (m).
    pub x1: f32,
    /// Second end, y (m).
    pub y1: f32,
    /// Height (m); must be below the flight altitude.
    #[serde(default = "default_wall_height")]
    pub height_m: f32,
}

fn default_wall_height() -> f32 {
    6.0
}

/// A complete scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, e.g. `3x8`.
    #[serde(default)]
    pub name: String,
    /// Number of UAVs `N_u`.
    pub n_uavs: usize,
    /// Number of fault points `N_f`.
    pub n_faults: usize,
    /// Area, altitude and time.
    #[serde(default)]
    pub world: World,
    /// UAV properties.
    #[serde(default)]
    pub uav: Uav,
    /// Propulsion energy model.
    #[serde(default)]
    pub energy: Energy,
    /// Radio model.
    #[serde(default)]
    pub radio: Radio,
    /// Inspection data and workload cap.
    #[serde(default)]
    pub inspection: Inspection,
    /// Reward weights.
    #[serde(default)]
    pub reward: Reward,
    /// Restricted zones (fixed layout of the factory).
    #[serde(default)]
    pub zones: Vec<Zone>,
    /// Walls between workshops (fixed layout).
    #[serde(default)]
    pub walls: Vec<Wall>,
}

/// The scenarios shipped in `scenarios/`, compiled in so that
/// `--scenario 3x8` works from any directory.
pub const BUILTIN: &[(&str, &str)] = &[
    ("3x8", include_str!("../../scenarios/3x8.toml")),
    ("5x12", include_str!("../../scenarios/5x12.toml")),
    ("8x20", include_str!("../../scenarios/8x20.toml")),
    ("16x40", include_str!("../../scenarios/16x40.toml")),
];

/// Most UAVs a scenario may hold (ids travel as `u8` in traces and plans).
pub const MAX_UAVS: usize = 64;
/// Most faults a scenario may hold.
pub const MAX_FAULTS: usize = 256;

impl Scenario {
    /// Parses a scenario from TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e: toml::de::Error| {
            let at = e.span().map(|span| {
                let before = &text[..span.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let line_start = before.rfind('\n').map_or(0, |i| i + 1);
                let col = before.len() - line_start + 1;
                let src: String = text[line_start..]
                    .lines()
                    .next()
                    .unwrap_or("")
                    .trim()
                    .chars()
                    .filter(|c| !c.is_control())
                    .take(80)
                    .collect();
                format!("line {line}, column {col} (`{src}`): ")
            });
            ScenarioError::Parse {
                origin: origin.to_string(),
                message: format!("{}{}", at.unwrap_or_default(), e.message().trim_end()),
            }
        })?;
        if s.name.is_empty() {
            s.name = origin.to_string();
        }
        s.validate(origin)?;
        Ok(s)
    }

    /// Reads and validates a scenario file.
    pub fn from_file(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut s = Self::from_toml(&text, &path.display().to_string())?;
        if s.name == path.display().to_string() {
            s.name = stem;
        }
        Ok(s)
    }

    /// A built-in scenario by name (`3x8`, `5x12`, `8x20`, `16x40`), or a
    /// scenario file by path.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        if let Some((name, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::from_toml(text, name);
        }
        let path = Path::new(name_or_path);
        if path.exists() {
            return Self::from_file(path);
        }
        Err(ScenarioError::Unknown(name_or_path.to_string()))
    }

    /// The scenario as a scenario file: every key written out, so that it
    /// loads back to an equal scenario whatever today's defaults are.
    pub fn to_toml(&self) -> String {
        format!(
            "# swarmpilot scenario {:?}: every key, as resolved.\n\n{}",
            self.name,
            toml::to_string(self).expect("a scenario serialises")
        )
    }

    /// This scenario with some of its fields replaced: `overrides` is a
    /// TOML table shaped like a scenario file (tables merge key by key,
    /// other values replace), checked like a file; `origin` names the
    /// result in errors. Study arms and the Python package use it.
    pub fn with_overrides(
        &self,
        overrides: &toml::Table,
        origin: &str,
    ) -> Result<Self, ScenarioError> {
        if overrides.is_empty() {
            return Ok(self.clone());
        }
        let parse = |message: String| ScenarioError::Parse {
            origin: origin.to_string(),
            message,
        };
        let mut t = toml::Table::try_from(self).map_err(|e| parse(e.to_string()))?;
        merge_toml(&mut t, overrides);
        let text = toml::to_string(&t).map_err(|e| parse(e.to_string()))?;
        Self::from_toml(&text, origin)
    }

    /// Checks every value range; the error names the first bad field.
    pub fn validate(&self, origin: &str) -> Result<(), ScenarioError> {
        let bad = |field: &str, problem: String| ScenarioError::Invalid {
            origin: origin.to_string(),
            field: field.to_string(),
            problem,
        };
        let pos = |field: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("must be a positive number, got {v}")))
            }
        };
        let nonneg = |field: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("must be a number ≥ 0, got {v}")))
            }
        };
        if self.n_uavs == 0 || self.n_uavs > MAX_UAVS {
            return Err(bad(
                "n_uavs",
                format!("must be in 1..={MAX_UAVS}, got {}", self.n_uavs),
            ));
        }
        if self.n_faults == 0 || self.n_faults > MAX_FAULTS {
            return Err(bad(
                "n_faults",
                format!("must be in 1..={MAX_FAULTS}, got {}", self.n_faults),
            ));
        }
        let w = &self.world;
        pos("world.size_m", w.size_m as f64)?;
        pos("world.altitude_m", w.altitude_m as f64)?;
        pos("world.dt_s", w.dt_s as f64)?;
        if w.episode_steps == 0 || w.episode_steps > 100_000 {
            return Err(bad(
                "world.episode_steps",
                format!("must be in 1..=100000, got {}", w.episode_steps),
            ));
        }
        let u = &self.uav;
        pos("uav.v_max_mps", u.v_max_mps as f64)?;
        pos("uav.e_max_j", u.e_max_j as f64)?;
        pos("uav.sensing_range_m", u.sensing_range_m as f64)?;
        pos("uav.obs_radius_m", u.obs_radius_m as f64)?;
        pos("uav.comm_range_m", u.comm_range_m as f64)?;
        nonneg("uav.collision_distance_m", u.collision_distance_m as f64)?;
        let e = &self.energy;
        nonneg("energy.p0_w", e.p0_w as f64)?;
        nonneg("energy.pi_w", e.pi_w as f64)?;
        pos("energy.u_tip_mps", e.u_tip_mps as f64)?;
        pos("energy.v0_mps", e.v0_mps as f64)?;
        nonneg("energy.d0", e.d0 as f64)?;
        nonneg("energy.rho_kg_m3", e.rho_kg_m3 as f64)?;
        nonneg("energy.solidity", e.solidity as f64)?;
        nonneg("energy.rotor_area_m2", e.rotor_area_m2 as f64)?;
        let r = &self.radio;
        pos("radio.bandwidth_hz", r.bandwidth_hz)?;
        pos("radio.tx_power_w", r.tx_power_w)?;
        pos("radio.noise_w", r.noise_w)?;
        pos("radio.carrier_hz", r.carrier_hz)?;
        nonneg("radio.eta_los_db", r.eta_los_db)?;
        nonneg("radio.eta_nlos_db", r.eta_nlos_db)?;
        if !(0.0..=1.0).contains(&r.pr_los) {
            return Err(bad(
                "radio.pr_los",
                format!("must be in [0, 1], got {}", r.pr_los),
            ));
        }
        pos("inspection.data_bits", self.inspection.data_bits)?;
        pos("inspection.t_max_s", self.inspection.t_max_s as f64)?;
        nonneg("reward.w_delay", self.reward.w_delay as f64)?;
        nonneg("reward.w_coverage", self.reward.w_coverage as f64)?;
        nonneg("reward.w_penalty", self.reward.w_penalty as f64)?;
        let l = w.size_m;
        let mut zone_area = 0.0;
        for (i, z) in self.zones.iter().enumerate() {
            let f = format!("zones[{i}]");
            for v in [z.x0, z.y0, z.x1, z.y1] {
                if !v.is_finite() || !(0.0..=l).contains(&v) {
                    return Err(bad(&f, format!("corners must lie in [0, {l}], got {v}")));
                }
            }
            if z.x1 <= z.x0 || z.y1 <= z.y0 {
                return Err(bad(&f, "must have x0 < x1 and y0 < y1".into()));
            }
            zone_area += z.rect().area();
        }
        if zone_area > 0.5 * l * l {
            return Err(bad(
                "zones",
                format!("cover {zone_area} m², more than half the area; UAVs and faults need room"),
            ));
        }
        for (i, wall) in self.walls.iter().enumerate() {
            let f = format!("walls[{i}]");
            for v in [wall.x0, wall.y0, wall.x1, wall.y1] {
                if !v.is_finite() || !(0.0..=l).contains(&v) {
                    return Err(bad(&f, format!("ends must lie in [0, {l}], got {v}")));
                }
            }
            if !(wall.height_m.is_finite() && wall.height_m > 0.0 && wall.height_m < w.altitude_m) {
                return Err(bad(
                    &format!("{f}.height_m"),
                    format!(
                        "must be in (0, world.altitude_m = {}), got {}",
                        w.altitude_m, wall.height_m
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The zones as rectangles.
    pub fn zone_rects(&self) -> Vec<Rect> {
        self.zones.iter().map(Zone::rect).collect()
    }

    /// The episode length in seconds, `T·Δt`: the delay a fault never
    /// inspected counts for.
    pub fn episode_s(&self) -> f32 {
        self.world.episode_steps as f32 * self.world.dt_s
    }

    /// The scales the observation encoder normalises with.
    pub fn obs_scale(&self) -> swarmpilot_runtime::ObsScale {
        swarmpilot_runtime::ObsScale {
            area_m: self.world.size_m,
            v_max_mps: self.uav.v_max_mps,
            obs_radius_m: self.observation_radius_m(),
            comm_range_m: self.uav.comm_range_m,
        }
    }

    /// The radius within which faults and zones are observed (m):
    /// `obs_radius_m`, or the area's diagonal when the fault map is known.
    pub fn observation_radius_m(&self) -> f32 {
        if self.uav.fault_map_known {
            self.world.size_m * core::f32::consts::SQRT_2
        } else {
            self.uav.obs_radius_m
        }
    }
}

/// Merges `over` into `base`: tables key by key, other values replaced
/// (the overrides of [`Scenario::with_overrides`], and of study arms' configs).
pub fn merge_toml(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_toml(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn to_toml_writes_every_key_and_loads_back_equal() {
        for (name, _) in super::BUILTIN {
            let sc = super::Scenario::load(name).unwrap();
            let text = sc.to_toml();
            let back = super::Scenario::from_toml(&text, name).unwrap();
            assert_eq!(back, sc, "{name}");
            // Every key: the file parsed as a bare table holds every
            // section a scenario has.
            let t: toml::Table = toml::from_str(&text).unwrap();
            for k in [
                "name",
                "world",
                "uav",
                "energy",
                "radio",
                "inspection",
                "reward",
            ] {
                assert!(t.contains_key(k), "{name}: {k} missing");
            }
        }
    }

    use super::*;

    #[test]
    fn builtins_load_with_table_one_defaults() {
        for (name, _) in BUILTIN {
            let s = Scenario::load(name).unwrap();
            assert_eq!(&s.name, name);
            assert_eq!(s.energy, Energy::default());
            assert_eq!(s.world.size_m, 100.0);
            assert!(!s.zones.is_empty() && !s.walls.is_empty());
        }
        let s = Scenario::load("8x20").unwrap();
        assert_eq!((s.n_uavs, s.n_faults), (8, 20));
    }

    #[test]
    fn errors_name_the_field() {
        let e = Scenario::from_toml("n_uavs = 3\nn_faults = 8\n[uav]\nv_max_mps = -1.0\n", "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("uav.v_max_mps"), "{e}");
        let e = Scenario::from_toml("n_uavs = 3\nn_faults = 8\n[uav]\nvmax = 1.0\n", "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("vmax"), "{e}");
        let e = Scenario::from_toml("n_faults = 8\n", "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("n_uavs"), "{e}");
        let e = Scenario::from_toml(
            "n_uavs = 1\nn_faults = 1\n[[zones]]\nx0 = 5.0\ny0 = 5.0\nx1 = 1.0\ny1 = 9.0\n",
            "t",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("zones[0]"), "{e}");
        assert!(matches!(
            Scenario::load("nope"),
            Err(ScenarioError::Unknown(_))
        ));
    }

    #[test]
    fn a_known_fault_map_observes_faults_at_any_distance() {
        use swarmpilot_runtime::obs::{Ego, ObsEncoder, FAULTS_AT, OBS_DIM};
        let mut sc = Scenario::load("3x8").unwrap();
        let far = [[95.0f32, 95.0]];
        let ego = Ego {
            pos: [5.0, 5.0],
            ..Default::default()
        };
        let observe = |sc: &Scenario| {
            let mut o = [0.0f32; OBS_DIM];
            ObsEncoder::new(sc.obs_scale()).encode(&ego, &[], &far, &[], &mut o);
            o
        };
        assert_eq!(observe(&sc)[FAULTS_AT], 0.0, "127 m away: beyond 30 m");
        sc.uav.fault_map_known = true;
        assert!((sc.observation_radius_m() - 100.0 * 2f32.sqrt()).abs() < 1e-3);
        let o = observe(&sc);
        assert_eq!(o[FAULTS_AT], 1.0, "observed with the map known");
        assert!((o[FAULTS_AT + 1] - 90.0 / (100.0 * 2f32.sqrt())).abs() < 1e-5);
    }
}
