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
