//! The shipped model folders (`models/` of the source tree): where an installed `clash` finds
//! each, and copying them to the user's data folder so that a `clash` installed with `cargo
//! install --path crates/clash` keeps working once the checkout is gone.

use anyhow::{bail, Context, Result};
use clash_agent::spec::{shipped_model_candidates, user_models_dir, SHIPPED_MODELS};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// One shipped model: the folder it is read from (the first candidate that exists) and the
/// places looked in, in order.
#[derive(Debug, Clone, Serialize)]
pub struct ModelLocation {
    pub name: String,
    pub found: Option<PathBuf>,
    pub candidates: Vec<PathBuf>,
}

/// Where each shipped model is found now.
pub fn locate() -> Vec<ModelLocation> {
    SHIPPED_MODELS
        .iter()
        .map(|&name| {
            let candidates = shipped_model_candidates(name);
            let found = candidates.iter().find(|d| d.is_dir()).cloned();
            ModelLocation {
                name: name.to_string(),
                found,
                candidates,
            }
        })
        .collect()
}

/// The folder `clash models install` writes by default ([`user_models_dir`]).
pub fn default_install_dir() -> Result<PathBuf> {
    user_models_dir().context("neither XDG_DATA_HOME nor HOME is set: give --to DIR")
}

/// Copy every shipped model found now into `dest/<name>` (each through a temporary folder
/// renamed into place, so a cut copy leaves no half folder); returns (name, from, to).
pub fn install(dest: &Path) -> Result<Vec<(String, PathBuf, PathBuf)>> {
    let located = locate();
    let missing: Vec<&str> = located
        .iter()
        .filter(|m| m.found.is_none())
        .map(|m| m.name.as_str())
        .collect();
    if !missing.is_empty() {
        bail!(
            "the shipped models {} were not found (`clash models list` says where it looked); run this from a clash built in the source tree, or set CLASH_MODELS_DIR to its models/",
            missing.join(", ")
        );
    }
    std::fs::create_dir_all(dest).with_context(|| format!("creating {}", dest.display()))?;
    let dest = dest
        .canonicalize()
        .with_context(|| format!("{}", dest.display()))?;
    let mut done = Vec::new();
    for m in located {
        let from = m.found.unwrap_or_default().canonicalize()?;
        let to = dest.join(&m.name);
        if from == to {
            done.push((m.name, from, to));
            continue;
        }
        let tmp = dest.join(format!(".{}.partial", m.name));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).with_context(|| format!("{}", tmp.display()))?;
        }
        copy_dir(&from, &tmp)?;
        if to.exists() {
            std::fs::remove_dir_all(&to).with_context(|| format!("replacing {}", to.display()))?;
        }
        std::fs::rename(&tmp, &to).with_context(|| format!("{}", to.display()))?;
        done.push((m.name, from, to));
    }
    Ok(done)
}

fn copy_dir(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for entry in std::fs::read_dir(from).with_context(|| format!("reading {}", from.display()))? {
        let entry = entry?;
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if std::fs::metadata(&src)?.is_dir() {
            copy_dir(&src, &dst)?;
        } else {
            std::fs::copy(&src, &dst)
                .with_context(|| format!("copying {} to {}", src.display(), dst.display()))?;
        }
    }
    Ok(())
}
