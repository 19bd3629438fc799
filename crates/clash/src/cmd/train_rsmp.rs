//! `clash train rsmp`: the small planner on the built-in world, in stages that each leave a
//! file in the output folder (a re-run skips the stages whose files exist):
//!
//! 1. `text/` — the pretrained text encoder pruned to the data's word pieces, in f16;
//! 2. `cnn.safetensors` — the view CNN, trained on renders of the train scenes with the free
//!    room-type and object labels;
//! 3. `dictionaries.safetensors` — the confounder dictionaries (keyword embeddings, room-type
//!    prototypes, K-means with 24 clusters over token, view and node features);
//! 4. `rsmp.safetensors` — imitation learning with DAgger: round 0 follows the teacher, later
//!    rounds follow it with probability `--sample-ratio` (CLASH: 0.75) and RSMP's argmax
//!    otherwise; every round's decision steps join one buffer that AdamW samples from.
//!    Checkpoints every `--checkpoint-every` steps (`state.json` holds the step); a resumed
//!    run reloads the weights and recollects the buffer (round 0 with the teacher, later
//!    rounds with the resumed weights), and AdamW's moments start again from zero.

use crate::dataset::ensure_builtin;
use crate::progress::bar;
use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use clash_agent::hierarchical::HierarchicalAgent;
use clash_agent::rsmp::{Collected, RsmpMode, RsmpPolicy};
use clash_agent::Agent;
use clash_core::{ActionConfig, Environment, Episode, SensorConfig};
use clash_data::Dataset;
use clash_rsmp::checkpoint::{
    load_module, save_dictionaries, write_config, PlannerConfig, PlannerFiles, FORMAT_VERSION,
};
use clash_rsmp::dict::{class_means, kmeans, KEYWORDS};
use clash_rsmp::text::{default_pretrained_dir, export_pruned, TextEncoder, PRETRAINED_HELP};
use clash_rsmp::visual::{
    bce_with_logits, downsample_rgb, view_labels, ViewCnn, VisualConfig, CNN_PX,
};
use clash_rsmp::{DecisionSample, Dictionaries, Planner, Rsmp, RsmpConfig};
use clash_world::{SceneLibrary, WorldEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

#[derive(clap::Args, Clone)]
pub struct RsmpArgs {
    /// Dataset directory; the built-in default when left out.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Checkpoint folder to write.
    #[arg(long, default_value = "models/rsmp-tiny")]
    out: PathBuf,
    /// Folder of the pretrained text encoder (model.safetensors, tokenizer.json, config.json);
    /// default $CLASH_MINILM_DIR.
    #[arg(long)]
    text_encoder: Option<PathBuf>,
    /// Extra R2R-CE split files whose instructions the pruned vocabulary must cover.
    #[arg(long)]
    vocab_from: Vec<PathBuf>,
    /// Panoramas rendered for the view CNN (12 views each).
    #[arg(long, default_value_t = 1500)]
    cnn_panoramas: usize,
    #[arg(long, default_value_t = 800)]
    cnn_steps: usize,
    /// Train episodes rolled out per DAgger round.
    #[arg(long, default_value_t = 1000)]
    episodes_per_round: usize,
    /// DAgger rounds (round 0 is the teacher alone).
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Optimiser steps after each round's collection.
    #[arg(long, default_value_t = 1300)]
    steps_per_round: usize,
    #[arg(long, default_value_t = 16)]
    batch: usize,
    #[arg(long, default_value_t = 5e-4)]
    lr: f64,
    /// Probability of following the teacher in rounds ≥ 1 (CLASH: 0.75).
    #[arg(long, default_value_t = 0.75)]
    sample_ratio: f64,
    /// The teacher stops within this geodesic distance of the goal.
    #[arg(long, default_value_t = 3.0)]
    success_distance: f64,
    /// val_unseen episodes for the periodic success rate.
    #[arg(long, default_value_t = 60)]
    eval_episodes: usize,
    #[arg(long, default_value_t = 1300)]
    eval_every: usize,
    #[arg(long, default_value_t = 500)]
    checkpoint_every: usize,
    /// Train without the causal modules (ablation).
    #[arg(long)]
    no_causal: bool,
    /// Train without the local branch (ablation).
    #[arg(long)]
    no_local: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct TrainState {
    step: usize,
    history: Vec<serde_json::Value>,
}

fn command_line(a: &RsmpArgs) -> String {
    let mut s = format!(
        "clash train rsmp --out {} --cnn-panoramas {} --cnn-steps {} --episodes-per-round {} --rounds {} --steps-per-round {} --batch {} --lr {} --sample-ratio {} --seed {}",
        a.out.display(), a.cnn_panoramas, a.cnn_steps, a.episodes_per_round, a.rounds,
        a.steps_per_round, a.batch, a.lr, a.sample_ratio, a.seed
    );
    for v in &a.vocab_from {
        s.push_str(&format!(" --vocab-from {}", v.display()));
    }
    if a.no_causal {
        s.push_str(" --no-causal");
    }
    if a.no_local {
        s.push_str(" --no-local");
    }
    s
}

pub fn run(a: RsmpArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let ds = Dataset::new(&data);
    let train = ds.split("train")?.episodes;
    let val = ds.split("val_unseen")?.episodes;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));

    // 1. Text encoder.
    let text_dir = a.out.join(PlannerFiles::TEXT);
    if !text_dir.join("model.safetensors").is_file() {
        let src = a
            .text_encoder
            .clone()
            .or_else(default_pretrained_dir)
            .ok_or_else(|| {
                anyhow::anyhow!("no pretrained text encoder given; {PRETRAINED_HELP}")
            })?;
        let mut texts: Vec<String> = Vec::new();
        for split in ["train", "val_seen", "val_unseen", "test"] {
            if let Ok(s) = ds.split(split) {
                texts.extend(
                    s.episodes
                        .into_iter()
                        .map(|e| e.instruction.instruction_text),
                );
            }
        }
        for f in &a.vocab_from {
            let s = clash_data::r2r::read_split(f)?;
            texts.extend(
                s.episodes
                    .into_iter()
                    .map(|e| e.instruction.instruction_text),
            );
        }
        texts.extend(KEYWORDS.iter().map(|s| s.to_string()));
        let report = export_pruned(&src, &text_dir, texts.iter().map(String::as_str))?;
        println!(
            "text encoder: vocabulary {} → {} word pieces ({} texts), {:.1} MB in f16",
            report.vocab_before,
            report.vocab_after,
            report.texts,
            report.bytes as f64 / 1e6
        );
    }
    let text = TextEncoder::load(&text_dir, 80)?;

    // 2. View CNN (+ the room-type prototypes and a sample of view features for the
    // dictionaries, which need the trained CNN).
    let visual = VisualConfig::default();
    let cnn_path = a.out.join(PlannerFiles::CNN);
    let (cnn, views_for_dicts) = if cnn_path.is_file() && a.out.join(PlannerFiles::DICTS).is_file()
    {
        (load_module(&cnn_path, |vb| ViewCnn::new(visual, vb))?, None)
    } else {
        let (cnn, feats) = train_cnn(&a, &data, &lib, visual)?;
        (cnn, Some(feats))
    };

    let mut cfg = RsmpConfig::tiny(visual.view_dim(), text.hidden());
    if a.no_causal {
        cfg.causal = clash_rsmp::CausalConfig::all(false);
    }
    if a.no_local {
        cfg.local_branch = false;
    }
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let rsmp = Rsmp::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    let planner_cfg = PlannerConfig {
        format_version: FORMAT_VERSION,
        rsmp: cfg.clone(),
        visual,
        provenance: serde_json::json!({ "command": command_line(&a), "data": data.display().to_string() }),
    };
    let mut planner = Arc::new(Planner {
        config: planner_cfg.clone(),
        rsmp,
        cnn,
        dicts: Dictionaries::zeros(&cfg, &dev)?,
        text,
        dir: a.out.clone(),
    });

    // Resume.
    let state_path = a.out.join("state.json");
    let mut state: TrainState = match std::fs::read_to_string(&state_path) {
        Ok(s) => {
            serde_json::from_str(&s).with_context(|| format!("reading {}", state_path.display()))?
        }
        Err(_) => TrainState::default(),
    };
    let rsmp_path = a.out.join(PlannerFiles::RSMP);
    if state.step > 0 {
        let mut vm = varmap.clone();
        vm.load(&rsmp_path)
            .with_context(|| format!("resuming from {}", rsmp_path.display()))?;
        println!("resuming at step {}", state.step);
    }

    let sensors = SensorConfig::default();
    let mut buffer: Vec<DecisionSample> = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let mut order: Vec<usize> = (0..train.len()).collect();
    rand::seq::SliceRandom::shuffle(order.as_mut_slice(), &mut rng);
    let params = ParamsAdamW {
        lr: a.lr,
        weight_decay: 0.01,
        ..Default::default()
    };
    let mut opt = AdamW::new(varmap.all_vars(), params)?;
    let total_steps = a.rounds * a.steps_per_round;
    for round in 0..a.rounds {
        let done_before = round * a.steps_per_round;
        let round_end = done_before + a.steps_per_round;
        let eps: Vec<Episode> = (0..a.episodes_per_round)
            .map(|k| train[order[(round * a.episodes_per_round + k) % train.len()]].clone())
            .collect();
        let teacher_prob = if round == 0 { 1.0 } else { a.sample_ratio };
        let tc = std::time::Instant::now();
        let collected = rollouts(
            &planner,
            &lib,
            sensors,
            &eps,
            RsmpMode::Dagger { teacher_prob },
            a.success_distance,
            &format!("round {round}"),
        )?
        .samples;
        println!(
            "round {round}: {} decision steps from {} episodes (teacher p = {teacher_prob}) in {:.0} s",
            collected.len(),
            eps.len(),
            tc.elapsed().as_secs_f64()
        );
        buffer.extend(collected);
        if round == 0 {
            let dict_path = a.out.join(PlannerFiles::DICTS);
            let dicts = match &views_for_dicts {
                Some((feats, rooms)) => {
                    let d = build_dictionaries(&planner, &cfg, feats, rooms, &buffer, a.seed)?;
                    save_dictionaries(&dict_path, &d)?;
                    d
                }
                None => clash_rsmp::checkpoint::load_dictionaries(&dict_path, &cfg)?,
            };
            // Same network (its variables are shared), now with the dictionaries.
            planner = Arc::new(Planner {
                config: planner_cfg.clone(),
                rsmp: planner.rsmp.clone(),
                cnn: planner.cnn.clone(),
                dicts,
                text: TextEncoder::load(&text_dir, 80)?,
                dir: a.out.clone(),
            });
        }
        if state.step >= round_end {
            continue;
        }
        let pb = bar(round_end - state.step, &format!("train r{round}"));
        let tt = std::time::Instant::now();
        let steps_before = state.step;
        // Loss of the uniform choice among the selectable slots, for reference.
        let uniform = buffer
            .iter()
            .map(|s| (1 + s.nodes.iter().filter(|n| n.ghost).count()) as f64)
            .map(f64::ln)
            .sum::<f64>()
            / buffer.len().max(1) as f64;
        let mut ema: Option<f32> = None;
        while state.step < round_end {
            let idx: Vec<&DecisionSample> = (0..a.batch)
                .map(|_| &buffer[rng.gen_range(0..buffer.len())])
                .collect();
            let labels: Vec<u32> = idx.iter().map(|s| s.label.unwrap_or(0)).collect();
            let batch = planner.batch(&idx)?;
            let out = planner.rsmp.forward(&batch, &planner.dicts, true)?;
            let labels = Tensor::from_vec(labels, a.batch, &dev)?;
            let loss = clash_rsmp::model::cross_entropy(&out.fused, &labels)?;
            opt.backward_step(&loss)?;
            let l = loss.to_scalar::<f32>()?;
            let e = ema.map_or(l, |e| 0.98 * e + 0.02 * l);
            ema = Some(e);
            state.step += 1;
            pb.inc(1);
            if state.step.is_multiple_of(10) {
                pb.set_message(format!("loss {e:.3}"));
            }
            if state.step.is_multiple_of(250) {
                pb.suspend(|| {
                    tracing::info!("step {}: loss {e:.3} (uniform {uniform:.3})", state.step)
                });
            }
            if state.step.is_multiple_of(a.checkpoint_every) || state.step == total_steps {
                save(&a.out, &varmap, &planner_cfg, &state)?;
            }
            if state.step.is_multiple_of(a.eval_every) || state.step == total_steps {
                pb.suspend(|| -> Result<()> {
                    let sr = val_success(&planner, &lib, sensors, &val, a.eval_episodes, a.success_distance)?;
                    println!(
                        "step {}/{total_steps}: loss {e:.3}, val_unseen SR {sr:.3} ({} episodes), {:.0} s",
                        state.step,
                        a.eval_episodes.min(val.len()),
                        t0.elapsed().as_secs_f64()
                    );
                    state.history.push(serde_json::json!({"step": state.step, "loss": e, "val_unseen_sr": sr, "seconds": t0.elapsed().as_secs_f64()}));
                    Ok(())
                })?;
                save(&a.out, &varmap, &planner_cfg, &state)?;
            }
        }
        pb.finish_and_clear();
        println!(
            "round {round}: {} optimiser steps in {:.0} s (buffer {} steps)",
            state.step - steps_before,
            tt.elapsed().as_secs_f64(),
            buffer.len()
        );
    }
    let mut final_cfg = planner_cfg.clone();
    final_cfg.provenance["history"] = serde_json::to_value(&state.history)?;
    final_cfg.provenance["seconds"] = serde_json::json!(t0.elapsed().as_secs_f64());
    write_config(&a.out, &final_cfg)?;
    // The written checkpoint must load as the agent will load it.
    Planner::load(&a.out).with_context(|| format!("re-loading {}", a.out.display()))?;
    println!(
        "checkpoint written to {} ({:.0} s)",
        a.out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn save(out: &Path, varmap: &VarMap, cfg: &PlannerConfig, state: &TrainState) -> Result<()> {
    varmap.save(out.join(PlannerFiles::RSMP))?;
    write_config(out, cfg)?;
    std::fs::write(out.join("state.json"), serde_json::to_string_pretty(state)?)?;
    Ok(())
}

/// Roll out the hierarchical agent with RSMP (lidar waypoints, map controller, the eval
/// defaults) on `episodes` in parallel; returns what the policy collected: labelled decision
/// steps in DAgger mode, calibration records in calibration mode.
pub(crate) fn rollouts(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    episodes: &[Episode],
    mode: RsmpMode,
    success_distance: f64,
    what: &str,
) -> Result<Collected> {
    let sink = Arc::new(Mutex::new(Collected::default()));
    let pb = bar(episodes.len(), what);
    episodes.par_iter().try_for_each(|ep| -> Result<()> {
        let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
        let mut agent = make_rsmp_agent(planner, mode, success_distance, Some(sink.clone()))?;
        env.reset(ep)?;
        agent
            .run_episode(&mut env, ep, ep.episode_id)
            .with_context(|| format!("episode {}", ep.episode_id))?;
        pb.inc(1);
        Ok(())
    })?;
    pb.finish_and_clear();
    let mut c = sink
        .lock()
        .map_err(|_| anyhow::anyhow!("sample sink poisoned"))?;
    Ok(std::mem::take(&mut *c))
}

pub(crate) fn make_rsmp_agent(
    planner: &Arc<Planner>,
    mode: RsmpMode,
    success_distance: f64,
    sink: Option<Arc<Mutex<Collected>>>,
) -> Result<HierarchicalAgent> {
    let mut policy = RsmpPolicy::new(planner.clone(), mode, success_distance);
    // Training keeps whole decision steps; calibration only its small records.
    policy.keep_samples = sink.is_some() && matches!(mode, RsmpMode::Dagger { .. });
    policy.sink = sink;
    let controller = clash_control::make_controller("map")
        .ok_or_else(|| anyhow::anyhow!("no map controller"))?;
    Ok(HierarchicalAgent::new(
        "rsmp-train",
        clash_agent::make_predictor("lidar", None)?,
        Box::new(policy),
        controller,
    ))
}

/// Share of `n` val_unseen episodes whose greedy run ends within the success distance
/// (geodesic) — a progress signal; `clash eval --agent rsmp` gives the real measures.
fn val_success(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    val: &[Episode],
    n: usize,
    success_distance: f64,
) -> Result<f64> {
    let eps = &val[..n.min(val.len())];
    let ok: Vec<bool> = eps
        .par_iter()
        .map(|ep| -> Result<bool> {
            let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
            let mut agent = make_rsmp_agent(planner, RsmpMode::Greedy, success_distance, None)?;
            env.reset(ep)?;
            agent.run_episode(&mut env, ep, ep.episode_id)?;
            let goal = ep
                .goal_position()
                .ok_or_else(|| anyhow::anyhow!("episode {} has no goal", ep.episode_id))?;
            let d = env.geodesic_distance(env.pose().position, goal)?;
            Ok(d <= success_distance)
        })
        .collect::<Result<_>>()?;
    Ok(ok.iter().filter(|&&b| b).count() as f64 / eps.len().max(1) as f64)
}

/// One rendered view: CNN input pixels, category labels, room class, pooled depth.
type ViewRow = (Vec<f32>, Vec<f32>, usize, Vec<f32>);

/// View features and room labels of the CNN's training renders, kept for the dictionaries.
type ViewsForDicts = (Vec<f32>, Vec<usize>);

fn train_cnn(
    a: &RsmpArgs,
    data: &Path,
    lib: &Arc<SceneLibrary>,
    visual: VisualConfig,
) -> Result<(ViewCnn, ViewsForDicts)> {
    let scenes = super::train::scene_names(data, "train-")?;
    let val_scenes = super::train::scene_names(data, "val_unseen-")?;
    let sensors = SensorConfig::default();
    let render = |names: &[String], n: usize, seed: u64, what: &str| -> Result<Vec<ViewRow>> {
        let pb = bar(n, what);
        let out: Vec<Result<Vec<ViewRow>>> = (0..n)
            .into_par_iter()
            .map(|k| {
                let mut rng = ChaCha8Rng::seed_from_u64(
                    seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                );
                let name = &names[k % names.len()];
                let world = lib.get(name)?;
                let pose = world.random_free_pose(&mut rng, 0.05);
                let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
                env.place(name, pose)?;
                let pano = env.render_panorama()?;
                let depth = clash_cwp::features::depth_features(
                    &pano,
                    pano.views.len(),
                    visual.depth_grid,
                    visual.depth_max_m,
                )?;
                let g2 = visual.depth_grid * visual.depth_grid;
                let mut rows = Vec::new();
                for (i, v) in pano.views.iter().enumerate() {
                    let (Some(rgb), Some(d)) = (&v.rgb, &v.depth) else {
                        bail!("render without RGB-D")
                    };
                    let (room, cats) =
                        view_labels(&world.scene, &pose, v.heading_rad, sensors.hfov_deg, d);
                    rows.push((
                        downsample_rgb(rgb)?,
                        cats,
                        room,
                        depth[i * g2..(i + 1) * g2].to_vec(),
                    ));
                }
                pb.inc(1);
                Ok(rows)
            })
            .collect();
        pb.finish_and_clear();
        Ok(out
            .into_iter()
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .flatten()
            .collect())
    };
    let train_rows = render(&scenes, a.cnn_panoramas, a.seed, "cnn renders")?;
    let val_rows = render(
        &val_scenes,
        (a.cnn_panoramas / 10).max(20),
        a.seed ^ 0xBEEF,
        "cnn val",
    )?;
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let cnn = ViewCnn::new(visual, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: 2e-3,
            weight_decay: 1e-4,
            ..Default::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed ^ 0xC11);
    let ncat = visual.categories;
    let tensors = |rows: &[&ViewRow]| -> Result<(Tensor, Tensor, Tensor)> {
        let n = rows.len();
        let x: Vec<f32> = rows.iter().flat_map(|r| r.0.iter().copied()).collect();
        let c: Vec<f32> = rows.iter().flat_map(|r| r.1.iter().copied()).collect();
        let room: Vec<u32> = rows.iter().map(|r| r.2 as u32).collect();
        Ok((
            Tensor::from_vec(x, (n, 3, CNN_PX, CNN_PX), &dev)?,
            Tensor::from_vec(c, (n, ncat), &dev)?,
            Tensor::from_vec(room, n, &dev)?,
        ))
    };
    let pb = bar(a.cnn_steps, "view cnn");
    let mut ema: Option<f32> = None;
    for step in 0..a.cnn_steps {
        let rows: Vec<_> = (0..128)
            .map(|_| &train_rows[rng.gen_range(0..train_rows.len())])
            .collect();
        let (x, c, room) = tensors(&rows)?;
        let f = cnn.forward(&x)?;
        let (rl, cl) = cnn.heads(&f)?;
        let loss =
            (candle_nn::loss::cross_entropy(&rl, &room)? + (bce_with_logits(&cl, &c)? * 4.0)?)?;
        opt.backward_step(&loss)?;
        let l = loss.to_scalar::<f32>()?;
        let e = ema.map_or(l, |e| 0.98 * e + 0.02 * l);
        ema = Some(e);
        pb.inc(1);
        if step % 10 == 0 {
            pb.set_message(format!("loss {e:.3}"));
        }
    }
    pb.finish_and_clear();
    // Held-out accuracy on val_unseen renders, against the majority-class baseline.
    let rows: Vec<_> = val_rows.iter().collect();
    let (x, c, room) = tensors(&rows)?;
    let (rl, cl) = cnn.heads(&cnn.forward(&x)?)?;
    let pred = rl.argmax(1)?.to_vec1::<u32>()?;
    let truth = room.to_vec1::<u32>()?;
    let acc =
        pred.iter().zip(&truth).filter(|(p, t)| p == t).count() as f64 / truth.len().max(1) as f64;
    let mut counts = [0usize; clash_rsmp::visual::ROOM_CLASSES];
    for r in &train_rows {
        counts[r.2] += 1;
    }
    let major = counts
        .iter()
        .enumerate()
        .max_by_key(|c| c.1)
        .map(|c| c.0)
        .unwrap_or(0) as u32;
    let base = truth.iter().filter(|&&t| t == major).count() as f64 / truth.len().max(1) as f64;
    let cat_pred = cl.ge(0.0)?.to_dtype(DType::F32)?;
    let cat_acc = cat_pred
        .eq(&c)?
        .to_dtype(DType::F32)?
        .mean_all()?
        .to_scalar::<f32>()?;
    let cat_base = c
        .eq(0.0)?
        .to_dtype(DType::F32)?
        .mean_all()?
        .to_scalar::<f32>()?;
    println!(
        "view cnn: {} train views; val_unseen room accuracy {acc:.3} (majority class {base:.3}), category accuracy {cat_acc:.3} (all-absent {cat_base:.3})",
        train_rows.len()
    );
    varmap.save(a.out.join(PlannerFiles::CNN))?;
    // Raw view features of the training renders, for the visual dictionaries.
    let mut feats = Vec::new();
    let mut rooms = Vec::new();
    for chunk in train_rows.chunks(256) {
        let rows: Vec<_> = chunk.iter().collect();
        let (x, _, _) = tensors(&rows)?;
        let f = cnn.forward(&x)?.to_vec2::<f32>()?;
        for (r, f) in chunk.iter().zip(f) {
            feats.extend(f);
            feats.extend(&r.3);
            rooms.push(r.2);
        }
    }
    Ok((cnn, (feats, rooms)))
}

fn build_dictionaries(
    planner: &Planner,
    cfg: &RsmpConfig,
    view_feats: &[f32],
    rooms: &[usize],
    buffer: &[DecisionSample],
    seed: u64,
) -> Result<Dictionaries> {
    let dev = Device::Cpu;
    let k = cfg.causal.frontdoor_clusters;
    let vd = cfg.view_dim;
    let td = cfg.text_dim;
    let text_bd = planner.text.embed_mean(KEYWORDS)?;
    let vis_bd = class_means(view_feats, vd, rooms, clash_rsmp::visual::ROOM_CLASSES);
    // Subsample rows so K-means stays quick.
    let sub = |data: &[f32], dim: usize, max_rows: usize| -> Vec<f32> {
        let n = data.len() / dim;
        let stride = n.div_ceil(max_rows).max(1);
        (0..n)
            .step_by(stride)
            .flat_map(|i| data[i * dim..(i + 1) * dim].iter().copied())
            .collect()
    };
    let mut tokens = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for s in buffer {
        if seen.insert(Arc::as_ptr(&s.text) as usize) {
            tokens.extend_from_slice(&s.text.data);
        }
    }
    let nodes: Vec<f32> = buffer
        .iter()
        .step_by(3)
        .flat_map(|s| s.nodes.iter().flat_map(|n| n.feature.iter().copied()))
        .collect();
    let text_fd = kmeans(&sub(&tokens, td, 20000), td, k, 30, seed);
    let view_fd = kmeans(&sub(view_feats, vd, 20000), vd, k, 30, seed ^ 1);
    let node_fd = kmeans(&sub(&nodes, vd, 20000), vd, k, 30, seed ^ 2);
    if tokens.is_empty() || nodes.is_empty() {
        bail!("no decision steps were collected to build the dictionaries from");
    }
    let d = Dictionaries {
        text_backdoor: text_bd,
        visual_backdoor: Tensor::from_vec(vis_bd, (clash_rsmp::visual::ROOM_CLASSES, vd), &dev)?,
        text_frontdoor: Tensor::from_vec(text_fd, (k, td), &dev)?,
        view_frontdoor: Tensor::from_vec(view_fd, (k, vd), &dev)?,
        node_frontdoor: Tensor::from_vec(node_fd, (k, vd), &dev)?,
    };
    d.check(cfg).map_err(anyhow::Error::msg)?;
    Ok(d)
}
