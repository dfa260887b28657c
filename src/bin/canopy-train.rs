//! `canopy-train`: not built yet (see the README's stage list).

fn main() -> std::process::ExitCode {
    eprintln!("{}", canopy::cli::Stage::Train.not_implemented_line());
    std::process::ExitCode::from(2)
}
