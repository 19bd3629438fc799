//! One decision step as RSMP reads it ([`DecisionSample`]), built from the topological map,
//! this step's waypoints and view features; and [`collate`] into a padded [`Batch`].
//!
//! The map stores raw (pre-encoder) view features: a visited node keeps the mean of its 12
//! views, a ghost the view feature at its heading, averaged over the candidates merged into
//! it. DUET stores the panorama encoder's outputs instead; keeping raw features lets training
//! batch decision steps from many episodes without back-propagating through past panoramas
//! (the learned `node_proj` plays the encoder's part for the map).

use crate::model::{Batch, NavType, Targets};
use crate::RsmpError;
use candle_core::{Device, Tensor};
use clash_core::{GhostId, Pose, Slot};
use clash_map::{Assigned, TopoMap};
use clash_waypoints::Waypoint;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Token states of one instruction from the frozen text encoder.
#[derive(Debug, Clone, PartialEq)]
pub struct TextStates {
    /// `[len][dim]` row-major.
    pub data: Vec<f32>,
    pub len: usize,
    pub dim: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct CandSlot {
    /// Interpolation weights over the views (two neighbours are non-zero).
    pub interp: Vec<f32>,
    /// sin, cos of the relative heading, distance / 3 m, then the 7-d position features of
    /// the map slot it went to (ghost or visited node; [`TopoMap::position_features`]).
    pub pos: [f32; 10],
    /// Index into `nodes` of the ghost it went to.
    pub node: Option<usize>,
    /// It localised to a visited node.
    pub back: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct NodeSlot {
    pub feature: Vec<f32>,
    pub ghost: bool,
    pub step: u32,
    pub pos: [f32; 7],
}

/// A slot of the planner's global branch: STOP, a visited node (scored as context and masked,
/// never chosen) or a ghost. Files (the sample cache) spell it as the map's id, `stop` for STOP.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum PlanSlot {
    Stop,
    Visited(String),
    Ghost(GhostId),
}

impl PlanSlot {
    /// The map's id of the slot (`stop` for STOP).
    pub fn as_str(&self) -> &str {
        match self {
            PlanSlot::Stop => Slot::Stop.as_str(),
            PlanSlot::Visited(id) => id,
            PlanSlot::Ghost(g) => g.as_str(),
        }
    }

    /// What a policy may choose it as: STOP or a ghost, `None` for a visited node.
    pub fn choice(&self) -> Option<Slot> {
        match self {
            PlanSlot::Stop => Some(Slot::Stop),
            PlanSlot::Visited(_) => None,
            PlanSlot::Ghost(g) => Some(Slot::Ghost(g.clone())),
        }
    }

    pub fn ghost(&self) -> Option<&GhostId> {
        match self {
            PlanSlot::Ghost(g) => Some(g),
            _ => None,
        }
    }
}

impl TryFrom<String> for PlanSlot {
    type Error = clash_core::SlotIdError;
    /// A visited node's id is its number (`TopoMap` names them `0`, `1`, …).
    fn try_from(s: String) -> Result<Self, Self::Error> {
        if !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) {
            return Ok(PlanSlot::Visited(s));
        }
        Ok(match s.parse::<Slot>()? {
            Slot::Stop => PlanSlot::Stop,
            Slot::Ghost(g) => PlanSlot::Ghost(g),
        })
    }
}

impl From<PlanSlot> for String {
    fn from(s: PlanSlot) -> Self {
        match s {
            PlanSlot::Visited(id) => id,
            other => other.as_str().to_string(),
        }
    }
}

/// Everything one decision step needs; `label` is the teacher's slot (0 = stop) in training.
#[derive(Debug, Clone, PartialEq)]
pub struct DecisionSample {
    pub text: Arc<TextStates>,
    /// `[V][view_dim]` row-major.
    pub views: Vec<f32>,
    pub cands: Vec<CandSlot>,
    pub nodes: Vec<NodeSlot>,
    /// `[(1+N)²]` shortest-path distances / 10 m, slot 0 = [CLS].
    pub pair_dist: Vec<f32>,
    /// STOP, then the visited nodes and the ghosts, in slot order.
    pub slot_ids: Vec<PlanSlot>,
    /// The start node's 7-d position features seen from here (the stop token's).
    pub start_pos: [f32; 7],
    pub label: Option<u32>,
    /// Loss weight in training (DAgger: teacher-forced rollouts weigh less).
    pub weight: f32,
}

impl DecisionSample {
    /// The local token of the teacher's label: 0 for stop, `1 + c` for the first candidate
    /// `c` that went to the labelled ghost; `None` when unlabelled or the ghost is not seen
    /// from here (no local supervision then).
    pub fn local_label(&self) -> Option<u32> {
        match self.label? {
            0 => Some(0),
            slot => self
                .cands
                .iter()
                .position(|c| c.node == Some(slot as usize - 1))
                .map(|c| c as u32 + 1),
        }
    }
}

/// The training targets of labelled samples (an unlabelled sample is an error: training
/// drops steps the teacher cannot label).
pub fn targets(samples: &[&DecisionSample]) -> Result<Targets, RsmpError> {
    let n = samples.len();
    let mut slot = Vec::with_capacity(n);
    let mut local = Vec::with_capacity(n);
    let mut valid = Vec::with_capacity(n);
    let mut weight = Vec::with_capacity(n);
    for s in samples {
        let l = s
            .label
            .ok_or_else(|| RsmpError::Observation("training sample without a label".into()))?;
        slot.push(l);
        let ll = s.local_label();
        local.push(ll.unwrap_or(0));
        valid.push(if ll.is_some() { 1f32 } else { 0.0 });
        weight.push(s.weight);
    }
    let dev = Device::Cpu;
    Ok(Targets {
        slot: Tensor::from_vec(slot, n, &dev)?,
        local: Tensor::from_vec(local, n, &dev)?,
        local_valid: Tensor::from_vec(valid, n, &dev)?,
        weight: Tensor::from_vec(weight, n, &dev)?,
    })
}

/// Views of a 12-view panorama, relative heading of view i = −i·360°/V (clockwise).
pub fn view_directions(views: usize) -> Vec<f32> {
    (0..views)
        .flat_map(|i| {
            let h = -std::f64::consts::TAU * i as f64 / views as f64;
            [h.sin() as f32, h.cos() as f32, 0.0, 1.0]
        })
        .collect()
}

/// Linear interpolation weights over the views for a relative heading (CCW positive).
pub fn heading_weights(heading_rad: f64, views: usize) -> Vec<f32> {
    let step = std::f64::consts::TAU / views as f64;
    let u = (-heading_rad / step).rem_euclid(views as f64);
    let i0 = (u.floor() as usize) % views;
    let frac = (u - u.floor()) as f32;
    let mut w = vec![0f32; views];
    w[i0] += 1.0 - frac;
    w[(i0 + 1) % views] += frac;
    w
}

/// Weighted sum of view features.
pub fn mix_views(views: &[f32], weights: &[f32], dim: usize) -> Vec<f32> {
    let mut out = vec![0f32; dim];
    for (i, w) in weights.iter().enumerate() {
        if *w == 0.0 {
            continue;
        }
        for (o, v) in out.iter_mut().zip(&views[i * dim..(i + 1) * dim]) {
            *o += w * v;
        }
    }
    out
}

/// Mean over the views.
pub fn mean_views(views: &[f32], n: usize, dim: usize) -> Vec<f32> {
    mix_views(views, &vec![1.0 / n as f32; n], dim)
}

/// Build the sample of the current step. `views` are this step's raw view features
/// (`n_views × view_dim`, given as `dims`); the map must have been updated with `waypoints`
/// (its `last_assignment` is read).
pub fn build_sample(
    text: Arc<TextStates>,
    views: Vec<f32>,
    (n_views, view_dim): (usize, usize),
    map: &TopoMap,
    current: &str,
    pose: &Pose,
    waypoints: &[Waypoint],
) -> Result<DecisionSample, RsmpError> {
    if views.len() != n_views * view_dim {
        return Err(RsmpError::Observation(format!(
            "view features have {} values, expected {n_views} × {view_dim}",
            views.len()
        )));
    }
    let mut slot_ids = vec![PlanSlot::Stop];
    let mut nodes = Vec::new();
    for n in map.nodes.values() {
        let mut feature = n.feature.clone();
        feature.resize(view_dim, 0.0);
        nodes.push(NodeSlot {
            feature,
            ghost: false,
            step: n.step as u32 + 1,
            pos: map
                .position_features(pose, current, &n.id)
                .unwrap_or([0.0; 7]),
        });
        slot_ids.push(PlanSlot::Visited(n.id.clone()));
    }
    for g in map.ghosts.values() {
        let mut feature = g.feature();
        feature.resize(view_dim, 0.0);
        nodes.push(NodeSlot {
            feature,
            ghost: true,
            step: 0,
            pos: map
                .position_features(pose, current, g.id.as_str())
                .unwrap_or([0.0; 7]),
        });
        slot_ids.push(PlanSlot::Ghost(g.id.clone()));
    }
    let index = |id: &GhostId| {
        slot_ids
            .iter()
            .position(|s| s.ghost() == Some(id))
            .map(|i| i - 1)
    };
    let mut cands = Vec::new();
    for (w, a) in waypoints.iter().zip(&map.last_assignment) {
        let (node, back, target) = match a {
            Assigned::Ghost(id) => (index(id), false, id.as_str()),
            Assigned::Node(id) => (None, true, id.as_str()),
        };
        let graph = map
            .position_features(pose, current, target)
            .unwrap_or([0.0; 7]);
        let mut pos = [0f32; 10];
        pos[0] = w.heading_rad.sin() as f32;
        pos[1] = w.heading_rad.cos() as f32;
        pos[2] = (w.distance_m / 3.0) as f32;
        pos[3..].copy_from_slice(&graph);
        cands.push(CandSlot {
            interp: heading_weights(w.heading_rad, n_views),
            pos,
            node,
            back,
        });
    }
    let start_pos = map
        .nodes
        .keys()
        .next()
        .and_then(|first| map.position_features(pose, current, first))
        .unwrap_or([0.0; 7]);
    let pair_dist = pair_distances(map, &slot_ids[1..]);
    Ok(DecisionSample {
        text,
        views,
        cands,
        nodes,
        pair_dist,
        slot_ids,
        start_pos,
        label: None,
        weight: 1.0,
    })
}

/// Pairwise shortest-path distances between slots (visited nodes through the graph; a ghost
/// through its best front), / 10 m, with a leading zero row and column for [CLS].
pub fn pair_distances(map: &TopoMap, slots: &[PlanSlot]) -> Vec<f32> {
    const FAR_M: f64 = 30.0;
    let visited = |a: &str, b: &str| -> f64 {
        if a == b {
            0.0
        } else {
            map.shortest_distance(a, b).unwrap_or(FAR_M)
        }
    };
    // Distance from a slot to a visited node.
    let to_visited = |a: &str, v: &str| -> f64 {
        match map.ghosts.get(a) {
            Some(g) => g
                .fronts
                .iter()
                .filter_map(|f| map.nodes.get(f).map(|n| (f, n)))
                .map(|(f, n)| (g.position - n.position).length() + visited(f, v))
                .fold(FAR_M, f64::min),
            None => visited(a, v),
        }
    };
    let ids: Vec<&str> = slots.iter().map(PlanSlot::as_str).collect();
    let n = ids.len();
    let mut out = vec![0f32; (n + 1) * (n + 1)];
    for i in 0..n {
        for j in 0..n {
            let (a, b) = (ids[i], ids[j]);
            let d = if i == j {
                0.0
            } else {
                match map.ghosts.get(b) {
                    Some(g) => g
                        .fronts
                        .iter()
                        .filter_map(|f| map.nodes.get(f).map(|nd| (f, nd)))
                        .map(|(f, nd)| (g.position - nd.position).length() + to_visited(a, f))
                        .fold(FAR_M, f64::min),
                    None => to_visited(a, b),
                }
            };
            out[(i + 1) * (n + 1) + j + 1] = (d.min(FAR_M) / 10.0) as f32;
        }
    }
    out
}

/// Pad a set of samples into one batch.
pub fn collate(
    samples: &[&DecisionSample],
    n_views: usize,
    view_dim: usize,
    text_dim: usize,
) -> Result<Batch, RsmpError> {
    if samples.is_empty() {
        return Err(RsmpError::Observation("empty batch".into()));
    }
    let mut p = Padded::new(samples, n_views, view_dim, text_dim);
    for (k, s) in samples.iter().enumerate() {
        p.put_text_and_views(k, s)?;
        p.put_cands(k, s)?;
        p.put_nodes(k, s)?;
        p.put_pairs(k, s)?;
    }
    p.into_batch()
}

/// The host buffers of a [`Batch`] being filled, padded to the batch's longest text (`lt`),
/// most candidates (`nc`) and most map nodes (`nn`).
struct Padded {
    dims: [usize; 7], // b, lt, nc, nn, n_views, view_dim, text_dim
    text: Vec<f32>,
    text_mask: Vec<f32>,
    views: Vec<f32>,
    view_dir: Vec<f32>,
    dirs: Vec<f32>,
    cand_interp: Vec<f32>,
    cand_pos: Vec<f32>,
    cand_mask: Vec<f32>,
    cand_to_node: Vec<f32>,
    cand_type: Vec<u32>,
    start_pos: Vec<f32>,
    node_feat: Vec<f32>,
    node_pos: Vec<f32>,
    node_step: Vec<u32>,
    node_type: Vec<u32>,
    node_mask: Vec<f32>,
    pair: Vec<f32>,
    nav: Vec<f32>,
}

impl Padded {
    fn new(samples: &[&DecisionSample], n_views: usize, view_dim: usize, text_dim: usize) -> Self {
        let b = samples.len();
        let longest = |f: fn(&DecisionSample) -> usize| samples.iter().map(|s| f(s)).max();
        let lt = longest(|s| s.text.len).unwrap_or(1).max(1);
        let nc = longest(|s| s.cands.len()).unwrap_or(0).max(1);
        let nn = longest(|s| s.nodes.len()).unwrap_or(0).max(1);
        Self {
            dims: [b, lt, nc, nn, n_views, view_dim, text_dim],
            text: vec![0f32; b * lt * text_dim],
            text_mask: vec![0f32; b * lt],
            views: vec![0f32; b * n_views * view_dim],
            view_dir: Vec::with_capacity(b * n_views * 4),
            dirs: view_directions(n_views),
            cand_interp: vec![0f32; b * nc * n_views],
            cand_pos: vec![0f32; b * nc * 10],
            cand_mask: vec![0f32; b * nc],
            cand_to_node: vec![0f32; b * nc * nn],
            cand_type: vec![0u32; b * nc],
            start_pos: vec![0f32; b * 7],
            node_feat: vec![0f32; b * nn * view_dim],
            node_pos: vec![0f32; b * nn * 7],
            node_step: vec![0u32; b * nn],
            node_type: vec![0u32; b * nn],
            node_mask: vec![0f32; b * nn],
            pair: vec![0f32; b * (nn + 1) * (nn + 1)],
            nav: vec![0f32; b * (nn + 1)],
        }
    }

    fn put_text_and_views(&mut self, k: usize, s: &DecisionSample) -> Result<(), RsmpError> {
        let [_, lt, _, _, n_views, view_dim, text_dim] = self.dims;
        if s.text.dim != text_dim || s.text.data.len() != s.text.len * text_dim {
            return Err(RsmpError::Observation(format!(
                "text states are {}-d ({} values for {} tokens), the model reads {text_dim}-d",
                s.text.dim,
                s.text.data.len(),
                s.text.len
            )));
        }
        if s.views.len() != n_views * view_dim {
            return Err(RsmpError::Observation(format!(
                "sample has {} view values, expected {n_views} × {view_dim}",
                s.views.len()
            )));
        }
        self.text[k * lt * text_dim..k * lt * text_dim + s.text.data.len()]
            .copy_from_slice(&s.text.data);
        for j in 0..s.text.len {
            self.text_mask[k * lt + j] = 1.0;
        }
        self.views[k * n_views * view_dim..(k + 1) * n_views * view_dim].copy_from_slice(&s.views);
        self.view_dir.extend_from_slice(&self.dirs);
        Ok(())
    }

    fn put_cands(&mut self, k: usize, s: &DecisionSample) -> Result<(), RsmpError> {
        let [_, _, nc, nn, n_views, _, _] = self.dims;
        for (c, cs) in s.cands.iter().enumerate() {
            let base = (k * nc + c) * n_views;
            self.cand_interp[base..base + n_views].copy_from_slice(&cs.interp);
            self.cand_pos[(k * nc + c) * 10..(k * nc + c) * 10 + 10].copy_from_slice(&cs.pos);
            self.cand_mask[k * nc + c] = 1.0;
            if let Some(n) = cs.node {
                if n >= s.nodes.len() {
                    return Err(RsmpError::Observation(format!(
                        "candidate {c} points at node slot {n} of {}",
                        s.nodes.len()
                    )));
                }
                self.cand_to_node[(k * nc + c) * nn + n] = 1.0;
            }
            self.cand_type[k * nc + c] = if cs.back {
                NavType::WayBack as u32
            } else {
                NavType::Ghost as u32
            };
        }
        self.start_pos[k * 7..k * 7 + 7].copy_from_slice(&s.start_pos);
        Ok(())
    }

    fn put_nodes(&mut self, k: usize, s: &DecisionSample) -> Result<(), RsmpError> {
        let [_, _, _, nn, _, view_dim, _] = self.dims;
        self.nav[k * (nn + 1)] = 1.0;
        for (n, ns) in s.nodes.iter().enumerate() {
            if ns.feature.len() != view_dim {
                return Err(RsmpError::Observation(format!(
                    "node {} has a {}-d feature, expected {view_dim}",
                    s.slot_ids.get(n + 1).map(PlanSlot::as_str).unwrap_or("?"),
                    ns.feature.len()
                )));
            }
            let base = (k * nn + n) * view_dim;
            self.node_feat[base..base + view_dim].copy_from_slice(&ns.feature);
            self.node_pos[(k * nn + n) * 7..(k * nn + n) * 7 + 7].copy_from_slice(&ns.pos);
            self.node_step[k * nn + n] = ns.step;
            self.node_type[k * nn + n] = if ns.ghost { 2 } else { 1 };
            self.node_mask[k * nn + n] = 1.0;
            if ns.ghost {
                self.nav[k * (nn + 1) + n + 1] = 1.0;
            }
        }
        Ok(())
    }

    fn put_pairs(&mut self, k: usize, s: &DecisionSample) -> Result<(), RsmpError> {
        let nn = self.dims[3];
        let m = s.nodes.len() + 1;
        if s.pair_dist.len() != m * m {
            return Err(RsmpError::Observation(format!(
                "pair distances have {} values for {m} slots",
                s.pair_dist.len()
            )));
        }
        for i in 0..m {
            for j in 0..m {
                self.pair[k * (nn + 1) * (nn + 1) + i * (nn + 1) + j] = s.pair_dist[i * m + j];
            }
        }
        Ok(())
    }

    fn into_batch(self) -> Result<Batch, RsmpError> {
        let [b, lt, nc, nn, n_views, view_dim, text_dim] = self.dims;
        let dev = Device::Cpu;
        let t = |v: Vec<f32>, shape: &[usize]| Tensor::from_vec(v, shape, &dev);
        Ok(Batch {
            text: t(self.text, &[b, lt, text_dim])?,
            text_mask: t(self.text_mask, &[b, lt])?,
            views: t(self.views, &[b, n_views, view_dim])?,
            view_dir: t(self.view_dir, &[b, n_views, 4])?,
            cand_interp: t(self.cand_interp, &[b, nc, n_views])?,
            cand_pos: t(self.cand_pos, &[b, nc, 10])?,
            cand_mask: t(self.cand_mask, &[b, nc])?,
            cand_type: Tensor::from_vec(self.cand_type, (b, nc), &dev)?,
            cand_to_node: t(self.cand_to_node, &[b, nc, nn])?,
            start_pos: t(self.start_pos, &[b, 7])?,
            node_feat: t(self.node_feat, &[b, nn, view_dim])?,
            node_pos: t(self.node_pos, &[b, nn, 7])?,
            node_step: Tensor::from_vec(self.node_step, (b, nn), &dev)?,
            node_type: Tensor::from_vec(self.node_type, (b, nn), &dev)?,
            node_mask: t(self.node_mask, &[b, nn])?,
            pair_dist: t(self.pair, &[b, nn + 1, nn + 1])?,
            nav_mask: t(self.nav, &[b, nn + 1])?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_slots_read_back_as_what_they_were() {
        let slots = vec![
            PlanSlot::Stop,
            PlanSlot::Visited("12".into()),
            PlanSlot::Ghost(GhostId::nth(3)),
        ];
        let json = serde_json::to_string(&slots).expect("json");
        assert_eq!(json, r#"["stop","12","g3"]"#);
        let back: Vec<PlanSlot> = serde_json::from_str(&json).expect("read");
        assert_eq!(back, slots);
        let choices: Vec<Option<Slot>> = back.iter().map(PlanSlot::choice).collect();
        assert_eq!(
            choices,
            [Some(Slot::Stop), None, Some(Slot::Ghost(GhostId::nth(3)))]
        );
        for bad in ["", "x3", "g", "1a"] {
            assert!(
                serde_json::from_str::<PlanSlot>(&format!("{bad:?}")).is_err(),
                "{bad:?}"
            );
        }
    }
}
