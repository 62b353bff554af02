//! Closed-loop benchmark of the MPC (`pitwall drive`): one lap of the built-in circuit on the
//! real car (every effect of data/effects/default.toml, seed 7) tracking a curvature-optimal
//! plan at 60 % grip, first with the nominal MPC, then with an MPC GP fitted on that lap
//! (the paper's GPR-MPC vs Non-GPR). Prints, per controller, the whole control step (state
//! estimate, reference, num-dual linearisation of 30 stages, GP mean for 30 points, QP) and
//! the QP alone: median, p99, max (target: control step median < 2 ms), and the tracking.
//!
//! Run: `cargo bench --bench drive` (release). Wall-clock times: the machine is shared, so
//! p99 and max include preemption by other processes.

use std::path::Path;

use pitwall::gp::{GpConfig, GpModel, GpNames};
use pitwall::log::{ProcessConfig, process::process_log};
use pitwall::mpc::{DriveConfig, DriveOutcome, drive};
use pitwall::plan::{PlanConfig, plan_curvature};
use pitwall::residual::{LapData, ResidualConfig, compute};
use pitwall::sim::EffectsConfig;
use pitwall::track::Track;
use pitwall::vehicle::{Model, VehicleParams};

fn report(name: &str, o: &DriveOutcome) {
    let t = &o.tracking;
    println!(
        "{name:>8}: {} | lap {:?} s | |e_y| {:.3} +- {:.3} m (max {:.2}) |e_vx| {:.3} +- {:.3} m/s |e_psi| {:.4} +- {:.4} rad",
        o.run.stop.message(),
        o.lap_times_s,
        t.e_y_m.mean,
        t.e_y_m.std,
        t.max_e_y_m,
        t.e_vx_mps.mean,
        t.e_vx_mps.std,
        t.e_psi_rad.mean,
        t.e_psi_rad.std
    );
    println!(
        "{name:>8}: control step median {:.3} ms  p99 {:.3} ms  mean {:.3} ms | QP median {:.3} ms  p99 {:.3} ms  max {:.3} ms  failures {}  slack-active steps {}",
        o.control_step_median_ms,
        o.control_step_p99_ms,
        o.control_step_ms.mean,
        o.qp.median_ms,
        o.qp.p99_ms,
        o.qp.max_ms,
        o.qp.failures,
        o.qp.slack_active_steps
    );
}

fn fit_gp(track: &Track, vehicle: &VehicleParams, o: &DriveOutcome) -> GpModel {
    let raw = pitwall::sim::io::to_raw_log(&o.run.recording);
    let path = Path::new("bench-lap.mcap");
    let done = process_log(path, raw, track, &ProcessConfig::default()).expect("lap table");
    let df = done.table.to_dataframe().expect("data frame");
    let data = LapData::from_dataframe(&df, path).expect("lap data");
    let res = compute(&data, &Model::new(vehicle), &ResidualConfig::default()).expect("residuals");
    let features = ["vx", "vy", "yaw_rate", "steer", "accel_cmd"];
    // Every third row (about 700 per lap), as the closed-loop test does.
    let rows: Vec<usize> = (0..res.set.len())
        .filter(|&i| res.set.lap_complete[i] && i % 3 == 0)
        .collect();
    let pick = |v: &[f64]| rows.iter().map(|&i| v[i]).collect::<Vec<f64>>();
    let cols: Vec<Vec<f64>> = features
        .iter()
        .map(|f| pick(res.set.column(f).expect("feature")))
        .collect();
    let outputs = vec![pick(&res.set.mpc[1]), pick(&res.set.mpc[2])];
    let names = GpNames::new(&features, &["mpc_dvy", "mpc_dyaw_rate"]);
    let config = GpConfig {
        restarts: 1,
        ..GpConfig::default()
    };
    GpModel::fit(&cols, &outputs, &names, &config)
        .expect("GP fit")
        .0
}

fn main() {
    let track = Track::builtin_default();
    let vehicle = VehicleParams::builtin_default();
    let plan = plan_curvature(
        &track,
        &vehicle,
        &PlanConfig {
            friction_circle: Some(0.6),
            ..PlanConfig::default()
        },
    )
    .expect("plan");
    let config = DriveConfig {
        effects: EffectsConfig::real_car(),
        seed: 7,
        laps: 1,
        ..DriveConfig::default()
    };
    println!(
        "drive bench: {} ({:.0} m), plan {:.2} s, N = {}, dt = {} s, real-car effects, seed 7",
        track.name(),
        track.length_m(),
        plan.lap_time_s(),
        config.mpc.horizon,
        config.mpc.dt_s
    );
    let nominal = drive(&track, &vehicle, &plan, None, &config, &mut |_, _| {}).expect("drive");
    report("nominal", &nominal);
    let gp = fit_gp(&track, &vehicle, &nominal);
    println!(
        "GP: {} training points, 2 outputs, 5 features",
        gp.n_train()
    );
    let with_gp = drive(&track, &vehicle, &plan, Some(gp), &config, &mut |_, _| {}).expect("drive");
    report("gp", &with_gp);
}
