//! `phil-coproc`: see [`phil_coproc::main`].

fn main() -> std::process::ExitCode {
    phil_coproc::main()
}
