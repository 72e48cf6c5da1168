//! The UDP driver: the vehicles' links and the (scaled) real-time loop.

use super::*;

/// How [`run`] is driven.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Simulated seconds per wall second.
    pub speedup: f64,
    /// Vehicle `i` sends to `127.0.0.1:base_port + i`.
    pub base_port: u16,
    /// Every vehicle also talks to a ground station on `127.0.0.1:gcs_port`
    /// (QGroundControl and MAVProxy listen on 14550).
    pub gcs_port: Option<u16>,
    /// Ground truth written here when the mission is done and on exit.
    pub report: Option<PathBuf>,
    /// Return once the mission is done (after writing the report).
    pub exit_when_done: bool,
    /// MAVLink 2 signing key.
    pub signing_key: Option<[u8; 32]>,
    /// Stop after this much simulated time (s), `None`: run until stopped.
    pub max_sim_s: Option<f32>,
}

/// Runs the vehicles over UDP until `stop` is set, or the mission is done
/// with `exit_when_done`, or `max_sim_s` passes. Returns the final report.
pub fn run(mut sitl: Sitl, opts: &RunOptions, stop: &AtomicBool) -> std::io::Result<SitlReport> {
    // Per vehicle: the offboard link (base port + i) and, with a GCS port,
    // a second link there (all vehicles share it, as in PX4's SITL).
    let mut links: Vec<Vec<Link>> = Vec::with_capacity(sitl.vehicles.len());
    for (i, v) in sitl.vehicles.iter().enumerate() {
        let port = opts
            .base_port
            .checked_add(i as u16)
            .ok_or_else(|| std::io::Error::other("base port + vehicle index exceeds 65535"))?;
        let mut ports = vec![port];
        ports.extend(opts.gcs_port);
        let mut mine = Vec::new();
        for p in ports {
            let mut link = Link::udpout(([127, 0, 0, 1], p).into(), v.sys, COMPONENT_ID)?;
            if let Some(k) = opts.signing_key {
                link = link.with_signing(k, v.sys);
            }
            mine.push(link);
        }
        links.push(mine);
    }
    let tick_wall = Duration::from_secs_f64(f64::from(TICK_S) / opts.speedup.max(1e-3));
    let start = Instant::now();
    let mut ticks: u64 = 0;
    let mut was_done = false;
    let mut exit_at: Option<f32> = None;
    let mut rx = Vec::new();
    let finish = |sitl: &Sitl, links: &[Vec<Link>]| -> std::io::Result<SitlReport> {
        let mut r = sitl.report();
        for (vr, l) in r.vehicles.iter_mut().zip(links) {
            vr.link = l.first().map(Link::stats);
            vr.gcs_link = l.get(1).map(Link::stats);
        }
        if let Some(p) = &opts.report {
            write_json_atomic(p, &r)?;
        }
        Ok(r)
    };
    loop {
        for (i, mine) in links.iter_mut().enumerate() {
            for link in mine.iter_mut() {
                rx.clear();
                link.poll(&mut rx);
                let raw = link.take_undecodable();
                if !sitl.link_up(i) {
                    continue; // the radio is down: what arrived is lost
                }
                for m in &rx {
                    match sitl.handle(i, m) {
                        Handled::Acted => {}
                        Handled::Foreign => link.count_foreign(),
                        Handled::Unhandled => link.count_unhandled(),
                    }
                }
                for f in &raw {
                    if sitl.handle_raw(i, f) == Handled::Foreign {
                        link.count_foreign();
                    }
                }
                // Answer in the version the ground station speaks (MAVLink 1
                // stations cannot parse MAVLink 2 frames).
                if let Some(last) = rx.last() {
                    link.set_version(last.version);
                }
            }
        }
        sitl.step();
        for (i, mine) in links.iter_mut().enumerate() {
            let out = sitl.drain(i);
            if !sitl.link_up(i) {
                continue;
            }
            for link in mine.iter_mut() {
                for o in &out {
                    match o {
                        Out::Msg(m) => {
                            link.send(m);
                        }
                        Out::Raw(id, p) => {
                            link.send_payload(*id, p);
                        }
                    }
                }
            }
        }
        let done = sitl.done();
        if done && !was_done {
            finish(&sitl, &links)?;
            if opts.exit_when_done {
                exit_at.get_or_insert(sitl.time_s() + EXIT_GRACE_S);
            }
        } else if !done {
            // A vehicle armed again within the grace (a relaunch): not done.
            exit_at = None;
        }
        was_done = done;
        if exit_at.is_some_and(|t| sitl.time_s() >= t) {
            return finish(&sitl, &links);
        }
        if stop.load(Ordering::SeqCst) || opts.max_sim_s.is_some_and(|m| sitl.time_s() >= m) {
            return finish(&sitl, &links);
        }
        ticks += 1;
        let due = start + tick_wall.mul_f64(ticks as f64);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
}
