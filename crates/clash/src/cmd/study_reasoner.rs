//! The simulated reasoner's settings `clash study ucm` finds on calibration data: the margin
//! model's `c` (`--rlmr-margin-scale`: mean accuracy `--rlmr-p` on the calibration states)
//! and `--rlmr-p auto`, the strength at which RLMR deciding every step is as good as RSMP
//! alone on the calibration episodes (the paper's regime: its planner and its 72B reasoner
//! are about equally good alone).

use super::rlmr_args::RlmrP;
use super::study::UcmArgs;
use super::study_plan::{job_on, Planned};
use crate::job::evaluate;
use anyhow::{bail, Context, Result};
use clash_agent::rsmp::CalibrationRecord;
use clash_agent::AgentKind;
use clash_eval::study::{AutoP, AutoStep};
use clash_rlmr::MarginModel;
use clash_ucm::Strategy;
use std::collections::BTreeSet;

/// The margin model whose mean accuracy over `records` is `p`.
pub(crate) fn fit_margin(
    records: &[CalibrationRecord],
    p: f64,
    scale_m: f64,
    success_distance_m: f64,
) -> Result<MarginModel> {
    let margins: Vec<f64> = records
        .iter()
        .filter(|r| !r.goal_distances_m.is_empty())
        .map(|r| {
            let d: Vec<f64> = r
                .goal_distances_m
                .iter()
                .map(|x| x.unwrap_or(f64::INFINITY))
                .collect();
            clash_rlmr::oracle_margin(&r.candidates, &d, success_distance_m)
        })
        .collect();
    if margins.is_empty() {
        bail!("the calibration states carry no goal distances (records from an older `clash calibrate`): the margin model cannot be fitted");
    }
    MarginModel::fit(&margins, p, scale_m)
        .with_context(|| format!("no margin model reaches mean accuracy {p}"))
}

/// Apply the study's reasoner settings to `a.reasoner`: fit the margin model, find `auto`.
pub(crate) fn settle(a: &mut UcmArgs, records: &[CalibrationRecord]) -> Result<Option<AutoP>> {
    let auto = match a.reasoner.rlmr_p {
        RlmrP::Auto => Some(auto_p(a, records)?),
        RlmrP::Fixed(_) => None,
    };
    if let Some(found) = &auto {
        a.reasoner.rlmr_p = RlmrP::Fixed(found.p);
    }
    set_margin(a, records)?;
    Ok(auto)
}

fn set_margin(a: &mut UcmArgs, records: &[CalibrationRecord]) -> Result<()> {
    if let (Some(scale), RlmrP::Fixed(p)) = (a.reasoner.rlmr_margin_scale, a.reasoner.rlmr_p) {
        let m = fit_margin(records, p, scale, a.success_distance)?;
        a.reasoner.rlmr_margin_c = Some(m.c);
    }
    Ok(())
}

/// Bisection on p: RLMR-direct's SR rises with p; stop at the p whose SR is nearest RSMP
/// alone's on the same calibration episodes.
fn auto_p(a: &mut UcmArgs, records: &[CalibrationRecord]) -> Result<AutoP> {
    let ids: BTreeSet<u64> = records
        .iter()
        .map(|r| r.episode_id)
        .collect::<BTreeSet<u64>>()
        .into_iter()
        .take(a.auto_p_episodes)
        .collect();
    let dir = a.out.join("rlmr-p-auto");
    let split = a.calibration_split.clone();
    let row = |agent, strategy| Planned {
        method: String::new(),
        slug: String::new(),
        agent,
        strategy,
        tau: None,
        epsilon: None,
        trigger: None,
        target_call_rate: None,
        calibration_call_rate: None,
    };
    let sr_of = |a: &UcmArgs, p: &Planned, out: std::path::PathBuf| -> Result<f64> {
        let job = job_on(a, p, &split, None, Some(ids.clone()), out)?;
        let e = evaluate(&job, true)?;
        e.check_failures(&job.out)?;
        Ok(e.summary.get(clash_eval::MeasureId::Sr).unwrap_or(0.0))
    };
    eprintln!(
        "--rlmr-p auto: RSMP alone and RLMR-direct on {} calibration episodes of {split}",
        ids.len()
    );
    let rsmp_sr = sr_of(
        a,
        &row(AgentKind::Rsmp, Strategy::RsmpOnly),
        dir.join("rsmp"),
    )?;
    let direct = row(AgentKind::Clash, Strategy::RlmrDirect);
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    let mut steps = Vec::new();
    for _ in 0..a.auto_p_iterations {
        let p = 0.5 * (lo + hi);
        a.reasoner.rlmr_p = RlmrP::Fixed(p);
        set_margin(a, records)?;
        let sr = sr_of(a, &direct, dir.join(format!("rlmr-p{p:.5}")))?;
        eprintln!(
            "    p = {p:.4}: RLMR-direct SR {:.1} (RSMP alone {:.1})",
            100.0 * sr,
            100.0 * rsmp_sr
        );
        steps.push(AutoStep { p, sr });
        if sr < rsmp_sr {
            lo = p;
        } else {
            hi = p;
        }
    }
    let best = steps
        .iter()
        .min_by(|x, y| {
            (x.sr - rsmp_sr)
                .abs()
                .total_cmp(&(y.sr - rsmp_sr).abs())
                .then(x.p.total_cmp(&y.p))
        })
        .cloned()
        .context("--auto-p-iterations is 0")?;
    println!(
        "--rlmr-p auto: p = {:.4} (RLMR-direct SR {:.1}, RSMP alone {:.1}, on {} calibration episodes of {split})",
        best.p,
        100.0 * best.sr,
        100.0 * rsmp_sr,
        ids.len()
    );
    Ok(AutoP {
        p: best.p,
        rsmp_sr,
        rlmr_sr: best.sr,
        episodes: ids.len(),
        split,
        steps,
    })
}
