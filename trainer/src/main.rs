//! The `swarmpilot` command-line tool.

fn main() -> std::process::ExitCode {
    swarmpilot_trainer::cli::main()
}
