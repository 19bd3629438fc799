//! Does the planner read the instruction? A learning-curve measure far less noisy than the
//! success rate of 200 episodes: the planner's choices on the teacher's states of the first
//! val_unseen episodes, scored once with each episode's own instruction and once with another
//! route's of the same house (`clash_eval::ablate_instructions`, the ablation `clash eval
//! --instructions shuffled` runs, after Thomason et al., NAACL 2019). The teacher ignores the
//! instruction, so both sets hold the same states with the same labels; a planner that reads
//! the words agrees with the teacher more often with the right ones. A planner that only
//! knows where routes in houses tend to go scores the same on both.

use crate::rollouts::rollouts;
use crate::{Progress, TrainError};
use candle_core::{DType, D};
use clash_agent::rsmp::RsmpMode;
use clash_core::{Episode, SensorConfig};
use clash_eval::InstructionSource;
use clash_rsmp::{DecisionSample, Planner};
use clash_world::SceneLibrary;
use rayon::prelude::*;
use std::sync::Arc;

/// The probe's labelled states, collected once (the teacher's states do not depend on the
/// planner, and the text encoder and view CNN are frozen during DAgger).
pub struct InstructionProbe {
    given: Vec<DecisionSample>,
    shuffled: Vec<DecisionSample>,
    /// Episodes whose states are in the probe.
    pub episodes: usize,
}

pub use clash_rsmp::checkpoint::ProbeScore;

impl InstructionProbe {
    /// Teacher-forced rollouts (the eval's sensors and decision cap) of the first `n` of
    /// `val`, with their instructions and with the shuffled ones.
    pub fn collect(
        planner: &Arc<Planner>,
        lib: &Arc<SceneLibrary>,
        val: &[Episode],
        n: usize,
        teacher_stop_m: f64,
        progress: &dyn Progress,
    ) -> Result<Self, TrainError> {
        let given_eps = val[..n.min(val.len())].to_vec();
        let mut shuffled_eps = given_eps.clone();
        clash_eval::ablate_instructions(&mut shuffled_eps, InstructionSource::Shuffled).map_err(
            |e| match e {
                clash_eval::EvalError::OneRoute {
                    planned,
                    trajectory,
                    scene,
                } => TrainError::Setting(format!(
                    "the instruction probe cannot give each of its {planned} episodes another route's instruction: too many follow trajectory {trajectory} of {scene}; probe more episodes"
                )),
                e => e.into(),
            },
        )?;
        let max_decisions = clash_agent::hierarchical::HierarchicalConfig::default().max_decisions;
        let collect = |eps: &[Episode], what: &str| -> Result<Vec<DecisionSample>, TrainError> {
            Ok(rollouts(
                planner,
                lib,
                SensorConfig::default(),
                eps,
                RsmpMode::Dagger { teacher_prob: 1.0 },
                teacher_stop_m,
                max_decisions,
                what,
                progress,
            )?
            .samples)
        };
        let mut given = collect(&given_eps, "probe: own instructions")?;
        let mut shuffled = collect(&shuffled_eps, "probe: shuffled instructions")?;
        // The workers push in any order; the same state renders the same views, so sorting
        // by them pairs each state with itself for the paired standard error.
        given.sort_by_cached_key(state_key);
        shuffled.sort_by_cached_key(state_key);
        if given.len() != shuffled.len() {
            // The teacher's path cannot depend on the words; if it did, the two scores would
            // not compare the same states.
            return Err(TrainError::Setting(format!(
                "the probe's teacher walked {} states with the episodes' own instructions and {} with shuffled ones",
                given.len(),
                shuffled.len()
            )));
        }
        Ok(Self {
            given,
            shuffled,
            episodes: given_eps.len(),
        })
    }

    /// Labelled states in each set.
    pub fn score_states(&self) -> usize {
        self.given.len()
    }

    /// Score `planner` (inference: no dropout) on both sets.
    pub fn score(&self, planner: &Planner) -> Result<ProbeScore, TrainError> {
        let given = per_state(planner, &self.given)?;
        let shuffled = per_state(planner, &self.shuffled)?;
        let n = given.len().max(1) as f64;
        let mean = |v: &[(bool, f64)], f: fn(&(bool, f64)) -> f64| v.iter().map(f).sum::<f64>() / n;
        let hit = |x: &(bool, f64)| f64::from(u8::from(x.0));
        let nll = |x: &(bool, f64)| x.1;
        // McNemar's: only the states where one instruction gets it right and the other not
        // move the difference; its standard error is √(b + c − (b − c)²/n) / n.
        let (b, c) = given
            .iter()
            .zip(&shuffled)
            .fold((0f64, 0f64), |(b, c), (g, s)| {
                (
                    b + f64::from(u8::from(g.0 && !s.0)),
                    c + f64::from(u8::from(s.0 && !g.0)),
                )
            });
        let first: Vec<bool> = self
            .given
            .iter()
            .map(|s| s.nodes.iter().filter(|n| !n.ghost).count() == 1)
            .collect();
        let first_n = first.iter().filter(|f| **f).count();
        let first_top1 = |v: &[(bool, f64)]| {
            v.iter().zip(&first).filter(|(x, f)| **f && x.0).count() as f64 / first_n.max(1) as f64
        };
        Ok(ProbeScore {
            first_states: first_n,
            first_top1_given: first_top1(&given),
            first_top1_shuffled: first_top1(&shuffled),
            states: given.len(),
            top1_given: mean(&given, hit),
            top1_shuffled: mean(&shuffled, hit),
            top1_gap_se: (b + c - (b - c).powi(2) / n).max(0.0).sqrt() / n,
            nll_given: mean(&given, nll),
            nll_shuffled: mean(&shuffled, nll),
        })
    }
}

/// What the agent saw at a decision state (views, then slots and label): equal for the same
/// state of the two sets.
fn state_key(s: &DecisionSample) -> (Vec<u32>, Vec<String>, Option<u32>) {
    (
        s.views.iter().map(|v| v.to_bits()).collect(),
        // As text, so states sort as they always did.
        s.slot_ids
            .iter()
            .map(|id| id.as_str().to_string())
            .collect(),
        s.label,
    )
}

/// For each sample: is the fused argmax its label, and −log p(label).
fn per_state(
    planner: &Planner,
    samples: &[DecisionSample],
) -> Result<Vec<(bool, f64)>, TrainError> {
    let chunks: Vec<Vec<(bool, f64)>> = samples
        .par_chunks(32)
        .map(|chunk| -> Result<Vec<(bool, f64)>, TrainError> {
            let refs: Vec<&DecisionSample> = chunk.iter().collect();
            let batch = planner.batch(&refs)?;
            let out = planner.rsmp.forward(&batch, &planner.dicts, false)?;
            let logp = candle_nn::ops::log_softmax(&out.fused.to_dtype(DType::F32)?, D::Minus1)?
                .to_vec2::<f32>()?;
            chunk
                .iter()
                .zip(&logp)
                .map(|(s, row)| {
                    let label = s.label.ok_or(TrainError::Setting(
                        "a probe state has no teacher label".into(),
                    ))? as usize;
                    let lp = *row.get(label).ok_or(TrainError::Setting(format!(
                        "a probe state's label {label} is outside its {} slots",
                        row.len()
                    )))?;
                    let best = row
                        .iter()
                        .enumerate()
                        .max_by(|a, b| a.1.total_cmp(b.1))
                        .map(|(i, _)| i);
                    Ok((best == Some(label), -f64::from(lp)))
                })
                .collect()
        })
        .collect::<Result<_, _>>()?;
    Ok(chunks.into_iter().flatten().collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clash_rsmp::sample::{heading_weights, CandSlot, NodeSlot};
    use std::path::Path;

    /// A decision step with `ghosts` ghost slots after one visited node, features varied by
    /// `k`.
    fn sample(planner: &Planner, k: usize, ghosts: usize) -> DecisionSample {
        let c = &planner.config.rsmp;
        let text = planner
            .encode_text(
                [
                    "Turn left and walk into the kitchen.",
                    "Go right, then stop by the bed.",
                ][k % 2],
            )
            .expect("text");
        let n = 1 + ghosts;
        let nodes: Vec<NodeSlot> = (0..n)
            .map(|i| NodeSlot {
                feature: (0..c.view_dim)
                    .map(|j| ((i * 7 + j + k) % 11) as f32 / 11.0)
                    .collect(),
                ghost: i > 0,
                step: 0,
                pos: [0.1 * i as f32, 0.2, 0.3, 0.0, 1.0, 0.5, 0.1 * k as f32],
            })
            .collect();
        DecisionSample {
            text,
            views: (0..c.views * c.view_dim)
                .map(|j| ((j * 3 + k * 5) % 13) as f32 / 13.0)
                .collect(),
            cands: (0..ghosts)
                .map(|g| {
                    let h = (g as f64 + 0.3 * k as f64) * 1.1;
                    CandSlot {
                        interp: heading_weights(h, c.views),
                        pos: [
                            h.sin() as f32,
                            h.cos() as f32,
                            0.7,
                            0.1,
                            0.2,
                            0.3,
                            0.0,
                            1.0,
                            0.5,
                            0.2,
                        ],
                        node: Some(1 + g),
                        back: false,
                    }
                })
                .collect(),
            nodes,
            pair_dist: vec![0.2; (n + 1) * (n + 1)],
            slot_ids: std::iter::once(clash_rsmp::PlanSlot::Stop)
                .chain((0..n).map(|i| clash_rsmp::PlanSlot::Visited(i.to_string())))
                .collect(),
            start_pos: [0.0; 7],
            label: None,
            weight: 1.0,
        }
    }

    #[test]
    fn scores_count_top_choices_and_the_teachers_log_probability() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
        let planner = Planner::load(&dir).expect("the shipped planner");
        // Even samples labelled with the planner's own top choice, odd ones with its least
        // likely selectable slot (stop or a ghost; slot 1 is the visited node).
        let mut samples = Vec::new();
        let mut worst = Vec::new();
        let mut expect_nll = 0.0;
        for k in 0..10 {
            let mut s = sample(&planner, k, 3 + k % 4);
            let p = planner.probabilities(&s).expect("probabilities");
            let selectable: Vec<usize> = std::iter::once(0).chain(2..p.len()).collect();
            let pick = |better: bool| {
                *selectable
                    .iter()
                    .max_by(|&&a, &&b| {
                        let o = p[a].total_cmp(&p[b]);
                        if better {
                            o
                        } else {
                            o.reverse()
                        }
                    })
                    .expect("slots")
            };
            let label = pick(k % 2 == 0);
            expect_nll -= f64::from(p[label]).ln();
            s.label = Some(label as u32);
            worst.push(DecisionSample {
                label: Some(pick(false) as u32),
                ..s.clone()
            });
            samples.push(s);
        }
        let probe = |given: &[DecisionSample], shuffled: &[DecisionSample]| {
            InstructionProbe {
                given: given.to_vec(),
                shuffled: shuffled.to_vec(),
                episodes: 1,
            }
            .score(&planner)
        };
        let same = probe(&samples, &samples).expect("score");
        assert_eq!(same.top1_given, 0.5);
        let nll = same.nll_given;
        assert!(
            (nll - expect_nll / 10.0).abs() < 1e-3,
            "{nll} vs {}",
            expect_nll / 10.0
        );
        // Paired scores: the same states with the same labels differ by nothing, with no
        // error; the five hits turned into misses give McNemar's b = 5, c = 0.
        assert_eq!(
            (same.top1_given, same.top1_shuffled, same.top1_gap_se),
            (0.5, 0.5, 0.0)
        );
        let worse = probe(&samples, &worst).expect("score");
        assert_eq!((worse.top1_given, worse.top1_shuffled), (0.5, 0.0));
        // Every test state has one visited node: all are first decisions.
        assert_eq!(
            (
                worse.first_states,
                worse.first_top1_given,
                worse.first_top1_shuffled
            ),
            (10, 0.5, 0.0)
        );
        assert!((worse.top1_gap_se - (5.0f64 - 25.0 / 10.0).sqrt() / 10.0).abs() < 1e-12);
        assert!(worse.nll_shuffled > worse.nll_given);
        // A state without a teacher label is refused, not counted as a miss.
        samples[3].label = None;
        assert!(probe(&samples, &samples).is_err());
    }
}
