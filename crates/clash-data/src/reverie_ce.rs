//! REVERIE-CE episode files in the layout of the public continuous conversion released with
//! Dynam3D / g3D-LF (Hugging Face `MrZihanWang/Dynam3D`, `data/datasets/`), the REVERIE-CE that
//! CLASH's Table II and its baselines (ETPNav, g3D-LF) report on:
//!
//! ```text
//! DIR/reverie_training_data/<scan>.json    one JSON list of episodes per scene (train)
//! DIR/reverie_val_unseen_data.json         val_unseen episodes
//! DIR/reverie_val_unseen_gt.json           its ground truth, keyed by episode id
//! DIR/reverie_test_data.json, …_gt.json    test (published with placeholder goals)
//! ```
//!
//! Each episode has VLN-CE's R2R fields (`episode_id`, `scene_id` as `mp3d/<scan>/<scan>.glb`,
//! `start_position`, `start_rotation`, `goals[].position`, `info.geodesic_distance`,
//! `instruction.instruction_text`, `reference_path`); the data itself is not available on
//! this machine, so the reader is tested on small files written to that schema
//! (`tests/reverie_ce.rs`). It is lenient where that release is known to differ from R2R-CE:
//! episode ids may be strings of digits, `trajectory_id` and `instruction_tokens` may be
//! missing, and a split file may be a bare list or an object with `episodes`. Fields it does
//! not read are kept nowhere and counted in [`ReverieCeSplit::ignored_fields`], so nothing is
//! dropped silently. REVERIE's object fields (`objId`, `object_category`, `object_position`)
//! are read when present. This reader does not follow CLASH's released code, which is not
//! public; it follows the released data.

use crate::error::DataError;
use crate::r2r::{field_err as err, read_gt, read_json, GtFile};
use clash_core::{Episode, EpisodeInfo, Goal, Instruction};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Where a split's files are in the REVERIE-CE layout: the episode files (one, or one per
/// scene for `train`) and the gt file, if any.
pub fn reverie_ce_paths(dir: &Path, split: &str) -> Option<(Vec<PathBuf>, Option<PathBuf>)> {
    let gt = dir.join(format!("reverie_{split}_gt.json"));
    let gt = gt.is_file().then_some(gt);
    let single = dir.join(format!("reverie_{split}_data.json"));
    if single.is_file() {
        return Some((vec![single], gt));
    }
    if split == "train" {
        let d = dir.join("reverie_training_data");
        let mut files: Vec<PathBuf> = std::fs::read_dir(&d)
            .ok()?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        files.sort();
        return (!files.is_empty()).then_some((files, gt));
    }
    None
}

/// A REVERIE-CE split as read.
#[derive(Debug, Clone, Default)]
pub struct ReverieCeSplit {
    pub episodes: Vec<Episode>,
    /// Fields present in the files that the reader does not keep, with their counts.
    pub ignored_fields: BTreeMap<String, usize>,
}

fn f64s<const N: usize>(v: Option<&Value>) -> Option<[f64; N]> {
    let a = v?.as_array()?;
    if a.len() != N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = x.as_f64()?;
    }
    Some(out)
}

const KNOWN: &[&str] = &[
    "episode_id",
    "trajectory_id",
    "scene_id",
    "start_position",
    "start_rotation",
    "info",
    "goals",
    "instruction",
    "reference_path",
    "objId",
    "object_category",
    "object_position",
];

/// One episode's JSON object, read field by field; every error names the file, the episode
/// and the field.
struct Fields<'a> {
    path: &'a Path,
    loc: String,
    o: &'a serde_json::Map<String, Value>,
}

impl Fields<'_> {
    fn err(&self, field: impl Into<String>, reason: impl Into<String>) -> DataError {
        err(self.path, self.loc.clone(), field, reason)
    }

    /// A present field that is neither absent nor `null`.
    fn get(&self, field: &str) -> Option<&Value> {
        self.o.get(field).filter(|v| !v.is_null())
    }

    /// An id given as a number or as a string of digits.
    fn id(&self, field: &str) -> Result<Option<u64>, DataError> {
        match self.get(field) {
            None => Ok(None),
            Some(Value::Number(n)) => n
                .as_u64()
                .map(Some)
                .ok_or_else(|| self.err(field, "not a non-negative integer")),
            Some(Value::String(s)) => s
                .parse::<u64>()
                .map(Some)
                .map_err(|_| self.err(field, format!("\"{s}\" is not an id"))),
            Some(_) => Err(self.err(field, "not an id")),
        }
    }

    fn point(&self, field: &str, v: Option<&Value>) -> Result<[f64; 3], DataError> {
        f64s::<3>(v).ok_or_else(|| self.err(field, "expected [x, y, z]"))
    }

    fn goals(&self) -> Result<Vec<Goal>, DataError> {
        let Some(g) = self.o.get("goals") else {
            return Ok(Vec::new());
        };
        let a = g
            .as_array()
            .ok_or_else(|| self.err("goals", "expected an array"))?;
        a.iter()
            .enumerate()
            .map(|(k, g)| {
                let position = self.point(&format!("goals[{k}].position"), g.get("position"))?;
                // VLN-CE's radius is 3 m where a release leaves it out.
                let radius = g.get("radius").and_then(Value::as_f64).unwrap_or(3.0);
                Ok(Goal { position, radius })
            })
            .collect()
    }

    fn info(&self) -> Result<Option<EpisodeInfo>, DataError> {
        let Some(i) = self.get("info") else {
            return Ok(None);
        };
        let geodesic_distance = i
            .get("geodesic_distance")
            .and_then(Value::as_f64)
            .ok_or_else(|| self.err("info.geodesic_distance", "missing or not a number"))?;
        Ok(Some(EpisodeInfo { geodesic_distance }))
    }

    fn instruction(&self) -> Result<Instruction, DataError> {
        let instr = self
            .o
            .get("instruction")
            .ok_or_else(|| self.err("instruction", "missing"))?;
        let instruction_text = instr
            .get("instruction_text")
            .and_then(Value::as_str)
            .ok_or_else(|| self.err("instruction.instruction_text", "missing"))?
            .to_string();
        let instruction_tokens = match instr.get("instruction_tokens") {
            None | Some(Value::Null) => Vec::new(),
            Some(t) => serde_json::from_value(t.clone())
                .map_err(|e| self.err("instruction.instruction_tokens", e.to_string()))?,
        };
        Ok(Instruction {
            instruction_text,
            instruction_tokens,
        })
    }

    fn reference_path(&self) -> Result<Option<Vec<[f64; 3]>>, DataError> {
        match self.get("reference_path") {
            None => Ok(None),
            Some(Value::Array(a)) => a
                .iter()
                .enumerate()
                .map(|(k, p)| self.point(&format!("reference_path[{k}]"), Some(p)))
                .collect::<Result<Vec<_>, _>>()
                .map(Some),
            Some(_) => Err(self.err("reference_path", "expected an array")),
        }
    }

    fn object_category(&self) -> Result<Option<String>, DataError> {
        match self.get("object_category") {
            None => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.clone())),
            Some(_) => Err(self.err("object_category", "not a string")),
        }
    }
}

/// One episode of the release, as an [`Episode`].
fn episode(
    path: &Path,
    i: usize,
    v: &Value,
    ignored: &mut BTreeMap<String, usize>,
) -> Result<Episode, DataError> {
    let id_hint = v
        .get("episode_id")
        .map(|x| x.to_string())
        .unwrap_or_else(|| "?".into());
    let loc = format!("episode #{i} (episode_id {id_hint})");
    let o = v
        .as_object()
        .ok_or_else(|| err(path, loc.clone(), "", "not an object"))?;
    for k in o.keys().filter(|k| !KNOWN.contains(&k.as_str())) {
        *ignored.entry(k.clone()).or_default() += 1;
    }
    let f = Fields { path, loc, o };
    let episode_id = f
        .id("episode_id")?
        .ok_or_else(|| f.err("episode_id", "missing"))?;
    let ep = Episode {
        episode_id,
        trajectory_id: f.id("trajectory_id")?.unwrap_or(episode_id),
        scene_id: o
            .get("scene_id")
            .and_then(Value::as_str)
            .ok_or_else(|| f.err("scene_id", "missing or not a string"))?
            .to_string(),
        start_position: f.point("start_position", o.get("start_position"))?,
        start_rotation: f64s::<4>(o.get("start_rotation"))
            .ok_or_else(|| f.err("start_rotation", "expected a quaternion [x, y, z, w]"))?,
        goals: f.goals()?,
        info: f.info()?,
        instruction: f.instruction()?,
        reference_path: f.reference_path()?,
        object_category: f.object_category()?,
        object_position: match f.get("object_position") {
            None => None,
            p => Some(f.point("object_position", p)?),
        },
        obj_id: f.id("objId")?,
    };
    crate::r2r::validate_episode(&ep).map_err(|(field, r)| f.err(field, r))?;
    Ok(ep)
}

/// Read the episodes of split `split` from a REVERIE-CE directory, in file order (train: the
/// per-scene files in name order). Ids must be unique over the split.
pub fn read_reverie_ce_split(dir: &Path, split: &str) -> Result<ReverieCeSplit, DataError> {
    let (files, _) = reverie_ce_paths(dir, split).ok_or_else(|| DataError::Field {
        path: dir.join(format!("reverie_{split}_data.json")),
        location: format!("split {split}"),
        field: String::new(),
        reason: "no such REVERIE-CE split file (nor reverie_training_data/ for train)".into(),
    })?;
    read_reverie_ce_files(&files)
}

/// The episodes of a split's files (from [`reverie_ce_paths`]), in order.
pub fn read_reverie_ce_files(files: &[PathBuf]) -> Result<ReverieCeSplit, DataError> {
    let mut out = ReverieCeSplit::default();
    let mut seen = std::collections::HashSet::new();
    for path in files {
        let root = read_json(path)?;
        let list = match &root {
            Value::Array(a) => a,
            Value::Object(o) => match o.get("episodes") {
                Some(Value::Array(a)) => a,
                _ => {
                    return Err(err(
                        path,
                        "top level".into(),
                        "episodes",
                        "expected a list of episodes or an object with `episodes`",
                    ))
                }
            },
            _ => {
                return Err(err(
                    path,
                    "top level".into(),
                    "",
                    "expected a list of episodes or an object with `episodes`",
                ))
            }
        };
        for (i, v) in list.iter().enumerate() {
            let ep = episode(path, i, v, &mut out.ignored_fields)?;
            if !seen.insert(ep.episode_id) {
                return Err(err(
                    path,
                    format!("episode #{i} (episode_id {})", ep.episode_id),
                    "episode_id",
                    "duplicate id in the split",
                ));
            }
            out.episodes.push(ep);
        }
    }
    Ok(out)
}

/// The split's ground truth (`reverie_{split}_gt.json`, VLN-CE's gt schema), if the
/// directory has it.
pub fn read_reverie_ce_gt(dir: &Path, split: &str) -> Result<Option<GtFile>, DataError> {
    match reverie_ce_paths(dir, split).and_then(|(_, gt)| gt) {
        Some(p) => read_gt(&p).map(Some),
        None => Ok(None),
    }
}
