//! CLASH's front-door dictionaries as its trainer makes them (`--frontdoor-redraw-every N`):
//! trajectory-level pooled rows of the training rollouts, 24 K-means clusters each, and the
//! dictionary one random member per cluster, drawn again every N optimiser steps (CLASH:
//! 3000; [`ss_trainer_CLASH.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/ss_trainer_CLASH.py) calls `KMeansPicker.random_pick_front_features` every 3000
//! iterations, and inference reads the last draw). Without the switch the dictionaries stay
//! the K-means centres of per-token, per-view and per-node rows ([`super::dicts`]).
//!
//! CLASH pools the states of a pretrained network; here the rows stay in the spaces the
//! front-door modules project from (text encoder states, raw view and node features), so the
//! pool exists before the network is trained and a pretrained network's projections fit.

use crate::TrainError;
use candle_core::{DType, Device, Tensor};
use clash_rsmp::dict::FrontDoorPool;
use clash_rsmp::{DecisionSample, Dictionaries, RsmpError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// The pools, kept beside the checkpoint so a resumed run draws what the unbroken run drew.
pub const POOL_FILE: &str = "frontdoor-pool.safetensors";

/// One pool per front-door dictionary.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontDoorPools {
    /// Mean token state of each instruction (`text_dim`).
    pub text: FrontDoorPool,
    /// Mean view feature over every panorama of each trajectory (`view_dim`).
    pub view: FrontDoorPool,
    /// Mean node feature of each trajectory's largest map (`view_dim`).
    pub node: FrontDoorPool,
}

const KINDS: [&str; 3] = ["text", "view", "node"];

/// Trajectory-level rows of `buffer` (its samples grouped by instruction, in first-seen
/// order): text rows (`[n][text_dim]`), then view and node rows (`[n][view_dim]`).
pub fn trajectory_rows(buffer: &[DecisionSample], view_dim: usize) -> [Vec<f32>; 3] {
    let mut order: Vec<usize> = Vec::new();
    let mut groups: HashMap<usize, Vec<&DecisionSample>> = HashMap::new();
    for s in buffer {
        let key = Arc::as_ptr(&s.text) as usize;
        groups
            .entry(key)
            .or_insert_with(|| {
                order.push(key);
                Vec::new()
            })
            .push(s);
    }
    let mut rows: [Vec<f32>; 3] = Default::default();
    for key in order {
        let g = &groups[&key];
        let t = &g[0].text;
        rows[0].extend(mean_rows(&t.data, t.dim));
        let views: Vec<f32> = g.iter().flat_map(|s| s.views.iter().copied()).collect();
        rows[1].extend(mean_rows(&views, view_dim));
        if let Some(largest) = g.iter().max_by_key(|s| s.nodes.len()) {
            let nodes: Vec<f32> = largest
                .nodes
                .iter()
                .flat_map(|n| n.feature.iter().copied())
                .collect();
            rows[2].extend(mean_rows(&nodes, view_dim));
        }
    }
    rows
}

fn mean_rows(data: &[f32], dim: usize) -> Vec<f32> {
    let mut m = vec![0f32; dim];
    let n = data.len().checked_div(dim).unwrap_or(0);
    for r in data.chunks_exact(dim) {
        for (a, v) in m.iter_mut().zip(r) {
            *a += v;
        }
    }
    m.iter_mut().for_each(|a| *a /= n.max(1) as f32);
    m
}

impl FrontDoorPools {
    /// Pools of `k` clusters over the trajectories of `buffer`.
    pub fn from_samples(
        buffer: &[DecisionSample],
        text_dim: usize,
        view_dim: usize,
        k: usize,
        seed: u64,
    ) -> Result<Self, TrainError> {
        if let Some(s) = buffer.iter().find(|s| s.text.dim != text_dim) {
            return Err(TrainError::Setting(format!(
                "a decision step's instruction has states of width {}, the network reads {text_dim}",
                s.text.dim
            )));
        }
        let [t, v, n] = trajectory_rows(buffer, view_dim);
        if t.is_empty() || v.is_empty() || n.is_empty() {
            return Err(TrainError::NothingCollected);
        }
        Ok(Self {
            text: FrontDoorPool::new(t, text_dim, k, seed ^ 0x51),
            view: FrontDoorPool::new(v, view_dim, k, seed ^ 0x52),
            node: FrontDoorPool::new(n, view_dim, k, seed ^ 0x53),
        })
    }

    fn pools(&self) -> [&FrontDoorPool; 3] {
        [&self.text, &self.view, &self.node]
    }

    /// `base` with its three front-door dictionaries replaced by draw number `index` (seeded
    /// by `seed` and `index`, so any process draws the same members for the same index).
    pub fn dictionaries(
        &self,
        base: &Dictionaries,
        index: u64,
        seed: u64,
    ) -> Result<Dictionaries, TrainError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0xA076_1D64_78BD_642F));
        let [t, v, n] = self.pools().map(|p| {
            let rows = p.draw(&mut rng);
            Tensor::from_vec(rows, (p.clusters(), p.dim), &Device::Cpu)
        });
        Ok(Dictionaries {
            text_frontdoor: t?,
            view_frontdoor: v?,
            node_frontdoor: n?,
            ..base.clone()
        })
    }

    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        let mut map = HashMap::new();
        for (kind, p) in KINDS.iter().zip(self.pools()) {
            let n = p.labels.len();
            let dev = &Device::Cpu;
            map.insert(
                format!("{kind}.rows"),
                Tensor::from_slice(&p.rows, (n, p.dim), dev)?,
            );
            map.insert(
                format!("{kind}.centres"),
                Tensor::from_slice(&p.centres, (p.clusters(), p.dim), dev)?,
            );
            let labels: Vec<u32> = p.labels.iter().map(|&l| l as u32).collect();
            map.insert(format!("{kind}.labels"), Tensor::from_vec(labels, n, dev)?);
        }
        candle_core::safetensors::save(&map, path).map_err(|e| bad(path, e.to_string()))
    }

    /// Read a pool file written by [`FrontDoorPools::save`]; a missing tensor, a wrong shape
    /// or a label outside the clusters is an error naming the file.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let mut t = candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| bad(path, format!("not a readable safetensors file: {e}")))?;
        let mut take = |name: String, dtype: DType| -> Result<Tensor, TrainError> {
            let x = t
                .remove(&name)
                .ok_or_else(|| bad(path, format!("missing tensor `{name}`")))?;
            x.to_dtype(dtype)
                .map_err(|e| bad(path, format!("tensor `{name}`: {e}")))
        };
        let mut pool = |kind: &str| -> Result<FrontDoorPool, TrainError> {
            let rows = take(format!("{kind}.rows"), DType::F32)?;
            let centres = take(format!("{kind}.centres"), DType::F32)?;
            let labels = take(format!("{kind}.labels"), DType::U32)?;
            let (n, dim) = rows.dims2()?;
            let (k, cdim) = centres.dims2()?;
            let labels: Vec<usize> = labels
                .to_vec1::<u32>()?
                .into_iter()
                .map(|l| l as usize)
                .collect();
            if cdim != dim || labels.len() != n || labels.iter().any(|&l| l >= k) {
                return Err(bad(
                    path,
                    format!("`{kind}`: {n} rows of {dim}, {k} centres of {cdim}, {} labels (max {:?}) do not fit", labels.len(), labels.iter().max()),
                ));
            }
            Ok(FrontDoorPool {
                rows: rows.flatten_all()?.to_vec1()?,
                dim,
                centres: centres.flatten_all()?.to_vec1()?,
                labels,
            })
        };
        Ok(Self {
            text: pool("text")?,
            view: pool("view")?,
            node: pool("node")?,
        })
    }
}

fn bad(path: &Path, reason: String) -> TrainError {
    TrainError::Rsmp(RsmpError::Checkpoint {
        path: path.to_path_buf(),
        reason,
    })
}

/// Which draw is in force at optimiser step `step` with a draw every `every` steps.
pub fn draw_index(step: usize, every: usize) -> u64 {
    (step / every.max(1)) as u64
}
