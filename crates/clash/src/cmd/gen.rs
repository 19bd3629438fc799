use crate::dataset::write_dataset;
use anyhow::{Context, Result};
use clash_world::episodes::DatasetConfig;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Output directory (R2R-CE layout: DIR/{split}/{split}.json.gz, DIR/scenes/).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the whole dataset: same seed, byte-identical files.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A JSON file with a DatasetConfig (scene counts, paths per scene, …); defaults otherwise.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Instruction style: `r2r` (routes, step by step) or `reverie` (short instructions that
    /// name the goal room and a target object, without the route; the episodes also carry
    /// the object's `objId`, `object_category` and `object_position`). Overrides the config's.
    #[arg(long, value_enum)]
    style: Option<Style>,
    /// Write the pretraining corpus instead (ScaleVLN's role): `--scenes` houses from a seed
    /// stream of their own, none equal to a train/val/test house of any `--seed` dataset,
    /// with teacher paths and speaker instructions in one split, `OUT/augment/augment.json.gz`.
    #[arg(long, conflicts_with_all = ["config", "style"])]
    augment: bool,
    /// Houses of the `--augment` corpus.
    #[arg(long, default_value_t = 800, requires = "augment")]
    scenes: usize,
    /// Teacher paths per house of the `--augment` corpus (three instructions each).
    #[arg(long, default_value_t = 10, requires = "augment")]
    paths_per_scene: usize,
}

/// `clash gen --style`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Style {
    R2r,
    Reverie,
}

pub fn run(a: Args) -> Result<()> {
    let cfg = if a.augment {
        if a.scenes == 0 || a.paths_per_scene == 0 {
            anyhow::bail!("--scenes and --paths-per-scene must be positive");
        }
        DatasetConfig::augment(a.seed, a.scenes, a.paths_per_scene)
    } else {
        dataset_config(&a)?
    };
    let t = std::time::Instant::now();
    write_dataset(&a.out, &cfg)?;
    let manifest: Manifest = serde_json::from_str(
        &std::fs::read_to_string(a.out.join("dataset.json"))
            .with_context(|| format!("reading {}", a.out.join("dataset.json").display()))?,
    )
    .with_context(|| format!("parsing {}", a.out.join("dataset.json").display()))?;
    println!(
        "wrote {} in {:.1} s: {} scenes, episodes {}",
        a.out.display(),
        t.elapsed().as_secs_f64(),
        manifest.scenes,
        serde_json::to_string(&manifest.episodes)?
    );
    Ok(())
}

/// What `gen` prints of the `dataset.json` it wrote.
#[derive(serde::Deserialize)]
struct Manifest {
    scenes: usize,
    episodes: std::collections::BTreeMap<String, usize>,
}

fn dataset_config(a: &Args) -> Result<DatasetConfig> {
    let mut cfg: DatasetConfig = match &a.config {
        Some(p) => serde_json::from_str(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        )
        .with_context(|| format!("parsing dataset config {}", p.display()))?,
        None => DatasetConfig::default(),
    };
    cfg.seed = a.seed;
    if let Some(style) = a.style {
        cfg.style = match style {
            Style::R2r => clash_core::TaskStyle::R2r,
            Style::Reverie => clash_core::TaskStyle::Reverie,
        };
    }
    Ok(cfg)
}
