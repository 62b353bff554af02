//! `pitwall sim`: drive laps of the high-fidelity plant with the baseline driver and record them.

use std::path::PathBuf;

use serde_json::json;

use pitwall::artefact::Header;
use pitwall::sim::{self, BaselineConfig, StopReason, io as sim_io};

/// Simulate laps of the high-fidelity plant with the baseline driver and record them
/// (MCAP with JSON messages, CSV or Parquet, per LOG_FORMAT.md).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Track CSV (TUM racetrack-database format, optional z_m and bank_rad) [default: the
    /// built-in circuit].
    #[arg(long)]
    pub track: Option<PathBuf>,
    /// Vehicle parameter file [default: data/vehicles/audi-tt-cup.toml, built in].
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Effects of the plant: `default` (the real car, data/effects/default.toml), `none` (the
    /// nominal model's assumptions), a comma-separated list (`none,aero_downforce`,
    /// `steering_lag:tau_steer=0.08,delay=0.02`, `-sensor_noise`), or a TOML file.
    #[arg(long, default_value = "default", allow_hyphen_values = true)]
    pub effects: String,
    /// Laps to drive (1 to 500). The log ends at the last crossing of the line, before
    /// the sample that would close the last lap, so `ingest` counts that lap as partial:
    /// drive one lap more than you need complete.
    #[arg(long, default_value_t = 1)]
    pub laps: u32,
    /// Seed of the sensor noise and the control latency.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fraction of the grip limit the baseline driver's speed profile uses.
    #[arg(long, default_value_t = 0.8)]
    pub driver_aggressiveness: f64,
    /// Output log: .mcap (with the /pitwall/truth channel), .csv or .parquet.
    #[arg(long, default_value = "run.mcap")]
    pub out: PathBuf,
    /// Integration rate of the plant (Hz, at least 500).
    #[arg(long, default_value_t = 500.0)]
    pub plant_rate_hz: f64,
    /// Controller rate (Hz; must divide the plant rate).
    #[arg(long, default_value_t = 20.0)]
    pub control_rate_hz: f64,
    /// Rate of /vehicle/state records (Hz; must divide the plant rate).
    #[arg(long, default_value_t = 100.0)]
    pub state_rate_hz: f64,
    /// Leave out the /pitwall/truth channel.
    #[arg(long)]
    pub no_truth: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pitwall sim`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    // Before the run, so that a bad `--out` does not cost a whole run.
    let ins: Vec<&std::path::Path> = args
        .track
        .iter()
        .chain(&args.vehicle)
        .map(|p| p.as_path())
        .collect();
    super::check_outputs(&ins, &[super::Out::File(&args.out)])?;
    pitwall::log::write::check_output_format(&args.out)?;
    let (track, vehicle, effects) = super::load_plant_setup(
        args.track.as_deref(),
        args.vehicle.as_deref(),
        &args.effects,
    )?;
    let mut config = BaselineConfig::default();
    config.plant.rate_hz = args.plant_rate_hz;
    config.plant.seed = args.seed;
    config.run.laps = args.laps;
    config.run.control_rate_hz = args.control_rate_hz;
    config.run.state_rate_hz = args.state_rate_hz;
    config.run.record_truth = !args.no_truth;
    config.driver.aggressiveness = args.driver_aggressiveness;

    let pb = super::progress_bar((args.laps as f64 * track.length_m()).ceil() as u64, "sim");
    let wall = std::time::Instant::now();
    let result = sim::run_baseline(&track, &vehicle, &effects, &config, &mut |done, _| {
        pb.set_position(done as u64)
    })?;
    pb.finish_and_clear();
    let wall_s = wall.elapsed().as_secs_f64();

    let mut inputs: Vec<PathBuf> = Vec::new();
    inputs.extend(args.track.iter().cloned());
    inputs.extend(args.vehicle.iter().cloned());
    let spec_path = PathBuf::from(args.effects.trim());
    if spec_path.is_file() {
        inputs.push(spec_path);
    }
    let header = Header::new(sim_io::LOG_SCHEMA, sim_io::LOG_VERSION)
        .with_inputs(&inputs)
        .with_config(&json!({
            "command": "sim",
            "track": track.name(),
            "track_length_m": track.length_m(),
            "vehicle": vehicle.name,
            "effects_spec": args.effects,
            "effects": effects.to_json(),
            "seed": args.seed,
            "sim": &config,
        }));
    sim_io::write_recording(&args.out, &result.recording, &header)?;

    let completed = result.stop == StopReason::Completed;
    if args.json {
        super::print_json(&json!({
            "laps": result.lap_times_s.len(),
            "lap_times_s": result.lap_times_s,
            "samples": result.recording.state.len(),
            "control_samples": result.recording.control.len(),
            "max_abs_e_y_m": result.max_abs_e_y_m,
            "min_edge_margin_m": result.min_edge_margin_m,
            "effects": effects.to_json(),
            "effects_on": effects.names_on(),
            "stop": result.stop,
            "message": result.stop.message(),
            "distance_m": result.distance_m,
            "sim_time_s": result.sim_time_s,
            "wall_time_s": wall_s,
            "track": track.name(),
            "seed": args.seed,
            "out": args.out.display().to_string(),
        }))?;
    } else {
        for (i, t) in result.lap_times_s.iter().enumerate() {
            eprintln!("lap {:>2}  {:8.3} s", i + 1, t);
        }
        eprintln!(
            "{}: {} state samples, max |e_y| {:.2} m, {:.1} s simulated in {:.2} s; wrote {}",
            result.stop.message(),
            result.recording.state.len(),
            result.max_abs_e_y_m,
            result.sim_time_s,
            wall_s,
            args.out.display()
        );
    }
    if completed {
        Ok(super::Outcome::Ok)
    } else {
        if args.json {
            eprintln!("{}", result.stop.message());
        }
        Ok(super::Outcome::CheckFailed)
    }
}
