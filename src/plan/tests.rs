//! Tests of the planner on analytic and small tracks (dev-profile friendly: 60-130 stages).

use std::path::Path;

use super::*;
use crate::track::{RawTrack, TrackConfig};
use crate::vehicle::G_M_S2;

fn shared_track(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/tracks")
        .join(name)
}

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

#[test]
fn circle_time_optimal_runs_at_the_steady_state_limit() {
    let track = circle_track(60.0, 5.0);
    let vehicle = VehicleParams::builtin_default();
    let config = PlanConfig::default();
    let plan = plan_time(
        &track,
        &vehicle,
        &config,
        Start::Curvature,
        &ZeroCompensation,
        None,
        &mut quiet(),
    )
    .unwrap();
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

#[test]
#[ignore = "experiment: prints the SQP log on a track given by PITWALL_PLAN_TRACK"]
fn experiment_time_plan() {
    let track = match std::env::var("PITWALL_PLAN_TRACK") {
        Ok(n) if n == "circle" => circle_track(50.0, 5.0),
        Ok(n) if n == "stadium" => stadium_track(200.0, 40.0, 5.0),
        Ok(n) => Track::from_csv(&shared_track(&n)).unwrap(),
        Err(_) => Track::builtin_default(),
    };
    let vehicle = VehicleParams::builtin_default();
    let mut config = PlanConfig::default();
    let env = |k: &str| std::env::var(k).ok();
    if let Some(v) = env("PITWALL_PLAN_DS") {
        config.ds_m = v.parse().unwrap();
    }
    if let Some(v) = env("PITWALL_PLAN_MAXIT") {
        config.sqp.max_iterations = v.parse().unwrap();
    }
    if env("PITWALL_PLAN_MIRROR").is_some() {
        config.sqp.convexification = sqp::Convexification::Mirror;
    }
    if let Some(v) = env("PITWALL_PLAN_RATE") {
        config.rate_weight[0] = v.parse().unwrap();
    }
    if env("PITWALL_PLAN_NOSLIP").is_some() {
        config.slip_limit = None;
    }
    let c = plan_curvature(&track, &vehicle, &config).unwrap();
    eprintln!(
        "curvature: {:.3} s, {} stages, {} QPs, {:.2} s",
        c.summary.lap_time_s,
        c.len(),
        c.summary.iterations,
        c.summary.solve_seconds
    );
    let mut obs = |l: &IterationLog| {
        eprintln!(
            "{:3} f {:.4} viol {:.2e} stat {:.2e} compl {:.2e} D {:.2e} rho {:.2e} ratio {:.3} step {:.2e} acc {} soc {} qp {} {:.2}s",
            l.iteration,
            l.objective,
            l.violation,
            l.stationarity,
            l.complementarity,
            l.trust_radius,
            l.penalty,
            l.ratio,
            l.step,
            l.accepted,
            l.soc,
            l.qp_iterations,
            l.qp_seconds
        )
    };
    let t = plan_time(
        &track,
        &vehicle,
        &config,
        Start::Curvature,
        &ZeroCompensation,
        None,
        &mut obs,
    )
    .unwrap();
    eprintln!(
        "time: {:.3} s, {:?}, {} it, viol {:.2e}, opt {:.2e}, {:.2} s (qp {:.2} s)",
        t.summary.lap_time_s,
        t.summary.status,
        t.summary.iterations,
        t.summary.max_constraint_violation,
        t.summary.optimality_residual,
        t.summary.solve_seconds,
        t.summary.qp_seconds
    );
}
