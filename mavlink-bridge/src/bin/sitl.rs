//! `swarmpilot-sitl`: one simulated MAVLink vehicle per UAV of a scenario.
//!
//! ```text
//! swarmpilot-sitl --scenario 3x8 --seed 0 [--speedup 10] [--base-port 14540] \
//!     [--autopilot px4[,ardupilot…]] [--uptime 60] [--reboot 2@15] \
//!     [--report truth.json] [--exit-when-done]
//! ```
//! Vehicle `i` is system `i + 1`, component 1, and sends to
//! `127.0.0.1:base-port + i`.

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use swarmpilot_bridge::link::read_signing_key;
use swarmpilot_bridge::modes::Autopilot;
use swarmpilot_bridge::sitl::{self, Anchor, Injection, RunOptions, Sitl, SitlConfig};
use swarmpilot_sim::Scenario;

/// Simulated vehicles that ground stations and the bridge talk to.
#[derive(Debug, Parser)]
#[command(name = "swarmpilot-sitl", version, about)]
struct Args {
    /// Scenario: a built-in name (3x8, 5x12, 8x20, 16x40) or a TOML file.
    #[arg(long, default_value = "3x8")]
    scenario: String,
    /// Layout seed: launch points and faults of the simulator's episode 0.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Simulated seconds per wall-clock second (failsafe timers and
    /// telemetry rates scale with it).
    #[arg(long, default_value_t = 1.0)]
    speedup: f64,
    /// Vehicle i sends to 127.0.0.1:(base-port + i).
    #[arg(long, default_value_t = 14540)]
    base_port: u16,
    /// Also talk to a ground station on 127.0.0.1:PORT (all vehicles on one
    /// link, as PX4's SITL does; QGroundControl and MAVProxy listen on 14550).
    #[arg(long)]
    gcs_port: Option<u16>,
    /// Write the ground truth here (JSON) when the mission is done and on exit.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Exit once the mission has started (a first setpoint that moves a
    /// vehicle) and every vehicle that flew has landed or disarmed.
    #[arg(long)]
    exit_when_done: bool,
    /// Autopilot to impersonate (mode numbers and autopilot id). A list
    /// (`px4,ardupilot`) makes a mixed fleet: vehicle i gets entry i mod
    /// its length.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "ardupilot")]
    autopilot: Vec<Autopilot>,
    /// The vehicles have been up this long when the SITL starts (s): with at
    /// least --boot-time their pre-arm checks pass and their streams flow
    /// at the defaults, as when the bridge starts long after the autopilots.
    #[arg(long, default_value_t = 0.0)]
    uptime: f32,
    /// Where the area's south-west corner is: LAT,LON,ALT or LAT,LON,ALT,ROTATION
    /// (degrees, metres AMSL, bearing of the area's y axis in degrees).
    #[arg(long, alias = "home", value_parser = Anchor::parse)]
    anchor: Option<Anchor>,
    /// The permissive vehicle of earlier versions: ready at boot, one shared
    /// local origin, exact altitude, packed PX4 modes, any stream rate, RTL
    /// around the zones. Without it each vehicle behaves as the autopilot it
    /// impersonates (see the crate's documentation).
    #[arg(long)]
    lenient: bool,
    /// Strict: seconds after boot before GPS, EKF origin and home are ready.
    #[arg(long, default_value_t = 3.0)]
    boot_time: f32,
    /// Strict ArduCopter: system id whose heartbeats count for the GCS
    /// failsafe (SYSID_MYGCS).
    #[arg(long, default_value_t = 255)]
    sysid_mygcs: u8,
    /// No ground-station heartbeat for this long while flying: return to launch (s).
    #[arg(long, default_value_t = 5.0)]
    gcs_timeout: f32,
    /// No setpoint for this long in guided: hold position (s).
    #[arg(long, default_value_t = 3.0)]
    setpoint_timeout: f32,
    /// MAVLink 2 signing key file (32 bytes, or 64 hex digits).
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// Kill vehicle SYS at mission time T (SYS@T, seconds from the first
    /// setpoint): it crashes and falls silent.
    #[arg(long, value_parser = parse_kill)]
    kill: Vec<Injection>,
    /// Reboot vehicle SYS at mission time T (SYS@T): it is put down where it
    /// is, disarmed, silent for 2 s, then boots again (new boot time, EKF
    /// origin and home where it stands, default streams).
    #[arg(long, value_parser = parse_reboot)]
    reboot: Vec<Injection>,
    /// Cut vehicle SYS's link from mission time T0 to T1 (SYS@T0-T1); it keeps flying.
    #[arg(long, value_parser = parse_outage)]
    outage: Vec<Injection>,
    /// Stop after this much simulated time (s).
    #[arg(long)]
    max_time: Option<f32>,
}

fn parse_sys_at(s: &str) -> Result<(u8, &str), String> {
    let (sys, rest) = s
        .split_once('@')
        .ok_or_else(|| format!("{s:?}: expected SYS@TIME"))?;
    let sys: u8 = sys.parse().map_err(|e| format!("system id {sys:?}: {e}"))?;
    Ok((sys, rest))
}

fn parse_time(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(t) if t.is_finite() && t >= 0.0 => Ok(t),
        _ => Err(format!("time {s:?}: expected seconds >= 0")),
    }
}

fn parse_kill(s: &str) -> Result<Injection, String> {
    let (sys, t) = parse_sys_at(s)?;
    Ok(Injection::Kill {
        sys,
        at_s: parse_time(t)?,
    })
}

fn parse_reboot(s: &str) -> Result<Injection, String> {
    let (sys, t) = parse_sys_at(s)?;
    Ok(Injection::Reboot {
        sys,
        at_s: parse_time(t)?,
    })
}

fn parse_outage(s: &str) -> Result<Injection, String> {
    let (sys, span) = parse_sys_at(s)?;
    let (a, b) = span
        .split_once('-')
        .ok_or_else(|| format!("{s:?}: expected SYS@T0-T1"))?;
    let (from_s, to_s) = (parse_time(a)?, parse_time(b)?);
    if to_s <= from_s {
        return Err(format!("{s:?}: the outage must end after it starts"));
    }
    Ok(Injection::Outage { sys, from_s, to_s })
}

fn main() -> ExitCode {
    let a = Args::parse();
    match run(a) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swarmpilot-sitl: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(a: Args) -> Result<(), String> {
    let sc = Scenario::load(&a.scenario).map_err(|e| e.to_string())?;
    if !(a.speedup.is_finite() && a.speedup > 0.0 && a.speedup <= 1000.0) {
        return Err(format!("--speedup must be in (0, 1000], got {}", a.speedup));
    }
    for (name, v) in [
        ("--gcs-timeout", a.gcs_timeout),
        ("--setpoint-timeout", a.setpoint_timeout),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(format!("{name} must be > 0 seconds, got {v}"));
        }
    }
    if u32::from(a.base_port) + sc.n_uavs as u32 > 65536 {
        return Err(format!(
            "--base-port {} leaves no room for {} vehicles",
            a.base_port, sc.n_uavs
        ));
    }
    let injections: Vec<Injection> = (a.kill.iter().chain(&a.reboot).chain(&a.outage))
        .copied()
        .collect();
    for inj in &injections {
        let sys = match *inj {
            Injection::Kill { sys, .. }
            | Injection::Reboot { sys, .. }
            | Injection::Outage { sys, .. } => sys,
        };
        if sys == 0 || usize::from(sys) > sc.n_uavs {
            return Err(format!(
                "no vehicle {sys}: scenario {} has systems 1..={}",
                sc.name, sc.n_uavs
            ));
        }
    }
    let signing_key = match &a.signing_key {
        Some(p) => Some(read_signing_key(p).map_err(|e| e.to_string())?),
        None => None,
    };
    if !(a.boot_time.is_finite() && a.boot_time >= 0.0) {
        return Err(format!("--boot-time {}: expected seconds ≥ 0", a.boot_time));
    }
    if !(a.uptime.is_finite() && (0.0..=1e6).contains(&a.uptime)) {
        return Err(format!(
            "--uptime {}: expected seconds in [0, 1e6]",
            a.uptime
        ));
    }
    let first = a.autopilot.first().copied().unwrap_or(Autopilot::Ardupilot);
    let base = if a.lenient {
        SitlConfig::lenient(first)
    } else {
        SitlConfig {
            autopilot: first,
            boot_s: a.boot_time,
            ..SitlConfig::default()
        }
    };
    let cfg = SitlConfig {
        fleet: if a.autopilot.len() > 1 {
            a.autopilot.clone()
        } else {
            Vec::new()
        },
        uptime_s: a.uptime,
        setpoint_timeout_s: a.setpoint_timeout,
        gcs_timeout_s: a.gcs_timeout,
        sysid_mygcs: a.sysid_mygcs,
        anchor: a.anchor.unwrap_or_default(),
        injections,
        ..base
    };
    let world = Sitl::new(&sc, a.seed, cfg);
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .map_err(|e| format!("cannot install the SIGINT/SIGTERM handler: {e}"))?;
    }
    eprintln!(
        "swarmpilot-sitl: {} vehicles of {} (seed {}), systems 1..={} -> 127.0.0.1:{}..{}, speedup {}",
        sc.n_uavs,
        sc.name,
        a.seed,
        sc.n_uavs,
        a.base_port,
        u32::from(a.base_port) + sc.n_uavs as u32 - 1,
        a.speedup
    );
    let opts = RunOptions {
        speedup: a.speedup,
        base_port: a.base_port,
        gcs_port: a.gcs_port,
        report: a.report.clone(),
        exit_when_done: a.exit_when_done,
        signing_key,
        max_sim_s: a.max_time,
    };
    let r = sitl::run(world, &opts, &stop).map_err(|e| e.to_string())?;
    eprintln!(
        "swarmpilot-sitl: t = {:.1} s, coverage {:.3} ({}/{}), mean delay {:.2} s, energy {:.0} J{}",
        r.sim_time_s,
        r.coverage_rate,
        r.inspected,
        r.n_faults,
        r.mean_inspection_delay_s,
        r.energy_j,
        a.report
            .as_ref()
            .map(|p| format!(", report {}", p.display()))
            .unwrap_or_default()
    );
    Ok(())
}
