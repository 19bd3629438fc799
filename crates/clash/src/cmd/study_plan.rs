//! Which runs `clash study ucm` makes: one per row, each with its strategy.

use super::rlmr_args::{calibration_file, tau_from_file};
use super::study::UcmArgs;
use crate::job::EvalJob;
use anyhow::{bail, Result};
use clash_agent::{AgentKind, AgentSpec};
use clash_ucm::Strategy;

/// The rows of the table (`--rows`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RowKind {
    /// RSMP alone.
    Rsmp,
    /// RLMR decides directly.
    Rlmr,
    /// An additional VLM arbitrates disagreements.
    Arbiter,
    /// UCM with the entropy of RSMP's distribution.
    Entropy,
    /// UCM with MC-dropout agreement.
    McDropout,
    /// UCM with conformal prediction, one row per ε and per τ.
    Conformal,
}

pub(crate) struct Planned {
    pub(crate) method: String,
    pub(crate) slug: String,
    pub(crate) agent: AgentKind,
    pub(crate) strategy: Strategy,
    pub(crate) tau: Option<f64>,
    pub(crate) epsilon: Option<f64>,
    /// The equal-cost rows (`--call-rates`): the trigger, its target call rate and the rate
    /// its threshold gives on the calibration states; the endpoints are `never` (RSMP
    /// alone, 0) and `always` (RLMR decides, 1).
    pub(crate) trigger: Option<String>,
    pub(crate) target_call_rate: Option<f64>,
    pub(crate) calibration_call_rate: Option<f64>,
}

impl Planned {
    /// A row without τ or ε; on the equal-cost curve (`curve`) its endpoints say their
    /// trigger and call rate.
    fn new(method: String, slug: &str, agent: AgentKind, strategy: Strategy, curve: bool) -> Self {
        let (trigger, target) = match (&strategy, curve) {
            (Strategy::RsmpOnly, true) => (Some("never".to_string()), Some(0.0)),
            (Strategy::RlmrDirect, true) => (Some("always".to_string()), Some(1.0)),
            _ => (None, None),
        };
        Self {
            method,
            slug: slug.to_string(),
            agent,
            strategy,
            tau: None,
            epsilon: None,
            trigger,
            target_call_rate: target,
            calibration_call_rate: target,
        }
    }
}

pub(crate) fn plan(a: &UcmArgs, checkpoint: &std::path::Path) -> Result<Vec<Planned>> {
    // The curve's endpoints run whenever it does.
    let curve = !a.call_rates.is_empty();
    let want =
        |r: RowKind| a.rows.contains(&r) || (curve && matches!(r, RowKind::Rsmp | RowKind::Rlmr));
    let mut out: Vec<Planned> = fixed_rows(a)
        .into_iter()
        .filter(|(kind, ..)| want(*kind))
        .map(|(_, method, slug, agent, strategy)| {
            Planned::new(method, &slug, agent, strategy, curve)
        })
        .collect();
    if want(RowKind::Conformal) {
        for (t, e) in conformal_taus(a, checkpoint)? {
            let method = match e {
                Some(e) => format!("UCM (CP, τ = {t:.3}, ε = {e})"),
                None => format!("UCM (CP, τ = {t:.3})"),
            };
            let slug = format!("conformal-tau{t:.4}");
            let strategy = Strategy::Conformal { tau: t };
            out.push(Planned {
                tau: Some(t),
                epsilon: e,
                ..Planned::new(method, &slug, AgentKind::Clash, strategy, curve)
            });
        }
    }
    if out.is_empty() && !curve {
        bail!("--rows selects nothing to run");
    }
    Ok(out)
}

/// The rows other than the conformal ones, in table order: the kind that selects each, its
/// method, slug, agent and strategy.
fn fixed_rows(a: &UcmArgs) -> Vec<(RowKind, String, String, AgentKind, Strategy)> {
    vec![
        (
            RowKind::Rsmp,
            "RSMP alone".into(),
            "rsmp".into(),
            AgentKind::Rsmp,
            Strategy::RsmpOnly,
        ),
        (
            RowKind::Rlmr,
            "RLMR decides directly".into(),
            "rlmr-direct".into(),
            AgentKind::Clash,
            Strategy::RlmrDirect,
        ),
        (
            RowKind::Arbiter,
            "Additional VLM decides".into(),
            "arbiter".into(),
            AgentKind::Clash,
            Strategy::Arbiter,
        ),
        (
            RowKind::Entropy,
            format!("UCM (entropy > {})", a.entropy_threshold),
            format!("entropy-{}", a.entropy_threshold),
            AgentKind::Clash,
            Strategy::Entropy {
                threshold: a.entropy_threshold,
                mass: clash_ucm::ENTROPY_MASS,
            },
        ),
        (
            RowKind::McDropout,
            format!(
                "UCM (MC dropout, {} passes, agreement < {})",
                a.mc_samples, a.mc_agreement
            ),
            format!("mc-dropout-{}-{}", a.mc_samples, a.mc_agreement),
            AgentKind::Clash,
            Strategy::McDropout {
                samples: a.mc_samples,
                agreement: a.mc_agreement,
                tie_top_p: None,
            },
        ),
    ]
}

/// The conformal rows' τ: one per `--epsilon` (from the calibration file), then each
/// `--tau`, with the ε it came from.
fn conformal_taus(a: &UcmArgs, checkpoint: &std::path::Path) -> Result<Vec<(f64, Option<f64>)>> {
    let cal = calibration_file(a.calibration.as_deref(), checkpoint);
    let mut taus: Vec<(f64, Option<f64>)> = Vec::new();
    for &e in &a.epsilons {
        taus.push((tau_from_file(&cal, e)?, Some(e)));
    }
    taus.extend(a.taus.iter().map(|&t| (t, None)));
    if let Some((t, _)) = taus.iter().find(|(t, _)| !(0.0..=1.0).contains(t)) {
        bail!("τ = {t} is outside [0, 1]");
    }
    Ok(taus)
}

/// The run of one row: the same episodes, parts and reasoner for every row.
pub(crate) fn job(a: &UcmArgs, p: &Planned) -> Result<EvalJob> {
    job_on(a, p, &a.split, Some(a.limit), None, a.out.join(&p.slug))
}

/// A row's run on other episodes (`--rlmr-p auto` runs on the calibration episodes).
pub(crate) fn job_on(
    a: &UcmArgs,
    p: &Planned,
    split: &str,
    limit: Option<usize>,
    only_episodes: Option<std::collections::BTreeSet<u64>>,
    out: std::path::PathBuf,
) -> Result<EvalJob> {
    let mut agent = AgentSpec::new(p.agent);
    agent.waypoints = a.waypoints;
    agent.controller = a.controller;
    agent.controller_checkpoint = a.controller_checkpoint.clone();
    agent.checkpoint = a.checkpoint.clone();
    agent.success_distance_m = a.success_distance;
    let mut reasoner_options = clash_eval::RunOptions::default();
    if p.agent == AgentKind::Clash {
        agent.rlmr = a.reasoner.spec(p.strategy.clone())?;
        a.reasoner.options(&mut reasoner_options);
    }
    Ok(EvalJob {
        data: a.data.clone(),
        split: split.to_string(),
        agent,
        reasoner_options,
        record_calls: a.reasoner.rlmr_record,
        trace_pvp: a.reasoner.trace_pvp,
        limit,
        shard: None,
        only_episodes,
        out,
        max_steps: 500,
        seed: a.seed,
        sliding: true,
        depth: crate::job::DepthSource::Camera,
        instructions: clash_eval::InstructionSource::Given,
    })
}
