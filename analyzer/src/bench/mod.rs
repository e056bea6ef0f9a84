//! Transport benchmark (in progress).

/// Options of `grainflow-analyze bench-transport`.
#[derive(Clone, Debug, clap::Args)]
pub struct TransportBenchArgs {
    /// Internal: run as the receiving peer process.
    #[arg(long, hide = true)]
    pub peer: Option<String>,
    /// Smaller and fewer frames (a quick look).
    #[arg(long)]
    pub quick: bool,
}

/// Runs the transport benchmark and prints its table.
pub fn transport(_args: &TransportBenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
