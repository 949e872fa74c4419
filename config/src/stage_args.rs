//! The command line every stage binary shares.

use crate::{load, Config};
use std::path::PathBuf;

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
    /// Loads the configuration or exits with status 2 and a message naming the file and key:
    /// a stage with a bad configuration must not touch any device.
    pub fn load_or_exit(&self, stage: &str) -> Config {
        match load(&self.config) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("pepper-{stage}: {e}");
                std::process::exit(2);
            }
        }
    }
}
