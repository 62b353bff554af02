//! `pitwall diagnose`: laps + track + nominal vehicle -> the missing effects, named, fitted and
//! scored on held-out laps; the augmented vehicle file and a report.

use std::path::PathBuf;

use anyhow::Context;
use serde_json::json;

use pitwall::artefact::Header;
use pitwall::diagnose::{self, DiagnoseConfig, Effect};
use pitwall::log::{ColumnMap, ProcessConfig, ReadOptions};
use pitwall::residual::io as rio;
use pitwall::track::Track;
use pitwall::vehicle::VehicleParams;

/// Find where the model and the laps disagree, name the missing physical effect
/// (../shared/spec/EFFECTS.md), add it with fitted magnitude and show the gap shrink.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Lap table (Parquet, from `pitwall ingest`) or any log `pitwall ingest` reads (MCAP,
    /// rosbag2 directory, CSV or Parquet log), which is then ingested with ingest's defaults
    /// (20 Hz); run `pitwall ingest` first for other rates, filters or topics.
    pub laps: PathBuf,
    /// Track CSV the laps were driven on (for ingesting a log, the profiles' period and the
    /// track map) [default: the built-in circuit].
    #[arg(long)]
    pub track: Option<PathBuf>,
    /// Column map (TOML) for a CSV/Parquet log with other names or units (as for ingest).
    #[arg(long)]
    pub columns: Option<PathBuf>,
    /// Keep the partial laps of a log without a complete lap (as for ingest).
    #[arg(long)]
    pub allow_partial: bool,
    /// Nominal vehicle file [default: data/vehicles/audi-tt-cup.toml, built in].
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Output directory: report, figures and the augmented `vehicle.toml`.
    #[arg(long, default_value = "reports/diagnose")]
    pub out: PathBuf,
    /// Most effects to add (greedy rounds).
    #[arg(long, default_value_t = 3)]
    pub max_effects: usize,
    /// Candidate effects, comma separated [default: all of EFFECTS.md].
    #[arg(long)]
    pub candidates: Option<String>,
    /// Samples slower than this are not used (m/s).
    #[arg(long, default_value_t = 5.0)]
    pub min_speed: f64,
    /// Knot spacing of the grade and bank profiles (m).
    #[arg(long, default_value_t = 50.0)]
    pub knot_spacing: f64,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

fn by_state(v: &[f64; 3]) -> serde_json::Value {
    json!({"dvx": v[0], "dvy": v[1], "dyaw_rate": v[2]})
}

/// Runs `pitwall diagnose`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    {
        let mut ins = vec![args.laps.as_path()];
        ins.extend(args.track.as_deref());
        ins.extend(args.columns.as_deref());
        ins.extend(args.vehicle.as_deref());
        let files = ["vehicle.toml", "diagnose.md", "diagnosis.json"].map(|f| args.out.join(f));
        let mut outs = vec![super::Out::Dir(&args.out)];
        outs.extend(files.iter().map(|f| super::Out::File(f)));
        super::check_outputs(&ins, &outs)?;
    }
    let track = Track::load_or_default(args.track.as_deref()).with_context(|| {
        format!(
            "loading the track {}",
            args.track
                .as_ref()
                .map_or("<built-in>".into(), |p| p.display().to_string())
        )
    })?;
    let vehicle = VehicleParams::load_or_default(args.vehicle.as_deref())
        .context("loading the vehicle file")?;
    let read = ReadOptions {
        columns: args
            .columns
            .as_deref()
            .map(ColumnMap::load)
            .transpose()
            .context("loading the column map")?,
        ..Default::default()
    };
    let process = ProcessConfig {
        allow_partial: args.allow_partial,
        ..Default::default()
    };
    let (data, source) =
        rio::read_laps_or_log(&args.laps, &track, &read, &process).with_context(|| {
            format!(
                "reading {} (a lap table or a log ingest reads)",
                args.laps.display()
            )
        })?;
    if let rio::LapsSource::Log { warnings } = &source {
        eprintln!(
            "{} is a log: ingested on the fly ({} rows)",
            args.laps.display(),
            data.t_s.len()
        );
        for w in warnings {
            eprintln!("warning: {w}");
        }
    }
    let mut config = DiagnoseConfig::new(track.length_m());
    config.max_effects = args.max_effects;
    config.min_speed_m_s = args.min_speed;
    config.knot_spacing_m = args.knot_spacing;
    if let Some(list) = &args.candidates {
        config.candidates = list
            .split(',')
            .filter(|s| !s.trim().is_empty())
            .map(Effect::parse)
            .collect::<Result<_, _>>()
            .context("--candidates")?;
    }
    config.validate().context("settings")?;
    let pb = super::progress_bar(
        (1 + config.candidates.len() * config.max_effects.max(1)) as u64,
        "diagnose",
    );
    let d = diagnose::diagnose(&data, &vehicle, &config, &|m: &str| {
        pb.set_message(m.to_string());
        pb.inc(1);
    })
    .with_context(|| format!("diagnosing {}", args.laps.display()))?;
    pb.finish_and_clear();

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut inputs: Vec<PathBuf> = pitwall::log::input_files(&args.laps)?;
    inputs.extend(args.vehicle.iter().cloned());
    inputs.extend(args.track.iter().cloned());
    inputs.extend(args.columns.iter().cloned());
    let header = Header::new(diagnose::report::SCHEMA, diagnose::report::VERSION)
        .with_inputs(&inputs)
        .with_config(&config);
    // The augmented vehicle file (atomic write), validated before it is written.
    let mut out_vehicle = d.vehicle.clone();
    let mut vh = Header::new(
        pitwall::vehicle::VEHICLE_SCHEMA,
        pitwall::vehicle::VEHICLE_VERSION,
    )
    .with_inputs(&inputs);
    vh.config = serde_json::Value::String(format!(
        "pitwall diagnose: nominal parameters identified, effects added: {}",
        if d.effects.is_empty() {
            "none".to_string()
        } else {
            d.effects
                .iter()
                .map(|e| e.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        }
    ));
    out_vehicle.header = vh;
    let vpath = args.out.join("vehicle.toml");
    out_vehicle
        .validate(&vpath)
        .context("the augmented parameters do not make a valid vehicle file")?;
    // The report after the check, so that an invalid result leaves no report behind.
    let loc = diagnose::locate(&data, &d, &config);
    let written = diagnose::report::write(&args.out, &d, &loc, &data, &track, &header)
        .context("writing the report")?;
    out_vehicle
        .save(&vpath)
        .with_context(|| format!("writing {}", vpath.display()))?;

    for w in &d.warnings {
        eprintln!("warning: {w}");
    }
    if args.json {
        let effects: Vec<serde_json::Value> = d
            .effects
            .iter()
            .map(|e| {
                json!({
                    "name": e.name,
                    "parameters": e.parameters,
                    "std_err": e.std_err,
                    "score": e.score,
                    "ambiguous_with": e.ambiguous_with,
                    "explained": by_state(&e.explained),
                })
            })
            .collect();
        let rounds: Vec<serde_json::Value> = d
            .rounds
            .iter()
            .map(|r| {
                json!({
                    "round": r.round,
                    "chosen": r.chosen,
                    "base_rms": by_state(&r.base_rms),
                    "candidates": r.candidates.iter().map(|c| json!({
                        "name": c.name,
                        "score": c.score,
                        "gain": c.gain,
                        "n_params": c.n_params,
                        "significant": c.significant,
                        "explained": by_state(&c.explained),
                        "parameters": c.parameters.iter().map(|p| (p.name.clone(), json!(p.value))).collect::<serde_json::Map<_, _>>(),
                        "error": c.error,
                    })).collect::<Vec<_>>(),
                    "signature_correlation": r.signature_correlation,
                })
            })
            .collect();
        let rep = |r: &Option<diagnose::eval::ReplayRun>| {
            r.as_ref().map(|r| {
                json!({
                    "rms_5s": {"vx": r.rms_5s[0], "vy": r.rms_5s[1], "yaw_rate": r.rms_5s[2], "e_psi": r.rms_5s[3], "e_y": r.rms_5s[4]},
                    "time_to_1m_s": r.time_to_1m_s,
                })
            })
        };
        super::print_json(&json!({
            "effects": effects,
            "verdict": written.verdict,
            // The gap of the issue: held-out residual RMS per state, here the 1 s
            // simulation error (free of the derivative smoothing); the equation error too.
            "gap_before": by_state(&d.sim_gap_before),
            "gap_after": by_state(&d.sim_gap_after),
            "gap_units": {"dvx": "m/s", "dvy": "m/s", "dyaw_rate": "rad/s"},
            "gap_before_equation_error": by_state(&d.gap_before),
            "gap_after_equation_error": by_state(&d.gap_after),
            "gap_input_equation_error": by_state(&d.gap_input),
            "replay_before": rep(&d.replay_before),
            "replay_after": rep(&d.replay_after),
            "nominal": d.nominal.iter().map(|p| (p.name.clone(), json!({"value": p.value, "std_err": p.std_err, "initial": p.initial}))).collect::<serde_json::Map<_, _>>(),
            "rounds": rounds,
            "where": {
                "segments": loc.segments,
                "regimes": loc.regimes,
            },
            "input": match &source {
                rio::LapsSource::Table => "lap_table",
                rio::LapsSource::Log { .. } => "log",
            },
            "laps_train": d.laps_train,
            "laps_holdout": d.laps_holdout,
            "samples_train": d.samples.0,
            "samples_holdout": d.samples.1,
            "warnings": match &source {
                rio::LapsSource::Log { warnings } => warnings.iter().chain(&d.warnings).collect::<Vec<_>>(),
                rio::LapsSource::Table => d.warnings.iter().collect(),
            },
            "vehicle": vpath.display().to_string(),
            "report": written.markdown.display().to_string(),
        }))?;
    } else {
        eprintln!("{}", written.verdict);
        eprintln!(
            "wrote {} and {}",
            vpath.display(),
            written.markdown.display()
        );
    }
    Ok(super::Outcome::Ok)
}
