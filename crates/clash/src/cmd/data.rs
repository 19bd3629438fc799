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
            }
            Ok(())
        }
    }
}
