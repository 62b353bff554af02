//! The time-optimal NLP in the spatial domain (the paper's eq. 9), as data for [`super::sqp`].
//!
//! **Variables.** `N` stages at `s_k = k h` (the grid is periodic: stage `N` is stage 0, which
//! is the paper's `x_1 = x_N`), each with states `x_k = [vx, vy, yaw_rate, e_psi, e_y]` and
//! inputs `u_k = [steer, a_x]`; `7 N` variables, stored stage by stage and scaled by
//! [`SCALE`] (the solver sees O(1) numbers; its trust region is a box in these units).
//!
//! **Dynamics.** With `f` the nominal model ([`crate::vehicle::Model`], power clamp removed)
//! plus the constant compensation `mu_k = [0, d vy', d yaw_rate', 0, 0]`, the states obey
//! `dx/ds = g(x, u) = (f(x, u) + mu) / s'(x)`, `s' = (vx cos e_psi - vy sin e_psi) / (1 -
//! kappa e_y)`. The defects are trapezoidal (inputs piecewise linear in `s`):
//!
//! ```text
//! c_k = (x_{k+1} - x_k - h/2 (g_k + g_{k+1})) / S_x = 0,   k = 0..N-1 (k+1 mod N).
//! ```
//!
//! *Why trapezoidal, not the paper's explicit Euler.* The lateral modes are stiff in space: the
//! eigenvalues of `(vy, yaw_rate)` are about `-(C_f + C_r) / (m vx)` per second, i.e.
//! `lambda_s ~ -226 / vx^2` per metre for this car (`-2.3 1/m` at 10 m/s). Explicit Euler is
//! stable only for `h |lambda_s| < 2`, i.e. `h < 0.9 m` at 10 m/s; at `h = 5 m` its discrete
//! dynamics would oscillate and diverge, so the optimiser would plan on a model that is not the
//! car. The trapezoidal rule is A-stable (the amplification `(1 + h lambda/2)/(1 - h lambda/2)`
//! has modulus below one for every stable `lambda`), second-order accurate, needs no extra
//! collocation variables (Hermite–Simpson or Radau would add 5 per stage) and keeps every
//! constraint's Hessian stage-local. Its weakness is that very stiff modes are damped slowly
//! (the factor tends to -1); the plan's inputs vary smoothly, so those modes stay near their
//! quasi-steady values, and the tests check the plan against an RK4 integration of the model.
//!
//! **Objective.** `T = sum_k h / s'_k` (eq. 9; the trapezoidal quadrature of `dt = ds / s'` on
//! a periodic grid) plus `sum_k w_i (u_{k+1,i} - u_{k,i})^2` in scaled units (0.1 rad, 5 m/s^2),
//! a small input-rate regularisation. Without it the optimiser finds a model artefact: under
//! braking at `a_x,min` a steering zig-zag from stage to stage makes the front tyre scrub speed
//! (`F_yf sin(delta)`), because the nominal model has no longitudinal tyre limit. The default
//! weights (1e-3 s for steer, 1e-5 s for `a_x`) cost milliseconds on a lap of smooth inputs and
//! make such chatter unprofitable.
//!
//! **Bounds and inequalities.** `vx >= vx_min`, `|steer| <= steer_max`,
//! `a_x in [a_x,min, a_x,max]`, `e_y` in the corridor of [`super::grid::Grid`], and safety
//! boxes `|vy| <= 3 m/s`, `|yaw_rate| <= 2 rad/s`, `|e_psi| <= 0.8 rad`, `vx <= 1.5 v_top` that
//! keep `s' > 0` everywhere in the box. Per stage, when present: the power limit
//! `m a_x vx / P - 1 <= 0` and the combined-acceleration circle
//! `(a_x,t^2 + a_y,t^2) / r^2 - 1 <= 0` on the total tyre force per unit mass in the body frame,
//! `a_x,t = a_x - F_yf sin(delta) / m`, `a_y,t = (F_yf cos(delta) + F_yr) / m` (the nominal model
//! has no longitudinal tyre limit, so without it a plan may brake at 12 m/s^2 while cornering at
//! 1.5 g; in steady cornering `a_y,t = vx yaw_rate`), and the slip
//! limits `(alpha_f / alpha_f,peak)^2 <= 1`, `(alpha_r / alpha_r,peak)^2 <= 1`: beyond its peak a
//! tyre gives less force for more slip, a region a tracking controller cannot recover from,
//! and at the peak itself `dF_y / d alpha = 0` makes the dynamics constraints degenerate for
//! the SQP; with the limit the saturated tyre is an active, well-conditioned constraint.

use nalgebra::{DMatrix, SVector};
use num_dual::{Dual2SVec64, DualNum, DualSVec64, hessian, jacobian};

use super::grid::Grid;
use super::limits::PlanVehicle;
use super::sqp::{HessianBlock, Jacobians, Nlp, Values};
use crate::vehicle::{ConstantRoad, ModelParams, RowSignals};

/// States per stage.
pub const NX: usize = 5;
/// Inputs per stage.
pub const NU: usize = 2;
/// Variables per stage.
pub const NZ: usize = NX + NU;
/// Physical value of one scaled unit of each stage variable: `[vx (m/s), vy (m/s),
/// yaw_rate (rad/s), e_psi (rad), e_y (m), steer (rad), a_x (m/s^2)]`.
pub const SCALE: [f64; NZ] = [10.0, 1.0, 0.5, 0.1, 1.0, 0.1, 5.0];

/// Safety box on `|vy|` (m/s).
pub const VY_MAX_M_S: f64 = 3.0;
/// Safety box on `|yaw_rate|` (rad/s).
pub const YAW_RATE_MAX_RAD_S: f64 = 2.0;
/// Safety box on `|e_psi|` (rad).
pub const E_PSI_MAX_RAD: f64 = 0.8;

/// The time-optimal problem on one grid with one compensation.
pub struct TimeProblem<'a> {
    pv: &'a PlanVehicle,
    grid: &'a Grid,
    comp: Vec<[f64; 2]>,
    p_f64: ModelParams<f64>,
    p_d1: ModelParams<DualSVec64<NZ>>,
    p_d2: ModelParams<Dual2SVec64<NZ>>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    rate_weight: [f64; NU],
    slip_limit: Option<f64>,
    n_in: usize,
}

/// What one stage contributes, in a differentiable number type.
struct StageOut<T> {
    g: [T; NX],
    tau: T,
    ineq: [T; MAX_INEQ],
}

/// Most inequalities per stage: power, friction circle, front and rear slip.
const MAX_INEQ: usize = 4;

impl<'a> TimeProblem<'a> {
    /// The problem on `grid` with per-stage compensation `comp` (`[d vy', d yaw_rate']`) and
    /// input-rate weight `rate_weight` (s per scaled unit squared).
    pub fn new(
        pv: &'a PlanVehicle,
        grid: &'a Grid,
        comp: Vec<[f64; 2]>,
        rate_weight: [f64; NU],
        slip_limit: Option<f64>,
    ) -> Self {
        let n = grid.n();
        assert_eq!(comp.len(), n, "one compensation per stage");
        let vx_max = (1.5 * pv.top_speed_m_s()).min(200.0);
        let mut lower = Vec::with_capacity(NZ * n);
        let mut upper = Vec::with_capacity(NZ * n);
        for k in 0..n {
            let lo = [
                pv.vx_min_m_s,
                -VY_MAX_M_S,
                -YAW_RATE_MAX_RAD_S,
                -E_PSI_MAX_RAD,
                grid.ey_lo_m[k],
                -pv.steer_max_rad,
                pv.ax_min_m_s2,
            ];
            let hi = [
                vx_max,
                VY_MAX_M_S,
                YAW_RATE_MAX_RAD_S,
                E_PSI_MAX_RAD,
                grid.ey_hi_m[k],
                pv.steer_max_rad,
                pv.ax_max_m_s2,
            ];
            for i in 0..NZ {
                lower.push(lo[i] / SCALE[i]);
                upper.push(hi[i] / SCALE[i]);
            }
        }
        let n_in = pv.p_max_w.is_some() as usize
            + pv.ellipse_m_s2.is_some() as usize
            + 2 * slip_limit.is_some() as usize;
        Self {
            pv,
            grid,
            comp,
            p_f64: pv.model.params.clone(),
            p_d1: pv.model.params.lift(),
            p_d2: pv.model.params.lift(),
            lower,
            upper,
            rate_weight,
            slip_limit,
            n_in,
        }
    }

    /// Number of stages.
    pub fn stages(&self) -> usize {
        self.grid.n()
    }

    /// Inequalities per stage (power limit, friction circle, as present).
    pub fn inequalities_per_stage(&self) -> usize {
        self.n_in
    }

    /// The compensation in use.
    pub fn compensation(&self) -> &[[f64; 2]] {
        &self.comp
    }

    /// Packs physical stage values into the scaled variable vector.
    pub fn pack(&self, x: &[[f64; NX]], u: &[[f64; NU]]) -> Vec<f64> {
        let n = self.stages();
        assert!(x.len() == n && u.len() == n);
        let mut w = Vec::with_capacity(NZ * n);
        for k in 0..n {
            for i in 0..NX {
                w.push(x[k][i] / SCALE[i]);
            }
            for i in 0..NU {
                w.push(u[k][i] / SCALE[NX + i]);
            }
        }
        // Start inside the bounds.
        for (i, v) in w.iter_mut().enumerate() {
            *v = v.clamp(self.lower[i], self.upper[i]);
        }
        w
    }

    /// Physical states and inputs of a scaled variable vector.
    pub fn unpack(&self, w: &[f64]) -> (Vec<[f64; NX]>, Vec<[f64; NU]>) {
        let n = self.stages();
        let x = (0..n)
            .map(|k| std::array::from_fn(|i| w[NZ * k + i] * SCALE[i]))
            .collect();
        let u = (0..n)
            .map(|k| std::array::from_fn(|i| w[NZ * k + NX + i] * SCALE[NX + i]))
            .collect();
        (x, u)
    }

    /// Time per stage `1 / s'_k` (s/m) and stage times `dt_k = h/2 (tau_k + tau_{k+1})` (s).
    pub fn stage_times(&self, w: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let n = self.stages();
        let tau: Vec<f64> = (0..n)
            .map(|k| self.stage(k, &self.z_of(w, k), &self.p_f64).tau)
            .collect();
        let dt = (0..n)
            .map(|k| 0.5 * self.grid.h_m * (tau[k] + tau[(k + 1) % n]))
            .collect();
        (tau, dt)
    }

    /// The continuous-time model derivative `f + mu` at stage `k` (physical units, with `s'`
    /// last), for diagnostics.
    pub fn xdot(&self, k: usize, z: &[f64; NZ]) -> [f64; 6] {
        let road = ConstantRoad {
            kappa: self.grid.kappa[k],
            grade: self.grid.grade_rad[k],
        };
        let x = [z[0], z[1], z[2], z[3], z[4], self.grid.s_m[k]];
        let mut f = self
            .pv
            .model
            .derivatives(&self.p_f64, &road, &x, &[z[5], z[6]]);
        f[1] += self.comp[k][0];
        f[2] += self.comp[k][1];
        f
    }

    fn z_of(&self, w: &[f64], k: usize) -> [f64; NZ] {
        std::array::from_fn(|i| w[NZ * k + i] * SCALE[i])
    }

    /// Stage function: `g = dx/ds`, `tau = 1/s'`, and the stage inequalities, at physical `z`.
    fn stage<T: DualNum<f64> + Copy>(
        &self,
        k: usize,
        z: &[T; NZ],
        p: &ModelParams<T>,
    ) -> StageOut<T> {
        let road = ConstantRoad {
            kappa: self.grid.kappa[k],
            grade: self.grid.grade_rad[k],
        };
        let x = [z[0], z[1], z[2], z[3], z[4], T::from(self.grid.s_m[k])];
        let u = [z[5], z[6]];
        let out = self.pv.model.evaluate(p, &road, &x, &u, RowSignals::NONE);
        let f = out.xdot;
        let sdot = f[5];
        let tau = sdot.recip();
        let c = self.comp[k];
        let g = [
            f[0] * tau,
            (f[1] + c[0]) * tau,
            (f[2] + c[1]) * tau,
            f[3] * tau,
            f[4] * tau,
        ];
        let mut ineq = [T::from(0.0); MAX_INEQ];
        let mut t = 0;
        if let Some(pmax) = self.pv.p_max_w {
            ineq[t] = z[6] * z[0] * (self.pv.mass_kg / pmax) - 1.0;
            t += 1;
        }
        if let Some(r) = self.pv.ellipse_m_s2 {
            // Total tyre force per unit mass in the body frame: the longitudinal command less
            // the front tyre's drag component, and the lateral axle forces.
            let [fyf, fyr] = out.fy_n;
            let [delta, ax] = out.u_eff;
            let inv_m = 1.0 / self.pv.mass_kg;
            let axt = ax - fyf * delta.sin() * inv_m;
            let ayt = (fyf * delta.cos() + fyr) * inv_m;
            ineq[t] = (axt * axt + ayt * ayt) * (1.0 / (r * r)) - 1.0;
            t += 1;
        }
        if let Some(frac) = self.slip_limit {
            let alpha = out.alpha_rad;
            for a in 0..2 {
                let lim = frac * self.pv.alpha_peak_rad[a];
                let q = alpha[a] * (1.0 / lim);
                ineq[t] = q * q - 1.0;
                t += 1;
            }
        }
        StageOut { g, tau, ineq }
    }

    /// The input-rate penalty of the pair `(k, k + 1)`, by stage `k`.
    fn rate_by_stage(&self, w: &[f64]) -> Vec<f64> {
        let n = self.stages();
        (0..n)
            .map(|k| {
                let k1 = (k + 1) % n;
                (NX..NZ)
                    .map(|i| self.rate_weight[i - NX] * (w[NZ * k1 + i] - w[NZ * k + i]).powi(2))
                    .sum()
            })
            .collect()
    }
}

impl Nlp for TimeProblem<'_> {
    fn n(&self) -> usize {
        NZ * self.stages()
    }

    fn m_eq(&self) -> usize {
        NX * self.stages()
    }

    fn m_in(&self) -> usize {
        self.n_in * self.stages()
    }

    fn lower(&self) -> &[f64] {
        &self.lower
    }

    fn upper(&self) -> &[f64] {
        &self.upper
    }

    fn values(&self, w: &[f64]) -> Values {
        let n = self.stages();
        let h = self.grid.h_m;
        let outs: Vec<StageOut<f64>> = (0..n)
            .map(|k| self.stage(k, &self.z_of(w, k), &self.p_f64))
            .collect();
        let mut f_stage = self.rate_by_stage(w);
        let mut c_eq = Vec::with_capacity(NX * n);
        let mut c_in = Vec::with_capacity(self.n_in * n);
        for k in 0..n {
            let k1 = (k + 1) % n;
            f_stage[k] += h * outs[k].tau;
            for i in 0..NX {
                c_eq.push(
                    w[NZ * k1 + i]
                        - w[NZ * k + i]
                        - 0.5 * h * (outs[k].g[i] + outs[k1].g[i]) / SCALE[i],
                );
            }
            c_in.extend_from_slice(&outs[k].ineq[..self.n_in]);
        }
        Values {
            f: f_stage.iter().sum(),
            f_stage,
            c_eq,
            c_in,
        }
    }

    fn jacobians(&self, w: &[f64]) -> (Values, Jacobians) {
        let n = self.stages();
        let h = self.grid.h_m;
        // Per stage: values and derivatives with respect to the scaled variables.
        let mut g = vec![[0.0; NX]; n];
        let mut dg = vec![[[0.0; NZ]; NX]; n];
        let mut tau = vec![0.0; n];
        let mut dtau = vec![[0.0; NZ]; n];
        let mut ineq = vec![[0.0; MAX_INEQ]; n];
        let mut dineq = vec![[[0.0; NZ]; MAX_INEQ]; n];
        for k in 0..n {
            let z = SVector::<f64, NZ>::from(self.z_of(w, k));
            let (val, jac) = jacobian(
                |zd: SVector<DualSVec64<NZ>, NZ>| {
                    let zz: [DualSVec64<NZ>; NZ] = std::array::from_fn(|i| zd[i]);
                    let o = self.stage(k, &zz, &self.p_d1);
                    SVector::<DualSVec64<NZ>, 10>::from([
                        o.g[0], o.g[1], o.g[2], o.g[3], o.g[4], o.tau, o.ineq[0], o.ineq[1],
                        o.ineq[2], o.ineq[3],
                    ])
                },
                &z,
            );
            for i in 0..NX {
                g[k][i] = val[i];
                for j in 0..NZ {
                    dg[k][i][j] = jac[(i, j)] * SCALE[j];
                }
            }
            tau[k] = val[5];
            for j in 0..NZ {
                dtau[k][j] = jac[(5, j)] * SCALE[j];
            }
            for t in 0..MAX_INEQ {
                ineq[k][t] = val[6 + t];
                for j in 0..NZ {
                    dineq[k][t][j] = jac[(6 + t, j)] * SCALE[j];
                }
            }
        }
        let mut f_stage = self.rate_by_stage(w);
        let mut grad = vec![0.0; NZ * n];
        let mut c_eq = Vec::with_capacity(NX * n);
        let mut c_in = Vec::with_capacity(self.n_in * n);
        let mut jac = Jacobians::with_capacity(NX * n * 2 * NZ, self.n_in * n * NZ);
        for k in 0..n {
            let k1 = (k + 1) % n;
            f_stage[k] += h * tau[k];
            for j in 0..NZ {
                grad[NZ * k + j] += h * dtau[k][j];
            }
            for i in NX..NZ {
                let d = w[NZ * k1 + i] - w[NZ * k + i];
                let c = 2.0 * self.rate_weight[i - NX];
                grad[NZ * k1 + i] += c * d;
                grad[NZ * k + i] -= c * d;
            }
            for i in 0..NX {
                let row = NX * k + i;
                c_eq.push(
                    w[NZ * k1 + i] - w[NZ * k + i] - 0.5 * h * (g[k][i] + g[k1][i]) / SCALE[i],
                );
                for j in 0..NZ {
                    let mut a = -0.5 * h * dg[k][i][j] / SCALE[i];
                    if i == j {
                        a -= 1.0;
                    }
                    jac.eq.push((row, NZ * k + j, a));
                    let mut b = -0.5 * h * dg[k1][i][j] / SCALE[i];
                    if i == j {
                        b += 1.0;
                    }
                    jac.eq.push((row, NZ * k1 + j, b));
                }
            }
            for t in 0..self.n_in {
                let row = self.n_in * k + t;
                c_in.push(ineq[k][t]);
                for j in 0..NZ {
                    if dineq[k][t][j] != 0.0 {
                        jac.ineq.push((row, NZ * k + j, dineq[k][t][j]));
                    }
                }
            }
        }
        jac.grad = grad;
        let f = f_stage.iter().sum();
        (
            Values {
                f,
                f_stage,
                c_eq,
                c_in,
            },
            jac,
        )
    }

    fn n_stages(&self) -> usize {
        self.stages()
    }

    fn var_stage(&self, i: usize) -> usize {
        i / NZ
    }

    fn eq_stage(&self, r: usize) -> usize {
        r / NX
    }

    fn in_stage(&self, r: usize) -> usize {
        r / self.n_in.max(1)
    }

    fn hessian_blocks(&self, w: &[f64], lam_eq: &[f64], mu_in: &[f64]) -> Vec<HessianBlock> {
        let n = self.stages();
        let h = self.grid.h_m;
        let mut blocks = Vec::with_capacity(n + n);
        for k in 0..n {
            let km = (k + n - 1) % n;
            // Stage k enters defect k (as the left end) and defect k-1 (as the right end),
            // both with weight -h/2 / S_i on g_k,i.
            let wg: [f64; NX] = std::array::from_fn(|i| {
                -0.5 * h * (lam_eq[NX * k + i] + lam_eq[NX * km + i]) / SCALE[i]
            });
            let mu: [f64; MAX_INEQ] = std::array::from_fn(|t| {
                if t < self.n_in {
                    mu_in[self.n_in * k + t]
                } else {
                    0.0
                }
            });
            let z = SVector::<f64, NZ>::from(self.z_of(w, k));
            let (_, _, hess) = hessian(
                |zd: SVector<Dual2SVec64<NZ>, NZ>| {
                    let zz: [Dual2SVec64<NZ>; NZ] = std::array::from_fn(|i| zd[i]);
                    let o = self.stage(k, &zz, &self.p_d2);
                    let mut l = o.tau * h;
                    for i in 0..NX {
                        l += o.g[i] * wg[i];
                    }
                    for t in 0..self.n_in {
                        l += o.ineq[t] * mu[t];
                    }
                    l
                },
                &z,
            );
            let m = DMatrix::from_fn(NZ, NZ, |a, b| hess[(a, b)] * SCALE[a] * SCALE[b]);
            blocks.push(HessianBlock {
                vars: (0..NZ).map(|j| NZ * k + j).collect(),
                matrix: m,
                convex: false,
            });
        }
        {
            // The rate penalty is an exact convex quadratic: pass it as such.
            for k in 0..n {
                let k1 = (k + 1) % n;
                for i in NX..NZ {
                    let c = 2.0 * self.rate_weight[i - NX];
                    if c == 0.0 {
                        continue;
                    }
                    blocks.push(HessianBlock {
                        vars: vec![NZ * k + i, NZ * k1 + i],
                        matrix: DMatrix::from_row_slice(2, 2, &[c, -c, -c, c]),
                        convex: true,
                    });
                }
            }
        }
        blocks
    }
}
