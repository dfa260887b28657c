//! `canopy-inspect PATH [--json]`: describes a bag (like `ros2 bag info`, plus warnings where
//! metadata.yaml disagrees with the messages) or a dataset (a directory with `meta/`): counts,
//! tasks, files, schema, per-column stats and canonical flags.
//!
//! The dataset's per-column statistics and flags count are computed over its data files by
//! polars.
//!
//! `canopy-inspect DATASET --png out.png [--episode E] [--frames 0,10,20]` draws one episode's
//! clouds, raw beside canonical, in top and side views (see `canopy::inspect::figure`).
//!
//! `canopy-inspect DATASET --sql "SELECT ..." [--json] [--max-rows N]` runs a polars SQL query
//! over the tables `frames` (every data row), `episodes` (`meta/episodes/`) and `tasks`, and
//! prints the result as a table (the first N rows; the last line says how many there are) or,
//! with `--json`, every row as a JSON object. Quote dotted column names:
//! `SELECT episode_index, COUNT(*) AS flagged FROM frames WHERE "canonical.flags" <> 0
//! GROUP BY episode_index`.

use anyhow::{Context, Result};
use canopy::dataset::Dataset;
use canopy::inspect::{
    ColorMode, FigureOptions, episode_figure, render_table, rows_json, sql, summarize,
    write_png_atomic,
};
use clap::{Parser, ValueEnum};
use std::path::{Path, PathBuf};

#[derive(Parser, Debug)]
#[command(
    name = "canopy-inspect",
    version,
    about = "Describe a bag or a dataset; query a dataset with SQL; draw an episode's clouds \
             (raw vs canonical)"
)]
struct Args {
    /// A rosbag2 directory, its metadata.yaml, a .db3 / .db3.zstd file, a .mcap file, or a
    /// dataset directory (one with meta/info.json).
    path: PathBuf,
    /// Print machine-readable JSON instead of text (with --sql: an array of row objects).
    #[arg(long)]
    json: bool,
    /// Run a polars SQL query over the dataset (datasets only). Tables: `frames` (every row of
    /// the data files), `episodes` (meta/episodes/), `tasks` (meta/tasks.parquet). Quote
    /// dotted column names: "observation.state", "canonical.flags".
    #[arg(long, value_name = "QUERY", conflicts_with = "png")]
    sql: Option<String>,
    /// Rows of a --sql result printed as text (the last line gives the total); --json prints
    /// every row.
    #[arg(long, value_name = "N", default_value_t = 50, requires = "sql")]
    max_rows: usize,
    /// Draw a figure of one episode into this PNG file (datasets only). Rows: frames (number
    /// on the left). Columns: raw top (x right, y up), raw side (x right, z up), then
    /// canonical top and side when the dataset has canonical.points. Crosses: the EE
    /// position; red / green / blue lines: the canonical frame's x / y / z axes.
    #[arg(long, value_name = "OUT.png")]
    png: Option<PathBuf>,
    /// The episode to draw.
    #[arg(long, short, default_value_t = 0, requires = "png")]
    episode: usize,
    /// Frames to draw, comma separated (default: first, middle and last).
    #[arg(long, value_delimiter = ',', requires = "png")]
    frames: Option<Vec<usize>>,
    /// How to colour the points.
    #[arg(long, value_enum, default_value_t = Color::Auto, requires = "png")]
    color: Color,
    /// Side of one panel in pixels.
    #[arg(long, default_value_t = canopy::inspect::figure::DEFAULT_PANEL, requires = "png")]
    panel: u32,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Color {
    /// Stored colours when present, else height.
    Auto,
    /// By height (z).
    Height,
    /// The stored observation.colors.
    Rgb,
}

/// A dataset: a directory with meta/info.json, or with a meta/ directory (an unfinished one,
/// which the reader then explains).
fn is_dataset(path: &Path) -> bool {
    path.is_dir() && (path.join("meta/info.json").is_file() || path.join("meta").is_dir())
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

/// Writes to stdout; a closed pipe (`canopy-inspect DS | head`) ends the output quietly.
fn emit(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn inspect_bag(args: &Args) -> Result<()> {
    let info = canopy::bag::info(&args.path)
        .with_context(|| format!("cannot read bag {}", args.path.display()))?;
    if args.json {
        emit(&format!("{}\n", serde_json::to_string_pretty(&info)?))?;
    } else {
        emit(&info.to_string())?;
    }
    Ok(())
}

fn inspect_dataset(args: &Args) -> Result<()> {
    let ds = Dataset::open(&args.path)
        .with_context(|| format!("cannot open dataset {}", args.path.display()))?;
    if let Some(out) = &args.png {
        let opts = FigureOptions {
            frames: args.frames.clone(),
            color: match args.color {
                Color::Auto => ColorMode::Auto,
                Color::Height => ColorMode::Height,
                Color::Rgb => ColorMode::Stored,
            },
            panel: args.panel,
        };
        let fig = episode_figure(&ds, args.episode, &opts)?;
        write_png_atomic(&fig.image, out)?;
        let frames: Vec<String> = fig.frames.iter().map(usize::to_string).collect();
        emit(&format!(
            "{}: episode {}, frames {}, {} x {} px, {} columns ({}), coloured by {}\n",
            out.display(),
            fig.episode,
            frames.join(", "),
            fig.image.width(),
            fig.image.height(),
            if fig.canonical { 4 } else { 2 },
            if fig.canonical {
                "raw top, raw side, canonical top, canonical side"
            } else {
                "raw top, raw side; no canonical.points in this dataset"
            },
            match fig.color {
                ColorMode::Stored => "stored colour",
                _ => "height",
            }
        ))?;
        return Ok(());
    }
    if let Some(query) = &args.sql {
        let table = sql(&ds, query)?;
        if args.json {
            emit(&rows_json(&table)?)?;
        } else {
            let mut text = render_table(&table, args.max_rows)?;
            if table.height() > args.max_rows {
                text.push_str("(--max-rows N prints more, --json prints every row)\n");
            }
            emit(&text)?;
        }
        return Ok(());
    }
    let summary = summarize(&ds)?;
    if args.json {
        emit(&format!("{}\n", serde_json::to_string_pretty(&summary)?))?;
    } else {
        emit(&summary.to_string())?;
    }
    Ok(())
}

fn run(args: &Args) -> Result<()> {
    if !args.path.exists() {
        anyhow::bail!("{}: no such file or directory", args.path.display());
    }
    if is_dataset(&args.path) {
        return inspect_dataset(args);
    }
    if args.png.is_some() {
        anyhow::bail!("{}: --png needs a dataset directory", args.path.display());
    }
    if args.sql.is_some() {
        anyhow::bail!("{}: --sql needs a dataset directory", args.path.display());
    }
    if is_bag(&args.path) {
        return inspect_bag(args);
    }
    anyhow::bail!(
        "{}: not a bag (no metadata.yaml, .db3 or .mcap file in it) and not a dataset (no \
         meta/info.json)",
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
