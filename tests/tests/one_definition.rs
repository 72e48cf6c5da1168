//! The observation is defined once, in the runtime: the simulator's
//! observations and the bridge's (from telemetry) are the runtime encoder's
//! output for the same state, bit for bit.

use swarmpilot_bridge::{Mission, VehicleState};
use swarmpilot_runtime::{Ego, Neighbour, ObsEncoder, OBS_DIM};
use swarmpilot_sim::baselines::{GreedyPolicy, Policy};
use swarmpilot_sim::{Scenario, VecEnv};

#[test]
fn sim_bridge_and_runtime_encode_identically() {
    let sc = Scenario::load("8x20").unwrap();
    let n_envs = 4;
    let mut env = VecEnv::new(&sc, n_envs, 2).unwrap();
    env.reset(11);
    let mut greedy = GreedyPolicy::new();
    let nu = sc.n_uavs;
    let mut actions = vec![0.0; n_envs * nu * 2];
    let enc = ObsEncoder::new(sc.obs_scale());
    let zones = sc.zone_rects();
    let mut compared = 0;
    for _step in 0..12 {
        for e in 0..n_envs {
            let v = env.view(e);
            greedy.act(e, &v, &[], &mut actions[e * nu * 2..(e + 1) * nu * 2]);
        }
        env.step(&actions).unwrap();
        for e in 0..n_envs {
            let v = env.view(e);
            let faults: Vec<[f32; 2]> = (0..sc.n_faults).map(|i| v.fault_pos(i)).collect();
            let inspected: Vec<bool> = (0..sc.n_faults).map(|i| v.fault_done(i)).collect();
            let open: Vec<[f32; 2]> = faults
                .iter()
                .zip(&inspected)
                .filter(|(_, &d)| !d)
                .map(|(f, _)| *f)
                .collect();
            let vehicles: Vec<VehicleState> = (0..nu)
                .map(|j| VehicleState {
                    pos: v.uav_pos(j),
                    vel: v.uav_vel(j),
                    energy_frac: v.uav_energy_frac(j),
                    flying: v.uav_active(j),
                })
                .collect();
            let mission = Mission::new(sc.obs_scale(), faults.clone(), zones.clone());
            for j in 0..nu {
                let sim_obs =
                    &env.observations()[(e * nu + j) * OBS_DIM..(e * nu + j + 1) * OBS_DIM];
                let mut bridge_obs = [0.0f32; OBS_DIM];
                mission
                    .observe(j, &vehicles, &inspected, &mut bridge_obs)
                    .unwrap();
                let neighbours: Vec<Neighbour> = (0..nu)
                    .filter(|&m| m != j && v.uav_active(m))
                    .map(|m| Neighbour {
                        pos: v.uav_pos(m),
                        vel: v.uav_vel(m),
                    })
                    .collect();
                let ego = Ego {
                    pos: vehicles[j].pos,
                    vel: vehicles[j].vel,
                    energy_frac: vehicles[j].energy_frac,
                };
                let mut rt_obs = [0.0f32; OBS_DIM];
                enc.encode(&ego, &neighbours, &open, &zones, &mut rt_obs);
                let bits = |o: &[f32]| o.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(sim_obs),
                    bits(&rt_obs),
                    "sim vs runtime, env {e} uav {j}"
                );
                assert_eq!(
                    bits(&bridge_obs),
                    bits(&rt_obs),
                    "bridge vs runtime, env {e} uav {j}"
                );
                compared += 1;
            }
        }
    }
    assert_eq!(compared, 12 * n_envs * nu);
}
