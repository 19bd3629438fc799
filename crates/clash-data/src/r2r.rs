//! Reading and writing `{split}.json.gz` and `{split}_gt.json.gz`.

use crate::error::DataError;
use crate::vocab::Vocab;
use clash_core::{Episode, GroundTruthPath};
use flate2::read::GzDecoder;
use flate2::write::GzEncoder;
use flate2::Compression;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::{BTreeMap, HashSet};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// A split file: episodes and the instruction vocabulary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitFile {
    pub episodes: Vec<Episode>,
    pub instruction_vocab: Vocab,
}

/// A ground-truth file: dense follower paths by `str(episode_id)`.
pub type GtFile = BTreeMap<String, GroundTruthPath>;

/// `DIR/{split}/{split}.json.gz` and `DIR/{split}/{split}_gt.json.gz`.
pub fn split_paths(dir: &Path, split: &str) -> (PathBuf, PathBuf) {
    let d = dir.join(split);
    (
        d.join(format!("{split}.json.gz")),
        d.join(format!("{split}_gt.json.gz")),
    )
}

pub(crate) fn read_json(path: &Path) -> Result<Value, DataError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.into(),
        source,
    })?;
    let mut text = Vec::new();
    if bytes.starts_with(&[0x1f, 0x8b]) {
        GzDecoder::new(&bytes[..])
            .read_to_end(&mut text)
            .map_err(|e| DataError::Decode {
                path: path.into(),
                reason: format!("gzip: {e} (truncated or corrupt file?)"),
            })?;
    } else if path.extension().is_some_and(|e| e == "gz") {
        return Err(DataError::Decode {
            path: path.into(),
            reason: "not a gzip file (no gzip magic bytes)".into(),
        });
    } else {
        text = bytes;
    }
    serde_json::from_slice(&text).map_err(|e| DataError::Decode {
        path: path.into(),
        reason: format!("JSON: {e}"),
    })
}

/// Split a serde path error into the field it names and the reason.
fn field_of<E: std::fmt::Display>(err: &serde_path_to_error::Error<E>) -> (String, String) {
    let path = err.path().to_string();
    let msg = err.inner().to_string();
    // "missing field `goals`" is reported at the parent; name the field itself.
    if let Some(rest) = msg.strip_prefix("missing field `") {
        let name = rest.split('`').next().unwrap_or("");
        let field = if path == "." {
            name.to_string()
        } else {
            format!("{path}.{name}")
        };
        return (field, "missing".into());
    }
    if let Some(rest) = msg.strip_prefix("unknown field `") {
        let name = rest.split('`').next().unwrap_or("");
        let field = if path == "." {
            name.to_string()
        } else {
            format!("{path}.{name}")
        };
        return (field, "unknown field (not in the R2R-CE schema)".into());
    }
    (path, msg)
}

pub(crate) fn field_err(
    path: &Path,
    location: String,
    field: impl Into<String>,
    reason: impl Into<String>,
) -> DataError {
    DataError::Field {
        path: path.into(),
        location,
        field: field.into(),
        reason: reason.into(),
    }
}

/// Read and validate a split file. Every problem names the file, the episode (index and id)
/// and the field.
pub fn read_split(path: &Path) -> Result<SplitFile, DataError> {
    let mut root = read_json(path)?;
    let Some(obj) = root.as_object_mut() else {
        return Err(field_err(
            path,
            "top level".into(),
            "",
            "expected an object with `episodes`",
        ));
    };
    let episodes = match obj.remove("episodes") {
        Some(Value::Array(a)) => a,
        Some(_) => {
            return Err(field_err(
                path,
                "top level".into(),
                "episodes",
                "expected an array",
            ))
        }
        None => return Err(field_err(path, "top level".into(), "episodes", "missing")),
    };
    let vocab_value = obj
        .remove("instruction_vocab")
        .ok_or_else(|| field_err(path, "top level".into(), "instruction_vocab", "missing"))?;
    let instruction_vocab: Vocab = serde_path_to_error::deserialize(vocab_value).map_err(|e| {
        let (f, r) = field_of(&e);
        field_err(path, "instruction_vocab".into(), f, r)
    })?;
    let mut out = Vec::with_capacity(episodes.len());
    let mut seen = HashSet::new();
    for (i, v) in episodes.into_iter().enumerate() {
        let id_hint = v
            .get("episode_id")
            .map(|x| x.to_string())
            .unwrap_or_else(|| "?".into());
        let location = format!("episode #{i} (episode_id {id_hint})");
        let ep: Episode = serde_path_to_error::deserialize(v).map_err(|e| {
            let (f, r) = field_of(&e);
            field_err(path, location.clone(), f, r)
        })?;
        validate_episode(&ep).map_err(|(f, r)| field_err(path, location.clone(), f, r))?;
        if !seen.insert(ep.episode_id) {
            return Err(field_err(path, location, "episode_id", "duplicate id"));
        }
        out.push(ep);
    }
    check_goals(path, &out)?;
    Ok(SplitFile {
        episodes: out,
        instruction_vocab,
    })
}

/// Every episode of a split has goals, or (a test split, whose goals are hidden) none has: an
/// episode without goals among scored ones cannot be scored and would make means silently
/// cover fewer episodes than a table counts.
fn check_goals(path: &Path, episodes: &[Episode]) -> Result<(), DataError> {
    let lacking: Vec<usize> = (0..episodes.len())
        .filter(|&i| episodes[i].goals.is_empty())
        .collect();
    let Some(&first) = lacking.first() else {
        return Ok(());
    };
    let is_test = path
        .file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.starts_with("test"));
    if lacking.len() == episodes.len() && is_test {
        return Ok(());
    }
    let reason = if lacking.len() == episodes.len() {
        "missing on every episode: only a test split (a file named test*) may hide its goals"
            .to_string()
    } else {
        format!(
            "missing ({} of {} episodes lack goals, the others have them): an episode without goals cannot be scored",
            lacking.len(),
            episodes.len()
        )
    };
    Err(field_err(
        path,
        format!(
            "episode #{first} (episode_id {})",
            episodes[first].episode_id
        ),
        "goals",
        reason,
    ))
}

/// How far a gt path's first location may lie from the episode's start, and its last from the
/// goal (R2R-CE's gt paths start at the start exactly and end within 0.5 m of the goal).
pub const GT_START_TOLERANCE_M: f64 = 0.5;
pub const GT_GOAL_TOLERANCE_M: f64 = 1.0;

/// Check that a gt file belongs to these episodes: every episode has an entry, starting at its
/// start position and ending near its goal. A gt file of another split (ids that exist there
/// too) or another dataset fails here, naming the first episode that does not match, instead
/// of giving a wrong nDTW.
pub fn check_gt_matches(
    gt_path: &Path,
    episodes: &[Episode],
    gt: &GtFile,
) -> Result<(), DataError> {
    let dist = |a: &[f64; 3], b: &[f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let absent = episodes
        .iter()
        .filter(|e| !gt.contains_key(&e.episode_id.to_string()))
        .count();
    for ep in episodes {
        let location = format!("gt entry \"{}\"", ep.episode_id);
        let Some(g) = gt.get(&ep.episode_id.to_string()) else {
            return Err(field_err(
                gt_path,
                location,
                "",
                format!(
                    "absent: {absent} of the {} episodes have no gt entry (a gt file of another split?)",
                    episodes.len()
                ),
            ));
        };
        let (Some(first), Some(last)) = (g.locations.first(), g.locations.last()) else {
            return Err(field_err(gt_path, location, "locations", "empty"));
        };
        let d = dist(first, &ep.start_position);
        if d > GT_START_TOLERANCE_M {
            return Err(field_err(
                gt_path,
                location,
                "locations[0]",
                format!(
                    "{d:.2} m from the episode's start position (over {GT_START_TOLERANCE_M} m): a gt file of another split?"
                ),
            ));
        }
        if let Some(goal) = ep.goals.first() {
            let d = dist(last, &goal.position);
            if d > GT_GOAL_TOLERANCE_M {
                return Err(field_err(
                    gt_path,
                    location,
                    format!("locations[{}]", g.locations.len() - 1),
                    format!(
                        "{d:.2} m from the episode's goal (over {GT_GOAL_TOLERANCE_M} m): a gt file of another split?"
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

pub(crate) fn validate_episode(ep: &Episode) -> Result<(), (String, String)> {
    if !finite(&ep.start_position) {
        return Err(("start_position".into(), "not finite".into()));
    }
    let q = ep.start_rotation;
    let norm = (q.iter().map(|x| x * x).sum::<f64>()).sqrt();
    if !finite(&q) || (norm - 1.0).abs() > 1e-3 {
        return Err((
            "start_rotation".into(),
            format!("not a unit quaternion (norm {norm})"),
        ));
    }
    for (k, g) in ep.goals.iter().enumerate() {
        if !finite(&g.position) {
            return Err((format!("goals[{k}].position"), "not finite".into()));
        }
        if !(g.radius.is_finite() && g.radius > 0.0) {
            return Err((
                format!("goals[{k}].radius"),
                format!("{} is not a positive radius", g.radius),
            ));
        }
    }
    if let Some(info) = &ep.info {
        if !(info.geodesic_distance.is_finite() && info.geodesic_distance >= 0.0) {
            return Err((
                "info.geodesic_distance".into(),
                format!("{} is not a distance", info.geodesic_distance),
            ));
        }
    }
    if let Some(rp) = &ep.reference_path {
        if rp.is_empty() {
            return Err(("reference_path".into(), "empty".into()));
        }
        if let Some(k) = rp.iter().position(|p| !finite(p)) {
            return Err((format!("reference_path[{k}]"), "not finite".into()));
        }
    }
    if ep.instruction.instruction_text.trim().is_empty() {
        return Err(("instruction.instruction_text".into(), "empty".into()));
    }
    // Object-goal (REVERIE-style) fields come together: an id, a category and a position.
    let present = [
        ep.obj_id.is_some(),
        ep.object_category.is_some(),
        ep.object_position.is_some(),
    ];
    if present.iter().any(|&p| p) && !present.iter().all(|&p| p) {
        let missing = ["objId", "object_category", "object_position"]
            .iter()
            .zip(present)
            .filter(|(_, p)| !p)
            .map(|(n, _)| *n)
            .collect::<Vec<_>>()
            .join(", ");
        return Err((
            missing.clone(),
            format!("missing: an object-goal episode needs objId, object_category and object_position (lacks {missing})"),
        ));
    }
    if let Some(c) = &ep.object_category {
        if c.trim().is_empty() {
            return Err(("object_category".into(), "empty".into()));
        }
    }
    if let Some(p) = &ep.object_position {
        if !finite(p) {
            return Err(("object_position".into(), "not finite".into()));
        }
    }
    Ok(())
}

/// Read and validate a ground-truth file.
pub fn read_gt(path: &Path) -> Result<GtFile, DataError> {
    let root = read_json(path)?;
    let Value::Object(map) = root else {
        return Err(field_err(
            path,
            "top level".into(),
            "",
            "expected an object keyed by episode id",
        ));
    };
    let mut out = BTreeMap::new();
    for (key, v) in map {
        let location = format!("gt entry \"{key}\"");
        if key.parse::<u64>().is_err() {
            return Err(field_err(path, location, "", "key is not an episode id"));
        }
        let gt: GroundTruthPath = serde_path_to_error::deserialize(v).map_err(|e| {
            let (f, r) = field_of(&e);
            field_err(path, location.clone(), f, r)
        })?;
        if gt.locations.is_empty() {
            return Err(field_err(path, location, "locations", "empty"));
        }
        if let Some(k) = gt.locations.iter().position(|p| !finite(p)) {
            return Err(field_err(
                path,
                location,
                format!("locations[{k}]"),
                "not finite",
            ));
        }
        if let Some(k) = gt.actions.iter().position(|a| *a > 3) {
            return Err(field_err(
                path,
                location,
                format!("actions[{k}]"),
                "not an action id (0..=3)",
            ));
        }
        out.insert(key, gt);
    }
    Ok(out)
}

fn write_gz<T: Serialize>(path: &Path, value: &T) -> Result<(), DataError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|source| DataError::Io {
            path: parent.into(),
            source,
        })?;
    }
    let json = serde_json::to_vec(value).map_err(|e| DataError::Decode {
        path: path.into(),
        reason: e.to_string(),
    })?;
    // GzEncoder writes mtime 0 and no file name: same content, same bytes.
    let mut enc = GzEncoder::new(Vec::new(), Compression::new(6));
    enc.write_all(&json).map_err(|source| DataError::Io {
        path: path.into(),
        source,
    })?;
    let bytes = enc.finish().map_err(|source| DataError::Io {
        path: path.into(),
        source,
    })?;
    let tmp = path.with_extension("gz.tmp");
    std::fs::write(&tmp, bytes).map_err(|source| DataError::Io {
        path: tmp.clone(),
        source,
    })?;
    std::fs::rename(&tmp, path).map_err(|source| DataError::Io {
        path: path.into(),
        source,
    })
}

pub fn write_split(path: &Path, split: &SplitFile) -> Result<(), DataError> {
    write_gz(path, split)
}

pub fn write_gt(path: &Path, gt: &GtFile) -> Result<(), DataError> {
    write_gz(path, gt)
}

/// A dataset directory in the R2R-CE layout.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
}

impl Dataset {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }
    /// The split in the R2R-CE layout, or, where the directory has no such file but holds
    /// REVERIE-CE's (`reverie_{split}_data.json`, `reverie_training_data/`), that split
    /// ([`crate::reverie_ce`]; its vocabulary built from its instructions).
    pub fn split(&self, split: &str) -> Result<SplitFile, DataError> {
        let p = split_paths(&self.dir, split).0;
        let reverie = (!p.exists())
            .then(|| crate::reverie_ce::reverie_ce_paths(&self.dir, split))
            .flatten();
        if let Some((files, _)) = reverie {
            let s = crate::reverie_ce::read_reverie_ce_files(&files)?;
            let instruction_vocab = Vocab::build(
                s.episodes
                    .iter()
                    .map(|e| e.instruction.instruction_text.as_str()),
            );
            return Ok(SplitFile {
                episodes: s.episodes,
                instruction_vocab,
            });
        }
        read_split(&p)
    }
    /// The split's ground truth, or `None` when the split has no gt file.
    pub fn gt(&self, split: &str) -> Result<Option<GtFile>, DataError> {
        let (split_file, p) = split_paths(&self.dir, split);
        if !split_file.exists() {
            if let Some((_, gt)) = crate::reverie_ce::reverie_ce_paths(&self.dir, split) {
                return gt.map(|g| read_gt(&g)).transpose();
            }
        }
        if p.is_file() {
            read_gt(&p).map(Some)
        } else {
            Ok(None)
        }
    }
}
