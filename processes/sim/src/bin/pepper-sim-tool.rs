//! Stand-alone front end for the `pepper sim` commands until the `pepper` CLI wires them.

use clap::Parser;

#[derive(Parser)]
#[command(
    name = "pepper-sim-tool",
    about = "Simulated field: datasets, sequences, snapshots"
)]
struct Cli {
    #[command(subcommand)]
    command: pepper_sim::cli::SimCommand,
}

fn main() -> anyhow::Result<()> {
    pepper_sim::cli::run_sim_command(Cli::parse().command)
}
