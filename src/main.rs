//! The `pitwall` command line: parse, load, call one library stage, write.
//!
//! Exit codes: 0 ok, 1 ran but a check failed, 2 error. A broken pipe exits 0.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

/// Recorded racing laps in; identified vehicle models, GP error compensation, time-optimal
/// plans and MPC tracking out.
#[derive(Debug, Parser)]
#[command(name = "pitwall", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print version and build information.
    Info(cli::info::Args),
    /// Plan a lap: curvature-optimal line or time-optimal trajectory.
    Plan(cli::plan::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(a) => cli::info::run(a),
        Command::Plan(a) => cli::plan::run(a),
    };
    cli::finish(result)
}
