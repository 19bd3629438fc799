//! Time training steps of the tiny config (forward + backward + AdamW) at batch 32, with
//! typical decision-step sizes: `cargo run --release -p clash-rsmp --example train_step`
//! (`BASE=1`: DUET's sizes; `BATCH`, `STEPS`, `TEXTLEN`, `NODES` set the shapes).
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use clash_rsmp::sample::{collate, heading_weights, CandSlot, NodeSlot};
use clash_rsmp::{DecisionSample, Dictionaries, Rsmp, RsmpConfig, TextStates};
use std::sync::Arc;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let mut cfg = RsmpConfig::tiny(80, 384);
    if std::env::var("BASE").is_ok() {
        // DUET's sizes on the tiny planner's features (`clash bench train --size base`).
        cfg = cfg.with_base_sizes();
    }
    if std::env::var("NOCAUSAL").is_ok() {
        cfg.causal = clash_rsmp::CausalConfig::all(false);
    }
    if std::env::var("NOLOCAL").is_ok() {
        cfg.local_branch = false;
    }
    let train = std::env::var("EVALMODE").is_err();
    let vm = VarMap::new();
    let m = Rsmp::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))?;
    let d = Dictionaries::zeros(&cfg, &Device::Cpu)?;
    let env = |k: &str, d: usize| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let (text_len, n_nodes) = (env("TEXTLEN", 40), env("NODES", 15));
    let mk = |k: usize| {
        let nodes: Vec<NodeSlot> = (0..n_nodes)
            .map(|i| NodeSlot {
                feature: vec![0.1 * k as f32; 80],
                ghost: i > 3,
                step: 0,
                pos: [0.1; 7],
            })
            .collect();
        DecisionSample {
            text: Arc::new(TextStates {
                data: vec![0.01; text_len * 384],
                len: text_len,
                dim: 384,
            }),
            views: vec![0.2; 12 * 80],
            cands: (0..8)
                .map(|c| CandSlot {
                    interp: heading_weights(c as f64, 12),
                    pos: [0.1, 0.2, 0.3, 0.1, 0.9, 0.0, 1.0, 0.2, 0.3, 0.1],
                    node: Some(4 + c),
                    back: false,
                })
                .collect(),
            nodes,
            pair_dist: vec![0.1; (n_nodes + 1) * (n_nodes + 1)],
            slot_ids: (0..n_nodes + 1)
                .map(|i| clash_rsmp::PlanSlot::Visited(i.to_string()))
                .collect(),
            start_pos: [0.0; 7],
            label: Some(5),
            weight: 1.0,
        }
    };
    let batch = env("BATCH", 16);
    let samples: Vec<DecisionSample> = (0..batch).map(mk).collect();
    let refs: Vec<&DecisionSample> = samples.iter().collect();
    let mut opt = AdamW::new(vm.all_vars(), ParamsAdamW::default())?;
    let labels = Tensor::from_vec(vec![5u32; batch], batch, &Device::Cpu)?;
    for i in 0..env("STEPS", 6) {
        let t = Instant::now();
        let b = collate(&refs, 12, 80, 384)?;
        let t1 = t.elapsed();
        let out = m.forward(&b, &d, train)?;
        let t2 = t.elapsed();
        let loss = candle_nn::loss::cross_entropy(&out.fused, &labels)?;
        let grads = loss.backward()?;
        let t3 = t.elapsed();
        opt.step(&grads)?;
        println!(
            "{i}: collate {:?} forward {:?} backward {:?} total {:?}",
            t1,
            t2 - t1,
            t3 - t2,
            t.elapsed()
        );
    }
    Ok(())
}
