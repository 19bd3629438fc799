//! `clash study ucm`: the paper's "Collaboration Impact" table — RSMP alone, RLMR deciding
//! directly, an additional VLM arbitrating, UCM with entropy, UCM with MC dropout and UCM with
//! conformal prediction at several τ — each an evaluation run (resumable) on the same
//! episodes, with SR, SPL and the share of decision steps that called the large model.

use super::eval::set_threads;
use super::rlmr_args::ReasonerArgs;
use super::study_plan::{job, plan, Planned, RowKind};
use super::study_table::{paired_table, paired_tests, rates_table, row_of, successes, table};
use crate::job::evaluate;
use anyhow::{Context, Result};
use clash_agent::WaypointKind;
use clash_control::ControllerKind;
use clash_eval::study::{AutoP, StudyRow};
use clash_ucm::Strategy;
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Compare the collaboration strategies of RSMP and RLMR (paper Table "Collaboration
    /// Impact"): one run per row in OUT/<row>/, the table in OUT/study.md and OUT/study.json.
    Ucm(Box<UcmArgs>),
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::Ucm(a) => ucm(*a),
    }
}

#[derive(clap::Args)]
pub struct UcmArgs {
    /// Dataset directory in the R2R-CE layout; the built-in default dataset when left out.
    #[arg(long)]
    pub(crate) data: Option<PathBuf>,
    #[arg(long, default_value = "val_unseen")]
    pub(crate) split: String,
    /// The first N episodes of the split (every row runs the same ones).
    #[arg(long, default_value_t = 100, value_parser = crate::cmd::numeric::at_least_one)]
    pub(crate) limit: usize,
    /// Study folder: one run folder per row (rerunning resumes), study.md, study.json.
    #[arg(long, default_value = "runs/study-ucm")]
    pub(crate) out: PathBuf,
    /// RSMP checkpoint folder (default: the shipped models/rsmp-tiny).
    #[arg(long)]
    pub(crate) checkpoint: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = WaypointKind::Lidar)]
    pub(crate) waypoints: WaypointKind,
    #[arg(long, value_enum, default_value_t = ControllerKind::Map)]
    pub(crate) controller: ControllerKind,
    /// Checkpoint folder of `--controller ddppo` (default: the shipped models/ddppo-tiny).
    #[arg(long)]
    pub(crate) controller_checkpoint: Option<PathBuf>,
    /// Rows to run, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "rsmp,rlmr,arbiter,entropy,mc-dropout,conformal"
    )]
    pub(crate) rows: Vec<RowKind>,
    /// Miscoverage rates of the conformal rows; τ from the calibration file (the paper's
    /// 0.05, 0.10, 0.15, 0.25).
    #[arg(long, value_delimiter = ',', default_value = "0.05,0.1,0.15,0.25", value_parser = crate::cmd::numeric::open_unit)]
    pub(crate) epsilons: Vec<f64>,
    /// Conformal thresholds given directly (rows in addition to --epsilons).
    #[arg(long, value_delimiter = ',', value_parser = crate::cmd::numeric::unit)]
    pub(crate) taus: Vec<f64>,
    /// Calibration file (`clash calibrate --json`); default CHECKPOINT/calibration.json.
    #[arg(long)]
    pub(crate) calibration: Option<PathBuf>,
    #[arg(long, default_value_t = 0.5, value_parser = crate::cmd::numeric::unit)]
    pub(crate) entropy_threshold: f64,
    #[arg(long, default_value_t = 8, value_parser = crate::cmd::numeric::at_least_one)]
    pub(crate) mc_samples: usize,
    #[arg(long, default_value_t = 0.75, value_parser = crate::cmd::numeric::unit)]
    pub(crate) mc_agreement: f64,
    #[arg(long, default_value_t = 3.0, value_parser = crate::cmd::numeric::positive)]
    pub(crate) success_distance: f64,
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Equal-cost rows: for each target share of decision steps that ask the large model,
    /// each of --triggers with its threshold chosen on calibration states (never on the
    /// evaluated episodes) to ask at that share; RSMP alone and RLMR-direct run as the
    /// endpoints.
    #[arg(long, value_delimiter = ',', value_parser = crate::cmd::numeric::open_unit)]
    pub(crate) call_rates: Vec<f64>,
    /// The triggers of the --call-rates rows.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "conformal,entropy,mc-dropout,random-ask"
    )]
    pub(crate) triggers: Vec<super::study_rates::Trigger>,
    /// Calibration states for the thresholds (JSONL of `clash calibrate --mc-samples N`);
    /// default: collected once into OUT/calibration-states.jsonl from the checkpoint's
    /// held-out scenes of --calibration-split, with --mc-samples dropout passes each.
    #[arg(long)]
    pub(crate) calibration_states: Option<PathBuf>,
    #[arg(long, default_value = "train")]
    pub(crate) calibration_split: String,
    /// Share of the held-out scenes' episodes that give calibration states (as `clash
    /// calibrate --fraction`).
    #[arg(long, default_value_t = 0.5, value_parser = crate::cmd::numeric::share)]
    pub(crate) calibration_fraction: f64,
    /// At most this many calibration episodes.
    #[arg(long, value_parser = crate::cmd::numeric::at_least_one)]
    pub(crate) calibration_limit: Option<usize>,
    /// `--rlmr-p auto`: the calibration episodes its runs use (the first of them by id).
    #[arg(long, default_value_t = 100, value_parser = crate::cmd::numeric::at_least_one)]
    pub(crate) auto_p_episodes: usize,
    /// `--rlmr-p auto`: bisection steps (each a run of RLMR-direct).
    #[arg(long, default_value_t = 6, value_parser = crate::cmd::numeric::at_least_one)]
    pub(crate) auto_p_iterations: usize,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = crate::cmd::numeric::at_least_one)]
    pub(crate) threads: Option<usize>,
    #[command(flatten)]
    pub(crate) reasoner: ReasonerArgs,
}

fn ucm(mut a: UcmArgs) -> Result<()> {
    set_threads(a.threads)?;
    let checkpoint = a
        .checkpoint
        .clone()
        .unwrap_or_else(clash_agent::default_rsmp_checkpoint);
    // study.md and study.json are the study folder's; each row's run folder has its own lock.
    let _writer = clash_eval::RunDir::lock(&a.out)?;
    let needs_states = !a.call_rates.is_empty()
        || a.reasoner.rlmr_p == super::rlmr_args::RlmrP::Auto
        || (a.reasoner.rlmr_margin_scale.is_some() && a.reasoner.rlmr_margin_c.is_none());
    let mut states_file = None;
    let mut auto_p = None;
    let mut rate_rows = Vec::new();
    if needs_states {
        let (records, file) = super::study_rates::calibration_states(&a, &checkpoint)?;
        auto_p = super::study_reasoner::settle(&mut a, &records)?;
        rate_rows = super::study_rates::plan_rates(&a, &records)?;
        states_file = Some((file, records.len()));
    }
    let mut planned = plan(&a, &checkpoint)?;
    planned.extend(rate_rows);
    // The reasoner's table name, from the same spec the runs use.
    let reasoner = a
        .reasoner
        .spec(Strategy::RsmpOnly)?
        .reasoner(a.success_distance);
    let privileged = reasoner.privileged();
    let reasoner = reasoner.name();
    let (rows, wins) = run_rows(&a, &planned, &reasoner)?;
    let mut md = table(&rows, &a.split);
    if privileged {
        md.push_str(&reasoner_notes(&a, &reasoner, auto_p.as_ref()));
    }
    let paired = paired_tests(&rows, &wins);
    if let Some((file, n)) = &states_file {
        md.push_str(&format!(
            "\n### At equal cost\n\nEach trigger's threshold is chosen on {n} calibration states ({}), RSMP's own states on the checkpoint's held-out train scenes, so that it asks at the target share of them; \"reached\" is the share of decision steps that asked on the evaluated episodes. SR intervals are Wilson's, over episodes.\n\n{}\nConformal against the others at each rate and against the endpoints, on the same episodes:\n\n{}",
            file.display(),
            rates_table(&rows, &a.split),
            paired_table(&paired)
        ));
    }
    let curve_path = a.out.join("sr-vs-call-rate.svg");
    if states_file.is_some() {
        let title = format!("{} episodes of {} · {reasoner}", a.limit, a.split);
        super::study_plot::write_curve(&rows, &title, &curve_path)?;
        md.push_str(&format!(
            "\n![SR against call rate]({})\n",
            "sr-vs-call-rate.svg"
        ));
    }
    let md_path = a.out.join("study.md");
    std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    let json_path = a.out.join("study.json");
    let json = clash_eval::study::StudyFile {
        calibration_states: states_file.as_ref().map(|(file, states)| {
            clash_eval::study::CalibrationStates {
                file: file.clone(),
                states: *states,
            }
        }),
        episodes: a.limit,
        paired,
        reasoner: reasoner.clone(),
        reasoner_privileged: privileged,
        rlmr_margin: a
            .reasoner
            .rlmr_margin_scale
            .map(|scale_m| clash_eval::study::MarginFit {
                c: a.reasoner.rlmr_margin_c,
                scale_m,
            }),
        rlmr_p_auto: auto_p,
        rows,
        split: a.split.clone(),
    };
    std::fs::write(&json_path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", json_path.display()))?;
    println!("{md}");
    println!("table in {} and {}", md_path.display(), json_path.display());
    Ok(())
}

/// Which episodes of a row's run succeeded, by id.
type Successes = BTreeMap<u64, bool>;

/// Run (or resume) every planned row; each row's table entry and which of its episodes
/// succeeded.
fn run_rows(
    a: &UcmArgs,
    planned: &[Planned],
    reasoner: &str,
) -> Result<(Vec<StudyRow>, Vec<Successes>)> {
    let mut rows = Vec::new();
    let mut wins = Vec::new();
    for (i, p) in planned.iter().enumerate() {
        eprintln!(
            "[{}/{}] {} ({} episodes of {}) → {}",
            i + 1,
            planned.len(),
            p.method,
            a.limit,
            a.split,
            a.out.join(&p.slug).display()
        );
        let job = job(a, p)?;
        let e = evaluate(&job, true).with_context(|| format!("row `{}`", p.method))?;
        e.check_failures(&job.out)
            .with_context(|| format!("row `{}`", p.method))?;
        let mut r = row_of(i + 1, p, reasoner, job.out.clone(), &e);
        let w = successes(&job.out)?;
        r.successes = w.values().filter(|&&x| x).count();
        r.sr_ci95 = clash_eval::stats::wilson95(r.successes, w.len());
        wins.push(w);
        eprintln!(
            "    SR {:.1} SPL {:.1} call rate {:.1} % ({} episodes run now, {:.0} s)",
            100.0 * r.sr.unwrap_or(0.0),
            100.0 * r.spl.unwrap_or(0.0),
            100.0 * r.rlmr_call_rate,
            e.ran,
            e.wall_time_s
        );
        rows.push(r);
    }
    Ok((rows, wins))
}

/// What the table's reader must know of a simulated reasoner: it is privileged, how it errs,
/// how its p was found.
fn reasoner_notes(a: &UcmArgs, reasoner: &str, auto_p: Option<&AutoP>) -> String {
    let mut md = String::new();
    md.push_str(&format!(
        "\nRLMR here is `{reasoner}`, a simulated stand-in for a vision-language model: it reads the simulator's geodesic distances (privileged) and picks the best member of the set with probability {}, else another member. Rows that use it measure the collaboration mechanism, not a real model.\n",
        a.reasoner.rlmr_p
    ));
    if let (Some(s), Some(c)) = (a.reasoner.rlmr_margin_scale, a.reasoner.rlmr_margin_c) {
        md.push_str(&format!(
            "Its mistakes are not uniform: at a query whose best two candidates' goal distances differ by m metres it errs with probability min(1, {c:.4}·e^(−m/{s})), c fitted so that its mean accuracy over the calibration states is {}.\n",
            a.reasoner.rlmr_p
        ));
    }
    if let Some(found) = auto_p {
        md.push_str(&format!(
            "p = {:.4} was found by `--rlmr-p auto`: RLMR deciding every step reaches SR {:.1} there against RSMP alone's {:.1} on {} calibration episodes of {}.\n",
            found.p,
            100.0 * found.rlmr_sr,
            100.0 * found.rsmp_sr,
            found.episodes,
            found.split
        ));
    }
    md
}
