//! The run folder, and who may write it. One type owns what a run folder holds: the lock that
//! lets one process write it at a time, `run.json` (the settings a resume must match),
//! `episodes.jsonl` (one line per finished episode) with its resume and duplicate rules, and
//! the per-episode side files (`trace.jsonl`, `rlmr_calls.jsonl`) kept in step with it.
//!
//! The lock is an OS file lock (`flock` on Linux, also over NFS) on `RUN/.clash-lock`: the
//! kernel releases it when the holder dies, so a SIGKILL, a crash or a preempted cluster job
//! leaves no stale lock, and a second writer is refused at once naming the holder.

use crate::error::{io, EvalError};
use crate::runner::{EpisodeRecord, RunManifest};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// Name of the lock file inside a run folder.
pub const LOCK_FILE: &str = ".clash-lock";

/// Who holds a run folder's lock (written into the lock file by its holder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LockHolder {
    pub pid: u32,
    pub host: String,
    /// Unix time the lock was taken.
    pub since_unix_s: u64,
    /// The holder's command line.
    pub command: String,
    /// `SLURM_JOB_ID` (and `_ARRAY_TASK_ID`) when the holder runs under Slurm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm_job: Option<String>,
}

impl LockHolder {
    fn this_process() -> Self {
        let slurm_job = std::env::var("SLURM_JOB_ID").ok().map(|j| {
            match std::env::var("SLURM_ARRAY_TASK_ID") {
                Ok(t) => format!("{j} (array task {t})"),
                Err(_) => j,
            }
        });
        Self {
            pid: std::process::id(),
            host: host_name(),
            since_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            command: std::env::args().collect::<Vec<_>>().join(" "),
            slurm_job,
        }
    }

    /// `pid 123 on host-a (Slurm job 77), since 2026-…: clash eval …`.
    pub fn describe(&self) -> String {
        let slurm = self
            .slurm_job
            .as_ref()
            .map(|j| format!(", Slurm job {j}"))
            .unwrap_or_default();
        format!(
            "pid {} on {}{slurm}, since unix time {}: `{}`",
            self.pid, self.host, self.since_unix_s, self.command
        )
    }
}

/// The machine's name: the kernel's (Linux), else `$HOSTNAME`.
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "an unknown host".to_string())
}

/// A run folder this process writes, locked for as long as the value lives.
#[derive(Debug)]
pub struct RunDir {
    dir: PathBuf,
    _lock: File,
}

/// Records read from a run's `episodes.jsonl`: each episode once (the first line of an id
/// that appears more than once), and the ids that did.
#[derive(Debug, Default)]
pub struct RunRecords {
    pub records: Vec<EpisodeRecord>,
    pub duplicates: Vec<u64>,
}

/// What [`RunDir::resume`] found and repaired.
#[derive(Debug, Default)]
pub struct Resume {
    /// Episodes already written, each once.
    pub done: BTreeSet<u64>,
    /// Ids that had more than one line (the later lines were removed).
    pub collapsed: Vec<u64>,
    /// Whether a last line cut by a crash was removed.
    pub cut_line: bool,
}

impl RunDir {
    pub const EPISODES: &'static str = "episodes.jsonl";
    pub const MANIFEST: &'static str = "run.json";

    /// Create `dir` if needed and take its lock; refused at once (no waiting) while another
    /// process holds it, with an error naming the folder and the holder.
    pub fn lock(dir: &Path) -> Result<Self, EvalError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let path = dir.join(LOCK_FILE);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io(&path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                let holder = file
                    .read_to_string(&mut text)
                    .ok()
                    .and_then(|_| serde_json::from_str::<LockHolder>(&text).ok())
                    .map(|h| h.describe())
                    .unwrap_or_else(|| "a process that is still starting".to_string());
                return Err(EvalError::Locked {
                    dir: dir.to_path_buf(),
                    holder,
                });
            }
            Err(TryLockError::Error(e)) => return Err(io(&path)(e)),
        }
        let me = crate::error::to_json(&path, &LockHolder::this_process(), false)?;
        file.set_len(0)
            .and_then(|_| file.rewind())
            .and_then(|_| file.write_all(me.as_bytes()))
            .and_then(|_| file.flush())
            .map_err(io(&path))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            _lock: file,
        })
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    pub fn episodes_path(&self) -> PathBuf {
        self.dir.join(Self::EPISODES)
    }

    /// Write `run.json` on a fresh folder; on an existing one, check it asks for the same run.
    pub fn check_manifest(&self, manifest: &RunManifest) -> Result<(), EvalError> {
        let path = self.dir.join(Self::MANIFEST);
        if !path.exists() {
            let text = crate::error::to_json(&path, manifest, true)?;
            return std::fs::write(&path, text).map_err(io(&path));
        }
        let old = read_manifest(&path)?;
        if &old != manifest {
            return Err(EvalError::ManifestMismatch {
                dir: self.dir.clone(),
                what: crate::runner::manifest_differences(&old, manifest).join("; "),
            });
        }
        Ok(())
    }

    /// Make `episodes.jsonl` ready to append to: a last line cut by a crash goes, and so do
    /// the later lines of an episode written more than once (by a writer that ran before
    /// folders were locked); returns the episodes done.
    pub fn resume(&self) -> Result<Resume, EvalError> {
        let path = self.episodes_path();
        if !path.exists() {
            return Ok(Resume::default());
        }
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        let complete = complete_len(&bytes);
        let parsed = parse_records(&path, &bytes[..complete])?;
        let cut_line = complete < bytes.len();
        if !parsed.duplicates.is_empty() {
            let mut text = String::new();
            for r in &parsed.records {
                text.push_str(&crate::error::to_json(&path, r, false)?);
                text.push('\n');
            }
            replace(&path, text.as_bytes())?;
        } else if cut_line {
            let f = OpenOptions::new()
                .write(true)
                .open(&path)
                .map_err(io(&path))?;
            f.set_len(complete as u64).map_err(io(&path))?;
        }
        Ok(Resume {
            done: parsed.records.iter().map(|r| r.episode_id).collect(),
            collapsed: parsed.duplicates,
            cut_line,
        })
    }

    /// Keep the JSONL lines of the side file `name` whose `episode_id` is in `keep`; a line
    /// cut by a crash or without an id goes too. Rewritten through a temporary file; returns
    /// the number of lines dropped.
    pub fn retain_episode_lines(
        &self,
        name: &str,
        keep: &BTreeSet<u64>,
    ) -> Result<usize, EvalError> {
        let path = self.dir.join(name);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            // No side file: the run did not write this kind.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
            Err(e) => return Err(io(&path)(e)),
        };
        #[derive(Deserialize)]
        struct Id {
            episode_id: u64,
        }
        let mut kept = String::with_capacity(text.len());
        let mut dropped = 0;
        for line in text.split_inclusive('\n') {
            let id = line
                .ends_with('\n')
                .then(|| serde_json::from_str::<Id>(line).ok())
                .flatten();
            match id {
                Some(id) if keep.contains(&id.episode_id) => kept.push_str(line),
                _ if line.trim().is_empty() => {}
                _ => dropped += 1,
            }
        }
        if dropped > 0 {
            replace(&path, kept.as_bytes())?;
        }
        Ok(dropped)
    }
}

/// Read `run.json`.
pub fn read_manifest(path: &Path) -> Result<RunManifest, EvalError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| EvalError::BadRecord {
        path: path.to_path_buf(),
        line: 1,
        reason: e.to_string(),
    })
}

/// Read the records of a run (a reader's view: nothing is repaired). A last line cut by a
/// crash is left out; an episode id written more than once counts once (its first line) and
/// is listed in `duplicates`, for the caller to name.
pub fn read_run_records(path: &Path) -> Result<RunRecords, EvalError> {
    if !path.exists() {
        return Ok(RunRecords::default());
    }
    let bytes = std::fs::read(path).map_err(io(path))?;
    parse_records(path, &bytes[..complete_len(&bytes)])
}

/// Length of `bytes` up to and with its last newline.
fn complete_len(bytes: &[u8]) -> usize {
    bytes
        .iter()
        .rposition(|b| *b == b'\n')
        .map(|i| i + 1)
        .unwrap_or(0)
}

fn parse_records(path: &Path, bytes: &[u8]) -> Result<RunRecords, EvalError> {
    let text = std::str::from_utf8(bytes).map_err(|e| EvalError::BadRecord {
        path: path.to_path_buf(),
        line: 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|b| **b == b'\n')
            .count(),
        reason: "not UTF-8".to_string(),
    })?;
    let mut seen: BTreeMap<u64, usize> = BTreeMap::new();
    let mut out = RunRecords::default();
    for (k, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let rec: EpisodeRecord = serde_json::from_str(line).map_err(|e| EvalError::BadRecord {
            path: path.to_path_buf(),
            line: k + 1,
            reason: e.to_string(),
        })?;
        let n = seen.entry(rec.episode_id).or_insert(0);
        *n += 1;
        if *n == 1 {
            out.records.push(rec);
        } else if *n == 2 {
            out.duplicates.push(rec.episode_id);
        }
    }
    Ok(out)
}

/// Replace `path`'s contents through a temporary file in the same folder and a rename, so a
/// crash leaves the old file or the new one, never half of it.
fn replace(path: &Path, bytes: &[u8]) -> Result<(), EvalError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(id: u64) -> String {
        format!(
            "{{\"episode_id\":{id},\"trajectory_id\":1,\"scene_id\":\"s\",\"sr\":1.0,\"d0\":2.0,\"stopped\":true,\"trajectory\":[],\"wall_time_s\":0.1}}\n"
        )
    }

    #[test]
    fn a_second_writer_is_refused_naming_the_holder_and_a_dropped_lock_frees_the_folder() {
        let tmp = tempfile::tempdir().expect("tmp");
        let first = RunDir::lock(tmp.path()).expect("first writer");
        let err = RunDir::lock(tmp.path()).expect_err("second writer");
        let text = err.to_string();
        assert!(text.contains(&tmp.path().display().to_string()), "{text}");
        assert!(
            text.contains(&format!("pid {}", std::process::id())),
            "{text}"
        );
        assert!(text.contains(&host_name()), "{text}");
        drop(first);
        RunDir::lock(tmp.path()).expect("free again once the holder is gone");
    }

    #[test]
    fn resume_collapses_duplicate_episodes_and_a_cut_line() {
        let tmp = tempfile::tempdir().expect("tmp");
        let p = tmp.path().join(RunDir::EPISODES);
        let text = [record(1), record(2), record(1), record(3), record(2)].concat();
        std::fs::write(&p, format!("{text}{{\"episode_id\": 9, \"tr")).expect("write");
        let read = read_run_records(&p).expect("reader");
        assert_eq!(read.records.len(), 3);
        assert_eq!(read.duplicates, vec![1, 2]);
        let run = RunDir::lock(tmp.path()).expect("lock");
        let r = run.resume().expect("resume");
        assert_eq!(r.done, [1, 2, 3].into_iter().collect());
        assert_eq!(r.collapsed, vec![1, 2]);
        assert!(r.cut_line);
        assert_eq!(
            std::fs::read_to_string(&p).expect("read"),
            [record(1), record(2), record(3)].concat()
        );
        let again = run.resume().expect("again");
        assert!(again.collapsed.is_empty() && !again.cut_line);
    }

    #[test]
    fn lines_of_unfinished_episodes_and_cut_lines_are_dropped() {
        let tmp = tempfile::tempdir().expect("tmp");
        let run = RunDir::lock(tmp.path()).expect("lock");
        let name = "rlmr_calls.jsonl";
        let p = tmp.path().join(name);
        std::fs::write(
            &p,
            "{\"episode_id\": 1, \"step\": 0}\n{\"episode_id\": 2, \"step\": 0}\n{\"episode_id\": 1, \"step\": 1}\n{\"episode_id\": 3, \"st",
        )
        .expect("write");
        let keep = [1u64].into_iter().collect();
        assert_eq!(run.retain_episode_lines(name, &keep).expect("retain"), 2);
        assert_eq!(
            std::fs::read_to_string(&p).expect("read"),
            "{\"episode_id\": 1, \"step\": 0}\n{\"episode_id\": 1, \"step\": 1}\n"
        );
        assert_eq!(run.retain_episode_lines(name, &keep).expect("again"), 0);
        assert_eq!(
            run.retain_episode_lines("none.jsonl", &keep)
                .expect("absent"),
            0
        );
    }
}
