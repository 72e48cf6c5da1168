//! `swarmpilot group`: the grouping of one initial state — the prompt and
//! request exactly as sent (`--show-prompt`), the groups, their source and
//! any error. The same grouper flags as `swarmpilot train`.

use super::CliError;
use crate::config::{GroupNumbering, GrouperKind, TrainConfig};
use crate::llm::{LlmGrouper, LlmMode, ReplyFormat};
use clap::Args;
use serde_json::json;
use std::path::PathBuf;
use swarmpilot_sim::grouping::{Grouper, Shaped};
use swarmpilot_sim::{Scenario, VecEnv};

/// The grouper flags shared by `train` and `group` (each overrides the same
/// key of the config file's `[llm]` table).
#[derive(Debug, Args)]
pub struct GrouperArgs {
    /// Grouper at episode starts [config: grouper].
    #[arg(long, value_enum)]
    pub grouper: Option<GrouperKind>,
    /// Endpoint base URL; requests go to {URL}/chat/completions [config: llm.base_url].
    #[arg(long, value_name = "URL")]
    pub llm_base_url: Option<String>,
    /// Model name [config: llm.model].
    #[arg(long, value_name = "NAME")]
    pub llm_model: Option<String>,
    /// Environment variable holding the API key [config: llm.api_key_env].
    #[arg(long, value_name = "VAR")]
    pub llm_api_key_env: Option<String>,
    /// Structured-output mode: json_schema, json_object,
    /// json_object_schema or none [config: llm.mode].
    #[arg(long, value_name = "MODE")]
    pub llm_mode: Option<LlmMode>,
    /// What the reply lists: per-uav (one group label per UAV, valid by
    /// construction under json_schema) or groups (a list of groups)
    /// [config: llm.reply_format].
    #[arg(long, value_name = "per-uav|groups")]
    pub llm_reply_format: Option<ReplyFormat>,
    /// Per-request timeout in seconds [config: llm.timeout_s].
    #[arg(long, value_name = "SECONDS")]
    pub llm_timeout: Option<f64>,
    /// Prompt template file [config: llm.prompt_template].
    #[arg(long, value_name = "FILE")]
    pub llm_prompt: Option<PathBuf>,
}

/// How many groups and how they are numbered: a training choice the policy
/// records (`train` and `group` take it; `eval` flies the policy's own).
#[derive(Debug, Args)]
pub struct GroupShapeArgs {
    /// Groups per swarm, 1 to 4; 0 is the heuristic's rule min(4, ⌈N/2⌉)
    /// [config: groups].
    #[arg(long, value_parser = clap::value_parser!(u8).range(0..=4))]
    pub groups: Option<u8>,
    /// How labels are numbered: first-appearance (label 0 = the group of
    /// UAV 0) or spatial (by the angle of the group's centroid around the
    /// area's centre) [config: group_numbering].
    #[arg(long, value_name = "first-appearance|spatial", value_parser = parse_numbering)]
    pub group_numbering: Option<GroupNumbering>,
}

fn parse_numbering(s: &str) -> Result<GroupNumbering, String> {
    match s {
        "first-appearance" => Ok(GroupNumbering::FirstAppearance),
        "spatial" => Ok(GroupNumbering::Spatial),
        _ => Err(format!("`{s}`: expected first-appearance or spatial")),
    }
}

impl GrouperArgs {
    /// Applies the flags to a config.
    pub fn apply(&self, c: &mut TrainConfig) {
        if let Some(v) = self.grouper {
            c.grouper = v;
        }
        if let Some(v) = &self.llm_base_url {
            c.llm.base_url = v.clone();
        }
        if let Some(v) = &self.llm_model {
            c.llm.model = v.clone();
        }
        if let Some(v) = &self.llm_api_key_env {
            c.llm.api_key_env = v.clone();
        }
        if let Some(v) = self.llm_mode {
            c.llm.mode = v;
        }
        if let Some(v) = self.llm_reply_format {
            c.llm.reply_format = v;
        }
        if let Some(v) = self.llm_timeout {
            c.llm.timeout_s = v;
        }
        if let Some(v) = &self.llm_prompt {
            c.llm.prompt_template = v.display().to_string();
        }
    }
}

impl GroupShapeArgs {
    /// Writes the flags given into the config.
    pub fn apply(&self, c: &mut TrainConfig) {
        if let Some(v) = self.groups {
            c.groups = v as usize;
        }
        if let Some(v) = self.group_numbering {
            c.group_numbering = v;
        }
    }
}

/// Arguments of `swarmpilot group`.
#[derive(Debug, Args)]
pub struct GroupArgs {
    /// Built-in scenario name or scenario TOML file.
    #[arg(long, default_value = "3x8")]
    scenario: String,
    /// Seed of the initial state (episode 0 of this seed).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Read the grouper settings from this config file first.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    #[command(flatten)]
    grouper: GrouperArgs,
    #[command(flatten)]
    shape: GroupShapeArgs,
    /// Print the prompt and the request body exactly as they would be
    /// sent, and send nothing (no key needed).
    #[arg(long)]
    show_prompt: bool,
    /// Print one JSON object: `groups` (lists of UAV indices from 0),
    /// `source`, `error` (when any) and `api_key` (with the LLM grouper);
    /// with `--show-prompt`, `url`, `prompt`, `request` and `api_key`.
    #[arg(long)]
    json: bool,
}

/// Runs `swarmpilot group`.
pub fn run(a: GroupArgs) -> Result<(), CliError> {
    let mut cfg = match &a.config {
        Some(p) => TrainConfig::load(p).map_err(CliError::Input)?,
        None => TrainConfig::default(),
    };
    a.grouper.apply(&mut cfg);
    a.shape.apply(&mut cfg);
    cfg.validate().map_err(CliError::Input)?;
    let sc = Scenario::load(&a.scenario)?;
    let mut env = VecEnv::new(&sc, 1, 1).map_err(|e| CliError::Input(e.to_string()))?;
    env.reset(a.seed);
    let swarm = env.view(0).swarm();
    let mut llm = LlmGrouper::new(cfg.llm.clone()).map_err(CliError::Input)?;
    if a.show_prompt {
        // What would be sent, and nothing sent.
        let request = llm.request_body(&swarm);
        let url = format!(
            "{}/chat/completions",
            cfg.llm.base_url.trim_end_matches('/')
        );
        if a.json {
            let v = json!({
                "scenario": sc.name,
                "seed": a.seed,
                "url": url,
                "prompt": llm.prompt(&swarm),
                "request": request,
                "api_key": llm.key_status(),
            });
            println!("{v}");
        } else {
            println!("{}", llm.prompt(&swarm));
            println!("--- request body (POST {url}) ---");
            println!("{}", serde_json::to_string_pretty(&request).expect("JSON"));
            println!("--- {} ---", llm.key_status());
        }
        return Ok(());
    }
    // Shaped as in training: at most the trained number of groups,
    // numbered by the config's `group_numbering`.
    let max_groups = cfg.trained_groups(sc.n_uavs);
    let (uavs, centre) = (swarm.positions(), swarm.centre());
    let (grouping, outcome) = match cfg.grouper {
        GrouperKind::Llm => {
            let r = llm.request(&swarm);
            let g = r
                .grouping
                .capped(max_groups)
                .numbered(cfg.group_numbering, &uavs, centre);
            (g, r.outcome)
        }
        _ => {
            let mut g = Shaped {
                inner: crate::policy_io::base_grouper(&cfg, None)?,
                max_groups,
                numbering: cfg.group_numbering,
            };
            (g.group(&swarm), g.last_outcome())
        }
    };
    if a.json {
        let mut v = json!({
            "scenario": sc.name,
            "seed": a.seed,
            "groups": grouping.groups(),
            "source": outcome.source.name(),
        });
        if let Some(e) = &outcome.error {
            v["error"] = json!(e);
        }
        if cfg.grouper == GrouperKind::Llm {
            v["api_key"] = json!(llm.key_status());
        }
        println!("{v}");
    } else {
        println!("groups: {:?}", grouping.groups());
        println!("source: {}", outcome.source.name());
        if let Some(e) = &outcome.error {
            println!("error: {e}");
        }
        if cfg.grouper == GrouperKind::Llm {
            println!("api key: {}", llm.key_status());
        }
    }
    Ok(())
}
