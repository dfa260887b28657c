//! `canopy-inspect PATH [--json]`: describes a bag (like `ros2 bag info`, plus warnings where
//! metadata.yaml disagrees with the messages). Later it also inspects datasets.

use anyhow::{Context, Result};
use clap::Parser;
use std::path::{Path, PathBuf};

#[derive(Parser, Debug)]
#[command(
    name = "canopy-inspect",
    version,
    about = "Describe a bag (or, later, a dataset)"
)]
struct Args {
    /// A rosbag2 directory, its metadata.yaml, a .db3 / .db3.zstd file or a .mcap file.
    path: PathBuf,
    /// Print machine-readable JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// A bag: any regular file (the library recognizes SQLite, MCAP and zstd by content) or a
/// directory with a metadata.yaml or storage files in it.
fn is_bag(path: &Path) -> bool {
    if path.is_file() {
        return true;
    }
    if path.join("metadata.yaml").is_file() {
        return true;
    }
    std::fs::read_dir(path).is_ok_and(|entries| {
        entries.flatten().any(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            [".db3", ".db3.zstd", ".mcap", ".mcap.zstd"]
                .iter()
                .any(|ext| n.ends_with(ext))
        })
    })
}

fn inspect_bag(args: &Args) -> Result<()> {
    let info = canopy::bag::info(&args.path)
        .with_context(|| format!("cannot read bag {}", args.path.display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{info}");
    }
    Ok(())
}

fn run(args: &Args) -> Result<()> {
    if !args.path.exists() {
        anyhow::bail!("{}: no such file or directory", args.path.display());
    }
    if is_bag(&args.path) {
        return inspect_bag(args);
    }
    anyhow::bail!(
        "{}: not a bag (no metadata.yaml, .db3 or .mcap file in it); dataset inspection is not \
         built yet",
        args.path.display()
    )
}

fn main() {
    let args = Args::parse();
    if let Err(e) = run(&args) {
        eprintln!("canopy-inspect: {e:#}");
        std::process::exit(1);
    }
}
