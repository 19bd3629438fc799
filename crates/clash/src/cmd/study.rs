//! `clash study ucm`: the paper's "Collaboration Impact" table — RSMP alone, RLMR deciding
//! directly, an additional VLM arbitrating, UCM with entropy, UCM with MC dropout and UCM with
//! conformal prediction at several τ — each an evaluation run (resumable) on the same
//! episodes, with SR, SPL and the share of decision steps that called the large model.

use super::eval::set_threads;
use super::rlmr_args::{calibration_file, tau_from_file, ReasonerArgs};
use crate::job::{evaluate, EvalJob, Evaluated};
use anyhow::{bail, Context, Result};
use clash_agent::{AgentKind, AgentSpec, WaypointKind};
use clash_control::ControllerKind;
use clash_ucm::Strategy;
use serde::Serialize;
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
    data: Option<PathBuf>,
    #[arg(long, default_value = "val_unseen")]
    split: String,
    /// The first N episodes of the split (every row runs the same ones).
    #[arg(long, default_value_t = 100)]
    limit: usize,
    /// Study folder: one run folder per row (rerunning resumes), study.md, study.json.
    #[arg(long, default_value = "runs/study-ucm")]
    out: PathBuf,
    /// RSMP checkpoint folder (default: the shipped models/rsmp-tiny).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = WaypointKind::Lidar)]
    waypoints: WaypointKind,
    #[arg(long, value_enum, default_value_t = ControllerKind::Map)]
    controller: ControllerKind,
    /// Rows to run, comma-separated, from rsmp, rlmr, arbiter, entropy, mc-dropout, conformal.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "rsmp,rlmr,arbiter,entropy,mc-dropout,conformal"
    )]
    rows: Vec<String>,
    /// Miscoverage rates of the conformal rows; τ from the calibration file (the paper's
    /// 0.05, 0.10, 0.15, 0.25).
    #[arg(long, value_delimiter = ',', default_value = "0.05,0.1,0.15,0.25")]
    epsilons: Vec<f64>,
    /// Conformal thresholds given directly (rows in addition to --epsilons).
    #[arg(long, value_delimiter = ',')]
    taus: Vec<f64>,
    /// Calibration file (`clash calibrate --json`); default CHECKPOINT/calibration.json.
    #[arg(long)]
    calibration: Option<PathBuf>,
    #[arg(long, default_value_t = 0.5)]
    entropy_threshold: f64,
    #[arg(long, default_value_t = 8)]
    mc_samples: usize,
    #[arg(long, default_value_t = 0.75)]
    mc_agreement: f64,
    #[arg(long, default_value_t = 3.0)]
    success_distance: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    reasoner: ReasonerArgs,
}

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct StudyRow {
    pub index: usize,
    pub method: String,
    /// The large reasoner (`simulated-oracle(p=…)` for the privileged stand-in), `–` for RSMP.
    pub reasoner: String,
    pub tau: Option<f64>,
    pub epsilon: Option<f64>,
    pub run: PathBuf,
    pub episodes: usize,
    pub osr: Option<f64>,
    pub sr: Option<f64>,
    pub spl: Option<f64>,
    pub ndtw: Option<f64>,
    pub ne: Option<f64>,
    /// Share of decision steps that asked the large model.
    pub rlmr_call_rate: f64,
    /// Requests per episode (the arbiter sends two when the models disagree).
    pub requests_per_episode: f64,
    /// Share of decision steps whose final choice differs from RSMP's argmax.
    pub override_rate: f64,
    pub fallbacks: f64,
    pub wall_time_s: f64,
}

struct Planned {
    method: String,
    slug: String,
    agent: AgentKind,
    strategy: Strategy,
    tau: Option<f64>,
    epsilon: Option<f64>,
}

fn plan(a: &UcmArgs, checkpoint: &std::path::Path) -> Result<Vec<Planned>> {
    const KNOWN: [&str; 6] = [
        "rsmp",
        "rlmr",
        "arbiter",
        "entropy",
        "mc-dropout",
        "conformal",
    ];
    for r in &a.rows {
        if !KNOWN.contains(&r.as_str()) {
            bail!("unknown row `{r}` in --rows (known: {})", KNOWN.join(", "));
        }
    }
    let want = |r: &str| a.rows.iter().any(|x| x == r);
    let mut out = Vec::new();
    let mut row = |method: String, slug: String, agent, strategy, tau, epsilon| {
        out.push(Planned {
            method,
            slug,
            agent,
            strategy,
            tau,
            epsilon,
        })
    };
    if want("rsmp") {
        row(
            "RSMP alone".into(),
            "rsmp".into(),
            AgentKind::Rsmp,
            Strategy::RsmpOnly,
            None,
            None,
        );
    }
    if want("rlmr") {
        row(
            "RLMR decides directly".into(),
            "rlmr-direct".into(),
            AgentKind::Clash,
            Strategy::RlmrDirect,
            None,
            None,
        );
    }
    if want("arbiter") {
        row(
            "Additional VLM decides".into(),
            "arbiter".into(),
            AgentKind::Clash,
            Strategy::Arbiter,
            None,
            None,
        );
    }
    if want("entropy") {
        row(
            format!("UCM (entropy > {})", a.entropy_threshold),
            format!("entropy-{}", a.entropy_threshold),
            AgentKind::Clash,
            Strategy::Entropy {
                threshold: a.entropy_threshold,
                mass: clash_ucm::ENTROPY_MASS,
            },
            None,
            None,
        );
    }
    if want("mc-dropout") {
        row(
            format!(
                "UCM (MC dropout, {} passes, agreement < {})",
                a.mc_samples, a.mc_agreement
            ),
            format!("mc-dropout-{}-{}", a.mc_samples, a.mc_agreement),
            AgentKind::Clash,
            Strategy::McDropout {
                samples: a.mc_samples,
                agreement: a.mc_agreement,
            },
            None,
            None,
        );
    }
    if want("conformal") {
        let cal = calibration_file(a.calibration.as_deref(), checkpoint);
        let mut taus: Vec<(f64, Option<f64>)> = Vec::new();
        for &e in &a.epsilons {
            taus.push((tau_from_file(&cal, e)?, Some(e)));
        }
        taus.extend(a.taus.iter().map(|&t| (t, None)));
        for (t, e) in taus {
            if !(0.0..=1.0).contains(&t) {
                bail!("τ = {t} is outside [0, 1]");
            }
            let method = match e {
                Some(e) => format!("UCM (CP, τ = {t:.3}, ε = {e})"),
                None => format!("UCM (CP, τ = {t:.3})"),
            };
            row(
                method,
                format!("conformal-tau{t:.4}"),
                AgentKind::Clash,
                Strategy::Conformal { tau: t },
                Some(t),
                e,
            );
        }
    }
    if out.is_empty() {
        bail!("--rows selects nothing to run");
    }
    Ok(out)
}

/// The run of one row: the same episodes, parts and reasoner for every row.
fn job(a: &UcmArgs, p: &Planned) -> Result<EvalJob> {
    let mut agent = AgentSpec::new(p.agent);
    agent.waypoints = a.waypoints;
    agent.controller = a.controller;
    agent.checkpoint = a.checkpoint.clone();
    agent.success_distance_m = a.success_distance;
    let mut reasoner_options = std::collections::BTreeMap::new();
    if p.agent == AgentKind::Clash {
        agent.rlmr = a.reasoner.spec(p.strategy.clone())?;
        a.reasoner.options(&mut reasoner_options);
    }
    Ok(EvalJob {
        data: a.data.clone(),
        split: a.split.clone(),
        agent,
        reasoner_options,
        record_calls: a.reasoner.rlmr_record,
        limit: Some(a.limit),
        shard: None,
        out: a.out.join(&p.slug),
        max_steps: 500,
        seed: a.seed,
        sliding: true,
    })
}

fn row_of(index: usize, p: &Planned, reasoner: &str, run: PathBuf, e: &Evaluated) -> StudyRow {
    let s = &e.summary;
    let t = &s.agent_totals;
    let get = |k: &str| t.get(k).copied().unwrap_or(0.0);
    let decisions = get("decisions");
    let per = |x: f64, n: f64| if n > 0.0 { x / n } else { 0.0 };
    StudyRow {
        index,
        method: p.method.clone(),
        reasoner: if p.agent == AgentKind::Rsmp {
            "–".into()
        } else {
            reasoner.to_string()
        },
        tau: p.tau,
        epsilon: p.epsilon,
        run,
        episodes: s.episodes,
        osr: s.get("osr"),
        sr: s.get("sr"),
        spl: s.get("spl"),
        ndtw: s.get("ndtw"),
        ne: s.get("ne"),
        rlmr_call_rate: s.rlmr_call_rate.unwrap_or(0.0),
        requests_per_episode: per(get("rlmr_requests"), s.episodes as f64),
        override_rate: per(get("rlmr_overrides"), decisions),
        fallbacks: get("fallbacks"),
        wall_time_s: e.wall_time_s,
    }
}

/// The table, each row labelled with its reasoner (simulated ones say so).
pub fn table(rows: &[StudyRow], split: &str) -> String {
    let pct = |v: Option<f64>| v.map_or("–".into(), |x| format!("{:.1}", 100.0 * x));
    let mut s = format!(
        "| # | method ({split}) | OSR↑ | SR↑ | SPL↑ | nDTW↑ | NE↓ (m) | LLM call rate | requests / episode | overrides | fallbacks |\n|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    );
    for r in rows {
        let label = if r.reasoner == "–" {
            r.method.clone()
        } else {
            format!("{} · {}", r.method, r.reasoner)
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.1} % | {:.2} | {:.1} % | {} |\n",
            r.index,
            label,
            pct(r.osr),
            pct(r.sr),
            pct(r.spl),
            pct(r.ndtw),
            r.ne.map_or("–".into(), |x| format!("{x:.2}")),
            100.0 * r.rlmr_call_rate,
            r.requests_per_episode,
            100.0 * r.override_rate,
            r.fallbacks,
        ));
    }
    s
}

fn ucm(a: UcmArgs) -> Result<()> {
    set_threads(a.threads)?;
    let checkpoint = a
        .checkpoint
        .clone()
        .unwrap_or_else(clash_agent::default_rsmp_checkpoint);
    let planned = plan(&a, &checkpoint)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    // The reasoner's table name, from the same spec the runs use.
    let reasoner = a
        .reasoner
        .spec(Strategy::RsmpOnly)?
        .reasoner(a.success_distance);
    let privileged = reasoner.privileged();
    let reasoner = reasoner.name();
    let mut rows = Vec::new();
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
        let job = job(&a, p)?;
        let e = evaluate(&job, true).with_context(|| format!("row `{}`", p.method))?;
        e.check_failures(&job.out)
            .with_context(|| format!("row `{}`", p.method))?;
        let r = row_of(i + 1, p, &reasoner, job.out.clone(), &e);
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
    let mut md = table(&rows, &a.split);
    if privileged {
        md.push_str(&format!(
            "\nRLMR here is `{reasoner}`, a simulated stand-in for a vision-language model: it reads the simulator's geodesic distances (privileged) and picks the best member of the set with probability {}, else another member. Rows that use it measure the collaboration mechanism, not a real model.\n",
            a.reasoner.rlmr_p
        ));
    }
    let md_path = a.out.join("study.md");
    std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    let json_path = a.out.join("study.json");
    let json = serde_json::json!({
        "split": a.split,
        "episodes": a.limit,
        "reasoner": reasoner,
        "reasoner_privileged": privileged,
        "rows": rows,
    });
    std::fs::write(&json_path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", json_path.display()))?;
    println!("{md}");
    println!("table in {} and {}", md_path.display(), json_path.display());
    Ok(())
}
