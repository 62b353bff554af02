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
    /// Turn recorded logs (MCAP, ROS 2 bags, CSV, Parquet) into a lap table.
    Ingest(cli::ingest::Args),
    /// Run a SQL query over lap tables.
    Query(cli::query::Args),
    /// Simulate and record laps of the high-fidelity plant with the baseline driver.
    Sim(cli::sim::Args),
    /// Fit, validate or use Gaussian-process compensation models.
    Gp(cli::gp::Args),
    /// Planning and MPC residuals of the nominal model on recorded laps.
    Residuals(cli::residuals::Args),
    /// Score and select GP features from a residual table.
    Features(cli::features::Args),
    /// Identify the nominal model's parameters from recorded laps.
    Sysid(cli::sysid::Args),
    /// Plan a lap: curvature-optimal line or time-optimal trajectory.
    Plan(cli::plan::Args),
    /// Drive laps with the MPC (optionally GP-compensated) tracking a plan, and record them.
    Drive(cli::drive::Args),
    /// The paper's iterative Double-GPR experiment: Table II, Fig. 4 and Fig. 5.
    Experiment(cli::experiment::Args),
    /// Find, name and fit the physical effects the model misses.
    Diagnose(cli::diagnose::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(a) => cli::info::run(a),
        Command::Ingest(a) => cli::ingest::run(a),
        Command::Query(a) => cli::query::run(a),
        Command::Sim(a) => cli::sim::run(a),
        Command::Gp(a) => cli::gp::run(a),
        Command::Residuals(a) => cli::residuals::run(a),
        Command::Features(a) => cli::features::run(a),
        Command::Sysid(a) => cli::sysid::run(a),
        Command::Plan(a) => cli::plan::run(a),
        Command::Drive(a) => cli::drive::run(a),
        Command::Experiment(a) => cli::experiment::run(a),
        Command::Diagnose(a) => cli::diagnose::run(a),
    };
    cli::finish(result)
}
