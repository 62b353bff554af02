//! Hyperparameters by maximising the log marginal likelihood (the paper's eq. 5).
//!
//! $$\log p(y \mid X, \theta) = -\tfrac12 y^\top \alpha - \sum_i \ln L_{ii} - \tfrac n2 \ln 2\pi,
//!   \qquad \frac{\partial}{\partial\theta_k} = \tfrac12 \operatorname{tr}\bigl((\alpha\alpha^\top - \hat K^{-1})
//!   \,\partial \hat K/\partial\theta_k\bigr)$$
//!
//! (Rasmussen & Williams, eq. 5.8–5.9) with $\hat K = L L^\top$, $\alpha = \hat K^{-1} y$, in
//! the coordinates of [`Hyperparameters::to_theta`]:
//! $\partial \hat K / \partial \ln\ell_d = K_f \circ D_d$ with $(D_d)_{ij} = (\tilde x_{id} - \tilde x_{jd})^2$,
//! $\partial \hat K / \partial \ln\sigma_f = 2 K_f$ and
//! $\partial \hat K / \partial \theta_n = 2(\sigma_n^2 - \sigma_{n,\min}^2) I$.
//! One evaluation: faer Cholesky ($n^3/3$), triangular inverse and $L^{-\top}L^{-1}$
//! ($2n^3/3$), then one pass over the lower triangle that recomputes $K_f$ and $D_d$ on the
//! fly, so no $(n, n, d+2)$ tensor is formed (memory $2 \cdot 8 n^2$ bytes).
//!
//! **Search.** The exact gradient costs $O(n^3)$, so the search runs on nested seeded
//! subsets (prefixes of one permutation, hence reproducible):
//! 1. `screen_n` points: L-BFGS (argmin, More–Thuente line search) on $-\log p / n$ from the
//!    default and `restarts` random starts, in parallel, one core each; the best wins, and the
//!    Hessian of $-\log p/n$ there is taken by central differences of the gradient
//!    ($2(d+2)$ cheap evaluations).
//! 2. $\sqrt{\text{screen\_n} \cdot n_h}$ points (when $n_h > 4\,$screen_n), then all $n_h$
//!    points: a damped quasi-Newton iteration from the previous optimum, started with the
//!    central-difference Hessian of the previous stage (taken again at its optimum) and
//!    updated by BFGS, with Armijo backtracking. The per-point curvature hardly
//!    changes between nested subsets, so a stage usually needs 2–4 evaluations; L-BFGS,
//!    which starts without curvature, took 12–20 at $n_h = 4000$ (3 s each on this
//!    machine). If the iteration stalls, L-BFGS takes over from its best point.
//!
//! ## Reference
//! C. E. Rasmussen, C. K. I. Williams, *Gaussian Processes for Machine Learning*, MIT Press
//! 2006, ch. 5.

use std::sync::Mutex;
use std::time::Instant;

use argmin::core::{CostFunction, Executor, Gradient, State};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use faer::linalg::matmul::triangular::BlockStructure;
use faer::{Accum, MatMut, MatRef, Par};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::kernel::{Hyperparameters, MAX_DIM, Points, dot, kernel_row};
use super::posterior::{cholesky_with_jitter, half_log_det, solve_llt_in_place};
use super::{GpConfig, GpError, JitterPolicy};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// One evaluation of the log marginal likelihood.
#[derive(Debug, Clone)]
pub(crate) struct LmlValue {
    /// $\log p(y \mid X, \theta)$.
    pub lml: f64,
    /// Its gradient in $\theta$ coordinates.
    pub grad: Vec<f64>,
    /// Jitter that had to be added (0 normally).
    pub jitter: f64,
}

/// Log marginal likelihood and its analytic gradient at `theta` (standardised data).
pub(crate) fn lml_and_grad(
    x: &Points,
    y: &[f64],
    theta: &[f64],
    noise_var_min: f64,
    jitter: &JitterPolicy,
    par: Par,
) -> Result<LmlValue, GpError> {
    let n = x.n();
    let d = x.dim();
    assert_eq!(theta.len(), d + 2);
    let hp = Hyperparameters::from_theta(theta, noise_var_min);
    let xs = x.scaled(&hp.length_scales);
    let (sf2, sn2) = (hp.signal_var(), hp.noise_var());
    let (mut l, jit) = cholesky_with_jitter(&xs, sf2, sn2, jitter, par, "hyperparameter subset")?;
    let mut alpha = y.to_vec();
    solve_llt_in_place(&l, n, &mut alpha, par);
    let lml = -0.5 * dot(y, &alpha) - half_log_det(&l, n) - 0.5 * n as f64 * LN_2PI;

    // K^-1 = L^-T L^-1, written into the lower triangle of `l`.
    {
        let mut linv = vec![0.0; n * n];
        faer::linalg::triangular_inverse::invert_lower_triangular(
            MatMut::from_column_major_slice_mut(&mut linv, n, n),
            MatRef::from_column_major_slice(&l, n, n),
            par,
        );
        let li = MatRef::from_column_major_slice(&linv, n, n);
        faer::linalg::matmul::triangular::matmul(
            MatMut::from_column_major_slice_mut(&mut l, n, n),
            BlockStructure::TriangularLower,
            Accum::Replace,
            li.transpose(),
            BlockStructure::TriangularUpper,
            li,
            BlockStructure::TriangularLower,
            1.0,
            par,
        );
    }
    let kinv = l;

    // One pass over the strict lower triangle, column by column.
    #[derive(Clone, Copy)]
    struct Sums {
        f: f64,
        ls: [f64; MAX_DIM],
        trace: f64,
    }
    let zero = Sums {
        f: 0.0,
        ls: [0.0; MAX_DIM],
        trace: 0.0,
    };
    let sums = (0..n)
        .into_par_iter()
        .with_min_len(16)
        .map_init(
            || vec![0.0; n],
            |buf, j| {
                let len = n - j - 1;
                let mut a = [0.0; MAX_DIM];
                xs.point(j, &mut a);
                let kb = &mut buf[..len];
                kernel_row(&a, &xs, j + 1, sf2, kb);
                let col = &kinv[j * n + j + 1..(j + 1) * n];
                let aj = alpha[j];
                // kb <- W_ij * Kf_ij for i > j.
                for ((k, &ki), &ai) in kb.iter_mut().zip(col).zip(&alpha[j + 1..]) {
                    *k *= ai * aj - ki;
                }
                let mut s = zero;
                s.f = 2.0 * kb.iter().sum::<f64>();
                for (dd, sd) in s.ls.iter_mut().enumerate().take(d) {
                    let xd = &xs.cols[dd][j + 1..];
                    let ad = a[dd];
                    *sd = 2.0
                        * kb.iter()
                            .zip(xd)
                            .map(|(w, &xi)| w * (xi - ad) * (xi - ad))
                            .sum::<f64>();
                }
                let wjj = aj * aj - kinv[j * n + j];
                s.f += wjj * sf2;
                s.trace = wjj;
                s
            },
        )
        .reduce(
            || zero,
            |mut a, b| {
                a.f += b.f;
                a.trace += b.trace;
                for (x, y) in a.ls.iter_mut().zip(&b.ls) {
                    *x += y;
                }
                a
            },
        );
    let mut grad: Vec<f64> = sums.ls[..d].iter().map(|s| 0.5 * s).collect();
    grad.push(sums.f);
    grad.push(sums.trace * (sn2 - noise_var_min));
    Ok(LmlValue {
        lml,
        grad,
        jitter: jit,
    })
}

/// Best point seen by one L-BFGS run, and counters (shared with the argmin problem so that a
/// run that ends in a line-search error still yields its best point).
#[derive(Default)]
struct Track {
    last: Option<(Vec<f64>, f64, Vec<f64>)>,
    best: Option<(Vec<f64>, f64, Vec<f64>)>,
    evals: usize,
    max_jitter: f64,
    last_error: Option<String>,
}

/// $-\log p / n$ as an argmin problem.
struct LmlProblem<'a> {
    x: &'a Points,
    y: &'a [f64],
    noise_var_min: f64,
    jitter: JitterPolicy,
    par: Par,
    track: &'a Mutex<Track>,
}

impl LmlProblem<'_> {
    fn eval(&self, theta: &[f64]) -> Result<(f64, Vec<f64>), argmin::core::Error> {
        if let Some((t, c, g)) = &self.track.lock().expect("not poisoned").last
            && t == theta
        {
            return Ok((*c, g.clone()));
        }
        // exp(±40) already means a length scale of 1e17 or a variance of 1e35: the line
        // search has left every useful region.
        if theta.iter().any(|t| !t.is_finite() || t.abs() > 40.0) {
            return Err(argmin::core::Error::msg(format!(
                "hyperparameters left the range: {theta:?}"
            )));
        }
        let v = match lml_and_grad(
            self.x,
            self.y,
            theta,
            self.noise_var_min,
            &self.jitter,
            self.par,
        ) {
            Ok(v) => v,
            Err(e) => {
                self.track.lock().expect("not poisoned").last_error = Some(e.to_string());
                return Err(argmin::core::Error::new(e));
            }
        };
        let n = self.y.len() as f64;
        let cost = -v.lml / n;
        let grad: Vec<f64> = v.grad.iter().map(|g| -g / n).collect();
        let mut t = self.track.lock().expect("not poisoned");
        t.evals += 1;
        t.max_jitter = t.max_jitter.max(v.jitter);
        if t.best.as_ref().is_none_or(|b| v.lml > b.1) {
            t.best = Some((theta.to_vec(), v.lml, grad.clone()));
        }
        t.last = Some((theta.to_vec(), cost, grad.clone()));
        Ok((cost, grad))
    }
}

impl CostFunction for LmlProblem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Self::Param) -> Result<f64, argmin::core::Error> {
        Ok(self.eval(p)?.0)
    }
}

impl Gradient for LmlProblem<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, p: &Self::Param) -> Result<Vec<f64>, argmin::core::Error> {
        Ok(self.eval(p)?.1)
    }
}

/// One L-BFGS run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartReport {
    /// Initial hyperparameters (standardised units).
    pub initial: Hyperparameters,
    /// Final hyperparameters (standardised units).
    pub result: Hyperparameters,
    /// Best log marginal likelihood on this stage's subset (standardised outputs), or null
    /// when no evaluation succeeded.
    pub log_marginal_likelihood: Option<f64>,
    /// Euclidean norm of the gradient of $-\log p / n$ at the result.
    pub grad_norm: f64,
    /// L-BFGS iterations.
    pub iterations: u64,
    /// Likelihood + gradient evaluations.
    pub evaluations: usize,
    /// How the run ended (argmin's termination reason, or the error that stopped it).
    pub status: String,
}

/// One stage of the search.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    /// Subset size.
    pub n: usize,
    /// Wall time (s).
    pub seconds: f64,
    /// The runs of this stage.
    pub starts: Vec<StartReport>,
}

/// Record of a hyperparameter fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HyperReport {
    /// Points of the final stage (`min(n, max_hyper)`).
    pub n_hyper: usize,
    /// Stages in order.
    pub stages: Vec<StageReport>,
    /// Total likelihood + gradient evaluations.
    pub evaluations: usize,
    /// Wall time (s).
    pub seconds: f64,
    /// Largest jitter any evaluation needed (standardised units).
    pub max_jitter: f64,
}

pub(crate) struct HyperFit {
    pub hyper: Hyperparameters,
    /// Log marginal likelihood of the final subset, standardised outputs.
    pub lml_std: f64,
    /// Curvature of the per-point cost `-log p / n` at the result (row-major `p x p`, log
    /// coordinates of `theta`), as the last Newton stage left it; `None` if no stage had one.
    pub hessian: Option<Vec<f64>>,
    pub report: HyperReport,
}

/// Where a search starts.
#[derive(Debug, Clone, Copy)]
pub(crate) struct WarmStart<'a> {
    /// Hyperparameters (standardised units) replacing the default and random starts.
    pub hyper: &'a Hyperparameters,
    /// The per-point cost Hessian a previous fit ended with ([`HyperFit::hessian`]). With it
    /// the search is one Newton stage on the full subset from `hyper`.
    pub hessian: Option<&'a [f64]>,
}

struct RunOutcome {
    theta: Option<Vec<f64>>,
    report: StartReport,
    max_jitter: f64,
    error: Option<String>,
}

fn run_lbfgs(
    x: &Points,
    y: &[f64],
    theta0: &[f64],
    config: &GpConfig,
    max_iters: u64,
    par: Par,
) -> RunOutcome {
    let track = Mutex::new(Track::default());
    let problem = LmlProblem {
        x,
        y,
        noise_var_min: config.noise_var_min,
        jitter: config.jitter,
        par,
        track: &track,
    };
    let result = LBFGS::new(MoreThuenteLineSearch::new(), 7)
        .with_tolerance_grad(config.tol_grad)
        .and_then(|s| s.with_tolerance_cost(config.tol_cost))
        .and_then(|solver| {
            Executor::new(problem, solver)
                .configure(|s| s.param(theta0.to_vec()).max_iters(max_iters))
                .run()
        });
    let (iterations, status) = match &result {
        Ok(r) => (
            r.state().get_iter(),
            r.state().get_termination_status().to_string(),
        ),
        Err(e) => (0, format!("stopped: {e}")),
    };
    let t = track.into_inner().expect("not poisoned");
    let noise_min = config.noise_var_min;
    let (theta, lml, grad_norm) = match t.best {
        Some((th, l, g)) => (Some(th), Some(l), dot(&g, &g).sqrt()),
        None => (None, None, f64::NAN),
    };
    RunOutcome {
        report: StartReport {
            initial: Hyperparameters::from_theta(theta0, noise_min),
            result: Hyperparameters::from_theta(theta.as_deref().unwrap_or(theta0), noise_min),
            log_marginal_likelihood: lml,
            grad_norm,
            iterations,
            evaluations: t.evals,
            status,
        },
        theta,
        max_jitter: t.max_jitter,
        error: t.last_error,
    }
}

/// Hessian of $-\log p / n$ at `theta` by central differences of the analytic gradient
/// (step 1e-4 in log coordinates: truncation ~1e-8, rounding ~1e-12/1e-4), symmetrised.
/// `None` if an evaluation fails.
fn fd_hessian(x: &Points, y: &[f64], theta: &[f64], config: &GpConfig) -> Option<Vec<f64>> {
    let p = theta.len();
    let h = 1e-4;
    let n = y.len() as f64;
    let grads: Vec<Option<Vec<f64>>> = (0..2 * p)
        .into_par_iter()
        .map(|j| {
            let mut t = theta.to_vec();
            t[j / 2] += if j % 2 == 0 { h } else { -h };
            lml_and_grad(x, y, &t, config.noise_var_min, &config.jitter, Par::Seq)
                .ok()
                .map(|v| v.grad.iter().map(|g| -g / n).collect())
        })
        .collect();
    let mut hess = vec![0.0; p * p];
    for k in 0..p {
        let (gp, gm) = (grads[2 * k].as_ref()?, grads[2 * k + 1].as_ref()?);
        for i in 0..p {
            hess[i * p + k] = (gp[i] - gm[i]) / (2.0 * h);
        }
    }
    for i in 0..p {
        for k in 0..i {
            let a = 0.5 * (hess[i * p + k] + hess[k * p + i]);
            hess[i * p + k] = a;
            hess[k * p + i] = a;
        }
    }
    Some(hess)
}

/// Solves `H x = b` for a small symmetric `H` (row-major), shifting it by a multiple of the
/// identity until it is positive definite (Levenberg), so that `-x` is a descent direction.
fn solve_shifted(h: &[f64], b: &[f64]) -> Vec<f64> {
    let p = b.len();
    let scale = (0..p)
        .map(|i| h[i * p + i].abs())
        .fold(0.0, f64::max)
        .max(1e-12);
    let mut shift = 0.0;
    loop {
        let mut a: Vec<f64> = h.to_vec();
        for i in 0..p {
            a[i * p + i] += shift;
        }
        // Row-major symmetric = column-major symmetric.
        if super::posterior::cholesky_in_place(&mut a, p, Par::Seq) {
            let mut x = b.to_vec();
            super::posterior::solve_llt_in_place(&a, p, &mut x, Par::Seq);
            return x;
        }
        shift = if shift == 0.0 {
            1e-6 * scale
        } else {
            shift * 10.0
        };
    }
}

struct NewtonRun {
    outcome: RunOutcome,
    /// Whether it stopped on a convergence test (not on a failed line search or the limit).
    converged: bool,
}

/// Damped quasi-Newton polish: steps $-H^{-1} g$ with Armijo backtracking, $H$ started from
/// the screening subset's finite-difference Hessian and updated by BFGS. Each iteration costs
/// one evaluation when the full step is accepted, which is what makes the expensive last
/// stage cheap: the per-point curvature barely changes between nested subsets, so 2-4
/// evaluations usually suffice where L-BFGS, starting without curvature, needs 12-20.
fn newton_polish(
    x: &Points,
    y: &[f64],
    theta0: &[f64],
    hess0: &[f64],
    config: &GpConfig,
    par: Par,
) -> (NewtonRun, Vec<f64>) {
    let track = Mutex::new(Track::default());
    let problem = LmlProblem {
        x,
        y,
        noise_var_min: config.noise_var_min,
        jitter: config.jitter,
        par,
        track: &track,
    };
    let p = theta0.len();
    let mut h = hess0.to_vec();
    let mut theta = theta0.to_vec();
    let mut iterations = 0u64;
    let mut converged = false;
    let status;
    match problem.eval(&theta) {
        Err(e) => status = format!("newton: first evaluation failed: {e}"),
        Ok((mut c, mut g)) => loop {
            if dot(&g, &g).sqrt() < config.tol_grad {
                status = "newton: gradient below tolerance".to_string();
                converged = true;
                break;
            }
            if iterations >= config.max_iters_polish {
                status = "newton: iteration limit".to_string();
                break;
            }
            let step: Vec<f64> = solve_shifted(&h, &g).iter().map(|v| -v).collect();
            let decrement = -dot(&g, &step);
            if 0.5 * decrement < config.tol_cost {
                status = "newton: decrement below tolerance".to_string();
                converged = true;
                break;
            }
            let mut t = 1.0;
            let mut accepted = None;
            for _ in 0..8 {
                let trial: Vec<f64> = theta.iter().zip(&step).map(|(a, s)| a + t * s).collect();
                if let Ok((c2, g2)) = problem.eval(&trial)
                    && c2 <= c - 1e-4 * t * decrement
                {
                    accepted = Some((trial, c2, g2));
                    break;
                }
                t *= 0.5;
            }
            let Some((trial, c2, g2)) = accepted else {
                status = "newton: line search failed".to_string();
                break;
            };
            // BFGS update with s = step taken, v = change of gradient.
            let s_: Vec<f64> = trial.iter().zip(&theta).map(|(a, b)| a - b).collect();
            let v: Vec<f64> = g2.iter().zip(&g).map(|(a, b)| a - b).collect();
            let sv = dot(&s_, &v);
            let hs: Vec<f64> = (0..p)
                .map(|i| (0..p).map(|k| h[i * p + k] * s_[k]).sum())
                .collect();
            let shs = dot(&s_, &hs);
            if sv > 1e-12 * dot(&s_, &s_).sqrt() * dot(&v, &v).sqrt() && shs > 0.0 {
                for i in 0..p {
                    for k in 0..p {
                        h[i * p + k] += v[i] * v[k] / sv - hs[i] * hs[k] / shs;
                    }
                }
            }
            iterations += 1;
            let small = s_.iter().all(|d| d.abs() < 1e-6);
            theta = trial;
            c = c2;
            g = g2;
            if small {
                status = "newton: step below tolerance".to_string();
                converged = true;
                break;
            }
        },
    }
    let t = track.into_inner().expect("not poisoned");
    let noise_min = config.noise_var_min;
    let (best, lml, grad_norm) = match t.best {
        Some((th, l, g)) => (Some(th), Some(l), dot(&g, &g).sqrt()),
        None => (None, None, f64::NAN),
    };
    let outcome = RunOutcome {
        report: StartReport {
            initial: Hyperparameters::from_theta(theta0, noise_min),
            result: Hyperparameters::from_theta(best.as_deref().unwrap_or(theta0), noise_min),
            log_marginal_likelihood: lml,
            grad_norm,
            iterations,
            evaluations: t.evals,
            status,
        },
        theta: best,
        max_jitter: t.max_jitter,
        error: t.last_error,
    };
    (NewtonRun { outcome, converged }, h)
}

/// Default and random initial points (standardised units): unit length scales, unit signal,
/// noise 0.3; restarts log-uniform in length scale [0.3, 5], signal [0.5, 2], noise
/// [0.03, 0.7].
fn starting_points(d: usize, restarts: usize, seed: u64, noise_var_min: f64) -> Vec<Vec<f64>> {
    let mut out = vec![
        Hyperparameters {
            length_scales: vec![1.0; d],
            signal_std: 1.0,
            noise_std: 0.3,
        }
        .to_theta(noise_var_min),
    ];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut log_uniform = |lo: f64, hi: f64| (rng.random_range(lo.ln()..hi.ln())).exp();
    for _ in 0..restarts {
        let h = Hyperparameters {
            length_scales: (0..d).map(|_| log_uniform(0.3, 5.0)).collect(),
            signal_std: log_uniform(0.5, 2.0),
            noise_std: log_uniform(0.03, 0.7),
        };
        out.push(h.to_theta(noise_var_min));
    }
    out
}

/// Subset sizes of the stages for `n_h` hyperparameter points.
pub(crate) fn stage_sizes(n_h: usize, screen_n: usize) -> Vec<usize> {
    let n_s = screen_n.min(n_h).max(1);
    let mut sizes = vec![n_s];
    if n_h > n_s {
        if n_h > 4 * n_s {
            sizes.push(((n_s as f64) * (n_h as f64)).sqrt().round() as usize);
        }
        sizes.push(n_h);
    }
    sizes
}

/// Fits one output's hyperparameters. `order` is the seeded permutation of the training
/// points; `warm` replaces the default and random starts.
///
/// Without a warm Hessian the search is staged: L-BFGS restarts on a screening subset, then
/// Newton on ever larger subsets from the best point, each stage starting from the curvature
/// the previous one measured. With a warm Hessian (a refit on grown data, as in the lap-by-lap
/// experiment) only the last stage runs: Newton on the full subset from the previous optimum
/// with the previous fit's final curvature. In log coordinates a change of standardisation
/// only shifts `theta`, so that curvature still applies; on the experiment's data it reaches
/// the same optimum (log marginal likelihood equal to 1e-5) in 4-9 evaluations of the full
/// subset where the staged search needs 7-23 plus the smaller stages. If Newton stalls, L-BFGS
/// takes over from its best point, as in the staged search.
pub(crate) fn fit(
    x: &Points,
    y: &[f64],
    order: &[usize],
    config: &GpConfig,
    warm: Option<WarmStart<'_>>,
    seed: u64,
    name: &str,
) -> Result<HyperFit, GpError> {
    let t0 = Instant::now();
    let n_h = x.n().min(config.max_hyper);
    let starts = match warm {
        Some(w) => vec![w.hyper.to_theta(config.noise_var_min)],
        None => starting_points(x.dim(), config.restarts, seed, config.noise_var_min),
    };
    let p = starts[0].len();
    let warm_hessian = warm
        .and_then(|w| w.hessian)
        .filter(|h| h.len() == p * p && h.iter().all(|v| v.is_finite()));
    let mut stages = Vec::new();
    let mut best: Option<(Vec<f64>, f64)> = None;
    let mut evaluations = 0;
    let mut max_jitter: f64 = 0.0;
    // Curvature of the per-point cost, from the screening subset (or the previous fit),
    // refined by BFGS updates.
    let mut hessian: Option<Vec<f64>> = None;
    let sizes = match warm_hessian {
        Some(h) => {
            hessian = Some(h.to_vec());
            best = Some((starts[0].clone(), f64::NAN));
            vec![n_h]
        }
        None => stage_sizes(n_h, config.screen_n),
    };
    let screen = warm_hessian.is_none();
    // Whether the last stage's Newton run converged: only then is its curvature handed on.
    let mut newton_converged = false;
    for (k, &m) in sizes.iter().enumerate() {
        let ts = Instant::now();
        let idx = &order[..m];
        let xk = x.subset(idx);
        let yk: Vec<f64> = idx.iter().map(|&i| y[i]).collect();
        let runs: Vec<RunOutcome> = if k == 0 && screen {
            // Restarts in parallel, one core each.
            let max_iters = config.max_iters_screen;
            starts
                .par_iter()
                .map(|t| run_lbfgs(&xk, &yk, t, config, max_iters, Par::Seq))
                .collect()
        } else {
            let from = best
                .as_ref()
                .map(|b| b.0.clone())
                .expect("stage 0 produced a best point");
            let par = Par::rayon(0);
            let newton = hessian
                .as_ref()
                .map(|h| newton_polish(&xk, &yk, &from, h, config, par));
            match newton {
                Some((run, h)) if run.converged => {
                    hessian = Some(h);
                    newton_converged = true;
                    vec![run.outcome]
                }
                // No usable curvature, or the Newton iteration stalled: L-BFGS from its best.
                other => {
                    newton_converged = false;
                    let start = other
                        .as_ref()
                        .and_then(|(r, _)| r.outcome.theta.clone())
                        .unwrap_or(from);
                    let mut runs: Vec<RunOutcome> =
                        other.map(|(r, _)| r.outcome).into_iter().collect();
                    runs.push(run_lbfgs(
                        &xk,
                        &yk,
                        &start,
                        config,
                        config.max_iters_polish,
                        par,
                    ));
                    runs
                }
            }
        };
        let mut stage_best: Option<(Vec<f64>, f64)> = None;
        let mut last_error = None;
        for r in &runs {
            evaluations += r.report.evaluations;
            max_jitter = max_jitter.max(r.max_jitter);
            if let (Some(t), Some(l)) = (&r.theta, r.report.log_marginal_likelihood) {
                if stage_best.as_ref().is_none_or(|b| l > b.1) {
                    stage_best = Some((t.clone(), l));
                }
            } else {
                last_error = r.error.clone().or(Some(r.report.status.clone()));
            }
        }
        stages.push(StageReport {
            n: m,
            seconds: ts.elapsed().as_secs_f64(),
            starts: runs.into_iter().map(|r| r.report).collect(),
        });
        // A fresh finite-difference Hessian at the end of every stage but the last: on the
        // larger subset it is cheap next to one evaluation of the next stage (1414 points:
        // ten gradients in 0.3 s against 0.8 s per evaluation at 4000) and closer to that
        // stage's curvature than the BFGS-updated one from the screening subset, which
        // left the 4000-point polish needing 7-8 evaluations.
        if k + 1 < sizes.len()
            && let Some(b) = &stage_best
        {
            // Keeps the previous curvature if a perturbed evaluation failed.
            if let Some(h) = fd_hessian(&xk, &yk, &b.0, config) {
                hessian = Some(h);
            }
            evaluations += 2 * b.0.len();
        }
        match stage_best {
            Some(b) => best = Some(b),
            None => {
                return Err(GpError::HyperparameterFit {
                    output: name.to_string(),
                    message: last_error.unwrap_or_else(|| "no evaluation succeeded".into()),
                });
            }
        }
    }
    let (theta, lml_std) = best.expect("at least one stage");
    let hessian = hessian.filter(|_| newton_converged);
    Ok(HyperFit {
        hyper: Hyperparameters::from_theta(&theta, config.noise_var_min),
        lml_std,
        hessian,
        report: HyperReport {
            n_hyper: n_h,
            stages,
            evaluations,
            seconds: t0.elapsed().as_secs_f64(),
            max_jitter,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(n: usize, seed: u64) -> (Points, Vec<f64>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let x = Points::new(
            (0..3)
                .map(|_| (0..n).map(|_| rng.random_range(-1.5..1.5)).collect())
                .collect(),
        );
        let y = (0..n)
            .map(|i| {
                (x.cols[0][i] * 1.3).sin()
                    + 0.5 * x.cols[1][i] * x.cols[2][i]
                    + 0.1 * rng.random_range(-1.0..1.0)
            })
            .collect();
        (x, y)
    }

    /// Direct dense computation with f64::exp, an explicit inverse and the full derivative
    /// matrices: the textbook formulas, independent of the tiled pass above.
    fn reference(x: &Points, y: &[f64], theta: &[f64], nmin: f64) -> (f64, Vec<f64>) {
        let n = x.n();
        let d = x.dim();
        let h = Hyperparameters::from_theta(theta, nmin);
        let (sf2, sn2) = (h.signal_var(), h.noise_var());
        let kf = |i: usize, j: usize| {
            let r2: f64 = (0..d)
                .map(|k| ((x.cols[k][i] - x.cols[k][j]) / h.length_scales[k]).powi(2))
                .sum();
            sf2 * (-0.5 * r2).exp()
        };
        use faer::linalg::solvers::{DenseSolveCore, Solve};
        let k = faer::Mat::<f64>::from_fn(n, n, |i, j| kf(i, j) + if i == j { sn2 } else { 0.0 });
        let llt = k.llt(faer::Side::Lower).unwrap();
        let yc = faer::Mat::<f64>::from_fn(n, 1, |i, _| y[i]);
        let alpha = llt.solve(&yc);
        let kinv = llt.inverse();
        let logdet: f64 = (0..n).map(|i| llt.L()[(i, i)].ln()).sum::<f64>() * 2.0;
        let lml = -0.5 * (0..n).map(|i| y[i] * alpha[(i, 0)]).sum::<f64>()
            - 0.5 * logdet
            - 0.5 * n as f64 * LN_2PI;
        let w =
            faer::Mat::<f64>::from_fn(n, n, |i, j| alpha[(i, 0)] * alpha[(j, 0)] - kinv[(i, j)]);
        let half_tr = |dk: &dyn Fn(usize, usize) -> f64| {
            let mut s = 0.0;
            for i in 0..n {
                for j in 0..n {
                    s += w[(i, j)] * dk(i, j);
                }
            }
            0.5 * s
        };
        let mut g = Vec::new();
        for k in 0..d {
            g.push(half_tr(&|i, j| {
                kf(i, j) * ((x.cols[k][i] - x.cols[k][j]) / h.length_scales[k]).powi(2)
            }));
        }
        g.push(half_tr(&|i, j| 2.0 * kf(i, j)));
        g.push(half_tr(&|i, j| {
            if i == j { 2.0 * (sn2 - nmin) } else { 0.0 }
        }));
        (lml, g)
    }

    #[test]
    fn lml_and_gradient_match_dense_reference_and_finite_differences() {
        let (x, y) = data(150, 2);
        let nmin = 1e-6;
        let theta = Hyperparameters {
            length_scales: vec![0.8, 1.4, 2.0],
            signal_std: 0.9,
            noise_std: 0.2,
        }
        .to_theta(nmin);
        let v = lml_and_grad(&x, &y, &theta, nmin, &JitterPolicy::default(), Par::Seq).unwrap();
        let (lml_ref, g_ref) = reference(&x, &y, &theta, nmin);
        // Same quantity by two routes; |lml| ~ 1e2, cond(K) ~ 1e3: 1e-9 relative is generous.
        assert!(
            (v.lml - lml_ref).abs() < 1e-9 * lml_ref.abs(),
            "{} vs {lml_ref}",
            v.lml
        );
        for (a, b) in v.grad.iter().zip(&g_ref) {
            assert!((a - b).abs() < 1e-8 * (1.0 + b.abs()), "grad {a} vs {b}");
        }
        // Central differences, h = 1e-5: truncation O(h^2 |f'''|) ~ 1e-8 and rounding
        // eps |f| / h ~ 1e-9 on |lml| ~ 1e2, so 1e-5 (relative to 1 + |g|) is safe.
        let h = 1e-5;
        for k in 0..theta.len() {
            let mut tp = theta.clone();
            tp[k] += h;
            let mut tm = theta.clone();
            tm[k] -= h;
            let fp = lml_and_grad(&x, &y, &tp, nmin, &JitterPolicy::default(), Par::Seq)
                .unwrap()
                .lml;
            let fm = lml_and_grad(&x, &y, &tm, nmin, &JitterPolicy::default(), Par::Seq)
                .unwrap()
                .lml;
            let fd = (fp - fm) / (2.0 * h);
            assert!(
                (fd - v.grad[k]).abs() < 1e-5 * (1.0 + fd.abs()),
                "theta[{k}]: fd {fd} vs {}",
                v.grad[k]
            );
        }
    }

    #[test]
    fn search_improves_on_every_start_and_stages_nest() {
        let (x, y) = data(300, 4);
        let config = GpConfig {
            screen_n: 50,
            max_hyper: 300,
            restarts: 2,
            ..GpConfig::default()
        };
        let order: Vec<usize> = (0..300).collect();
        let fit = fit(&x, &y, &order, &config, None, 1, "y").unwrap();
        let sizes: Vec<usize> = fit.report.stages.iter().map(|s| s.n).collect();
        assert_eq!(sizes, vec![50, 122, 300]);
        assert_eq!(fit.report.stages[0].starts.len(), 3);
        // The optimum must beat the default start evaluated on the same final subset.
        let start = starting_points(3, 0, 0, config.noise_var_min).remove(0);
        let at_start = lml_and_grad(
            &x,
            &y,
            &start,
            config.noise_var_min,
            &JitterPolicy::default(),
            Par::Seq,
        )
        .unwrap();
        assert!(
            fit.lml_std > at_start.lml,
            "{} <= {}",
            fit.lml_std,
            at_start.lml
        );
        // And be a stationary point: per-point gradient norm at the tolerance scale.
        let last = &fit.report.stages.last().unwrap().starts[0];
        assert!(last.grad_norm < 1e-3, "{last:?}");
        // Noise recovered: the data have uniform noise of std 0.1/sqrt(3) ~ 0.058 on outputs
        // of std ~0.8 (standardisation is the caller's job here, so units are the data's).
        assert!(
            fit.hyper.noise_std > 0.03 && fit.hyper.noise_std < 0.09,
            "{:?}",
            fit.hyper
        );
    }
}
