//! `clash bench rsmp`: how long RSMP takes per decision step on this CPU.

use super::bench::percentile;
use anyhow::Result;
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use clash_rsmp::sample::{collate, heading_weights, CandSlot, NodeSlot};
use clash_rsmp::{DecisionSample, Dictionaries, Rsmp, RsmpConfig, TextStates};
use rand::{Rng, SeedableRng};
use std::sync::Arc;
use std::time::Instant;

/// Typical sizes of a decision step on R2R-CE-like episodes: 60 tokens, 8 candidates, a map
/// of 6 visited nodes and 20 ghosts.
const TOKENS: usize = 60;
const CANDS: usize = 8;
const VISITED: usize = 6;
const GHOSTS: usize = 20;

fn synthetic(cfg: &RsmpConfig, seed: u64) -> DecisionSample {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.gen_range(-1.0f32..1.0)).collect() };
    let nodes: Vec<NodeSlot> = (0..VISITED + GHOSTS)
        .map(|i| NodeSlot {
            feature: v(cfg.view_dim),
            ghost: i >= VISITED,
            step: if i < VISITED { i as u32 + 1 } else { 0 },
            pos: [0.1, 0.9, 0.0, 1.0, 0.2, 0.3, 0.1],
        })
        .collect();
    let n = nodes.len() + 1;
    DecisionSample {
        text: Arc::new(TextStates {
            data: v(TOKENS * cfg.text_dim),
            len: TOKENS,
            dim: cfg.text_dim,
        }),
        views: v(cfg.views * cfg.view_dim),
        cands: (0..CANDS)
            .map(|c| CandSlot {
                interp: heading_weights(c as f64 * 0.8, cfg.views),
                pos: [0.5, 0.5, 0.6, 0.1, 0.9, 0.0, 1.0, 0.2, 0.3, 0.1],
                node: Some(VISITED + c),
                back: false,
            })
            .collect(),
        nodes,
        pair_dist: vec![0.3; n * n],
        slot_ids: (0..n).map(|i| i.to_string()).collect(),
        start_pos: [0.0, 1.0, 0.0, 1.0, 0.1, 0.1, 0.2],
        label: None,
        weight: 1.0,
    }
}

pub(crate) fn time_ms(iters: usize, mut f: impl FnMut() -> Result<()>) -> Result<(f64, f64)> {
    f()?;
    let mut t = Vec::with_capacity(iters);
    for _ in 0..iters {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    Ok((percentile(&t, 0.5), percentile(&t, 0.99)))
}

struct Row {
    what: String,
    params: usize,
    median_ms: f64,
    p99_ms: f64,
}

pub fn run(iters: usize, json: bool) -> Result<()> {
    let mut rows = Vec::new();
    // CLIP-H/14 features (1024-d, as CLASH) + 4×4 depth for `base`; the shipped CNN for `tiny`.
    for (name, cfg) in [
        ("tiny", RsmpConfig::tiny(80, 384)),
        ("base", RsmpConfig::base(1024 + 16)),
    ] {
        let vm = VarMap::new();
        let model = Rsmp::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))?;
        let dicts = Dictionaries::zeros(&cfg, &Device::Cpu)?;
        let params: usize = vm.all_vars().iter().map(|v| v.elem_count()).sum();
        let s = synthetic(&cfg, 1);
        let (median_ms, p99_ms) = time_ms(iters, || {
            let b = collate(&[&s], cfg.views, cfg.view_dim, cfg.text_dim)?;
            let out = model.forward(&b, &dicts, false)?;
            let _p: Vec<f32> = candle_nn::ops::softmax_last_dim(&out.fused)?
                .flatten_all()?
                .to_vec1()?;
            Ok(())
        })?;
        rows.push(Row {
            what: format!(
                "RSMP forward, {name} (hidden {}, random weights)",
                cfg.hidden
            ),
            params,
            median_ms,
            p99_ms,
        });
    }
    // The shipped planner: view features of a rendered panorama, and an instruction.
    let dir = clash_agent::default_rsmp_checkpoint();
    match clash_agent::load_planner(&dir) {
        Ok(planner) => {
            let scene = clash_world::house::generate_house(
                "bench-000",
                7,
                &clash_world::house::HouseConfig::default(),
            );
            let name = scene.name.clone();
            let lib = Arc::new(clash_world::SceneLibrary::from_scenes(
                vec![scene],
                Default::default(),
            ));
            let world = lib.get(&name)?;
            let c = world.scene.rooms[0].rect.center();
            let mut env =
                clash_world::WorldEnv::new(lib.clone(), Default::default(), Default::default());
            env.place(
                &name,
                clash_core::Pose::new(clash_core::Vec3::new(c[0], 0.0, c[1]), 0.0),
            )?;
            let pano = env.render_panorama()?;
            let (median_ms, p99_ms) = time_ms(iters, || {
                planner.view_features(&pano)?;
                Ok(())
            })?;
            rows.push(Row {
                what: "view CNN + depth pooling, 12 views (shipped)".into(),
                params: 0,
                median_ms,
                p99_ms,
            });
            let cfg = planner.config.rsmp.clone();
            let s = synthetic(&cfg, 2);
            let (median_ms, p99_ms) = time_ms(iters, || {
                planner.probabilities(&s)?;
                Ok(())
            })?;
            rows.push(Row {
                what: "RSMP forward, shipped checkpoint".into(),
                params: 0,
                median_ms,
                p99_ms,
            });
            let text = "Walk out of the bedroom, turn left into the hallway and stop next to the red sofa in the living room.";
            let (median_ms, p99_ms) = time_ms(iters.min(30), || {
                planner.encode_text(text)?;
                Ok(())
            })?;
            rows.push(Row {
                what: "instruction encoding (once per episode, shipped MiniLM)".into(),
                params: 0,
                median_ms,
                p99_ms,
            });
        }
        Err(e) => eprintln!("shipped planner not measured: {e}"),
    }
    if json {
        let v: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| serde_json::json!({"what": r.what, "params": r.params, "median_ms": r.median_ms, "p99_ms": r.p99_ms}))
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "Sizes: {TOKENS} tokens, {CANDS} candidates, {VISITED} visited + {GHOSTS} ghost nodes; one thread pool of {} threads.\n",
        rayon::current_num_threads()
    );
    println!("| what | parameters | median (ms) | p99 (ms) |\n|---|---:|---:|---:|");
    for r in rows {
        let p = if r.params > 0 {
            format!("{:.2} M", r.params as f64 / 1e6)
        } else {
            "".into()
        };
        println!(
            "| {} | {p} | {:.2} | {:.2} |",
            r.what, r.median_ms, r.p99_ms
        );
    }
    Ok(())
}
