//! Undoing one of issue 11's fixes at a time, to measure what each did (docs/rsmp.md, "What
//! each fix did"): `clash train rsmp --revert FIX` trains with the old behaviour and
//! otherwise the same recipe. Nothing shipped uses them. Fixes that change the map or the
//! agent's loop (4, 5), calibration (9) or the eval's tie rule (10) are shared with every
//! agent, the privileged ones included, and are not trainer choices; they are not here.

use clash_agent::rsmp::RevertedTeacher;
use clash_rsmp::model::Reverted;

/// One of issue 11's fixes to undo.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Revert {
    /// Fix 1: DUET's way-back rule (an unseen ghost gets the sum of the way-back
    /// candidates' local logits) and no navigation-type embedding on candidate tokens.
    WayBack,
    /// Fix 2: the fused logits' cross entropy only (no global or local loss).
    BranchLosses,
    /// Fix 3: the teacher stops at the success distance (3 m) instead of 1.5 m.
    TeacherStop,
    /// Fix 6: a step where no ghost has a finite distance is labelled STOP, not left out.
    FalseStops,
    /// Fix 7: candidate tokens without the 7-d graph position features.
    CandidatePosition,
    /// Fix 8: DAgger's non-teacher steps take the argmax (not a sample), no teacher-forced
    /// rollouts beside them, and a constant learning rate (no warm-up, no cosine decay).
    Dagger,
}

impl Revert {
    /// The command line's spelling.
    pub fn name(self) -> &'static str {
        match self {
            Self::WayBack => "way-back",
            Self::BranchLosses => "branch-losses",
            Self::TeacherStop => "teacher-stop",
            Self::FalseStops => "false-stops",
            Self::CandidatePosition => "candidate-position",
            Self::Dagger => "dagger",
        }
    }

    /// The network's part of `reverts`.
    pub fn network(reverts: &[Revert]) -> Reverted {
        Reverted {
            duet_way_back: reverts.contains(&Self::WayBack),
            no_candidate_graph_position: reverts.contains(&Self::CandidatePosition),
        }
    }

    /// The teacher's part of `reverts`.
    pub fn teacher(reverts: &[Revert]) -> RevertedTeacher {
        RevertedTeacher {
            stop_without_label: reverts.contains(&Self::FalseStops),
            argmax_rollouts: reverts.contains(&Self::Dagger),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rsmp::RsmpTrainConfig;
    use std::path::Path;

    fn with(reverts: &[Revert]) -> RsmpTrainConfig {
        RsmpTrainConfig {
            reverts: reverts.to_vec(),
            ..RsmpTrainConfig::DEFAULT
        }
    }

    #[test]
    fn each_revert_changes_its_own_setting_only() {
        let fixed = with(&[]);
        assert_eq!(fixed.teacher_stop(), 1.5);
        assert!(Revert::network(&fixed.reverts).is_none());
        assert_eq!(Revert::teacher(&fixed.reverts), RevertedTeacher::default());
        // Warm-up, then cosine decay.
        assert!(fixed.lr_at(0) < fixed.lr / 100.0);
        assert_eq!(fixed.lr_at(fixed.warmup_steps - 1), fixed.lr);
        let last = fixed.rounds * fixed.steps_per_round - 1;
        assert!(fixed.lr_at(last) < fixed.lr / 10.0);

        assert_eq!(with(&[Revert::TeacherStop]).teacher_stop(), 3.0);
        let dagger = with(&[Revert::Dagger]);
        for step in [0, 1, dagger.warmup_steps, last] {
            assert_eq!(dagger.lr_at(step), dagger.lr, "step {step}");
        }
        assert!(Revert::teacher(&dagger.reverts).argmax_rollouts);
        assert!(!Revert::teacher(&dagger.reverts).stop_without_label);
        assert!(Revert::teacher(&[Revert::FalseStops]).stop_without_label);
        let net = Revert::network(&[Revert::WayBack]);
        assert!(net.duet_way_back && !net.no_candidate_graph_position);
        assert!(Revert::network(&[Revert::CandidatePosition]).no_candidate_graph_position);
        assert!(Revert::network(&[Revert::BranchLosses, Revert::Dagger]).is_none());
    }

    #[test]
    fn the_provenance_command_names_what_was_reverted() {
        let cmd = with(&[Revert::WayBack, Revert::Dagger]).command_line(Path::new("out"));
        assert!(cmd.ends_with("--revert way-back --revert dagger"), "{cmd}");
        assert!(!with(&[])
            .command_line(Path::new("out"))
            .contains("--revert"));
    }
}
