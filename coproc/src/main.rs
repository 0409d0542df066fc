//! `phil-coproc`: see [`phil_coproc::cli`].

fn main() -> std::process::ExitCode {
    phil_coproc::cli::main()
}
