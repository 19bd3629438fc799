//! The RSMP network (paper Sec. RSMP a–d, after DUET): text states → (back-door, front-door)
//! → instruction memory; 12 view features + direction embedding → panorama self-attention →
//! (back-door) → local branch over [CLS] + views + this step's candidates; map nodes →
//! (front-door) → global branch with graph-aware self-attention; both cross-attend the
//! instruction; fused logits `B_f = w·F_l + (1 − w)·F_g` over {stop} ∪ nodes (Eq. 7–8).
//!
//! Local tokens carry a navigation-type embedding (view, ghost candidate, way back, stop) and
//! their targets' 7-d graph position features; [CLS] (the stop token) carries the start's
//! position seen from here (DUET's `vp_pos_fts`). A candidate's local logit reaches the map
//! slot of the ghost it went to; candidates that lead back to visited nodes only reach
//! visited slots, which are masked, so ghosts not seen from here get no local term (CLASH's
//! [`vilmodel_scalevln.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/models/etp/vilmodel_scalevln.py); DUET instead gave them the way-back sum, which adds the local
//! head's bias once per way-back candidate). [`Rsmp::losses`] trains the fused, global and
//! local outputs (DUET's three losses).

use crate::layers::{
    key_bias, ln, BackDoor, CrossLayer, FrontDoor, Gate, KeysValues, LayerNorm, ScoreHead,
    SelfLayer, ViewBackDoor,
};
use candle_core::{DType, Device, Module, Result, Tensor, D};
use candle_nn::{embedding, Embedding, VarBuilder};
use clash_nn::{linear, Linear};
use serde::{Deserialize, Serialize};

/// Which causal modules are on (each can be switched off, paper Table "causal learning").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CausalConfig {
    /// Back-door over the text confounder dictionary (keyword / direction embeddings).
    pub text_backdoor: bool,
    /// Back-door over the visual confounder dictionary (room-type prototypes).
    pub visual_backdoor: bool,
    /// Front-door over the K-means dictionaries of text, view and node features.
    pub frontdoor: bool,
    /// K-means clusters per front-door dictionary (CLASH: 24).
    pub frontdoor_clusters: usize,
    /// CLASH's gates ([`crate::layers::Gate`]): each module's output is blended with its input
    /// by a learned sigmoid gate, and the text back-door and front-door run side by side on
    /// the same states, their outputs summed before the gate. Off: the modules are chained
    /// and replace their input (every checkpoint before the gates, whose configs lack it).
    #[serde(default)]
    pub gated: bool,
    /// Where the visual back-door acts ([`VisualBackdoorAt`]); configs without the field:
    /// after the panorama encoder.
    #[serde(default, skip_serializing_if = "VisualBackdoorAt::is_default")]
    pub visual_backdoor_at: VisualBackdoorAt,
    /// CLASH's text back-door: one attention over the direction rows of the dictionary and
    /// another over its landmark rows ([`Dictionaries::text_backdoor_is_landmark`]), their
    /// outputs summed (with the front-door's) before the gate, as the released
    /// [`vilmodel_scalevln.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/models/etp/vilmodel_scalevln.py)'s
    /// `LanguageEncoder` does (`z_direc_cross_attn`, `z_landm_cross_attn`). Needs `gated`.
    /// Off (configs without the field): one attention over all rows.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub split_text_backdoor: bool,
}

/// Where the visual back-door acts, and how.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum VisualBackdoorAt {
    /// Attention from each encoded view to the room-type dictionary, after the panorama
    /// encoder (every checkpoint so far).
    #[default]
    Panorama,
    /// CLASH's: the prior-weighted mean of the room-type dictionary added to every view's
    /// embedding before the panorama encoder ([`crate::layers::ViewBackDoor`]; ungated, as
    /// in CLASH).
    Views,
}

impl VisualBackdoorAt {
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl CausalConfig {
    pub fn all(on: bool) -> Self {
        Self {
            text_backdoor: on,
            visual_backdoor: on,
            frontdoor: on,
            frontdoor_clusters: 24,
            gated: false,
            visual_backdoor_at: VisualBackdoorAt::Panorama,
            split_text_backdoor: false,
        }
    }
}

/// Sizes and switches, stored as `config.json` beside the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RsmpConfig {
    pub hidden: usize,
    pub heads: usize,
    pub intermediate: usize,
    /// Hidden size of the (frozen) text encoder's token states.
    pub text_dim: usize,
    /// Trainable self-attention layers over the text encoder's states.
    pub text_layers: usize,
    /// Size of one view's raw feature (visual encoder output + pooled depth).
    pub view_dim: usize,
    pub views: usize,
    pub pano_layers: usize,
    /// Cross-modal layers of each branch (local and global have their own).
    pub cross_layers: usize,
    /// Step embedding size (steps above it share the last row).
    pub max_steps: usize,
    pub max_text_len: usize,
    pub dropout: f64,
    /// Dropout on the raw view features while training (ETPNav's env_dropout).
    pub feature_dropout: f64,
    pub causal: CausalConfig,
    pub local_branch: bool,
    pub global_branch: bool,
    /// An instruction–path matching head on the two branches' [CLS] states (training's
    /// auxiliary task, `RsmpTrainConfig::match_weight`; not used to act). Checkpoints without
    /// the field have none.
    #[serde(default)]
    pub match_head: bool,
    /// Behaviours that issue 11's fixes replaced, kept only to measure what each fix did
    /// (`clash train rsmp --revert`, docs/rsmp.md "What each fix did"). All off in every
    /// shipped checkpoint, whose `config.json` has no such field.
    #[serde(default, skip_serializing_if = "Reverted::is_none")]
    pub reverted: Reverted,
    /// How a ghost seen from here takes its candidates' local logits ([`CandidateLogits`]).
    #[serde(default)]
    pub candidate_logits: CandidateLogits,
}

/// How the local logits of the candidates that went to one ghost become that ghost's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum CandidateLogits {
    /// Their mean (every checkpoint so far; configs without the field).
    #[default]
    Mean,
    /// Their sum, as CLASH's released [`vilmodel_scalevln.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/models/etp/vilmodel_scalevln.py) does.
    Sum,
}

/// The network's half of [`RsmpConfig::reverted`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Reverted {
    /// DUET's way-back rule: every ghost not seen from here gets the *sum* of the way-back
    /// candidates' local logits, and candidate tokens get no navigation-type embedding
    /// (fix 1; CLASH gives unseen ghosts no local term).
    pub duet_way_back: bool,
    /// Candidate tokens carry only sin/cos/distance, not the 7-d graph position features of
    /// their map slot (fix 7).
    pub no_candidate_graph_position: bool,
}

impl Reverted {
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }
}

impl RsmpConfig {
    /// The model trained and shipped here.
    pub fn tiny(view_dim: usize, text_dim: usize) -> Self {
        Self {
            hidden: 128,
            heads: 4,
            intermediate: 256,
            text_dim,
            text_layers: 0,
            view_dim,
            views: 12,
            pano_layers: 1,
            cross_layers: 2,
            max_steps: 16,
            max_text_len: 80,
            dropout: 0.1,
            feature_dropout: 0.2,
            causal: CausalConfig::all(true),
            local_branch: true,
            global_branch: true,
            match_head: false,
            reverted: Reverted::default(),
            candidate_logits: CandidateLogits::Mean,
        }
    }

    /// DUET's shapes (768 hidden, 12 heads, 3072 intermediate; 2 panorama and 4 cross-modal
    /// layers), so converted checkpoints of the published models fit. DUET's 9 text layers
    /// are the text encoder itself here (a 9-layer BERT, `text_dim` 768).
    pub fn base(view_dim: usize) -> Self {
        Self {
            hidden: 768,
            heads: 12,
            intermediate: 3072,
            text_dim: 768,
            text_layers: 0,
            view_dim,
            views: 12,
            pano_layers: 2,
            cross_layers: 4,
            max_steps: 100,
            max_text_len: 80,
            dropout: 0.1,
            feature_dropout: 0.3,
            causal: CausalConfig::all(true),
            local_branch: true,
            global_branch: true,
            match_head: false,
            reverted: Reverted::default(),
            candidate_logits: CandidateLogits::Mean,
        }
    }

    /// This configuration with DUET's sizes ([`RsmpConfig::base`]: hidden, heads,
    /// intermediate, panorama and cross-modal layers) and every other choice kept.
    #[must_use]
    pub fn with_base_sizes(self) -> Self {
        let b = Self::base(self.view_dim);
        Self {
            hidden: b.hidden,
            heads: b.heads,
            intermediate: b.intermediate,
            pano_layers: b.pano_layers,
            cross_layers: b.cross_layers,
            ..self
        }
    }

    pub fn validate(&self) -> std::result::Result<(), crate::RsmpError> {
        use crate::RsmpError::Config;
        if self.heads == 0 || !self.hidden.is_multiple_of(self.heads) {
            return Err(Config(format!(
                "hidden {} must be a multiple of heads {}",
                self.hidden, self.heads
            )));
        }
        if !self.local_branch && !self.global_branch {
            return Err(Config(
                "at least one of local_branch and global_branch must be on".into(),
            ));
        }
        if self.views == 0 || self.view_dim == 0 || self.text_dim == 0 {
            return Err(Config(
                "views, view_dim and text_dim must be positive".into(),
            ));
        }
        if self.causal.frontdoor && self.causal.frontdoor_clusters == 0 {
            return Err(Config("frontdoor_clusters must be positive".into()));
        }
        let panorama = clash_core::SensorConfig::default().num_views;
        if self.views != panorama {
            return Err(Config(format!(
                "views {} but the agent's panorama has {panorama} views",
                self.views
            )));
        }
        for (name, p) in [
            ("dropout", self.dropout),
            ("feature_dropout", self.feature_dropout),
        ] {
            if !(p.is_finite() && (0.0..1.0).contains(&p)) {
                return Err(Config(format!("{name} {p} must lie in [0, 1)")));
            }
        }
        if self.max_text_len == 0 || self.max_steps == 0 || self.intermediate == 0 {
            return Err(Config(format!(
                "max_text_len ({}), max_steps ({}) and intermediate ({}) must be positive",
                self.max_text_len, self.max_steps, self.intermediate
            )));
        }
        if self.cross_layers == 0 {
            return Err(Config("cross_layers must be at least 1".into()));
        }
        if self.causal.split_text_backdoor && !(self.causal.gated && self.causal.text_backdoor) {
            return Err(Config(
                "split_text_backdoor sums the direction and landmark attentions before the text gate: it needs causal.gated and causal.text_backdoor".into(),
            ));
        }
        if self.match_head && !(self.local_branch && self.global_branch) {
            return Err(Config(
                "match_head reads both branches' [CLS] states: it needs local_branch and global_branch".into(),
            ));
        }
        Ok(())
    }
}

/// The confounder dictionaries (constants built from the training split, not trained).
#[derive(Debug, Clone)]
pub struct Dictionaries {
    /// `[K_t, text_dim]`: embeddings of direction and landmark keywords.
    pub text_backdoor: Tensor,
    /// `[K_r, view_dim]`: mean view feature per room type.
    pub visual_backdoor: Tensor,
    /// `[24, text_dim]`, `[24, view_dim]`, `[24, view_dim]`: K-means centres of token,
    /// view and map-node features.
    pub text_frontdoor: Tensor,
    pub view_frontdoor: Tensor,
    pub node_frontdoor: Tensor,
    /// `[K_t]`: P(z) of each text back-door entry (GOAT's word frequencies; `clash train
    /// rsmp --text-dicts contextual`), entering the back-door attention as log P(z) on its
    /// logits, so the attention weights are ∝ P(z)·exp(q·k). `None`: uniform (dictionaries
    /// written without it).
    pub text_backdoor_prior: Option<Tensor>,
    /// `[K_r]`: P(z) of each room type (its share of the CNN's training views, Laplace
    /// smoothed), which the views back-door ([`VisualBackdoorAt::Views`]) weighs the room
    /// prototypes by. `None`: uniform.
    pub visual_backdoor_prior: Option<Tensor>,
    /// `[K_t]`: 1 on the landmark rows of the text back-door dictionary, 0 on its direction
    /// rows (`--text-dicts contextual` writes it), which the split text back-door
    /// ([`CausalConfig::split_text_backdoor`]) attends to separately. `None`: no split known.
    pub text_backdoor_is_landmark: Option<Tensor>,
}

impl Dictionaries {
    pub const NAMES: [&'static str; 5] = [
        "text_backdoor",
        "visual_backdoor",
        "text_frontdoor",
        "view_frontdoor",
        "node_frontdoor",
    ];

    /// Zero dictionaries of the right widths (tests, benchmarks, untrained models).
    pub fn zeros(cfg: &RsmpConfig, dev: &Device) -> Result<Self> {
        let k = cfg.causal.frontdoor_clusters.max(1);
        Ok(Self {
            text_backdoor: Tensor::zeros((8, cfg.text_dim), DType::F32, dev)?,
            visual_backdoor: Tensor::zeros((9, cfg.view_dim), DType::F32, dev)?,
            text_frontdoor: Tensor::zeros((k, cfg.text_dim), DType::F32, dev)?,
            view_frontdoor: Tensor::zeros((k, cfg.view_dim), DType::F32, dev)?,
            node_frontdoor: Tensor::zeros((k, cfg.view_dim), DType::F32, dev)?,
            text_backdoor_prior: None,
            visual_backdoor_prior: None,
            // Half the rows of each kind, so that a split network runs on zeros too.
            text_backdoor_is_landmark: cfg
                .causal
                .split_text_backdoor
                .then(|| Tensor::from_vec(vec![0f32, 0., 0., 0., 1., 1., 1., 1.], 8, dev))
                .transpose()?,
        })
    }

    pub fn to_map(&self) -> std::collections::HashMap<String, Tensor> {
        let mut m: std::collections::HashMap<String, Tensor> = [
            ("text_backdoor", &self.text_backdoor),
            ("visual_backdoor", &self.visual_backdoor),
            ("text_frontdoor", &self.text_frontdoor),
            ("view_frontdoor", &self.view_frontdoor),
            ("node_frontdoor", &self.node_frontdoor),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
        if let Some(p) = &self.text_backdoor_prior {
            m.insert(Self::TEXT_PRIOR.to_string(), p.clone());
        }
        if let Some(p) = &self.visual_backdoor_prior {
            m.insert(Self::VISUAL_PRIOR.to_string(), p.clone());
        }
        if let Some(k) = &self.text_backdoor_is_landmark {
            m.insert(Self::TEXT_IS_LANDMARK.to_string(), k.clone());
        }
        m
    }

    /// The optional tensor of [`Dictionaries::text_backdoor_is_landmark`].
    pub const TEXT_IS_LANDMARK: &'static str = "text_backdoor_is_landmark";

    /// The text back-door's direction rows and landmark rows, each with its `log P(z)`
    /// bias (`None`: uniform), for the split text back-door. Without the landmark mask: an
    /// error naming it.
    pub fn text_backdoor_groups(&self) -> Result<[(Tensor, Option<Tensor>); 2]> {
        let Some(mask) = &self.text_backdoor_is_landmark else {
            return Err(candle_core::Error::Msg(format!(
                "dictionary {}: missing; the split text back-door needs GOAT's contextual dictionary (clash train rsmp --text-dicts contextual)",
                Self::TEXT_IS_LANDMARK
            )));
        };
        let mask = mask.to_dtype(DType::F32)?.to_vec1::<f32>()?;
        let dev = self.text_backdoor.device();
        let log_prior = self.text_backdoor_log_prior()?;
        let group = |landmark: bool| -> Result<(Tensor, Option<Tensor>)> {
            let rows: Vec<u32> = (0..mask.len() as u32)
                .filter(|&i| (mask[i as usize] > 0.5) == landmark)
                .collect();
            let idx = Tensor::new(rows.as_slice(), dev)?;
            let prior = log_prior
                .as_ref()
                .map(|p| p.index_select(&idx, 3))
                .transpose()?;
            Ok((self.text_backdoor.index_select(&idx, 0)?, prior))
        };
        Ok([group(false)?, group(true)?])
    }

    /// The optional tensor of [`Dictionaries::visual_backdoor_prior`].
    pub const VISUAL_PRIOR: &'static str = "visual_backdoor_prior";

    /// The room types' prior, uniform without one.
    pub fn visual_prior(&self) -> Result<Tensor> {
        match &self.visual_backdoor_prior {
            Some(p) => Ok(p.clone()),
            None => {
                let k = self.visual_backdoor.dim(0)?;
                Tensor::full(1.0 / k as f32, k, self.visual_backdoor.device())
            }
        }
    }

    /// The optional tensor of [`Dictionaries::text_backdoor_prior`].
    pub const TEXT_PRIOR: &'static str = "text_backdoor_prior";

    /// `log P(z)` of the text back-door entries as an additive attention bias `[1, 1, 1, K]`.
    pub fn text_backdoor_log_prior(&self) -> Result<Option<Tensor>> {
        self.text_backdoor_prior
            .as_ref()
            .map(|p| {
                let k = p.dim(0)?;
                p.clamp(1e-12, 1.0)?.log()?.reshape((1, 1, 1, k))
            })
            .transpose()
    }

    /// Check widths against the config; the error names the dictionary.
    pub fn check(&self, cfg: &RsmpConfig) -> std::result::Result<(), crate::RsmpError> {
        let want = [
            ("text_backdoor", &self.text_backdoor, cfg.text_dim),
            ("visual_backdoor", &self.visual_backdoor, cfg.view_dim),
            ("text_frontdoor", &self.text_frontdoor, cfg.text_dim),
            ("view_frontdoor", &self.view_frontdoor, cfg.view_dim),
            ("node_frontdoor", &self.node_frontdoor, cfg.view_dim),
        ];
        for (name, t, dim) in want {
            let dims = t.dims();
            if dims.len() != 2 || dims[1] != dim || dims[0] == 0 {
                return Err(crate::RsmpError::Config(format!(
                    "dictionary {name} has shape {dims:?}, expected [K, {dim}]"
                )));
            }
        }
        let priors = [
            (
                Self::TEXT_PRIOR,
                &self.text_backdoor_prior,
                &self.text_backdoor,
            ),
            (
                Self::VISUAL_PRIOR,
                &self.visual_backdoor_prior,
                &self.visual_backdoor,
            ),
        ];
        for (name, prior, dict) in priors {
            let Some(p) = prior else { continue };
            let k = dict.dims()[0];
            let bad = |why: String| crate::RsmpError::Config(format!("dictionary {name}: {why}"));
            if p.dims() != [k] {
                return Err(bad(format!(
                    "shape {:?}, expected [{k}] (one per dictionary row)",
                    p.dims()
                )));
            }
            let v = p
                .to_dtype(DType::F32)
                .and_then(|p| p.to_vec1::<f32>())
                .map_err(|e| bad(e.to_string()))?;
            if v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
                return Err(bad("every P(z) must be positive and finite".into()));
            }
        }
        self.check_landmark_mask(cfg)
    }

    /// [`Dictionaries::check`], and everything the network reads present: the landmark mask
    /// for the split text back-door (a trainer may still be about to build it, so `check`
    /// alone lets it be missing).
    pub fn check_complete(&self, cfg: &RsmpConfig) -> std::result::Result<(), crate::RsmpError> {
        self.check(cfg)?;
        if cfg.causal.split_text_backdoor && self.text_backdoor_is_landmark.is_none() {
            return Err(crate::RsmpError::Config(format!(
                "dictionary {}: missing; the split text back-door needs GOAT's contextual dictionary (clash train rsmp --text-dicts contextual)",
                Self::TEXT_IS_LANDMARK
            )));
        }
        Ok(())
    }

    /// A landmark mask, where there is one, is 0/1, one entry per row, and for the split
    /// text back-door has rows of both kinds.
    fn check_landmark_mask(&self, cfg: &RsmpConfig) -> std::result::Result<(), crate::RsmpError> {
        let name = Self::TEXT_IS_LANDMARK;
        let bad = |why: String| crate::RsmpError::Config(format!("dictionary {name}: {why}"));
        let Some(m) = &self.text_backdoor_is_landmark else {
            return Ok(());
        };
        let k = self.text_backdoor.dims()[0];
        if m.dims() != [k] {
            return Err(bad(format!(
                "shape {:?}, expected [{k}] (one per text back-door row)",
                m.dims()
            )));
        }
        let v = m
            .to_dtype(DType::F32)
            .and_then(|m| m.to_vec1::<f32>())
            .map_err(|e| bad(e.to_string()))?;
        if v.iter().any(|&x| x != 0.0 && x != 1.0) {
            return Err(bad(
                "every entry must be 0 (direction) or 1 (landmark)".into()
            ));
        }
        let landmarks = v.iter().filter(|&&x| x == 1.0).count();
        if cfg.causal.split_text_backdoor && (landmarks == 0 || landmarks == k) {
            return Err(bad(format!(
                "{landmarks} of {k} rows are landmarks; the split text back-door needs rows of both kinds"
            )));
        }
        Ok(())
    }
}

/// One padded batch of decision steps (see [`crate::sample::collate`]).
#[derive(Debug, Clone)]
pub struct Batch {
    /// `[B, Lt, text_dim]`, `[B, Lt]`.
    pub text: Tensor,
    pub text_mask: Tensor,
    /// `[B, V, view_dim]`, `[B, V, 4]` (sin/cos heading, sin/cos elevation).
    pub views: Tensor,
    pub view_dir: Tensor,
    /// `[B, C, V]`: each candidate's view as linear-interpolation weights over the views.
    pub cand_interp: Tensor,
    /// `[B, C, 10]`: sin, cos of the relative heading, distance / 3 m, then the 7-d graph
    /// position features of the map slot it went to.
    pub cand_pos: Tensor,
    /// `[B, C]`.
    pub cand_mask: Tensor,
    /// `[B, C]` u32 navigation types ([`NavType`]): ghost candidate or way back (padding 0).
    pub cand_type: Tensor,
    /// `[B, C, N]`: 1 where candidate c went to ghost node n.
    pub cand_to_node: Tensor,
    /// `[B, 7]`: the start node's position features seen from here.
    pub start_pos: Tensor,
    /// `[B, N, view_dim]`, `[B, N, 7]`, `[B, N]` u32 step ids, `[B, N]` u32 types
    /// (1 visited, 2 ghost, 0 padding), `[B, N]` mask.
    pub node_feat: Tensor,
    pub node_pos: Tensor,
    pub node_step: Tensor,
    pub node_type: Tensor,
    pub node_mask: Tensor,
    /// `[B, 1+N, 1+N]`: shortest-path distances / 10 m (slot 0 is [CLS]/stop).
    pub pair_dist: Tensor,
    /// `[B, 1+N]`: 1 for selectable slots (stop and ghosts), 0 for visited and padding.
    pub nav_mask: Tensor,
}

impl Batch {
    /// Every field with its name (as `benches/duet_torch.py` reads them).
    pub fn named_tensors(&self) -> [(&'static str, &Tensor); 17] {
        [
            ("text", &self.text),
            ("text_mask", &self.text_mask),
            ("views", &self.views),
            ("view_dir", &self.view_dir),
            ("cand_interp", &self.cand_interp),
            ("cand_pos", &self.cand_pos),
            ("cand_mask", &self.cand_mask),
            ("cand_type", &self.cand_type),
            ("cand_to_node", &self.cand_to_node),
            ("start_pos", &self.start_pos),
            ("node_feat", &self.node_feat),
            ("node_pos", &self.node_pos),
            ("node_step", &self.node_step),
            ("node_type", &self.node_type),
            ("node_mask", &self.node_mask),
            ("pair_dist", &self.pair_dist),
            ("nav_mask", &self.nav_mask),
        ]
    }
}

/// Navigation type of a local-branch token (the `nav_type` embedding's rows).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum NavType {
    /// One of the panorama's views.
    View = 0,
    /// A candidate that created or merged into a ghost.
    Ghost = 1,
    /// A candidate that localised to a visited node.
    WayBack = 2,
    /// The [CLS] token, whose logit is the local stop score.
    Stop = 3,
}

/// The instruction's part of the network, computed once per episode
/// ([`Rsmp::instruction_memory`]).
#[derive(Debug, Clone)]
pub struct InstructionMemory {
    /// `[B, Lt, H]`: the instruction states after the back-door and front-door modules.
    pub states: Tensor,
    /// `[B, 1, 1, Lt]`: the additive attention bias of the padding.
    pub bias: Tensor,
    /// Keys and values of each local, then global, cross-modal layer.
    local_kv: Vec<KeysValues>,
    global_kv: Vec<KeysValues>,
    /// Keys and values of the confounder dictionaries that the step's visual back-door and
    /// the local and global front-doors attend to: constants of the network, so with the
    /// instruction they are computed once per episode (`None` where the module is off).
    visual_backdoor_kv: Option<KeysValues>,
    /// The views back-door's adjustment ([`VisualBackdoorAt::Views`]; `[1, 1, H]`).
    view_backdoor: Option<Tensor>,
    view_frontdoor_kv: Option<KeysValues>,
    node_frontdoor_kv: Option<KeysValues>,
}

/// What a forward pass returns.
#[derive(Debug, Clone)]
pub struct RsmpOutput {
    /// `[B, 1+N]` fused logits (slot 0 = stop), masked slots at −1e9.
    pub fused: Tensor,
    /// `[B, 1+N]` global-branch logits.
    pub global: Tensor,
    /// `[B, 1+N]` local-branch logits mapped onto the map slots.
    pub local: Tensor,
    /// `[B, 1+C]` local-branch logits over its own tokens: stop, then this step's candidates
    /// (padding at −1e9); zeros without the local branch.
    pub local_tokens: Tensor,
    /// `[B]` fusion weight w of the local branch.
    pub fusion_weight: Tensor,
    /// `[B]` logit that the instruction describes this episode (`match_head` only).
    pub match_logit: Option<Tensor>,
}

/// Training targets of one batch ([`crate::sample::targets`]).
#[derive(Debug, Clone)]
pub struct Targets {
    /// `[B]` u32: the teacher's map slot (0 = stop).
    pub slot: Tensor,
    /// `[B]` u32: the teacher's local token (0 = stop, 1 + c = candidate c).
    pub local: Tensor,
    /// `[B]` f32: 1 where the teacher's ghost is one of this step's candidates (or it stops).
    pub local_valid: Tensor,
    /// `[B]` f32 per-sample loss weights (DAgger: teacher-forced rollouts weigh less).
    pub weight: Tensor,
}

/// The three losses and their sum.
#[derive(Debug, Clone)]
pub struct Losses {
    pub total: Tensor,
    pub fused: Tensor,
    pub global: Tensor,
    pub local: Tensor,
}

/// The network.
#[derive(Debug, Clone)]
pub struct Rsmp {
    pub config: RsmpConfig,
    text_proj: Linear,
    text_ln: LayerNorm,
    text_layers: Vec<SelfLayer>,
    text_bd: BackDoor,
    /// The landmark attention of [`CausalConfig::split_text_backdoor`] (`text_bd` then
    /// attends to the direction rows).
    text_bd_landmark: Option<BackDoor>,
    view_proj: Linear,
    dir_proj: Linear,
    view_ln: LayerNorm,
    pano_layers: Vec<SelfLayer>,
    /// [`VisualBackdoorAt::Panorama`]'s module (made whether or not the module is on, as
    /// every checkpoint has it).
    vis_bd: Option<BackDoor>,
    /// [`VisualBackdoorAt::Views`]'s.
    view_bd: Option<ViewBackDoor>,
    local_cls: Tensor,
    nav_type: Embedding,
    cand_pos: Linear,
    start_pos: Linear,
    local_layers: Vec<CrossLayer>,
    local_head: ScoreHead,
    node_proj: Linear,
    node_pos: Linear,
    step_emb: Embedding,
    type_emb: Embedding,
    node_ln: LayerNorm,
    graph_bias: Linear,
    global_layers: Vec<CrossLayer>,
    global_head: ScoreHead,
    fd_text: FrontDoor,
    fd_view: FrontDoor,
    fd_node: FrontDoor,
    fuse: Linear,
    match_head: Option<Linear>,
    /// With `causal.gated`.
    gates: Option<CausalGates>,
}

/// The gates of `causal.gated`, one per place a causal module acts.
#[derive(Debug, Clone)]
struct CausalGates {
    text: Gate,
    /// On the panorama's back-door (CLASH's views back-door has none).
    visual: Option<Gate>,
    view_frontdoor: Gate,
    node_frontdoor: Gate,
}

impl CausalGates {
    fn new(h: usize, at: VisualBackdoorAt, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            text: Gate::new(h, vb.pp("text"))?,
            visual: match at {
                VisualBackdoorAt::Panorama => Some(Gate::new(h, vb.pp("visual"))?),
                VisualBackdoorAt::Views => None,
            },
            view_frontdoor: Gate::new(h, vb.pp("view_frontdoor"))?,
            node_frontdoor: Gate::new(h, vb.pp("node_frontdoor"))?,
        })
    }
}

const NEG: f64 = -1e9;

impl Rsmp {
    pub fn new(config: &RsmpConfig, vb: VarBuilder) -> Result<Self> {
        config.validate().map_err(candle_core::Error::wrap)?;
        let c = config;
        let (h, nh, inter, p) = (c.hidden, c.heads, c.intermediate, c.dropout);
        let layers = |n: usize, prefix: &str| -> Result<Vec<SelfLayer>> {
            (0..n)
                .map(|i| SelfLayer::new(h, nh, inter, p, vb.pp(format!("{prefix}.{i}"))))
                .collect()
        };
        let cross = |n: usize, prefix: &str| -> Result<Vec<CrossLayer>> {
            (0..n)
                .map(|i| CrossLayer::new(h, nh, inter, p, vb.pp(format!("{prefix}.{i}"))))
                .collect()
        };
        Ok(Self {
            config: c.clone(),
            text_proj: linear(c.text_dim, h, vb.pp("text_proj"))?,
            text_ln: ln(h, vb.pp("text_ln"))?,
            text_layers: layers(c.text_layers, "text_layers")?,
            text_bd: BackDoor::new(h, c.text_dim, nh, vb.pp("text_backdoor"))?,
            text_bd_landmark: c
                .causal
                .split_text_backdoor
                .then(|| BackDoor::new(h, c.text_dim, nh, vb.pp("text_backdoor_landmark")))
                .transpose()?,
            view_proj: linear(c.view_dim, h, vb.pp("view_proj"))?,
            dir_proj: linear(4, h, vb.pp("dir_proj"))?,
            view_ln: ln(h, vb.pp("view_ln"))?,
            pano_layers: layers(c.pano_layers, "pano_layers")?,
            vis_bd: match c.causal.visual_backdoor_at {
                VisualBackdoorAt::Panorama => {
                    Some(BackDoor::new(h, c.view_dim, nh, vb.pp("visual_backdoor"))?)
                }
                VisualBackdoorAt::Views => None,
            },
            view_bd: match c.causal.visual_backdoor_at {
                VisualBackdoorAt::Views => {
                    Some(ViewBackDoor::new(h, c.view_dim, vb.pp("view_backdoor"))?)
                }
                VisualBackdoorAt::Panorama => None,
            },
            local_cls: vb.get_with_hints(
                h,
                "local_cls",
                candle_nn::init::DEFAULT_KAIMING_NORMAL,
            )?,
            nav_type: embedding(4, h, vb.pp("nav_type"))?,
            cand_pos: linear(10, h, vb.pp("cand_pos"))?,
            start_pos: linear(7, h, vb.pp("start_pos"))?,
            local_layers: cross(c.cross_layers, "local_layers")?,
            local_head: ScoreHead::new(h, vb.pp("local_head"))?,
            node_proj: linear(c.view_dim, h, vb.pp("node_proj"))?,
            node_pos: linear(7, h, vb.pp("node_pos"))?,
            step_emb: embedding(c.max_steps.max(1), h, vb.pp("step_emb"))?,
            type_emb: embedding(3, h, vb.pp("type_emb"))?,
            node_ln: ln(h, vb.pp("node_ln"))?,
            graph_bias: linear(1, 1, vb.pp("graph_bias"))?,
            global_layers: cross(c.cross_layers, "global_layers")?,
            global_head: ScoreHead::new(h, vb.pp("global_head"))?,
            fd_text: FrontDoor::new(h, c.text_dim, nh, vb.pp("frontdoor_text"))?,
            fd_view: FrontDoor::new(h, c.view_dim, nh, vb.pp("frontdoor_view"))?,
            fd_node: FrontDoor::new(h, c.view_dim, nh, vb.pp("frontdoor_node"))?,
            fuse: linear(2 * h, 1, vb.pp("fuse"))?,
            match_head: if c.match_head {
                Some(linear(2 * h, 1, vb.pp("match_head"))?)
            } else {
                None
            },
            gates: if c.causal.gated {
                Some(CausalGates::new(
                    h,
                    c.causal.visual_backdoor_at,
                    vb.pp("gate"),
                )?)
            } else {
                None
            },
        })
    }

    /// A causal module's output `adjusted` of input `x`: through its gate with `causal.gated`,
    /// as it is otherwise.
    fn gated(
        &self,
        which: impl Fn(&CausalGates) -> &Gate,
        x: &Tensor,
        adjusted: Tensor,
    ) -> Result<Tensor> {
        match &self.gates {
            Some(g) => which(g).forward(x, &adjusted),
            None => Ok(adjusted),
        }
    }

    /// One forward pass: the instruction branch ([`Rsmp::instruction_memory`]) and then the
    /// decision step ([`Rsmp::step`]), as in training.
    pub fn forward(&self, b: &Batch, dicts: &Dictionaries, train: bool) -> Result<RsmpOutput> {
        let memory = self.instruction_memory(&b.text, &b.text_mask, dicts, train)?;
        self.step(b, &memory, train)
    }

    /// Everything that depends on the instruction alone: its states after the projection and
    /// the causal modules, the attention bias of its padding, and each cross-modal layer's
    /// keys and values over it; and, with them, the keys and values of the confounder
    /// dictionaries the step attends to (constants of the network). Constant within an
    /// episode, so the agent computes it once per episode (DUET encodes the instruction once
    /// too, but projects its keys and values again in every cross-attention layer at every
    /// step).
    pub fn instruction_memory(
        &self,
        text: &Tensor,
        text_mask: &Tensor,
        dicts: &Dictionaries,
        train: bool,
    ) -> Result<InstructionMemory> {
        let c = &self.config;
        // a. Language: Q_s, then G_s = LN[ψ_s(BA(Q_s, Z_k))], then R_s = FA(G_s, Z_us).
        let text_bias = key_bias(text_mask)?;
        let mut t = self.text_ln.forward(&self.text_proj.forward(text)?)?;
        for l in &self.text_layers {
            t = l.forward(&t, Some(&text_bias), train)?;
        }
        let bd = |t: &Tensor| self.text_backdoor(t, dicts);
        let fd = |t: &Tensor| {
            self.fd_text
                .forward(t, &dicts.text_frontdoor, Some(&text_bias))
        };
        match &self.gates {
            // Side by side on the same states, summed, then gated.
            Some(g) if c.causal.text_backdoor || c.causal.frontdoor => {
                let adjusted = match (c.causal.text_backdoor, c.causal.frontdoor) {
                    (true, true) => (bd(&t)? + fd(&t)?)?,
                    (true, false) => bd(&t)?,
                    _ => fd(&t)?,
                };
                t = g.text.forward(&t, &adjusted)?;
            }
            _ => {
                if c.causal.text_backdoor {
                    t = bd(&t)?;
                }
                if c.causal.frontdoor {
                    t = fd(&t)?;
                }
            }
        }
        let kv = |layers: &[CrossLayer], on: bool| -> Result<Vec<KeysValues>> {
            if !on {
                return Ok(Vec::new());
            }
            layers.iter().map(|l| l.text_kv(&t)).collect()
        };
        let b = t.dim(0)?;
        let fd = c.causal.frontdoor;
        Ok(InstructionMemory {
            local_kv: kv(&self.local_layers, c.local_branch)?,
            global_kv: kv(&self.global_layers, c.global_branch)?,
            visual_backdoor_kv: match (&self.vis_bd, c.causal.visual_backdoor) {
                (Some(bd), true) => Some(bd.dict_kv(&dicts.visual_backdoor, b)?),
                _ => None,
            },
            view_backdoor: match (&self.view_bd, c.causal.visual_backdoor) {
                (Some(bd), true) => {
                    Some(bd.adjustment(&dicts.visual_backdoor, &dicts.visual_prior()?)?)
                }
                _ => None,
            },
            view_frontdoor_kv: (fd && c.local_branch)
                .then(|| self.fd_view.dict_kv(&dicts.view_frontdoor, b))
                .transpose()?,
            node_frontdoor_kv: (fd && c.global_branch)
                .then(|| self.fd_node.dict_kv(&dicts.node_frontdoor, b))
                .transpose()?,
            states: t,
            bias: text_bias,
        })
    }

    /// The text back-door on the states `t`: one attention over the whole dictionary, or
    /// with [`CausalConfig::split_text_backdoor`] the sum of the direction attention's and
    /// the landmark attention's outputs, each over its own rows and prior.
    fn text_backdoor(&self, t: &Tensor, dicts: &Dictionaries) -> Result<Tensor> {
        let Some(landmark) = &self.text_bd_landmark else {
            let prior = dicts.text_backdoor_log_prior()?;
            return self
                .text_bd
                .forward(t, &dicts.text_backdoor, prior.as_ref());
        };
        let [(dir, dir_prior), (land, land_prior)] = dicts.text_backdoor_groups()?;
        self.text_bd.forward(t, &dir, dir_prior.as_ref())?
            + landmark.forward(t, &land, land_prior.as_ref())?
    }

    /// One decision step given its instruction's memory (`b.text` is not read; the
    /// dictionaries enter through the memory).
    pub fn step(&self, b: &Batch, memory: &InstructionMemory, train: bool) -> Result<RsmpOutput> {
        let c = &self.config;
        let bsz = b.views.dim(0)?;
        self.check_memory(memory, bsz)?;
        let v = self.panorama(b, memory, train)?;
        let local = if c.local_branch {
            Some(self.local_branch(&v, b, memory, train)?)
        } else {
            None
        };
        let global = if c.global_branch {
            Some(self.global_branch(b, memory, train)?)
        } else {
            None
        };
        let dev = v.device().clone();
        let nc = b.cand_mask.dim(1)?;
        let nn = b.node_mask.dim(1)?;
        let local_slots = local.as_ref().map(|l| self.local_slots(l, b)).transpose()?;
        let local_tokens = match &local {
            Some(l) => {
                let pad = ((&b.cand_mask - 1.0)? * -NEG)?;
                Tensor::cat(&[&l.stop, &(&l.cand_logits + pad)?], 1)?
            }
            None => Tensor::zeros((bsz, 1 + nc), DType::F32, &dev)?,
        };
        let zeros = Tensor::zeros((bsz, 1 + nn), DType::F32, &dev)?;
        let mut match_logit = None;
        let (fused, w) = match (&global, &local, &local_slots) {
            (Some(g), Some(lo), Some(l)) => {
                let cls = Tensor::cat(&[&g.cls, &lo.cls], 1)?;
                if let Some(m) = &self.match_head {
                    match_logit = Some(m.forward(&cls)?.squeeze(1)?);
                }
                // w weighs the local branch (paper Eq. 7: B_f = w·F_l + (1 − w)·F_g).
                let w = candle_nn::ops::sigmoid(&self.fuse.forward(&cls)?)?;
                let fused = (l.broadcast_mul(&w)? + g.logits.broadcast_mul(&(1.0 - &w)?)?)?;
                (fused, w.squeeze(1)?)
            }
            (Some(g), _, None) => (g.logits.clone(), Tensor::zeros(bsz, DType::F32, &dev)?),
            (None, _, Some(l)) => (l.clone(), Tensor::ones(bsz, DType::F32, &dev)?),
            (_, None, Some(_)) => candle_core::bail!("internal: local slots without the branch"),
            (None, _, None) => candle_core::bail!("no branch is on"),
        };
        let masked = (fused + ((&b.nav_mask - 1.0)? * -NEG)?)?;
        Ok(RsmpOutput {
            fused: masked,
            global: global.map_or_else(|| zeros.clone(), |g| g.logits),
            local: local_slots.unwrap_or(zeros),
            local_tokens,
            fusion_weight: w,
            match_logit,
        })
    }

    /// The memory was made by this network for a batch of `bsz`.
    fn check_memory(&self, memory: &InstructionMemory, bsz: usize) -> Result<()> {
        let c = &self.config;
        if memory.states.dim(0)? != bsz {
            candle_core::bail!(
                "instruction memory holds {} instructions for a batch of {bsz}",
                memory.states.dim(0)?
            );
        }
        let layers = |on: bool, n: usize| if on { n } else { 0 };
        if memory.local_kv.len() != layers(c.local_branch, self.local_layers.len())
            || memory.global_kv.len() != layers(c.global_branch, self.global_layers.len())
        {
            candle_core::bail!(
                "instruction memory has keys/values for {} local and {} global layers, this network {} and {}: it was made by another network",
                memory.local_kv.len(),
                memory.global_kv.len(),
                self.local_layers.len(),
                self.global_layers.len()
            );
        }
        Ok(())
    }

    /// ETPNav's env_dropout on view features wherever they enter (the panorama and the
    /// map's copies of them), while training.
    fn feature_dropout(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let p = self.config.feature_dropout;
        if train && p > 0.0 {
            crate::dropout::dropout(x, p as f32)
        } else {
            Ok(x.clone())
        }
    }

    /// b. Panorama: Q_v = F_SA(ψ_v(F_V(E)) + φ_d(γ)), then Q̃_v = LN[ψ_r(BA(Q_v, Z_r))].
    fn panorama(&self, b: &Batch, memory: &InstructionMemory, train: bool) -> Result<Tensor> {
        let c = &self.config;
        let views = self.feature_dropout(&b.views, train)?;
        let mut e = self.view_proj.forward(&views)?;
        // CLASH's visual back-door acts here, on each view before the panorama encoder.
        if let (Some(bd), true) = (&self.view_bd, c.causal.visual_backdoor) {
            let adj = memory.view_backdoor.as_ref().ok_or_else(|| {
                candle_core::Error::Msg(
                    "instruction memory lacks the views back-door's adjustment: it was made by another network".into(),
                )
            })?;
            e = bd.apply(&e, adj)?;
        }
        let mut v = self
            .view_ln
            .forward(&(e + self.dir_proj.forward(&b.view_dir)?)?)?;
        for l in &self.pano_layers {
            v = l.forward(&v, None, train)?;
        }
        if let (Some(bd), true) = (&self.vis_bd, c.causal.visual_backdoor) {
            let a = bd.forward_kv(
                &v,
                &dict_kv(&memory.visual_backdoor_kv, "visual back-door")?,
            )?;
            v = match self.gates.as_ref().and_then(|g| g.visual.as_ref()) {
                Some(g) => g.forward(&v, &a)?,
                None => a,
            };
        }
        Ok(v)
    }

    /// c. Local branch: [CLS] + views `v` + candidates (each the view at its heading plus a
    /// location embedding), cross-attending to the instruction.
    fn local_branch(
        &self,
        v: &Tensor,
        b: &Batch,
        memory: &InstructionMemory,
        train: bool,
    ) -> Result<LocalOut> {
        let c = &self.config;
        let (bsz, h) = (b.views.dim(0)?, c.hidden);
        let dev = v.device().clone();
        let ones = |n: usize| Tensor::ones((bsz, n), DType::F32, &dev);
        let nv = v.dim(1)?;
        let nc = b.cand_mask.dim(1)?;
        let text_bias = &memory.bias;
        let type_ids = Tensor::from_vec(vec![NavType::View as u32, NavType::Stop as u32], 2, &dev)?;
        let types = self.nav_type.forward(&type_ids)?;
        let view_t = v.broadcast_add(&types.get(0)?)?;
        let cand_pos = if c.reverted.no_candidate_graph_position {
            let (bc, ncand, np) = b.cand_pos.dims3()?;
            Tensor::cat(
                &[
                    &b.cand_pos.narrow(2, 0, 3)?,
                    &Tensor::zeros((bc, ncand, np - 3), DType::F32, &dev)?,
                ],
                2,
            )?
        } else {
            b.cand_pos.clone()
        };
        let mut cand_t = (b.cand_interp.matmul(v)? + self.cand_pos.forward(&cand_pos)?)?;
        if !c.reverted.duet_way_back {
            cand_t = (cand_t + self.nav_type.forward(&b.cand_type)?)?;
        }
        let cls = (self
            .local_cls
            .broadcast_add(&types.get(1)?)?
            .reshape((1, 1, h))?
            .broadcast_as((bsz, 1, h))?
            + self.start_pos.forward(&b.start_pos)?.unsqueeze(1)?)?;
        let mut x = Tensor::cat(&[&cls, &view_t, &cand_t], 1)?;
        let mask = Tensor::cat(&[&ones(1 + nv)?, &b.cand_mask], 1)?;
        let bias = key_bias(&mask)?;
        if c.causal.frontdoor {
            let a = self.fd_view.forward_kv(
                &x,
                &dict_kv(&memory.view_frontdoor_kv, "view front-door")?,
                Some(&bias),
            )?;
            x = self.gated(|g| &g.view_frontdoor, &x, a)?;
        }
        for (l, kv) in self.local_layers.iter().zip(&memory.local_kv) {
            x = l.forward(&x, kv, text_bias, &bias, train)?;
        }
        let logits = self.local_head.forward(&x)?;
        Ok(LocalOut {
            stop: logits.narrow(1, 0, 1)?,
            cand_logits: logits.narrow(1, 1 + nv, nc)?,
            cls: x.narrow(1, 0, 1)?.squeeze(1)?,
        })
    }

    /// The global branch: [CLS] + map nodes, graph-aware self-attention, cross-attending to
    /// the instruction.
    fn global_branch(
        &self,
        b: &Batch,
        memory: &InstructionMemory,
        train: bool,
    ) -> Result<GlobalOut> {
        let c = &self.config;
        let (bsz, h) = (b.views.dim(0)?, c.hidden);
        let dev = b.views.device().clone();
        let ones = |n: usize| Tensor::ones((bsz, n), DType::F32, &dev);
        let text_bias = &memory.bias;
        let mut steps = b.node_step.clamp(0u32, (c.max_steps.max(1) - 1) as u32)?;
        steps = steps.to_dtype(DType::U32)?;
        let nodes = (((self
            .node_proj
            .forward(&self.feature_dropout(&b.node_feat, train)?)?
            + self.node_pos.forward(&b.node_pos)?)?
            + self.step_emb.forward(&steps)?)?
            + self.type_emb.forward(&b.node_type)?)?;
        let nodes = self.node_ln.forward(&nodes)?;
        let cls_type = self
            .type_emb
            .forward(&Tensor::from_vec(vec![0u32], 1, &dev)?)?
            .reshape((1, 1, h))?
            .broadcast_as((bsz, 1, h))?;
        let mut g = Tensor::cat(&[&cls_type, &nodes], 1)?;
        let mask = Tensor::cat(&[&ones(1)?, &b.node_mask], 1)?;
        let kb = key_bias(&mask)?;
        if c.causal.frontdoor {
            let a = self.fd_node.forward_kv(
                &g,
                &dict_kv(&memory.node_frontdoor_kv, "node front-door")?,
                Some(&kb),
            )?;
            g = self.gated(|gates| &gates.node_frontdoor, &g, a)?;
        }
        // DUET: a learned affine of the pairwise distance added to the attention logits.
        let gb = self
            .graph_bias
            .forward(&b.pair_dist.unsqueeze(D::Minus1)?)?
            .squeeze(D::Minus1)?
            .unsqueeze(1)?;
        let bias = gb.broadcast_add(&kb)?;
        for (l, kv) in self.global_layers.iter().zip(&memory.global_kv) {
            g = l.forward(&g, kv, text_bias, &bias, train)?;
        }
        Ok(GlobalOut {
            logits: self.global_head.forward(&g)?,
            cls: g.narrow(1, 0, 1)?.squeeze(1)?,
        })
    }

    /// d. Local candidate logits onto map slots: a ghost seen now takes the mean (or sum,
    /// `candidate_logits`) of its candidates' logits; every other slot gets no local term
    /// (CLASH: the way-back sum goes to visited slots only, and those are masked).
    fn local_slots(&self, l: &LocalOut, b: &Batch) -> Result<Tensor> {
        let c = &self.config;
        let cl = (&l.cand_logits * &b.cand_mask)?;
        let sum = cl.unsqueeze(1)?.matmul(&b.cand_to_node)?.squeeze(1)?;
        let count = b.cand_to_node.sum(1)?;
        let mut nodes = match c.candidate_logits {
            CandidateLogits::Mean => (sum / count.clamp(1.0, f64::MAX)?)?,
            CandidateLogits::Sum => sum,
        };
        if c.reverted.duet_way_back {
            // DUET: a ghost not seen from here takes the sum of the way-back logits.
            let back = b
                .cand_type
                .eq(NavType::WayBack as u32)?
                .to_dtype(DType::F32)?;
            let back_sum = (&cl * back)?.sum_keepdim(1)?;
            let unseen_ghost = (b.node_type.eq(2u32)?.to_dtype(DType::F32)?
                * count.eq(0f32)?.to_dtype(DType::F32)?)?;
            nodes = (nodes + unseen_ghost.broadcast_mul(&back_sum)?)?;
        }
        Tensor::cat(&[&l.stop, &nodes], 1)
    }

    /// DUET's training losses: cross entropy of the fused and of the global logits against
    /// the teacher's slot (visited and padded slots masked), and of the local tokens against
    /// the teacher's candidate where it is one of this step's candidates; each weighted per
    /// sample, the total their sum over the branches that are on.
    pub fn losses(&self, out: &RsmpOutput, b: &Batch, t: &Targets) -> Result<Losses> {
        let fused = masked_cross_entropy(&out.fused, &t.slot, &t.weight)?;
        let zero = Tensor::zeros((), DType::F32, fused.device())?;
        let global = if self.config.global_branch {
            let masked = (&out.global + ((&b.nav_mask - 1.0)? * -NEG)?)?;
            masked_cross_entropy(&masked, &t.slot, &t.weight)?
        } else {
            zero.clone()
        };
        let local = if self.config.local_branch {
            masked_cross_entropy(&out.local_tokens, &t.local, &(&t.weight * &t.local_valid)?)?
        } else {
            zero
        };
        let total = ((&fused + &global)? + &local)?;
        Ok(Losses {
            total,
            fused,
            global,
            local,
        })
    }
}

/// The instruction–path matching loss: binary cross entropy of the matching logits of
/// samples with their own instruction (`pos`, target 1) and with another episode's (`neg`,
/// target 0), each side's mean, summed: `softplus(−x)` and `softplus(x)`, computed as
/// `relu(∓x) + log(1 + exp(−|x|))` so large logits do not overflow.
pub fn matching_loss(pos: &Tensor, neg: &Tensor) -> Result<Tensor> {
    let softplus =
        |x: &Tensor| -> Result<Tensor> { x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()? };
    softplus(&pos.neg()?)?.mean_all()? + softplus(neg)?.mean_all()?
}

/// Weighted mean of `−log softmax(logits)[label]` over the batch; rows of weight 0 are
/// ignored (ETPNav's label −100), and a batch with no weight gives 0.
pub fn masked_cross_entropy(logits: &Tensor, labels: &Tensor, weight: &Tensor) -> Result<Tensor> {
    let logp = candle_nn::ops::log_softmax(logits, D::Minus1)?;
    let picked = logp.gather(&labels.unsqueeze(1)?, 1)?.squeeze(1)?;
    let total = weight.sum_all()?.to_scalar::<f32>()?;
    if total <= 0.0 {
        return Tensor::zeros((), DType::F32, logits.device());
    }
    (picked * weight)?
        .sum_all()?
        .affine(-1.0 / total as f64, 0.0)
}

/// Cross-entropy of fused logits `[B, S]` against slot labels `[B]` (u32).
pub fn cross_entropy(logits: &Tensor, labels: &Tensor) -> Result<Tensor> {
    candle_nn::loss::cross_entropy(logits, labels)
}

/// The local branch's outputs: the stop logit, each candidate's logit, its [CLS] state.
struct LocalOut {
    stop: Tensor,
    cand_logits: Tensor,
    cls: Tensor,
}

/// The global branch's outputs: a logit per map slot, its [CLS] state.
struct GlobalOut {
    logits: Tensor,
    cls: Tensor,
}

/// A dictionary's keys/values from the memory, or an error naming the dictionary.
fn dict_kv(kv: &Option<KeysValues>, what: &str) -> Result<KeysValues> {
    kv.clone().ok_or_else(|| {
        candle_core::Error::Msg(format!(
            "instruction memory lacks the {what} dictionary's keys/values: it was made by another network"
        ))
    })
}
