//! The command line every stage binary shares.

use std::path::{Path, PathBuf};

/// Default configuration: everything simulated.
pub const DEFAULT_CONFIG_PATH: &str = "config/sim.toml";

/// Options of every `pepper-<stage>` binary.
#[derive(Debug, Clone, clap::Args)]
pub struct StageArgs {
    /// Configuration file.
    #[arg(long, default_value = DEFAULT_CONFIG_PATH)]
    pub config: PathBuf,
    /// Write a Chrome trace (tracing spans) of this process to FILE (open it in Perfetto).
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
}

impl StageArgs {
    /// The configuration file and the trace file, as `pepper_shared_types::stage::run_stage`
    /// takes them (it loads the configuration with [`crate::load`], exiting 2 when it is bad).
    pub fn paths(&self) -> (&Path, Option<&Path>) {
        (&self.config, self.trace.as_deref())
    }
}
