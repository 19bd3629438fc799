//! Diagnostic for the gap between the trainer's per-round validation and `clash eval` on the
//! same checkpoint: the trainer scores the network it is training, whose weights are
//! `VarMap` variables (every op records a gradient, so the layers take their differentiable
//! paths), while the eval loads plain tensors (fused layer norm and softmax, the few-rows
//! linear kernel). Scores the same weights both ways with the trainer's validation.
//!
//! `cargo run --release -p clash-train --example val_paths -- DATA [N] [CHECKPOINT]`
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use clash_core::SensorConfig;
use clash_data::Dataset;
use clash_rsmp::{Planner, PlannerFiles, Rsmp};
use clash_train::rollouts::val_success;
use clash_world::SceneLibrary;
use std::path::PathBuf;
use std::sync::Arc;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let data = PathBuf::from(a.get(1).ok_or_else(|| anyhow::anyhow!("DATA"))?);
    let n: usize = a.get(2).map_or(Ok(200), |s| s.parse())?;
    let ckpt = a
        .get(3)
        .map(PathBuf::from)
        .unwrap_or_else(clash_agent::default_rsmp_checkpoint);
    let val = Dataset::new(&data).split("val_unseen")?.episodes;
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));
    let plain = Arc::new(Planner::load(&ckpt)?);
    let mut tracked = Planner::load(&ckpt)?;
    let varmap = VarMap::new();
    tracked.rsmp = Rsmp::new(
        &tracked.config.rsmp,
        VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
    )?;
    varmap.clone().load(ckpt.join(PlannerFiles::RSMP))?;
    let tracked = Arc::new(tracked);
    for (name, p) in [
        ("plain tensors (as clash eval)", &plain),
        ("VarMap (as the trainer)", &tracked),
    ] {
        let v = val_success(p, &lib, SensorConfig::default(), &val, n, 3.0)?;
        println!(
            "{name}: SR {:.3}, node OSR {:.3}, NE {:.3} m ({} episodes)",
            v.sr, v.osr_nodes, v.ne, v.episodes
        );
    }
    Ok(())
}
