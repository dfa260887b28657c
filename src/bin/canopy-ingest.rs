//! `canopy-ingest`: not built yet (see the README's stage list).

#[path = "../cli/mod.rs"]
mod cli;

fn main() -> std::process::ExitCode {
    cli::stages::not_implemented_main("ingest")
}
