//! Stage 2 of RSMP training: the view CNN, trained on renders of the train scenes with the
//! room type and object categories each view shows (paper Sec. RSMP b, the built-in
//! default's `F_V`).

use super::labels::{view_labels, ROOM_CLASSES};
use super::RsmpTrainConfig;
use crate::scenes::scene_names;
use crate::{Progress, TrainError};
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use clash_core::{ActionConfig, SensorConfig};
use clash_rsmp::checkpoint::PlannerFiles;
use clash_rsmp::visual::{bce_with_logits, downsample_rgb, ViewCnn, VisualConfig};
use clash_world::{SceneLibrary, WorldEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::path::Path;
use std::sync::Arc;

/// One rendered view: CNN input pixels, category labels, room class, pooled depth.
type ViewRow = (Vec<f32>, Vec<f32>, usize, Vec<f32>);

/// View features and room labels of the CNN's training renders, kept for the dictionaries.
pub type ViewsForDicts = (Vec<f32>, Vec<usize>);

/// Render `n` random panoramas of `names` with their labels.
fn render(
    lib: &Arc<SceneLibrary>,
    (sensors, visual, colours): (SensorConfig, VisualConfig, bool),
    names: &[String],
    n: usize,
    seed: u64,
    what: &str,
    progress: &dyn Progress,
) -> Result<Vec<ViewRow>, TrainError> {
    progress.begin(what, n);
    let out: Vec<Result<Vec<ViewRow>, TrainError>> = (0..n)
        .into_par_iter()
        .map(|k| {
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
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
                    return Err(TrainError::NoRgbd {
                        scene: name.clone(),
                    });
                };
                let (room, cats) = view_labels(
                    &world.scene,
                    &pose,
                    v.heading_rad,
                    sensors.hfov_deg,
                    d,
                    colours,
                );
                rows.push((
                    downsample_rgb(rgb, visual.input_px)?,
                    cats,
                    room,
                    depth[i * g2..(i + 1) * g2].to_vec(),
                ));
            }
            progress.advance(1);
            Ok(rows)
        })
        .collect();
    progress.end();
    Ok(out
        .into_iter()
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .flatten()
        .collect())
}

/// Recall and precision of the present labels among `labels`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub recall: f64,
    pub precision: f64,
}

/// Micro-averaged recall and precision of the 1s of `truth` over the columns `labels`
/// (0 when there is nothing to count).
pub fn detection_scores(
    pred: &[Vec<f32>],
    truth: &[Vec<f32>],
    labels: std::ops::Range<usize>,
) -> Detection {
    let (mut tp, mut fp, mut fneg) = (0usize, 0usize, 0usize);
    for (p, t) in pred.iter().zip(truth) {
        for k in labels.clone() {
            match (p.get(k) > Some(&0.5), t.get(k) > Some(&0.5)) {
                (true, true) => tp += 1,
                (true, false) => fp += 1,
                (false, true) => fneg += 1,
                (false, false) => {}
            }
        }
    }
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    Detection {
        recall: ratio(tp, tp + fneg),
        precision: ratio(tp, tp + fp),
    }
}

/// Train the view CNN, write `OUT/cnn.safetensors`, report its held-out accuracy, and return
/// it with the raw view features of its training renders (for the visual dictionaries).
pub fn train_cnn(
    cfg: &RsmpTrainConfig,
    data: &Path,
    out: &Path,
    lib: &Arc<SceneLibrary>,
    visual: VisualConfig,
    progress: &dyn Progress,
) -> Result<(ViewCnn, ViewsForDicts), TrainError> {
    let scenes = scene_names(data, "train-")?;
    let val_scenes = scene_names(data, "val_unseen-")?;
    // The patch CNN learns from the training rollouts' renders (what it sees there); the
    // shipped recipe rendered at the eval's size.
    let sensors = if cfg.view_cnn.renders_like_training() {
        super::training_sensors(cfg)
    } else {
        SensorConfig::default()
    };
    let t_render = std::time::Instant::now();
    let how = (sensors, visual, cfg.view_cnn.colour_labels());
    let train_rows = render(
        lib,
        how,
        &scenes,
        cfg.cnn_panoramas,
        cfg.seed,
        "cnn renders",
        progress,
    )?;
    let val_rows = render(
        lib,
        how,
        &val_scenes,
        (cfg.cnn_panoramas / 10).max(20),
        cfg.seed ^ 0xBEEF,
        "cnn val",
        progress,
    )?;
    let render_s = t_render.elapsed().as_secs_f64();
    let varmap = VarMap::new();
    let cnn = ViewCnn::new(
        visual,
        VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
    )?;
    let t_train = std::time::Instant::now();
    fit(&cnn, &varmap, &train_rows, cfg, visual, progress)?;
    let held_out = held_out_scores(&cnn, &train_rows, &val_rows, visual)?;
    progress.report(&format!(
        "view cnn: {} train views at {} px rendered in {render_s:.0} s, {} steps of 128 in {:.0} s; {held_out}",
        train_rows.len(),
        visual.input_px,
        cfg.cnn_steps,
        t_train.elapsed().as_secs_f64(),
    ));
    varmap.save(out.join(PlannerFiles::CNN))?;
    // Raw view features of the training renders, for the visual dictionaries.
    let mut feats = Vec::new();
    let mut rooms = Vec::new();
    for chunk in train_rows.chunks(256) {
        let rows: Vec<_> = chunk.iter().collect();
        let (x, _, _) = tensors(&rows, visual)?;
        let f = cnn.forward(&x)?.to_vec2::<f32>()?;
        for (r, f) in chunk.iter().zip(f) {
            feats.extend(f);
            feats.extend(&r.3);
            rooms.push(r.2);
        }
    }
    Ok((cnn, (feats, rooms)))
}

/// A batch of rendered views: images, object labels, room labels.
fn tensors(
    rows: &[&ViewRow],
    visual: VisualConfig,
) -> Result<(Tensor, Tensor, Tensor), TrainError> {
    let dev = Device::Cpu;
    let n = rows.len();
    let x: Vec<f32> = rows.iter().flat_map(|r| r.0.iter().copied()).collect();
    let c: Vec<f32> = rows.iter().flat_map(|r| r.1.iter().copied()).collect();
    let room: Vec<u32> = rows.iter().map(|r| r.2 as u32).collect();
    Ok((
        Tensor::from_vec(x, (n, 3, visual.input_px, visual.input_px), &dev)?,
        Tensor::from_vec(c, (n, visual.categories), &dev)?,
        Tensor::from_vec(room, n, &dev)?,
    ))
}

/// `cfg.cnn_steps` AdamW steps on batches of 128 views drawn from `rows`: room cross-entropy
/// plus the scaled object BCE.
fn fit(
    cnn: &ViewCnn,
    varmap: &VarMap,
    rows: &[ViewRow],
    cfg: &RsmpTrainConfig,
    visual: VisualConfig,
    progress: &dyn Progress,
) -> Result<(), TrainError> {
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: 2e-3,
            weight_decay: 1e-4,
            ..Default::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xC11);
    progress.begin("view cnn", cfg.cnn_steps);
    let mut ema: Option<f32> = None;
    for step in 0..cfg.cnn_steps {
        let batch: Vec<_> = (0..128)
            .map(|_| &rows[rng.gen_range(0..rows.len())])
            .collect();
        let (x, c, room) = tensors(&batch, visual)?;
        let f = cnn.forward(&x)?;
        let (rl, cl) = cnn.heads(&f)?;
        let loss = (candle_nn::loss::cross_entropy(&rl, &room)?
            + (bce_with_logits(&cl, &c)? * cfg.view_cnn.object_loss_scale())?)?;
        opt.backward_step(&loss)?;
        let l = loss.to_scalar::<f32>()?;
        let e = ema.map_or(l, |e| 0.98 * e + 0.02 * l);
        ema = Some(e);
        progress.advance(1);
        if step % 10 == 0 {
            progress.status(&format!("loss {e:.3}"));
        }
    }
    progress.end();
    Ok(())
}

/// Held-out room accuracy on the val_unseen renders against the majority class of the train
/// renders, and object detection (category; category and colour), as the report line says.
fn held_out_scores(
    cnn: &ViewCnn,
    train_rows: &[ViewRow],
    val_rows: &[ViewRow],
    visual: VisualConfig,
) -> Result<String, TrainError> {
    let rows: Vec<_> = val_rows.iter().collect();
    let (x, c, room) = tensors(&rows, visual)?;
    let (rl, cl) = cnn.heads(&cnn.forward(&x)?)?;
    let pred = rl.argmax(1)?.to_vec1::<u32>()?;
    let truth = room.to_vec1::<u32>()?;
    let acc =
        pred.iter().zip(&truth).filter(|(p, t)| p == t).count() as f64 / truth.len().max(1) as f64;
    let mut counts = [0usize; ROOM_CLASSES];
    for r in train_rows {
        counts[r.2] += 1;
    }
    let major = counts
        .iter()
        .enumerate()
        .max_by_key(|c| c.1)
        .map(|c| c.0)
        .unwrap_or(0) as u32;
    let base = truth.iter().filter(|&&t| t == major).count() as f64 / truth.len().max(1) as f64;
    let pred = cl.ge(0.0)?.to_dtype(DType::F32)?.to_vec2::<f32>()?;
    let truth = c.to_vec2::<f32>()?;
    let ncat = clash_world::scene::Category::ALL.len();
    let cats = detection_scores(&pred, &truth, 0..ncat);
    let pairs = detection_scores(&pred, &truth, ncat..visual.categories);
    Ok(format!(
        "val_unseen room accuracy {acc:.3} (majority class {base:.3}); objects in view: category recall {:.3} precision {:.3}, category+colour recall {:.3} precision {:.3}",
        cats.recall, cats.precision, pairs.recall, pairs.precision
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detection_scores_count_present_labels_only() {
        let truth = vec![vec![1.0, 0.0, 1.0], vec![0.0, 0.0, 1.0]];
        let pred = vec![vec![1.0, 1.0, 0.0], vec![0.0, 0.0, 1.0]];
        // Columns 0..3: tp 2 (0 of row 0, 2 of row 1), fp 1, fn 1.
        let d = detection_scores(&pred, &truth, 0..3);
        assert_eq!((d.recall, d.precision), (2.0 / 3.0, 2.0 / 3.0));
        // All-absent predictions recall nothing, however accurate they look.
        let none = vec![vec![0.0; 3]; 2];
        assert_eq!(detection_scores(&none, &truth, 0..3).recall, 0.0);
        assert_eq!(detection_scores(&pred, &truth, 1..2).recall, 0.0);
    }
}
