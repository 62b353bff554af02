//! `pitwall info`: version and build facts.

/// Print version and build information.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pitwall info`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    let v = serde_json::json!({
        "pitwall_version": env!("CARGO_PKG_VERSION"),
        "threads": rayon::current_num_threads(),
    });
    if args.json {
        super::print_json(&v)?;
    } else {
        eprintln!("pitwall {}", env!("CARGO_PKG_VERSION"));
    }
    Ok(super::Outcome::Ok)
}
