//! Levenberg–Marquardt as an argmin [`Solver`], run by argmin's `Executor`.
//!
//! argmin 0.11 has Gauss–Newton (with and without line search) but no Levenberg–Marquardt,
//! and its Gauss–Newton inverts `J^T J` undamped: that fails exactly where system
//! identification needs care, on the near-singular information matrices of parameter sets the
//! data cannot separate. This solver adds Marquardt's damping and the trust-region gain ratio
//! (Nielsen's update), and streams `J^T J`, `J^T r` from the problem instead of storing the
//! `N x n` Jacobian (N is tens of thousands of residuals here).
//!
//! Step: `(J^T J + lambda diag(J^T J)) delta = -J^T r`; gain ratio
//! `rho = (c(p) - c(p + delta)) / (-(g^T delta + delta^T H delta / 2))`; accept when `rho > 0`
//! and shrink `lambda` by `max(1/3, 1 - (2 rho - 1)^3)`, else grow it by `nu` (doubling).
//!
//! ## Requirements
//! The problem implements [`LeastSquares`]: the cost `c(p) = ||r(p)||^2 / 2`, and the normal
//! equations `(c, J^T J, J^T r)` at `p`.
//!
//! ## Reference
//! K. Madsen, H. B. Nielsen, O. Tingleff, *Methods for Non-Linear Least Squares Problems*,
//! 2nd ed., IMM DTU, 2004, Algorithm 3.16.

use argmin::core::{
    Error, IterState, KV, KvValue, Problem, Solver, State, TerminationReason, TerminationStatus,
};
use nalgebra::{DMatrix, DVector};

/// A nonlinear least-squares problem seen through its normal equations.
pub trait LeastSquares {
    /// `||r(p)||^2 / 2` (may be `+inf` where the model cannot be evaluated).
    fn cost(&self, p: &DVector<f64>) -> Result<f64, Error>;
    /// `(cost, J^T J, J^T r)` at `p`.
    fn normal_equations(
        &self,
        p: &DVector<f64>,
    ) -> Result<(f64, DMatrix<f64>, DVector<f64>), Error>;
}

/// The iteration state: parameters, gradient `J^T r` and Gauss–Newton Hessian `J^T J`.
pub type LmState = IterState<DVector<f64>, DVector<f64>, (), DMatrix<f64>, (), f64>;

/// Levenberg–Marquardt settings and working values.
#[derive(Debug, Clone)]
pub struct LevenbergMarquardt {
    /// Initial damping relative to the diagonal (1).
    pub lambda0: f64,
    /// Converged when an accepted step lowers the cost by less than this fraction (1).
    pub tol_cost_rel: f64,
    /// Converged when the largest step component is below this (units of `p`).
    pub tol_step: f64,
    /// Rejected trial steps per iteration before giving up.
    pub max_trials: usize,
    lambda: f64,
    nu: f64,
    converged: bool,
    stalled: bool,
}

impl LevenbergMarquardt {
    /// Settings with the given tolerances.
    pub fn new(tol_cost_rel: f64, tol_step: f64) -> Self {
        Self {
            lambda0: 1e-3,
            tol_cost_rel,
            tol_step,
            max_trials: 12,
            lambda: 1e-3,
            nu: 2.0,
            converged: false,
            stalled: false,
        }
    }
}

fn solve_damped(h: &DMatrix<f64>, g: &DVector<f64>, lambda: f64) -> Option<DVector<f64>> {
    let n = h.nrows();
    let dmax = (0..n).map(|i| h[(i, i)]).fold(0.0, f64::max).max(1e-300);
    let mut a = h.clone();
    for i in 0..n {
        // Floor the diagonal so that a parameter the data do not see still gets damped.
        a[(i, i)] += lambda * h[(i, i)].max(1e-12 * dmax);
    }
    a.cholesky().map(|c| -c.solve(g))
}

impl<O: LeastSquares> Solver<O, LmState> for LevenbergMarquardt {
    fn name(&self) -> &str {
        "Levenberg-Marquardt"
    }

    fn init(
        &mut self,
        problem: &mut Problem<O>,
        mut state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        let p = state
            .take_param()
            .ok_or_else(|| Error::msg("Levenberg-Marquardt needs an initial parameter vector"))?;
        let (c, h, g) = problem.problem("normal_count", |o| o.normal_equations(&p))?;
        if !c.is_finite() {
            return Err(Error::msg(
                "the model cannot be evaluated at the starting parameters (non-finite cost)",
            ));
        }
        self.lambda = self.lambda0;
        self.nu = 2.0;
        Ok((state.param(p).cost(c).gradient(g).hessian(h), None))
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<O>,
        mut state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        let p = state.take_param().expect("param set in init");
        let g = state.take_gradient().expect("gradient set in init");
        let h = state.take_hessian().expect("hessian set in init");
        let c = state.get_cost();
        let mut kv = KV::new();
        for _ in 0..self.max_trials {
            let Some(delta) = solve_damped(&h, &g, self.lambda) else {
                self.lambda *= self.nu;
                self.nu *= 2.0;
                continue;
            };
            let trial = &p + &delta;
            let c_new = problem.problem("cost_count", |o| o.cost(&trial))?;
            let predicted = -(g.dot(&delta) + 0.5 * delta.dot(&(&h * &delta)));
            let rho = if predicted > 0.0 {
                (c - c_new) / predicted
            } else {
                -1.0
            };
            if c_new.is_finite() && rho > 0.0 {
                self.lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                self.nu = 2.0;
                let step = delta.amax();
                if (c - c_new) < self.tol_cost_rel * c || step < self.tol_step {
                    self.converged = true;
                }
                let (c2, h2, g2) =
                    problem.problem("normal_count", |o| o.normal_equations(&trial))?;
                kv.insert("lambda", KvValue::Float(self.lambda));
                kv.insert("rho", KvValue::Float(rho));
                kv.insert("step", KvValue::Float(step));
                return Ok((
                    state.param(trial).cost(c2).gradient(g2).hessian(h2),
                    Some(kv),
                ));
            }
            self.lambda *= self.nu;
            self.nu *= 2.0;
        }
        // No decrease however short the step: a (numerical) minimum or a dead end.
        self.stalled = true;
        kv.insert("lambda", KvValue::Float(self.lambda));
        Ok((state.param(p).cost(c).gradient(g).hessian(h), Some(kv)))
    }

    fn terminate(&mut self, _state: &LmState) -> TerminationStatus {
        if self.converged {
            return TerminationStatus::Terminated(TerminationReason::SolverConverged);
        }
        if self.stalled {
            return TerminationStatus::Terminated(TerminationReason::SolverExit(
                "no decrease along the damped Gauss-Newton step".into(),
            ));
        }
        TerminationStatus::NotTerminated
    }
}

/// One line of the iteration log.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IterLog {
    /// Iteration.
    pub iter: u64,
    /// Cost after it.
    pub cost: f64,
    /// Damping after it.
    pub lambda: f64,
}

/// An argmin observer that records the iteration log (streamed into the sysid artefact).
#[derive(Debug, Clone, Default)]
pub struct LogObserver {
    /// Shared log.
    pub log: std::sync::Arc<std::sync::Mutex<Vec<IterLog>>>,
}

impl argmin::core::observers::Observe<LmState> for LogObserver {
    fn observe_iter(&mut self, state: &LmState, kv: &KV) -> Result<(), Error> {
        let lambda = kv
            .get("lambda")
            .and_then(|v| v.get_float())
            .unwrap_or(f64::NAN);
        if let Ok(mut l) = self.log.lock() {
            l.push(IterLog {
                iter: state.get_iter(),
                cost: state.get_cost(),
                lambda,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use argmin::core::{Executor, observers::ObserverMode};

    use super::*;

    /// Rosenbrock as least squares: r = (10 (y - x^2), 1 - x), minimum at (1, 1).
    struct Rosen;
    impl LeastSquares for Rosen {
        fn cost(&self, p: &DVector<f64>) -> Result<f64, Error> {
            let r = [10.0 * (p[1] - p[0] * p[0]), 1.0 - p[0]];
            Ok(0.5 * (r[0] * r[0] + r[1] * r[1]))
        }
        fn normal_equations(
            &self,
            p: &DVector<f64>,
        ) -> Result<(f64, DMatrix<f64>, DVector<f64>), Error> {
            let r = DVector::from_vec(vec![10.0 * (p[1] - p[0] * p[0]), 1.0 - p[0]]);
            let j = DMatrix::from_row_slice(2, 2, &[-20.0 * p[0], 10.0, -1.0, 0.0]);
            Ok((
                0.5 * r.norm_squared(),
                j.transpose() * &j,
                j.transpose() * r,
            ))
        }
    }

    #[test]
    fn finds_the_rosenbrock_minimum_and_logs_iterations() {
        let obs = LogObserver::default();
        let log = obs.log.clone();
        let res = Executor::new(Rosen, LevenbergMarquardt::new(1e-15, 1e-12))
            .configure(|s| s.param(DVector::from_vec(vec![-1.2, 1.0])).max_iters(200))
            .add_observer(obs, ObserverMode::Always)
            .run()
            .unwrap();
        let p = res.state().get_best_param().unwrap();
        // Zero-residual problem: Gauss-Newton converges quadratically near the minimum; the
        // step tolerance 1e-12 leaves errors far below 1e-8.
        assert!(
            (p[0] - 1.0).abs() < 1e-8 && (p[1] - 1.0).abs() < 1e-8,
            "{p}"
        );
        assert_eq!(
            res.state().get_termination_reason(),
            Some(&TerminationReason::SolverConverged)
        );
        let l = log.lock().unwrap();
        assert!(!l.is_empty());
        assert!(
            l.windows(2).all(|w| w[1].cost <= w[0].cost),
            "cost never rises"
        );
    }

    #[test]
    fn max_iterations_is_not_convergence() {
        let res = Executor::new(Rosen, LevenbergMarquardt::new(1e-15, 1e-14))
            .configure(|s| s.param(DVector::from_vec(vec![-1.2, 1.0])).max_iters(3))
            .run()
            .unwrap();
        assert_eq!(
            res.state().get_termination_reason(),
            Some(&TerminationReason::MaxItersReached)
        );
        // The best point so far is kept.
        assert!(
            res.state().get_best_cost() < Rosen.cost(&DVector::from_vec(vec![-1.2, 1.0])).unwrap()
        );
    }
}
