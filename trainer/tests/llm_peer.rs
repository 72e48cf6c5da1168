//! The LLM grouper against a real local model (opt-in: `scripts/llm-peer.sh`
//! starts llama.cpp's `llama-server` with a small instruct model and runs
//! this with `--ignored`). On 20 states (5×12 and 8×20, seeds 0–9) it asks
//! in both reply formats under `json_schema`, prints how many replies were
//! valid and the time per request, and asserts that the per-UAV format —
//! a partition by construction under schema-constrained decoding — was
//! valid every time.

use std::time::Instant;
use swarmpilot_sim::grouping::{Grouper, GroupingSource};
use swarmpilot_sim::{Scenario, VecEnv};
use swarmpilot_trainer::llm::{LlmConfig, LlmGrouper, LlmMode, ReplyFormat};

#[test]
#[ignore = "needs a local llama-server: scripts/llm-peer.sh"]
fn per_uav_replies_are_valid_on_every_state_under_json_schema() {
    let url =
        std::env::var("SWP_LLM_PEER_URL").expect("SWP_LLM_PEER_URL (set by scripts/llm-peer.sh)");
    let model = std::env::var("SWP_LLM_PEER_MODEL").unwrap_or_else(|_| "local".into());
    for format in [ReplyFormat::PerUav, ReplyFormat::Groups] {
        let (mut valid, mut tried, mut transport) = (0, 0, 0);
        let started = Instant::now();
        for name in ["5x12", "8x20"] {
            let sc = Scenario::load(name).unwrap();
            let mut env = VecEnv::new(&sc, 1, 1).unwrap();
            for seed in 0..10u64 {
                env.reset(seed);
                let cfg = LlmConfig {
                    base_url: url.clone(),
                    model: model.clone(),
                    api_key_env: String::new(),
                    timeout_s: 300.0,
                    max_tokens: 512,
                    temperature: 0.0,
                    mode: LlmMode::JsonSchema,
                    reply_format: format,
                    ..LlmConfig::default()
                };
                let mut g = LlmGrouper::new(cfg).unwrap();
                let grouping = g.group(&env.view(0).swarm());
                let o = g.last_outcome();
                tried += 1;
                assert_eq!(grouping.labels().len(), sc.n_uavs, "always a partition");
                match o.source {
                    GroupingSource::Llm => valid += 1,
                    GroupingSource::LlmRetry | GroupingSource::Fallback => {
                        let e = o.error.unwrap_or_default();
                        if e.contains("connection failed") || e.contains("timed out") {
                            transport += 1;
                        }
                        eprintln!("{name} seed {seed} {}: {e}", format.name());
                    }
                    other => panic!("unexpected source {other:?}"),
                }
            }
        }
        let per_request = started.elapsed().as_secs_f64() / tried as f64;
        eprintln!(
            "{} under json_schema: {valid} of {tried} replies valid at the first try, {per_request:.1} s per state",
            format.name()
        );
        assert_eq!(transport, 0, "the server must answer every request");
        if format == ReplyFormat::PerUav {
            assert_eq!(
                valid, tried,
                "per-UAV labels are a partition by construction"
            );
        }
    }
}
