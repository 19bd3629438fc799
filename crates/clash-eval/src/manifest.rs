//! `run.json`: what a run was asked for, typed, so a resumed or merged run can say which
//! setting differs and the report can read it without guessing at keys.

use clash_ucm::Strategy;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// What was asked for; stored as `run.json` so a resumed run can check it is the same run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    pub split: String,
    pub agent: String,
    pub data: String,
    pub limit: Option<usize>,
    pub shard: Option<(usize, usize)>,
    pub success_distance: f64,
    pub max_steps: usize,
    pub seed: u64,
    /// The agent's settings that change results (parts, checkpoints, the reasoner, the
    /// strategy), compared on resume.
    #[serde(default)]
    pub options: RunOptions,
}

impl RunManifest {
    /// The agent with its parts, as tables show it: `oracle-hier[lidar,map]`.
    pub fn agent_label(&self) -> String {
        // A planner other than the shipped one shows its folder name: `rsmp:rsmp-nocausal`.
        let o = &self.options;
        let agent = match &o.planner {
            Some(p) if p != "rsmp-tiny" => format!("{}:{p}", self.agent),
            _ => self.agent.clone(),
        };
        let label = match (&o.waypoints, &o.controller) {
            (Some(w), Some(c)) => format!("{agent}[{w},{c}]"),
            _ => agent,
        };
        // An instruction ablation says so in every row.
        match &o.instructions {
            Some(how) => format!("{label} (instructions {how})"),
            None => label,
        }
    }
}

/// The settings two manifests differ in, in words: `success_distance: 3 in the run directory,
/// 2.5 now`, `rlmr_temperature: not set in the run directory, 0.7 now`.
pub fn manifest_differences(stored: &RunManifest, now: &RunManifest) -> Vec<String> {
    differences(stored, now, ("in the run directory", "now"))
}

/// As [`manifest_differences`], with the words that say where each value comes from.
pub(crate) fn differences(
    stored: &RunManifest,
    now: &RunManifest,
    (at_a, at_b): (&str, &str),
) -> Vec<String> {
    fn opt<T: std::fmt::Debug>(v: &Option<T>) -> String {
        match v {
            Some(x) => format!("{x:?}"),
            None => "not set".into(),
        }
    }
    let mut out = Vec::new();
    let mut field = |name: &str, a: String, b: String| {
        if a != b {
            out.push(format!("{name}: {a} {at_a}, {b} {at_b}"));
        }
    };
    field("split", stored.split.clone(), now.split.clone());
    field("agent", stored.agent.clone(), now.agent.clone());
    field("data", stored.data.clone(), now.data.clone());
    field("limit", opt(&stored.limit), opt(&now.limit));
    field(
        "shard",
        stored
            .shard
            .map_or("none".into(), |(i, n)| format!("{i}/{n}")),
        now.shard.map_or("none".into(), |(i, n)| format!("{i}/{n}")),
    );
    field(
        "success_distance",
        stored.success_distance.to_string(),
        now.success_distance.to_string(),
    );
    field(
        "max_steps",
        stored.max_steps.to_string(),
        now.max_steps.to_string(),
    );
    field("seed", stored.seed.to_string(), now.seed.to_string());
    for ((name, a), (_, b)) in stored
        .options
        .entries()
        .into_iter()
        .zip(now.options.entries())
    {
        let show = |v: Option<String>| v.unwrap_or_else(|| "not set".into());
        field(name, show(a), show(b));
    }
    out
}

/// The agent's settings that change results, as `run.json`'s `options`. A run records only
/// what applies to its agent (a field that does not is absent). Names and paths are kept as
/// the command line spells them (`lidar`, `0.8`), the form run.json has always had, so older
/// run folders still resume; a key this version does not know is an error that names it.
/// Fields are in the alphabetical order run.json has always had.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunOptions {
    /// The planner's folder (canonical path).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    /// `--controller` (hierarchical agents).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<String>,
    /// A learned controller's checkpoint (canonical path).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller_checkpoint: Option<String>,
    /// `lidar` when the planner's depth is made from the scan.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<String>,
    /// `--episodes`: the ids run, comma-separated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<String>,
    /// An instruction ablation (`shuffled`, `empty`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instructions: Option<String>,
    /// The planner's folder name (`rsmp-tiny`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planner: Option<String>,
    /// The large reasoner: `simulated` or a server's URL.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_confidence: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_images: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_margin_c: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_margin_scale: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_max_tokens: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_model: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_p: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_prompts: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_temperature: Option<String>,
    /// `off` when sliding along walls is off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sliding: Option<String>,
    /// The strategy as tables label it (τ rounded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strategy: Option<String>,
    /// The strategy in full precision, stored as a JSON string (the label rounds τ, and a
    /// resumed run must not mix runs whose τ differs beyond it).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        serialize_with = "strategy_as_string",
        deserialize_with = "strategy_from_string"
    )]
    pub strategy_spec: Option<Strategy>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waypoint_checkpoint: Option<String>,
    /// `--waypoints` (hierarchical agents).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waypoints: Option<String>,
}

impl RunOptions {
    /// Every setting by its run.json name, in that order (`None` where not set): what
    /// resume compares and what the report lists.
    pub fn entries(&self) -> Vec<(&'static str, Option<String>)> {
        let spec = self.strategy_spec.as_ref().map(strategy_json);
        vec![
            ("checkpoint", self.checkpoint.clone()),
            ("controller", self.controller.clone()),
            ("controller_checkpoint", self.controller_checkpoint.clone()),
            ("depth", self.depth.clone()),
            ("episodes", self.episodes.clone()),
            ("instructions", self.instructions.clone()),
            ("planner", self.planner.clone()),
            ("rlmr", self.rlmr.clone()),
            ("rlmr_confidence", self.rlmr_confidence.clone()),
            ("rlmr_images", self.rlmr_images.clone()),
            ("rlmr_margin_c", self.rlmr_margin_c.clone()),
            ("rlmr_margin_scale", self.rlmr_margin_scale.clone()),
            ("rlmr_max_tokens", self.rlmr_max_tokens.clone()),
            ("rlmr_model", self.rlmr_model.clone()),
            ("rlmr_p", self.rlmr_p.clone()),
            ("rlmr_prompts", self.rlmr_prompts.clone()),
            ("rlmr_temperature", self.rlmr_temperature.clone()),
            ("sliding", self.sliding.clone()),
            ("strategy", self.strategy.clone()),
            ("strategy_spec", spec),
            ("waypoint_checkpoint", self.waypoint_checkpoint.clone()),
            ("waypoints", self.waypoints.clone()),
        ]
    }

    /// τ of a conformal run.
    pub fn conformal_tau(&self) -> Option<f64> {
        match self.strategy_spec {
            Some(Strategy::Conformal { tau }) => Some(tau),
            _ => None,
        }
    }
}

fn strategy_json(s: &Strategy) -> String {
    // A Strategy is plain data (enums, numbers): serialising it cannot fail.
    serde_json::to_string(s).unwrap_or_else(|e| format!("unserialisable strategy: {e}"))
}

fn strategy_as_string<S: Serializer>(s: &Option<Strategy>, ser: S) -> Result<S::Ok, S::Error> {
    match s {
        Some(s) => ser.serialize_str(&serde_json::to_string(s).map_err(serde::ser::Error::custom)?),
        None => ser.serialize_none(),
    }
}

fn strategy_from_string<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Strategy>, D::Error> {
    let text = String::deserialize(d)?;
    serde_json::from_str(&text).map(Some).map_err(|e| {
        serde::de::Error::custom(format!("strategy_spec {text:?} is not a strategy: {e}"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A clash run's run.json as earlier versions wrote it (options as a sorted string map,
    /// the strategy as a JSON string) reads into the typed options and writes back
    /// byte-identical, so older run folders still resume.
    #[test]
    fn run_json_round_trips_byte_identical() {
        let text = r#"{
  "split": "val_unseen",
  "agent": "clash",
  "data": "/data",
  "limit": 50,
  "shard": null,
  "success_distance": 3.0,
  "max_steps": 500,
  "seed": 0,
  "options": {
    "checkpoint": "/m/rsmp-tiny",
    "controller": "map",
    "planner": "rsmp-tiny",
    "rlmr": "simulated",
    "rlmr_confidence": "0.8",
    "rlmr_p": "0.8",
    "strategy": "UCM conformal τ = 0.998",
    "strategy_spec": "{\"Conformal\":{\"tau\":0.998494237428531}}",
    "waypoints": "lidar"
  }
}"#;
        let m: RunManifest = serde_json::from_str(text).expect("reads");
        assert_eq!(m.options.conformal_tau(), Some(0.998494237428531));
        assert_eq!(m.agent_label(), "clash[lidar,map]");
        assert_eq!(serde_json::to_string_pretty(&m).expect("writes"), text);
    }

    /// An option this version does not know, or a strategy that is not one, is an error that
    /// names it; a changed option is named by resume's differences.
    #[test]
    fn unknown_options_and_bad_strategies_are_named() {
        let base = r#"{"split":"s","agent":"rsmp","data":"d","limit":null,"shard":null,"success_distance":3.0,"max_steps":500,"seed":0,"options":"#;
        let e = serde_json::from_str::<RunManifest>(&format!("{base}{{\"colour\":\"red\"}}}}"))
            .expect_err("unknown key");
        assert!(e.to_string().contains("colour"), "{e}");
        let e = serde_json::from_str::<RunManifest>(&format!(
            "{base}{{\"strategy_spec\":\"{{\\\"Bogus\\\":1}}\"}}}}"
        ))
        .expect_err("bad strategy");
        assert!(e.to_string().contains("strategy_spec"), "{e}");
        let a: RunManifest = serde_json::from_str(&format!("{base}{{}}}}")).expect("reads");
        let mut b = a.clone();
        b.options.rlmr_temperature = Some("0.7".into());
        assert_eq!(
            manifest_differences(&a, &b),
            vec!["rlmr_temperature: not set in the run directory, 0.7 now"]
        );
    }
}
