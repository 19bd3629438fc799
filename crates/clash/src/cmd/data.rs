use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Read and validate a split file or a gt file; prints "episodes: N".
    Check { file: PathBuf },
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::Check { file } => {
            let name = file.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name.ends_with("_gt.json.gz") || name.ends_with("_gt.json") {
                let gt = clash_data::read_gt(&file)?;
                println!("episodes: {}", gt.len());
            } else {
                let split = clash_data::read_split(&file)?;
                let scenes: std::collections::BTreeSet<&str> =
                    split.episodes.iter().map(|e| e.scene_id.as_str()).collect();
                let with_goals = split
                    .episodes
                    .iter()
                    .filter(|e| !e.goals.is_empty())
                    .count();
                println!("episodes: {}", split.episodes.len());
                println!("scenes: {}", scenes.len());
                println!("with goals: {with_goals}");
                println!("vocabulary: {}", split.instruction_vocab.num_vocab);
                // The gt file beside it must belong to these episodes.
                let gt_name = match name.strip_suffix(".json.gz") {
                    Some(stem) => format!("{stem}_gt.json.gz"),
                    None => format!("{}_gt.json", name.trim_end_matches(".json")),
                };
                let gt_path = file.with_file_name(gt_name);
                if gt_path != file && gt_path.is_file() {
                    let gt = clash_data::read_gt(&gt_path)?;
                    clash_data::check_gt_matches(&gt_path, &split.episodes, &gt)?;
                    println!("gt: {} matches every episode", gt_path.display());
                }
            }
            Ok(())
        }
    }
}
