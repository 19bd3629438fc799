//! Stage `pretrain` of `clash train rsmp`: DUET's single-step action prediction (SAP) on the
//! teacher paths of the train split and of a pretraining corpus of generated houses
//! (`clash gen --augment`, ScaleVLN's role), before the DAgger fine-tuning
//! (`--stage finetune --init`).
//!
//! SAP (DUET's [`pretrain_src/model/pretrain_cmt.py`](https://github.com/cshizhe/VLN-DUET/blob/747cf0587b1761a2951d4aaf6ac6ef81d3b32a2b/pretrain_src/model/pretrain_cmt.py), task `sap`): at a step of a teacher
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
use clash_rsmp::cache::{read_key, read_samples, sha256_hex, write_samples, CacheKey};
use clash_rsmp::{DecisionSample, Planner, PlannerFiles, TextStates};
use clash_world::SceneLibrary;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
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
    // The episodes taken from the file (the train split less its calibration scenes).
    let ids: Vec<u8> = source
        .episodes
        .iter()
        .flat_map(|e| e.episode_id.to_le_bytes())
        .collect();
    let recipe = format!(
        "sap teacher-forced v1; lidar waypoints, map controller; rgb {} px, depth {} px; teacher stop {} m; {} decisions; {CHUNK_PATHS} paths a file; episodes sha256 {}, ids {}",
        cfg.render_rgb_px,
        cfg.render_depth_px,
        cfg.teacher_stop_distance,
        cfg.max_decisions,
        sha256_hex(&file),
        &sha256_hex(&ids)[..16]
    );
    Ok(CacheKey::new(&planner.dir.join(PlannerFiles::CNN), recipe)?)
}

/// The cache files of a source named `name` with `paths` paths, one per [`CHUNK_PATHS`].
pub fn cache_files(dir: &Path, name: &str, key: &CacheKey, paths: usize) -> Vec<PathBuf> {
    (0..paths.div_ceil(CHUNK_PATHS))
        .map(|c| dir.join(format!("sap-{name}-{}-{c:04}.bin", key.short())))
        .collect()
}

/// A source's cache, filled.
pub struct Filled {
    pub key: CacheKey,
    pub files: Vec<PathBuf>,
    /// Paths rolled out now (the rest were in the cache).
    pub rolled: usize,
}

/// Roll out every path of `source` not yet in `cache_dir` (teacher-forced, its first
/// instruction) and write its samples there.
pub fn fill_cache(
    planner: &Arc<Planner>,
    source: &SapSource,
    cfg: &RsmpTrainConfig,
    cache_dir: &Path,
    progress: &dyn Progress,
) -> Result<Filled, TrainError> {
    let key = cache_key(planner, source, cfg)?;
    let paths = paths_of(source.episodes);
    let files = cache_files(cache_dir, source.name, &key, paths.len());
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
    Ok(Filled { key, files, rolled })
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
    let filled = fill_cache(planner, source, cfg, cache_dir, progress)?;
    let encoded = super::encode_instructions(
        planner,
        source.episodes,
        &format!("text {}", source.name),
        progress,
    )?;
    // The rolled-out episode of a path → the states of each of the path's instructions.
    let paths = paths_of(source.episodes);
    let by_first: HashMap<u64, Vec<Arc<TextStates>>> = paths
        .iter()
        .map(|p| {
            let states = p
                .iter()
                .filter_map(|e| encoded.get(&e.episode_id).cloned())
                .collect();
            (p[0].episode_id, states)
        })
        .collect();
    let mut out = Vec::new();
    for file in &filled.files {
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
        out.extend(read_samples(file, &filled.key, &mut text)?);
    }
    progress.report(&format!(
        "sap {}: {} samples of {} paths ({} instructions; {} paths rolled out now, the rest read from {}) in {:.0} s",
        source.name,
        out.len(),
        paths.len(),
        source.episodes.len(),
        filled.rolled,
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
    su.planner_cfg.provenance.stage = Some("pretrain".into());
    su.planner_cfg.provenance.augment = pre.augment.as_ref().map(|a| a.display().to_string());
    // The command that reproduces the run names the stage and its corpus (the cache only
    // saves time, so it is left out).
    if let Some(command) = su.planner_cfg.provenance.command.as_mut() {
        command.push_str(" --stage pretrain");
        if let Some(a) = &pre.augment {
            command.push_str(&format!(" --augment {}", a.display()));
        }
    }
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
