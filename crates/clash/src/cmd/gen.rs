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
}

/// `clash gen --style`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Style {
    R2r,
    Reverie,
}

pub fn run(a: Args) -> Result<()> {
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
    let t = std::time::Instant::now();
    write_dataset(&a.out, &cfg)?;
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.out.join("dataset.json"))?)?;
    println!(
        "wrote {} in {:.1} s: {} scenes, episodes {}",
        a.out.display(),
        t.elapsed().as_secs_f64(),
        manifest["scenes"],
        manifest["episodes"]
    );
    Ok(())
}
