//! Diagnostic: can the planner's network learn the first decision from the words, trained on
//! nothing but first decisions? Collects the teacher's first decision of `N` train and `M`
//! val_unseen episodes, trains a fresh network of the shipped configuration (shipped text
//! encoder, view CNN and dictionaries) on them, and prints held-out top-1 agreement with the
//! teacher, with each episode's own text and with another episode's, for three texts: the
//! whole instruction, its first clause, and only the first clause's direction word.
//!
//! `cargo run --release -p clash-train --example first_turn_fit -- DATA N M STEPS [RUN…]`,
//! each RUN `TEXT[:LR[:TEXT_LAYERS[:CAUSAL[:INIT]]]]` (TEXT: full, clause or word; LR 3e-4 with a
//! 200-step warm-up; the shipped 0 trainable text layers; CAUSAL three digits, 1 on and 0
//! off, for the text back-door, the visual back-door and the front-doors: the shipped 111;
//! INIT kaiming or bert, the default); word, clause and full when none is given.
use candle_core::{DType, Device, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use clash_agent::rsmp::RsmpMode;
use clash_core::{Episode, SensorConfig};
use clash_data::Dataset;
use clash_rsmp::sample::DecisionSample;
use clash_rsmp::{Planner, Rsmp};
use clash_train::rollouts::rollouts;
use clash_train::rsmp::init::{initialise, WeightInit};
use clash_world::SceneLibrary;
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::sync::Arc;

fn first_clause(text: &str) -> String {
    text.split(['.', ','])
        .next()
        .unwrap_or("")
        .trim()
        .to_string()
}

fn first_word(text: &str) -> String {
    let clause = first_clause(text).to_lowercase();
    for w in clause.split_whitespace() {
        if matches!(w, "left" | "right" | "around") {
            return w.to_string();
        }
    }
    "go".to_string()
}

fn firsts(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    eps: &[Episode],
) -> anyhow::Result<Vec<(DecisionSample, String)>> {
    let got = rollouts(
        planner,
        lib,
        SensorConfig::default(),
        eps,
        RsmpMode::Dagger { teacher_prob: 1.0 },
        clash_agent::rsmp::TEACHER_STOP_M,
        1,
        "first decisions",
        &clash_train::Silent,
    )?
    .samples;
    // Rollouts run in parallel: match samples back to their episodes by instruction states.
    let mut out = Vec::new();
    for ep in eps {
        let t = planner.encode_text(&ep.instruction.instruction_text)?;
        if let Some(s) = got
            .iter()
            .find(|s| s.text == t && s.nodes.iter().filter(|n| !n.ghost).count() == 1)
        {
            if s.label.is_some() {
                out.push((s.clone(), ep.instruction.instruction_text.clone()));
            }
        }
    }
    Ok(out)
}

fn with_text(
    planner: &Planner,
    set: &[(DecisionSample, String)],
    how: &str,
    shift: usize,
) -> anyhow::Result<Vec<DecisionSample>> {
    let n = set.len();
    (0..n)
        .map(|i| {
            let text = &set[(i + shift) % n].1;
            let t = match how {
                "full" => text.clone(),
                "clause" => first_clause(text),
                _ => first_word(text),
            };
            let mut s = set[i].0.clone();
            s.text = planner.encode_text(&t)?;
            Ok(s)
        })
        .collect()
}

/// Top-1 of the fused and of the local tokens against the teacher; mean fusion weight.
fn score(
    rsmp: &Rsmp,
    planner: &Planner,
    samples: &[DecisionSample],
) -> anyhow::Result<(f64, f64, f64)> {
    let (mut fused, mut local, mut local_n, mut w) = (0usize, 0usize, 0usize, 0f64);
    for chunk in samples.chunks(32) {
        let refs: Vec<&DecisionSample> = chunk.iter().collect();
        let b = planner.batch(&refs)?;
        let out = rsmp.forward(&b, &planner.dicts, false)?;
        let f = out.fused.argmax(D::Minus1)?.to_vec1::<u32>()?;
        let l = out.local_tokens.argmax(D::Minus1)?.to_vec1::<u32>()?;
        w += out.fusion_weight.sum_all()?.to_scalar::<f32>()? as f64;
        for (k, s) in chunk.iter().enumerate() {
            fused += usize::from(Some(f[k]) == s.label);
            if let Some(ll) = s.local_label() {
                local_n += 1;
                local += usize::from(l[k] == ll);
            }
        }
    }
    let n = samples.len().max(1) as f64;
    Ok((
        fused as f64 / n,
        local as f64 / local_n.max(1) as f64,
        w / n,
    ))
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let data = PathBuf::from(a.get(1).ok_or_else(|| anyhow::anyhow!("DATA"))?);
    let n_train: usize = a.get(2).map_or(Ok(2000), |s| s.parse())?;
    let n_val: usize = a.get(3).map_or(Ok(200), |s| s.parse())?;
    let steps: usize = a.get(4).map_or(Ok(2000), |s| s.parse())?;
    let runs: Vec<String> = if a.len() > 5 {
        a[5..].to_vec()
    } else {
        ["word", "clause", "full"].map(String::from).to_vec()
    };
    let planner = Arc::new(clash_agent::load_planner(
        &clash_agent::default_rsmp_checkpoint(),
    )?);
    let ds = Dataset::new(&data);
    let train = ds.split("train")?.episodes;
    let val = ds.split("val_unseen")?.episodes;
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));
    let t0 = std::time::Instant::now();
    let tr = firsts(&planner, &lib, &train[..n_train.min(train.len())])?;
    let va = firsts(&planner, &lib, &val[..n_val.min(val.len())])?;
    eprintln!(
        "{} train and {} val first decisions in {:.0} s",
        tr.len(),
        va.len(),
        t0.elapsed().as_secs_f64()
    );
    let shipped = score(
        &planner.rsmp,
        &planner,
        &with_text(&planner, &va, "full", 0)?,
    )?;
    let shipped_sh = score(
        &planner.rsmp,
        &planner,
        &with_text(&planner, &va, "full", 1)?,
    )?;
    println!(
        "shipped planner: fused top-1 {:.3} own / {:.3} shuffled; local top-1 {:.3} / {:.3}; fusion weight w {:.3}",
        shipped.0, shipped_sh.0, shipped.1, shipped_sh.1, shipped.2
    );
    for run in &runs {
        fit_run(&planner, &tr, &va, run, steps)?;
    }
    Ok(())
}

/// One RUN of the command line: `TEXT[:LR[:TEXT_LAYERS[:CAUSAL[:INIT]]]]`.
struct RunSpec<'a> {
    how: &'a str,
    lr: f64,
    rcfg: clash_rsmp::RsmpConfig,
    init: WeightInit,
}

fn parse_run<'a>(planner: &Planner, run: &'a str) -> anyhow::Result<RunSpec<'a>> {
    let parts: Vec<&str> = run.split(':').collect();
    let num = |i: usize, d: f64| -> anyhow::Result<f64> {
        Ok(parts.get(i).map_or(Ok(d), |v| v.parse())?)
    };
    let mut rcfg = planner.config.rsmp.clone();
    rcfg.text_layers = num(2, 0.0)? as usize;
    let bits: Vec<bool> = parts
        .get(3)
        .unwrap_or(&"111")
        .chars()
        .map(|c| c == '1')
        .collect();
    if bits.len() != 3 {
        anyhow::bail!(
            "CAUSAL is three digits (text back-door, visual back-door, front-doors): {run}"
        );
    }
    rcfg.causal.text_backdoor = bits[0];
    rcfg.causal.visual_backdoor = bits[1];
    rcfg.causal.frontdoor = bits[2];
    let init = match parts.get(4) {
        Some(&"kaiming") => WeightInit::Kaiming,
        Some(&"bert") | None => WeightInit::Bert,
        Some(other) => anyhow::bail!("INIT is kaiming or bert, not {other}"),
    };
    Ok(RunSpec {
        how: parts[0],
        lr: num(1, 3e-4)?,
        rcfg,
        init,
    })
}

/// Train a fresh network on the train first decisions with RUN's text, printing train and
/// held-out agreement four times.
fn fit_run(
    planner: &Planner,
    tr: &[(DecisionSample, String)],
    va: &[(DecisionSample, String)],
    run: &str,
    steps: usize,
) -> anyhow::Result<()> {
    let RunSpec {
        how,
        lr,
        rcfg,
        init,
    } = parse_run(planner, run)?;
    let warmup = 200f64;
    let train_s = with_text(planner, tr, how, 0)?;
    let val_own = with_text(planner, va, how, 0)?;
    let val_sh = with_text(planner, va, how, 1)?;
    println!(
        "run {run}: lr {lr} warmup {warmup} text_layers {} causal {:?}",
        rcfg.text_layers, rcfg.causal
    );
    let varmap = VarMap::new();
    let rsmp = Rsmp::new(
        &rcfg,
        VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
    )?;
    initialise(&varmap, init, 1)?;
    println!("  weights: {init:?}");
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: 3e-4,
            weight_decay: 0.01,
            ..Default::default()
        },
    )?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let tt = std::time::Instant::now();
    for step in 1..=steps {
        opt.set_learning_rate(lr * (step as f64 / warmup.max(1.0)).min(1.0));
        let refs: Vec<&DecisionSample> = (0..16)
            .map(|_| &train_s[rng.gen_range(0..train_s.len())])
            .collect();
        let b = planner.batch(&refs)?;
        let t = clash_rsmp::sample::targets(&refs)?;
        let out = rsmp.forward(&b, &planner.dicts, true)?;
        let l = rsmp.losses(&out, &b, &t)?;
        opt.backward_step(&l.total)?;
        if step % (steps / 4).max(1) == 0 {
            let tr_acc = score(&rsmp, planner, &train_s[..train_s.len().min(300)])?;
            let own = score(&rsmp, planner, &val_own)?;
            let sh = score(&rsmp, planner, &val_sh)?;
            println!(
                "text {how:6} step {step:5}: train fused {:.3}; val fused {:.3} own / {:.3} shuffled, local {:.3} / {:.3}, w {:.3} ({:.0} s)",
                tr_acc.0, own.0, sh.0, own.1, sh.1, own.2,
                tt.elapsed().as_secs_f64()
            );
        }
    }
    Ok(())
}
