//! The bridge machine and the SITL machine wired together in one process,
//! on simulated time, without sockets: the geofence end to end (upload,
//! read-back, parameters, breach, action, report) for both autopilots,
//! deterministic and fast. The UDP paths are covered by the workspace's
//! end-to-end tests.

use crate::bridge::{Bridge, BridgeConfig, BridgeReport, FenceState, Outcome, Status};
use crate::fence::{FenceAction, FenceSettings};
use crate::link::Received;
use crate::modes::Autopilot;
use crate::sitl::{Out, Sitl, SitlConfig, SitlReport};
use mavlink::{MavHeader, MavlinkVersion};
use std::time::Duration;
use swarmpilot_runtime::actor::ActionHead;
use swarmpilot_runtime::policy::Policy;
use swarmpilot_runtime::quant::{constant_actor, quantize_to_blob, synthetic_observations};
use swarmpilot_sim::grouping::HeuristicGrouper;
use swarmpilot_sim::{Layout, Scenario};

/// A blob whose every decision is "east at full speed", whatever it sees:
/// a policy that flies straight at whatever lies east (a zone or the
/// area's edge).
fn eastward_blob() -> Vec<u8> {
    let a = constant_actor([3.0, 0.0], ActionHead::Velocity);
    quantize_to_blob(&a, &synthetic_observations(1, 64)).unwrap()
}

/// Drop every `k`-th message each way (0: none), to exercise the
/// retries.
struct Loss {
    every: usize,
    n: usize,
}

impl Loss {
    fn pass(&mut self) -> bool {
        self.n += 1;
        self.every == 0 || self.n % self.every != 0
    }
}

/// Flies the mission of `sc`, `seed` with `blob` against SITL vehicles of
/// `sitl_cfg`, the bridge at `cfg`, until the bridge's status settles or
/// `limit_s` of simulated time pass.
fn fly(
    sc: &Scenario,
    seed: u64,
    blob: &[u8],
    cfg: &BridgeConfig,
    sitl_cfg: SitlConfig,
    drop_every: usize,
    limit_s: f32,
) -> (BridgeReport, SitlReport) {
    fly_then(sc, seed, blob, cfg, sitl_cfg, drop_every, limit_s, |_| {})
}

/// [`fly`], handing the bridge to `after` when it ends.
#[allow(clippy::too_many_arguments)]
fn fly_then(
    sc: &Scenario,
    seed: u64,
    blob: &[u8],
    cfg: &BridgeConfig,
    sitl_cfg: SitlConfig,
    drop_every: usize,
    limit_s: f32,
    after: impl FnOnce(&mut Bridge<'_>),
) -> (BridgeReport, SitlReport) {
    let policy = Policy::from_bytes(blob).unwrap();
    let mut bridge = Bridge::new(&policy, sc, seed, cfg);
    let mut sitl = Sitl::new(sc, seed, sitl_cfg);
    let mut out = Vec::new();
    let mut loss = Loss {
        every: drop_every,
        n: 0,
    };
    let gcs = MavHeader {
        system_id: u32::from(cfg.system_id),
        component_id: 190,
        sequence: 0,
    };
    let mut status = Status::Running;
    while sitl.time_s() < limit_s {
        sitl.step();
        let now = Duration::from_secs_f32(sitl.time_s());
        for i in 0..sc.n_uavs {
            for m in sitl.drain(i) {
                let Out::Msg(msg) = m else { continue };
                if loss.pass() {
                    let header = MavHeader {
                        system_id: (i + 1) as u32,
                        component_id: 1,
                        sequence: 0,
                    };
                    bridge.handle(i, &header, &msg, now);
                }
            }
        }
        out.clear();
        bridge.tick(now, &mut HeuristicGrouper, &mut out);
        for (i, msg) in out.drain(..) {
            if loss.pass() {
                let rx = Received {
                    header: gcs,
                    msg,
                    version: MavlinkVersion::V2,
                };
                sitl.handle(i, &rx);
            }
        }
        status = bridge.status(now);
        if status != Status::Running {
            break;
        }
    }
    let outcome = bridge.outcome(status, false);
    let report = bridge.report(outcome, &[]);
    after(&mut bridge);
    (report, sitl.report())
}

/// Whether the ray east from `p` meets one of the zones of `sc`.
fn east_hits_a_zone(sc: &Scenario, p: [f32; 2]) -> bool {
    sc.zone_rects()
        .iter()
        .any(|z| p[1] > z.y0 - 0.5 && p[1] < z.y1 + 0.5 && z.x1 > p[0])
}

fn fence_cfg(action: FenceAction) -> BridgeConfig {
    BridgeConfig {
        safety: false, // the fence alone stands between the policy and the zones
        fence: Some(FenceSettings {
            action,
            ..FenceSettings::default()
        }),
        ..BridgeConfig::default()
    }
}

/// A seed of `sc` where at least one vehicle's launch point looks east at
/// a zone.
fn seed_with_a_zone_east(sc: &Scenario) -> u64 {
    (0..100)
        .find(|&s| {
            Layout::of_seed(sc, s)
                .uavs
                .iter()
                .any(|&p| east_hits_a_zone(sc, p))
        })
        .expect("a layout with a zone east of a launch point")
}

fn the_fence_stops_a_policy_flying_at_a_zone(ap: Autopilot, action: FenceAction) {
    let sc = Scenario::load("8x20").unwrap();
    let seed = seed_with_a_zone_east(&sc);
    let blob = eastward_blob();
    let sitl_cfg = || SitlConfig {
        autopilot: ap,
        ..SitlConfig::default()
    };
    let zones = sc.zone_rects().len();

    // Without the fence (and without the filter), the zones themselves
    // block the eastward flight: the truth counts blocked entries.
    let open = BridgeConfig {
        safety: false,
        fence: None,
        ..BridgeConfig::default()
    };
    let (b0, t0) = fly(&sc, seed, &blob, &open, sitl_cfg(), 0, 400.0);
    assert!(t0.zone_blocks > 0, "{ap:?}: no zone in the way: {t0:?}");
    assert_eq!(t0.fence_breaches, 0);
    assert!(b0.vehicles.iter().all(|v| v.fence.state == FenceState::Off));

    // With it, every vehicle has it before it arms, and the autopilot
    // stops each one at it: no zone is ever entered or pressed against.
    let (b, t) = fly(&sc, seed, &blob, &fence_cfg(action), sitl_cfg(), 0, 400.0);
    assert_eq!(b.outcome, Outcome::Completed, "{ap:?}: {b:?}");
    let layout = Layout::of_seed(&sc, seed);
    let mut at_zone = 0;
    for (v, &p) in t.vehicles.iter().zip(&layout.uavs) {
        assert_eq!(v.fence_items, 4 * (1 + zones), "{ap:?}");
        assert!(v.fence_enforced, "{ap:?}");
        if east_hits_a_zone(&sc, p) {
            at_zone += 1;
            let sys = v.system_id;
            assert!(
                v.fence_breaches >= 1,
                "{ap:?}: vehicle {sys} never met the fence"
            );
        }
        assert_eq!(v.state, "landed", "{ap:?}: {v:?}");
    }
    assert!(at_zone > 0);
    assert_eq!(t.zone_blocks, 0, "{ap:?}: a vehicle reached a zone: {t:?}");
    for (v, tv) in b.vehicles.iter().zip(&t.vehicles) {
        assert_eq!(v.fence.state, FenceState::Verified, "{ap:?}: {:?}", v.fence);
        assert_eq!(v.fence.items, 4 * (1 + zones));
        assert_eq!(v.fence.breaches, tv.fence_breaches, "{ap:?}: as reported");
        if tv.fence_breaches > 0 {
            assert_eq!(v.return_reason, Some("fence_breach"), "{ap:?}");
        }
    }
    assert!(b.fence_breaches >= at_zone);
    assert_eq!(
        b.fence_breaches, t.fence_breaches,
        "{ap:?}: the bridge's count is the truth's"
    );
}

#[test]
fn the_fence_stops_an_ardupilot_vehicle_flying_at_a_zone() {
    the_fence_stops_a_policy_flying_at_a_zone(Autopilot::Ardupilot, FenceAction::Hold);
}

#[test]
fn the_fence_stops_a_px4_vehicle_flying_at_a_zone() {
    the_fence_stops_a_policy_flying_at_a_zone(Autopilot::Px4, FenceAction::Hold);
}

#[test]
fn a_fence_breach_with_rtl_sends_the_vehicle_home_on_both_autopilots() {
    the_fence_stops_a_policy_flying_at_a_zone(Autopilot::Ardupilot, FenceAction::Rtl);
    the_fence_stops_a_policy_flying_at_a_zone(Autopilot::Px4, FenceAction::Rtl);
}

#[test]
fn the_fence_is_uploaded_and_verified_through_a_lossy_link() {
    let sc = Scenario::load("5x12").unwrap();
    let blob = eastward_blob();
    for ap in [Autopilot::Ardupilot, Autopilot::Px4] {
        let sitl_cfg = SitlConfig {
            autopilot: ap,
            ..SitlConfig::default()
        };
        // Every 4th message each way lost: items, requests, ACKs, PARAM_SETs
        // and PARAM_VALUEs among them.
        let (b, _) = fly(
            &sc,
            3,
            &blob,
            &fence_cfg(FenceAction::Hold),
            sitl_cfg,
            4,
            60.0,
        );
        for v in &b.vehicles {
            assert_eq!(v.fence.state, FenceState::Verified, "{ap:?}: {:?}", v.fence);
            assert!(
                v.fence.resends > 0 || v.fence.uploads > 1,
                "{ap:?}: nothing was lost? {:?}",
                v.fence
            );
        }
    }
}

#[test]
fn a_fence_the_vehicle_cannot_store_fails_at_once_with_the_reason() {
    let sc = Scenario::load("3x8").unwrap();
    // A fence larger than the vehicles store: MISSION_ACK NO_SPACE each
    // time, and the bridge gives up, leaving them on the ground.
    let cfg = fence_cfg(FenceAction::Hold);
    let big: Vec<crate::fence::Polygon> = (0..crate::fence::MAX_FENCE_ITEMS / 4 + 1)
        .map(|_| crate::fence::Polygon {
            inclusion: false,
            vertices: vec![[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]],
        })
        .collect();
    let items = crate::fence::to_items(&big, &cfg.anchor);
    let mut link = crate::bridge::fence_link::FenceLink::new(items, cfg.fence, cfg.retry);
    let mut sitl = Sitl::new(&sc, 1, SitlConfig::default());
    let gcs = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let mut out = Vec::new();
    for _ in 0..2_000 {
        sitl.step();
        let now = Duration::from_secs_f32(sitl.time_s());
        for m in sitl.drain(0) {
            if let Out::Msg(msg) = m {
                link.handle(&msg, now, 1, Some(Autopilot::Ardupilot), &mut out);
            }
        }
        link.poll(now, 1, Autopilot::Ardupilot, &mut out);
        for msg in out.drain(..) {
            let rx = Received {
                header: gcs,
                msg,
                version: MavlinkVersion::V2,
            };
            sitl.handle(0, &rx);
        }
        if link.failed() {
            break;
        }
    }
    assert!(link.failed());
    let why = link.report().error.clone().unwrap();
    assert!(why.contains("MAV_MISSION_NO_SPACE"), "{why}");
    assert!(!link.ready());
    assert_eq!(
        link.report().uploads,
        1,
        "a refusal for want of space is not retried"
    );
}

#[test]
fn a_recurrent_policy_flies_with_a_memory_per_vehicle_kept_in_the_state_file() {
    use swarmpilot_runtime::quant::random_recurrent_actor;
    let sc = Scenario::load("3x8").unwrap();
    let mut a = random_recurrent_actor(3);
    a.flags.head = ActionHead::Velocity;
    let blob = quantize_to_blob(&a, &synthetic_observations(1, 64)).unwrap();
    let dir = std::env::temp_dir().join(format!("swp-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("state.json");
    let cfg = BridgeConfig {
        fence: None,
        ..BridgeConfig::default()
    };
    let mut memory = Vec::new();
    let (b, _) = fly_then(
        &sc,
        4,
        &blob,
        &cfg,
        SitlConfig::default(),
        0,
        40.0,
        |bridge| {
            memory = bridge
                .vehicles()
                .iter()
                .map(|v| v.memory.values().to_vec())
                .collect();
            bridge.save_state(&path, false).unwrap();
        },
    );
    assert!(b.setpoints > 0, "{b:?}");
    // Every vehicle that flew carries its own memory, and they differ.
    assert_eq!(memory.len(), 3);
    assert!(memory.iter().all(|m| m.iter().all(|x| x.is_finite())));
    assert!(memory.iter().all(|m| m.iter().any(|&x| x != 0.0)));
    assert_ne!(memory[0], memory[1]);
    // A restarted bridge resumes each vehicle's memory from the state file.
    let policy = Policy::from_bytes(&blob).unwrap();
    let mut again = Bridge::new(&policy, &sc, 4, &cfg);
    assert!(again.resume_state(&path).unwrap());
    let resumed: Vec<Vec<f32>> = again
        .vehicles()
        .iter()
        .map(|v| v.memory.values().to_vec())
        .collect();
    assert_eq!(resumed, memory);
    // A state file whose memory is not the policy's is refused, not
    // half-read.
    let text = std::fs::read_to_string(&path).unwrap();
    let mut j: serde_json::Value = serde_json::from_str(&text).unwrap();
    j["vehicles"][1]["memory"] = serde_json::json!([1.0, 2.0]);
    std::fs::write(&path, j.to_string()).unwrap();
    let mut third = Bridge::new(&policy, &sc, 4, &cfg);
    let e = third.resume_state(&path).unwrap_err().to_string();
    assert!(e.contains("memory holds 2 values"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}
