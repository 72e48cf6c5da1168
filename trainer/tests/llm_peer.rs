//! The LLM grouper against a real local model (opt-in: `scripts/llm-peer.sh`
//! starts llama.cpp's `llama-server` with SmolLM2-135M-Instruct and runs
//! this with `--ignored`). Such a small model often proposes a wrong
//! partition; the test asserts the wire format (a completion came back and
//! was parsed) and that validation and fallback handle whatever it said.

use swarmpilot_sim::grouping::{Grouper, GroupingSource};
use swarmpilot_sim::{Scenario, VecEnv};
use swarmpilot_trainer::llm::{LlmConfig, LlmGrouper, LlmMode};

#[test]
#[ignore = "needs a local llama-server: scripts/llm-peer.sh"]
fn a_real_model_answers_and_every_outcome_is_handled() {
    let url =
        std::env::var("SWP_LLM_PEER_URL").expect("SWP_LLM_PEER_URL (set by scripts/llm-peer.sh)");
    let sc = Scenario::load("3x8").unwrap();
    let mut env = VecEnv::new(&sc, 1, 1).unwrap();
    let mut transport_failures = 0;
    for (seed, mode) in [
        (0u64, LlmMode::JsonSchema),
        (1, LlmMode::None),
        (2, LlmMode::JsonSchema),
    ] {
        env.reset(seed);
        let cfg = LlmConfig {
            base_url: url.clone(),
            model: "smollm2".into(),
            api_key_env: "SWP_LLM_PEER_KEY_UNUSED".into(),
            timeout_s: 120.0,
            max_tokens: 256,
            temperature: 0.0,
            mode,
            ..LlmConfig::default()
        };
        let mut g = LlmGrouper::new(cfg).unwrap();
        let grouping = g.group(&env.view(0).swarm());
        let o = g.last_outcome();
        eprintln!(
            "seed {seed} {mode:?}: {:?} from {} ({:?})",
            grouping.groups(),
            o.source.name(),
            o.error
        );
        // Whatever the model said, the grouping is a valid partition.
        assert_eq!(grouping.labels().len(), 3);
        match o.source {
            GroupingSource::Llm | GroupingSource::LlmRetry => {}
            GroupingSource::Fallback => {
                let e = o.error.unwrap();
                if e.contains("connection failed") || e.contains("timed out") || e.contains("HTTP ")
                {
                    transport_failures += 1;
                }
            }
            other => panic!("unexpected source {other:?}"),
        }
    }
    assert_eq!(
        transport_failures, 0,
        "the server must answer every request with a completion"
    );
}
