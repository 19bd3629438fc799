//! `clash calibrate`: calibration records of RSMP for the uncertainty-aware collaboration
//! ([`clash_train::calibrate`] documents them), one JSON line per decision step
//! (`clash_agent::rsmp::CalibrationRecord`), and with `--epsilon` τ and its held-out coverage.

use crate::dataset::ensure_builtin;
use crate::progress::Bars;
use anyhow::{Context, Result};
use clash_agent::rsmp::CalibrationRecord;
use clash_data::Dataset;
use clash_train::calibrate::{
    calibration_set, collect_records, scores, threshold, top1_rate, CalibrationFile,
    CalibrationPick, States,
};
use clash_world::SceneLibrary;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset directory; the built-in default when left out.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Split the calibration episodes come from.
    #[arg(long, default_value = "train")]
    split: String,
    /// Which scenes of the split: `heldout`, the train scenes the checkpoint was not trained
    /// on (its provenance lists them), or `all` (scenes it was trained on: optimistic).
    #[arg(long, value_enum, default_value_t = Scenes::Heldout)]
    scenes: Scenes,
    /// Share of those episodes used (a seeded random subset; the paper uses 50 % of train).
    #[arg(long, default_value_t = 0.5, value_parser = crate::cmd::numeric::share)]
    fraction: f64,
    /// Whose actions produce the states: the agent's own, as at test time (the teacher only
    /// labels), or the teacher's (the old, optimistic records).
    #[arg(long, value_enum, default_value_t = States::Own)]
    states: States,
    /// At most this many calibration episodes.
    #[arg(long, value_parser = crate::cmd::numeric::at_least_one)]
    limit: Option<usize>,
    /// RSMP checkpoint (default: the shipped models/rsmp-tiny).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// JSONL file to write.
    #[arg(long, default_value = "runs/calibration/records.jsonl")]
    records: PathBuf,
    /// The teacher stops within this geodesic distance of the goal (its labels; ETPNav/CLASH:
    /// 1.5 m, as in training).
    #[arg(long, alias = "success-distance", default_value_t = clash_agent::rsmp::TEACHER_STOP_M, value_parser = crate::cmd::numeric::positive)]
    teacher_stop_distance: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Miscoverage rate ε: compute the split conformal threshold τ from the records and check
    /// its coverage and set size on held-out steps.
    #[arg(long, value_parser = crate::cmd::numeric::open_unit)]
    epsilon: Option<f64>,
    /// Write τ, the held-out coverage and set size (and the calibration scores) as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Split whose decision steps are held out to check the coverage (the agent's own states
    /// there with `--states own`).
    #[arg(long, default_value = "val_unseen")]
    heldout_split: String,
    /// At most this many held-out episodes.
    #[arg(long, value_parser = crate::cmd::numeric::at_least_one)]
    heldout_limit: Option<usize>,
    /// Also write the held-out steps' records (JSONL, as `--records`), to study where RSMP
    /// and the teacher disagree (`scripts/calibration-study.py`); runs the held-out check
    /// (at ε = 0.1 unless `--epsilon` says otherwise).
    #[arg(long)]
    heldout_records: Option<PathBuf>,
    /// Also run this many MC-dropout passes at each calibration state and keep their votes
    /// (`mc_votes`), for the MC-dropout trigger's operating points (`clash study ucm
    /// --call-rates`).
    #[arg(long, default_value_t = 0)]
    mc_samples: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Scenes {
    Heldout,
    All,
}

pub fn run(a: Args) -> Result<()> {
    // --fraction, --epsilon and --teacher-stop-distance are range-checked when parsed.
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    // One calibration per output folder at a time: a second would interleave the records.
    let records_dir = match a.records.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let _writer = clash_eval::RunDir::lock(&records_dir)?;
    let ds = Dataset::new(&data);
    let split = ds.split(&a.split)?;
    let dir = a
        .checkpoint
        .clone()
        .unwrap_or_else(clash_agent::default_rsmp_checkpoint);
    let planner = clash_agent::load_planner(&dir)?;
    let pick = CalibrationPick {
        heldout: a.scenes == Scenes::Heldout,
        fraction: a.fraction,
        seed: a.seed,
        limit: a.limit,
    };
    let (episodes, held_out) = calibration_set(split.episodes, &a.split, &planner, &dir, &pick)?;
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));
    let t0 = std::time::Instant::now();
    let bars = Bars::default();
    let records = collect_records(
        &planner,
        &lib,
        &episodes,
        a.teacher_stop_distance,
        a.states,
        a.mc_samples,
        &bars,
    )?;
    write_records(&a.records, &records)?;
    let top1_rate = top1_rate(&records);
    println!(
        "{} decision steps ({} states) from {} episodes of {} ({}) ({:.0} s): RSMP's top choice is the teacher's in {:.1} %; records in {}",
        records.len(),
        a.states.as_str(),
        episodes.len(),
        a.split,
        if held_out.is_empty() {
            "all scenes".to_string()
        } else {
            format!("{} held-out scenes", held_out.len())
        },
        t0.elapsed().as_secs_f64(),
        100.0 * top1_rate,
        a.records.display()
    );
    if a.epsilon.is_none() && a.json.is_none() && a.heldout_records.is_none() {
        return Ok(());
    }
    let cal = Calibrated {
        ds: &ds,
        planner: &planner,
        lib: &lib,
        bars: &bars,
        dir: &dir,
        records: &records,
        episodes: episodes.len(),
        held_out,
        top1_rate,
    };
    held_out_check(&a, cal)
}

/// What the calibration records were collected from.
struct Calibrated<'a> {
    ds: &'a Dataset,
    planner: &'a Arc<clash_rsmp::Planner>,
    lib: &'a Arc<SceneLibrary>,
    bars: &'a Bars,
    dir: &'a std::path::Path,
    records: &'a [CalibrationRecord],
    episodes: usize,
    held_out: Vec<String>,
    top1_rate: f64,
}

/// τ at ε from the records' scores, its coverage and set sizes on the held-out split's own
/// states, printed and (with `--json`) written as the calibration file.
fn held_out_check(a: &Args, c: Calibrated) -> Result<()> {
    let Calibrated {
        ds,
        planner,
        lib,
        bars,
        dir,
        records,
        episodes,
        held_out,
        top1_rate,
    } = c;
    let epsilon = a.epsilon.unwrap_or(0.1);
    let scores = scores(records);
    let held_split = ds.split(&a.heldout_split)?;
    let mut held_eps = held_split.episodes;
    if let Some(n) = a.heldout_limit {
        held_eps.truncate(n);
    }
    let held = collect_records(
        planner,
        lib,
        &held_eps,
        a.teacher_stop_distance,
        a.states,
        0,
        bars,
    )?;
    if let Some(path) = &a.heldout_records {
        write_records(path, &held)?;
    }
    let t = threshold(&scores, epsilon, &held)?;
    let cal = t.calibration;
    println!(
        "ε = {epsilon}: τ = {:.4} (rank {} of {} calibration steps); held-out {} ({} steps): coverage {:.3} (target ≥ {:.3}), mean set size {:.2}, singleton sets {:.1} %",
        cal.tau,
        cal.rank,
        cal.n,
        a.heldout_split,
        t.heldout_steps,
        t.heldout_coverage,
        1.0 - epsilon,
        t.mean_set_size,
        100.0 * t.singleton_rate
    );
    println!(
        "held-out: RSMP's top choice is the teacher's in {:.1} % (leads at most 1 m farther from the goal in {:.1} %); a threshold on its top probability allows at most {:.1} % singletons at coverage {:.3} (the most confident steps' misses must fit in ε)",
        100.0 * t.heldout_top1_rate,
        100.0 * t.heldout_top1_within_1m_rate,
        100.0 * t.singleton_ceiling,
        1.0 - epsilon
    );
    if let Some(path) = &a.json {
        CalibrationFile {
            calibration_episodes: episodes,
            calibration_fraction: a.fraction,
            calibration_scenes: held_out,
            calibration_split: a.split.clone(),
            checkpoint: dir.display().to_string(),
            epsilon,
            heldout_coverage: t.heldout_coverage,
            heldout_split: a.heldout_split.clone(),
            heldout_steps: t.heldout_steps,
            heldout_top1_rate: t.heldout_top1_rate,
            heldout_top1_within_1m_rate: t.heldout_top1_within_1m_rate,
            mean_set_size: t.mean_set_size,
            n_calibration: cal.n,
            rank: cal.rank,
            rsmp_top1_rate: top1_rate,
            scores,
            singleton_ceiling: t.singleton_ceiling,
            singleton_rate: t.singleton_rate,
            states: a.states.as_str().to_string(),
            tau: cal.tau,
            teacher_stop_distance: a.teacher_stop_distance,
        }
        .write(path)?;
    }
    Ok(())
}

/// One JSON line per record into `path`, its folder created.
fn write_records(path: &std::path::Path, records: &[CalibrationRecord]) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("writing {}", path.display()))?,
    );
    for r in records {
        writeln!(f, "{}", serde_json::to_string(r)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    f.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
