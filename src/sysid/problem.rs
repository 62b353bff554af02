//! The two least-squares problems of the fit, built by pure functions from the lap data.
//!
//! Equation error (fast, first): per sample and fitted state `j`,
//! `r_ij = w_j (xdot_ij - f_j(x_i, u_i; theta(p)))`.
//!
//! Simulation error over short horizons (refinement): windows of `H` consecutive samples start
//! from the measured state, are integrated with RK4 and the recorded inputs held over each
//! sample step, and `r_kj = w_j (x_kj - x_sim_kj(theta(p)))` for `k = 1..H-1`. This is
//! multiple shooting with the shooting nodes pinned to the measurements (the cheap variant:
//! no node states as unknowns). It is less sensitive than the equation error to noise on the
//! states (errors in variables) and on the differentiated derivatives.
//!
//! Jacobians: one forward pass with [`Dual64`] per free parameter, seeded on that field of
//! [`ModelParams`]; `d r / d p = d r / d theta * d theta / d p`. The normal equations are
//! accumulated in parallel over samples (rayon) without storing the `N x n` Jacobian.

use argmin::core::Error;
use nalgebra::{DMatrix, DVector};
use num_dual::{Dual64, DualNum};
use rayon::prelude::*;

use super::lm::LeastSquares;
use super::params::{Scaled, with_values};
use crate::residual::SampledRoad;
use crate::vehicle::{Model, ModelParams, RowSignals};

/// Parallel tasks per pass over the samples or windows: one per core.
///
/// Why so coarse: with rayon's default splitting (dozens of tasks per pass, thousands of
/// passes per diagnosis) the diagnosis benchmark took 32-127 s from run to run on this
/// 2-core machine, and 27 s on one thread; with 8 tasks per pass 141-156 s; with 2,
/// 26-31 s. Waking and synchronising the second worker costs more here than the work it
/// takes over, so each pass gives it one half and no more.
const TASKS: usize = 2;

/// Items per task for `n` items.
fn min_len(n: usize) -> usize {
    n.div_ceil(TASKS).max(1)
}

/// One sample used by the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitRow {
    /// Index of the road (segment) in [`FitData::roads`].
    pub road: usize,
    /// Time (s).
    pub t_s: f64,
    /// Measured state (with unwrapped progress).
    pub x: [f64; 6],
    /// Input as the model sees it (lagged steer when `steering_lag` is present).
    pub u: [f64; 2],
    /// Measured derivative.
    pub xdot: [f64; 6],
    /// Signals of the augmentations that act over time: relaxed slip angles with
    /// `tire_relaxation`, the lagged acceleration of a lagged load transfer.
    pub signals: RowSignals<f64>,
    /// Whether the next row is the next sample of the same segment.
    pub next_contiguous: bool,
}

/// The samples of a fit and the roads they run on.
#[derive(Debug, Clone, Default)]
pub struct FitData {
    /// One road per segment.
    pub roads: Vec<SampledRoad>,
    /// The samples.
    pub rows: Vec<FitRow>,
}

/// The model parameters at `p` (plain numbers).
pub fn params_at(base: &ModelParams<f64>, free: &[Scaled], p: &DVector<f64>) -> ModelParams<f64> {
    let theta: Vec<f64> = free
        .iter()
        .zip(p.iter())
        .map(|(s, &pi)| s.eval(pi).0)
        .collect();
    with_values(base, free, &theta)
}

/// `params` lifted to dual numbers with the derivative seeded on free parameter `k`.
fn seeded(params: &ModelParams<f64>, free: &[Scaled], k: usize) -> ModelParams<Dual64> {
    let mut d = params.lift::<Dual64>();
    let slot = free[k].id.slot(&mut d).expect("checked by scale_free");
    *slot = Dual64::new(slot.re, 1.0);
    d
}

fn lift_x<T: DualNum<f64>>(x: &[f64; 6]) -> [T; 6] {
    std::array::from_fn(|i| T::from(x[i]))
}

fn eval_row<T: DualNum<f64>>(
    model: &Model,
    p: &ModelParams<T>,
    road: &SampledRoad,
    row: &FitRow,
) -> [T; 6] {
    let x = lift_x::<T>(&row.x);
    let u = [T::from(row.u[0]), T::from(row.u[1])];
    let sig = RowSignals {
        slip_rad: row.signals.slip_rad.map(|s| [T::from(s[0]), T::from(s[1])]),
        ax_load_m_s2: row.signals.ax_load_m_s2.map(T::from),
    };
    model.derivatives_with(p, road, &x, &u, sig)
}

/// Normal-equation accumulator.
#[derive(Clone)]
struct Acc {
    cost: f64,
    h: DMatrix<f64>,
    g: DVector<f64>,
}

impl Acc {
    fn new(n: usize) -> Self {
        Self {
            cost: 0.0,
            h: DMatrix::zeros(n, n),
            g: DVector::zeros(n),
        }
    }
    /// Adds one residual `r` with Jacobian row `j`.
    fn add(&mut self, r: f64, j: &[f64]) {
        self.cost += 0.5 * r * r;
        for a in 0..j.len() {
            self.g[a] += j[a] * r;
            for b in 0..=a {
                self.h[(a, b)] += j[a] * j[b];
            }
        }
    }
    fn merge(mut self, o: Acc) -> Acc {
        self.cost += o.cost;
        self.h += o.h;
        self.g += o.g;
        self
    }
    fn finish(mut self) -> (f64, DMatrix<f64>, DVector<f64>) {
        let n = self.h.nrows();
        for a in 0..n {
            for b in 0..a {
                self.h[(b, a)] = self.h[(a, b)];
            }
        }
        (self.cost, self.h, self.g)
    }
}

/// The equation-error problem.
pub struct EquationError<'a> {
    /// The model (its non-parameter fields: augmentation profiles, air density).
    pub model: &'a Model,
    /// Parameters held fixed.
    pub base: ModelParams<f64>,
    /// Free parameters.
    pub free: Vec<Scaled>,
    /// The samples.
    pub data: &'a FitData,
    /// Weight per state (0: not fitted).
    pub weights: [f64; 6],
}

impl EquationError<'_> {
    /// Unweighted residuals `xdot - f` of every row at `p`.
    pub fn residuals(&self, p: &DVector<f64>) -> Vec<[f64; 6]> {
        let mp = params_at(&self.base, &self.free, p);
        self.data
            .rows
            .par_iter()
            .with_min_len(min_len(self.data.rows.len()))
            .map(|row| {
                let f = eval_row(self.model, &mp, &self.data.roads[row.road], row);
                std::array::from_fn(|j| row.xdot[j] - f[j])
            })
            .collect()
    }
}

impl LeastSquares for EquationError<'_> {
    fn cost(&self, p: &DVector<f64>) -> Result<f64, Error> {
        let c: f64 = self
            .residuals(p)
            .iter()
            .map(|r| {
                (0..6)
                    .map(|j| 0.5 * (self.weights[j] * r[j]).powi(2))
                    .sum::<f64>()
            })
            .sum();
        Ok(if c.is_finite() { c } else { f64::INFINITY })
    }

    fn normal_equations(
        &self,
        p: &DVector<f64>,
    ) -> Result<(f64, DMatrix<f64>, DVector<f64>), Error> {
        let n = self.free.len();
        let mp = params_at(&self.base, &self.free, p);
        let dtheta: Vec<f64> = self
            .free
            .iter()
            .zip(p.iter())
            .map(|(s, &pi)| s.eval(pi).1)
            .collect();
        let seeds: Vec<ModelParams<Dual64>> = (0..n).map(|k| seeded(&mp, &self.free, k)).collect();
        let acc = self
            .data
            .rows
            .par_iter()
            .with_min_len(min_len(self.data.rows.len()))
            .fold(
                || Acc::new(n),
                |mut acc, row| {
                    let road = &self.data.roads[row.road];
                    let f = eval_row(self.model, &mp, road, row);
                    let mut jac = vec![[0.0; 6]; n];
                    for k in 0..n {
                        let fd = eval_row(self.model, &seeds[k], road, row);
                        for j in 0..6 {
                            jac[k][j] = fd[j].eps * dtheta[k];
                        }
                    }
                    let mut jr = vec![0.0; n];
                    for j in 0..6 {
                        let w = self.weights[j];
                        if w == 0.0 {
                            continue;
                        }
                        for k in 0..n {
                            jr[k] = -w * jac[k][j];
                        }
                        acc.add(w * (row.xdot[j] - f[j]), &jr);
                    }
                    acc
                },
            )
            .reduce(|| Acc::new(n), Acc::merge);
        let (c, h, g) = acc.finish();
        Ok((if c.is_finite() { c } else { f64::INFINITY }, h, g))
    }
}

/// One classical RK4 step of `z' = f(z)` over `h`, for any state size and number type.
fn rk4<T: DualNum<f64>, const N: usize>(
    f: impl Fn(&[T; N]) -> [T; N],
    z: &[T; N],
    h: f64,
) -> [T; N] {
    let add = |a: &[T; N], b: &[T; N], s: f64| -> [T; N] {
        std::array::from_fn(|i| a[i].clone() + b[i].clone() * s)
    };
    let k1 = f(z);
    let k2 = f(&add(z, &k1, h / 2.0));
    let k3 = f(&add(z, &k2, h / 2.0));
    let k4 = f(&add(z, &k3, h));
    std::array::from_fn(|i| {
        z[i].clone()
            + (k1[i].clone() + k2[i].clone() * 2.0 + k3[i].clone() * 2.0 + k4[i].clone())
                * (h / 6.0)
    })
}

/// RK4 step of the model with the input held (and, with a lagged load transfer, the
/// acceleration it follows, `ax_load`), generic over dual numbers.
pub fn rk4_step<T: DualNum<f64>>(
    model: &Model,
    p: &ModelParams<T>,
    road: &SampledRoad,
    x: &[T; 6],
    u: &[T; 2],
    ax_load: Option<f64>,
    h: f64,
) -> [T; 6] {
    let sig = RowSignals {
        slip_rad: None,
        ax_load_m_s2: ax_load.map(T::from),
    };
    rk4(
        |z: &[T; 6]| model.derivatives_with(p, road, z, u, sig.clone()),
        x,
        h,
    )
}

/// One RK4 step of the state and, when the model has `tire_relaxation` and slip states are
/// given, of the two slip angles ([`rk4_step_relaxed`]); otherwise [`rk4_step`], and no
/// slips after it.
#[allow(clippy::too_many_arguments)]
pub fn rk4_step_with_slip<T: DualNum<f64>>(
    model: &Model,
    p: &ModelParams<T>,
    road: &SampledRoad,
    x: &[T; 6],
    slip: Option<&[T; 2]>,
    u: &[T; 2],
    ax_load: Option<f64>,
    h: f64,
) -> ([T; 6], Option<[T; 2]>) {
    match (slip, model.relaxation_length_m) {
        (Some(a), Some(sigma)) => {
            let (xn, an) = rk4_step_relaxed(model, p, road, x, a, sigma, u, ax_load, h);
            (xn, Some(an))
        }
        _ => (rk4_step(model, p, road, x, u, ax_load, h), None),
    }
}

/// One RK4 step of the state and the two slip angles of `tire_relaxation`,
/// `d alpha / dt = (vx / sigma) (alpha_ss - alpha)` (`vx` at least 0.5 m/s), the input held.
#[allow(clippy::too_many_arguments)]
pub fn rk4_step_relaxed<T: DualNum<f64>>(
    model: &Model,
    p: &ModelParams<T>,
    road: &SampledRoad,
    x: &[T; 6],
    slip: &[T; 2],
    sigma_m: f64,
    u: &[T; 2],
    ax_load: Option<f64>,
    h: f64,
) -> ([T; 6], [T; 2]) {
    let f = |z: &[T; 8]| -> [T; 8] {
        let xs: [T; 6] = std::array::from_fn(|i| z[i].clone());
        let al = [z[6].clone(), z[7].clone()];
        let sig = RowSignals {
            slip_rad: Some(al.clone()),
            ax_load_m_s2: ax_load.map(T::from),
        };
        let d = model.derivatives_with(p, road, &xs, u, sig);
        let ue = Model::effective_inputs(p, &xs, u);
        let ss = Model::slip_angles(p, &xs, &ue[0]);
        let v = if xs[0].re() < 0.5 {
            T::from(0.5)
        } else {
            xs[0].clone()
        };
        let rate = v / sigma_m;
        std::array::from_fn(|i| match i {
            0..6 => d[i].clone(),
            _ => rate.clone() * (ss[i - 6].clone() - al[i - 6].clone()),
        })
    };
    let z: [T; 8] = std::array::from_fn(|i| {
        if i < 6 {
            x[i].clone()
        } else {
            slip[i - 6].clone()
        }
    });
    let zn = rk4(f, &z, h);
    (
        std::array::from_fn(|i| zn[i].clone()),
        [zn[6].clone(), zn[7].clone()],
    )
}

/// Windows `[start, start + len)` of at most `horizon` consecutive rows.
pub fn shooting_windows(data: &FitData, horizon: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let n = data.rows.len();
    let mut start = 0;
    while start < n {
        let mut len = 1;
        while len < horizon && start + len < n && data.rows[start + len - 1].next_contiguous {
            len += 1;
        }
        if len >= 2 {
            out.push((start, len));
        }
        start += len;
    }
    out
}

/// Longest RK4 step of the simulation error (s).
pub const MAX_RK4_STEP_S: f64 = 0.01;

/// The simulation-error problem over short horizons.
pub struct MultipleShooting<'a> {
    /// The model.
    pub model: &'a Model,
    /// Parameters held fixed.
    pub base: ModelParams<f64>,
    /// Free parameters.
    pub free: Vec<Scaled>,
    /// The samples.
    pub data: &'a FitData,
    /// Weight per state (0: not fitted).
    pub weights: [f64; 6],
    /// Windows from [`shooting_windows`].
    pub windows: Vec<(usize, usize)>,
}

impl MultipleShooting<'_> {
    fn simulate<T: DualNum<f64>>(
        &self,
        p: &ModelParams<T>,
        (start, len): (usize, usize),
    ) -> Vec<[T; 6]> {
        let rows = &self.data.rows[start..start + len];
        let road = &self.data.roads[rows[0].road];
        let mut x = lift_x::<T>(&rows[0].x);
        // With `tire_relaxation`, the slip angles are states too, starting at the relaxed slip
        // of the recorded signals.
        let relax = self.model.relaxation_length_m.zip(rows[0].signals.slip_rad);
        let mut slip = relax.map(|(_, a)| [T::from(a[0]), T::from(a[1])]);
        let mut out = Vec::with_capacity(len);
        out.push(x.clone());
        for k in 0..len - 1 {
            let u = [T::from(rows[k].u[0]), T::from(rows[k].u[1])];
            let ax_load = rows[k].signals.ax_load_m_s2;
            let h = rows[k + 1].t_s - rows[k].t_s;
            // RK4 sub-steps of at most 10 ms: at a 50 ms sample step the integration error
            // would otherwise bias the fit (by ~0.1 % in the tyre coefficients).
            let m = (h / MAX_RK4_STEP_S).ceil().max(1.0) as usize;
            for _ in 0..m {
                let hm = h / m as f64;
                (x, slip) =
                    rk4_step_with_slip(self.model, p, road, &x, slip.as_ref(), &u, ax_load, hm);
            }
            out.push(x.clone());
        }
        out
    }

    /// Unweighted simulation errors `x - x_sim` per window row (the first row of each window
    /// is the start and has zero error).
    pub fn residuals(&self, p: &DVector<f64>) -> Vec<[f64; 6]> {
        let mp = params_at(&self.base, &self.free, p);
        self.windows
            .par_iter()
            .with_min_len(min_len(self.windows.len()))
            .flat_map_iter(|&w| {
                let sim = self.simulate(&mp, w);
                let rows = &self.data.rows[w.0..w.0 + w.1];
                rows.iter()
                    .zip(sim)
                    .map(|(r, s)| std::array::from_fn(|j| r.x[j] - s[j]))
                    .collect::<Vec<[f64; 6]>>()
            })
            .collect()
    }
}

impl LeastSquares for MultipleShooting<'_> {
    fn cost(&self, p: &DVector<f64>) -> Result<f64, Error> {
        let c: f64 = self
            .residuals(p)
            .iter()
            .map(|r| {
                (0..6)
                    .map(|j| 0.5 * (self.weights[j] * r[j]).powi(2))
                    .sum::<f64>()
            })
            .sum();
        Ok(if c.is_finite() { c } else { f64::INFINITY })
    }

    fn normal_equations(
        &self,
        p: &DVector<f64>,
    ) -> Result<(f64, DMatrix<f64>, DVector<f64>), Error> {
        let n = self.free.len();
        let mp = params_at(&self.base, &self.free, p);
        let dtheta: Vec<f64> = self
            .free
            .iter()
            .zip(p.iter())
            .map(|(s, &pi)| s.eval(pi).1)
            .collect();
        let seeds: Vec<ModelParams<Dual64>> = (0..n).map(|k| seeded(&mp, &self.free, k)).collect();
        let acc = self
            .windows
            .par_iter()
            .with_min_len(min_len(self.windows.len()))
            .fold(
                || Acc::new(n),
                |mut acc, &w| {
                    let sim = self.simulate(&mp, w);
                    let sims: Vec<Vec<[Dual64; 6]>> =
                        seeds.iter().map(|s| self.simulate(s, w)).collect();
                    let rows = &self.data.rows[w.0..w.0 + w.1];
                    let mut jr = vec![0.0; n];
                    for k in 1..w.1 {
                        for j in 0..6 {
                            let wt = self.weights[j];
                            if wt == 0.0 {
                                continue;
                            }
                            for q in 0..n {
                                jr[q] = -wt * sims[q][k][j].eps * dtheta[q];
                            }
                            acc.add(wt * (rows[k].x[j] - sim[k][j]), &jr);
                        }
                    }
                    acc
                },
            )
            .reduce(|| Acc::new(n), Acc::merge);
        let (c, h, g) = acc.finish();
        Ok((if c.is_finite() { c } else { f64::INFINITY }, h, g))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sysid::params::{ParamId, scale_free};
    use crate::vehicle::VehicleParams;

    fn setup() -> (Model, FitData) {
        let v = VehicleParams::builtin_default();
        let model = Model::new(&v);
        let road = SampledRoad::new(&[0.0, 100.0, 200.0], &[0.0, 0.01, 0.005], &[0.0, 0.01, 0.0]);
        let mut rows = Vec::new();
        for k in 0..30 {
            let t = k as f64 * 0.05;
            rows.push(FitRow {
                road: 0,
                t_s: t,
                x: [
                    30.0 + 0.1 * k as f64,
                    0.2 - 0.01 * k as f64,
                    0.25,
                    0.02,
                    0.3,
                    10.0 + 30.0 * t,
                ],
                u: [0.03 + 0.001 * k as f64, 1.0],
                xdot: [0.5, 0.1, -0.05, 0.0, 0.0, 30.0],
                signals: RowSignals::NONE,
                next_contiguous: true,
            });
        }
        (
            model,
            FitData {
                roads: vec![road],
                rows,
            },
        )
    }

    /// The streamed J^T J and J^T r match central differences of the residuals.
    fn check_gradient<P: LeastSquares>(
        prob: &P,
        n: usize,
        residual: impl Fn(&DVector<f64>) -> Vec<f64>,
    ) {
        let p = DVector::from_fn(n, |i, _| 0.05 * (i as f64 + 1.0) - 0.2);
        let (c, h, g) = prob.normal_equations(&p).unwrap();
        let r0 = residual(&p);
        assert!((c - 0.5 * r0.iter().map(|x| x * x).sum::<f64>()).abs() < 1e-9 * c.max(1.0));
        let eps = 1e-6;
        let jac: Vec<Vec<f64>> = (0..n)
            .map(|k| {
                let mut a = p.clone();
                let mut b = p.clone();
                a[k] += eps;
                b[k] -= eps;
                residual(&a)
                    .iter()
                    .zip(residual(&b))
                    .map(|(x, y)| (x - y) / (2.0 * eps))
                    .collect()
            })
            .collect();
        for a in 0..n {
            let ga: f64 = jac[a].iter().zip(&r0).map(|(j, r)| j * r).sum();
            // Central differences at eps = 1e-6 on smooth residuals: truncation ~eps^2 and
            // round-off ~1e-16 / eps relative; 1e-6 relative is ample.
            assert!(
                (ga - g[a]).abs() < 1e-6 * g[a].abs().max(1e-3),
                "g[{a}]: {ga} vs {}",
                g[a]
            );
            for b in 0..n {
                let hab: f64 = jac[a].iter().zip(&jac[b]).map(|(x, y)| x * y).sum();
                assert!(
                    (hab - h[(a, b)]).abs() < 1e-6 * h[(a, b)].abs().max(1e-3),
                    "H[{a},{b}]"
                );
            }
        }
    }

    #[test]
    fn equation_error_jacobian_matches_central_differences() {
        let (model, data) = setup();
        let free_ids = [
            ParamId::Izz,
            ParamId::FrontB,
            ParamId::FrontC,
            ParamId::RearE,
            ParamId::Cxw,
            ParamId::PMax,
        ];
        let free = scale_free(&free_ids, &model.params).unwrap();
        let w = [1.0, 2.0, 10.0, 0.0, 0.0, 0.0];
        let prob = EquationError {
            model: &model,
            base: model.params.clone(),
            free: free.clone(),
            data: &data,
            weights: w,
        };
        check_gradient(&prob, free.len(), |p| {
            prob.residuals(p)
                .iter()
                .flat_map(|r| (0..6).filter(|&j| w[j] > 0.0).map(move |j| w[j] * r[j]))
                .collect()
        });
    }

    #[test]
    fn shooting_jacobian_matches_central_differences() {
        let (model, data) = setup();
        let free = scale_free(
            &[ParamId::Izz, ParamId::RearB, ParamId::RearMu, ParamId::Rx],
            &model.params,
        )
        .unwrap();
        let w = [1.0, 3.0, 10.0, 0.0, 0.0, 0.0];
        let prob = MultipleShooting {
            model: &model,
            base: model.params.clone(),
            free: free.clone(),
            data: &data,
            weights: w,
            windows: shooting_windows(&data, 10),
        };
        assert_eq!(prob.windows, vec![(0, 10), (10, 10), (20, 10)]);
        check_gradient(&prob, free.len(), |p| {
            prob.residuals(p)
                .iter()
                .flat_map(|r| (0..6).filter(|&j| w[j] > 0.0).map(move |j| w[j] * r[j]))
                .collect()
        });
    }
}
