//! Stage `pretrain` of `clash train rsmp`: DUET's single-step action prediction (SAP) on the
//! teacher paths of the train split and of a pretraining corpus of generated houses
//! (`clash gen --augment`, ScaleVLN's role), before the DAgger fine-tuning
//! (`--stage finetune --init`).
//!
//! SAP (DUET's `pretrain_src/model/pretrain_cmt.py`, task `sap`): at a step of a teacher
//! path, with the map built so far, predict the teacher's next node; here every decision step
//! of the teacher-forced rollout is one such sample, scored by the same fused + global +
//! local cross entropies as fine-tuning. The rollouts depend on the view CNN, the sensors and
//! the teacher, not on the network, so each path is rolled out once and its samples kept on
//! disk ([`clash_rsmp::cache`], features in f16, keyed by the CNN's hash): later runs and
//! resumed ones render nothing. The three instructions of a path share its rollout, as they
//! share its teacher actions.

use super::{finish, optimise_round, optimiser, setup, with_dictionaries, RsmpTrainConfig};
use crate::rollouts::rollouts_each;
use crate::{Progress, TrainError};
use clash_agent::rsmp::{RevertedTeacher, RsmpMode};
use clash_core::Episode;
use clash_rsmp::cache::{read_key, read_samples, write_samples, CacheKey};
use clash_rsmp::{DecisionSample, Planner, PlannerFiles, TextStates};
use clash_world::SceneLibrary;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Teacher paths per cache file: a killed collection loses at most one file's worth.
pub const CHUNK_PATHS: usize = 200;

/// One source of SAP samples: an episode file and the scenes its episodes are in.
pub struct SapSource<'a> {
    /// Names the cache files (`sap-NAME-KEY-CHUNK.bin`).
    pub name: &'a str,
    pub episodes: &'a [Episode],
    pub lib: &'a Arc<SceneLibrary>,
    /// The episode file, whose bytes enter the cache key.
    pub episodes_file: &'a Path,
}

/// The episodes of `episodes` grouped by path (`trajectory_id`), in order of first
/// appearance.
pub fn paths_of(episodes: &[Episode]) -> Vec<Vec<&Episode>> {
    let mut index: HashMap<u64, usize> = HashMap::new();
    let mut groups: Vec<Vec<&Episode>> = Vec::new();
    for e in episodes {
        let k = *index.entry(e.trajectory_id).or_insert_with(|| {
            groups.push(Vec::new());
            groups.len() - 1
        });
        groups[k].push(e);
    }
    groups
}

/// What SAP samples of `source` depend on besides the view CNN.
pub fn cache_key(
    planner: &Planner,
    source: &SapSource,
    cfg: &RsmpTrainConfig,
) -> Result<CacheKey, TrainError> {
    let file = std::fs::read(source.episodes_file).map_err(TrainError::io(source.episodes_file))?;
    let episodes: String = Sha256::digest(&file)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    // The episodes taken from the file (the train split less its calibration scenes).
    let mut ids = Sha256::new();
    for e in source.episodes {
        ids.update(e.episode_id.to_le_bytes());
    }
    let ids: String = ids.finalize()[..8]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let recipe = format!(
        "sap teacher-forced v1; lidar waypoints, map controller; rgb {} px, depth {} px; teacher stop {} m; {} decisions; {CHUNK_PATHS} paths a file; episodes sha256 {episodes}, ids {ids}",
        cfg.render_rgb_px, cfg.render_depth_px, cfg.teacher_stop_distance, cfg.max_decisions
    );
    Ok(CacheKey::new(&planner.dir.join(PlannerFiles::CNN), recipe)?)
}

/// The cache files of `source`, one per [`CHUNK_PATHS`] paths.
pub fn cache_files(dir: &Path, source: &SapSource, key: &CacheKey) -> Vec<PathBuf> {
    let n = paths_of(source.episodes).len().div_ceil(CHUNK_PATHS);
    (0..n)
        .map(|c| dir.join(format!("sap-{}-{}-{c:04}.bin", source.name, key.short())))
        .collect()
}

/// Roll out every path of `source` not yet in `cache_dir` (teacher-forced, its first
/// instruction) and write its samples there; returns how many paths were rolled out now.
pub fn fill_cache(
    planner: &Arc<Planner>,
    source: &SapSource,
    cfg: &RsmpTrainConfig,
    cache_dir: &Path,
    progress: &dyn Progress,
) -> Result<usize, TrainError> {
    let key = cache_key(planner, source, cfg)?;
    let paths = paths_of(source.episodes);
    let files = cache_files(cache_dir, source, &key);
    let mut rolled = 0;
    for (c, file) in files.iter().enumerate() {
        if read_key(file)?.as_ref() == Some(&key) {
            continue;
        }
        let chunk = &paths[c * CHUNK_PATHS..((c + 1) * CHUNK_PATHS).min(paths.len())];
        let first: Vec<Episode> = chunk.iter().map(|p| p[0].clone()).collect();
        let each = rollouts_each(
            planner,
            source.lib,
            super::training_sensors(cfg),
            &first,
            RsmpMode::Dagger { teacher_prob: 1.0 },
            (cfg.teacher_stop_distance, RevertedTeacher::default()),
            0.0,
            cfg.max_decisions,
            &format!("sap {} {}/{}", source.name, c + 1, files.len()),
            progress,
        )?;
        let tagged: Vec<(u64, DecisionSample)> = first
            .iter()
            .zip(each)
            .flat_map(|(e, got)| got.samples.into_iter().map(move |s| (e.episode_id, s)))
            .collect();
        write_samples(file, &key, &tagged)?;
        rolled += chunk.len();
    }
    Ok(rolled)
}

/// Every SAP sample of `source`, from its cache (filled first where needed): each path's
/// samples once with each of its instructions.
pub fn sap_samples(
    planner: &Arc<Planner>,
    source: &SapSource,
    cfg: &RsmpTrainConfig,
    cache_dir: &Path,
    progress: &dyn Progress,
) -> Result<Vec<DecisionSample>, TrainError> {
    let t = std::time::Instant::now();
    let rolled = fill_cache(planner, source, cfg, cache_dir, progress)?;
    let key = cache_key(planner, source, cfg)?;
    let paths = paths_of(source.episodes);
    progress.begin(&format!("text {}", source.name), source.episodes.len());
    let encoded: Result<HashMap<u64, Arc<TextStates>>, TrainError> = source
        .episodes
        .par_iter()
        .map(|e| {
            let s = planner.encode_text(&e.instruction.instruction_text)?;
            progress.advance(1);
            Ok((e.episode_id, s))
        })
        .collect();
    progress.end();
    let encoded = encoded?;
    // The rolled-out episode of a path → the states of each of the path's instructions.
    let mut by_first: HashMap<u64, Vec<Arc<TextStates>>> = HashMap::new();
    for p in &paths {
        let states = p
            .iter()
            .filter_map(|e| encoded.get(&e.episode_id).cloned())
            .collect();
        by_first.insert(p[0].episode_id, states);
    }
    let mut out = Vec::new();
    for file in cache_files(cache_dir, source, &key) {
        let mut text = |id: u64| {
            by_first
                .get(&id)
                .cloned()
                .ok_or_else(|| clash_rsmp::RsmpError::Checkpoint {
                    path: file.clone(),
                    reason: format!(
                        "sample cache: episode {id} is not a path of {}",
                        source.name
                    ),
                })
        };
        out.extend(read_samples(&file, &key, &mut text)?);
    }
    progress.report(&format!(
        "sap {}: {} samples of {} paths ({} instructions; {rolled} paths rolled out now, the rest read from {}) in {:.0} s",
        source.name,
        out.len(),
        paths.len(),
        source.episodes.len(),
        cache_dir.display(),
        t.elapsed().as_secs_f64()
    ));
    Ok(out)
}

/// Where the pretraining corpus is and where its samples are cached.
#[derive(Debug, Clone)]
pub struct PretrainData {
    /// A `clash gen --augment` folder (`augment/augment.json.gz`, `scenes/`); `None`: the
    /// train split alone.
    pub augment: Option<PathBuf>,
    /// Folder of the sample cache (default: `AUGMENT/cache`, else `OUT/cache`).
    pub cache_dir: Option<PathBuf>,
}

/// Stage `pretrain`: SAP on the train split (without the calibration scenes) and the augment
/// corpus, for `rounds × steps_per_round` optimiser steps on the whole sample set, validated
/// and checkpointed after each `steps_per_round` (a rerun resumes from `state.json`).
pub fn pretrain_rsmp(
    data: &Path,
    pre: &PretrainData,
    out: &Path,
    cfg: &RsmpTrainConfig,
    progress: &dyn Progress,
) -> Result<super::TrainState, TrainError> {
    let Some(mut su) = setup(data, out, cfg, progress)? else {
        return Ok(super::TrainState::default());
    };
    su.planner_cfg.provenance["stage"] = "pretrain".into();
    su.planner_cfg.provenance["augment"] =
        pre.augment.as_ref().map(|a| a.display().to_string()).into();
    let cache_dir = match (&pre.cache_dir, &pre.augment) {
        (Some(d), _) => d.clone(),
        (None, Some(a)) => a.join("cache"),
        (None, None) => out.join("cache"),
    };
    let train_file = clash_data::split_paths(data, "train").0;
    let mut samples = sap_samples(
        &su.planner,
        &SapSource {
            name: "train",
            episodes: &su.train,
            lib: &su.lib,
            episodes_file: &train_file,
        },
        cfg,
        &cache_dir,
        progress,
    )?;
    if let Some(dir) = &pre.augment {
        let episodes = clash_data::Dataset::new(dir)
            .split(clash_world::episodes::AUGMENT)?
            .episodes;
        let lib = Arc::new(SceneLibrary::new(dir.join("scenes"), Default::default()));
        let file = clash_data::split_paths(dir, clash_world::episodes::AUGMENT).0;
        samples.extend(sap_samples(
            &su.planner,
            &SapSource {
                name: clash_world::episodes::AUGMENT,
                episodes: &episodes,
                lib: &lib,
                episodes_file: &file,
            },
            cfg,
            &cache_dir,
            progress,
        )?);
    }
    with_dictionaries(&mut su, &samples, cfg, out)?;
    let mut opt = optimiser(&su.varmap, cfg, su.state.step)?;
    for round in 0..cfg.rounds {
        if su.state.step >= (round + 1) * cfg.steps_per_round {
            continue;
        }
        // Batches drawn from a generator seeded per round, so a resumed run draws the
        // unbroken run's batches from the next round on.
        let mut rng =
            ChaCha8Rng::seed_from_u64(cfg.seed ^ (round as u64).wrapping_mul(0x9E37_79B9));
        optimise_round(
            &mut su, cfg, round, &samples, &mut opt, &mut rng, out, progress,
        )?;
    }
    finish(su, out, progress)
}
