//! `perception-server replay`: scaffolding; the MCAP engineer fills it in.

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The MCAP file.
    #[arg(value_name = "FILE.mcap")]
    pub file: std::path::PathBuf,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::bail!("{} is not built yet", args.file.display())
}
