//! The `goalrl` binary: parses the command line and hands over to the subcommand.

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let cli = goalrl::cli::Cli::parse();
    goalrl::logging::init();
    goalrl::cli::run(cli)
}
