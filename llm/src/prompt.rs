//! The grouping prompt (§IV-C): a user-editable template in three parts —
//! task-level constraints, agent-level properties, spatial layout — with
//! `{{placeholder}}` fields filled from the env's state, and the bounded
//! JSON schema of the reply.
//!
//! Placeholders: `{{n_uavs}}`, `{{g_max}}`, `{{area_m}}`, `{{uav_ids}}`,
//! `{{agents}}` (one line per UAV: id, position, velocity, remaining
//! energy), `{{faults}}`, `{{zones}}`, `{{walls}}`, `{{reply_example}}`
//! (an example reply in the configured format). An unknown placeholder
//! is an error when the template is loaded, not a silent blank.

use crate::ReplyFormat;
use serde_json::{json, Value};
use std::path::Path;
use swarmpilot_runtime::actor::G_MAX;
use swarmpilot_sim::Swarm;

/// The shipped template (`llm/prompts/grouping.txt`).
pub const DEFAULT_TEMPLATE: &str = include_str!("../prompts/grouping.txt");

/// The placeholders a template may use.
pub const PLACEHOLDERS: [&str; 9] = [
    "n_uavs",
    "g_max",
    "area_m",
    "uav_ids",
    "agents",
    "faults",
    "zones",
    "walls",
    "reply_example",
];

/// A checked prompt template.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PromptTemplate {
    text: String,
}

impl PromptTemplate {
    /// Checks that every `{{…}}` names a known placeholder.
    pub fn new(text: &str) -> Result<Self, String> {
        let mut rest = text;
        while let Some(i) = rest.find("{{") {
            let after = &rest[i + 2..];
            let end = after
                .find("}}")
                .ok_or_else(|| "prompt template: unclosed {{".to_string())?;
            let name = after[..end].trim();
            if !PLACEHOLDERS.contains(&name) {
                return Err(format!(
                    "prompt template: unknown placeholder {{{{{name}}}}} (known: {})",
                    PLACEHOLDERS.join(", ")
                ));
            }
            rest = &after[end + 2..];
        }
        Ok(PromptTemplate { text: text.into() })
    }

    /// The shipped default.
    pub fn default_template() -> Self {
        Self::new(DEFAULT_TEMPLATE).expect("the shipped template is valid")
    }

    /// Reads a template file.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read prompt template {}: {e}", path.display()))?;
        Self::new(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The raw template text.
    pub fn text(&self) -> &str {
        &self.text
    }

    /// The prompt for `swarm`, its reply asked for in `format`.
    pub fn render(&self, swarm: &Swarm, format: ReplyFormat) -> String {
        let n = swarm.n_uavs();
        let agents: Vec<String> = swarm
            .uavs
            .iter()
            .enumerate()
            .map(|(j, u)| {
                format!(
                    "- UAV {j}: position ({:.1}, {:.1}), velocity ({:.1}, {:.1}) m/s, remaining energy {:.0} %{}",
                    u.pos[0],
                    u.pos[1],
                    u.vel[0],
                    u.vel[1],
                    100.0 * u.energy_frac,
                    if u.active { "" } else { " (out of energy)" }
                )
            })
            .collect();
        let faults: Vec<String> = swarm
            .open_faults
            .iter()
            .map(|f| format!("({:.1}, {:.1})", f[0], f[1]))
            .collect();
        let zones: Vec<String> = swarm
            .zones
            .iter()
            .map(|z| format!("({:.0}, {:.0}, {:.0}, {:.0})", z.x0, z.y0, z.x1, z.y1))
            .collect();
        let walls: Vec<String> = swarm
            .walls
            .iter()
            .map(|w| {
                format!(
                    "({:.0}, {:.0}, {:.0}, {:.0}, {:.0} m)",
                    w.x0, w.y0, w.x1, w.y1, w.height_m
                )
            })
            .collect();
        let list = |v: Vec<String>| {
            if v.is_empty() {
                "none".to_string()
            } else {
                v.join(", ")
            }
        };
        let values = [
            ("n_uavs", n.to_string()),
            ("g_max", G_MAX.min(n.max(1)).to_string()),
            ("area_m", format!("{:.0}", swarm.area_m)),
            ("uav_ids", format!("0 to {}", n.saturating_sub(1))),
            ("agents", agents.join("\n")),
            ("faults", list(faults)),
            ("zones", list(zones)),
            ("walls", list(walls)),
            ("reply_example", reply_example(n, format)),
        ];
        let mut out = String::with_capacity(self.text.len() + 512);
        let mut rest = self.text.as_str();
        while let Some(i) = rest.find("{{") {
            out.push_str(&rest[..i]);
            let after = &rest[i + 2..];
            let end = after.find("}}").expect("checked in new");
            let name = after[..end].trim();
            let v = values
                .iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| v.as_str())
                .expect("checked in new");
            out.push_str(v);
            rest = &after[end + 2..];
        }
        out.push_str(rest);
        out
    }
}

/// An example reply in `format` for `n` UAVs (labels cycling over the
/// allowed groups; groups of two).
pub fn reply_example(n: usize, format: ReplyFormat) -> String {
    let g_max = G_MAX.min(n.max(1));
    match format {
        ReplyFormat::PerUav => {
            let pairs: Vec<String> = (0..n.max(1))
                .map(|j| format!("\"uav_{j}\": {}", (j / 2) % g_max))
                .collect();
            format!("{{{}}}", pairs.join(", "))
        }
        ReplyFormat::Groups => "{\"groups\": [[0, 2], [1]]}".into(),
    }
}

/// The reply's JSON schema in `format`, bounded. Per UAV: one required key
/// per UAV id, each an integer label in `0..G_max`, no other key — every
/// reply a schema admits is a partition. Groups: agent ids as an enum of the swarm's
/// ids, at most `G_max` groups, no empty group, no group longer than the
/// swarm (grammar-constrained decoders otherwise let a small model repeat
/// ids until `max_tokens`).
pub fn reply_schema(n_uavs: usize, format: ReplyFormat) -> Value {
    if format == ReplyFormat::PerUav {
        let g_max = G_MAX.min(n_uavs.max(1));
        let props: serde_json::Map<String, Value> = (0..n_uavs)
            .map(|j| {
                (
                    format!("uav_{j}"),
                    json!({"type": "integer", "minimum": 0, "maximum": g_max - 1}),
                )
            })
            .collect();
        let required: Vec<String> = (0..n_uavs).map(|j| format!("uav_{j}")).collect();
        return json!({
            "type": "object",
            "properties": props,
            "required": required,
            "additionalProperties": false
        });
    }

    let ids: Vec<usize> = (0..n_uavs).collect();
    json!({
        "type": "object",
        "properties": {
            "groups": {
                "type": "array",
                "minItems": 1,
                "maxItems": G_MAX.min(n_uavs.max(1)),
                "items": {
                    "type": "array",
                    "minItems": 1,
                    "maxItems": n_uavs.max(1),
                    "uniqueItems": true,
                    "items": {"type": "integer", "enum": ids}
                }
            }
        },
        "required": ["groups"],
        "additionalProperties": false
    })
}
