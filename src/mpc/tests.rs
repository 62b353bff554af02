//! Closed-loop tests of the MPC controller against the plant.

use super::*;
use crate::plan::{PlanConfig, plan_curvature};
use crate::sim::{EffectsConfig, StopReason};
use crate::track::Track;
use crate::vehicle::VehicleParams;

/// A plan that the nominal plant is known to be able to follow: lap 2 of the baseline driver
/// on the plant with `--effects none` (equivalent to the nominal model), resampled every
/// metre from its truth channel. A curvature-optimal plan is not exactly feasible: its
/// per-stage steady states do not match its own path through transients (in the chicane the
/// path needs twice the planned steering), which the MPC cannot track to centimetres.
fn recorded_plan(track: &Track, vehicle: &VehicleParams) -> crate::plan::Plan {
    use crate::plan::{Plan, PlanMode, PlanSummary, SolveStatus};
    use crate::sim::{BaselineConfig, plant::sx, run_baseline};
    let effects = EffectsConfig::nominal(vehicle);
    let mut cfg = BaselineConfig::default();
    cfg.run.laps = 3;
    let run = run_baseline(track, vehicle, &effects, &cfg, &mut |_, _| {}).unwrap();
    assert_eq!(run.stop, StopReason::Completed);
    let l = track.length_m();
    let truth = &run.recording.truth;
    // Unwrapped progress of every sample.
    let mut s_tot = Vec::with_capacity(truth.len());
    let mut acc = truth[0].frenet.s;
    s_tot.push(acc);
    for w in truth.windows(2) {
        acc += track.ds_between(w[0].frenet.s, w[1].frenet.s);
        s_tot.push(acc);
    }
    let n = (l / 1.0).round() as usize;
    let h = l / n as f64;
    let mut cols: Vec<[f64; 11]> = Vec::with_capacity(n + 1);
    let mut j = 0;
    for k in 0..=n {
        let s = l + k as f64 * h;
        while s_tot[j + 1] < s {
            j += 1;
        }
        let w = (s - s_tot[j]) / (s_tot[j + 1] - s_tot[j]);
        let (a, b) = (&truth[j], &truth[j + 1]);
        let lin = |p: f64, q: f64| p + w * (q - p);
        cols.push([
            lin(a.t_s, b.t_s),
            lin(a.state[sx::X], b.state[sx::X]),
            lin(a.state[sx::Y], b.state[sx::Y]),
            a.state[sx::PSI] + w * crate::sim::wrap_angle(b.state[sx::PSI] - a.state[sx::PSI]),
            lin(a.frenet.e_y, b.frenet.e_y),
            lin(
                a.e_psi_rad,
                a.e_psi_rad + crate::sim::wrap_angle(b.e_psi_rad - a.e_psi_rad),
            ),
            lin(a.state[sx::VX], b.state[sx::VX]),
            lin(a.state[sx::VY], b.state[sx::VY]),
            lin(a.state[sx::R], b.state[sx::R]),
            lin(a.steer_rad, b.steer_rad),
            lin(a.accel_cmd_m_s2, b.accel_cmd_m_s2),
        ]);
    }
    let t0 = cols[0][0];
    let lap_time = cols[n][0] - t0;
    let col = |i: usize| cols[..n].iter().map(|c| c[i]).collect::<Vec<f64>>();
    let t_s: Vec<f64> = cols[..n].iter().map(|c| c[0] - t0).collect();
    let dt_s: Vec<f64> = (0..n).map(|k| cols[k + 1][0] - cols[k][0]).collect();
    let s_m: Vec<f64> = (0..n).map(|k| k as f64 * h).collect();
    Plan {
        summary: PlanSummary {
            mode: PlanMode::Curvature,
            track: track.name().into(),
            track_length_m: l,
            stages: n,
            ds_m: h,
            lap_time_s: lap_time,
            status: SolveStatus::NotSolved,
            converged: true,
            iterations: 0,
            max_constraint_violation: 0.0,
            optimality_residual: 0.0,
            solve_seconds: 0.0,
            qp_seconds: 0.0,
            start_lap_time_s: None,
            start_violation: None,
            pinned_path_m: None,
            compensation: "none".into(),
            max_steer_rate_rad_s: 0.0,
            max_combined_accel_m_s2: 0.0,
        },
        kappa_1_m: s_m.iter().map(|&s| track.curvature(s)).collect(),
        s_m,
        x_m: col(1),
        y_m: col(2),
        psi_rad: col(3).into_iter().map(crate::sim::wrap_angle).collect(),
        e_y_m: col(4),
        e_psi_rad: col(5),
        vx_m_s: col(6),
        vy_m_s: col(7),
        yaw_rate_rad_s: col(8),
        steer_rad: col(9),
        a_x_m_s2: col(10),
        t_s,
        dt_s,
        mu_dvy_m_s2: vec![0.0; n],
        mu_dyaw_rate_rad_s2: vec![0.0; n],
        log: Vec::new(),
    }
}

#[test]
fn nominal_plant_tracks_a_feasible_reference_within_5_cm() {
    let track = Track::builtin_default();
    let vehicle = VehicleParams::builtin_default();
    let plan = recorded_plan(&track, &vehicle);
    let mut config = DriveConfig {
        effects: EffectsConfig::nominal(&vehicle),
        ..DriveConfig::default()
    };
    // This plant has no loop delay to compensate.
    config.mpc.delay_compensation_s = 0.0;
    // No wall-clock budget: the test checks tracking, and on a loaded machine the 25 ms
    // budget turns slow solves into fallbacks (the solve times are the benchmark's business).
    config.mpc.qp.time_limit_s = f64::INFINITY;
    // A stiffer lateral weight than the default 10 (the paper gives no numbers): with 10 the
    // MPC trades 5-7 cm of e_y in the chicane for smoother steering (measured: 10 -> 6.6 cm,
    // 50 -> 5.0 cm, 200 -> 3.5 cm at most).
    config.mpc.weights.w_x[4] = 100.0;
    config.mpc.weights.w_x_terminal[4] = 100.0;
    let out = drive(&track, &vehicle, &plan, None, &config, &mut |_, _| {}).unwrap();
    eprintln!(
        "stop {:?} laps {:?} (plan {:.3}) tracking {:?} qp {:?} step {:?} slack {}",
        out.run.stop,
        out.lap_times_s,
        plan.lap_time_s(),
        out.tracking,
        out.qp,
        out.control_step_ms,
        out.max_slack_m
    );
    let worst = out
        .run
        .recording
        .truth
        .iter()
        .map(|t| {
            (
                (t.frenet.e_y - plan.at_s(t.frenet.s).e_y_m).abs(),
                t.t_s,
                t.frenet.s,
            )
        })
        .fold((0.0, 0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
    eprintln!("worst {worst:?} failures {:?}", out.failure_kinds);
    assert_eq!(out.run.stop, StopReason::Completed);
    // A few QPs of the lap need more than the 50 interior-point iterations (then the shifted
    // previous solution is applied); they must stay rare.
    assert!(out.qp.failures <= 5, "{} failed QPs", out.qp.failures);
    // The issue's bound, on every sample of the lap (the truth channel at 100 Hz).
    assert!(
        out.tracking.max_e_y_m < 0.05,
        "max |e_y - e_y,ref| = {:.3} m",
        out.tracking.max_e_y_m
    );
}

/// MPC-residual GP (outputs `mpc_dvy`, `mpc_dyaw_rate`) fitted on the recorded run, through the
/// same path as the command line: recording -> raw log -> lap table -> residuals -> GP.
pub(crate) fn fit_mpc_gp(
    track: &Track,
    vehicle: &VehicleParams,
    run: &crate::sim::SimRun,
) -> crate::gp::GpModel {
    use crate::gp::{GpConfig, GpModel, GpNames};
    use crate::log::{ProcessConfig, process::process_log};
    use crate::residual::{LapData, ResidualConfig, compute};
    let raw = crate::sim::io::to_raw_log(&run.recording);
    let path = std::path::Path::new("mpc-lap.mcap");
    let done = process_log(path, raw, track, &ProcessConfig::default()).unwrap();
    let df = done.table.to_dataframe().unwrap();
    let data = LapData::from_dataframe(&df, path).unwrap();
    let model = crate::vehicle::Model::new(vehicle);
    let res = compute(&data, &model, &ResidualConfig::default()).unwrap();
    let features = ["vx", "vy", "yaw_rate", "steer", "accel_cmd"];
    // Every third row of the complete laps (about 700 per lap): enough to learn a smooth
    // residual, and it keeps the fit and the 30 predictions per step cheap in a debug build.
    let rows: Vec<usize> = (0..res.set.len())
        .filter(|&i| res.set.lap_complete[i] && i % 3 == 0)
        .collect();
    let pick = |v: &[f64]| rows.iter().map(|&i| v[i]).collect::<Vec<f64>>();
    let cols: Vec<Vec<f64>> = features
        .iter()
        .map(|f| pick(res.set.column(f).unwrap()))
        .collect();
    let outputs = vec![pick(&res.set.mpc[1]), pick(&res.set.mpc[2])];
    let names = GpNames::new(&features, &["mpc_dvy", "mpc_dyaw_rate"]);
    let config = GpConfig {
        restarts: 1,
        ..GpConfig::default()
    };
    GpModel::fit(&cols, &outputs, &names, &config).unwrap().0
}

#[test]
fn gp_from_a_previous_lap_reduces_the_tracking_error_on_the_real_car() {
    // A curvature-optimal plan at 60 % of the nominal grip: the real car brakes and exits
    // corners worse than the nominal model (brake balance, load transfer, combined slip); at
    // 80 % and more the nominal MPC spins out of the first hairpin, so there is no lap to
    // learn from.
    let (track, vehicle, plan) = ring_plan_at_grip(0.6);
    let mut config = DriveConfig {
        effects: EffectsConfig::real_car(),
        seed: 7,
        // The data run drives two laps: ingest keeps complete laps only, and the 20 Hz
        // resampling of a run that stops on the line falls a few metres short of it.
        laps: 2,
        ..DriveConfig::default()
    };
    // No wall-clock budget (results independent of the machine's load).
    config.mpc.qp.time_limit_s = f64::INFINITY;
    let data = drive(&track, &vehicle, &plan, None, &config, &mut |_, _| {}).unwrap();
    eprintln!(
        "data run: {} failures {:?} tracking {:?}",
        data.run.stop.message(),
        data.failure_kinds,
        data.tracking
    );
    let t0 = std::time::Instant::now();
    let gp = fit_mpc_gp(&track, &vehicle, &data.run);
    config.laps = 1;
    let nominal = drive(&track, &vehicle, &plan, None, &config, &mut |_, _| {}).unwrap();
    eprintln!(
        "GP fit {:.1} s, {} rows",
        t0.elapsed().as_secs_f64(),
        gp.n_train()
    );
    let with_gp = drive(&track, &vehicle, &plan, Some(gp), &config, &mut |_, _| {}).unwrap();
    for (name, o) in [("nominal", &nominal), ("gp", &with_gp)] {
        eprintln!(
            "{name}: stop {:?} laps {:?} e_y {:.4} +- {:.4} (max {:.3}) e_vx {:.4} +- {:.4} e_psi {:.5} +- {:.5} qp {:?} step {:.3} ms",
            o.run.stop,
            o.lap_times_s,
            o.tracking.e_y_m.mean,
            o.tracking.e_y_m.std,
            o.tracking.max_e_y_m,
            o.tracking.e_vx_mps.mean,
            o.tracking.e_vx_mps.std,
            o.tracking.e_psi_rad.mean,
            o.tracking.e_psi_rad.std,
            o.qp,
            o.control_step_ms.mean,
        );
    }
    assert_eq!(nominal.run.stop, StopReason::Completed);
    assert_eq!(with_gp.run.stop, StopReason::Completed);
    assert!(
        with_gp.tracking.e_y_m.mean < nominal.tracking.e_y_m.mean,
        "GP-MPC mean |e_y| {:.4} m vs nominal {:.4} m",
        with_gp.tracking.e_y_m.mean,
        nominal.tracking.e_y_m.mean
    );
}

/// The built-in circuit and car with a curvature-optimal plan at `grip` of the nominal grip.
fn ring_plan_at_grip(grip: f64) -> (Track, VehicleParams, crate::plan::Plan) {
    let track = Track::builtin_default();
    let vehicle = VehicleParams::builtin_default();
    let plan = plan_curvature(
        &track,
        &vehicle,
        &PlanConfig {
            friction_circle: Some(grip),
            ..PlanConfig::default()
        },
    )
    .unwrap();
    (track, vehicle, plan)
}

#[test]
fn controller_qp_in_a_hairpin_agrees_with_clarabel() {
    use crate::mpc::qp::sparse::solve_with_clarabel;
    use crate::mpc::qp::{IDX_EY, QpSettings, QpSolver};
    use crate::sim::{Controller, Plant, PlantConfig};
    let (track, vehicle, plan) = ring_plan_at_grip(0.6);
    let n = 10;
    let config = MpcConfig {
        horizon: n,
        ..MpcConfig::default()
    };
    let mut ctrl = MpcController::new(&track, &vehicle, &plan, None, &config).unwrap();
    let fx = EffectsConfig::real_car();
    let mut plant = Plant::new(&track, &vehicle, &fx, &PlantConfig::default()).unwrap();
    drive::start_on_plan(&mut plant, &track, &plan);
    // Drive into the first hairpin (s ~ 1180 m): braking, full lock range, the track edge
    // near, a nominal trajectory from the shifted previous solution.
    while plant.frenet().s < 1170.0 {
        if plant.steps().is_multiple_of(25) {
            let m = plant.measure();
            let cmd = ctrl.control(plant.time_s(), &m);
            plant.issue(cmd);
        }
        plant.step(false);
    }
    let qp = ctrl.last_qp().clone();
    let mut solver = QpSolver::new(n, QpSettings::default()).unwrap();
    let sol = solver.solve(&qp).unwrap().clone();
    assert!(sol.status.is_solved(), "{:?}", sol.status);
    let r = solve_with_clarabel(&qp, 1e-10).unwrap();
    assert_eq!(r.status, clarabel::solver::SolverStatus::Solved);
    let diff = |i: usize| {
        sol.u
            .iter()
            .zip(&r.u)
            .map(|(a, b)| (a[i] - b[i]).abs())
            .fold(0.0, f64::max)
    };
    let (dsteer, daccel) = (diff(0), diff(1));
    let dey = sol
        .x
        .iter()
        .zip(&r.x)
        .map(|(a, b)| (a[IDX_EY] - b[IDX_EY]).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "dsteer {dsteer:e} daccel {daccel:e} dey {dey:e} cost {} vs {}",
        sol.cost, r.cost
    );
    // Both solvers stop at relative gaps of 1e-9..1e-10. The steering has the curvature of
    // w_ddelta = 1e4, so 1e-6 rad (the benchmark's accuracy target); a_x is curved only
    // through vx and s (weights 1 and 0.1 times dt^2), about 1e-3, so a cost gap of 1e-8
    // allows sqrt(2e-8 / 1e-3) ~ 5e-6 m/s^2: 1e-5.
    assert!(dsteer < 1e-6, "steer differs by {dsteer:e} rad");
    assert!(daccel < 1e-5, "a_x differs by {daccel:e} m/s^2");
    assert!(dey < 1e-6, "e_y differs by {dey:e} m");
    assert!(
        (sol.cost - r.cost).abs() <= 1e-7 * r.cost.abs().max(1.0),
        "{} vs {}",
        sol.cost,
        r.cost
    );
}

#[test]
fn friction_circle_bound_leaves_a_x_what_the_lateral_acceleration_does_not_use() {
    use crate::mpc::controller::MIN_AX_AUTHORITY_M_S2;
    use crate::mpc::qp::IDX_ACCEL;
    use crate::sim::{Controller, Plant, PlantConfig};
    let (track, vehicle, plan) = ring_plan_at_grip(0.6);
    let grip = 0.8;
    let radius = grip * vehicle.tire.front.mu.min(vehicle.tire.rear.mu) * crate::vehicle::G_M_S2;
    let lim = &vehicle.limits;
    let p_per_kg = vehicle
        .effects
        .power_limit
        .map(|p| p.p_max / vehicle.chassis.mass_kg);
    for bound in [Some(grip), None] {
        let config = MpcConfig {
            friction_circle: bound,
            ..MpcConfig::default()
        };
        let mut ctrl = MpcController::new(&track, &vehicle, &plan, None, &config).unwrap();
        let fx = EffectsConfig::real_car();
        let mut plant = Plant::new(&track, &vehicle, &fx, &PlantConfig::default()).unwrap();
        drive::start_on_plan(&mut plant, &track, &plan);
        // Into the first hairpin (s ~ 1180 m): the horizon spans braking and the apex.
        let mut tightest = f64::INFINITY;
        while plant.frenet().s < 1190.0 {
            if plant.steps().is_multiple_of(25) {
                let m = plant.measure();
                let cmd = ctrl.control(plant.time_s(), &m);
                plant.issue(cmd);
                let qp = ctrl.last_qp();
                for (k, xb) in ctrl.nominal_states()[..config.horizon].iter().enumerate() {
                    let (lo, hi) = qp.input_bounds(k);
                    let mut box_hi = lim.ax_max_m_s2;
                    if let Some(p) = p_per_kg {
                        box_hi = box_hi.min(p / xb[0]);
                    }
                    let (want_lo, want_hi) = match bound {
                        Some(_) => {
                            let ay = xb[0] * xb[2];
                            let room = (radius * radius - ay * ay)
                                .max(0.0)
                                .sqrt()
                                .max(MIN_AX_AUTHORITY_M_S2);
                            (lim.ax_min_m_s2.max(-room), box_hi.min(room))
                        }
                        None => (lim.ax_min_m_s2, box_hi),
                    };
                    let want_hi = want_hi.max(want_lo);
                    assert!(
                        (lo[IDX_ACCEL] - want_lo).abs() < 1e-12,
                        "k {k}: {lo} vs {want_lo}"
                    );
                    assert!(
                        (hi[IDX_ACCEL] - want_hi).abs() < 1e-12,
                        "k {k}: {hi} vs {want_hi}"
                    );
                    tightest = tightest.min(-lo[IDX_ACCEL]);
                }
            }
            plant.step(false);
        }
        match bound {
            // At the apex the plan's 0.6 mu g of lateral acceleration leaves sqrt(0.8^2 - 0.6^2)
            // = 0.53 mu g = 7.8 m/s^2 of the 12 m/s^2 braking.
            Some(_) => assert!(tightest < 8.0, "tightest braking {tightest}"),
            None => assert_eq!(tightest, -lim.ax_min_m_s2),
        }
    }
}

#[test]
fn a_plan_made_on_the_reversed_track_is_refused_though_the_length_matches() {
    use crate::track::{DEFAULT_TRACK_CSV, TrackConfig, io::parse_csv};
    use std::path::Path;
    let (track, vehicle, plan) = ring_plan_at_grip(0.6);
    let mut raw = parse_csv(DEFAULT_TRACK_CSV, Path::new("ring.csv")).unwrap();
    // Driven the other way round from the same start point: left and right swap.
    let rev = |v: &mut Vec<f64>| v[1..].reverse();
    rev(&mut raw.x_m);
    rev(&mut raw.y_m);
    rev(&mut raw.w_left_m);
    rev(&mut raw.w_right_m);
    std::mem::swap(&mut raw.w_left_m, &mut raw.w_right_m);
    if let Some(z) = raw.z_m.as_mut() {
        rev(z);
    }
    if let Some(b) = raw.bank_rad.as_mut() {
        rev(b);
        b.iter_mut().for_each(|x| *x = -*x);
    }
    let reversed = Track::from_raw(
        &raw,
        "ring-reversed",
        Path::new("ring.csv"),
        &TrackConfig::default(),
    )
    .unwrap();
    let l = track.length_m();
    assert!((reversed.length_m() - l).abs() < 1e-3 * l);
    let config = MpcConfig::default();
    let e = MpcController::new(&reversed, &vehicle, &plan, None, &config)
        .err()
        .expect("a plan of the reversed track is refused");
    let msg = e.to_string();
    assert!(
        matches!(e, MpcError::Plan { .. }) && msg.contains("reversed") && msg.contains("--track"),
        "{msg}"
    );
    assert!(MpcController::new(&track, &vehicle, &plan, None, &config).is_ok());
    // The planner refuses it as a warm start too, before any step.
    let e = crate::plan::plan_time(
        &reversed,
        &vehicle,
        &crate::plan::PlanConfig::default(),
        crate::plan::Start::Warm(&plan),
        &crate::plan::ZeroCompensation,
        Some(1),
        &mut |_| {},
    )
    .expect_err("a warm start of the reversed track is refused");
    assert!(
        matches!(e, crate::plan::PlanError::WarmOtherLayout { gap_m, .. } if gap_m > 100.0),
        "{e}"
    );
    assert!(e.to_string().contains("reversed"), "{e}");
}
