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
    // Each room type's share of the renders, Laplace smoothed (a type no render showed keeps
    // a small positive P(z); its prototype is the mean of all views).
    let classes = clash_rsmp::visual::ROOM_CLASSES;
    let mut counts = vec![1f32; classes];
    for &r in rooms.iter().filter(|&&r| r < classes) {
        counts[r] += 1.0;
    }
    let total: f32 = counts.iter().sum();
    let room_prior: Vec<f32> = counts.iter().map(|c| c / total).collect();
    let d = Dictionaries {
        text_backdoor: text_bd,
        visual_backdoor: Tensor::from_vec(vis_bd, (clash_rsmp::visual::ROOM_CLASSES, vd), &dev)?,
        text_frontdoor: Tensor::from_vec(text_fd, (k, td), &dev)?,
        view_frontdoor: Tensor::from_vec(view_fd, (k, vd), &dev)?,
        node_frontdoor: Tensor::from_vec(node_fd, (k, vd), &dev)?,
        text_backdoor_prior: None,
        visual_backdoor_prior: Some(Tensor::from_vec(room_prior, classes, &dev)?),
        text_backdoor_is_landmark: None,
    };
    d.check(cfg)?;
    Ok(d)
}

/// Which text back-door dictionary the trainer builds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum TextDicts {
    /// The encoder's embeddings of [`KEYWORDS`], each encoded alone (every checkpoint so far).
    #[default]
    Keywords,
    /// GOAT's: the mean contextual state of every direction word ([`clash_rsmp::dict::DIRECTIONS`])
    /// and every landmark word ([`landmarks`]) over all train instructions, each with its
    /// share of the occurrences as its prior P(z) (VLN-GOAT [`do_intervention.py`](https://github.com/CrystalSixone/VLN-GOAT/blob/d278b41d3c9a5476b01d2cb27ec1db62dd5f8cfc/map_nav_src/do_utils/do_intervention.py),
    /// `TextReader.build_zdict_and_pz`). The two lists are rows of one dictionary, marked by
    /// `text_backdoor_is_landmark`: one attention over both, or with `--split-text-backdoor`
    /// one for each, as CLASH does.
    Contextual,
}

/// Landmark words of the contextual text dictionary: the built-in world's room types and
/// object categories, and the house's parts an instruction names.
pub fn landmarks() -> Vec<&'static str> {
    use clash_world::scene::{Category, RoomType};
    let mut w: Vec<&'static str> = RoomType::ALL.iter().map(|r| r.words()).collect();
    w.extend(Category::ALL.iter().map(|c| c.words()));
    for extra in [
        "door", "doorway", "stairs", "room", "hall", "corridor", "window", "wall",
    ] {
        if !w.contains(&extra) {
            w.push(extra);
        }
    }
    w
}

/// `d` with GOAT's contextual text back-door dictionary over `instructions`: direction rows,
/// then landmark rows, and their priors (each word's share of all their occurrences).
pub fn contextual_text_backdoor(
    text: &clash_rsmp::text::TextEncoder,
    cfg: &RsmpConfig,
    instructions: &[&str],
    d: Dictionaries,
) -> Result<Dictionaries, TrainError> {
    let mut words: Vec<&str> = clash_rsmp::dict::DIRECTIONS.to_vec();
    // A landmark that is also a direction word stays a direction (so the lists share none).
    words.extend(
        landmarks()
            .into_iter()
            .filter(|w| !clash_rsmp::dict::DIRECTIONS.contains(w)),
    );
    let means = text.word_means(instructions, &words)?;
    if means.words.is_empty() {
        return Err(TrainError::Setting(format!(
            "none of the {} direction and landmark words occurs in the {} train instructions",
            words.len(),
            instructions.len()
        )));
    }
    let (k, dim) = (means.words.len(), text.hidden());
    let dev = Device::Cpu;
    // The lists share no word, so a kept word's list is known by its name.
    let is_landmark: Vec<f32> = means
        .words
        .iter()
        .map(|w| {
            f32::from(u8::from(
                !clash_rsmp::dict::DIRECTIONS.contains(&w.as_str()),
            ))
        })
        .collect();
    let out = Dictionaries {
        text_backdoor: Tensor::from_vec(means.rows.clone(), (k, dim), &dev)?,
        text_backdoor_prior: Some(Tensor::from_vec(means.prior(), k, &dev)?),
        text_backdoor_is_landmark: Some(Tensor::from_vec(is_landmark, k, &dev)?),
        ..d
    };
    out.check(cfg)?;
    Ok(out)
}
