//! LLM-guided grouping (§IV-C): the swarm's state goes into a prompt, an
//! OpenAI-compatible chat-completions endpoint answers with a partition of
//! the UAVs, and the partition is validated. Whatever goes wrong — a
//! timeout, an HTTP error, a reply that is not JSON, a missing or repeated
//! UAV — is recorded and the heuristic grouping is used instead, so a run
//! never stalls or dies because of the LLM.
//!
//! - One request per grouping; an invalid reply is retried once with the
//!   validation error appended to the conversation.
//! - HTTP 429 is retried after its `Retry-After` when that fits within the
//!   timeout.
//! - Groupings are cached by a key of the rounded swarm state, optionally
//!   persisted to a JSON file (atomic writes).
//! - The API key is read from an environment variable at each request and
//!   is never printed or logged.
//!
//! It needs no candle: the trainer groups with it at every episode reset,
//! the bridge (feature `llm`) once at mission start.
#![warn(missing_docs)]

pub mod prompt;

use prompt::{reply_schema, PromptTemplate};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use swarmpilot_sim::grouping::{
    Grouper, Grouping, GroupingOutcome, GroupingSource, HeuristicGrouper,
};
use swarmpilot_sim::Swarm;

/// How the request asks for structured output.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LlmMode {
    /// `response_format: {type: json_schema, json_schema: {…}}` (OpenAI,
    /// llama.cpp's llama-server, qwen-plus).
    JsonSchema,
    /// `response_format: {type: json_object}` (qwen-vl-plus; DashScope then
    /// needs the word "JSON" in the prompt, which the shipped template has).
    JsonObject,
    /// `response_format: {type: json_object, schema: {…}}`
    /// (llama-cpp-python's server).
    JsonObjectSchema,
    /// No `response_format`; code fences are stripped from the reply.
    None,
}

impl LlmMode {
    /// Every mode, in the order of the documentation.
    pub const ALL: [LlmMode; 4] = [
        LlmMode::JsonSchema,
        LlmMode::JsonObject,
        LlmMode::JsonObjectSchema,
        LlmMode::None,
    ];

    /// The mode's name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            LlmMode::JsonSchema => "json_schema",
            LlmMode::JsonObject => "json_object",
            LlmMode::JsonObjectSchema => "json_object_schema",
            LlmMode::None => "none",
        }
    }
}

impl std::fmt::Display for LlmMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for LlmMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        LlmMode::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = LlmMode::ALL.iter().map(|m| m.name()).collect();
                format!("unknown LLM mode {s:?} (one of {})", names.join(", "))
            })
    }
}

/// The form of the reply the prompt and the schema ask for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReplyFormat {
    /// One label per UAV, `{"uav_0": 0, "uav_1": 1, …}`: under
    /// schema-constrained decoding (`json_schema`, `json_object_schema`)
    /// every reply is a partition, each UAV exactly once.
    #[default]
    PerUav,
    /// A list of groups, `{"groups": [[0, 2], [1]]}`: a model may repeat or
    /// drop a UAV, which no schema can forbid (validated, retried once).
    Groups,
}

impl ReplyFormat {
    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ReplyFormat::PerUav => "per-uav",
            ReplyFormat::Groups => "groups",
        }
    }
}

impl std::str::FromStr for ReplyFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        [ReplyFormat::PerUav, ReplyFormat::Groups]
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| format!("unknown reply format {s:?} (one of per-uav, groups)"))
    }
}

/// The endpoint and how to talk to it (`[llm]` in a run's config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LlmConfig {
    /// Base URL; requests go to `{base_url}/chat/completions`.
    pub base_url: String,
    /// Model name.
    pub model: String,
    /// Environment variable holding the API key (sent as a bearer token;
    /// unset or empty sends no `Authorization` header, as local servers
    /// need none).
    pub api_key_env: String,
    /// Per-request timeout (s); a 429's `Retry-After` wait must fit in it.
    pub timeout_s: f64,
    /// `max_tokens` of the request.
    pub max_tokens: u32,
    /// Sampling temperature.
    pub temperature: f64,
    /// Structured-output mode.
    pub mode: LlmMode,
    /// What the reply lists: one label per UAV (default) or the groups.
    pub reply_format: ReplyFormat,
    /// Prompt template file; empty means the shipped default.
    pub prompt_template: String,
    /// Rounding of positions in the cache key (m).
    pub cache_grid_m: f32,
}

impl Default for LlmConfig {
    /// The paper's setting: Qwen-VL Plus on DashScope's OpenAI-compatible
    /// endpoint, `json_object`, the key from `DASHSCOPE_API_KEY`.
    fn default() -> Self {
        LlmConfig {
            base_url: "https://dashscope.aliyuncs.com/compatible-mode/v1".into(),
            model: "qwen-vl-plus".into(),
            api_key_env: "DASHSCOPE_API_KEY".into(),
            timeout_s: 30.0,
            max_tokens: 256,
            temperature: 0.2,
            mode: LlmMode::JsonObject,
            reply_format: ReplyFormat::PerUav,
            prompt_template: String::new(),
            cache_grid_m: 5.0,
        }
    }
}

impl LlmConfig {
    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.base_url.starts_with("http://") || self.base_url.starts_with("https://")) {
            return Err(format!(
                "llm.base_url must start with http:// or https://, got {:?}",
                self.base_url
            ));
        }
        if self.model.trim().is_empty() {
            return Err("llm.model must not be empty".into());
        }
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0 && self.timeout_s <= 3600.0) {
            return Err(format!(
                "llm.timeout_s must be in (0, 3600], got {}",
                self.timeout_s
            ));
        }
        if self.max_tokens == 0 {
            return Err("llm.max_tokens must be ≥ 1".into());
        }
        if !(self.temperature.is_finite() && (0.0..=2.0).contains(&self.temperature)) {
            return Err(format!(
                "llm.temperature must be in [0, 2], got {}",
                self.temperature
            ));
        }
        if !(self.cache_grid_m.is_finite() && self.cache_grid_m > 0.0) {
            return Err(format!(
                "llm.cache_grid_m must be > 0, got {}",
                self.cache_grid_m
            ));
        }
        Ok(())
    }

    /// The template this config names.
    pub fn template(&self) -> Result<PromptTemplate, String> {
        if self.prompt_template.is_empty() {
            Ok(PromptTemplate::default_template())
        } else {
            PromptTemplate::load(Path::new(&self.prompt_template))
        }
    }
}

/// Why one exchange with the endpoint failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LlmError {
    /// No reply within the timeout.
    #[error("timed out after {0:.1} s")]
    Timeout(f64),
    /// The connection failed or was dropped.
    #[error("connection failed: {0}")]
    Connection(String),
    /// A non-success HTTP status.
    #[error("HTTP {status}: {body}")]
    Http {
        /// Status code.
        status: u16,
        /// The start of the body.
        body: String,
    },
    /// Rate limited, and `Retry-After` does not fit within the timeout.
    #[error("HTTP 429 rate limited (retry after {0})")]
    RateLimited(String),
    /// The reply is not an OpenAI-shaped completion with JSON content.
    #[error("malformed reply: {0}")]
    Malformed(String),
    /// The reply parsed but is not a valid partition.
    #[error("invalid grouping: {0}")]
    Invalid(String),
}

impl LlmError {
    /// Whether a retry with the error appended may fix it (the model's
    /// content was wrong, not the transport).
    fn is_reply_error(&self) -> bool {
        matches!(self, LlmError::Malformed(_) | LlmError::Invalid(_))
    }
}

/// The content of a reply in `format` parsed into groups (by ascending
/// label for the per-UAV format, empty labels dropped): code fences
/// stripped, the first JSON object taken.
pub fn parse_reply(
    content: &str,
    format: ReplyFormat,
    n_uavs: usize,
) -> Result<Vec<Vec<usize>>, LlmError> {
    match format {
        ReplyFormat::Groups => parse_groups(content),
        ReplyFormat::PerUav => parse_labels(content, n_uavs).map_err(|e| with_excerpt(e, content)),
    }
}

fn with_excerpt(e: LlmError, content: &str) -> LlmError {
    match e {
        LlmError::Malformed(m) => {
            let excerpt: String = content.chars().take(80).collect();
            LlmError::Malformed(format!("{m} (reply began {excerpt:?})"))
        }
        e => e,
    }
}

/// The JSON object of a reply (code fences stripped, chatter around it
/// ignored).
fn reply_object(content: &str) -> Result<Value, LlmError> {
    let text = strip_fences(content);
    let start = text
        .find('{')
        .ok_or_else(|| LlmError::Malformed("no JSON object in the reply".into()))?;
    let end = text
        .rfind('}')
        .filter(|&e| e > start)
        .ok_or_else(|| LlmError::Malformed("unterminated JSON object".into()))?;
    serde_json::from_str(&text[start..=end])
        .map_err(|e| LlmError::Malformed(format!("not JSON: {e}")))
}

/// `{"uav_0": ℓ₀, …}` into groups: every UAV id of `0..n_uavs` needs a
/// label in `0..G_max`; another key is an error.
fn parse_labels(content: &str, n_uavs: usize) -> Result<Vec<Vec<usize>>, LlmError> {
    let v = reply_object(content)?;
    let obj = v
        .as_object()
        .ok_or_else(|| LlmError::Malformed("the reply is not a JSON object".into()))?;
    let g_max = swarmpilot_runtime::actor::G_MAX.min(n_uavs.max(1));
    if let Some(k) = obj.keys().find(|k| {
        k.strip_prefix("uav_")
            .and_then(|i| i.parse::<usize>().ok())
            .is_none_or(|i| i >= n_uavs)
    }) {
        return Err(LlmError::Invalid(format!(
            "unknown key {k:?}: the keys are uav_0 to uav_{}",
            n_uavs.saturating_sub(1)
        )));
    }
    let mut by_label: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for j in 0..n_uavs {
        let label = obj
            .get(&format!("uav_{j}"))
            .ok_or_else(|| LlmError::Invalid(format!("UAV {j} has no label")))?;
        let l = label
            .as_u64()
            .map(|x| x as usize)
            .filter(|&x| x < g_max)
            .ok_or_else(|| {
                LlmError::Invalid(format!(
                    "UAV {j} has label {label}, not an integer from 0 to {}",
                    g_max - 1
                ))
            })?;
        by_label.entry(l).or_default().push(j);
    }
    Ok(by_label.into_values().collect())
}

/// The content of a reply parsed into groups: code fences stripped, the
/// first JSON object taken, `{"groups": [[ids…], …]}` read.
pub fn parse_groups(content: &str) -> Result<Vec<Vec<usize>>, LlmError> {
    parse_groups_inner(content).map_err(|e| match e {
        LlmError::Malformed(m) => {
            let excerpt: String = content.chars().take(80).collect();
            LlmError::Malformed(format!("{m} (reply began {excerpt:?})"))
        }
        e => e,
    })
}

fn parse_groups_inner(content: &str) -> Result<Vec<Vec<usize>>, LlmError> {
    let v = reply_object(content)?;
    let groups = v
        .get("groups")
        .and_then(Value::as_array)
        .ok_or_else(|| LlmError::Malformed("no \"groups\" array".into()))?;
    groups
        .iter()
        .enumerate()
        .map(|(g, members)| {
            members
                .as_array()
                .ok_or_else(|| LlmError::Malformed(format!("group {g} is not an array")))?
                .iter()
                .map(|id| {
                    id.as_u64().map(|x| x as usize).ok_or_else(|| {
                        LlmError::Malformed(format!("group {g}: {id} is not a UAV id"))
                    })
                })
                .collect()
        })
        .collect()
}

fn strip_fences(s: &str) -> &str {
    let t = s.trim();
    if let Some(rest) = t.strip_prefix("```") {
        // ```json\n … ```
        let body = rest.split_once('\n').map(|(_, b)| b).unwrap_or("");
        return body.trim_end().strip_suffix("```").unwrap_or(body).trim();
    }
    t
}

/// The OpenAI-compatible client.
#[derive(Debug)]
pub struct LlmClient {
    cfg: LlmConfig,
    http: reqwest::blocking::Client,
}

impl LlmClient {
    /// A client for `cfg` (validated).
    pub fn new(cfg: LlmConfig) -> Result<Self, String> {
        cfg.validate()?;
        let http = reqwest::blocking::Client::builder()
            .timeout(Duration::from_secs_f64(cfg.timeout_s))
            .build()
            .map_err(|e| format!("cannot build the HTTP client: {e}"))?;
        Ok(LlmClient { cfg, http })
    }

    /// The config.
    pub fn config(&self) -> &LlmConfig {
        &self.cfg
    }

    /// The key, if its variable is set and not empty.
    fn key(&self) -> Option<String> {
        std::env::var(&self.cfg.api_key_env)
            .ok()
            .filter(|k| !k.is_empty())
    }

    /// Whether the API key variable is set, in words (never the key).
    pub fn key_status(&self) -> String {
        let var = &self.cfg.api_key_env;
        if var.is_empty() {
            "no API key variable configured".into()
        } else if self.key().is_some() {
            format!("{var} is set")
        } else {
            format!("{var} is unset: requests go without a key")
        }
    }

    /// The request body for a conversation.
    pub fn request_body(&self, messages: &[Value], n_uavs: usize) -> Value {
        let mut body = json!({
            "model": self.cfg.model,
            "messages": messages,
            "max_tokens": self.cfg.max_tokens,
            "temperature": self.cfg.temperature,
        });
        let schema = reply_schema(n_uavs, self.cfg.reply_format);
        let rf = match self.cfg.mode {
            LlmMode::JsonSchema => Some(json!({
                "type": "json_schema",
                "json_schema": {"name": "uav_grouping", "strict": true, "schema": schema}
            })),
            LlmMode::JsonObject => Some(json!({"type": "json_object"})),
            LlmMode::JsonObjectSchema => Some(json!({"type": "json_object", "schema": schema})),
            LlmMode::None => None,
        };
        if let Some(rf) = rf {
            body["response_format"] = rf;
        }
        body
    }

    /// One chat completion; returns the assistant's content. A 429 whose
    /// `Retry-After` fits within the timeout is waited out and retried
    /// (at most twice).
    pub fn complete(&self, messages: &[Value], n_uavs: usize) -> Result<String, LlmError> {
        let url = format!(
            "{}/chat/completions",
            self.cfg.base_url.trim_end_matches('/')
        );
        let body = self.request_body(messages, n_uavs);
        let started = Instant::now();
        let budget = Duration::from_secs_f64(self.cfg.timeout_s);
        let mut waits = 0;
        loop {
            let mut req = self.http.post(&url).json(&body);
            if let Some(key) = self.key() {
                req = req.bearer_auth(key);
            }
            let resp = req
                .send()
                .map_err(|e| transport_error(&e, self.cfg.timeout_s))?;
            let status = resp.status();
            if status.as_u16() == 429 {
                let after = resp
                    .headers()
                    .get(reqwest::header::RETRY_AFTER)
                    .and_then(|v| v.to_str().ok())
                    .map(str::to_string)
                    .unwrap_or_else(|| "unspecified".into());
                let wait = after
                    .trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|w| w.is_finite() && *w >= 0.0);
                match wait {
                    Some(w)
                        if waits < 2 && started.elapsed() + Duration::from_secs_f64(w) < budget =>
                    {
                        waits += 1;
                        std::thread::sleep(Duration::from_secs_f64(w));
                        continue;
                    }
                    _ => return Err(LlmError::RateLimited(after)),
                }
            }
            let text = resp
                .text()
                .map_err(|e| transport_error(&e, self.cfg.timeout_s))?;
            if !status.is_success() {
                let mut body: String = text.chars().take(200).collect();
                if !self.cfg.api_key_env.is_empty() && self.key().is_none() {
                    // Keyless local servers work; a refusal says why it may be.
                    body.push_str(&format!(" ({})", self.key_status()));
                }
                return Err(LlmError::Http {
                    status: status.as_u16(),
                    body,
                });
            }
            let v: Value = serde_json::from_str(&text)
                .map_err(|e| LlmError::Malformed(format!("response is not JSON: {e}")))?;
            return v
                .pointer("/choices/0/message/content")
                .and_then(Value::as_str)
                .map(str::to_string)
                .ok_or_else(|| LlmError::Malformed("no choices[0].message.content".into()));
        }
    }
}

fn transport_error(e: &reqwest::Error, timeout_s: f64) -> LlmError {
    if e.is_timeout() {
        LlmError::Timeout(timeout_s)
    } else {
        // The URL is part of reqwest's message; the key never is (it is a
        // header).
        let mut msg = e.to_string();
        let mut src = std::error::Error::source(e);
        while let Some(s) = src {
            msg.push_str(": ");
            msg.push_str(&s.to_string());
            src = s.source();
        }
        LlmError::Connection(msg)
    }
}

/// The system message of every request.
pub const SYSTEM_PROMPT: &str = "You assign UAVs of an inspection swarm to groups. \
Answer with a single JSON object only.";

/// The cache key of a swarm state: positions on a `grid` (m), energy in
/// tenths, the open faults, with the model and template.
pub fn cache_key(swarm: &Swarm, grid: f32, model: &str, template: &str) -> String {
    let r = |x: f32| (x / grid).round() as i64;
    let mut k = format!("{model}|{:016x}|{}", fxhash(template), swarm.name);
    for u in &swarm.uavs {
        k.push_str(&format!(
            "|u{},{},{}",
            r(u.pos[0]),
            r(u.pos[1]),
            (u.energy_frac * 10.0).round() as i64
        ));
    }
    for f in &swarm.open_faults {
        k.push_str(&format!("|f{},{}", r(f[0]), r(f[1])));
    }
    k
}

/// FNV-1a, for the template's part of the cache key (stable across runs
/// and platforms, unlike `DefaultHasher`).
fn fxhash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// What [`LlmGrouper::request`] produced.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LlmResult {
    /// The grouping used.
    pub grouping: Grouping,
    /// Its outcome.
    pub outcome: GroupingOutcome,
}

/// The LLM grouper: client, template, cache, heuristic fallback.
#[derive(Debug)]
pub struct LlmGrouper {
    client: LlmClient,
    template: PromptTemplate,
    cache: BTreeMap<String, Vec<Vec<usize>>>,
    cache_file: Option<PathBuf>,
    last: GroupingOutcome,
}

impl LlmGrouper {
    /// A grouper for `cfg` (its template is loaded and checked).
    pub fn new(cfg: LlmConfig) -> Result<Self, String> {
        let template = cfg.template()?;
        Ok(LlmGrouper {
            client: LlmClient::new(cfg)?,
            template,
            cache: BTreeMap::new(),
            cache_file: None,
            last: GroupingOutcome {
                source: GroupingSource::Llm,
                error: None,
            },
        })
    }

    /// Persists the cache in `path` (loaded now if it exists; a file that
    /// does not parse is an error, not silently replaced).
    pub fn with_cache_file(mut self, path: &Path) -> Result<Self, String> {
        if path.exists() {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            self.cache = serde_json::from_str(&text)
                .map_err(|e| format!("{}: not a grouping cache: {e}", path.display()))?;
        }
        self.cache_file = Some(path.to_path_buf());
        Ok(self)
    }

    /// Cached groupings.
    pub fn cache_len(&self) -> usize {
        self.cache.len()
    }

    /// Whether the API key variable is set, in words (never the key):
    /// `"none configured"`, `"VAR is set"` or `"VAR is unset: requests go
    /// without a key"`.
    pub fn key_status(&self) -> String {
        self.client.key_status()
    }

    /// The prompt for `swarm`, exactly as sent.
    pub fn prompt(&self, swarm: &Swarm) -> String {
        self.template.render(swarm, self.client.cfg.reply_format)
    }

    /// The first request's body for `swarm`, exactly as sent.
    pub fn request_body(&self, swarm: &Swarm) -> Value {
        self.client
            .request_body(&self.messages(swarm), swarm.n_uavs())
    }

    fn messages(&self, swarm: &Swarm) -> Vec<Value> {
        let mut prompt = self.prompt(swarm);
        // DashScope's json_object mode wants the word "JSON" in the prompt.
        if self.client.cfg.mode == LlmMode::JsonObject && !prompt.contains("JSON") {
            prompt.push_str("\nReply in JSON.");
        }
        vec![
            json!({"role": "system", "content": SYSTEM_PROMPT}),
            json!({"role": "user", "content": prompt}),
        ]
    }

    fn ask(
        &self,
        messages: &[Value],
        n: usize,
    ) -> Result<(String, Grouping), (Option<String>, LlmError)> {
        let content = self.client.complete(messages, n).map_err(|e| (None, e))?;
        let groups = parse_reply(&content, self.client.cfg.reply_format, n)
            .map_err(|e| (Some(content.clone()), e))?;
        let g = Grouping::from_groups(&groups, n)
            .map_err(|e| (Some(content.clone()), LlmError::Invalid(e.to_string())))?;
        Ok((content, g))
    }

    /// Groups `swarm`: cache, then the LLM (one retry of an
    /// invalid reply), then the heuristic.
    pub fn request(&mut self, swarm: &Swarm) -> LlmResult {
        let n = swarm.n_uavs();
        let key = cache_key(
            swarm,
            self.client.cfg.cache_grid_m,
            &self.client.cfg.model,
            self.template.text(),
        );
        if let Some(groups) = self.cache.get(&key) {
            if let Ok(g) = Grouping::from_groups(groups, n) {
                return LlmResult {
                    grouping: g,
                    outcome: GroupingOutcome {
                        source: GroupingSource::Cache,
                        error: None,
                    },
                };
            }
        }
        let mut messages = self.messages(swarm);
        let result = match self.ask(&messages, n) {
            Ok((_, g)) => Ok((g, GroupingSource::Llm, None)),
            Err((content, e)) if e.is_reply_error() => {
                messages.push(json!({"role": "assistant", "content": content.unwrap_or_default()}));
                let g_max = swarmpilot_runtime::actor::G_MAX.min(n.max(1));
                let rule = match self.client.cfg.reply_format {
                    ReplyFormat::PerUav => format!(
                        "Every UAV from uav_0 to uav_{} needs one group label from 0 to {}",
                        n.saturating_sub(1),
                        g_max - 1
                    ),
                    ReplyFormat::Groups => format!(
                        "Every UAV id from 0 to {} must appear in exactly one group, with at most {g_max} non-empty groups",
                        n.saturating_sub(1)
                    ),
                };
                messages.push(json!({"role": "user", "content": format!(
                    "That reply is not valid: {e}. {rule}. Reply again with the JSON object only."
                )}));
                match self.ask(&messages, n) {
                    Ok((_, g)) => Ok((g, GroupingSource::LlmRetry, Some(e.to_string()))),
                    Err((_, e2)) => Err(format!("{e}; retry: {e2}")),
                }
            }
            Err((_, e)) => Err(e.to_string()),
        };
        match result {
            Ok((g, source, error)) => {
                self.cache.insert(key, g.groups());
                if let Some(path) = &self.cache_file {
                    let text = serde_json::to_string_pretty(&self.cache).expect("cache serialises");
                    // Atomically: a crash never leaves a torn cache.
                    let written = atomicwrites::AtomicFile::new(path, atomicwrites::AllowOverwrite)
                        .write(|f| std::io::Write::write_all(f, text.as_bytes()));
                    if let Err(e) = written {
                        eprintln!(
                            "swarmpilot: cannot write the grouping cache {}: {e}",
                            path.display()
                        );
                    }
                }
                LlmResult {
                    grouping: g,
                    outcome: GroupingOutcome { source, error },
                }
            }
            Err(reason) => LlmResult {
                grouping: HeuristicGrouper.group(swarm),
                outcome: GroupingOutcome {
                    source: GroupingSource::Fallback,
                    error: Some(reason),
                },
            },
        }
    }
}

impl Grouper for LlmGrouper {
    fn group(&mut self, swarm: &Swarm) -> Grouping {
        let r = self.request(swarm);
        self.last = r.outcome;
        r.grouping
    }

    fn last_outcome(&self) -> GroupingOutcome {
        self.last.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_plain_fenced_and_rejects_garbage() {
        assert_eq!(
            parse_groups(r#"{"groups": [[0, 2], [1]]}"#).unwrap(),
            vec![vec![0, 2], vec![1]]
        );
        let fenced = "```json\n{\"groups\": [[1], [0]]}\n```";
        assert_eq!(parse_groups(fenced).unwrap(), vec![vec![1], vec![0]]);
        let chatty = "Sure! Here you go: {\"groups\": [[0,1,2]]} Hope it helps.";
        assert_eq!(parse_groups(chatty).unwrap(), vec![vec![0, 1, 2]]);
        for bad in [
            "",
            "no json",
            "{\"groups\": 3}",
            "{\"groups\": [[\"a\"]]}",
            "{\"grps\": []}",
            "{oops}",
        ] {
            assert!(
                matches!(parse_groups(bad), Err(LlmError::Malformed(_))),
                "{bad}"
            );
        }
    }

    #[test]
    fn config_validation_names_fields() {
        assert!(LlmConfig::default().validate().is_ok());
        let bad = LlmConfig {
            base_url: "ftp://x".into(),
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("base_url"));
        let bad = LlmConfig {
            timeout_s: 0.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("timeout_s"));
    }

    #[test]
    fn modes_read_as_configs_write_them() {
        for m in LlmMode::ALL {
            assert_eq!(m.name().parse::<LlmMode>(), Ok(m));
            assert_eq!(serde_json::to_value(m).unwrap(), json!(m.name()));
        }
        let e = "json".parse::<LlmMode>().unwrap_err();
        assert!(
            e.contains("json_schema, json_object, json_object_schema, none"),
            "{e}"
        );
    }

    #[test]
    fn the_cache_key_rounds_the_swarm() {
        use swarmpilot_sim::{Scenario, UavSnapshot};
        let sc = Scenario::load("3x8").unwrap();
        let u = |x: f32, y: f32, e: f32| UavSnapshot {
            pos: [x, y],
            vel: [1.0, 0.0],
            energy_frac: e,
            active: true,
        };
        let swarm = Swarm::new(
            &sc,
            vec![u(10.2, 20.7, 1.0), u(49.9, 50.1, 0.54)],
            vec![[30.0, 31.4], [80.6, 5.0]],
        );
        let k = cache_key(&swarm, 5.0, "m", "t");
        let want = format!(
            "m|{:016x}|{}|u2,4,10|u10,10,5|f6,6|f16,1",
            fxhash("t"),
            sc.name
        );
        assert_eq!(k, want);
    }

    #[test]
    fn per_uav_replies_parse_into_groups_or_say_what_is_wrong() {
        let g = |t: &str| parse_reply(t, ReplyFormat::PerUav, 3);
        assert_eq!(
            g(r#"{"uav_0": 2, "uav_1": 0, "uav_2": 2}"#).unwrap(),
            vec![vec![1], vec![0, 2]],
            "by ascending label, the empty label 1 dropped"
        );
        assert_eq!(
            g("```json\n{\"uav_2\": 0, \"uav_0\": 0, \"uav_1\": 0}\n```").unwrap(),
            vec![vec![0, 1, 2]]
        );
        for (bad, needle) in [
            (r#"{"uav_0": 0, "uav_1": 1}"#, "UAV 2 has no label"),
            (
                r#"{"uav_0": 0, "uav_1": 1, "uav_2": 3}"#,
                "UAV 2 has label 3",
            ),
            (
                r#"{"uav_0": 0, "uav_1": -1, "uav_2": 0}"#,
                "UAV 1 has label -1",
            ),
            (
                r#"{"uav_0": 0, "uav_1": "a", "uav_2": 0}"#,
                "UAV 1 has label",
            ),
            (
                r#"{"uav_0": 0, "uav_1": 0, "uav_2": 0, "uav_3": 1}"#,
                "unknown key \"uav_3\"",
            ),
            (r#"{"groups": [[0, 1, 2]]}"#, "unknown key \"groups\""),
            ("[0, 1]", "no JSON object"),
        ] {
            let e = g(bad).unwrap_err().to_string();
            assert!(e.contains(needle), "{bad}: {e}");
        }
        assert_eq!(
            prompt::reply_example(5, ReplyFormat::PerUav),
            r#"{"uav_0": 0, "uav_1": 0, "uav_2": 1, "uav_3": 1, "uav_4": 2}"#
        );
        assert_eq!("groups".parse::<ReplyFormat>(), Ok(ReplyFormat::Groups));
        assert!("list".parse::<ReplyFormat>().is_err());
    }
}
