//! `pitwall sysid`: lap table + starting vehicle -> identified vehicle (TOML with provenance)
//! and a report (Markdown, replay CSV and figures).

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::json;

use pitwall::artefact::Header;
use pitwall::report::plot::{self, Figure, Series};
use pitwall::residual::{RESIDUAL_NAMES, io as rio};
use pitwall::sysid::{self, Holdout, ShootingConfig, SysidConfig, io as sio};
use pitwall::vehicle::VehicleParams;

/// Identify the nominal model's parameters from recorded laps (equation error, then an
/// optional short-horizon simulation error; Levenberg–Marquardt through argmin).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Lap table (Parquet, from `pitwall ingest`).
    pub laps: PathBuf,
    /// Starting vehicle file (TOML): fixed parameters and the starting values of the free ones.
    #[arg(long)]
    pub vehicle: PathBuf,
    /// Output: the identified vehicle file (TOML).
    #[arg(long, default_value = "identified.toml")]
    pub out: PathBuf,
    /// Free parameters, comma separated: names (izz, cxw, rx, mass, lf, lr, front_b, front_c,
    /// front_e, front_mu, rear_b, ..., cl_a, aero_balance_front, h_cg, k_load,
    /// ellipse_exponent, steer_offset, p_max) or groups (tire, tire_front, tire_rear, geometry).
    #[arg(long, default_value = sysid::DEFAULT_FREE)]
    pub free: String,
    /// Held-out laps for validation: `last`, `none`, or lap numbers (comma separated).
    #[arg(long, default_value = "last")]
    pub holdout_laps: String,
    /// Horizon (s) of the simulation-error refinement; 0 skips it.
    #[arg(long, default_value_t = 1.0)]
    pub shooting_horizon: f64,
    /// Iterations per solver pass.
    #[arg(long, default_value_t = 100)]
    pub max_iters: u64,
    /// Samples slower than this are not used (m/s).
    #[arg(long, default_value_t = 5.0)]
    pub min_speed: f64,
    /// Report directory [default: `<out stem>_sysid` beside the output].
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Exit with 1 when the fit does not converge (otherwise a warning, exit 0).
    #[arg(long)]
    pub strict: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

fn parse_holdout(s: &str) -> anyhow::Result<Holdout> {
    Ok(match s.trim() {
        "last" => Holdout::Last,
        "none" => Holdout::None,
        list => Holdout::Laps(
            list.split(',')
                .map(|v| {
                    v.trim().parse::<i32>().map_err(|_| {
                        anyhow::anyhow!(
                            "--holdout-laps: `{v}` is not a lap number; use `last`, `none` or e.g. `3,4`"
                        )
                    })
                })
                .collect::<Result<_, _>>()?,
        ),
    })
}

fn report_dir(args: &Args) -> PathBuf {
    args.report.clone().unwrap_or_else(|| {
        let stem = args
            .out
            .file_stem()
            .map_or("identified".into(), |s| s.to_string_lossy().to_string());
        args.out.with_file_name(format!("{stem}_sysid"))
    })
}

fn by_state(v: &[f64; 6]) -> serde_json::Value {
    RESIDUAL_NAMES
        .iter()
        .zip(v)
        .map(|(n, x)| (n.to_string(), json!(x)))
        .collect::<serde_json::Map<_, _>>()
        .into()
}

fn write_figures(
    dir: &Path,
    result: &sysid::SysidResult,
    header: &Header,
) -> anyhow::Result<Vec<(String, String)>> {
    let mut figs = Vec::new();
    if let Some(r) = &result.replay {
        let t0 = r.t_s[0];
        let t: Vec<f64> = r.t_s.iter().map(|t| t - t0).collect();
        for (j, name, unit) in [
            (0, "vx", "m/s"),
            (1, "vy", "m/s"),
            (2, "yaw_rate", "rad/s"),
            (4, "e_y", "m"),
        ] {
            let col = |v: &[[f64; 6]]| v.iter().map(|x| x[j]).collect::<Vec<f64>>();
            let stem = format!("replay_{name}");
            let title = format!("Open-loop replay of lap {}: {name}", r.lap);
            plot::line_plot(
                &dir.join(&stem),
                &Figure::new(&title, "time in lap (s)", &format!("{name} ({unit})")),
                &[
                    Series::line("measured", t.clone(), col(&r.measured)),
                    Series::line(
                        "initial parameters",
                        t[..r.initial.len()].to_vec(),
                        col(&r.initial),
                    ),
                    Series::line(
                        "identified parameters",
                        t[..r.identified.len()].to_vec(),
                        col(&r.identified),
                    ),
                ],
                header,
            )?;
            figs.push((title, format!("{stem}.png")));
        }
    }
    let names: Vec<String> = result.parameters.iter().map(|p| p.name.clone()).collect();
    if names.len() > 1 {
        let title = "Correlation of the estimates".to_string();
        plot::heat_map(
            &dir.join("correlation"),
            &Figure::new(&title, "parameter", "parameter"),
            &names,
            &names,
            &result.correlation,
            names.len() <= 12,
            "correlation",
            header,
        )?;
        figs.push((title, "correlation.png".into()));
    }
    Ok(figs)
}

/// Runs `pitwall sysid`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    if !(0.0..=10.0).contains(&args.shooting_horizon) {
        anyhow::bail!(
            "--shooting-horizon {}: pass a horizon of 0 to 10 s (0 skips the simulation-error \
             refinement; open-loop runs of more than a few seconds drift off any real car)",
            args.shooting_horizon
        );
    }
    super::check_outputs(
        &[&args.laps, &args.vehicle],
        &[
            super::Out::File(&args.out),
            super::Out::Dir(&report_dir(&args)),
        ],
    )?;
    let free = sysid::parse_free(&args.free)?;
    let config = SysidConfig {
        min_speed_m_s: args.min_speed,
        holdout: parse_holdout(&args.holdout_laps)?,
        max_iters: args.max_iters,
        shooting: (args.shooting_horizon > 0.0).then_some(ShootingConfig {
            horizon_s: args.shooting_horizon,
            max_iters: 30,
            window_stride: 1,
        }),
        ..Default::default()
    };
    config.validate()?;
    let vehicle = VehicleParams::load(&args.vehicle)
        .with_context(|| format!("loading the vehicle file {}", args.vehicle.display()))?;
    let data = rio::read_lap_table(&args.laps)
        .with_context(|| format!("reading the lap table {}", args.laps.display()))?;
    let pb = super::progress_bar(2, "sysid");
    pb.set_message("fitting");
    let result = sysid::identify(&data, &vehicle, &free, &config).with_context(|| {
        format!(
            "identifying {} from {}",
            args.vehicle.display(),
            args.laps.display()
        )
    })?;
    pb.inc(1);
    pb.set_message("writing");
    let identified = sio::identified_vehicle(&result, &[&args.laps, &args.vehicle], &config);
    // Nothing is written unless the identified vehicle is a valid vehicle file.
    identified
        .validate(&args.out)
        .context("the identified parameters do not make a valid vehicle file")?;
    let dir = report_dir(&args);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let header = identified.header.clone();
    let mut rep_header = header.clone();
    rep_header.schema = sio::SYSID_SCHEMA.into();
    rep_header.version = sio::SYSID_VERSION;
    let figures = write_figures(&dir, &result, &rep_header)?;
    if let Some(csv) = sio::replay_csv(&result) {
        pitwall::artefact::write_bytes_atomic(
            &dir.join("replay.csv"),
            format!("{}{csv}", rep_header.to_comment_block()).as_bytes(),
        )?;
    }
    let md = sio::markdown(&result, &args.laps.display().to_string(), &figures);
    pitwall::artefact::write_bytes_atomic(
        &dir.join("sysid.md"),
        format!("{}\n{md}", rep_header.to_comment_block()).as_bytes(),
    )?;
    // The vehicle file last: it is the artefact other stages pick up.
    sio::write_vehicle(&args.out, &identified)
        .with_context(|| format!("writing {}", args.out.display()))?;
    pb.inc(1);
    pb.finish_and_clear();

    for w in &result.warnings {
        eprintln!("warning: {w}");
    }
    if args.json {
        let params: serde_json::Map<String, serde_json::Value> = result
            .parameters
            .iter()
            .map(|p| {
                (
                    p.name.clone(),
                    json!({"value": p.value, "std_err": p.std_err, "initial": p.initial, "unit": p.unit}),
                )
            })
            .collect();
        super::print_json(&json!({
            "parameters": params,
            "rms_before": by_state(&result.rms_before),
            "rms_after": by_state(&result.rms_after),
            "rms_train_before": by_state(&result.rms_train_before),
            "rms_train_after": by_state(&result.rms_train_after),
            "validation_on": result.validation_on,
            "converged": result.converged,
            "identifiable": result.identifiability.identifiable,
            "weakest_combination": result.identifiability.weakest,
            "condition_number": result.identifiability.condition_number,
            "correlation": result.correlation,
            "warnings": result.warnings,
            "laps_fit": result.laps_fit,
            "laps_holdout": result.laps_holdout,
            "samples_fit": result.samples_fit,
            "replay_rms_5s": result.replay.as_ref().map(|r| json!({
                "lap": r.lap,
                "initial": by_state(&r.rms_5s_initial),
                "identified": by_state(&r.rms_5s_identified),
            })),
            "out": args.out.display().to_string(),
            "report": dir.join("sysid.md").display().to_string(),
        }))?;
    } else {
        for p in &result.parameters {
            eprintln!(
                "{:>18} = {:>12.6} +- {:.3e} {} (start {})",
                p.name, p.value, p.std_err, p.unit, p.initial
            );
        }
        eprintln!(
            "held-out RMS before/after: vy' {:.4e} -> {:.4e}, yaw_rate' {:.4e} -> {:.4e}",
            result.rms_before[1], result.rms_after[1], result.rms_before[2], result.rms_after[2]
        );
        eprintln!("wrote {} and {}", args.out.display(), dir.display());
    }
    if !result.converged && args.strict {
        eprintln!("error: the fit did not converge (--strict); the best point was written");
        return Ok(super::Outcome::CheckFailed);
    }
    Ok(super::Outcome::Ok)
}
