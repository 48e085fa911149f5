//! `perception-server run`.
//!
//! Placeholder owned by the issue that builds it: it parses its arguments and
//! refuses to run until that work lands.

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Remaining arguments (replaced by the real ones when the command lands).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the command.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("not built yet")
}
