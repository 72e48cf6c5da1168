//! `swarmpilot-bridge`: fly MAVLink vehicles with the runtime's int8 actor.
//!
//! ```text
//! swarmpilot-bridge --blob policy.blob --scenario 3x8 --seed 0 \
//!     [--base-port 14540] [--rate 1] [--report bridge.json]
//! ```
//! Vehicle `i` (system `i + 1`) is heard on `127.0.0.1:base-port + i`.
//!
//! Exit status (the report's `outcome` and `exit_code` say the same, with
//! a reason per vehicle):
//! - 0: the mission ran and every vehicle landed or was lost;
//! - 1: stopped by a signal first;
//! - 2: bad input (arguments, blob, scenario, state file);
//! - 3: nothing flew: no vehicle ever took off (every vehicle refused,
//!   lost or silent before the mission);
//! - 4: `--max-time` ran out with the mission unfinished;
//! - 5: no vehicle was heard within `--connect-timeout`.

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use swarmpilot_bridge::bridge::{self, BridgeConfig};
use swarmpilot_bridge::fence::{FenceAction, FenceSettings};
use swarmpilot_bridge::geo::Anchor;
use swarmpilot_bridge::link::read_signing_key;
use swarmpilot_runtime::policy::Policy;
use swarmpilot_sim::grouping::{Grouper, HeuristicGrouper};
use swarmpilot_sim::Scenario;

/// The companion-computer side of a swarmpilot mission.
#[derive(Debug, Parser)]
#[command(name = "swarmpilot-bridge", version, about)]
struct Args {
    /// Policy blob (`swarmpilot export`).
    #[arg(long)]
    blob: PathBuf,
    /// Scenario: a built-in name or a TOML file (the mission's area, zones
    /// and, with the seed, its device map).
    #[arg(long, default_value = "3x8")]
    scenario: String,
    /// Layout seed of the mission (the device map).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Vehicle i is heard on 127.0.0.1:(base-port + i).
    #[arg(long, default_value_t = 14540)]
    base_port: u16,
    /// Control ticks per second. The policy was trained at one decision per
    /// Δt of vehicle time: with a SITL at --speedup X use X/Δt.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Setpoints per second to each vehicle, from before the mode switch
    /// until landing (PX4's OFFBOARD needs more than 2 Hz of vehicle time;
    /// with a SITL at --speedup X, use 10·X).
    #[arg(long, default_value_t = 10.0)]
    stream_rate: f64,
    /// Where the mission area is: LAT,LON,ALT or LAT,LON,ALT,ROTATION of its south-west
    /// corner (degrees, metres AMSL, bearing of its y axis in degrees).
    /// Each vehicle's telemetry is placed in the area from its own origin
    /// (GPS_GLOBAL_ORIGIN) through it. Default: the SITL's default.
    #[arg(long, value_parser = Anchor::parse)]
    anchor: Option<Anchor>,
    /// The bridge's MAVLink system id (ArduCopter's GCS failsafe watches
    /// SYSID_MYGCS only: set it to this id where that failsafe is wanted).
    #[arg(long, default_value_t = swarmpilot_bridge::bridge::BRIDGE_SYSTEM_ID)]
    system_id: u8,
    /// Write the bridge's view of the mission here (JSON).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Mission journal: a bridge restarted with the same file (same
    /// scenario, seed and blob) goes on with the unfinished mission, taking
    /// over the vehicles where they are; written atomically as it goes.
    #[arg(long)]
    state: Option<PathBuf>,
    /// A vehicle silent this long is lost (s).
    #[arg(long, default_value_t = 3.0)]
    lost_after: f64,
    /// Wait this long for the first heartbeat (s).
    #[arg(long, default_value_t = 30.0)]
    connect_timeout: f64,
    /// Resend unanswered commands after this long (s).
    #[arg(long, default_value_t = 0.5)]
    retry: f64,
    /// Give up after this long (s).
    #[arg(long, default_value_t = 3600.0)]
    max_time: f64,
    /// MAVLink 2 signing key file (32 bytes, or 64 hex digits).
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// Group with an LLM at mission start: a TOML file with an `[llm]` table
    /// (the trainer's `[llm]` settings: base_url, model, api_key_env, …);
    /// the heuristic grouper stays the fallback.
    #[cfg(feature = "llm")]
    #[arg(long)]
    llm_config: Option<PathBuf>,
    /// Print phase changes and the vehicles' STATUSTEXTs.
    #[arg(long, short)]
    verbose: bool,
    /// Send the policy's setpoints unfiltered (experiments only): by
    /// default each passes the runtime's safety filter, which keeps the
    /// vehicles 2× the collision distance apart over the next control
    /// interval, out of the zones and in the area (the report's `safety`
    /// counts how often it acted).
    #[arg(long)]
    no_safety: bool,
    /// Upload no geofence (and leave the autopilots' fence parameters as
    /// they are): by default each vehicle gets the area as an inclusion
    /// polygon and every restricted zone as an exclusion polygon through
    /// the mission protocol, read back and enforced, before it arms.
    #[arg(long)]
    no_fence: bool,
    /// What the autopilot does at a fence breach: hold (PX4 Hold,
    /// ArduCopter Brake), rtl, or report only.
    #[arg(long, value_enum, default_value_t = FenceAction::Hold)]
    fence_action: FenceAction,
    /// How far the fence lies outside each zone (m; the default is the
    /// zone's edge plus the items' 1 cm rounding, for an autopilot that
    /// checks ahead, as PX4's GF_PREDICT). The area's inclusion polygon
    /// lies 2 m outside it.
    #[arg(long, default_value_t = swarmpilot_bridge::fence::DEFAULT_FENCE_MARGIN_M)]
    fence_margin: f32,
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("swarmpilot-bridge: {e}");
            ExitCode::from(2)
        }
    }
}

/// The grouper of the mission start: the heuristic one, or with feature
/// `llm` and `--llm-config` the LLM one.
fn grouper(a: &Args) -> Result<Box<dyn Grouper>, String> {
    #[cfg(feature = "llm")]
    if let Some(p) = &a.llm_config {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct File {
            llm: swarmpilot_llm::LlmConfig,
        }
        let text =
            std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
        let f: File = toml::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
        let g = swarmpilot_llm::LlmGrouper::new(f.llm)?;
        return Ok(Box::new(g));
    }
    let _ = a;
    Ok(Box::new(HeuristicGrouper))
}

fn seconds(name: &str, v: f64) -> Result<Duration, String> {
    if v.is_finite() && v > 0.0 && v < 1e7 {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(format!(
            "{name} must be a positive number of seconds, got {v}"
        ))
    }
}

/// Flies the mission; `Ok(exit status)` of how it ended.
fn run(a: Args) -> Result<u8, String> {
    let sc = Scenario::load(&a.scenario).map_err(|e| e.to_string())?;
    let bytes =
        std::fs::read(&a.blob).map_err(|e| format!("cannot read {}: {e}", a.blob.display()))?;
    let policy = Policy::from_bytes(&bytes)
        .map_err(|e| format!("{}: not a valid policy blob: {e}", a.blob.display()))?;
    if !(a.rate.is_finite() && a.rate > 0.0 && a.rate <= 1000.0) {
        return Err(format!("--rate must be in (0, 1000] Hz, got {}", a.rate));
    }
    if u32::from(a.base_port) + sc.n_uavs as u32 > 65536 {
        return Err(format!(
            "--base-port {} leaves no room for {} vehicles",
            a.base_port, sc.n_uavs
        ));
    }
    let signing_key = match &a.signing_key {
        Some(p) => Some(read_signing_key(p).map_err(|e| e.to_string())?),
        None => None,
    };
    if !(a.stream_rate.is_finite() && a.stream_rate > 2.0) {
        return Err(format!(
            "--stream-rate {}: expected more than 2 setpoints per second",
            a.stream_rate
        ));
    }
    if a.system_id == 0 {
        return Err("--system-id 0 is the broadcast id".into());
    }
    if !(a.fence_margin.is_finite() && (0.0..=10.0).contains(&a.fence_margin)) {
        return Err(format!(
            "--fence-margin must be in [0, 10] m, got {}",
            a.fence_margin
        ));
    }
    let cfg = BridgeConfig {
        base_port: a.base_port,
        rate_hz: a.rate,
        stream_hz: a.stream_rate,
        anchor: a.anchor.unwrap_or_default(),
        system_id: a.system_id,
        lost_after: seconds("--lost-after", a.lost_after)?,
        connect_timeout: seconds("--connect-timeout", a.connect_timeout)?,
        retry: seconds("--retry", a.retry)?,
        max_wall: seconds("--max-time", a.max_time)?,
        signing_key,
        report: a.report.clone(),
        state: a.state.clone(),
        verbose: a.verbose,
        safety: !a.no_safety,
        fence: (!a.no_fence).then_some(FenceSettings {
            action: a.fence_action,
            margin_m: a.fence_margin,
        }),
        ..BridgeConfig::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .map_err(|e| format!("cannot install the SIGINT/SIGTERM handler: {e}"))?;
    }
    eprintln!(
        "swarmpilot-bridge: blob {} (crc {:08x}), {} vehicles of {} (seed {}) on 127.0.0.1:{}.., {} Hz",
        a.blob.display(),
        policy.info().crc32,
        sc.n_uavs,
        sc.name,
        a.seed,
        a.base_port,
        a.rate
    );
    let mut grouper = grouper(&a)?;
    let r = bridge::run(&policy, grouper.as_mut(), &sc, a.seed, &cfg, &stop)
        .map_err(|e| e.to_string())?;
    let lost: Vec<u8> = r
        .vehicles
        .iter()
        .filter(|v| v.lost)
        .map(|v| v.system_id)
        .collect();
    eprintln!(
        "swarmpilot-bridge: {:?}: groups from {}, coverage {:.3} ({}/{}), mean delay {:.2} s, energy {:.0} J, {} setpoints, actor {:.1} µs/step, {}{}{}",
        r.outcome,
        r.grouping_source.unwrap_or("-"),
        r.coverage_rate,
        r.inspected,
        r.n_faults,
        r.mean_inspection_delay_s,
        r.energy_j,
        r.setpoints,
        r.actor_us,
        if r.safety.enabled {
            format!(
                "safety filter changed {} of {} decisions",
                r.safety.changed, r.safety.decisions
            )
        } else {
            "no safety filter".to_string()
        },
        match r.fence {
            Some(_) => format!(", fence breaches {}", r.fence_breaches),
            None => ", no fence".to_string(),
        },
        if lost.is_empty() {
            String::new()
        } else {
            format!(", lost vehicles {lost:?}")
        }
    );
    for v in &r.vehicles {
        if let Some(why) = &v.reason {
            eprintln!("swarmpilot-bridge: vehicle {}: {why}", v.system_id);
        }
    }
    if r.exit_code != 0 {
        eprintln!(
            "swarmpilot-bridge: exit {} ({:?}){}",
            r.exit_code,
            r.outcome,
            a.report
                .as_ref()
                .map(|p| format!(", see {}", p.display()))
                .unwrap_or_default()
        );
    }
    Ok(r.exit_code)
}
