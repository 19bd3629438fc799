//! Stage 3 of RSMP training: the confounder dictionaries of the causal modules (paper Sec.
//! RSMP, back-door and front-door adjustment): keyword embeddings and room-type prototypes
//! for the back-door, K-means centres (24 clusters) of token, view and node features for the
//! front-door.

use crate::TrainError;
use candle_core::{Device, Tensor};
use clash_rsmp::dict::{class_means, kmeans, KEYWORDS};
use clash_rsmp::{DecisionSample, Dictionaries, Planner, RsmpConfig};
use std::sync::Arc;

/// Build the dictionaries from the CNN's training views (`view_feats`, `rooms`) and the
/// first round's decision steps.
pub fn build_dictionaries(
    planner: &Planner,
    cfg: &RsmpConfig,
    view_feats: &[f32],
    rooms: &[usize],
    buffer: &[DecisionSample],
    seed: u64,
) -> Result<Dictionaries, TrainError> {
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
        return Err(TrainError::NothingCollected);
    }
    let d = Dictionaries {
        text_backdoor: text_bd,
        visual_backdoor: Tensor::from_vec(vis_bd, (clash_rsmp::visual::ROOM_CLASSES, vd), &dev)?,
        text_frontdoor: Tensor::from_vec(text_fd, (k, td), &dev)?,
        view_frontdoor: Tensor::from_vec(view_fd, (k, vd), &dev)?,
        node_frontdoor: Tensor::from_vec(node_fd, (k, vd), &dev)?,
    };
    d.check(cfg)?;
    Ok(d)
}
