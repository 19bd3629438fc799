//! Evaluation: the measures of VLN-CE (registered by name, computed from an episode trace),
//! the episode runner (parallel, resumable, shardable) and the reports.
//!
//! The split mirrors habitat-lab: the *environment* moves the agent, the *task* here (the
//! recorder) ends episodes at STOP or the step limit and records the trace, and the
//! *measures* are pure functions of that trace.

pub mod error;
pub mod instructions;
pub mod manifest;
pub mod measures;
pub mod recorder;
pub mod report;
pub mod run_dir;
pub mod runner;
pub mod stats;
pub mod study;

pub use error::EvalError;
pub use instructions::{ablate_instructions, Ablation, InstructionSource};
pub use measures::{dtw, registry, EpisodeTrace, Measure, MeasureId, MeasureInput};
pub use recorder::Recorder;
pub use report::{markdown_table, Summary};
pub use run_dir::{read_run_records, RunDir, RunRecords};
pub use runner::{
    merge_runs, record_from_trace, run_eval, write_outputs, EpisodeRecord, EvalSpec, RunManifest,
    RunOptions, TrajectoryPoint, VLNCE_MAX_STEPS,
};
