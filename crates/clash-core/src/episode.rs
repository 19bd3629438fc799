//! Episodes in the R2R-CE schema (`R2R_VLNCE_v1-2_preprocessed`), field for field.

use serde::{Deserialize, Serialize};

/// One R2R-CE episode: one instruction on one path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Episode {
    pub episode_id: u64,
    pub trajectory_id: u64,
    /// `mp3d/<scan>/<scan>.glb` for Matterport scenes, `clash/<name>/<name>.json` for scenes of
    /// the built-in world.
    pub scene_id: String,
    pub start_position: [f64; 3],
    /// Quaternion `[x, y, z, w]`.
    pub start_rotation: [f64; 4],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<EpisodeInfo>,
    /// Empty on the test split (R2R-CE's test file has no `goals` key; files clash writes
    /// have `"goals": []`, which habitat-lab's `R2RVLN-v1` reader needs).
    #[serde(default)]
    pub goals: Vec<Goal>,
    pub instruction: Instruction,
    /// `None` on the test split. Read from a missing key or `[]`; written as `[]` when
    /// `None`, since habitat-lab's `R2RVLN-v1` reader needs the key on every episode.
    #[serde(
        default,
        deserialize_with = "empty_as_none",
        serialize_with = "none_as_empty"
    )]
    pub reference_path: Option<Vec<[f64; 3]>>,
    /// Object-goal (REVERIE-style) episodes: the target object's id, unique within its scene
    /// (REVERIE's `objId`); absent on R2R episodes.
    #[serde(rename = "objId", default, skip_serializing_if = "Option::is_none")]
    pub obj_id: Option<u64>,
    /// The target object's category (`"lamp"`; habitat's ObjectNav field name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_category: Option<String>,
    /// The target object's centre, in the episode's frame (`[x, y, z]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_position: Option<[f64; 3]>,
}

/// The kind of instruction an episode has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskStyle {
    /// R2R: a route, step by step.
    R2r,
    /// REVERIE: a short, high-level instruction naming a remote target object; no route.
    Reverie,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeInfo {
    /// Geodesic start-to-goal distance (metres); d0 of SPL.
    pub geodesic_distance: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    pub position: [f64; 3],
    pub radius: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Instruction {
    pub instruction_text: String,
    /// Vocabulary ids, zero-padded to a fixed length (200 in R2R-CE).
    pub instruction_tokens: Vec<u32>,
}

impl Episode {
    /// REVERIE-style when the episode names a target object, R2R otherwise.
    pub fn style(&self) -> TaskStyle {
        if self.obj_id.is_some() || self.object_category.is_some() {
            TaskStyle::Reverie
        } else {
            TaskStyle::R2r
        }
    }
    /// The (first) goal position, if the split has goals.
    pub fn goal_position(&self) -> Option<crate::Vec3> {
        self.goals
            .first()
            .map(|g| crate::Vec3::from_array(g.position))
    }
    pub fn start_position(&self) -> crate::Vec3 {
        crate::Vec3::from_array(self.start_position)
    }
    pub fn start_pose(&self) -> crate::Pose {
        crate::Pose::new(
            self.start_position(),
            crate::heading_from_quat(self.start_rotation),
        )
    }
}

/// A dense ground-truth follower path, as the `{split}_gt.json.gz` files store one per episode:
/// the start and the position after every MOVE_FORWARD, the number of forward steps and all
/// action ids (STOP last).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundTruthPath {
    pub locations: Vec<[f64; 3]>,
    pub forward_steps: usize,
    pub actions: Vec<u8>,
}

fn empty_as_none<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Option<Vec<[f64; 3]>>, D::Error> {
    let v: Option<Vec<[f64; 3]>> = serde::Deserialize::deserialize(d)?;
    Ok(v.filter(|p| !p.is_empty()))
}

fn none_as_empty<S: serde::Serializer>(p: &Option<Vec<[f64; 3]>>, s: S) -> Result<S::Ok, S::Error> {
    serde::Serialize::serialize(p.as_deref().unwrap_or(&[]), s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_split_episode() -> Episode {
        Episode {
            episode_id: 7,
            trajectory_id: 3,
            scene_id: "clash/test-000/test-000.json".into(),
            start_position: [1.0, 0.0, 2.0],
            start_rotation: [0.0, 0.0, 0.0, 1.0],
            info: None,
            goals: Vec::new(),
            instruction: Instruction {
                instruction_text: "Walk to the lamp.".into(),
                instruction_tokens: vec![4, 5],
            },
            reference_path: None,
            obj_id: None,
            object_category: None,
            object_position: None,
        }
    }

    /// habitat-lab's `VLNEpisode` needs both keys on every episode, a goal-hidden one too.
    #[test]
    fn a_test_split_episode_writes_empty_goals_and_path_and_reads_back_without_them() {
        let json = serde_json::to_value(test_split_episode()).expect("json");
        assert_eq!(json["goals"], serde_json::json!([]));
        assert_eq!(json["reference_path"], serde_json::json!([]));
        let back: Episode = serde_json::from_value(json).expect("read");
        assert!(back.goals.is_empty() && back.reference_path.is_none());
        // R2R-CE's own test file has neither key.
        let mut raw = serde_json::to_value(test_split_episode()).expect("json");
        let obj = raw.as_object_mut().expect("object");
        obj.remove("goals");
        obj.remove("reference_path");
        let back: Episode = serde_json::from_value(raw).expect("read");
        assert!(back.goals.is_empty() && back.reference_path.is_none());
        // A real path reads back as itself.
        let mut with_path = test_split_episode();
        with_path.reference_path = Some(vec![[1.0, 0.0, 2.0], [3.0, 0.0, 2.0]]);
        let back: Episode =
            serde_json::from_value(serde_json::to_value(&with_path).expect("json")).expect("read");
        assert_eq!(back.reference_path, with_path.reference_path);
    }
}
