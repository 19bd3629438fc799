//! The CWP model: shapes, the neighbour attention mask and roll, checkpoints, training.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use clash_cwp::predictor::{save_checkpoint, CheckpointConfig};
use clash_cwp::train::{evaluate_loss, train, Sample, TrainConfig};
use clash_cwp::{Cwp, CwpConfig, LearnedWaypointPredictor};

fn small(layers: usize) -> CwpConfig {
    CwpConfig {
        depth_grid: 4,
        hidden: 32,
        heads: 4,
        layers,
        intermediate: 64,
        ..CwpConfig::tiny()
    }
}

fn fresh(cfg: CwpConfig) -> (VarMap, Cwp) {
    let vm = VarMap::new();
    let m = Cwp::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
    (vm, m)
}

fn input(cfg: &CwpConfig, seed: u32) -> Vec<f32> {
    (0..cfg.views * cfg.feature_len())
        .map(|k| (((k as u32).wrapping_mul(2654435761) ^ seed) % 1000) as f32 / 1000.0)
        .collect()
}

fn run(m: &Cwp, x: &[f32]) -> Vec<f32> {
    let c = m.config;
    let t =
        Tensor::from_vec(x.to_vec(), (1, c.views, c.feature_len()), &Device::Cpu).expect("tensor");
    m.forward(&t)
        .expect("forward")
        .flatten_all()
        .expect("flat")
        .to_vec1::<f32>()
        .expect("vec")
}

#[test]
fn output_is_a_120_by_12_heatmap() {
    let cfg = small(2);
    let (_, m) = fresh(cfg);
    let x = Tensor::zeros((3, 12, cfg.feature_len()), DType::F32, &Device::Cpu).expect("x");
    assert_eq!(m.forward(&x).expect("forward").dims(), &[3, 120, 12]);
}

/// With one layer, view v sees views v−1, v, v+1 only, and its bins are rolled so that view v's
/// ten angle bins are centred on 30·v°: changing view 3's input changes heatmap angles
/// 15..=44 (views 2–4) and nothing else; changing view 0 touches the wrapped range.
#[test]
fn attention_sees_neighbours_only_and_the_roll_centres_views() {
    let cfg = small(1);
    let (_, m) = fresh(cfg);
    let base = input(&cfg, 7);
    let y0 = run(&m, &base);
    let changed_angles = |view: usize| -> Vec<usize> {
        let mut x = base.clone();
        for f in &mut x[view * cfg.feature_len()..(view + 1) * cfg.feature_len()] {
            *f += 0.5;
        }
        let y = run(&m, &x);
        (0..120)
            .filter(|a| (0..12).any(|d| (y[a * 12 + d] - y0[a * 12 + d]).abs() > 1e-6))
            .collect()
    };
    assert_eq!(changed_angles(3), (15..45).collect::<Vec<_>>());
    let wrapped: Vec<usize> = (0..15).chain(105..120).collect();
    assert_eq!(changed_angles(0), wrapped);
}

#[test]
fn save_load_round_trip_gives_identical_logits() {
    let cfg = small(2);
    let (vm, m) = fresh(cfg);
    let dir = tempfile::tempdir().expect("tmp");
    let ck = CheckpointConfig {
        model: cfg,
        nms: Default::default(),
        training: None,
    };
    save_checkpoint(dir.path(), &vm, &ck).expect("save");
    let loaded = LearnedWaypointPredictor::load(dir.path()).expect("load");
    let x = input(&cfg, 3);
    // Loaded weights are plain tensors (inference path: fused kernels); the same weights as
    // plain tensors give identical logits, the variables equal ones to float rounding.
    let plain = clash_nn::plain_tensors(&vm).expect("plain tensors");
    let same = Cwp::new(
        cfg,
        VarBuilder::from_tensors(plain, DType::F32, &Device::Cpu),
    )
    .expect("model");
    assert_eq!(run(&same, &x), run(&loaded.model, &x));
    let worst = run(&m, &x)
        .iter()
        .zip(run(&loaded.model, &x))
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(worst < 1e-4, "{worst}");
}

#[test]
fn broken_checkpoints_are_rejected_naming_the_problem() {
    let cfg = small(2);
    let (vm, _) = fresh(cfg);
    let dir = tempfile::tempdir().expect("tmp");
    let ck = CheckpointConfig {
        model: cfg,
        nms: Default::default(),
        training: None,
    };
    save_checkpoint(dir.path(), &vm, &ck).expect("save");
    // A config that promises a bigger model than the weights: mis-shaped tensor.
    let big = CheckpointConfig {
        model: CwpConfig { hidden: 64, ..cfg },
        ..ck.clone()
    };
    std::fs::write(
        dir.path().join("config.json"),
        serde_json::to_string(&big).expect("json"),
    )
    .expect("write");
    let e = LearnedWaypointPredictor::load(dir.path())
        .err()
        .expect("shape mismatch")
        .to_string();
    assert!(
        e.contains("model.safetensors") && e.contains("shape"),
        "{e}"
    );
    // A config with more layers than the weights: missing tensor.
    let deep = CheckpointConfig {
        model: CwpConfig { layers: 3, ..cfg },
        ..ck.clone()
    };
    std::fs::write(
        dir.path().join("config.json"),
        serde_json::to_string(&deep).expect("json"),
    )
    .expect("write");
    let e = LearnedWaypointPredictor::load(dir.path())
        .err()
        .expect("missing tensor")
        .to_string();
    assert!(e.contains("layers.2"), "{e}");
    // A truncated weights file.
    std::fs::write(
        dir.path().join("config.json"),
        serde_json::to_string(&ck).expect("json"),
    )
    .expect("write");
    let w = dir.path().join("model.safetensors");
    let bytes = std::fs::read(&w).expect("read");
    std::fs::write(&w, &bytes[..bytes.len() / 2]).expect("write");
    let e = LearnedWaypointPredictor::load(dir.path())
        .err()
        .expect("truncated")
        .to_string();
    assert!(e.contains("model.safetensors"), "{e}");
    // No checkpoint at all.
    let e = LearnedWaypointPredictor::load(&dir.path().join("nope"))
        .err()
        .expect("missing")
        .to_string();
    assert!(e.contains("config.json"), "{e}");
}

#[test]
fn training_lowers_the_loss_on_a_learnable_problem() {
    // Target: a peak at the angle of the view whose input is brightest.
    let cfg = small(2);
    let samples: Vec<Sample> = (0..48)
        .map(|k| {
            let v = k % 12;
            let mut features = vec![0.1f32; cfg.views * cfg.feature_len()];
            for f in &mut features[v * cfg.feature_len()..(v + 1) * cfg.feature_len()] {
                *f = 0.9;
            }
            let mut target = vec![0.0f32; 120 * 12];
            target[(10 * v) * 12 + 4] = 1.0;
            Sample { features, target }
        })
        .collect();
    let (_, untrained) = fresh(cfg);
    let before = evaluate_loss(&untrained, &samples).expect("loss");
    let tc = TrainConfig {
        steps: 150,
        batch: 16,
        lr: 3e-3,
        ..Default::default()
    };
    let (_, model) = train(cfg, &tc, &samples, &mut |_, _| {}).expect("train");
    let after = evaluate_loss(&model, &samples).expect("loss");
    assert!(after < before * 0.5, "loss {before:.3} → {after:.3}");
}
