//! Steady-state cornering of the nominal model and the friction-limited speed profile of a
//! fixed path (the speed half of the curvature-optimal plan, and the warm start of the
//! time-optimal NLP).
//!
//! **Steady state.** On a path of curvature `kappa` at body speed `vx`, the car turns at
//! `yaw_rate = v kappa` (`v = |(vx, vy)|`) with `vx' = vy' = yaw_rate' = 0`. Newton's method on
//! those three equations of [`crate::vehicle::Model`] (Jacobian from num-dual) gives
//! `(vy, steer, a_x)`. A state counts as drivable when both slip angles are on the stable side
//! of the tyre peak, `|steer| <= steer_max`, `a_x` is within the drive limit and the total tyre
//! force per unit mass lies in the combined-acceleration circle of radius `r` (if on; see
//! [`super::problem`]). The cornering
//! limit `v_lim(kappa)` is the largest drivable `vx`, by bisection with continuation (the
//! last drivable solution seeds the next Newton solve, which keeps Newton on the stable branch
//! next to the fold at the tyre peak).
//!
//! **Profile.** With `v_k <= v_lim(kappa_k)` the speed along path segments of length `l_k`
//! obeys `v_{k+1}^2 <= v_k^2 + 2 l_k a_acc(v_k)` (forward pass) and
//! `v_k^2 <= v_{k+1}^2 + 2 l_k a_brk(v_{k+1})` (backward pass), with
//! `a_acc = min(a_drive(v), sqrt(r^2 - a_y^2)) - F_res(v)/m - g sin(theta)` and
//! `a_brk = min(-a_x,min, sqrt(r^2 - a_y^2)) + F_res(v)/m + g sin(theta)`, `a_y = v^2 kappa`.
//! The passes start at the slowest point and go round the loop twice, so the profile is
//! periodic.

use nalgebra::{Matrix3, SVector, Vector3};
use num_dual::{DualNum, DualSVec64, jacobian};

use super::limits::PlanVehicle;
use crate::vehicle::{ConstantRoad, G_M_S2};

/// A steady cornering state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteadyState {
    /// Longitudinal speed (m/s).
    pub vx: f64,
    /// Lateral speed (m/s).
    pub vy: f64,
    /// Yaw rate (rad/s).
    pub yaw_rate: f64,
    /// Road-wheel angle (rad).
    pub steer: f64,
    /// Longitudinal input that holds the speed (m/s^2).
    pub a_x: f64,
}

/// Residual of `[vx', vy', yaw_rate']` at unknowns `(vy, steer, a_x)`.
fn residual<T: DualNum<f64> + Copy>(
    pv: &PlanVehicle,
    p: &crate::vehicle::ModelParams<T>,
    road: &ConstantRoad,
    vx: f64,
    kappa: f64,
    u: [T; 3],
) -> [T; 3] {
    let [vy, steer, ax] = u;
    let vxt = T::from(vx);
    let v = (vxt * vxt + vy * vy).sqrt();
    let r = v * kappa;
    let x = [vxt, vy, r, T::from(0.0), T::from(0.0), T::from(0.0)];
    let f = pv.model.derivatives(p, road, &x, &[steer, ax]);
    [f[0], f[1], f[2]]
}

/// Solves the steady state at `vx` on a path of curvature `kappa` and road grade `grade`;
/// `None` when Newton fails or the state is not drivable.
pub fn steady_state(
    pv: &PlanVehicle,
    kappa: f64,
    grade_rad: f64,
    vx: f64,
    guess: Option<&SteadyState>,
) -> Option<SteadyState> {
    let road = ConstantRoad {
        kappa: 0.0,
        grade: grade_rad,
    };
    let l = pv.model.params.lf_m + pv.model.params.lr_m;
    let mut u = match guess {
        Some(g) => Vector3::new(g.vy, g.steer, g.a_x),
        None => Vector3::new(0.0, (l * kappa).atan(), pv.resistance_m_s2(vx)),
    };
    let p_dual = pv.model.params.lift::<DualSVec64<3>>();
    let p_re = &pv.model.params;
    let norm = |r: &[f64; 3]| r[0].abs().max(r[1].abs()).max(r[2].abs() * 0.1);
    let mut converged = false;
    for _ in 0..40 {
        let (fv, jac) = jacobian(
            |z: SVector<DualSVec64<3>, 3>| {
                let r = residual(pv, &p_dual, &road, vx, kappa, [z[0], z[1], z[2]]);
                SVector::<DualSVec64<3>, 3>::from_column_slice(&r)
            },
            &u,
        );
        let f0 = [fv[0], fv[1], fv[2]];
        let n0 = norm(&f0);
        if !n0.is_finite() {
            return None;
        }
        // 1e-10 m/s^2: far below anything the plan resolves, far above round-off (~1e-13).
        if n0 < 1e-10 {
            converged = true;
            break;
        }
        let j: Matrix3<f64> = jac;
        let step = j.lu().solve(&(-fv))?;
        // Damped Newton: halve until the residual norm falls.
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..20 {
            let cand = u + step * t;
            let r = residual(pv, p_re, &road, vx, kappa, [cand[0], cand[1], cand[2]]);
            if norm(&r) < n0 {
                u = cand;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        if !accepted {
            return None;
        }
    }
    if !converged {
        return None;
    }
    let ss = SteadyState {
        vx,
        vy: u[0],
        yaw_rate: vx.hypot(u[0]) * kappa,
        steer: u[1],
        a_x: u[2],
    };
    drivable(pv, &ss).then_some(ss)
}

/// Whether a steady state respects the tyre peaks and the input limits.
pub fn drivable(pv: &PlanVehicle, ss: &SteadyState) -> bool {
    let x = [ss.vx, ss.vy, ss.yaw_rate, 0.0, 0.0, 0.0];
    let alpha =
        crate::vehicle::Model::slip_angles(&pv.model.params, &x, &(ss.steer + steer_offset(pv)));
    // 1e-9 rad: the fold itself (slip exactly at the peak) counts as drivable.
    let on_stable_side = alpha[0].abs() <= pv.alpha_peak_rad[0] + 1e-9
        && alpha[1].abs() <= pv.alpha_peak_rad[1] + 1e-9;
    // Total tyre force per unit mass (as in the NLP's friction circle).
    let out = pv.model.evaluate(
        &pv.model.params,
        &ConstantRoad::default(),
        &x,
        &[ss.steer, ss.a_x],
        crate::vehicle::RowSignals::NONE,
    );
    let [delta, ax] = out.u_eff;
    let axt = ax - out.fy_n[0] * delta.sin() / pv.mass_kg;
    let ayt = (out.fy_n[0] * delta.cos() + out.fy_n[1]) / pv.mass_kg;
    let in_circle = pv
        .ellipse_m_s2
        .is_none_or(|r| axt * axt + ayt * ayt <= r * r);
    on_stable_side
        && ss.steer.abs() <= pv.steer_max_rad
        && ss.a_x <= pv.ax_drive_max(ss.vx)
        && ss.a_x >= pv.ax_min_m_s2
        && in_circle
}

fn steer_offset(pv: &PlanVehicle) -> f64 {
    pv.model.params.steer_offset_rad.unwrap_or(0.0)
}

/// The cornering limit: the largest drivable `vx` in `[vx_min, v_hi]` on curvature `kappa`,
/// with its steady state; `None` when not even `vx_min` is drivable.
pub fn max_steady_speed(
    pv: &PlanVehicle,
    kappa: f64,
    grade_rad: f64,
    v_hi: f64,
) -> Option<SteadyState> {
    let lo_v = pv.vx_min_m_s;
    let mut best = steady_state(pv, kappa, grade_rad, lo_v, None)?;
    if let Some(top) = steady_state(pv, kappa, grade_rad, v_hi, Some(&best))
        .or_else(|| steady_state(pv, kappa, grade_rad, v_hi, None))
    {
        return Some(top);
    }
    let (mut lo, mut hi) = (lo_v, v_hi);
    // 1e-4 m/s: well below what the 5 m grid resolves in the profile.
    while hi - lo > 1e-4 {
        let mid = 0.5 * (lo + hi);
        match steady_state(pv, kappa, grade_rad, mid, Some(&best)) {
            Some(ss) => {
                best = ss;
                lo = mid;
            }
            None => hi = mid,
        }
    }
    Some(best)
}

/// Longitudinal room left by lateral acceleration `ay` inside the circle (m/s^2).
fn room(pv: &PlanVehicle, ay: f64) -> f64 {
    match pv.ellipse_m_s2 {
        Some(r) => (r * r - ay * ay).max(0.0).sqrt(),
        None => f64::INFINITY,
    }
}

/// Periodic friction-limited speed profile: `v_lim` per node, path curvature `kappa` per
/// node, segment lengths `seg_m[k]` from node `k` to `k + 1`, grade per node.
pub fn speed_profile(
    pv: &PlanVehicle,
    v_lim: &[f64],
    kappa: &[f64],
    seg_m: &[f64],
    grade_rad: &[f64],
) -> Vec<f64> {
    let n = v_lim.len();
    assert!(kappa.len() == n && seg_m.len() == n && grade_rad.len() == n);
    let mut v = v_lim.to_vec();
    let k0 = (0..n)
        .min_by(|&a, &b| v_lim[a].total_cmp(&v_lim[b]))
        .unwrap_or(0);
    for _ in 0..2 {
        for i in 0..n {
            let k = (k0 + i) % n;
            let k1 = (k + 1) % n;
            let vk = v[k];
            let ay = vk * vk * kappa[k];
            let acc = pv.ax_drive_max(vk).min(room(pv, ay))
                - pv.resistance_m_s2(vk)
                - G_M_S2 * grade_rad[k].sin();
            let reach = (vk * vk + 2.0 * seg_m[k] * acc).max(0.0).sqrt();
            if reach < v[k1] {
                v[k1] = reach.max(pv.vx_min_m_s);
            }
        }
    }
    for _ in 0..2 {
        for i in 0..n {
            let k1 = (k0 + n - i) % n;
            let k = (k1 + n - 1) % n;
            let vk1 = v[k1];
            let ay = vk1 * vk1 * kappa[k1];
            let brk = (-pv.ax_min_m_s2).min(room(pv, ay))
                + pv.resistance_m_s2(vk1)
                + G_M_S2 * grade_rad[k].sin();
            let reach = (vk1 * vk1 + 2.0 * seg_m[k] * brk).max(0.0).sqrt();
            if reach < v[k] {
                v[k] = reach.max(pv.vx_min_m_s);
            }
        }
    }
    v
}

/// The longitudinal command that moves from `v0` to `v1` over `seg_m` at grade `grade`
/// (m/s^2), clamped to the vehicle's limits.
pub fn accel_command(pv: &PlanVehicle, v0: f64, v1: f64, seg_m: f64, grade_rad: f64) -> f64 {
    let a = (v1 * v1 - v0 * v0) / (2.0 * seg_m) + pv.resistance_m_s2(v0) + G_M_S2 * grade_rad.sin();
    a.clamp(pv.ax_min_m_s2, pv.ax_drive_max(v0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::VehicleParams;

    fn pv() -> PlanVehicle {
        PlanVehicle::new(&VehicleParams::builtin_default(), Some(1.0))
    }

    #[test]
    fn steady_state_satisfies_the_model_equations() {
        let pv = pv();
        let kappa = 1.0 / 80.0;
        let ss = steady_state(&pv, kappa, 0.0, 25.0, None).expect("25 m/s on R = 80 m");
        let x = [ss.vx, ss.vy, ss.yaw_rate, 0.0, 0.0, 0.0];
        let f = pv
            .model
            .f(&ConstantRoad::default(), &x, &[ss.steer, ss.a_x]);
        for (i, fi) in f.iter().take(3).enumerate() {
            // 1e-9: Newton stops at 1e-10 on these residuals.
            assert!(fi.abs() < 1e-9, "f[{i}] = {fi}");
        }
        // Turning with the path: yaw rate = v kappa, lateral acceleration v^2 kappa.
        let v = ss.vx.hypot(ss.vy);
        assert!((ss.yaw_rate - v * kappa).abs() < 1e-12);
        assert!(ss.steer > 0.0 && ss.a_x > 0.0, "{ss:?}");
    }

    #[test]
    fn cornering_limit_is_near_mu_g() {
        // Both axles carry their static share, so both saturate near a_y = mu g; the limit is
        // a little lower because the front force acts through cos(steer) and the ellipse
        // takes the longitudinal command that holds the speed.
        let pv = pv();
        for radius in [30.0, 100.0, 300.0] {
            let ss = max_steady_speed(&pv, 1.0 / radius, 0.0, 120.0).unwrap();
            let ay = ss.vx * ss.yaw_rate;
            let mu_g = 1.5 * G_M_S2;
            // Within 3 % below mu g: cos(steer) ~ 0.998 and drag/steer losses in the circle.
            assert!(
                ay <= mu_g * (1.0 + 1e-9) && ay > 0.97 * mu_g,
                "R {radius}: a_y {ay}"
            );
            // Just beyond the limit nothing is drivable.
            assert!(steady_state(&pv, 1.0 / radius, 0.0, ss.vx * 1.001, Some(&ss)).is_none());
        }
    }

    #[test]
    fn profile_respects_limits_on_a_straight_and_corner() {
        let pv = pv();
        let n = 200;
        let seg = vec![5.0; n];
        let kappa: Vec<f64> = (0..n)
            .map(|k| {
                if (80..100).contains(&k) {
                    1.0 / 40.0
                } else {
                    0.0
                }
            })
            .collect();
        let v_top = pv.top_speed_m_s();
        let v_lim: Vec<f64> = kappa
            .iter()
            .map(|&k| max_steady_speed(&pv, k, 0.0, v_top).unwrap().vx)
            .collect();
        let v = speed_profile(&pv, &v_lim, &kappa, &seg, &vec![0.0; n]);
        for k in 0..n {
            assert!(v[k] <= v_lim[k] + 1e-12);
            let k1 = (k + 1) % n;
            let dv2 = v[k1] * v[k1] - v[k] * v[k];
            // Accelerations stay within the drive and brake limits (plus resistance).
            let a = dv2 / (2.0 * seg[k]);
            assert!(a <= pv.ax_max_m_s2 + 1e-9, "k {k}: a {a}");
            assert!(
                a >= pv.ax_min_m_s2 - pv.resistance_m_s2(v[k1]) - 1e-9,
                "k {k}: a {a}"
            );
        }
        // The straight is long enough to go faster than the corner.
        assert!(v[40] > 1.5 * v[90]);
    }
}
