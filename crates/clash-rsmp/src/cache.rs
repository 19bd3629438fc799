//! Decision samples on disk, their features in f16: the pretraining corpus is rolled out
//! once (rendering, view CNN, waypoints, map) and every later run reads the file instead.
//!
//! A file holds a header — the SHA-256 of the view CNN that made the features and a
//! `recipe` string naming everything else the samples depend on (sensors, teacher, the
//! episodes) — then length-prefixed records. A record is a [`DecisionSample`] without its
//! instruction (the text encoder's states are recomputed from the episode at load time, and
//! the three instructions of a path share one teacher-forced rollout) and with the id of the
//! episode whose rollout made it. Files are written to a temporary name and renamed, so a
//! file with fewer records than its header says is damaged, not unfinished: reading it is an
//! error naming the file and the record.

use crate::sample::{CandSlot, DecisionSample, NodeSlot, PlanSlot, TextStates};
use crate::RsmpError;
use half::f16;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

const MAGIC: &[u8; 8] = b"CLASHSAP";
/// Bump when [`Stored`] changes.
pub const CACHE_FORMAT: u32 = 1;

/// What the samples of a file were made with; a file whose key differs is not used.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CacheKey {
    /// SHA-256 (hex) of the view CNN's weights file.
    pub cnn_sha256: String,
    /// Everything else the samples depend on, as the caller spells it.
    pub recipe: String,
}

impl CacheKey {
    /// The key of samples made by the CNN in `cnn_file` under `recipe`.
    pub fn new(cnn_file: &Path, recipe: impl Into<String>) -> Result<Self, RsmpError> {
        let bytes = std::fs::read(cnn_file).map_err(|e| RsmpError::Checkpoint {
            path: cnn_file.into(),
            reason: format!("reading the view CNN to hash it: {e}"),
        })?;
        Ok(Self {
            cnn_sha256: sha256_hex(&bytes),
            recipe: recipe.into(),
        })
    }

    /// 16 hex digits of the whole key, for file names.
    pub fn short(&self) -> String {
        let mut h = Sha256::new();
        h.update(self.cnn_sha256.as_bytes());
        h.update([0]);
        h.update(self.recipe.as_bytes());
        hex(&h.finalize()[..8])
    }
}

/// SHA-256 of `bytes` in hex (what a cache key's recipe names its inputs by).
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[derive(Serialize, Deserialize)]
struct Header {
    key: CacheKey,
    records: u64,
}

#[derive(Serialize, Deserialize)]
struct StoredCand {
    interp: Vec<f32>,
    pos: [f32; 10],
    node: Option<u32>,
    back: bool,
}

#[derive(Serialize, Deserialize)]
struct StoredNode {
    feature: Vec<f16>,
    ghost: bool,
    step: u32,
    pos: [f32; 7],
}

#[derive(Serialize, Deserialize)]
struct Stored {
    episode_id: u64,
    views: Vec<f16>,
    cands: Vec<StoredCand>,
    nodes: Vec<StoredNode>,
    pair_dist: Vec<f16>,
    slot_ids: Vec<PlanSlot>,
    start_pos: [f32; 7],
    label: Option<u32>,
    weight: f32,
}

fn to_f16(v: &[f32]) -> Vec<f16> {
    v.iter().map(|&x| f16::from_f32(x)).collect()
}

fn to_f32(v: &[f16]) -> Vec<f32> {
    v.iter().map(|x| x.to_f32()).collect()
}

impl Stored {
    fn new(episode_id: u64, s: &DecisionSample) -> Self {
        Self {
            episode_id,
            views: to_f16(&s.views),
            cands: s
                .cands
                .iter()
                .map(|c| StoredCand {
                    interp: c.interp.clone(),
                    pos: c.pos,
                    node: c.node.map(|n| n as u32),
                    back: c.back,
                })
                .collect(),
            nodes: s
                .nodes
                .iter()
                .map(|n| StoredNode {
                    feature: to_f16(&n.feature),
                    ghost: n.ghost,
                    step: n.step,
                    pos: n.pos,
                })
                .collect(),
            pair_dist: to_f16(&s.pair_dist),
            slot_ids: s.slot_ids.clone(),
            start_pos: s.start_pos,
            label: s.label,
            weight: s.weight,
        }
    }

    fn sample(self, text: Arc<TextStates>) -> DecisionSample {
        DecisionSample {
            text,
            views: to_f32(&self.views),
            cands: self
                .cands
                .into_iter()
                .map(|c| CandSlot {
                    interp: c.interp,
                    pos: c.pos,
                    node: c.node.map(|n| n as usize),
                    back: c.back,
                })
                .collect(),
            nodes: self
                .nodes
                .into_iter()
                .map(|n| NodeSlot {
                    feature: to_f32(&n.feature),
                    ghost: n.ghost,
                    step: n.step,
                    pos: n.pos,
                })
                .collect(),
            pair_dist: to_f32(&self.pair_dist),
            slot_ids: self.slot_ids,
            start_pos: self.start_pos,
            label: self.label,
            weight: self.weight,
        }
    }
}

/// A sample as the cache gives it back: its features rounded to f16 and back (what training
/// on cached samples sees), its text kept.
pub fn rounded(s: &DecisionSample) -> DecisionSample {
    Stored::new(0, s).sample(s.text.clone())
}

fn damaged(path: &Path, reason: impl std::fmt::Display) -> RsmpError {
    RsmpError::Checkpoint {
        path: path.into(),
        reason: format!("sample cache: {reason}; delete the file to roll the samples out again"),
    }
}

/// Write `samples` (each with the id of the episode whose rollout made it) to `path` under
/// `key`: to a temporary file beside it, then renamed into place.
pub fn write_samples(
    path: &Path,
    key: &CacheKey,
    samples: &[(u64, DecisionSample)],
) -> Result<(), RsmpError> {
    let io = |e: std::io::Error| damaged(path, format!("writing: {e}"));
    let enc = |e: postcard::Error| damaged(path, format!("encoding: {e}"));
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let tmp = PathBuf::from(format!("{}.tmp-{}", path.display(), std::process::id()));
    let file = std::fs::File::create(&tmp).map_err(io)?;
    let mut w = std::io::BufWriter::new(file);
    let header = postcard::to_stdvec(&Header {
        key: key.clone(),
        records: samples.len() as u64,
    })
    .map_err(enc)?;
    w.write_all(MAGIC).map_err(io)?;
    w.write_all(&CACHE_FORMAT.to_le_bytes()).map_err(io)?;
    w.write_all(&(header.len() as u32).to_le_bytes())
        .map_err(io)?;
    w.write_all(&header).map_err(io)?;
    for (episode_id, s) in samples {
        let rec = postcard::to_stdvec(&Stored::new(*episode_id, s)).map_err(enc)?;
        w.write_all(&(rec.len() as u32).to_le_bytes()).map_err(io)?;
        w.write_all(&rec).map_err(io)?;
    }
    w.into_inner()
        .map_err(|e| io(e.into_error()))?
        .sync_all()
        .map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// The key a cache file was written under, or `None` when there is no file at `path`.
pub fn read_key(path: &Path) -> Result<Option<CacheKey>, RsmpError> {
    let mut r = match std::fs::File::open(path) {
        Ok(f) => std::io::BufReader::new(f),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(damaged(path, format!("opening: {e}"))),
    };
    Ok(Some(read_header(path, &mut r)?.key))
}

fn read_header(path: &Path, r: &mut impl Read) -> Result<Header, RsmpError> {
    let mut magic = [0u8; 8];
    r.read_exact(&mut magic)
        .map_err(|e| damaged(path, format!("reading the header: {e}")))?;
    if &magic != MAGIC {
        return Err(damaged(path, "not a clash sample cache (bad magic)"));
    }
    let format = read_u32(path, r, "the format")?;
    if format != CACHE_FORMAT {
        return Err(damaged(
            path,
            format!("format {format}, this build reads {CACHE_FORMAT}"),
        ));
    }
    let n = read_u32(path, r, "the header length")? as usize;
    let bytes = read_bytes(path, r, n, "the header")?;
    postcard::from_bytes(&bytes).map_err(|e| damaged(path, format!("decoding the header: {e}")))
}

fn read_u32(path: &Path, r: &mut impl Read, what: &str) -> Result<u32, RsmpError> {
    let mut b = [0u8; 4];
    r.read_exact(&mut b)
        .map_err(|e| damaged(path, format!("reading {what}: {e}")))?;
    Ok(u32::from_le_bytes(b))
}

fn read_bytes(path: &Path, r: &mut impl Read, n: usize, what: &str) -> Result<Vec<u8>, RsmpError> {
    // A corrupt length must not allocate gigabytes: records are a few kilobytes.
    if n > 64 << 20 {
        return Err(damaged(path, format!("{what} claims {n} bytes")));
    }
    let mut b = vec![0u8; n];
    r.read_exact(&mut b)
        .map_err(|e| damaged(path, format!("reading {what}: {e}")))?;
    Ok(b)
}

/// Read the samples of `path`, which must have been written under `key`; `text` gives each
/// record's instruction states from the id of the episode that made it, and may give more
/// than one (the other instructions of the same path): the record is then repeated with
/// each.
pub fn read_samples(
    path: &Path,
    key: &CacheKey,
    text: &mut dyn FnMut(u64) -> Result<Vec<Arc<TextStates>>, RsmpError>,
) -> Result<Vec<DecisionSample>, RsmpError> {
    let file = std::fs::File::open(path).map_err(|e| damaged(path, format!("opening: {e}")))?;
    let mut r = std::io::BufReader::new(file);
    let header = read_header(path, &mut r)?;
    if &header.key != key {
        return Err(damaged(
            path,
            format!(
                "written for CNN {} / {:?}, wanted {} / {:?}",
                header.key.cnn_sha256, header.key.recipe, key.cnn_sha256, key.recipe
            ),
        ));
    }
    let mut out = Vec::new();
    for k in 0..header.records {
        let what = format!("record {k} of {}", header.records);
        let n = read_u32(path, &mut r, &what)? as usize;
        let bytes = read_bytes(path, &mut r, n, &what)?;
        let rec: Stored = postcard::from_bytes(&bytes)
            .map_err(|e| damaged(path, format!("decoding {what}: {e}")))?;
        let texts = text(rec.episode_id)?;
        if let Some((first, rest)) = texts.split_first() {
            let s = rec.sample(first.clone());
            let copies: Vec<DecisionSample> = rest
                .iter()
                .map(|t| DecisionSample {
                    text: t.clone(),
                    ..s.clone()
                })
                .collect();
            out.push(s);
            out.extend(copies);
        }
    }
    let mut extra = [0u8; 1];
    if r.read(&mut extra).map_err(|e| damaged(path, e))? != 0 {
        return Err(damaged(
            path,
            format!("bytes after its {} records", header.records),
        ));
    }
    Ok(out)
}
