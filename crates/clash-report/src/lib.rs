//! The report of a run (`clash report RUN [--out DIR]`): a static site one opens from `file://`.
//!
//! - `index.html`: the run's agent and options (run.json), the metrics table and the
//!   success-distance sweep as a plot (summary.json), and a table of episodes that sorts by
//!   any column and filters success / failure.
//! - `episodes/ID.html`: the instruction, the top-down map (the scene drawn once per scene
//!   into `maps/`, lazily loaded) with the ground-truth path, the agent's trajectory, the
//!   goal and its success radius; for runs with a decision trace (`--agent clash`), a slider
//!   (and the arrow keys) through the decisions, each with RSMP's probabilities over the
//!   candidates, the conformal set, whether the large model was asked and its answer,
//!   α, the fused probabilities, the choice and the low-level actions until the next
//!   decision (read off the trajectory at the decision's pose); where the trace records
//!   them, the agent's pose, the candidates and the topological map (visited nodes, ghosts,
//!   edges) on the map, and the decision's panoramic visual prompt (`--trace-pvp` runs:
//!   hard-linked, or copied, into `pvp/` and loaded only when its decision is shown).
//!
//! What a run lacks (no trace for baseline agents, no dataset to draw the map from) is said
//! on the page and printed, not an error. The JavaScript and CSS are this project's own
//! (`assets/`), copied into the site; nothing is fetched.
//!
//! A `clash study` folder (study.json) gets an index with the study's table, SR and the LLM
//! call rate against τ, and each row's run report under `rows/`. Every file is read as its
//! typed record: run.json as [`clash_eval::RunManifest`], summary.json as
//! [`clash_eval::Summary`], episodes.jsonl by the runner's own reader, trace.jsonl as
//! [`TraceStep`](clash_agent::ucm::TraceStep)s, study.json as [`clash_eval::study::StudyFile`].

mod episode;
mod gif;
mod html;
mod index;
mod run;
mod site;
mod study;

pub use gif::{gif_frames, write_gif};
pub use html::line_plot;
pub use run::{
    actions_between, decision_indices, episode_rows, load_run, EpisodeLine, EpisodeRow, RunData,
};
pub use site::{write_site, WrittenSite};
pub use study::{read_study, write_study_site};

/// Pixels per metre of the top-down maps.
pub const MAP_PX_PER_M: f64 = 30.0;

#[cfg(test)]
mod tests {
    use super::*;
    use clash_agent::ucm::TraceStep;
    use clash_core::{GhostId, Slot};
    use clash_eval::study::{StudyFile, StudyRow};
    use clash_eval::TrajectoryPoint;
    use std::collections::BTreeMap;
    use std::path::PathBuf;

    fn step(episode_id: u64, step: usize, asked: bool, pose: Option<[f64; 3]>) -> TraceStep {
        let g1 = Slot::Ghost(GhostId::nth(1));
        TraceStep {
            episode_id,
            step,
            candidates: vec![Slot::Stop, g1.clone()],
            rsmp_probs: vec![0.4, 0.6],
            set: if asked {
                vec![Slot::Stop, g1.clone()]
            } else {
                vec![g1.clone()]
            },
            asked,
            prompt_hash: None,
            rlmr_decision: None,
            rlmr_confidence: None,
            rlmr_text: None,
            arbiter_decision: None,
            fallback: None,
            alpha: 0.2,
            fused_probs: vec![0.4, 0.6],
            choice: g1,
            pose,
            candidate_positions: Vec::new(),
            map: None,
            pvp: None,
        }
    }

    fn summary() -> clash_eval::Summary {
        clash_eval::Summary::from_records("val_unseen", "rsmp", 3.0, &[])
    }

    fn episode(id: u64, sr: f64, points: &[[f64; 2]]) -> EpisodeLine {
        EpisodeLine {
            episode_id: id,
            scene_id: "s".into(),
            sr,
            spl: sr * 0.5,
            ne: 1.0,
            osr: sr,
            ndtw: 0.5,
            tl: 3.0,
            steps: points.len() as f64,
            collisions: 0.0,
            trajectory: points
                .iter()
                .map(|p| TrajectoryPoint {
                    position: [p[0], 0.0, p[1]],
                    heading: 0.0,
                    stop: false,
                })
                .collect(),
        }
    }

    /// LLM calls and decisions per episode come from the trace (an episode with no trace
    /// lines has none); without a trace they are unknown, not zero.
    #[test]
    fn rows_count_llm_calls_from_the_trace() {
        let mut trace = BTreeMap::new();
        trace.insert(
            7,
            vec![
                step(7, 0, true, None),
                step(7, 1, false, None),
                step(7, 2, true, None),
            ],
        );
        let mut data = RunData {
            dir: PathBuf::new(),
            run: None,
            summary: summary(),
            episodes: vec![episode(7, 1.0, &[]), episode(9, 0.0, &[])],
            trace: Some(trace),
            lacks: Vec::new(),
        };
        let rows = episode_rows(&data);
        assert_eq!((rows[0].llm_calls, rows[0].decisions), (Some(2), Some(3)));
        assert_eq!((rows[1].llm_calls, rows[1].decisions), (Some(0), Some(0)));
        data.trace = None;
        assert_eq!(episode_rows(&data)[0].llm_calls, None);
    }

    /// A malformed episode line is an error naming the file and the line.
    #[test]
    fn a_bad_episode_line_names_file_and_line() {
        let dir = tempfile::tempdir().expect("tmp");
        let text = serde_json::to_string(&summary()).expect("summary");
        std::fs::write(dir.path().join("summary.json"), text).expect("w");
        std::fs::write(
            dir.path().join("episodes.jsonl"),
            "{\"episode_id\":1,\"trajectory_id\":1,\"scene_id\":\"s\",\"sr\":1,\"spl\":1,\"ne\":0,\"steps\":3,\"d0\":1.0,\"stopped\":true,\"trajectory\":[],\"wall_time_s\":0.1}\n{\"episode_id\":2}\n",
        )
        .expect("w");
        let e = load_run(dir.path()).err().expect("an error");
        let msg = format!("{e:#}");
        assert!(msg.contains("episodes.jsonl: line 2"), "{msg}");
        // No run.json and no trace: listed, not an error.
        std::fs::write(
            dir.path().join("episodes.jsonl"),
            "{\"episode_id\":1,\"trajectory_id\":1,\"scene_id\":\"s\",\"sr\":1,\"spl\":1,\"ne\":0,\"steps\":3,\"d0\":1.0,\"stopped\":true,\"trajectory\":[],\"wall_time_s\":0.1}\n",
        )
        .expect("w");
        let d = load_run(dir.path()).expect("loads");
        assert_eq!(d.episodes.len(), 1);
        assert_eq!(d.lacks.len(), 2, "{:?}", d.lacks);
    }

    /// GIF frames: one per decision at the trajectory point of its pose, then the end; every
    /// 4 actions without poses.
    #[test]
    fn gif_frames_follow_the_decisions() {
        let pts: Vec<[f64; 2]> = (0..10).map(|i| [i as f64 * 0.25, 0.0]).collect();
        let e = episode(1, 1.0, &pts);
        let steps = vec![
            step(1, 0, false, Some([0.0, 0.0, 0.0])),
            step(1, 1, false, Some([1.0, 0.0, 0.0])),
            step(1, 2, false, Some([1.75, 0.0, 0.0])),
        ];
        assert_eq!(gif_frames(&e, Some(&steps)), vec![0, 4, 7, 9]);
        assert_eq!(gif_frames(&e, None), vec![0, 4, 8, 9]);
    }

    /// The plot puts y = 1 at the top of the axes and y = 0 at the bottom.
    #[test]
    fn line_plot_maps_values_to_the_axes() {
        let svg = line_plot("t", "x", &[("a", vec![(1.0, 0.0), (3.0, 1.0)])]);
        assert!(svg.contains("points=\"48.0,220.0 370.0,28.0\""), "{svg}");
    }

    /// A study folder: its table, the SR and call-rate plot over the rows with a τ, and a
    /// row whose run folder is gone is said, not fatal.
    #[test]
    fn a_study_gets_a_table_and_a_tau_plot() {
        let dir = tempfile::tempdir().expect("tmp");
        let row = |method: &str, tau: Option<f64>, sr: f64, rate: f64, run: &str| StudyRow {
            index: 0,
            method: method.into(),
            reasoner: "sim".into(),
            tau,
            epsilon: None,
            run: dir.path().join(run),
            episodes: 3,
            osr: None,
            sr: Some(sr),
            spl: Some(sr - 0.1),
            ndtw: None,
            ne: None,
            rlmr_call_rate: rate,
            requests_per_episode: 0.0,
            override_rate: 0.0,
            fallbacks: 0.0,
            wall_time_s: 0.0,
            trigger: None,
            target_call_rate: None,
            calibration_call_rate: None,
            call_rate: rate,
            successes: 0,
            sr_ci95: (0.0, 1.0),
            strategy: Some(clash_ucm::Strategy::RsmpOnly),
        };
        let study = StudyFile {
            calibration_states: None,
            episodes: 3,
            paired: Vec::new(),
            reasoner: "simulated-oracle(p=0.8)".into(),
            reasoner_privileged: true,
            rlmr_margin: None,
            rlmr_p_auto: None,
            rows: vec![
                row("RSMP alone", None, 0.3, 0.0, "gone-1"),
                row("UCM (CP, τ = 0.9)", Some(0.9), 0.5, 0.6, "gone"),
                row("UCM (CP, τ = 0.99)", Some(0.99), 0.7, 0.9, "gone-3"),
            ],
            split: "val_unseen".into(),
        };
        let out = dir.path().join("site");
        assert_eq!(write_study_site(&study, &out, None).expect("site"), 3);
        let index = std::fs::read_to_string(out.join("index.html")).expect("index");
        assert!(index.contains("SR and LLM call rate vs τ"), "no plot");
        assert!(
            index.contains("run not readable"),
            "the missing run is not said"
        );
        assert!(
            index.contains("simulated stand-in"),
            "the privileged reasoner is not said"
        );
        assert_eq!(index.matches("<tr>").count(), 4, "header + 3 rows");
    }

    /// A study.json written before the equal-cost study (no `strategy`, `successes`,
    /// `sr_ci95`, `call_rate`, `paired`, `calibration_states`, …) still reads, so older
    /// study folders still get their report.
    #[test]
    fn a_study_of_the_earlier_format_reads() {
        let dir = tempfile::tempdir().expect("tmp");
        std::fs::write(
            dir.path().join("study.json"),
            r#"{"split": "val_unseen", "episodes": 3, "reasoner": "simulated-oracle(p=0.8)",
               "reasoner_privileged": true,
               "rows": [{"index": 1, "method": "RSMP alone", "reasoner": "–", "tau": null,
                         "epsilon": null, "run": "gone", "episodes": 3, "osr": 0.5,
                         "sr": 0.3, "spl": 0.2, "ndtw": null, "ne": 4.0,
                         "rlmr_call_rate": 0.0, "requests_per_episode": 0.0,
                         "override_rate": 0.0, "fallbacks": 0.0, "wall_time_s": 1.0}]}"#,
        )
        .expect("write");
        let study = read_study(dir.path()).expect("an earlier study reads");
        assert_eq!(study.rows.len(), 1);
        assert_eq!(study.rows[0].strategy, None);
        assert!(study.paired.is_empty() && study.calibration_states.is_none());
    }

    /// Actions read off the trajectory: turns by the sign of the heading change, FORWARD by
    /// motion, a FORWARD into a wall, STOP.
    #[test]
    fn actions_are_read_off_the_trajectory() {
        let p = |x: f64, h: f64, stop: bool| TrajectoryPoint {
            position: [x, 0.0, 0.0],
            heading: h,
            stop,
        };
        let t = vec![
            p(0.0, 0.0, false),
            p(0.25, 0.0, false),
            p(0.25, 0.26, false),
            p(0.25, 0.0, false),
            p(0.25, 0.0, false),
            p(0.25, 0.0, true),
        ];
        assert_eq!(
            actions_between(&t, 0, 5),
            vec!["FORWARD", "LEFT", "RIGHT", "FORWARD (blocked)", "STOP"]
        );
        // Across ±π a left turn stays a left turn.
        let w = vec![p(0.0, 3.1, false), p(0.0, -3.0, false)];
        assert_eq!(actions_between(&w, 0, 1), vec!["LEFT"]);
    }
}
