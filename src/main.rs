//! The `goalrl` binary: parses the command line and hands over to the subcommand.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = goalrl::cli::Cli::parse();
    goalrl::logging::init(cli.log_file.as_deref());
    match goalrl::cli::run(cli) {
        Ok(code) => std::process::ExitCode::from(code as u8),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(goalrl::run::process::exit::FAILED as u8)
        }
    }
}
