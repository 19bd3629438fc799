//! `clash bench waypoints`' baseline: scikit-learn's (and OpenCV's) K-means on the same point
//! sets, run by `benches/kmeans_sklearn.py` when `python3` has them.

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// What `benches/kmeans_sklearn.py` prints (a library it lacks gives nulls).
#[derive(Debug, Default, Deserialize)]
pub(super) struct BaselineReport {
    pub(super) sklearn_kmeans_median_ms: Option<f64>,
    pub(super) sklearn_kmeans_p99_ms: Option<f64>,
    pub(super) sklearn_version: Option<String>,
    pub(super) opencv_kmeans_median_ms: Option<f64>,
    pub(super) opencv_kmeans_p99_ms: Option<f64>,
    pub(super) opencv_version: Option<String>,
}

/// Run `benches/kmeans_sklearn.py` on the point sets; no numbers (said on stderr by the
/// runner) when Python or both libraries are missing.
pub(super) fn sklearn_kmeans(
    sets: &[Vec<[f64; 2]>],
    k: usize,
    max_iter: usize,
) -> Result<BaselineReport> {
    let dir = tempfile::tempdir().context("a temporary folder for the baselines' input")?;
    let input = dir.path().join("points.json");
    #[derive(Serialize)]
    struct Input<'a> {
        k: usize,
        max_iter: usize,
        point_sets: &'a [Vec<[f64; 2]>],
    }
    let text = serde_json::to_string(&Input {
        k,
        max_iter,
        point_sets: sets,
    })?;
    std::fs::write(&input, text).with_context(|| format!("writing {}", input.display()))?;
    let Some(out) = super::bench::run_script("kmeans_sklearn.py", &input, "scikit-learn") else {
        return Ok(BaselineReport::default());
    };
    serde_json::from_slice(&out).context("benches/kmeans_sklearn.py printed no report")
}
