//! A trust-region Sl1QP solver for sparse, stage-structured NLPs
//! `min f(w)  s.t.  c_E(w) = 0,  c_I(w) <= 0,  lower <= w <= upper`.
//!
//! ## Method
//! Each iteration solves the convex elastic QP (Fletcher's Sl1QP)
//!
//! ```text
//! min_{d,p,q,t}  g^T d + 1/2 d^T H d + rho (1^T p + 1^T q + 1^T t)
//! s.t.  c_E + J_E d = p - q,   c_I + J_I d <= t,   p, q, t >= 0,
//!       max(lower - w, -Delta) <= d <= min(upper - w, Delta)
//! ```
//!
//! with Clarabel (sparse interior point, CSC input; the problem's Hessian and Jacobians are
//! never dense). The slacks make the QP feasible for every trust radius `Delta`, even from an
//! infeasible start. `H` is the exact Hessian of the Lagrangian `f + lambda^T c_E + mu^T c_I`
//! (num-dual, per stage), made positive definite block by block: each small symmetric block is
//! eigen-decomposed and its eigenvalues are raised to a floor ([`Convexification::Clip`]) or
//! replaced by their magnitude ([`Convexification::Mirror`]); a sum of positive semidefinite
//! blocks is positive semidefinite, so the QP is convex and its sparsity is that of the
//! problem. The step is judged by the l1 merit `phi = f + rho (|c_E|_1 + |max(c_I, 0)|_1)`:
//! `ratio = (phi(w) - phi(w + d)) / (m(0) - m(d))` with `m` the QP's model of `phi`; the step
//! is accepted for `ratio >= 0.05`, and `Delta` (an l_inf box in the scaled variables) shrinks
//! below `ratio = 0.25` and grows above 0.75. After a rejected step a second-order correction
//! (the same QP with the constraint values at the trial point) is tried once, against the
//! Maratos effect. `rho` never falls and rises to 1.5 times the largest QP multiplier, so it
//! ends above `|lambda|_inf`, where the l1 penalty is exact.
//!
//! ## Convergence test
//! At an accepted point with the QP's multipliers, the KKT residual: primal infeasibility
//! `max(|c_E|_inf, |max(c_I, 0)|_inf) <= tol_feasibility`, stationarity
//! `|grad f + J_E^T lambda + J_I^T mu + z_u - z_l|_inf <= tol_stationarity` with `z_u, z_l`
//! the QP's multipliers of the variable bounds, and complementarity
//! `max(|mu_i c_I,i|, z_u,i (u_i - w_i), z_l,i (w_i - l_i)) <= tol_complementarity`;
//! `mu, z >= 0` hold by construction. All in the problem's scaled units. The multipliers are
//! those of the last QP: at a step of length `|d|` they satisfy the NLP's stationarity up to
//! `O(|d|^2)` (Nocedal & Wright, Thm. 18.1), so a converged verdict is always certified at the
//! returned point with its own constraint values and derivatives.
//!
//! ## Guarantees
//! For a trust-region Sl1QP with a bounded, positive semidefinite `H` and a penalty that stays
//! bounded, every limit point of the iterates is a KKT point of the NLP or a stationary point of
//! the l1 infeasibility (Fletcher 1987, ch. 14; Nocedal & Wright 2006, sec. 18.5, Yuan 1995).
//! Convergence is locally fast (superlinear with the second-order correction) when the exact
//! Hessian blocks are positive definite near the solution; where the convexification alters a
//! block it becomes linear. Neither a global minimum nor feasibility of a nonconvex problem can
//! be promised: the result carries its status and its residuals, and the best point found.
//!
//! ## Requirements
//! The problem supplies values, sparse Jacobians (triplets) and Hessian blocks of the
//! Lagrangian on small index sets; variables should be scaled to O(1).
//!
//! ## Reference
//! R. Fletcher, *Practical Methods of Optimization*, 2nd ed., Wiley 1987 (Sl1QP);
//! J. Nocedal, S. Wright, *Numerical Optimization*, 2nd ed., Springer 2006, ch. 18;
//! R. Verschueren et al., "Sparsity preserving discretization and convexification", 2017
//! (block-wise Hessian regularisation in optimal control).

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::PlanError;

/// Objective and constraint values at one point.
#[derive(Debug, Clone)]
pub struct Values {
    /// Objective.
    pub f: f64,
    /// The objective split by stage (sums to `f`).
    pub f_stage: Vec<f64>,
    /// Equality constraints (want 0).
    pub c_eq: Vec<f64>,
    /// Inequality constraints (want <= 0).
    pub c_in: Vec<f64>,
}

/// First derivatives at one point.
#[derive(Debug, Clone, Default)]
pub struct Jacobians {
    /// Gradient of the objective.
    pub grad: Vec<f64>,
    /// `d c_E / d w` as `(row, column, value)` (repeats are summed).
    pub eq: Vec<(usize, usize, f64)>,
    /// `d c_I / d w` as triplets.
    pub ineq: Vec<(usize, usize, f64)>,
}

impl Jacobians {
    /// Empty, with room for the given numbers of triplets.
    pub fn with_capacity(eq: usize, ineq: usize) -> Self {
        Self {
            grad: Vec::new(),
            eq: Vec::with_capacity(eq),
            ineq: Vec::with_capacity(ineq),
        }
    }
}

/// A dense symmetric block of the Lagrangian Hessian on a few variables.
#[derive(Debug, Clone)]
pub struct HessianBlock {
    /// Variable indices of the block's rows and columns.
    pub vars: Vec<usize>,
    /// The block (symmetric).
    pub matrix: DMatrix<f64>,
    /// Known positive semidefinite (no eigen-decomposition needed).
    pub convex: bool,
}

/// A stage-structured NLP.
pub trait Nlp {
    /// Number of variables.
    fn n(&self) -> usize;
    /// Number of equality constraints.
    fn m_eq(&self) -> usize;
    /// Number of inequality constraints.
    fn m_in(&self) -> usize;
    /// Lower variable bounds.
    fn lower(&self) -> &[f64];
    /// Upper variable bounds.
    fn upper(&self) -> &[f64];
    /// Values only.
    fn values(&self, w: &[f64]) -> Values;
    /// Values and first derivatives.
    fn jacobians(&self, w: &[f64]) -> (Values, Jacobians);
    /// Hessian of the Lagrangian `f + lam^T c_E + mu^T c_I` as a sum of blocks.
    fn hessian_blocks(&self, w: &[f64], lam_eq: &[f64], mu_in: &[f64]) -> Vec<HessianBlock>;
    /// Number of stages (trust-region blocks); 1 for an unstructured problem.
    fn n_stages(&self) -> usize {
        1
    }
    /// Stage of variable `i`.
    fn var_stage(&self, _i: usize) -> usize {
        0
    }
    /// Stage of equality row `r`.
    fn eq_stage(&self, _r: usize) -> usize {
        0
    }
    /// Stage of inequality row `r`.
    fn in_stage(&self, _r: usize) -> usize {
        0
    }
}

/// How indefinite Hessian blocks are made positive definite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Convexification {
    /// Eigenvalues below the floor are raised to it (projection onto the PSD cone).
    Clip,
    /// Eigenvalues are replaced by their magnitude (at least the floor).
    Mirror,
}

/// Settings of the SQP solver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SqpSettings {
    /// Most iterations (QP solves that produce a trial step).
    pub max_iterations: usize,
    /// Primal infeasibility tolerance (scaled units).
    pub tol_feasibility: f64,
    /// Stationarity tolerance (objective units per scaled variable).
    pub tol_stationarity: f64,
    /// Complementarity tolerance.
    pub tol_complementarity: f64,
    /// Initial trust radius (scaled l_inf).
    pub trust_radius_init: f64,
    /// Largest trust radius.
    pub trust_radius_max: f64,
    /// The solve stalls when the trust radius falls below this.
    pub trust_radius_min: f64,
    /// Initial l1 penalty.
    pub penalty_init: f64,
    /// Smallest eigenvalue of a convexified Hessian block.
    pub eigenvalue_floor: f64,
    /// Block convexification.
    pub convexification: Convexification,
    /// One trust box per stage instead of one for all variables (experimental: on the
    /// stadium and the built-in circuit it stalls with small boxes where the classical
    /// single box converges, so it is off by default).
    #[serde(default)]
    pub stage_trust_regions: bool,
}

impl Default for SqpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 150,
            tol_feasibility: 1e-6,
            tol_stationarity: 1e-6,
            tol_complementarity: 1e-6,
            trust_radius_init: 1.0,
            trust_radius_max: 10.0,
            trust_radius_min: 1e-9,
            penalty_init: 1.0,
            eigenvalue_floor: 1e-8,
            convexification: Convexification::Clip,
            stage_trust_regions: false,
        }
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// The KKT residual is within the tolerances.
    Converged,
    /// The requested number of steps was taken (`--steps`); not converged.
    StepLimit,
    /// `max_iterations` reached.
    MaxIterations,
    /// The trust region collapsed without meeting the tolerances.
    Stalled,
    /// The QP solver failed repeatedly.
    QpFailed,
    /// No NLP was solved (curvature-optimal plans).
    NotSolved,
}

impl SolveStatus {
    /// Whether the solve converged.
    pub fn converged(self) -> bool {
        self == SolveStatus::Converged
    }
}

/// One line of the iteration log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IterationLog {
    /// Iteration (1-based).
    pub iteration: usize,
    /// Objective at the current point (after the step if accepted).
    pub objective: f64,
    /// Primal infeasibility at the current point.
    pub violation: f64,
    /// Stationarity residual (NaN before the first accepted step).
    #[serde(deserialize_with = "super::f64_or_nan")]
    pub stationarity: f64,
    /// Complementarity residual.
    #[serde(deserialize_with = "super::f64_or_nan")]
    pub complementarity: f64,
    /// Trust radius used for this step.
    pub trust_radius: f64,
    /// Penalty used for this step.
    pub penalty: f64,
    /// Actual over predicted merit reduction.
    #[serde(deserialize_with = "super::f64_or_nan")]
    pub ratio: f64,
    /// Step length (scaled l_inf).
    pub step: f64,
    /// Whether the step was taken.
    pub accepted: bool,
    /// Whether a second-order correction was used.
    pub soc: bool,
    /// Clarabel iterations in this iteration.
    pub qp_iterations: u32,
    /// Seconds in Clarabel in this iteration.
    pub qp_seconds: f64,
}

/// The outcome of a solve.
#[derive(Debug, Clone)]
pub struct SqpResult {
    /// The returned point (the last iterate, or the best one when not converged).
    pub w: Vec<f64>,
    /// Equality multipliers.
    pub lam_eq: Vec<f64>,
    /// Inequality multipliers.
    pub mu_in: Vec<f64>,
    /// How it ended.
    pub status: SolveStatus,
    /// Iterations taken.
    pub iterations: usize,
    /// Objective at `w`.
    pub objective: f64,
    /// Primal infeasibility at `w`.
    pub violation: f64,
    /// Stationarity residual at `w` (NaN when never evaluated).
    pub stationarity: f64,
    /// Complementarity residual at `w`.
    pub complementarity: f64,
    /// The iteration log.
    pub log: Vec<IterationLog>,
    /// Wall time (s).
    pub seconds: f64,
    /// Seconds in Clarabel.
    pub qp_seconds: f64,
}

/// Largest constraint violation.
pub fn violation(v: &Values) -> f64 {
    let e = v.c_eq.iter().fold(0.0f64, |m, c| m.max(c.abs()));
    v.c_in.iter().fold(e, |m, c| m.max(*c))
}

fn l1_infeasibility(c_eq: &[f64], c_in: &[f64]) -> f64 {
    c_eq.iter().map(|c| c.abs()).sum::<f64>() + c_in.iter().map(|c| c.max(0.0)).sum::<f64>()
}

/// Triplets times a vector, into `out` (length = rows).
fn spmv(t: &[(usize, usize, f64)], x: &[f64], out: &mut [f64]) {
    for &(r, c, v) in t {
        out[r] += v * x[c];
    }
}

/// Transposed triplets times a vector, added into `out` (length = columns).
fn spmv_t(t: &[(usize, usize, f64)], y: &[f64], out: &mut [f64]) {
    for &(r, c, v) in t {
        out[c] += v * y[r];
    }
}

/// The convexified Hessian as upper-triangle triplets.
fn convexify(blocks: &[HessianBlock], s: &SqpSettings) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    for b in blocks {
        let m = if b.convex {
            b.matrix.clone()
        } else {
            let sym = (&b.matrix + b.matrix.transpose()) * 0.5;
            if !sym.iter().all(|v| v.is_finite()) {
                // A non-finite block (should not happen inside the bounds): drop its
                // curvature, the trust region still bounds the step.
                DMatrix::from_diagonal_element(sym.nrows(), sym.ncols(), s.eigenvalue_floor)
            } else {
                let eig = sym.symmetric_eigen();
                let vals = eig.eigenvalues.map(|l| match s.convexification {
                    Convexification::Clip => l.max(s.eigenvalue_floor),
                    Convexification::Mirror => l.abs().max(s.eigenvalue_floor),
                });
                &eig.eigenvectors * DMatrix::from_diagonal(&vals) * eig.eigenvectors.transpose()
            }
        };
        for (a, &ra) in b.vars.iter().enumerate() {
            for (c, &rc) in b.vars.iter().enumerate() {
                if ra <= rc && m[(a, c)] != 0.0 {
                    out.push((ra, rc, m[(a, c)]));
                }
            }
        }
    }
    out
}

struct QpOut {
    d: Vec<f64>,
    lam_eq: Vec<f64>,
    mu_in: Vec<f64>,
    /// Multipliers of the variable bounds `[upper, lower]` per variable (0 where the trust
    /// region, not the bound, was the box row).
    z_box: Vec<[f64; 2]>,
    iterations: u32,
    seconds: f64,
}

/// Solves the elastic QP; `None` when Clarabel does not return a usable solution.
#[allow(clippy::too_many_arguments)]
fn solve_qp(
    n: usize,
    h: &[(usize, usize, f64)],
    jac: &Jacobians,
    c_eq: &[f64],
    c_in: &[f64],
    w: &[f64],
    lower: &[f64],
    upper: &[f64],
    radius: &[f64],
    rho: f64,
) -> Result<Option<QpOut>, PlanError> {
    let (me, mi) = (c_eq.len(), c_in.len());
    let nq = n + 2 * me + mi;
    let (op, oq, ot) = (n, n + me, n + 2 * me);
    let (mut pi, mut pj, mut pv) = (Vec::with_capacity(h.len()), Vec::new(), Vec::new());
    pj.reserve(h.len());
    pv.reserve(h.len());
    for &(r, c, v) in h {
        pi.push(r);
        pj.push(c);
        pv.push(v);
    }
    let p = CscMatrix::new_from_triplets(nq, nq, pi, pj, pv);
    let mut q = vec![rho; nq];
    q[..n].copy_from_slice(&jac.grad);

    let rows = me + mi + (2 * me + mi) + 2 * n;
    let cap = jac.eq.len() + jac.ineq.len() + 3 * me + 2 * mi + 2 * n;
    let (mut ai, mut aj, mut av) = (
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
    );
    let mut b = Vec::with_capacity(rows);
    for &(r, c, v) in &jac.eq {
        ai.push(r);
        aj.push(c);
        av.push(v);
    }
    for r in 0..me {
        ai.extend([r, r]);
        aj.extend([op + r, oq + r]);
        av.extend([-1.0, 1.0]);
        b.push(-c_eq[r]);
    }
    for &(r, c, v) in &jac.ineq {
        ai.push(me + r);
        aj.push(c);
        av.push(v);
    }
    for r in 0..mi {
        ai.push(me + r);
        aj.push(ot + r);
        av.push(-1.0);
        b.push(-c_in[r]);
    }
    let mut row = me + mi;
    for v in n..nq {
        ai.push(row);
        aj.push(v);
        av.push(-1.0);
        b.push(0.0);
        row += 1;
    }
    for i in 0..n {
        ai.push(row);
        aj.push(i);
        av.push(1.0);
        b.push((upper[i] - w[i]).min(radius[i]).max(0.0));
        row += 1;
        ai.push(row);
        aj.push(i);
        av.push(-1.0);
        b.push((w[i] - lower[i]).min(radius[i]).max(0.0));
        row += 1;
    }
    let a = CscMatrix::new_from_triplets(rows, nq, ai, aj, av);
    let cones = [ZeroConeT(me), NonnegativeConeT(rows - me)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .build()
        .map_err(|e| PlanError::Qp(format!("{e:?}")))?;
    // Non-finite data (a model evaluated outside its domain by a wild warm start) or a setup
    // the solver refuses is a failed QP, handled by shrinking the trust region, not an error
    // of the whole solve: the caller still gets its start point back, flagged.
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if !(finite(&p.nzval) && finite(&q) && finite(&a.nzval) && finite(&b)) {
        return Ok(None);
    }
    let Ok(mut solver) = DefaultSolver::new(&p, &q, &a, &b, &cones, settings) else {
        return Ok(None);
    };
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {}
        _ => return Ok(None),
    }
    if !sol.x.iter().all(|v| v.is_finite()) {
        return Ok(None);
    }
    let box0 = me + mi + (2 * me + mi);
    Ok(Some(QpOut {
        // A box row is the variable bound only where the bound is the tighter of the two;
        // a trust-region multiplier is no multiplier of the NLP, so it is dropped (and the
        // KKT residual then shows the gradient the trust region held back).
        z_box: (0..n)
            .map(|i| {
                let up = if upper[i] - w[i] <= radius[i] {
                    sol.z[box0 + 2 * i].max(0.0)
                } else {
                    0.0
                };
                let dn = if w[i] - lower[i] <= radius[i] {
                    sol.z[box0 + 2 * i + 1].max(0.0)
                } else {
                    0.0
                };
                [up, dn]
            })
            .collect(),
        d: sol.x[..n].to_vec(),
        lam_eq: sol.z[..me].to_vec(),
        mu_in: sol.z[me..me + mi].iter().map(|v| v.max(0.0)).collect(),
        iterations: sol.iterations,
        seconds: sol.solve_time,
    }))
}

/// KKT residuals `(stationarity, complementarity)` at `w` with multipliers `lam`, `mu` and
/// the box multipliers `z_box` (`[upper, lower]` per variable) of the QP.
///
/// Stationarity is `|grad f + J_E^T lam + J_I^T mu + z_up - z_lo|_inf`, complementarity
/// `max(|mu_i c_I,i|, z_up,i (upper_i - w_i), z_lo,i (w_i - lower_i))`. Using the QP's bound multipliers, not a distance-to-bound test, makes
/// the verdict independent of how close the interior-point QP steps land to a bound.
fn kkt(
    nlp: &impl Nlp,
    w: &[f64],
    vals: &Values,
    jac: &Jacobians,
    lam: &[f64],
    mu: &[f64],
    z_box: &[[f64; 2]],
) -> (f64, f64) {
    let n = nlp.n();
    let mut gl = jac.grad.clone();
    spmv_t(&jac.eq, lam, &mut gl);
    spmv_t(&jac.ineq, mu, &mut gl);
    let (lo, hi) = (nlp.lower(), nlp.upper());
    let mut stat = 0.0f64;
    let mut compl = vals
        .c_in
        .iter()
        .zip(mu)
        .fold(0.0f64, |m, (c, u)| m.max((c * u).abs()));
    for i in 0..n {
        let [zu, zl] = z_box.get(i).copied().unwrap_or([0.0; 2]);
        stat = stat.max((gl[i] + zu - zl).abs());
        compl = compl.max(zu * (hi[i] - w[i])).max(zl * (w[i] - lo[i]));
    }
    (stat, compl)
}

/// Per-stage split of the merit `f + rho (|c_E|_1 + |c_I^+|_1)`.
fn merit_by_stage(nlp: &impl Nlp, v: &Values, rho: f64) -> Vec<f64> {
    let mut m = v.f_stage.clone();
    for (r, c) in v.c_eq.iter().enumerate() {
        m[nlp.eq_stage(r)] += rho * c.abs();
    }
    for (r, c) in v.c_in.iter().enumerate() {
        m[nlp.in_stage(r)] += rho * c.max(0.0);
    }
    m
}

/// Per-stage split of the QP model's predicted merit reduction.
#[allow(clippy::too_many_arguments)]
fn predicted_by_stage(
    nlp: &impl Nlp,
    h: &[(usize, usize, f64)],
    jac: &Jacobians,
    v: &Values,
    r_eq: &[f64],
    r_in: &[f64],
    d: &[f64],
    rho: f64,
) -> Vec<f64> {
    let mut p = vec![0.0; nlp.n_stages()];
    for (i, (g, x)) in jac.grad.iter().zip(d).enumerate() {
        p[nlp.var_stage(i)] -= g * x;
    }
    for &(r, c, val) in h {
        let q = if r == c {
            val * d[r] * d[r]
        } else {
            2.0 * val * d[r] * d[c]
        };
        p[nlp.var_stage(r.min(c))] -= 0.5 * q;
    }
    for (r, (c0, c1)) in v.c_eq.iter().zip(r_eq).enumerate() {
        p[nlp.eq_stage(r)] += rho * (c0.abs() - c1.abs());
    }
    for (r, (c0, c1)) in v.c_in.iter().zip(r_in).enumerate() {
        p[nlp.in_stage(r)] += rho * (c0.max(0.0) - c1.max(0.0));
    }
    p
}

/// Runs the SQP from `w0`. `max_steps` (the `--steps` option) ends the solve after that many
/// *accepted* steps with [`SolveStatus::StepLimit`] and returns the last iterate (not the
/// best point seen); iterations whose trial step the trust region rejects do not count (they
/// only shrink the box), so `--steps 1` moves the plan unless the solve stalls or hits
/// `max_iterations` first. Counting iterations instead made
/// the paper's single GP update a no-op whenever the first trial was rejected, which it
/// often is after the compensation changes. `observer` sees every iteration.
///
/// By default the trust region is one l_inf box (the classical method). With
/// [`SqpSettings::stage_trust_regions`] it is a box per stage (`Delta_k` for all variables of
/// stage `k`), an experiment that stalled on the stadium and the built-in circuit: the
/// merit change and its prediction split exactly into per-stage parts, so a stage whose
/// model is poor (actual reduction short of its predicted share by more than its own
/// prediction plus the average) shrinks its box, and stages whose model is good grow theirs.
/// One sharp corner then no longer throttles the steps on the rest of the lap. When a step
/// fails globally with no stage to blame, all boxes shrink, as in the classical method.
pub fn solve(
    nlp: &impl Nlp,
    w0: &[f64],
    s: &SqpSettings,
    max_steps: Option<usize>,
    observer: &mut dyn FnMut(&IterationLog),
) -> Result<SqpResult, PlanError> {
    let start = Instant::now();
    let n = nlp.n();
    let global_tr = !s.stage_trust_regions;
    let ns = if global_tr { 1 } else { nlp.n_stages() };
    let var_stage = |i: usize| if global_tr { 0 } else { nlp.var_stage(i) };
    let m_eq = nlp.m_eq();
    let (lo, hi) = (nlp.lower().to_vec(), nlp.upper().to_vec());
    let mut w: Vec<f64> = w0
        .iter()
        .zip(lo.iter().zip(&hi))
        .map(|(v, (l, u))| v.clamp(*l, *u))
        .collect();
    let (mut vals, mut jac) = nlp.jacobians(&w);
    let mut lam = vec![0.0; m_eq];
    let mut mu = vec![0.0; nlp.m_in()];
    let mut z_box = vec![[0.0; 2]; n];
    let mut h = convexify(&nlp.hessian_blocks(&w, &lam, &mu), s);
    let mut delta = vec![s.trust_radius_init; ns];
    let mut rho = s.penalty_init;
    let mut log = Vec::new();
    let mut qp_total = 0.0;
    let mut qp_failures = 0;
    let mut stat = f64::NAN;
    let mut compl = f64::NAN;
    let mut status = SolveStatus::MaxIterations;
    let mut accepted_steps = 0usize;
    // Best point: lowest objective among nearly feasible points, else least infeasible.
    let accept_viol = 1e-4_f64.max(s.tol_feasibility);
    let mut best = (w.clone(), violation(&vals), vals.f);
    let better = |viol: f64, f: f64, b: &(Vec<f64>, f64, f64)| {
        if viol <= accept_viol {
            b.1 > accept_viol || f < b.2
        } else {
            viol < b.1
        }
    };
    let mut iterations = 0;
    let mut converged = false;
    while iterations < s.max_iterations && max_steps.is_none_or(|k| accepted_steps < k) {
        iterations += 1;
        let radius: Vec<f64> = (0..n).map(|i| delta[var_stage(i)]).collect();
        let delta_max = delta.iter().fold(0.0f64, |m, v| m.max(*v));
        let merit = vals.f + rho * l1_infeasibility(&vals.c_eq, &vals.c_in);
        let qp = solve_qp(
            n, &h, &jac, &vals.c_eq, &vals.c_in, &w, &lo, &hi, &radius, rho,
        )?;
        let Some(qp) = qp else {
            qp_failures += 1;
            for dk in delta.iter_mut() {
                *dk *= 0.25;
            }
            let entry = IterationLog {
                iteration: iterations,
                objective: vals.f,
                violation: violation(&vals),
                stationarity: stat,
                complementarity: compl,
                trust_radius: delta_max,
                penalty: rho,
                ratio: f64::NAN,
                step: 0.0,
                accepted: false,
                soc: false,
                qp_iterations: 0,
                qp_seconds: 0.0,
            };
            observer(&entry);
            log.push(entry);
            if qp_failures >= 3 {
                status = SolveStatus::QpFailed;
                break;
            }
            continue;
        };
        qp_failures = 0;
        let d_own = qp.d.clone();
        let d = &d_own[..];
        let step = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut step_k = vec![0.0f64; ns];
        for (i, v) in d.iter().enumerate() {
            let k = var_stage(i);
            step_k[k] = step_k[k].max(v.abs());
        }
        // Predicted reduction of the merit by the QP model, by stage.
        let mut r_eq = vals.c_eq.clone();
        spmv(&jac.eq, d, &mut r_eq);
        let mut r_in = vals.c_in.clone();
        spmv(&jac.ineq, d, &mut r_in);
        let pred_k = predicted_by_stage(nlp, &h, &jac, &vals, &r_eq, &r_in, d, rho);
        let pred: f64 = pred_k.iter().sum();
        let merit_k = merit_by_stage(nlp, &vals, rho);
        let trial: Vec<f64> = (0..n).map(|i| (w[i] + d[i]).clamp(lo[i], hi[i])).collect();
        let tv = nlp.values(&trial);
        let tmerit = tv.f + rho * l1_infeasibility(&tv.c_eq, &tv.c_in);
        let mut ratio = if pred > 0.0 {
            (merit - tmerit) / pred
        } else {
            f64::NAN
        };
        // 1e-12 relative: a predicted gain below round-off means the QP found no descent.
        let negligible = pred <= 1e-12 * (1.0 + merit.abs());
        // With a step budget (`--steps`), a step must also be acceptable to the filter made
        // of the current point (Fletcher & Leyffer; IPOPT's line search, whose single
        // iteration the paper's single-step update is): it lowers the largest violation or
        // the objective. The l1 merit alone accepted steps that spread the infeasibility
        // (its sum fell while its maximum tripled), and a budgeted solve returns such a step
        // as its answer.
        // Only budgeted solves pay for the extra violation pass.
        let viol_now = if max_steps.is_some() {
            violation(&vals)
        } else {
            0.0
        };
        let f_now = vals.f;
        let filter_ok = |v: &Values| {
            max_steps.is_none()
                || violation(v) <= (1.0 - 1e-5) * viol_now
                || v.f <= f_now - 1e-5 * viol_now
        };
        let mut accepted_point = None;
        let mut soc = false;
        let mut soc_qp: Option<QpOut> = None;
        if !negligible && ratio >= 0.05 && tmerit.is_finite() && filter_ok(&tv) {
            accepted_point = Some((trial.clone(), tv.clone()));
        } else if !negligible && tmerit.is_finite() {
            // Second-order correction (Nocedal & Wright sec. 18.5, Fletcher's SOC for
            // Sl1QP): the same QP with the constraint values shifted by the curvature error
            // of the trial point, `c(w) -> c(w + d) - J d`, against the Maratos effect (the
            // l1 merit rejecting good steps near a solution because the linearised constraints
            // miss their O(|d|^2) curvature). One extra QP, only after a rejection.
            let c_eq2: Vec<f64> = (0..m_eq)
                .map(|r| tv.c_eq[r] - (r_eq[r] - vals.c_eq[r]))
                .collect();
            let c_in2: Vec<f64> = (0..tv.c_in.len())
                .map(|r| tv.c_in[r] - (r_in[r] - vals.c_in[r]))
                .collect();
            if let Some(q2) = solve_qp(n, &h, &jac, &c_eq2, &c_in2, &w, &lo, &hi, &radius, rho)? {
                qp_total += q2.seconds;
                let trial2: Vec<f64> = (0..n)
                    .map(|i| (w[i] + q2.d[i]).clamp(lo[i], hi[i]))
                    .collect();
                let tv2 = nlp.values(&trial2);
                let tmerit2 = tv2.f + rho * l1_infeasibility(&tv2.c_eq, &tv2.c_in);
                let ratio2 = (merit - tmerit2) / pred;
                if tmerit2.is_finite() && ratio2 >= 0.05 && filter_ok(&tv2) {
                    soc = true;
                    ratio = ratio2;
                    accepted_point = Some((trial2, tv2));
                    soc_qp = Some(q2);
                }
            }
        }
        // Per-stage model quality of the step taken (or of the first trial if rejected).
        let ared_k: Vec<f64> = {
            let tvals = accepted_point.as_ref().map_or(&tv, |(_, v)| v);
            let after = merit_by_stage(nlp, tvals, rho);
            merit_k.iter().zip(&after).map(|(a, b)| a - b).collect()
        };
        qp_total += qp.seconds;
        let accepted = accepted_point.is_some();
        accepted_steps += usize::from(accepted);
        let qp = soc_qp.unwrap_or(qp);
        if let Some((wn, _)) = accepted_point {
            w = wn;
            let (v2, j2) = nlp.jacobians(&w);
            vals = v2;
            jac = j2;
            lam = qp.lam_eq.clone();
            mu = qp.mu_in.clone();
            z_box = qp.z_box.clone();
            let (st, co) = kkt(nlp, &w, &vals, &jac, &lam, &mu, &z_box);
            stat = st;
            compl = co;
            let viol = violation(&vals);
            if better(viol, vals.f, &best) {
                best = (w.clone(), viol, vals.f);
            }
            if viol <= s.tol_feasibility
                && stat <= s.tol_stationarity
                && compl <= s.tol_complementarity
            {
                converged = true;
            } else {
                h = convexify(&nlp.hessian_blocks(&w, &lam, &mu), s);
            }
        } else if negligible {
            // No model descent: check KKT here with the QP's multipliers.
            let (st, co) = kkt(nlp, &w, &vals, &jac, &qp.lam_eq, &qp.mu_in, &qp.z_box);
            stat = st;
            compl = co;
            lam = qp.lam_eq.clone();
            mu = qp.mu_in.clone();
            z_box = qp.z_box.clone();
            if violation(&vals) <= s.tol_feasibility
                && stat <= s.tol_stationarity
                && compl <= s.tol_complementarity
            {
                converged = true;
            } else {
                h = convexify(&nlp.hessian_blocks(&w, &lam, &mu), s);
            }
        }
        let entry = IterationLog {
            iteration: iterations,
            objective: vals.f,
            violation: violation(&vals),
            stationarity: stat,
            complementarity: compl,
            trust_radius: delta_max,
            penalty: rho,
            ratio,
            step,
            accepted,
            soc,
            qp_iterations: qp.iterations,
            qp_seconds: qp.seconds,
        };
        observer(&entry);
        log.push(entry);
        if converged {
            status = SolveStatus::Converged;
            break;
        }
        // Trust-region updates, stage by stage.
        if !negligible {
            let global_good = accepted && ratio > 0.75;
            let mut bad = vec![false; ns];
            let mut any_bad = false;
            if !global_good && !global_tr {
                // Blame the fewest stages that carry half of the model's optimism (the
                // positive part of predicted minus actual merit reduction), worst first.
                let mut err: Vec<(usize, f64)> = (0..ns)
                    .map(|k| (k, pred_k[k] - ared_k[k]))
                    .filter(|(_, e)| *e > 0.0)
                    .collect();
                err.sort_by(|a, b| b.1.total_cmp(&a.1));
                let total: f64 = err.iter().map(|(_, e)| e).sum();
                let mut acc = 0.0;
                for (k, e) in err {
                    if acc >= 0.5 * total {
                        break;
                    }
                    acc += e;
                    // The defect of stage k couples k and k + 1: blame the neighbours.
                    bad[k] = true;
                    bad[(k + 1) % ns] = true;
                    bad[(k + ns - 1) % ns] = true;
                    any_bad = true;
                }
            }
            let global_poor = !accepted || ratio < 0.25;
            for k in 0..ns {
                let limited = step_k[k] >= 0.9 * delta[k];
                if bad[k] && global_poor {
                    delta[k] = 0.5 * step_k[k].max(s.trust_radius_min).min(delta[k]);
                } else if bad[k] {
                    // Accepted with a fair ratio: hold the box of the stages at fault.
                } else if global_poor && !any_bad {
                    // No stage to blame: the classical rule. A rejected step shrinks the box
                    // below the step actually taken (else the same step would be retried);
                    // a poor accepted one halves the boxes that held it.
                    if !accepted {
                        delta[k] = 0.5 * step_k[k].min(delta[k]).max(s.trust_radius_min);
                    } else if limited {
                        delta[k] *= 0.5;
                    }
                } else if limited && accepted && ratio > 0.25 {
                    delta[k] = (2.0 * delta[k]).min(s.trust_radius_max);
                }
            }
            // No stage falls far behind the largest box: a stage frozen by a tiny box would
            // hold its KKT residual (and everything coupled to it) forever.
            let dmax = delta.iter().fold(0.0f64, |m, v| m.max(*v));
            for dk in delta.iter_mut() {
                *dk = dk.max(1e-3 * dmax);
            }
            if std::env::var("PITWALL_SQP_DEBUG").is_ok() {
                let nb = bad.iter().filter(|b| **b).count();
                let dmin = delta.iter().fold(f64::INFINITY, |m, v| m.min(*v));
                let nl = (0..ns).filter(|&k| step_k[k] >= 0.9 * delta[k]).count();
                eprintln!("   blamed {nb}, min radius {dmin:.2e}, limited {nl}, pred {pred:.3e}");
                let kw = (0..ns)
                    .max_by(|&a, &b| (pred_k[a] - ared_k[a]).total_cmp(&(pred_k[b] - ared_k[b])))
                    .unwrap();
                let mut gl = jac.grad.clone();
                spmv_t(&jac.eq, &qp.lam_eq, &mut gl);
                spmv_t(&jac.ineq, &qp.mu_in, &mut gl);
                let ig = (0..n)
                    .filter(|&i| {
                        !(w[i] - lo[i] <= 1e-7 && gl[i] > 0.0
                            || hi[i] - w[i] <= 1e-7 && gl[i] < 0.0)
                    })
                    .max_by(|&a, &b| gl[a].abs().total_cmp(&gl[b].abs()))
                    .unwrap();
                let kg = ig / 7;
                for (tag, k) in [("worst", kw), ("gradL", kg)] {
                    let z: Vec<String> = (0..7).map(|j| format!("{:.3}", w[7 * k + j])).collect();
                    let dz: Vec<String> = (0..7).map(|j| format!("{:.1e}", d[7 * k + j])).collect();
                    let g: Vec<String> = (0..7).map(|j| format!("{:.1e}", gl[7 * k + j])).collect();
                    let mus: Vec<String> = (0..4)
                        .map(|t| format!("{:.1e}", qp.mu_in.get(4 * k + t).copied().unwrap_or(0.0)))
                        .collect();
                    let cin: Vec<String> = (0..4)
                        .map(|t| {
                            format!("{:.1e}", vals.c_in.get(4 * k + t).copied().unwrap_or(0.0))
                        })
                        .collect();
                    eprintln!(
                        "     {tag} stage {k}: e {:.2e} pred_k {:.2e} delta {:.1e} w [{}] d [{}] gL [{}] mu [{}] cin [{}]",
                        pred_k[k] - ared_k[k],
                        pred_k[k],
                        delta[k],
                        z.join(","),
                        dz.join(","),
                        g.join(","),
                        mus.join(","),
                        cin.join(",")
                    );
                }
                for k in 0..ns {
                    let e = pred_k[k] - ared_k[k];
                    if bad[k] && e > 0.05 * pred {
                        let z: Vec<String> =
                            (0..7).map(|j| format!("{:.3}", w[7 * k + j])).collect();
                        let dz: Vec<String> =
                            (0..7).map(|j| format!("{:.1e}", d[7 * k + j])).collect();
                        eprintln!(
                            "     stage {k}: e {e:.2e} pred_k {:.2e} delta {:.1e} w [{}] d [{}]",
                            pred_k[k],
                            delta[k],
                            z.join(","),
                            dz.join(",")
                        );
                    }
                }
            }
        }
        let lam_max = qp
            .lam_eq
            .iter()
            .chain(&qp.mu_in)
            .fold(0.0f64, |m, v| m.max(v.abs()));
        rho = rho.max(1.5 * lam_max);
        if delta.iter().all(|&dk| dk < s.trust_radius_min) {
            status = SolveStatus::Stalled;
            break;
        }
    }
    if !converged
        && status == SolveStatus::MaxIterations
        && max_steps.is_some_and(|k| accepted_steps >= k)
    {
        status = SolveStatus::StepLimit;
    }
    // Not converged: return the best point seen (the last one unless an earlier was better).
    // Except after `--steps`: the caller asked for that many steps from its start, and the
    // best-point rule would hand back the start itself whenever the steps traded some
    // feasibility for objective (they decrease the merit, not each part of it), which made the
    // experiment's single GP update a no-op on every iteration after the first.
    let stepped = status == SolveStatus::StepLimit;
    if !converged && !stepped && better(best.1, best.2, &(w.clone(), violation(&vals), vals.f)) {
        w = best.0.clone();
        let (v2, j2) = nlp.jacobians(&w);
        vals = v2;
        jac = j2;
        let (st, co) = kkt(nlp, &w, &vals, &jac, &lam, &mu, &z_box);
        stat = st;
        compl = co;
    }
    Ok(SqpResult {
        violation: violation(&vals),
        objective: vals.f,
        w,
        lam_eq: lam,
        mu_in: mu,
        status,
        iterations,
        stationarity: stat,
        complementarity: compl,
        log,
        seconds: start.elapsed().as_secs_f64(),
        qp_seconds: qp_total,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// HS071-like toy: min (x0 - 1)^2 + (x1 - 2)^2  s.t.  x0^2 + x1^2 = 1, x0 - x1 <= 0.5,
    /// with a known solution on the unit circle toward (1, 2): (1, 2)/sqrt(5).
    struct Toy;
    impl Nlp for Toy {
        fn n(&self) -> usize {
            2
        }
        fn m_eq(&self) -> usize {
            1
        }
        fn m_in(&self) -> usize {
            1
        }
        fn lower(&self) -> &[f64] {
            &[-5.0, -5.0]
        }
        fn upper(&self) -> &[f64] {
            &[5.0, 5.0]
        }
        fn values(&self, w: &[f64]) -> Values {
            Values {
                f: (w[0] - 1.0).powi(2) + (w[1] - 2.0).powi(2),
                f_stage: vec![(w[0] - 1.0).powi(2) + (w[1] - 2.0).powi(2)],
                c_eq: vec![w[0] * w[0] + w[1] * w[1] - 1.0],
                c_in: vec![w[0] - w[1] - 0.5],
            }
        }
        fn jacobians(&self, w: &[f64]) -> (Values, Jacobians) {
            let j = Jacobians {
                grad: vec![2.0 * (w[0] - 1.0), 2.0 * (w[1] - 2.0)],
                eq: vec![(0, 0, 2.0 * w[0]), (0, 1, 2.0 * w[1])],
                ineq: vec![(0, 0, 1.0), (0, 1, -1.0)],
            };
            (self.values(w), j)
        }
        fn hessian_blocks(&self, _w: &[f64], lam: &[f64], _mu: &[f64]) -> Vec<HessianBlock> {
            let d = 2.0 + 2.0 * lam[0];
            vec![HessianBlock {
                vars: vec![0, 1],
                matrix: DMatrix::from_row_slice(2, 2, &[d, 0.0, 0.0, d]),
                convex: false,
            }]
        }
    }

    #[test]
    fn toy_problem_reaches_the_known_optimum() {
        let s5 = 5f64.sqrt();
        // The two KKT points: the minimum (1, 2)/sqrt(5) with lambda = sqrt(5) - 1 and the
        // inequality inactive, and the end of the feasible arc where x0 - x1 = 0.5 meets the
        // circle on the far side, x0 = (0.5 - sqrt(1.75))/2, a first-order KKT point
        // (lambda < 0, mu > 0) at which the Lagrangian's curvature is negative. An SQP with a
        // convexified Hessian converges to KKT points, not necessarily minima (module docs):
        // from (3, -4) the trust-region path ends there.
        let far = (0.5 - 1.75f64.sqrt()) / 2.0;
        for (start, min) in [
            ([3.0, -4.0], false),
            ([0.0, 0.0], true),
            ([-2.0, 1.0], true),
        ] {
            let r = solve(&Toy, &start, &SqpSettings::default(), None, &mut |_| {}).unwrap();
            assert_eq!(
                r.status,
                SolveStatus::Converged,
                "from {start:?}: {:?}",
                r.log
            );
            // 1e-5: stationarity tolerance 1e-6 with O(1) curvature.
            if min {
                assert!(
                    (r.w[0] - 1.0 / s5).abs() < 1e-5 && (r.w[1] - 2.0 / s5).abs() < 1e-5,
                    "from {start:?}: {:?}",
                    r.w
                );
                // lambda = sqrt(5) - 1 from grad f + lambda grad c = 0.
                assert!((r.lam_eq[0] - (s5 - 1.0)).abs() < 1e-4, "{:?}", r.lam_eq);
            } else {
                assert!(
                    (r.w[0] - far).abs() < 1e-5 && (r.w[1] - (far - 0.5)).abs() < 1e-5,
                    "from {start:?}: {:?}",
                    r.w
                );
                // grad f + lambda grad c + mu grad g = 0 at that point, solved by hand.
                let (x0, x1) = (far, far - 0.5);
                let lam = -(2.0 * (x0 - 1.0) + 2.0 * (x1 - 2.0)) / (2.0 * x0 + 2.0 * x1);
                let mu = -(2.0 * (x0 - 1.0) + lam * 2.0 * x0);
                assert!(mu > 0.0 && lam < 0.0);
                assert!((r.lam_eq[0] - lam).abs() < 1e-4, "{:?} vs {lam}", r.lam_eq);
                assert!((r.mu_in[0] - mu).abs() < 1e-4, "{:?} vs {mu}", r.mu_in);
            }
        }
    }

    #[test]
    fn active_inequality_and_step_limit() {
        // Shift the target so the inequality binds: min (x0 - 2)^2 + (x1 + 1)^2 on the circle
        // with x0 - x1 <= 0.5: the solution is the circle point with x0 - x1 = 0.5.
        struct Toy2;
        impl Nlp for Toy2 {
            fn n(&self) -> usize {
                2
            }
            fn m_eq(&self) -> usize {
                1
            }
            fn m_in(&self) -> usize {
                1
            }
            fn lower(&self) -> &[f64] {
                &[-5.0, -5.0]
            }
            fn upper(&self) -> &[f64] {
                &[5.0, 5.0]
            }
            fn values(&self, w: &[f64]) -> Values {
                Values {
                    f: (w[0] - 2.0).powi(2) + (w[1] + 1.0).powi(2),
                    f_stage: vec![(w[0] - 2.0).powi(2) + (w[1] + 1.0).powi(2)],
                    c_eq: vec![w[0] * w[0] + w[1] * w[1] - 1.0],
                    c_in: vec![w[0] - w[1] - 0.5],
                }
            }
            fn jacobians(&self, w: &[f64]) -> (Values, Jacobians) {
                let j = Jacobians {
                    grad: vec![2.0 * (w[0] - 2.0), 2.0 * (w[1] + 1.0)],
                    eq: vec![(0, 0, 2.0 * w[0]), (0, 1, 2.0 * w[1])],
                    ineq: vec![(0, 0, 1.0), (0, 1, -1.0)],
                };
                (self.values(w), j)
            }
            fn hessian_blocks(&self, _w: &[f64], lam: &[f64], _mu: &[f64]) -> Vec<HessianBlock> {
                let d = 2.0 + 2.0 * lam[0];
                vec![HessianBlock {
                    vars: vec![0, 1],
                    matrix: DMatrix::from_row_slice(2, 2, &[d, 0.0, 0.0, d]),
                    convex: false,
                }]
            }
        }
        let r = solve(
            &Toy2,
            &[0.0, 1.0],
            &SqpSettings::default(),
            None,
            &mut |_| {},
        )
        .unwrap();
        assert_eq!(r.status, SolveStatus::Converged, "{:?}", r.log);
        // x0 - x1 = 0.5 and x0^2 + x1^2 = 1: x0 = (0.5 + sqrt(1.75)) / 2.
        let x0 = (0.5 + 1.75f64.sqrt()) / 2.0;
        assert!(
            (r.w[0] - x0).abs() < 1e-5 && (r.w[1] - (x0 - 0.5)).abs() < 1e-5,
            "{:?}",
            r.w
        );
        assert!(r.mu_in[0] > 0.0);
        let r1 = solve(
            &Toy2,
            &[0.0, 1.0],
            &SqpSettings::default(),
            Some(1),
            &mut |_| {},
        )
        .unwrap();
        assert_eq!(r1.status, SolveStatus::StepLimit);
        assert_eq!(r1.iterations, 1);
    }

    /// `max_steps` counts accepted steps: min sqrt(1 + x^2) from x = 2 with a wide trust box.
    /// The full Newton step `-x (1 + x^2) = -10` lands at x = -8, where f is larger, so the
    /// first trial is rejected; the one step asked for must still be taken.
    #[test]
    fn a_rejected_trial_does_not_use_up_the_step_budget() {
        struct Hump;
        impl Nlp for Hump {
            fn n(&self) -> usize {
                1
            }
            fn m_eq(&self) -> usize {
                0
            }
            fn m_in(&self) -> usize {
                0
            }
            fn lower(&self) -> &[f64] {
                &[-20.0]
            }
            fn upper(&self) -> &[f64] {
                &[20.0]
            }
            fn values(&self, w: &[f64]) -> Values {
                let f = (1.0 + w[0] * w[0]).sqrt();
                Values {
                    f,
                    f_stage: vec![f],
                    c_eq: vec![],
                    c_in: vec![],
                }
            }
            fn jacobians(&self, w: &[f64]) -> (Values, Jacobians) {
                let j = Jacobians {
                    grad: vec![w[0] / (1.0 + w[0] * w[0]).sqrt()],
                    eq: vec![],
                    ineq: vec![],
                };
                (self.values(w), j)
            }
            fn hessian_blocks(&self, w: &[f64], _lam: &[f64], _mu: &[f64]) -> Vec<HessianBlock> {
                vec![HessianBlock {
                    vars: vec![0],
                    matrix: DMatrix::from_element(1, 1, (1.0 + w[0] * w[0]).powf(-1.5)),
                    convex: true,
                }]
            }
        }
        let settings = SqpSettings {
            trust_radius_init: 15.0,
            trust_radius_max: 15.0,
            ..SqpSettings::default()
        };
        let r = solve(&Hump, &[2.0], &settings, Some(1), &mut |_| {}).unwrap();
        let accepted = r.log.iter().filter(|l| l.accepted).count();
        assert!(
            !r.log[0].accepted,
            "the first trial overshoots: {:?}",
            r.log
        );
        assert_eq!(accepted, 1, "{:?}", r.log);
        assert!(r.iterations >= 2);
        assert_eq!(r.status, SolveStatus::StepLimit);
        // The step was taken and it descended.
        assert!(r.w[0].abs() < 2.0 && r.objective < 5f64.sqrt(), "{:?}", r.w);
    }
}
