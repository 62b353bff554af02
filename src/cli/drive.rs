//! `pitwall drive`: the MPC (optionally GP-compensated) tracking a plan on the high-fidelity
//! plant, recorded as a log that `pitwall ingest` reads.

use std::path::PathBuf;

use anyhow::Context;
use serde_json::json;

use pitwall::artefact::Header;
use pitwall::gp::GpModel;
use pitwall::mpc::{DriveConfig, MpcConfig, drive};
use pitwall::plan;
use pitwall::sim::{StopReason, io as sim_io};

/// Drive laps of the high-fidelity plant with the MPC tracking a plan (20 Hz, with the
/// plant's latency), and record them (MCAP with JSON messages, CSV or Parquet).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Track CSV (TUM racetrack-database format, optional z_m and bank_rad) [default: the
    /// built-in circuit]. Must be the plan's track.
    #[arg(long)]
    pub track: Option<PathBuf>,
    /// Vehicle parameter file: the MPC's nominal model [default: data/vehicles/audi-tt-cup.toml,
    /// built in].
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Plan to track (Parquet, from `pitwall plan`).
    #[arg(long)]
    pub plan: PathBuf,
    /// MPC-residual GP (from `pitwall gp fit --target mpc`, outputs `mpc_dvy`,
    /// `mpc_dyaw_rate`): its mean on the nominal trajectory is added to the prediction model.
    #[arg(long)]
    pub gp: Option<PathBuf>,
    /// Effects of the plant: `default` (the real car, data/effects/default.toml), `none` (the
    /// nominal model's assumptions), a comma-separated list (`none,aero_downforce`,
    /// `steering_lag:tau_steer=0.08,delay=0.02`, `-sensor_noise`), or a TOML file.
    #[arg(long, default_value = "default", allow_hyphen_values = true)]
    pub effects: String,
    /// Laps to drive (lap 1 is a flying lap: the car starts on the plan at s = 0).
    #[arg(long, default_value_t = 1)]
    pub laps: u32,
    /// Seed of the sensor noise and the control latency.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output log: .mcap (with the /pitwall/truth channel), .csv or .parquet.
    #[arg(long, default_value = "lap.mcap")]
    pub out: PathBuf,
    /// MPC horizon (steps of 1 / control rate).
    #[arg(long, default_value_t = 30)]
    pub horizon: usize,
    /// Controller rate (Hz; must divide the plant rate); the MPC step is its inverse.
    #[arg(long, default_value_t = 20.0)]
    pub control_rate_hz: f64,
    /// Integration rate of the plant (Hz, at least 500).
    #[arg(long, default_value_t = 500.0)]
    pub plant_rate_hz: f64,
    /// Rate of /vehicle/state records (Hz; must divide the plant rate).
    #[arg(long, default_value_t = 100.0)]
    pub state_rate_hz: f64,
    /// Loop delay the MPC compensates by predicting the measured state ahead (s) [default:
    /// the plant's mean delay, control_latency (latency + jitter) + steering_lag (delay +
    /// tau_steer): 0.08 s for the real car, 0 for `--effects none`].
    #[arg(long)]
    pub delay_compensation_s: Option<f64>,
    /// Combined-acceleration bound of the MPC as a fraction of mu g: `|a_x|` is limited to
    /// what the friction circle leaves at the predicted lateral acceleration.
    #[arg(long, default_value_t = 1.0)]
    pub friction_circle: f64,
    /// Drop the MPC's combined-acceleration bound (only the vehicle file's `a_x` limits).
    #[arg(long, conflicts_with = "friction_circle")]
    pub no_friction_circle: bool,
    /// Leave out the /pitwall/truth channel (tracking errors then use the measurements).
    #[arg(long)]
    pub no_truth: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pitwall drive`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    // Before the run, so that a bad `--out` does not cost a whole run.
    let mut ins: Vec<&std::path::Path> = args
        .track
        .iter()
        .chain(&args.vehicle)
        .chain(&args.gp)
        .map(|p| p.as_path())
        .collect();
    ins.push(&args.plan);
    super::check_outputs(&ins, &[super::Out::File(&args.out)])?;
    pitwall::log::write::check_output_format(&args.out)?;
    let (track, vehicle, effects) = super::load_plant_setup(
        args.track.as_deref(),
        args.vehicle.as_deref(),
        &args.effects,
    )?;
    let (_, plan) = plan::io::read(&args.plan)
        .with_context(|| format!("reading the plan {}", args.plan.display()))?;
    let gp = match &args.gp {
        Some(p) => Some(
            GpModel::load_with_header(p)
                .with_context(|| format!("reading the GP model {}", p.display()))?
                .0,
        ),
        None => None,
    };
    if !(args.control_rate_hz.is_finite() && args.control_rate_hz > 0.0) {
        anyhow::bail!(
            "--control-rate-hz {}: pass a positive rate in Hz (e.g. 20)",
            args.control_rate_hz
        );
    }
    let mut config = DriveConfig {
        laps: args.laps,
        seed: args.seed,
        effects: effects.clone(),
        mpc: MpcConfig {
            horizon: args.horizon,
            dt_s: 1.0 / args.control_rate_hz,
            delay_compensation_s: args.delay_compensation_s.unwrap_or_else(|| {
                effects
                    .control_latency
                    .map_or(0.0, |l| l.latency + l.jitter)
                    + effects.steering_lag.map_or(0.0, |l| l.delay + l.tau_steer)
            }),
            friction_circle: (!args.no_friction_circle).then_some(args.friction_circle),
            ..MpcConfig::default()
        },
        ..DriveConfig::default()
    };
    config.plant.rate_hz = args.plant_rate_hz;
    config.run.control_rate_hz = args.control_rate_hz;
    config.run.state_rate_hz = args.state_rate_hz;
    config.run.record_truth = !args.no_truth;

    let pb = super::progress_bar((args.laps as f64 * track.length_m()).ceil() as u64, "drive");
    let wall = std::time::Instant::now();
    let gp_used = gp.is_some();
    let out = drive(&track, &vehicle, &plan, gp, &config, &mut |done, _| {
        pb.set_position(done as u64)
    })
    .with_context(|| format!("driving the plan {}", args.plan.display()))?;
    pb.finish_and_clear();
    let wall_s = wall.elapsed().as_secs_f64();

    let mut inputs: Vec<PathBuf> = Vec::new();
    inputs.extend(args.track.iter().cloned());
    inputs.extend(args.vehicle.iter().cloned());
    inputs.push(args.plan.clone());
    inputs.extend(args.gp.iter().cloned());
    let spec_path = PathBuf::from(args.effects.trim());
    if spec_path.is_file() {
        inputs.push(spec_path);
    }
    let header = Header::new(sim_io::LOG_SCHEMA, sim_io::LOG_VERSION)
        .with_inputs(&inputs)
        .with_config(&json!({
            "command": "drive",
            "controller": if gp_used { "gp_mpc" } else { "mpc" },
            "track": track.name(),
            "track_length_m": track.length_m(),
            "vehicle": vehicle.name,
            "effects_spec": args.effects,
            "effects": effects.to_json(),
            "seed": args.seed,
            "laps": args.laps,
            "mpc": config.mpc.to_json(),
            "run": &config.run,
            "plant": &config.plant,
        }));
    sim_io::write_recording(&args.out, &out.run.recording, &header)?;

    let run = &out.run;
    let completed = run.stop == StopReason::Completed;
    if args.json {
        super::print_json(&json!({
            "lap_times_s": out.lap_times_s,
            "tracking": out.tracking,
            "qp": out.qp,
            "control_step_ms": {
                "mean": out.control_step_ms.mean,
                "std": out.control_step_ms.std,
                "median": out.control_step_median_ms,
                "p99": out.control_step_p99_ms,
            },
            "max_slack_m": out.max_slack_m,
            "gp": gp_used,
            "laps": run.lap_times_s.len(),
            "stop": run.stop,
            "message": run.stop.message(),
            "max_abs_e_y_m": run.max_abs_e_y_m,
            "min_edge_margin_m": run.min_edge_margin_m,
            "distance_m": run.distance_m,
            "sim_time_s": run.sim_time_s,
            "wall_time_s": wall_s,
            "samples": run.recording.state.len(),
            "control_samples": run.recording.control.len(),
            "effects_on": effects.names_on(),
            "track": track.name(),
            "seed": args.seed,
            "out": args.out.display().to_string(),
        }))?;
    } else {
        for (i, t) in out.lap_times_s.iter().enumerate() {
            eprintln!("lap {:>2}  {:8.3} s", i + 1, t);
        }
        let t = &out.tracking;
        eprintln!(
            "tracking |e_y| {:.3} +- {:.3} m, |e_vx| {:.3} +- {:.3} m/s, |e_psi| {:.4} +- {:.4} rad",
            t.e_y_m.mean,
            t.e_y_m.std,
            t.e_vx_mps.mean,
            t.e_vx_mps.std,
            t.e_psi_rad.mean,
            t.e_psi_rad.std
        );
        eprintln!(
            "QP median {:.3} ms, p99 {:.3} ms, max {:.3} ms, {} failures, slack active on {} steps; control step median {:.3} ms",
            out.qp.median_ms,
            out.qp.p99_ms,
            out.qp.max_ms,
            out.qp.failures,
            out.qp.slack_active_steps,
            out.control_step_median_ms
        );
        eprintln!(
            "{}: {:.1} s simulated in {:.2} s; wrote {}",
            run.stop.message(),
            run.sim_time_s,
            wall_s,
            args.out.display()
        );
    }
    if completed {
        Ok(super::Outcome::Ok)
    } else {
        if args.json {
            eprintln!("{}", run.stop.message());
        }
        Ok(super::Outcome::CheckFailed)
    }
}
