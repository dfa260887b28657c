//! `canopy-eval`: not built yet (see the README's stage list).

fn main() -> std::process::ExitCode {
    eprintln!("{}", canopy::cli::Stage::Eval.not_implemented_line());
    std::process::ExitCode::from(2)
}
