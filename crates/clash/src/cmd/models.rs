//! `clash models list|install`: where the shipped models are found, and a copy of them for an
//! installed `clash`.

use anyhow::Result;
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum Command {
    /// Each shipped model, the folder it is read from and the places looked in, in order.
    List {
        /// One JSON object per line instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Copy the shipped models to DIR (default `$XDG_DATA_HOME/clash/models`, else
    /// `~/.local/share/clash/models`, where an installed `clash` looks), so that a `clash`
    /// from `cargo install --path crates/clash` keeps working without the source tree.
    Install {
        #[arg(long)]
        to: Option<PathBuf>,
    },
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::List { json } => {
            for m in clash::models::locate() {
                if json {
                    println!("{}", serde_json::to_string(&m)?);
                    continue;
                }
                let found = m
                    .found
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_else(|| "not found".into());
                println!("{:<22} {found}", m.name);
            }
        }
        Command::Install { to } => {
            let dest = match to {
                Some(d) => d,
                None => clash::models::default_install_dir()?,
            };
            for (name, from, to) in clash::models::install(&dest)? {
                if from == to {
                    println!("{name}: already in {}", to.display());
                } else {
                    println!("{name}: {} → {}", from.display(), to.display());
                }
            }
        }
    }
    Ok(())
}
