//! Tests of the planner on analytic and small tracks (dev-profile friendly: 60-130 stages).

use std::path::Path;

use super::*;
use crate::track::{RawTrack, TrackConfig};
use crate::vehicle::G_M_S2;

/// A counter-clockwise circle of radius `r` with `w` metres each side of the centre line.
pub(super) fn circle_track(r: f64, w: f64) -> Track {
    let n = 400;
    let mut raw = RawTrack::default();
    for i in 0..n {
        let a = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
        raw.x_m.push(r * a.cos());
        raw.y_m.push(r * a.sin());
        raw.w_left_m.push(w);
        raw.w_right_m.push(w);
        raw.line.push(i + 2);
    }
    Track::from_raw(
        &raw,
        "circle",
        Path::new("circle.csv"),
        &TrackConfig::default(),
    )
    .unwrap()
}

/// A stadium: two straights of `l` m joined by half circles of radius `r`, `w` m each side.
pub(super) fn stadium_track(l: f64, r: f64, w: f64) -> Track {
    let mut raw = RawTrack::default();
    let step = 2.0;
    let mut push = |x: f64, y: f64| {
        raw.x_m.push(x);
        raw.y_m.push(y);
        raw.w_left_m.push(w);
        raw.w_right_m.push(w);
        raw.line.push(raw.line.len() + 2);
    };
    let ns = (l / step) as usize;
    let na = (std::f64::consts::PI * r / step) as usize;
    for i in 0..ns {
        push(i as f64 * l / ns as f64, -r);
    }
    for i in 0..na {
        let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / na as f64;
        push(l + r * a.cos(), r * a.sin());
    }
    for i in 0..ns {
        push(l - i as f64 * l / ns as f64, r);
    }
    for i in 0..na {
        let a = std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / na as f64;
        push(r * a.cos(), r * a.sin());
    }
    Track::from_raw(
        &raw,
        "stadium",
        Path::new("stadium.csv"),
        &TrackConfig::default(),
    )
    .unwrap()
}

/// Steady-state cornering limit of the nominal model on a path of radius `rho`, computed
/// independently of the planner: the closed-form inverse of the Magic Formula with `E = 0`
/// per axle, fixed-point iteration for sideslip and steer, bisection on the speed. Returns the
/// body speed `vx` at the limit. `dvy` is a constant offset of `vy'` (a compensation).
fn analytic_limit_vx(v: &VehicleParams, rho: f64, circle_m_s2: Option<f64>, dvy: f64) -> f64 {
    let m = v.chassis.mass_kg;
    let (lf, lr) = (v.chassis.lf_m, v.chassis.lr_m);
    let l = lf + lr;
    let (fzf, fzr) = v.static_axle_loads_n();
    let (tf, tr) = (v.tire.front, v.tire.rear);
    assert!(tf.e == 0.0 && tr.e == 0.0, "closed form needs E = 0");
    let inv = |t: &crate::vehicle::Tire, fz: f64, f: f64| -> Option<f64> {
        let ratio = f / (t.mu * fz);
        (ratio.abs() <= 1.0).then(|| (ratio.asin() / t.c).tan() / t.b)
    };
    let feasible = |u: f64| -> Option<f64> {
        let r = u / rho;
        let mut beta = 0.0f64;
        let mut delta = l / rho;
        let mut vx = u;
        for _ in 0..200 {
            vx = u * beta.cos();
            let vy = u * beta.sin();
            // vy' = 0: F_f cos(delta) + F_r = m (r vx - dvy); yaw' = 0 splits it lr : lf.
            let total = m * (r * vx - dvy);
            let fyr = total * lf / l;
            let fyf_cos = total * lr / l;
            let ar = inv(&tr, fzr, fyr)?;
            let af = inv(&tf, fzf, fyf_cos / delta.cos())?;
            // alpha_r = -atan((vy - lr r) / vx), alpha_f = delta - atan((vy + lf r) / vx).
            let vy_new = lr * r - vx * ar.tan();
            beta = vy_new.atan2(vx);
            delta = af + ((vy + lf * r) / vx).atan();
            let _ = vy;
        }
        let vy = u * beta.sin();
        if delta.abs() > v.limits.steer_max_rad {
            return None;
        }
        // Total tyre force per unit mass: longitudinal = resistances - r vy (vx' = 0),
        // lateral = r vx - dvy (vy' = 0).
        let axt = (v.rx_n() + v.cxw_kg_per_m() * vx * vx) / m - r * vy;
        let ayt = r * vx - dvy;
        if let Some(rad) = circle_m_s2
            && axt * axt + ayt * ayt > rad * rad
        {
            return None;
        }
        Some(vx)
    };
    let (mut lo, mut hi) = (5.0, 100.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if feasible(mid).is_some() {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    feasible(lo).unwrap()
}

fn quiet() -> impl FnMut(&IterationLog) {
    |_| {}
}

/// The nominal (uncompensated) time-optimal plan, quietly.
fn nominal_time_plan(
    track: &Track,
    vehicle: &VehicleParams,
    config: &PlanConfig,
    start: Start<'_>,
    steps: Option<usize>,
) -> Plan {
    plan_time(
        track,
        vehicle,
        config,
        start,
        &ZeroCompensation,
        steps,
        &mut quiet(),
    )
    .unwrap()
}

#[test]
fn circle_time_optimal_runs_at_the_steady_state_limit() {
    let track = circle_track(60.0, 5.0);
    let vehicle = VehicleParams::builtin_default();
    let config = PlanConfig::default();
    let plan = nominal_time_plan(&track, &vehicle, &config, Start::Curvature, None);
    assert!(plan.summary.converged, "{:?}", plan.summary);
    let kappa = track.curvature(0.0);
    let half = 0.5 * vehicle.chassis.chassis_width_m + config.margin_m;
    // The fastest circle is the innermost one: the lap time grows like sqrt(radius).
    let ey_inner = track.width_left(0.0) - half;
    let rho = (1.0 - kappa * ey_inner) / kappa;
    let r_circle = config.friction_circle.map(|k| k * 1.5 * G_M_S2);
    let v_ref = analytic_limit_vx(&vehicle, rho, r_circle, 0.0);
    for k in 0..plan.len() {
        // 1 %: the tolerance; the NLP is solved to 1e-6, so this is a model check.
        let rel = (plan.vx_m_s[k] - v_ref).abs() / v_ref;
        assert!(
            rel < 0.01,
            "stage {k}: vx {} vs limit {v_ref}",
            plan.vx_m_s[k]
        );
        // 1e-3 m: the corridor bound is active (interior-point accuracy).
        assert!(
            (plan.e_y_m[k] - ey_inner).abs() < 1e-3,
            "stage {k}: e_y {}",
            plan.e_y_m[k]
        );
    }
    let curv = plan_curvature(&track, &vehicle, &config).unwrap();
    assert!(
        plan.lap_time_s() < curv.lap_time_s(),
        "{} vs {}",
        plan.lap_time_s(),
        curv.lap_time_s()
    );
}

/// An infeasible start (a warm plan whose states break the dynamics everywhere and whose
/// line leaves the corridor) is repaired: the solve reaches the same optimum as from the
/// curvature start, and a one-step solve from it returns a flagged point less infeasible than
/// the start.
#[test]
fn an_infeasible_warm_start_is_repaired_or_flagged() {
    let track = circle_track(60.0, 5.0);
    let vehicle = VehicleParams::builtin_default();
    let config = PlanConfig::default();
    let cold = nominal_time_plan(&track, &vehicle, &config, Start::Curvature, None);
    assert!(cold.summary.converged, "{:?}", cold.summary);
    let mut bad = plan_curvature(&track, &vehicle, &config).unwrap();
    for k in 0..bad.len() {
        let zig = if k % 2 == 0 { 1.0 } else { -1.0 };
        bad.vx_m_s[k] *= 1.0 + 0.3 * zig;
        bad.vy_m_s[k] = 0.5 * zig;
        bad.yaw_rate_rad_s[k] = 0.0;
        bad.e_psi_rad[k] = 0.2 * zig;
        bad.e_y_m[k] = 8.0 * zig; // the corridor is +-5 m minus the half-width
        bad.steer_rad[k] = 0.1 * zig;
        // The points follow e_y, as in a plan file (a warm start must lie on its track).
        let ([cx, cy], [tx, ty]) = (track.point(bad.s_m[k]), track.tangent(bad.s_m[k]));
        (bad.x_m[k], bad.y_m[k]) = (cx - ty * bad.e_y_m[k], cy + tx * bad.e_y_m[k]);
    }
    let repaired = nominal_time_plan(&track, &vehicle, &config, Start::Warm(&bad), None);
    assert!(repaired.summary.converged, "{:?}", repaired.summary);
    assert!(repaired.summary.max_constraint_violation < 1e-5);
    // Same optimum: the circle's optimal lap is unique (1e-3 relative, the KKT tolerance's
    // effect on the objective is far smaller).
    let (a, b) = (repaired.lap_time_s(), cold.lap_time_s());
    assert!((a - b).abs() < 1e-3 * b, "{a} vs {b}");
    let one = nominal_time_plan(&track, &vehicle, &config, Start::Warm(&bad), Some(1));
    assert!(!one.summary.converged);
    assert_eq!(one.summary.status, SolveStatus::StepLimit);
    let start_violation = one.summary.start_violation.expect("warm start records it");
    assert!(
        one.summary.max_constraint_violation < start_violation,
        "{} vs start {start_violation}",
        one.summary.max_constraint_violation
    );
    assert!(one.vx_m_s.iter().all(|v| v.is_finite() && *v > 0.0));
}

/// Largest error per state `[vx, vy, yaw_rate, e_psi, e_y]` (physical units) of the plan's
/// stages against an independent integration of the nominal model: from each stage's state,
/// RK4 in `s` (20 substeps per stage, on the full vehicle model with the power clamp and the
/// track's own curvature, not the planner's grid or trapezoidal defects), the inputs linear in
/// `s` between stages, compared with the next stage's state.
fn forward_integration_errors(plan: &Plan, track: &Track, vehicle: &VehicleParams) -> [f64; NX] {
    let model = crate::vehicle::Model::new(vehicle);
    let n = plan.len();
    let h = plan.summary.ds_m;
    let l = plan.summary.track_length_m;
    let mut worst = [0.0f64; NX];
    for k in 0..n {
        let k1 = (k + 1) % n;
        let (u0, u1) = (plan.input(k), plan.input(k1));
        let mu = [plan.mu_dvy_m_s2[k], plan.mu_dyaw_rate_rad_s2[k]];
        let rhs = |s: f64, x: &[f64; NX]| -> [f64; NX] {
            let a = ((s - plan.s_m[k]) / h).clamp(0.0, 1.0);
            let u = [u0[0] + a * (u1[0] - u0[0]), u0[1] + a * (u1[1] - u0[1])];
            let x6 = [x[0], x[1], x[2], x[3], x[4], s.rem_euclid(l)];
            let f = model.derivatives(&model.params, track, &x6, &u);
            let f = [f[0], f[1] + mu[0], f[2] + mu[1], f[3], f[4], f[5]];
            std::array::from_fn(|i| f[i] / f[5])
        };
        let sub = 20;
        let dh = h / sub as f64;
        let mut x = plan.state(k);
        let mut s = plan.s_m[k];
        for _ in 0..sub {
            let add = |x: &[f64; NX], d: &[f64; NX], c: f64| -> [f64; NX] {
                std::array::from_fn(|i| x[i] + c * d[i])
            };
            let k1v = rhs(s, &x);
            let k2v = rhs(s + 0.5 * dh, &add(&x, &k1v, 0.5 * dh));
            let k3v = rhs(s + 0.5 * dh, &add(&x, &k2v, 0.5 * dh));
            let k4v = rhs(s + dh, &add(&x, &k3v, dh));
            x = std::array::from_fn(|i| {
                x[i] + dh / 6.0 * (k1v[i] + 2.0 * k2v[i] + 2.0 * k3v[i] + k4v[i])
            });
            s += dh;
        }
        let next = plan.state(k1);
        for i in 0..NX {
            worst[i] = worst[i].max((x[i] - next[i]).abs());
        }
    }
    worst
}

#[test]
fn stadium_time_optimal_converges_integrates_and_warm_steps() {
    let track = stadium_track(200.0, 40.0, 5.0);
    let vehicle = VehicleParams::builtin_default();
    let config = PlanConfig::default();
    let curv = plan_curvature(&track, &vehicle, &config).unwrap();
    let plan = nominal_time_plan(&track, &vehicle, &config, Start::Curvature, None);
    assert!(plan.summary.converged, "{:?}", plan.summary);
    assert!(plan.summary.max_constraint_violation <= config.sqp.tol_feasibility);
    assert!(plan.summary.optimality_residual <= config.sqp.tol_stationarity);
    assert!(
        plan.lap_time_s() <= curv.lap_time_s(),
        "time-optimal {} s slower than curvature-optimal {} s",
        plan.lap_time_s(),
        curv.lap_time_s()
    );
    // Dynamics: the plan's states follow from its inputs under the model up to the
    // trapezoidal rule's truncation error. Halving the grid must shrink the per-stage error
    // by at least 3x: the local error is O(h^3) (8x) on smooth stretches and O(h^2) (4x) at
    // the straight-to-arc curvature jumps, less a margin because the two grids give two
    // different optimal plans, not one trajectory sampled twice (measured: 3.9x on vx, 4.5-8x
    // on the others). An NLP that did not satisfy its dynamics (or defects that were not the
    // model's) would leave an error that does not shrink with h.
    let err = forward_integration_errors(&plan, &track, &vehicle);
    let fine_cfg = PlanConfig {
        ds_m: 2.5,
        ..config.clone()
    };
    let fine = nominal_time_plan(&track, &vehicle, &fine_cfg, Start::Curvature, None);
    assert!(fine.summary.converged, "{:?}", fine.summary);
    let err_fine = forward_integration_errors(&fine, &track, &vehicle);
    eprintln!("forward integration errors: ds 5 m {err:?}, ds 2.5 m {err_fine:?}");
    for i in 0..NX {
        assert!(
            err[i] >= 3.0 * err_fine[i],
            "state {i}: error {} at ds 5 m, {} at 2.5 m",
            err[i],
            err_fine[i]
        );
    }
    // And in absolute terms at 5 m, per stage: a few per cent of the states' ranges on this
    // track (vx 20-40 m/s, vy +-2 m/s, yaw rate +-0.8 rad/s, e_psi +-0.2 rad, e_y +-4 m).
    let bound = [0.05, 0.1, 0.02, 0.01, 0.05];
    for i in 0..NX {
        assert!(
            err[i] < bound[i],
            "state {i}: error {} >= {}",
            err[i],
            bound[i]
        );
    }

    // The experiment's call: one warm step from the converged plan with a new compensation.
    // It must return a usable plan, flagged, never an error.
    let comp = compensation::FnCompensation {
        f: |p: &StagePoint| [0.3 * p.x[2].signum(), 0.0],
        label: "synthetic".into(),
    };
    let step = plan_time(
        &track,
        &vehicle,
        &config,
        Start::Warm(&plan),
        &comp,
        Some(1),
        &mut quiet(),
    )
    .unwrap();
    assert_eq!(step.summary.iterations, 1);
    assert!(
        matches!(
            step.summary.status,
            SolveStatus::StepLimit | SolveStatus::Converged
        ),
        "{:?}",
        step.summary.status
    );
    assert!(!step.summary.converged || step.summary.status == SolveStatus::Converged);
    assert!(step.vx_m_s.iter().all(|v| v.is_finite() && *v > 0.0));
    assert!(step.lap_time_s().is_finite() && step.summary.max_constraint_violation.is_finite());
    assert_eq!(step.summary.compensation, "synthetic");
    assert!(step.mu_dvy_m_s2.iter().any(|v| *v != 0.0));
}

#[test]
fn zero_gp_compensation_gives_the_nominal_plan() {
    use crate::gp::{GpConfig, GpModel, GpNames, Hyperparameters};
    let track = circle_track(60.0, 5.0);
    let vehicle = VehicleParams::builtin_default();
    let config = PlanConfig::default();
    // A GP with the paper's features conditioned on zero targets at the curvature plan's
    // stages (no standardisation: zero targets have no spread): its mean is exactly zero.
    let curv = plan_curvature(&track, &vehicle, &config).unwrap();
    let feats = ["vy", "yaw_rate", "steer"];
    let pts = curv.stage_points();
    let cols: Vec<Vec<f64>> = feats
        .iter()
        .map(|f| {
            pts.iter()
                .enumerate()
                // Spread the points so the Gram matrix is well conditioned.
                .map(|(i, p)| compensation::feature_value(f, p).unwrap() + 0.01 * i as f64)
                .collect()
        })
        .collect();
    let n = pts.len();
    let hyper = Hyperparameters {
        length_scales: vec![0.5, 0.2, 0.05],
        signal_std: 1.0,
        noise_std: 0.1,
    };
    let (gp, _) = GpModel::condition(
        &cols,
        &[vec![0.0; n], vec![0.0; n]],
        &GpNames::new(&feats, &["plan_dvy", "plan_dyaw_rate"]),
        &[hyper.clone(), hyper],
        &GpConfig {
            standardise: false,
            ..GpConfig::default()
        },
    )
    .unwrap();
    let comp = compensation::GpCompensation::new(gp, "zero.gp").unwrap();
    let solve = |c: &dyn PlanCompensation| {
        plan_time(
            &track,
            &vehicle,
            &config,
            Start::Curvature,
            c,
            None,
            &mut quiet(),
        )
        .unwrap()
    };
    let nominal = solve(&ZeroCompensation);
    let with_gp = solve(&comp);
    assert!(nominal.summary.converged && with_gp.summary.converged);
    assert!(with_gp.mu_dvy_m_s2.iter().all(|v| *v == 0.0));
    // Exact equality: a zero offset leaves every floating-point operation of the solve
    // unchanged, so any difference would be a bug in how the compensation enters.
    assert_eq!(nominal.lap_time_s(), with_gp.lap_time_s());
    assert_eq!(nominal.vx_m_s, with_gp.vx_m_s);
    assert_eq!(nominal.steer_rad, with_gp.steer_rad);
    assert_eq!(with_gp.summary.compensation, "gp:zero.gp");
}

/// The curvature line re-timed under the model: same line (within the pin), a lap the model
/// drives (dynamics satisfied), and the time-optimal plan, whose feasible set contains this
/// plan's, is at least as fast.
#[test]
fn drivable_curvature_plan_keeps_the_line_and_the_time_optimal_lap_beats_it() {
    let track = stadium_track(200.0, 40.0, 5.0);
    let vehicle = VehicleParams::builtin_default();
    let config = PlanConfig::default();
    let curv = plan_curvature(&track, &vehicle, &config).unwrap();
    let drivable = plan_curvature_drivable(&track, &vehicle, &config, &mut quiet()).unwrap();
    let s = &drivable.summary;
    assert!(s.converged, "{s:?}");
    assert_eq!(s.mode, PlanMode::Curvature);
    assert_eq!(s.pinned_path_m, Some(PIN_PATH_M));
    assert!(s.max_constraint_violation <= config.sqp.tol_feasibility);
    // The start is the quasi-steady plan on the same grid.
    assert_eq!(drivable.len(), curv.len());
    assert!((s.start_lap_time_s.unwrap() - curv.lap_time_s()).abs() < 1e-9);
    for (k, (a, b)) in drivable.e_y_m.iter().zip(&curv.e_y_m).enumerate() {
        // The pin plus the solver's bound tolerance (interior point: 1e-8 scaled).
        assert!((a - b).abs() <= PIN_PATH_M + 1e-6, "stage {k}: {a} vs {b}");
    }
    let time = nominal_time_plan(&track, &vehicle, &config, Start::Curvature, None);
    assert!(
        time.lap_time_s() <= drivable.lap_time_s(),
        "time-optimal {} s slower than the drivable curvature lap {} s",
        time.lap_time_s(),
        drivable.lap_time_s()
    );
}
