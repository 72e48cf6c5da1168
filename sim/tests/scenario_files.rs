//! Scenario files: no input panics, every shipped file round-trips.

use proptest::prelude::*;
use swarmpilot_sim::Scenario;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]
    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,400}") {
        let _ = Scenario::from_toml(&text, "fuzz");
    }

    #[test]
    fn mutated_scenarios_never_panic(cut in 0usize..3000, byte in any::<u8>(), at in 0usize..3000) {
        let base = include_str!("../../scenarios/3x8.toml");
        let mut b = base.as_bytes().to_vec();
        b.truncate(cut.min(b.len()));
        if !b.is_empty() {
            let i = at % b.len();
            b[i] = byte;
        }
        let text = String::from_utf8_lossy(&b);
        let _ = Scenario::from_toml(&text, "fuzz");
    }

    #[test]
    fn numeric_fields_out_of_range_are_errors_not_panics(v in prop_oneof![
        Just(f64::NAN), Just(f64::INFINITY), Just(-1.0), Just(0.0), Just(1e300), -1e6f64..1e6]) {
        for field in ["world.size_m", "world.dt_s", "uav.v_max_mps", "uav.e_max_j", "radio.noise_w", "radio.pr_los"] {
            let (table, key) = field.split_once('.').unwrap();
            let text = format!("n_uavs = 2\nn_faults = 3\n[{table}]\n{key} = {v:?}\n").replace("NaN", "nan");
            if let Ok(s) = Scenario::from_toml(&text, "fuzz") {
                // Accepted values are usable: an episode runs.
                let mut env = swarmpilot_sim::VecEnv::new(&s, 1, 1).unwrap();
                env.reset(0);
                env.step(&[0.5, 0.5, -0.5, 0.5]).unwrap();
            }
        }
    }
}

#[test]
fn shipped_scenarios_round_trip_through_toml() {
    for (name, _) in swarmpilot_sim::scenario::BUILTIN {
        let s = Scenario::load(name).unwrap();
        let text = toml::to_string(&s).unwrap();
        assert_eq!(Scenario::from_toml(&text, name).unwrap(), s);
    }
}

#[test]
fn the_code_defaults_are_the_shipped_3x8_file() {
    // Each section's `Default` (what a scenario file may leave out) is
    // written in code; the 3x8 file spells every field out. They must agree,
    // or a file that omits a field would mean something else than 3x8 says.
    use swarmpilot_sim::scenario::{Energy, Inspection, Radio, Reward, Uav, World};
    let s = Scenario::load("3x8").unwrap();
    assert_eq!(s.world, World::default(), "[world]");
    assert_eq!(s.uav, Uav::default(), "[uav]");
    assert_eq!(s.energy, Energy::default(), "[energy]");
    assert_eq!(s.radio, Radio::default(), "[radio]");
    assert_eq!(s.inspection, Inspection::default(), "[inspection]");
    assert_eq!(s.reward, Reward::default(), "[reward]");
}

/// The built-in defaults of every section (what a scenario file that leaves
/// a section out gets) are the 3×8 file's values, written once in each
/// place: this checks the two agree, section by section.
#[test]
fn the_builtin_defaults_are_the_3x8_files_values() {
    use swarmpilot_sim::scenario::{Energy, Inspection, Radio, Reward, Uav, World};
    let file = Scenario::load("3x8").unwrap();
    assert_eq!(file.world, World::default(), "[world]");
    assert_eq!(file.uav, Uav::default(), "[uav]");
    assert_eq!(file.energy, Energy::default(), "[energy]");
    assert_eq!(file.radio, Radio::default(), "[radio]");
    assert_eq!(file.inspection, Inspection::default(), "[inspection]");
    assert_eq!(file.reward, Reward::default(), "[reward]");
    // And a file that names only the counts flies those defaults.
    let bare = Scenario::from_toml("n_uavs = 3\nn_faults = 8\n", "bare").unwrap();
    assert_eq!(
        (
            bare.world,
            bare.uav,
            bare.energy,
            bare.radio,
            bare.inspection,
            bare.reward
        ),
        (
            file.world,
            file.uav,
            file.energy,
            file.radio,
            file.inspection,
            file.reward
        )
    );
}
