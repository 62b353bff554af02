//! `pitwall ingest`: recorded logs -> lap table + per-lap summary (Parquet).

use std::path::PathBuf;

use anyhow::Context;
use serde_json::json;

use pitwall::artefact::Header;
use pitwall::log::{self, ColumnMap, McapOptions, ProcessConfig, ReadOptions, table};
use pitwall::track::Track;

/// Turn recorded logs (MCAP with JSON, ROS 2 bags, CSV, Parquet) into one lap table.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Log files (.mcap, .csv, .parquet) or rosbag2 directories, read in this order.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// Track CSV (TUM racetrack-database format) the logs were driven on [default: the
    /// built-in circuit].
    #[arg(long)]
    pub track: Option<PathBuf>,
    /// Output lap table (Parquet); the per-lap summary goes to `<out>.laps.parquet`.
    #[arg(long, default_value = "laps.parquet")]
    pub out: PathBuf,
    /// Resampling rate (Hz).
    #[arg(long, default_value_t = 20.0)]
    pub rate: f64,
    /// Column map (TOML) for CSV/Parquet logs with other names or units (see
    /// data/columns/README.md).
    #[arg(long)]
    pub columns: Option<PathBuf>,
    /// State topic [default: /vehicle/state (JSON) or /odom (ROS 2)].
    #[arg(long, visible_alias = "state-topic")]
    pub odom_topic: Option<String>,
    /// Control topic [default: /vehicle/control (JSON) or /cmd (ROS 2)].
    #[arg(long, visible_alias = "control-topic")]
    pub cmd_topic: Option<String>,
    /// Savitzky–Golay window for the derivatives (samples, odd).
    #[arg(long, default_value_t = 9)]
    pub sg_window: usize,
    /// Savitzky–Golay polynomial degree.
    #[arg(long, default_value_t = 3)]
    pub sg_order: usize,
    /// Keep logs without a complete lap (their laps are flagged partial).
    #[arg(long)]
    pub allow_partial: bool,
    /// Drop the messages of MCAP chunks that fail their CRC check instead of failing.
    #[arg(long)]
    pub skip_bad_chunks: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pitwall ingest`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    // The same log twice would append its laps twice (the table looks like more data).
    let canon: Vec<Option<PathBuf>> = args.logs.iter().map(|p| p.canonicalize().ok()).collect();
    for (i, c) in canon.iter().enumerate() {
        if let Some(c) = c
            && let Some(j) = canon[..i].iter().position(|o| o.as_ref() == Some(c))
        {
            anyhow::bail!(
                "{}: this log is given twice (also as {}): each log is read once; drop the \
                 repeat",
                args.logs[i].display(),
                args.logs[j].display()
            );
        }
    }
    let summary_path = table::summary_path(&args.out);
    {
        let mut ins: Vec<&std::path::Path> = args.logs.iter().map(PathBuf::as_path).collect();
        ins.extend(args.track.as_deref());
        ins.extend(args.columns.as_deref());
        super::check_outputs(
            &ins,
            &[
                super::Out::Parquet(&args.out),
                super::Out::File(&summary_path),
            ],
        )?;
    }
    let track = Track::load_or_default(args.track.as_deref()).context("loading the track")?;
    let columns = args
        .columns
        .as_deref()
        .map(ColumnMap::load)
        .transpose()
        .context("loading the column map")?;
    let read = ReadOptions {
        mcap: McapOptions {
            state_topic: args.odom_topic.clone(),
            control_topic: args.cmd_topic.clone(),
            skip_bad_chunks: args.skip_bad_chunks,
        },
        columns,
    };
    let config = ProcessConfig {
        rate_hz: args.rate,
        sg_window: args.sg_window,
        sg_order: args.sg_order,
        allow_partial: args.allow_partial,
        ..Default::default()
    };
    let pb = super::progress_bar(args.logs.len() as u64, "ingest");
    let mut all = log::Ingested::default();
    for p in &args.logs {
        pb.set_message(p.display().to_string());
        let one = log::ingest(std::slice::from_ref(p), &track, &read, &config)?;
        all.table.append(one.table);
        all.summary.extend(one.summary);
        all.warnings.extend(one.warnings);
        all.files.extend(one.files);
        all.messages += one.messages;
        pb.inc(1);
    }
    pb.finish_and_clear();

    let mut inputs: Vec<PathBuf> = Vec::new();
    for p in &args.logs {
        inputs.extend(log::input_files(p)?);
    }
    inputs.extend(args.track.iter().cloned());
    inputs.extend(args.columns.iter().cloned());
    let cfg = json!({
        "process": &config,
        "track": track.name(),
        "track_length_m": track.length_m(),
        "odom_topic": args.odom_topic,
        "cmd_topic": args.cmd_topic,
        "skip_bad_chunks": args.skip_bad_chunks,
    });
    let header = Header::new(table::LAPS_SCHEMA, table::TABLE_VERSION)
        .with_inputs(&inputs)
        .with_config(&cfg);
    let mut summary_header = header.clone();
    summary_header.schema = table::SUMMARY_SCHEMA.into();
    // Both files appear together or not at all.
    pitwall::artefact::write_together(|| -> anyhow::Result<()> {
        all.table.write_parquet(&args.out, &header)?;
        table::write_summary(&summary_path, &all.summary, &summary_header)?;
        Ok(())
    })?;

    let complete: Vec<&log::LapSummary> = all.summary.iter().filter(|l| l.lap_complete).collect();
    let lap_times: Vec<f64> = complete.iter().map(|l| l.lap_time_s).collect();
    if args.json {
        super::print_json(&json!({
            "files": all.files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
            "samples": all.table.len(),
            "messages": all.messages,
            "laps": complete.len(),
            "lap_times_s": lap_times,
            "partial_laps": all.summary.len() - complete.len(),
            "warnings": all.warnings,
            "out": args.out.display().to_string(),
            "summary": summary_path.display().to_string(),
            "track": track.name(),
        }))?;
    } else {
        for w in &all.warnings {
            eprintln!("warning: {w}");
        }
        for l in &all.summary {
            eprintln!(
                "{}  lap {:>2}  {}  {:8.3} s  {:7.1} m  max {:5.1} m/s  max |ay| {:4.1} m/s^2",
                l.source_file,
                l.lap,
                if l.lap_complete {
                    "complete"
                } else {
                    "partial "
                },
                l.lap_time_s,
                l.distance_m,
                l.max_speed_m_s,
                l.max_abs_ay_m_s2
            );
        }
        eprintln!(
            "wrote {} ({} rows) and {} ({} laps, {} complete)",
            args.out.display(),
            all.table.len(),
            summary_path.display(),
            all.summary.len(),
            complete.len()
        );
    }
    Ok(super::Outcome::Ok)
}
