//! `swarmpilot group`: the grouping of one initial state — the prompt and
//! request exactly as sent (`--show-prompt`), the groups, their source and
//! any error. The same grouper flags as `swarmpilot train`.

use super::CliError;
use crate::config::{GroupNumbering, GrouperKind, TrainConfig};
use crate::llm::{LlmMode, ReplyFormat};
use crate::policy_io::{group_initial_state, preview_llm_request};
use clap::Args;
use std::path::PathBuf;
use swarmpilot_sim::Scenario;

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
        set_given!(c;
            self.grouper => grouper, self.llm_base_url => llm.base_url,
            self.llm_model => llm.model, self.llm_api_key_env => llm.api_key_env,
            self.llm_mode => llm.mode, self.llm_reply_format => llm.reply_format,
            self.llm_timeout => llm.timeout_s,
        );
        if let Some(v) = &self.llm_prompt {
            c.llm.prompt_template = v.display().to_string();
        }
    }
}

impl GroupShapeArgs {
    /// Writes the flags given into the config.
    pub fn apply(&self, c: &mut TrainConfig) {
        set_given!(c; self.groups => groups, self.group_numbering => group_numbering);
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
    if a.show_prompt {
        let p = preview_llm_request(&cfg, &sc, a.seed)?;
        if a.json {
            println!("{}", serde_json::to_string(&p).expect("JSON"));
        } else {
            println!("{}", p.prompt);
            println!("--- request body (POST {}) ---", p.url);
            println!(
                "{}",
                serde_json::to_string_pretty(&p.request).expect("JSON")
            );
            println!("--- {} ---", p.api_key);
        }
        return Ok(());
    }
    let g = group_initial_state(&cfg, &sc, a.seed)?;
    if a.json {
        println!("{}", serde_json::to_string(&g).expect("JSON"));
    } else {
        println!("groups: {:?}", g.groups);
        println!("source: {}", g.source);
        if let Some(e) = &g.error {
            println!("error: {e}");
        }
        if let Some(k) = &g.api_key {
            println!("api key: {k}");
        }
    }
    Ok(())
}
