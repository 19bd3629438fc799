//! `clash bench rsmp`'s measurements: how long RSMP takes per decision step on this CPU,
//! against the same network in PyTorch (`benches/duet_torch.py`) when `python3` has torch.
//!
//! A decision step is what the agent runs per step: collate the sample, the network over
//! the panorama, the local and the global branch given the episode's instruction memory
//! (computed once per episode, its own row), the softmax. The PyTorch script reads the same
//! weights and the same collated step, and its fused logits are checked against clash's
//! before any ratio is given.

use crate::{Progress, TrainError};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use clash_rsmp::sample::{collate, heading_weights, CandSlot, NodeSlot};
use clash_rsmp::{
    Batch, DecisionSample, Dictionaries, InstructionMemory, Rsmp, RsmpConfig, TextStates,
};
use rand::{Rng, SeedableRng};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// Runs `python3 benches/<script> <arg>` and returns its stdout; `None` when the script,
/// Python or a package it needs is missing (the runner says why). The third argument names
/// the comparison for that message.
pub type ScriptRunner<'a> = &'a dyn Fn(&str, &Path, &str) -> Option<Vec<u8>>;

/// The sample at quantile `q` of `sorted`.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((q * sorted.len() as f64) as usize).min(sorted.len().saturating_sub(1))]
}

/// The largest of `diffs`, NaN if any is NaN (`f32::max` would drop it and hide a broken
/// baseline).
pub fn worst(diffs: impl Iterator<Item = f32>) -> f32 {
    diffs.fold(0f32, |m, d| {
        if d.is_nan() || m.is_nan() {
            f32::NAN
        } else {
            m.max(d)
        }
    })
}

/// How the PyTorch rows are made: the script runner, and where their checks are said.
#[derive(Clone, Copy)]
struct Python<'a> {
    run_script: ScriptRunner<'a>,
    progress: &'a dyn Progress,
}

fn baseline(reason: String) -> TrainError {
    TrainError::Baseline(reason)
}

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
        slot_ids: (0..n)
            .map(|i| clash_rsmp::PlanSlot::Visited(i.to_string()))
            .collect(),
        start_pos: [0.0, 1.0, 0.0, 1.0, 0.1, 0.1, 0.2],
        label: None,
        weight: 1.0,
    }
}

/// Median and p99 wall time (ms) of `iters` calls of `f`, after one warm-up call.
pub fn time_ms<E>(iters: usize, mut f: impl FnMut() -> Result<(), E>) -> Result<(f64, f64), E> {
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

/// A row of `clash bench rsmp` (`--json` prints these).
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchRow {
    /// Stable name of the row for scripts.
    pub id: String,
    pub what: String,
    pub params: usize,
    pub median_ms: f64,
    pub p99_ms: f64,
    /// clash's median over PyTorch's, measured in the same run: on a clash row against the
    /// `baseline` row, on a PyTorch row the `baseline` clash row against this one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ratio: Option<f64>,
    /// The PyTorch median `ratio` divides by (this row's own on a PyTorch row).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub torch_median_ms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub baseline: Option<String>,
}

impl BenchRow {
    fn new(id: &str, what: String, params: usize, (median_ms, p99_ms): (f64, f64)) -> Self {
        Self {
            id: id.into(),
            what,
            params,
            median_ms,
            p99_ms,
            ratio: None,
            torch_median_ms: None,
            baseline: None,
        }
    }

    /// `clash_ms` (a clash median) over `torch_ms`, the median of the PyTorch row
    /// `baseline` (or of this PyTorch row, `baseline` then the clash row).
    fn set_ratio(&mut self, clash_ms: f64, torch_ms: f64, baseline: &str) {
        self.ratio = Some(clash_ms / torch_ms);
        self.torch_median_ms = Some(torch_ms);
        self.baseline = Some(baseline.into());
    }
}

/// A model with random weights held as plain tensors, as a loaded checkpoint holds them (a
/// `VarMap`'s variables would make every op record a gradient graph).
fn random_model(cfg: &RsmpConfig) -> Result<(Rsmp, HashMap<String, Tensor>, usize), TrainError> {
    let vm = VarMap::new();
    Rsmp::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))?;
    let weights = clash_nn::plain_tensors(&vm)?;
    let params = weights.values().map(|t| t.elem_count()).sum();
    let model = Rsmp::new(
        cfg,
        VarBuilder::from_tensors(weights.clone(), DType::F32, &Device::Cpu),
    )?;
    Ok((model, weights, params))
}

/// The step as the agent runs it: collate, the network given the memory, the softmax.
fn step_probs(
    model: &Rsmp,
    memory: &InstructionMemory,
    s: &DecisionSample,
) -> Result<Vec<f32>, TrainError> {
    let cfg = &model.config;
    let b = collate(&[s], cfg.views, cfg.view_dim, cfg.text_dim)?;
    let out = model.step(&b, memory, false)?;
    Ok(candle_nn::ops::softmax_last_dim(&out.fused)?
        .flatten_all()?
        .to_vec1()?)
}

/// What `benches/duet_torch.py` reported.
#[derive(serde::Deserialize)]
struct TorchReport {
    torch_version: String,
    threads: usize,
    rows: Vec<TorchRow>,
    fused_logits: Vec<f32>,
}

#[derive(serde::Deserialize)]
struct TorchRow {
    what: String,
    median_ms: f64,
    p99_ms: f64,
}

/// Run the PyTorch script on `model`'s weights and one collated step; `Ok(None)` when
/// python3, torch or the script is missing (said on stderr). Its logits must match ours.
fn torch_baseline(
    weights: &HashMap<String, Tensor>,
    dicts: &Dictionaries,
    batch: &Batch,
    ours: &Tensor,
    cfg: &RsmpConfig,
    iters: usize,
    py: Python,
) -> Result<Option<TorchReport>, TrainError> {
    let dir = tempfile::tempdir().map_err(TrainError::io(std::env::temp_dir()))?;
    candle_core::safetensors::save(weights, dir.path().join("weights.safetensors"))?;
    let mut inputs: HashMap<String, Tensor> = batch
        .named_tensors()
        .into_iter()
        .map(|(k, t)| Ok((k.to_string(), t.to_dtype(DType::F32)?)))
        .collect::<Result<_, TrainError>>()?;
    for (k, t) in dicts.to_map() {
        inputs.insert(format!("dict.{k}"), t);
    }
    candle_core::safetensors::save(&inputs, dir.path().join("inputs.safetensors"))?;
    let spec = serde_json::json!({
        "config": cfg,
        "iters": iters,
        "threads": rayon::current_num_threads(),
    });
    let spec_path = dir.path().join("spec.json");
    std::fs::write(&spec_path, spec.to_string()).map_err(TrainError::io(&spec_path))?;
    let script = "benches/duet_torch.py";
    let Some(out) = (py.run_script)("duet_torch.py", dir.path(), "PyTorch") else {
        return Ok(None);
    };
    let report: TorchReport = serde_json::from_slice(&out).map_err(|source| TrainError::Json {
        path: script.into(),
        source,
    })?;
    let ours: Vec<f32> = ours.flatten_all()?.to_vec1()?;
    if ours.len() != report.fused_logits.len() {
        return Err(baseline(format!(
            "{script} gave {} fused logits, clash {}",
            report.fused_logits.len(),
            ours.len()
        )));
    }
    // Masked slots sit near −1e9 on both sides; compare the selectable ones.
    let worst = worst(
        ours.iter()
            .zip(&report.fused_logits)
            .filter(|(a, _)| **a > -1e8)
            .map(|(a, b)| (a - b).abs() / a.abs().max(1.0)),
    );
    if worst.is_nan() || worst >= 1e-3 {
        return Err(baseline(format!(
            "PyTorch and clash disagree on the same network and inputs (fused logits differ by {worst:.2e} relative): {script} is not the same computation"
        )));
    }
    py.progress.report(&format!(
        "PyTorch's fused logits match clash's (largest relative difference {worst:.1e})"
    ));
    Ok(Some(report))
}

/// PyTorch's version, its threads, (median, p99) in ms.
type TorchTiming = (String, usize, (f64, f64));

/// `benches/minilm_torch.py` on the planner's text encoder folder: (torch version, threads,
/// (median, p99)); `Ok(None)` when Python, torch or transformers is missing. Its token states
/// must match clash's.
fn torch_text_encoder(
    planner: &clash_rsmp::Planner,
    text: &str,
    iters: usize,
    py: Python,
) -> Result<Option<TorchTiming>, TrainError> {
    let dir = tempfile::tempdir().map_err(TrainError::io(std::env::temp_dir()))?;
    let spec = dir.path().join("spec.json");
    let text_dir = planner.dir.join(clash_rsmp::PlannerFiles::TEXT);
    std::fs::write(
        &spec,
        serde_json::json!({
            "dir": text_dir,
            "text": text,
            "iters": iters,
            "threads": rayon::current_num_threads(),
            "max_len": planner.config.rsmp.max_text_len,
        })
        .to_string(),
    )
    .map_err(TrainError::io(&spec))?;
    let script = "benches/minilm_torch.py";
    let Some(out) = (py.run_script)("minilm_torch.py", &spec, "PyTorch text-encoder") else {
        return Ok(None);
    };
    #[derive(serde::Deserialize)]
    struct Report {
        torch_version: String,
        threads: usize,
        median_ms: f64,
        p99_ms: f64,
        states: Vec<Vec<f32>>,
    }
    let r: Report = serde_json::from_slice(&out).map_err(|source| TrainError::Json {
        path: script.into(),
        source,
    })?;
    let ours = planner.encode_text(text)?;
    let theirs: Vec<f32> = r.states.iter().flatten().copied().collect();
    if theirs.len() != ours.data.len() {
        return Err(baseline(format!(
            "{script} gave {} token states of {} values, clash {} of {}",
            r.states.len(),
            theirs.len(),
            ours.len,
            ours.data.len()
        )));
    }
    let worst = worst(ours.data.iter().zip(&theirs).map(|(a, b)| (a - b).abs()));
    if worst.is_nan() || worst >= 1e-3 {
        return Err(baseline(format!(
            "PyTorch and clash encode the instruction differently (token states differ by {worst:.2e}): {script} is not the same computation"
        )));
    }
    py.progress.report(&format!(
        "PyTorch's token states match clash's (largest difference {worst:.1e})"
    ));
    Ok(Some((r.torch_version, r.threads, (r.median_ms, r.p99_ms))))
}

fn torch_label(what: &str) -> &str {
    match what {
        "duet" => "DUET's way: instruction once per episode, its keys/values every step",
        "duet_kv_cached" => "the same algorithm as clash: keys/values once per episode too",
        "duet_no_causal" => "DUET's way without the causal modules (DUET itself)",
        "instruction_memory" => "its instruction memory (once per episode)",
        other => other,
    }
}

/// Every row of `clash bench rsmp`: the tiny and base networks with random weights (their
/// decision step, instruction memory and whole forward pass; base against PyTorch unless
/// `no_python`), then the shipped planner's view CNN, decision step and text encoder.
pub fn bench_inference(
    iters: usize,
    no_python: bool,
    run_script: ScriptRunner,
    progress: &dyn Progress,
) -> Result<Vec<BenchRow>, TrainError> {
    let py = Python {
        run_script,
        progress,
    };
    let mut rows = Vec::new();
    // CLIP-H/14 features (1024-d, as CLASH) + 4×4 depth for `base`; the shipped CNN for `tiny`.
    for (name, cfg) in [
        ("tiny", RsmpConfig::tiny(80, 384)),
        ("base", RsmpConfig::base(1024 + 16)),
    ] {
        let torch = name == "base" && !no_python;
        rows.extend(random_network_rows(name, &cfg, iters, torch.then_some(py))?);
    }
    // The shipped planner: view features of a rendered panorama, and an instruction.
    let dir = clash_agent::default_rsmp_checkpoint();
    match clash_agent::load_planner(&dir) {
        Ok(planner) => rows.extend(shipped_rows(&planner, iters, (!no_python).then_some(py))?),
        Err(e) => progress.report(&format!("shipped planner not measured: {e}")),
    }
    Ok(rows)
}

/// A network of `cfg`'s sizes with random weights: its decision step, instruction memory and
/// whole forward pass, and with `torch` the PyTorch rows on the same weights and step.
fn random_network_rows(
    name: &str,
    cfg: &RsmpConfig,
    iters: usize,
    torch: Option<Python>,
) -> Result<Vec<BenchRow>, TrainError> {
    let (model, weights, params) = random_model(cfg)?;
    let dicts = Dictionaries::zeros(cfg, &Device::Cpu)?;
    let s = synthetic(cfg, 1);
    let b = collate(&[&s], cfg.views, cfg.view_dim, cfg.text_dim)?;
    let memory = model.instruction_memory(&b.text, &b.text_mask, &dicts, false)?;
    let step = time_ms(iters, || step_probs(&model, &memory, &s).map(drop))?;
    let mut step_row = BenchRow::new(
        &format!("{name}_step"),
        format!(
            "RSMP decision step, {name} (hidden {}, random weights)",
            cfg.hidden
        ),
        params,
        step,
    );
    let mem = time_ms(iters.div_ceil(4), || {
        model.instruction_memory(&b.text, &b.text_mask, &dicts, false)?;
        Ok::<(), TrainError>(())
    })?;
    let full = time_ms(iters.div_ceil(4), || {
        let b = collate(&[&s], cfg.views, cfg.view_dim, cfg.text_dim)?;
        model.forward(&b, &dicts, false)?;
        Ok::<(), TrainError>(())
    })?;
    let previous = unpacked_times(&model, &memory, &b, &dicts, &s, iters)?;
    let mut extra = vec![
        BenchRow::new(
            &format!("{name}_instruction_memory"),
            "  its instruction memory (once per episode: text branch, cross-attention keys/values)"
                .into(),
            0,
            mem,
        ),
        BenchRow::new(
            &format!("{name}_full_forward"),
            "  its whole forward pass, instruction branch included (training's path)".into(),
            0,
            full,
        ),
        BenchRow::new(
            &format!("{name}_step_unpacked"),
            "  its decision step with the previous kernel (rows_gemm, weights not packed)".into(),
            0,
            previous.0,
        ),
        BenchRow::new(
            &format!("{name}_instruction_memory_unpacked"),
            "  its instruction memory with the previous kernel (rows_gemm)".into(),
            0,
            previous.1,
        ),
    ];
    if let Some(py) = torch {
        let ours = model.step(&b, &memory, false)?.fused;
        if let Some(t) = torch_baseline(&weights, &dicts, &b, &ours, cfg, iters, py)? {
            for r in &t.rows {
                let mut row = BenchRow::new(
                    &format!("torch_base_{}", r.what),
                    format!(
                        "  PyTorch {} ({} threads), base: {}",
                        t.torch_version,
                        t.threads,
                        torch_label(&r.what)
                    ),
                    0,
                    (r.median_ms, r.p99_ms),
                );
                if r.what == "duet_kv_cached" {
                    step_row.set_ratio(step.0, r.median_ms, &row.id);
                }
                if r.what == "instruction_memory" {
                    extra[0].set_ratio(mem.0, r.median_ms, &row.id);
                } else if r.what != "duet_kv_cached" {
                    row.set_ratio(step.0, r.median_ms, &step_row.id);
                }
                extra.push(row);
            }
        }
    }
    let mut rows = vec![step_row];
    rows.extend(extra);
    Ok(rows)
}

/// (median, p99) in ms, as [`time_ms`] gives them.
type MedianP99 = (f64, f64);

/// The decision step and the instruction memory with `Linear`'s packed path off (the kernel
/// before it), to show what packing the weights gains in the same run.
fn unpacked_times(
    model: &Rsmp,
    memory: &InstructionMemory,
    b: &Batch,
    dicts: &Dictionaries,
    s: &DecisionSample,
    iters: usize,
) -> Result<(MedianP99, MedianP99), TrainError> {
    clash_nn::packed_gemm::set_enabled(false);
    let times = time_ms(iters, || step_probs(model, memory, s).map(drop)).and_then(|step| {
        let mem = time_ms(iters.div_ceil(4), || {
            model.instruction_memory(&b.text, &b.text_mask, dicts, false)?;
            Ok::<(), TrainError>(())
        })?;
        Ok((step, mem))
    });
    clash_nn::packed_gemm::set_enabled(true);
    times
}

/// The shipped planner: its view CNN on a rendered panorama, its decision step and its
/// instruction encoder (against `transformers` with `torch`).
fn shipped_rows(
    planner: &clash_rsmp::Planner,
    iters: usize,
    torch: Option<Python>,
) -> Result<Vec<BenchRow>, TrainError> {
    let mut rows = Vec::new();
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
    let mut env = clash_world::WorldEnv::new(lib.clone(), Default::default(), Default::default());
    env.place(
        &name,
        clash_core::Pose::new(clash_core::Vec3::new(c[0], 0.0, c[1]), 0.0),
    )?;
    let pano = env.render_panorama()?;
    let (median_ms, p99_ms) = time_ms(iters, || {
        planner.view_features(&pano)?;
        Ok::<(), TrainError>(())
    })?;
    rows.push(BenchRow::new(
        "shipped_view_cnn",
        "view CNN + depth pooling, 12 views (shipped)".into(),
        0,
        (median_ms, p99_ms),
    ));
    let cfg = planner.config.rsmp.clone();
    let s = synthetic(&cfg, 2);
    let memory = planner.instruction_memory(&s.text, false)?;
    let step = time_ms(iters, || {
        planner.probabilities_in(&s, &memory, false)?;
        Ok::<(), TrainError>(())
    })?;
    rows.push(BenchRow::new(
        "shipped_step",
        "RSMP decision step, shipped checkpoint".into(),
        0,
        step,
    ));
    let text = "Walk out of the bedroom, turn left into the hallway and stop next to the red sofa in the living room.";
    let (median_ms, p99_ms) = time_ms(iters.min(30), || {
        planner.encode_text(text)?;
        Ok::<(), TrainError>(())
    })?;
    let mut row = BenchRow::new(
        "shipped_text_encoder",
        "instruction encoding (once per episode, shipped MiniLM)".into(),
        0,
        (median_ms, p99_ms),
    );
    let timing = match torch {
        Some(py) => torch_text_encoder(planner, text, iters.min(30), py)?,
        None => None,
    };
    if let Some((version, threads, t)) = timing {
        row.set_ratio(median_ms, t.0, "torch_text_encoder");
        rows.push(row);
        rows.push(BenchRow::new(
            "torch_text_encoder",
            format!("  PyTorch {version} ({threads} threads), transformers BertModel: the same folder and text"),
            0,
            t,
        ));
    } else {
        rows.push(row);
    }
    Ok(rows)
}

/// The sizes every row's decision step has.
pub const SIZES: (usize, usize, usize, usize) = (TOKENS, CANDS, VISITED, GHOSTS);
