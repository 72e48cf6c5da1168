//! The simulator against hand-computed episodes, determinism and safety
//! properties.

use proptest::prelude::*;
use swarmpilot_sim::baselines::{
    delay_lower_bound, evaluate, Evaluation, GreedyPolicy, JitteredPolicy, LocalGreedyPolicy,
    OptimalPolicy, Policy, RandomPolicy, SafePolicy,
};
use swarmpilot_sim::physics::propulsion_power;
use swarmpilot_sim::{Scenario, VecEnv};

fn one_uav_two_faults() -> Scenario {
    Scenario::from_toml("n_uavs = 1\nn_faults = 2\n", "hand").unwrap()
}

#[test]
fn hand_built_episode_coverage_delay_energy_reward() {
    let sc = one_uav_two_faults();
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    env.reset(0);
    env.place(0, &[[0.0, 50.0]], &[[30.0, 50.0], [60.0, 50.0]])
        .unwrap();
    // Fly east (σ¹ = −1) at v_max. In range of fault 0 (10 m) after step 2,
    // of fault 1 after step 5; each upload takes M0/R at d = √200 m:
    // 0.32706 s (see the physics tests).
    let mut rewards = Vec::new();
    let mut done = None;
    for _ in 0..10 {
        let s = env.step(&[-1.0, 1.0]).unwrap();
        rewards.push(s.rewards[0]);
        if let Some(m) = s.finished[0] {
            assert!(s.terminated[0] && !s.truncated[0]);
            done = Some(m);
            break;
        }
    }
    let m = done.expect("episode ends when both faults are inspected");
    assert_eq!(m.steps, 5);
    assert_eq!(m.coverage_rate, 1.0);
    assert_eq!(m.inspected, 2);
    let want_delay = ((2.0 + 0.32706) + (5.0 + 0.32706)) / 2.0;
    assert!(
        (m.mean_inspection_delay_s - want_delay).abs() < 1e-3,
        "{m:?}"
    );
    let p10 = propulsion_power(10.0, &sc.energy);
    assert!((m.energy_j - 5.0 * p10).abs() < 1e-2, "{m:?}");
    // w1 = 20: −20·(2/2) ; −20·(1/2) + 10 ; −10 ; −10 ; +10.
    let want = [-20.0, 0.0, -10.0, -10.0, 10.0];
    assert_eq!(rewards.len(), want.len());
    for (r, w) in rewards.iter().zip(want) {
        assert!((r - w).abs() < 1e-5, "{rewards:?}");
    }
    assert!((m.episode_return + 30.0).abs() < 1e-4);
    assert_eq!((m.collisions, m.zone_violations), (0, 0));
}

#[test]
fn energy_exhaustion_stops_the_uav_and_ends_the_episode() {
    let sc = Scenario::from_toml(
        "n_uavs = 1\nn_faults = 1\n[uav]\ne_max_j = 300.0\n[world]\nepisode_steps = 50\n",
        "tiny-battery",
    )
    .unwrap();
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    env.reset(0);
    env.place(0, &[[50.0, 50.0]], &[[99.0, 99.0]]).unwrap();
    // Hovering costs 168.49 J per step: the battery lasts 1.78 steps.
    assert!(env.step(&[0.0, 0.0]).unwrap().finished[0].is_none());
    let s = env.step(&[0.0, 0.0]).unwrap();
    let m = s.finished[0].expect("all UAVs out of energy ends the episode");
    assert!(s.terminated[0]);
    assert_eq!(m.energy_j, 300.0);
    assert_eq!(m.coverage_rate, 0.0);
    assert_eq!(
        m.mean_inspection_delay_s, 50.0,
        "uninspected counts as T·Δt"
    );
}

#[test]
fn a_fault_is_inspected_by_one_uav_only() {
    let sc = Scenario::from_toml("n_uavs = 2\nn_faults = 1\n", "two").unwrap();
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    env.set_autoreset(false);
    env.reset(0);
    env.place(0, &[[42.0, 50.0], [60.0, 50.0]], &[[50.0, 50.0]])
        .unwrap();
    let s = env.step(&[0.0, 0.0, 0.0, 0.0]).unwrap();
    let m = s.finished[0].unwrap();
    assert_eq!(m.inspected, 1);
    assert_eq!(s.rewards[0], 10.0);
    let v = env.view(0);
    assert_eq!(v.fault_inspection(0), Some((0, 1)), "the nearer UAV");
}

#[test]
fn workload_cap_passes_the_fault_to_another_uav() {
    // Uploads take ≈ 0.33 s; a cap of 0.1 s makes UAV 0 unable to inspect.
    let sc = Scenario::from_toml(
        "n_uavs = 2\nn_faults = 1\n[inspection]\nt_max_s = 0.1\n",
        "cap",
    )
    .unwrap();
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    env.reset(0);
    env.place(0, &[[48.0, 50.0], [58.0, 50.0]], &[[50.0, 50.0]])
        .unwrap();
    let s = env.step(&[0.0, 0.0, 0.0, 0.0]).unwrap();
    assert!(s.finished[0].is_none(), "nobody can take on the upload");
    let sc = Scenario::from_toml(
        "n_uavs = 2\nn_faults = 1\n[inspection]\nt_max_s = 0.5\n",
        "cap",
    )
    .unwrap();
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    env.reset(0);
    env.place(0, &[[48.0, 50.0], [58.0, 50.0]], &[[50.0, 50.0]])
        .unwrap();
    assert!(env.step(&[0.0, 0.0, 0.0, 0.0]).unwrap().finished[0].is_some());
}

#[test]
fn collisions_are_counted_and_penalised() {
    let sc = Scenario::from_toml("n_uavs = 2\nn_faults = 1\n", "two").unwrap();
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    env.reset(0);
    env.place(0, &[[10.0, 10.0], [11.0, 10.0]], &[[90.0, 90.0]])
        .unwrap();
    let s = env.step(&[0.0, 0.0, 0.0, 0.0]).unwrap();
    // −20·1 (delay) − 1 (one colliding pair).
    assert!((s.rewards[0] + 21.0).abs() < 1e-6, "{}", s.rewards[0]);
}

#[test]
fn zone_entry_is_blocked_and_penalised() {
    let sc = Scenario::from_toml(
        "n_uavs = 1\nn_faults = 1\n[[zones]]\nx0 = 20.0\ny0 = 40.0\nx1 = 30.0\ny1 = 60.0\n",
        "zone",
    )
    .unwrap();
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    env.reset(0);
    env.place(0, &[[15.0, 50.0]], &[[90.0, 90.0]]).unwrap();
    let s = env.step(&[-1.0, 1.0]).unwrap();
    // −20·1 (delay) − 1 (one blocked entry).
    assert!((s.rewards[0] + 21.0).abs() < 1e-6, "{}", s.rewards[0]);
    assert_eq!(
        env.view(0).uav_pos(0),
        [15.0, 50.0],
        "blocked head-on: stays"
    );
    assert!(env.place(0, &[[25.0, 50.0]], &[[90.0, 90.0]]).is_err());
}

fn run_random(
    sc: &Scenario,
    n_envs: usize,
    threads: usize,
    seed: u64,
    steps: usize,
) -> (Vec<u32>, Vec<u32>) {
    let mut env = VecEnv::new(sc, n_envs, threads).unwrap();
    env.reset(seed);
    let mut pol = RandomPolicy::new(seed);
    let nu = sc.n_uavs;
    let mut actions = vec![0.0f32; n_envs * nu * 2];
    let mut obs_bits = Vec::new();
    let mut metric_bits = Vec::new();
    for _ in 0..steps {
        for e in 0..n_envs {
            let v = env.view(e);
            pol.act(e, &v, &[], &mut actions[e * nu * 2..(e + 1) * nu * 2]);
        }
        let s = env.step(&actions).unwrap();
        obs_bits.extend(s.obs.iter().map(|x| x.to_bits()));
        for m in s.finished.iter().flatten() {
            metric_bits.push(m.mean_inspection_delay_s.to_bits());
            metric_bits.push(m.energy_j.to_bits());
            metric_bits.push(m.episode_return.to_bits());
        }
    }
    (obs_bits, metric_bits)
}

#[test]
fn same_seed_same_bits_whatever_the_thread_count() {
    let sc = Scenario::load("5x12").unwrap();
    let a = run_random(&sc, 7, 1, 42, 200);
    let b = run_random(&sc, 7, 3, 42, 200);
    assert!(!a.1.is_empty(), "episodes finished");
    assert_eq!(a, b);
    let c = run_random(&sc, 7, 1, 43, 200);
    assert_ne!(a.0, c.0);
}

#[test]
fn episode_k_does_not_depend_on_batch_size() {
    let sc = Scenario::load("3x8").unwrap();
    let a = evaluate(&sc, &mut GreedyPolicy::new(), 3, 9, None).unwrap();
    let b = evaluate(&sc, &mut GreedyPolicy::new(), 10, 9, None).unwrap();
    assert_eq!(a.episodes[..], b.episodes[..3]);
}

fn mean_delay(ev: &Evaluation) -> f32 {
    ev.episodes
        .iter()
        .map(|m| m.mean_inspection_delay_s)
        .sum::<f32>()
        / ev.episodes.len() as f32
}

#[test]
fn optimum_bounds_greedy_optimal_and_random_on_every_small_instance() {
    let sc = Scenario::load("3x8").unwrap();
    let n = 40;
    let mut env = VecEnv::new(&sc, n, 1).unwrap();
    env.reset(5);
    let bounds: Vec<f32> = (0..n)
        .map(|e| delay_lower_bound(&env.view(e)).unwrap().mean_delay_s)
        .collect();
    let greedy = evaluate(&sc, &mut GreedyPolicy::new(), n, 5, None).unwrap();
    let optimal = evaluate(&sc, &mut OptimalPolicy::new(&sc).unwrap(), n, 5, None).unwrap();
    let random = evaluate(&sc, &mut RandomPolicy::new(5), n, 5, None).unwrap();
    for (e, &b) in bounds.iter().enumerate() {
        assert!(b > 0.0);
        for (name, ev) in [
            ("greedy", &greedy),
            ("optimal", &optimal),
            ("random", &random),
        ] {
            let d = ev.episodes[e].mean_inspection_delay_s;
            assert!(b <= d + 1e-4, "episode {e}: bound {b} > {name} {d}");
        }
    }
    assert!(mean_delay(&greedy) < mean_delay(&random));
    assert!(mean_delay(&optimal) < mean_delay(&random));
}

#[test]
fn action_jitter_is_repeatable_bounded_and_off_at_zero() {
    let sc = Scenario::load("3x8").unwrap();
    let n = 12;
    let plain = evaluate(&sc, &mut GreedyPolicy::new(), n, 9, None).unwrap();
    let jittered = |eps: f32| {
        let mut p = JitteredPolicy::new(GreedyPolicy::new(), eps, 9);
        evaluate(&sc, &mut p, n, 9, None).unwrap()
    };
    let off = jittered(0.0);
    assert_eq!(plain.episodes, off.episodes, "eps = 0 changes nothing");
    let (a, b) = (jittered(0.01), jittered(0.01));
    assert_eq!(a.episodes, b.episodes, "the draws repeat");
    assert_ne!(
        a.episodes, plain.episodes,
        "a jitter of 0.01 moves the episodes"
    );
    // The actions stay in their ranges, and each value moves by at most eps.
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    let obs = env.reset(3).to_vec();
    let view = env.view(0);
    let mut g = GreedyPolicy::new();
    let mut j = JitteredPolicy::new(GreedyPolicy::new(), 0.25, 1);
    g.begin_episode(0, &view, &obs);
    j.begin_episode(0, &view, &obs);
    let (mut x, mut y) = (vec![0.0f32; 2 * sc.n_uavs], vec![0.0f32; 2 * sc.n_uavs]);
    g.act(0, &view, &obs, &mut x);
    j.act(0, &view, &obs, &mut y);
    for (u, v) in x.chunks(2).zip(y.chunks(2)) {
        assert!(
            (-1.0..=1.0).contains(&v[0]) && (0.0..=1.0).contains(&v[1]),
            "{v:?}"
        );
        assert!((u[0] - v[0]).abs() <= 0.25 + 1e-6 && (u[1] - v[1]).abs() <= 0.25 + 1e-6);
    }
    assert_ne!(x, y);
}

#[test]
fn optimal_refuses_large_scenarios() {
    let sc = Scenario::load("5x12").unwrap();
    let e = OptimalPolicy::new(&sc).unwrap_err().to_string();
    assert!(e.contains("at most 3 UAVs"), "{e}");
}

#[test]
fn greedy_covers_most_faults() {
    for name in ["3x8", "5x12", "8x20"] {
        let sc = Scenario::load(name).unwrap();
        let ev = evaluate(&sc, &mut GreedyPolicy::new(), 20, 1, None).unwrap();
        let cov = ev.episodes.iter().map(|m| m.coverage_rate).sum::<f32>() / 20.0;
        assert!(cov > 0.9, "{name}: greedy coverage {cov}");
        let viol: u32 = ev.episodes.iter().map(|m| m.zone_violations).sum();
        assert!(
            viol < 20,
            "{name}: greedy routes around zones ({viol} violations)"
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn no_action_leaves_the_area_or_enters_a_zone(
        seed in 0u64..1000,
        actions in proptest::collection::vec(
            (prop_oneof![Just(f32::NAN), Just(f32::INFINITY), -3.0f32..3.0],
             prop_oneof![Just(f32::NEG_INFINITY), Just(1e9f32), -1.0f32..2.0]),
            5 * 2 * 60),
    ) {
        let sc = Scenario::load("5x12").unwrap();
        let mut env = VecEnv::new(&sc, 2, 1).unwrap();
        env.reset(seed);
        let l = sc.world.size_m;
        let zones = sc.zone_rects();
        let flat: Vec<f32> = actions.iter().flat_map(|&(a, b)| [a, b]).collect();
        for step in flat.chunks_exact(2 * 5 * 2) {
            let s = env.step(step).unwrap();
            prop_assert!(s.obs.iter().all(|v| v.is_finite()));
            prop_assert!(s.rewards.iter().all(|v| v.is_finite()));
            for e in 0..2 {
                let v = env.view(e);
                for j in 0..5 {
                    let p = v.uav_pos(j);
                    prop_assert!((0.0..=l).contains(&p[0]) && (0.0..=l).contains(&p[1]), "{:?}", p);
                    prop_assert!(zones.iter().all(|z| !z.contains(p)), "{:?} in a zone", p);
                }
            }
        }
    }
}

#[test]
fn redundancy_counts_pairs_closing_on_one_fault() {
    // Three UAVs west of fault 0; UAVs 0 and 1 fly east towards it, UAV 2
    // flies west, away from it. Fault 1 is out of everyone's 30 m radius.
    let sc = Scenario::from_toml("n_uavs = 3\nn_faults = 2\n", "three").unwrap();
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    env.reset(0);
    env.place(
        0,
        &[[0.0, 40.0], [0.0, 44.0], [0.0, 48.0]],
        &[[25.0, 44.0], [95.0, 95.0]],
    )
    .unwrap();
    let (east, west) = ([-1.0f32, 0.2], [0.0f32, 0.2]);
    env.step(&[east, east, west].concat()).unwrap();
    let v = env.view(0);
    assert_eq!(v.closing_on(0), Some(0));
    assert_eq!(v.closing_on(1), Some(0));
    assert_eq!(v.closing_on(2), None, "flying away");
    // Pairs (0,1), (0,2), (1,2): one closes on one fault.
    let all_one_group = v.redundancy(&[0, 0, 0]);
    assert_eq!((all_one_group.pairs, all_one_group.redundant), (3, 1));
    assert_eq!(all_one_group.rate(), 1.0 / 3.0);
    assert_eq!(all_one_group.group_rate(), 1.0 / 3.0);
    // 0 and 1 in different groups: no same-group pair is redundant.
    let split = v.redundancy(&[0, 1, 1]);
    assert_eq!((split.group_pairs, split.group_redundant), (1, 0));
    assert_eq!(split.redundant, 1);
    let together = v.redundancy(&[0, 0, 1]);
    assert_eq!((together.group_pairs, together.group_redundant), (1, 1));
}

/// Observations of env 0 over two episodes under a fixed action: started by
/// auto-reset, or frozen at the end and restarted by `reset_env`.
#[test]
fn reset_env_starts_the_episode_auto_reset_would() {
    let mut sc = Scenario::load("3x8").unwrap();
    sc.world.episode_steps = 5;
    let act = [0.25f32, 1.0].repeat(sc.n_uavs * 2);
    let mut auto = VecEnv::new(&sc, 2, 1).unwrap();
    let mut frozen = VecEnv::new(&sc, 2, 1).unwrap();
    frozen.set_autoreset(false);
    auto.reset(9);
    frozen.reset(9);
    for _ in 0..5 {
        auto.step(&act).unwrap();
        frozen.step(&act).unwrap();
    }
    assert!(!frozen.is_running(0) && !frozen.is_running(1));
    frozen.reset_env(0).unwrap();
    let row = sc.n_uavs * swarmpilot_runtime::OBS_DIM;
    assert!(frozen.is_running(0) && !frozen.is_running(1));
    assert_eq!(auto.observations()[..row], frozen.observations()[..row]);
    // Mid-episode: abandoned, and the next layout drawn.
    let before = frozen.observations()[..row].to_vec();
    frozen.reset_env(0).unwrap();
    assert_ne!(before, frozen.observations()[..row]);
    assert!(matches!(
        frozen.reset_env(2),
        Err(swarmpilot_sim::env::EnvError::EnvIndex {
            index: 2,
            n_envs: 2
        })
    ));
}

#[test]
fn overrides_merge_into_the_scenario_and_are_checked() {
    let base = Scenario::load("3x8").unwrap();
    let over: toml::Table =
        toml::from_str("[reward]\nw_delay = 1.5\n[world]\nepisode_steps = 12").unwrap();
    let s = base.with_overrides(&over, "3x8 with overrides").unwrap();
    assert_eq!((s.reward.w_delay, s.world.episode_steps), (1.5, 12));
    assert_eq!(s.reward.w_coverage, base.reward.w_coverage);
    let bad: toml::Table = toml::from_str("[uav]\nv_max_mps = -1.0").unwrap();
    let e = base.with_overrides(&bad, "3x8 with overrides").unwrap_err();
    assert!(e.to_string().contains("uav.v_max_mps"), "{e}");
    let unknown: toml::Table = toml::from_str("nope = 1").unwrap();
    assert!(base
        .with_overrides(&unknown, "x")
        .unwrap_err()
        .to_string()
        .contains("nope"));
}

#[test]
fn the_safety_filter_keeps_random_flight_out_of_the_zones_and_apart() {
    // Random actions enter zones and collide often; behind the filter they
    // never enter a zone, and collide far less (a pair already closing
    // faster than a step can undo is flown best-effort).
    for name in ["5x12", "8x20"] {
        let sc = Scenario::load(name).unwrap();
        let n = 20;
        let raw = evaluate(&sc, &mut RandomPolicy::new(3), n, 9, None).unwrap();
        let mut safe = SafePolicy::new(RandomPolicy::new(3));
        let filtered = evaluate(&sc, &mut safe, n, 9, None).unwrap();
        let sum = |ev: &Evaluation, f: fn(&swarmpilot_sim::EpisodeMetrics) -> u32| {
            ev.episodes.iter().map(f).sum::<u32>()
        };
        let (zr, zf) = (
            sum(&raw, |m| m.zone_violations),
            sum(&filtered, |m| m.zone_violations),
        );
        let (cr, cf) = (
            sum(&raw, |m| m.collisions),
            sum(&filtered, |m| m.collisions),
        );
        assert!(
            zr > 0 && cr > 0,
            "{name}: the unfiltered flight must test something"
        );
        assert_eq!(zf, 0, "{name}: zone entries behind the filter");
        assert!(cf * 4 <= cr, "{name}: collisions {cr} → {cf}");
        assert!(
            safe.decisions > 0 && safe.changed > 0 && safe.changed + safe.kept_in <= safe.decisions
        );
    }
    // A planner that already keeps apart loses nothing to it.
    let sc = Scenario::load("8x20").unwrap();
    let plain = evaluate(&sc, &mut LocalGreedyPolicy::new(), 20, 4, None).unwrap();
    let filtered = evaluate(
        &sc,
        &mut SafePolicy::new(LocalGreedyPolicy::new()),
        20,
        4,
        None,
    )
    .unwrap();
    assert!(mean_delay(&filtered) <= mean_delay(&plain) * 1.05);
    assert_eq!(
        filtered.episodes.iter().map(|m| m.collisions).sum::<u32>(),
        0
    );
}
