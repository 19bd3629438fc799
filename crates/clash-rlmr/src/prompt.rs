//! The structured vision-language prompt (paper Sec. "Structural vision-language prompt" and
//! "Causal chain-of-thought"): system, instruction, history, candidates, the small model's
//! suggestion, and the five reasoning steps ending in a JSON answer. The wording lives in
//! template files (`assets/prompts/system.txt`, `user.txt`, or a folder given at run time);
//! this module only fills the `{instruction}`, `{history}`, `{candidates}` and
//! `{suggestion}` slots.

use serde::{Deserialize, Serialize};
use std::path::Path;

pub const SYSTEM_TEMPLATE: &str = include_str!("../assets/prompts/system.txt");
pub const USER_TEMPLATE: &str = include_str!("../assets/prompts/user.txt");
/// Object-goal (REVERIE-style) episodes: no route to track, a target to find.
pub const OBJECT_SYSTEM_TEMPLATE: &str = include_str!("../assets/prompts/system_object.txt");
pub const OBJECT_USER_TEMPLATE: &str = include_str!("../assets/prompts/user_object.txt");

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Templates {
    pub system: String,
    pub user: String,
    /// For object-goal episodes ([`clash_core::TaskStyle::Reverie`]).
    #[serde(default = "object_system")]
    pub object_system: String,
    #[serde(default = "object_user")]
    pub object_user: String,
}

fn object_system() -> String {
    OBJECT_SYSTEM_TEMPLATE.to_string()
}
fn object_user() -> String {
    OBJECT_USER_TEMPLATE.to_string()
}

impl Default for Templates {
    fn default() -> Self {
        Self {
            system: SYSTEM_TEMPLATE.to_string(),
            user: USER_TEMPLATE.to_string(),
            object_system: object_system(),
            object_user: object_user(),
        }
    }
}

/// Why a template folder cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TemplateError {
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file} lacks the {slot} slot")]
    MissingSlot {
        file: std::path::PathBuf,
        slot: &'static str,
    },
}

impl Templates {
    /// `system.txt` and `user.txt` from `dir`, and for object-goal episodes
    /// `system_object.txt` and `user_object.txt` (the shipped ones where the folder has
    /// none); each user template must keep every slot.
    pub fn load(dir: &Path) -> Result<Self, TemplateError> {
        let read = |name: &str| {
            let p = dir.join(name);
            std::fs::read_to_string(&p).map_err(|e| TemplateError::Io { path: p, source: e })
        };
        let read_or = |name: &str, default: fn() -> String| {
            if dir.join(name).exists() {
                read(name)
            } else {
                Ok(default())
            }
        };
        let t = Self {
            system: read("system.txt")?,
            user: read("user.txt")?,
            object_system: read_or("system_object.txt", object_system)?,
            object_user: read_or("user_object.txt", object_user)?,
        };
        for (file, user) in [("user.txt", &t.user), ("user_object.txt", &t.object_user)] {
            for slot in ["{instruction}", "{history}", "{candidates}", "{suggestion}"] {
                if !user.contains(slot) {
                    return Err(TemplateError::MissingSlot {
                        file: dir.join(file),
                        slot,
                    });
                }
            }
        }
        Ok(t)
    }
}

/// A direction in words for a relative heading (CCW positive).
pub fn direction_words(heading_rad: f64) -> &'static str {
    let d = clash_core::wrap_angle_rad(heading_rad).to_degrees();
    // Eight 45° sectors, left positive.
    const SECTORS: [(f64, &str); 7] = [
        (22.5, "ahead"),
        (67.5, "ahead to the left"),
        (112.5, "to the left"),
        (157.5, "behind to the left"),
        (-22.5, "ahead to the right"),
        (-67.5, "to the right"),
        (-112.5, "behind to the right"),
    ];
    if d.abs() <= SECTORS[0].0 {
        return SECTORS[0].1;
    }
    if d > 0.0 {
        SECTORS[1..4]
            .iter()
            .find(|(hi, _)| d <= *hi)
            .map_or("behind", |s| s.1)
    } else {
        let right = [
            (-67.5, SECTORS[4].1),
            (-112.5, SECTORS[5].1),
            (-157.5, SECTORS[6].1),
        ];
        right
            .iter()
            .find(|(lo, _)| d >= *lo)
            .map_or("behind", |s| s.1)
    }
}

/// One past decision step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryStep {
    pub step: usize,
    pub chosen: clash_core::GhostId,
    /// Where the chosen node lay, relative to the agent then.
    pub heading_rad: f64,
    pub distance_m: f64,
}

/// One candidate as the prompt describes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateInfo {
    pub id: clash_core::GhostId,
    pub heading_rad: f64,
    pub distance_m: f64,
    /// Path length through the map from here.
    pub path_m: f64,
    /// Visible in the current panorama (drawn on the image).
    pub visible: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PromptInput {
    pub instruction: String,
    pub history: Vec<HistoryStep>,
    /// `stop` is described separately; these are the nodes of the prediction set.
    pub candidates: Vec<CandidateInfo>,
    pub stop_allowed: bool,
    pub suggestion: clash_core::Slot,
    pub suggestion_prob: f64,
    /// Route instructions (R2R) or an object to find (REVERIE): picks the templates.
    #[serde(default = "r2r", skip_serializing_if = "is_r2r")]
    pub style: clash_core::TaskStyle,
}

fn r2r() -> clash_core::TaskStyle {
    clash_core::TaskStyle::R2r
}
fn is_r2r(s: &clash_core::TaskStyle) -> bool {
    *s == clash_core::TaskStyle::R2r
}

fn fill(t: &str, slots: &[(&str, String)]) -> String {
    let mut s = t.to_string();
    for (k, v) in slots {
        s = s.replace(k, v);
    }
    s
}

/// The system and user texts.
pub fn render(t: &Templates, p: &PromptInput) -> (String, String) {
    let history = if p.history.is_empty() {
        "No steps yet: this is the start.".to_string()
    } else {
        p.history
            .iter()
            .map(|h| {
                format!(
                    "- step {}: went to {} ({}, {:.1} m away)",
                    h.step,
                    h.chosen,
                    direction_words(h.heading_rad),
                    h.distance_m
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let mut cands: Vec<String> = p
        .candidates
        .iter()
        .map(|c| {
            format!(
                "- {}: {}, {:.1} m away ({:.1} m along the map){}",
                c.id,
                direction_words(c.heading_rad),
                c.distance_m,
                c.path_m,
                if c.visible {
                    ", marked in the image"
                } else {
                    ", seen earlier, not in this image"
                }
            )
        })
        .collect();
    if p.stop_allowed {
        cands.push("- stop: the goal is here, end the episode".into());
    }
    let suggestion = format!("{} (probability {:.2})", p.suggestion, p.suggestion_prob);
    let (system, user_t) = match p.style {
        clash_core::TaskStyle::R2r => (&t.system, &t.user),
        clash_core::TaskStyle::Reverie => (&t.object_system, &t.object_user),
    };
    let user = fill(
        user_t,
        &[
            ("{instruction}", p.instruction.clone()),
            ("{history}", history),
            ("{candidates}", cands.join("\n")),
            ("{suggestion}", suggestion),
        ],
    );
    (system.clone(), user)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prompt_has_the_five_parts_and_fills_every_slot() {
        let p = PromptInput {
            instruction: "Walk past the red sofa and stop in the kitchen.".into(),
            history: vec![HistoryStep {
                step: 0,
                chosen: clash_core::GhostId::nth(2),
                heading_rad: 1.2,
                distance_m: 2.4,
            }],
            candidates: vec![
                CandidateInfo {
                    id: clash_core::GhostId::nth(8),
                    heading_rad: -1.5,
                    distance_m: 1.8,
                    path_m: 1.8,
                    visible: true,
                },
                CandidateInfo {
                    id: clash_core::GhostId::nth(10),
                    heading_rad: 0.1,
                    distance_m: 2.2,
                    path_m: 4.0,
                    visible: false,
                },
            ],
            stop_allowed: true,
            suggestion: clash_core::GhostId::nth(10).into(),
            suggestion_prob: 0.56,
            style: clash_core::TaskStyle::R2r,
        };
        let (system, user) = render(&Templates::default(), &p);
        assert!(system.contains("reasoner"));
        // An object-goal episode gets the object templates: a target to find, no route.
        let object = PromptInput {
            instruction: "Go to the bedroom and bring me the lamp next to the bed.".into(),
            style: clash_core::TaskStyle::Reverie,
            ..p.clone()
        };
        let (osys, ouser) = render(&Templates::default(), &object);
        assert!(osys.contains("no route to track"), "{osys}");
        assert!(ouser.contains("Search status") && ouser.contains("lamp next to the bed"));
        assert!(!ouser.contains("Trajectory status"), "{ouser}");
        assert!(ouser.contains("- g8: to the right, 1.8 m away"));
        for want in [
            "red sofa",
            "step 0: went to g2 (to the left, 2.4 m away)",
            "- g8: to the right, 1.8 m away",
            "- g10: ahead, 2.2 m away (4.0 m along the map), seen earlier",
            "- stop:",
            "g10 (probability 0.56)",
            "Trajectory status",
            "Action planning",
            "Visual grounding",
            "Suggestion evaluation",
            "Final decision",
            "\"decision\"",
        ] {
            assert!(user.contains(want), "missing {want:?} in\n{user}");
        }
        assert!(!user.contains('{') || user.contains("{\"decision\""));
    }

    #[test]
    fn templates_from_a_folder_must_keep_the_slots() {
        let d = tempfile::tempdir().expect("tmp");
        std::fs::write(d.path().join("system.txt"), "sys").expect("w");
        std::fs::write(
            d.path().join("user.txt"),
            "{instruction} {history} {candidates}",
        )
        .expect("w");
        let e = Templates::load(d.path()).expect_err("must fail");
        assert!(e.to_string().contains("{suggestion}"), "{e}");
    }
}
