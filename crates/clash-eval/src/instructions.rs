//! The instruction ablation of an evaluation (`clash eval --instructions`): does the agent
//! read the instruction at all?
//!
//! A planner can reach a fair success rate from the scenes alone: episodes of a dataset share
//! lengths, room layouts and where goals tend to lie. The unimodal baselines of Thomason et
//! al. ("Shifting the Baseline: Single Modality Performance on Visual Navigation & QA",
//! NAACL 2019) measure that share by running the agent without the language. Two forms here:
//!
//! - [`InstructionSource::Shuffled`]: every episode gets the instruction of another route of
//!   the same scene (same words, rooms and objects of that house, a different path). An agent
//!   that follows its instruction loses; one that ignores it scores as before.
//! - [`InstructionSource::Empty`]: every instruction is the empty text.
//!
//! The permutation is deterministic (no random draw): within each scene, episodes in file
//! order take the instruction `k` places further on, with the smallest `k` that gives no
//! episode an instruction of its own trajectory. Episodes of scenes where no such `k` exists
//! (one trajectory among the planned episodes) are pooled across scenes and rotated the same
//! way, so they take another scene's instruction; [`Ablation::other_scene`] counts them.

use crate::EvalError;
use clash_core::Episode;
use serde::{Deserialize, Serialize};

/// What the agent is told.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum InstructionSource {
    /// The episode's own instruction.
    #[default]
    Given,
    /// The instruction of another route of the same scene.
    Shuffled,
    /// No instruction (the empty text).
    Empty,
}

impl InstructionSource {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Given => "given",
            Self::Shuffled => "shuffled",
            Self::Empty => "empty",
        }
    }
}

impl std::fmt::Display for InstructionSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What [`ablate_instructions`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Ablation {
    /// Episodes whose instruction was replaced.
    pub changed: usize,
    /// Of those (shuffled), episodes given an instruction from another scene.
    pub other_scene: usize,
}

/// Replace the instructions of `episodes` as `source` says (in place; goals, paths and ids
/// stay). `Shuffled` fails when too many episodes follow one route for each to get another's.
pub fn ablate_instructions(
    episodes: &mut [Episode],
    source: InstructionSource,
) -> Result<Ablation, EvalError> {
    match source {
        InstructionSource::Given => Ok(Ablation::default()),
        InstructionSource::Empty => {
            for e in episodes.iter_mut() {
                e.instruction.instruction_text.clear();
                e.instruction
                    .instruction_tokens
                    .iter_mut()
                    .for_each(|t| *t = 0);
            }
            Ok(Ablation {
                changed: episodes.len(),
                other_scene: 0,
            })
        }
        InstructionSource::Shuffled => shuffle(episodes),
    }
}

/// The smallest rotation `k` of `keys` that moves no entry onto an equal one.
fn derangement_shift<K: PartialEq>(keys: &[K]) -> Option<usize> {
    let n = keys.len();
    (1..n).find(|&k| (0..n).all(|i| keys[i] != keys[(i + k) % n]))
}

fn shuffle(episodes: &mut [Episode]) -> Result<Ablation, EvalError> {
    // Scenes in order of first appearance, each with its episodes' indices in file order.
    let mut scenes: Vec<(&str, Vec<usize>)> = Vec::new();
    for (i, e) in episodes.iter().enumerate() {
        match scenes.iter_mut().find(|(s, _)| *s == e.scene_id) {
            Some((_, idx)) => idx.push(i),
            None => scenes.push((&e.scene_id, vec![i])),
        }
    }
    // (receiving episode, episode whose instruction it takes)
    let mut moves: Vec<(usize, usize)> = Vec::with_capacity(episodes.len());
    let mut pool: Vec<usize> = Vec::new();
    for (_, idx) in &scenes {
        let trajectories: Vec<u64> = idx.iter().map(|&i| episodes[i].trajectory_id).collect();
        match derangement_shift(&trajectories) {
            Some(k) => moves.extend((0..idx.len()).map(|j| (idx[j], idx[(j + k) % idx.len()]))),
            None => pool.extend(idx),
        }
    }
    let mut other_scene = 0;
    if !pool.is_empty() {
        let keys: Vec<(&str, u64)> = pool
            .iter()
            .map(|&i| (episodes[i].scene_id.as_str(), episodes[i].trajectory_id))
            .collect();
        let k = derangement_shift(&keys).ok_or_else(|| EvalError::OneRoute {
            planned: episodes.len(),
            trajectory: episodes[pool[0]].trajectory_id,
            scene: episodes[pool[0]].scene_id.clone(),
        })?;
        for j in 0..pool.len() {
            let (to, from) = (pool[j], pool[(j + k) % pool.len()]);
            other_scene += usize::from(episodes[to].scene_id != episodes[from].scene_id);
            moves.push((to, from));
        }
    }
    let taken: Vec<_> = moves
        .iter()
        .map(|&(_, from)| episodes[from].instruction.clone())
        .collect();
    for (&(to, _), instruction) in moves.iter().zip(taken) {
        episodes[to].instruction = instruction;
    }
    Ok(Ablation {
        changed: moves.len(),
        other_scene,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clash_core::Instruction;

    fn ep(id: u64, scene: &str, trajectory: u64) -> Episode {
        Episode {
            episode_id: id,
            trajectory_id: trajectory,
            scene_id: scene.into(),
            start_position: [0.0; 3],
            start_rotation: [0.0, 0.0, 0.0, 1.0],
            info: None,
            goals: vec![],
            instruction: Instruction {
                instruction_text: format!("route {trajectory} text {id}"),
                instruction_tokens: vec![id as u32, 7, 0],
            },
            reference_path: None,
            obj_id: None,
            object_category: None,
            object_position: None,
        }
    }

    /// The trajectory an episode's (new) instruction was written for, read back from its text.
    fn route_of(e: &Episode) -> u64 {
        e.instruction
            .instruction_text
            .split(' ')
            .nth(1)
            .and_then(|s| s.parse().ok())
            .unwrap_or(u64::MAX)
    }

    #[test]
    fn shuffled_episodes_take_another_route_of_their_scene() {
        // Three instructions per route, as R2R; scenes b and c have one route each.
        let mut eps: Vec<Episode> = (0..9).map(|i| ep(i, "a", 10 + i / 3)).collect();
        eps.extend((9..11).map(|i| ep(i, "b", 20)));
        eps.extend((11..13).map(|i| ep(i, "c", 30)));
        let before = eps.clone();
        let r = ablate_instructions(&mut eps, InstructionSource::Shuffled).expect("shuffle");
        assert_eq!(r.changed, 13);
        // Every episode keeps its id, route and goal and reads another route's words.
        for (a, b) in eps.iter().zip(&before) {
            assert_eq!(
                (a.episode_id, a.trajectory_id, &a.scene_id),
                (b.episode_id, b.trajectory_id, &b.scene_id)
            );
            assert_ne!(route_of(a), a.trajectory_id, "episode {}", a.episode_id);
        }
        // Scene a keeps its words within the scene; b and c (one route each) swap across.
        assert!(eps[..9].iter().all(|e| (10..13).contains(&route_of(e))));
        assert_eq!(r.other_scene, 4);
        // A permutation: every instruction is used exactly once.
        let mut texts: Vec<_> = eps
            .iter()
            .map(|e| e.instruction.instruction_text.clone())
            .collect();
        let mut orig: Vec<_> = before
            .iter()
            .map(|e| e.instruction.instruction_text.clone())
            .collect();
        texts.sort();
        orig.sort();
        assert_eq!(texts, orig);
        // Deterministic.
        let mut again = before.clone();
        ablate_instructions(&mut again, InstructionSource::Shuffled).expect("again");
        assert_eq!(again, eps);
    }

    #[test]
    fn one_route_cannot_be_shuffled_and_empty_clears_the_text() {
        let mut one: Vec<Episode> = (0..3).map(|i| ep(i, "a", 5)).collect();
        let e = ablate_instructions(&mut one, InstructionSource::Shuffled).expect_err("one route");
        assert!(e.to_string().contains("trajectory 5 of a"), "{e}");
        let r = ablate_instructions(&mut one, InstructionSource::Empty).expect("empty");
        assert_eq!(r.changed, 3);
        assert!(one.iter().all(|e| e.instruction.instruction_text.is_empty()
            && e.instruction.instruction_tokens == vec![0, 0, 0]));
        let before = one.clone();
        assert_eq!(
            ablate_instructions(&mut one, InstructionSource::Given)
                .expect("given")
                .changed,
            0
        );
        assert_eq!(one, before);
    }
}
