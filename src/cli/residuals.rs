//! `pitwall residuals`: lap table + vehicle -> residual table (planning and MPC targets with
//! the candidate features) and a per-state, per-lap summary.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::json;

use pitwall::artefact::Header;
use pitwall::residual::{self, LinearizationPoint, ResidualConfig, io as rio, summary};
use pitwall::vehicle::{Model, VehicleParams};

/// Compute the model's residuals on recorded laps: y_plan = xdot - f(x, u) and
/// y_mpc = x_{k+1} - (A x_k + B u_k + D), with the candidate features.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Lap table (Parquet, from `pitwall ingest`).
    pub laps: PathBuf,
    /// Vehicle file (TOML) [default: the built-in Audi TT Cup].
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Output residual table (Parquet); the summary goes to `<out stem>.summary.csv`.
    #[arg(long, default_value = "residuals.parquet")]
    pub out: PathBuf,
    /// MPC step (s) of the MPC target.
    #[arg(long, default_value_t = 0.05)]
    pub dt: f64,
    /// Linearisation point of the MPC target: the measured state one step earlier (previous,
    /// the stand-in for the MPC's warm start) or the current sample.
    #[arg(long, value_enum, default_value_t = LinearizationPoint::Previous)]
    pub linearize_at: LinearizationPoint,
    /// Rows slower than this are dropped (m/s).
    #[arg(long, default_value_t = 3.0)]
    pub min_speed: f64,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `<out stem>.summary.csv` beside `out`.
pub fn summary_path(out: &Path) -> PathBuf {
    let stem = out
        .file_stem()
        .map_or("residuals".into(), |s| s.to_string_lossy().to_string());
    out.with_file_name(format!("{stem}.summary.csv"))
}

/// Runs `pitwall residuals`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    let config = ResidualConfig {
        dt_s: args.dt,
        linearize_at: args.linearize_at,
        min_speed_m_s: args.min_speed,
    };
    config.validate()?;
    let mut ins = vec![args.laps.as_path()];
    ins.extend(args.vehicle.as_deref());
    super::check_outputs(
        &ins,
        &[
            super::Out::Parquet(&args.out),
            super::Out::File(&summary_path(&args.out)),
        ],
    )?;
    let vehicle = VehicleParams::load_or_default(args.vehicle.as_deref())
        .context("loading the vehicle file")?;
    let pb = super::progress_bar(3, "residuals");
    pb.set_message("reading laps");
    let data = rio::read_lap_table(&args.laps)
        .with_context(|| format!("reading the lap table {}", args.laps.display()))?;
    pb.inc(1);
    pb.set_message("computing");
    let out = residual::compute(&data, &Model::new(&vehicle), &config)
        .with_context(|| format!("computing residuals of {}", args.laps.display()))?;
    pb.inc(1);
    pb.set_message("writing");
    let mut inputs = vec![args.laps.clone()];
    inputs.extend(args.vehicle.iter().cloned());
    let cfg = json!({
        "residual": &config,
        "vehicle": vehicle.name,
        "effects": vehicle.effects.names(),
        "diagnostics": &out.diagnostics,
    });
    let header = Header::new(rio::RESIDUAL_SCHEMA, rio::RESIDUAL_VERSION)
        .with_inputs(&inputs)
        .with_config(&cfg);
    let df = out.set.to_dataframe()?;
    let rows = summary::summarize(&df)?;
    let sum_path = summary_path(&args.out);
    let mut sum_header = header.clone();
    sum_header.schema = "pitwall.residuals.summary".into();
    // Both files appear together or not at all.
    pitwall::artefact::write_together(|| -> anyhow::Result<()> {
        rio::write_residual_table(&args.out, &out.set, &header)?;
        pitwall::artefact::write_bytes_atomic(
            &sum_path,
            format!(
                "{}{}",
                sum_header.to_comment_block(),
                summary::to_csv(&rows)
            )
            .as_bytes(),
        )?;
        Ok(())
    })?;
    pb.inc(1);
    pb.finish_and_clear();

    let d = &out.diagnostics;
    if args.json {
        let per_lap: Vec<&summary::SummaryRow> = rows.iter().filter(|r| r.lap.is_some()).collect();
        super::print_json(&json!({
            "rms_plan": summary::rms_object(&rows, "plan"),
            "rms_mpc": summary::rms_object(&rows, "mpc"),
            "rows": d.rows_out,
            "diagnostics": d,
            "per_lap": per_lap,
            "out": args.out.display().to_string(),
            "summary": sum_path.display().to_string(),
        }))?;
    } else {
        eprintln!(
            "{} rows ({} in; {} invalid, {} slower than {} m/s, {} at segment edges); sample step {:.4} s, MPC step {} s{}",
            d.rows_out,
            d.rows_in,
            d.rows_invalid,
            d.rows_slow,
            config.min_speed_m_s,
            d.rows_edge,
            d.sample_step_s,
            d.mpc_dt_s,
            if d.interpolated {
                " (x(t +- dt) interpolated)"
            } else {
                ""
            }
        );
        eprintln!("{:>10} {:>12} {:>12}", "state", "rms plan", "rms mpc");
        for s in residual::RESIDUAL_NAMES {
            let get = |t: &str| {
                rows.iter()
                    .find(|r| r.target == t && r.state == s && r.lap.is_none())
                    .map_or(f64::NAN, |r| r.rms)
            };
            eprintln!("{s:>10} {:>12.4e} {:>12.4e}", get("plan"), get("mpc"));
        }
        eprintln!("wrote {} and {}", args.out.display(), sum_path.display());
    }
    Ok(super::Outcome::Ok)
}
