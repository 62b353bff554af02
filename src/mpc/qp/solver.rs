//! The primal-dual interior-point solver (Mehrotra predictor-corrector) whose Newton systems
//! are solved by the Riccati recursion of [`super::riccati`].
//!
//! ## Formulation
//! The steering-rate term couples consecutive inputs; augmenting the state with the previous
//! steering angle, `xi_k = [x_k; delta_{k-1}]`, and taking the steering *change* as input,
//! `v_k = [delta_k - delta_{k-1}; a_x,k]`, makes every stage cost diagonal and every
//! inequality a simple bound on one variable:
//! ```text
//! xi_{k+1} = [[A_k, B_k e_1], [0, 1]] xi_k + [[B_k], [e_1']] v_k + [D_k; 0],  xi_0 = [x_init; delta_prev]
//! bounds:  e_y (soft or hard) and delta on xi_k, k = 1..N;  steering step and a_x on v_k.
//! ```
//! Each one-sided bound `s (z_i - b) (+ sigma) = t >= 0` has a multiplier `lambda >= 0`; a soft
//! side adds its slack `sigma >= 0`, eliminated from the Newton system by its 1x1 Schur
//! complement. Per iteration: one Riccati factorisation and two vector passes (affine predictor,
//! then the corrector with centring `sigma = (mu_aff / mu)^3`).
//!
//! ## Requirements
//! Positive curvature on the inputs (`w_ddelta > 0` or a steering-step bound, and an
//! acceleration bound or weight), which the racing MPC always has.
//!
//! ## Reference
//! Mehrotra, "On the implementation of a primal-dual interior point method", SIAM J. Optim.
//! 1992; Rao, Wright, Rawlings, "Application of interior-point methods to model predictive
//! control", JOTA 1998 (the Riccati-based Newton step); Frison, Diehl, "HPIPM", IFAC 2020.
//!
//! Cost: O(N) per iteration (about 1000 multiply-adds per stage); no allocation after
//! [`QpSolver::new`].

use std::time::Instant;

use super::problem::{IDX_ACCEL, IDX_EY, IDX_STEER, MpcQp, NX};
use super::riccati::{LqData, LqRhs, LqStep, M7, M72, Riccati, V2, V7};
use super::{QpError, QpSettings, QpSolution, QpStatus};

/// Index of the previous steering angle in the augmented state.
const XI_DELTA: usize = 6;
/// Index of the steering change in the augmented input.
const V_DSTEER: usize = 0;

/// Phase-I cost scale: the infeasibility check minimises `EPS_PHASE1 * J + sum sigma`. If the hard
/// problem is feasible with optimum `J*`, the phase-I slack sum is at most `EPS_PHASE1 * J*`,
/// i.e. below 1e-6 m for every `J* < 1e3` (racing-MPC costs are O(1..100)).
const EPS_PHASE1: f64 = 1e-9;

/// Maximum augmented-Lagrangian updates of the polish (each one Riccati vector pass; it
/// stops earlier once the equalities hold to 1e-14).
const POLISH_STEPS: usize = 10;

/// Active sets tried by the polish before it gives up (keeping the interior-point point).
const POLISH_ATTEMPTS: usize = 3;

/// Which variable a bound acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Var {
    /// Component of the augmented state `xi_k`.
    Xi(usize),
    /// Component of the augmented input `v_k`.
    V(usize),
}

/// One side of a bound with its slack, multiplier and (when soft) penalised slack variable.
#[derive(Debug, Clone, Copy)]
struct Side {
    stage: usize,
    var: Var,
    /// +1: lower bound (`z - b >= 0`); -1: upper bound (`b - z >= 0`).
    sign: f64,
    bound: f64,
    on: bool,
    soft: bool,
    /// Soft penalty `rho1 sigma + rho2 sigma^2`.
    rho1: f64,
    rho2: f64,
    // Iterate.
    t: f64,
    lam: f64,
    sig: f64,
    t2: f64,
    lam2: f64,
    // Residuals.
    r1: f64,
    r2: f64,
    rs: f64,
    // Newton elimination coefficients.
    s1: f64,
    s2: f64,
    dd: f64,
    w1: f64,
    w2: f64,
    a: f64,
    // Step.
    dt: f64,
    dlam: f64,
    dsig: f64,
    dt2: f64,
    dlam2: f64,
    // Mehrotra second-order terms dt_aff * dlam_aff.
    corr1: f64,
    corr2: f64,
    // Polish: role in the active set and multiplier estimate.
    act: Act,
    y: f64,
}

/// Role of a side in the polish.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Act {
    /// Inactive: dropped.
    Off,
    /// Active: an equality `z = b` (soft sides: with zero slack).
    Eq,
    /// Soft side with positive slack: `sigma = b - z` penalised, no constraint.
    SoftFree,
}

impl Side {
    fn new(stage: usize, var: Var, sign: f64) -> Self {
        Self {
            stage,
            var,
            sign,
            bound: 0.0,
            on: false,
            soft: false,
            rho1: 0.0,
            rho2: 0.0,
            t: 1.0,
            lam: 1.0,
            sig: 0.0,
            t2: 1.0,
            lam2: 1.0,
            r1: 0.0,
            r2: 0.0,
            rs: 0.0,
            s1: 0.0,
            s2: 0.0,
            dd: 1.0,
            w1: 0.0,
            w2: 0.0,
            a: 0.0,
            dt: 0.0,
            dlam: 0.0,
            dsig: 0.0,
            dt2: 0.0,
            dlam2: 0.0,
            corr1: 0.0,
            corr2: 0.0,
            act: Act::Off,
            y: 0.0,
        }
    }
}

/// How the problem is loaded: as given, or as the phase-I infeasibility check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Normal,
    PhaseOne,
}

/// Outcome of one interior-point run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RunEnd {
    Converged,
    MaxIter,
    Time,
    Numerical,
}

/// The structure-exploiting MPC QP solver: its workspace and the last solution.
///
/// ```
/// use pitwall::mpc::qp::{MpcQp, QpSettings, QpSolver, InputVector};
/// let n = 10;
/// let mut qp = MpcQp::new(n);
/// for k in 0..n {
///     let d = qp.dynamics_mut(k);
///     *d.a = nalgebra::Matrix6::identity();
///     d.b[(0, 1)] = 0.05; // vx integrates a_x
///     qp.set_input_bounds(k, &InputVector::new(-0.4, -8.0), &InputVector::new(0.4, 4.0));
/// }
/// let mut solver = QpSolver::new(n, QpSettings::default()).unwrap();
/// let sol = solver.solve(&qp).unwrap();
/// assert!(sol.status.is_solved());
/// ```
#[derive(Debug, Clone)]
pub struct QpSolver {
    horizon: usize,
    settings: QpSettings,
    // Stage data (copied from the problem at every solve).
    at: Vec<M7>,
    bt: Vec<M72>,
    ct: Vec<V7>,
    qd: Vec<V7>,
    ql: Vec<V7>,
    rd: Vec<V2>,
    rl: Vec<V2>,
    // Iterate.
    xi: Vec<V7>,
    v: Vec<V2>,
    nu: Vec<V7>,
    // Residuals.
    r_xi: Vec<V7>,
    r_v: Vec<V2>,
    r_e: Vec<V7>,
    c: Vec<V7>,
    // Newton system.
    qh: Vec<V7>,
    rh: Vec<V2>,
    g_xi: Vec<V7>,
    g_v: Vec<V2>,
    dxi: Vec<V7>,
    dv: Vec<V2>,
    dnu: Vec<V7>,
    sides: Vec<Side>,
    // Backup of the interior-point iterate while polishing.
    xi_bak: Vec<V7>,
    v_bak: Vec<V2>,
    nu_bak: Vec<V7>,
    sides_bak: Vec<Side>,
    riccati: Riccati,
    gscale: f64,
    solution: QpSolution,
}

impl QpSolver {
    /// Allocates the workspace for horizon `horizon`.
    pub fn new(horizon: usize, settings: QpSettings) -> Result<Self, QpError> {
        assert!(horizon >= 1, "MPC horizon must be at least 1");
        settings.validate()?;
        let n = horizon;
        let mut sides = Vec::with_capacity(8 * n);
        for k in 0..n {
            for var in [Var::V(V_DSTEER), Var::V(IDX_ACCEL)] {
                sides.push(Side::new(k, var, 1.0));
                sides.push(Side::new(k, var, -1.0));
            }
        }
        for k in 1..=n {
            for var in [Var::Xi(IDX_EY), Var::Xi(XI_DELTA)] {
                sides.push(Side::new(k, var, 1.0));
                sides.push(Side::new(k, var, -1.0));
            }
        }
        Ok(Self {
            horizon: n,
            settings,
            at: vec![M7::zeros(); n],
            bt: vec![M72::zeros(); n],
            ct: vec![V7::zeros(); n],
            qd: vec![V7::zeros(); n + 1],
            ql: vec![V7::zeros(); n + 1],
            rd: vec![V2::zeros(); n],
            rl: vec![V2::zeros(); n],
            xi: vec![V7::zeros(); n + 1],
            v: vec![V2::zeros(); n],
            nu: vec![V7::zeros(); n + 1],
            r_xi: vec![V7::zeros(); n + 1],
            r_v: vec![V2::zeros(); n],
            r_e: vec![V7::zeros(); n],
            c: vec![V7::zeros(); n],
            qh: vec![V7::zeros(); n + 1],
            rh: vec![V2::zeros(); n],
            g_xi: vec![V7::zeros(); n + 1],
            g_v: vec![V2::zeros(); n],
            dxi: vec![V7::zeros(); n + 1],
            dv: vec![V2::zeros(); n],
            dnu: vec![V7::zeros(); n + 1],
            xi_bak: vec![V7::zeros(); n + 1],
            v_bak: vec![V2::zeros(); n],
            nu_bak: vec![V7::zeros(); n + 1],
            sides_bak: sides.clone(),
            sides,
            riccati: Riccati::new(n),
            gscale: 1.0,
            solution: QpSolution::new(n),
        })
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The settings.
    pub fn settings(&self) -> &QpSettings {
        &self.settings
    }

    /// The last solution (also returned by [`QpSolver::solve`]).
    pub fn solution(&self) -> &QpSolution {
        &self.solution
    }

    /// Mutable access to the last solution, e.g. to shift it in place as a fallback.
    pub fn solution_mut(&mut self) -> &mut QpSolution {
        &mut self.solution
    }

    /// Solves `qp`. Bad data is an error; non-convergence is a status in the solution.
    ///
    /// # Panics
    /// If `qp`'s horizon differs from the solver's (a bug in the caller).
    #[track_caller]
    pub fn solve(&mut self, qp: &MpcQp) -> Result<&QpSolution, QpError> {
        assert_eq!(
            qp.horizon(),
            self.horizon,
            "QP horizon differs from the solver's"
        );
        qp.validate()?;
        let start = Instant::now();
        self.load(qp, Mode::Normal);
        let (end, iters) = self.run(start, true);
        let mut status = match end {
            RunEnd::Converged => QpStatus::Solved,
            RunEnd::MaxIter => QpStatus::MaxIterations,
            RunEnd::Time => QpStatus::TimeLimit,
            RunEnd::Numerical => QpStatus::NumericalError,
        };
        let polished = status == QpStatus::Solved && self.settings.polish && self.polish();
        let residuals = self.residuals();
        self.write_solution(qp);
        if matches!(status, QpStatus::MaxIterations | QpStatus::NumericalError)
            && self.settings.detect_infeasibility
            && self.has_hard_state_bound(qp)
        {
            // The trajectory reported stays the failed run's last iterate (written above).
            // Phase I shares the time budget: past it the status stays the failure's.
            self.load(qp, Mode::PhaseOne);
            let (end1, _) = self.run(start, true);
            if end1 == RunEnd::Converged
                && self.phase_one_violation() > self.settings.slack_active_tol_m
            {
                status = QpStatus::Infeasible;
            }
        }
        let sol = &mut self.solution;
        sol.status = status;
        sol.iterations = iters;
        sol.polished = polished;
        sol.residuals = residuals;
        sol.solve_time_s = start.elapsed().as_secs_f64();
        Ok(&self.solution)
    }

    fn has_hard_state_bound(&self, qp: &MpcQp) -> bool {
        let ey_hard = qp.ey_softening().is_none();
        self.sides
            .iter()
            .any(|s| s.on && matches!(s.var, Var::Xi(i) if i == XI_DELTA || ey_hard))
    }

    /// Copies the problem into the augmented stage form.
    fn load(&mut self, qp: &MpcQp, mode: Mode) {
        let n = self.horizon;
        let w = qp.weights();
        let scale = if mode == Mode::PhaseOne {
            EPS_PHASE1
        } else {
            1.0
        };
        let mut gscale: f64 = 0.0;
        for k in 0..n {
            let (a, b, d) = (qp.a(k), qp.b(k), qp.d(k));
            let at = &mut self.at[k];
            *at = M7::zeros();
            for i in 0..NX {
                for j in 0..NX {
                    at[(i, j)] = a[(i, j)];
                }
                at[(i, XI_DELTA)] = b[(i, IDX_STEER)];
            }
            at[(XI_DELTA, XI_DELTA)] = 1.0;
            let bt = &mut self.bt[k];
            for i in 0..NX {
                bt[(i, V_DSTEER)] = b[(i, IDX_STEER)];
                bt[(i, IDX_ACCEL)] = b[(i, IDX_ACCEL)];
            }
            bt[(XI_DELTA, V_DSTEER)] = 1.0;
            bt[(XI_DELTA, IDX_ACCEL)] = 0.0;
            let ct = &mut self.ct[k];
            for i in 0..NX {
                ct[i] = d[i];
            }
            ct[XI_DELTA] = 0.0;
            let ur = qp.u_ref(k);
            self.rd[k] = V2::new(2.0 * w.w_ddelta, 2.0 * w.w_u[IDX_ACCEL]) * scale;
            self.rl[k] = V2::new(0.0, -2.0 * w.w_u[IDX_ACCEL] * ur[IDX_ACCEL]) * scale;
            gscale = gscale.max(self.rl[k].amax());
        }
        for k in 1..=n {
            let wx = qp.w_x(k);
            let xr = qp.x_ref(k);
            let ur = qp.u_ref(k - 1);
            for i in 0..NX {
                self.qd[k][i] = 2.0 * wx[i] * scale;
                self.ql[k][i] = -2.0 * wx[i] * xr[i] * scale;
            }
            self.qd[k][XI_DELTA] = 2.0 * w.w_u[IDX_STEER] * scale;
            self.ql[k][XI_DELTA] = -2.0 * w.w_u[IDX_STEER] * ur[IDX_STEER] * scale;
            gscale = gscale.max(self.ql[k].amax());
        }
        let x0 = qp.x_init();
        for i in 0..NX {
            self.xi[0][i] = x0[i];
        }
        self.xi[0][XI_DELTA] = qp.steer_prev_rad();
        let soft = qp.ey_softening();
        let dmax = qp.steer_step_max_rad();
        for s in self.sides.iter_mut() {
            let k = s.stage;
            let upper = s.sign < 0.0;
            let bound = match s.var {
                Var::V(V_DSTEER) => {
                    if upper {
                        dmax
                    } else {
                        -dmax
                    }
                }
                Var::V(_) => {
                    let (lo, hi) = qp.input_bounds(k);
                    if upper { hi[IDX_ACCEL] } else { lo[IDX_ACCEL] }
                }
                Var::Xi(IDX_EY) => {
                    let (lo, hi) = qp.ey_bounds(k);
                    if upper { hi } else { lo }
                }
                Var::Xi(_) => {
                    let (lo, hi) = qp.input_bounds(k - 1);
                    if upper { hi[IDX_STEER] } else { lo[IDX_STEER] }
                }
            };
            s.bound = bound;
            s.on = bound.is_finite();
            s.soft = false;
            s.rho1 = 0.0;
            s.rho2 = 0.0;
            match (mode, s.var) {
                (Mode::PhaseOne, Var::Xi(_)) => {
                    s.soft = true;
                    s.rho1 = 1.0;
                }
                (Mode::Normal, Var::Xi(IDX_EY)) => {
                    if let Some(p) = soft {
                        s.soft = true;
                        s.rho1 = p.l1;
                        s.rho2 = p.l2;
                    }
                }
                _ => {}
            }
            if s.on && s.soft {
                gscale = gscale.max(s.rho1);
            }
        }
        self.gscale = 1.0 + gscale;
    }

    fn value(&self, k: usize, var: Var) -> f64 {
        match var {
            Var::Xi(i) => self.xi[k][i],
            Var::V(j) => self.v[k][j],
        }
    }

    /// Starting point: inputs at 0 (or inside their bounds), states simulated, slacks and
    /// multipliers at 1.
    fn initialise(&mut self) {
        let n = self.horizon;
        for k in 0..n {
            for j in 0..2 {
                // Sides of v_k[j] are sides[4k + 2j] (lower) and sides[4k + 2j + 1] (upper).
                let (sl, su) = (&self.sides[4 * k + 2 * j], &self.sides[4 * k + 2 * j + 1]);
                debug_assert!(sl.stage == k && sl.var == Var::V(j) && su.var == Var::V(j));
                let lo = if sl.on { sl.bound } else { f64::NEG_INFINITY };
                let hi = if su.on { su.bound } else { f64::INFINITY };
                self.v[k][j] = interior_point(lo, hi);
            }
        }
        for k in 0..n {
            self.xi[k + 1] = self.at[k] * self.xi[k] + self.bt[k] * self.v[k] + self.ct[k];
            self.nu[k + 1] = V7::zeros();
        }
        for i in 0..self.sides.len() {
            let s = self.sides[i];
            if !s.on {
                continue;
            }
            let z = self.value(s.stage, s.var);
            let side = &mut self.sides[i];
            side.sig = if s.soft { 1.0 } else { 0.0 };
            side.t = (s.sign * (z - s.bound) + side.sig).max(1.0);
            side.lam = 1.0;
            side.t2 = 1.0;
            side.lam2 = 1.0;
        }
    }

    /// Residuals of the KKT conditions; returns `(stationarity, primal infeasibility, mu)`.
    fn residuals(&mut self) -> (f64, f64, f64) {
        let n = self.horizon;
        let mut feas: f64 = 0.0;
        for k in 0..n {
            self.r_v[k] = self.rd[k].component_mul(&self.v[k]) + self.rl[k]
                - self.bt[k].transpose() * self.nu[k + 1];
            let re = self.xi[k + 1] - self.at[k] * self.xi[k] - self.bt[k] * self.v[k] - self.ct[k];
            feas = feas.max(re.amax());
            self.r_e[k] = re;
            self.c[k] = -re;
        }
        for k in 1..=n {
            let mut r = self.qd[k].component_mul(&self.xi[k]) + self.ql[k] + self.nu[k];
            if k < n {
                r -= self.at[k].transpose() * self.nu[k + 1];
            }
            self.r_xi[k] = r;
        }
        let mut comp = 0.0;
        let mut m = 0usize;
        let mut stat_sig: f64 = 0.0;
        for i in 0..self.sides.len() {
            let s = self.sides[i];
            if !s.on {
                continue;
            }
            let z = self.value(s.stage, s.var);
            let side = &mut self.sides[i];
            side.r1 = s.sign * (z - s.bound) + s.sig - s.t;
            comp += s.t * s.lam;
            m += 1;
            if s.soft {
                side.r2 = s.sig - s.t2;
                side.rs = 2.0 * s.rho2 * s.sig + s.rho1 - s.lam - s.lam2;
                comp += s.t2 * s.lam2;
                m += 1;
                stat_sig = stat_sig.max(side.rs.abs()).max(side.r2.abs());
                feas = feas.max(side.r2.abs());
            }
            feas = feas.max(side.r1.abs());
            match s.var {
                Var::Xi(j) => self.r_xi[s.stage][j] -= s.sign * s.lam,
                Var::V(j) => self.r_v[s.stage][j] -= s.sign * s.lam,
            }
        }
        let mut stat = stat_sig;
        for k in 0..n {
            stat = stat.max(self.r_v[k].amax()).max(self.r_xi[k + 1].amax());
        }
        let mu = if m > 0 { comp / m as f64 } else { 0.0 };
        (stat, feas, mu)
    }

    /// Interior-point iterations from the starting point. Returns how they ended and how many.
    fn run(&mut self, start: Instant, check_time: bool) -> (RunEnd, u32) {
        self.initialise();
        let st = self.settings.clone();
        let mut stalls = 0;
        for it in 0..st.max_iter {
            let (stat, feas, mu) = self.residuals();
            if !(stat.is_finite() && feas.is_finite() && mu.is_finite()) {
                return (RunEnd::Numerical, it);
            }
            if stat <= st.tol_stat_rel * self.gscale
                && feas <= st.tol_feas_abs
                && mu <= st.tol_gap_abs
            {
                return (RunEnd::Converged, it);
            }
            if check_time && start.elapsed().as_secs_f64() >= st.time_limit_s && it > 0 {
                return (RunEnd::Time, it);
            }
            self.newton_matrix();
            if self.factor().is_err() {
                return (RunEnd::Numerical, it);
            }
            // Predictor (affine scaling).
            self.newton_rhs(0.0, false);
            self.lq_solve();
            self.recover();
            let alpha_aff = self.max_step();
            let mu_aff = self.mu_after(alpha_aff);
            let sigma = if mu > 0.0 {
                (mu_aff / mu).clamp(0.0, 1.0).powi(3)
            } else {
                0.0
            };
            for s in self.sides.iter_mut().filter(|s| s.on) {
                s.corr1 = s.dt * s.dlam;
                s.corr2 = if s.soft { s.dt2 * s.dlam2 } else { 0.0 };
            }
            // Corrector.
            self.newton_rhs(sigma * mu, true);
            self.lq_solve();
            self.recover();
            let alpha = (st.step_fraction * self.max_step()).min(1.0);
            if alpha < 1e-10 {
                stalls += 1;
                if stalls >= 3 {
                    return (RunEnd::Numerical, it + 1);
                }
            } else {
                stalls = 0;
            }
            self.take_step(alpha);
            if check_time && start.elapsed().as_secs_f64() >= st.time_limit_s {
                return (RunEnd::Time, it + 1);
            }
        }
        let (stat, feas, mu) = self.residuals();
        if stat <= st.tol_stat_rel * self.gscale && feas <= st.tol_feas_abs && mu <= st.tol_gap_abs
        {
            return (RunEnd::Converged, st.max_iter);
        }
        (RunEnd::MaxIter, st.max_iter)
    }

    /// Barrier Hessian terms `Sigma = lambda / t` (soft sides: after eliminating sigma).
    fn newton_matrix(&mut self) {
        let n = self.horizon;
        for k in 0..n {
            self.rh[k] = self.rd[k];
        }
        for k in 1..=n {
            self.qh[k] = self.qd[k];
        }
        for s in self.sides.iter_mut().filter(|s| s.on) {
            s.s1 = s.lam / s.t;
            let h = if s.soft {
                s.s2 = s.lam2 / s.t2;
                s.dd = 2.0 * s.rho2 + s.s1 + s.s2;
                s.s1 - s.s1 * s.s1 / s.dd
            } else {
                s.s1
            };
            match s.var {
                Var::Xi(j) => self.qh[s.stage][j] += h,
                Var::V(j) => self.rh[s.stage][j] += h,
            }
        }
    }

    fn factor(&mut self) -> Result<(), super::riccati::NotPositiveDefinite> {
        let d = LqData {
            at: &self.at,
            bt: &self.bt,
            qh: &self.qh,
            rh: &self.rh,
        };
        self.riccati.factor(&d)
    }

    /// Gradient of the Newton LQ problem for the complementarity target `target_mu` (with
    /// Mehrotra's second-order term when `corrector`).
    fn newton_rhs(&mut self, target_mu: f64, corrector: bool) {
        let n = self.horizon;
        for k in 0..n {
            self.g_v[k] = self.r_v[k];
        }
        for k in 1..=n {
            self.g_xi[k] = self.r_xi[k];
        }
        for s in self.sides.iter_mut().filter(|s| s.on) {
            let mut rc1 = s.t * s.lam - target_mu;
            if corrector {
                rc1 += s.corr1;
            }
            s.w1 = s.s1 * s.r1 + rc1 / s.t;
            let wt = if s.soft {
                let mut rc2 = s.t2 * s.lam2 - target_mu;
                if corrector {
                    rc2 += s.corr2;
                }
                s.w2 = s.s2 * s.r2 + rc2 / s.t2;
                s.a = s.rs + s.w1 + s.w2;
                s.w1 - s.s1 * s.a / s.dd
            } else {
                s.w1
            };
            match s.var {
                Var::Xi(j) => self.g_xi[s.stage][j] += s.sign * wt,
                Var::V(j) => self.g_v[s.stage][j] += s.sign * wt,
            }
        }
    }

    fn lq_solve(&mut self) {
        let d = LqData {
            at: &self.at,
            bt: &self.bt,
            qh: &self.qh,
            rh: &self.rh,
        };
        let rhs = LqRhs {
            g_xi: &self.g_xi,
            g_v: &self.g_v,
            c: &self.c,
        };
        let mut out = LqStep {
            dxi: &mut self.dxi,
            dv: &mut self.dv,
            dnu: &mut self.dnu,
        };
        self.riccati.solve(&d, &rhs, &mut out);
    }

    /// Slack and multiplier steps from the primal step.
    fn recover(&mut self) {
        for s in self.sides.iter_mut().filter(|s| s.on) {
            let dz = match s.var {
                Var::Xi(j) => self.dxi[s.stage][j],
                Var::V(j) => self.dv[s.stage][j],
            };
            let dw = s.sign * dz;
            if s.soft {
                s.dsig = -(s.a + s.s1 * dw) / s.dd;
                s.dt = dw + s.dsig + s.r1;
                s.dlam = -s.s1 * (dw + s.dsig) - s.w1;
                s.dt2 = s.dsig + s.r2;
                s.dlam2 = -s.s2 * s.dsig - s.w2;
            } else {
                s.dt = dw + s.r1;
                s.dlam = -s.s1 * dw - s.w1;
            }
        }
    }

    /// Largest step keeping slacks and multipliers non-negative (capped at 1).
    fn max_step(&self) -> f64 {
        let mut alpha: f64 = 1.0;
        let mut lim = |x: f64, dx: f64| {
            if dx < 0.0 {
                alpha = alpha.min(-x / dx);
            }
        };
        for s in self.sides.iter().filter(|s| s.on) {
            lim(s.t, s.dt);
            lim(s.lam, s.dlam);
            if s.soft {
                lim(s.t2, s.dt2);
                lim(s.lam2, s.dlam2);
            }
        }
        alpha
    }

    fn mu_after(&self, alpha: f64) -> f64 {
        let mut comp = 0.0;
        let mut m = 0usize;
        for s in self.sides.iter().filter(|s| s.on) {
            comp += (s.t + alpha * s.dt) * (s.lam + alpha * s.dlam);
            m += 1;
            if s.soft {
                comp += (s.t2 + alpha * s.dt2) * (s.lam2 + alpha * s.dlam2);
                m += 1;
            }
        }
        if m > 0 { comp / m as f64 } else { 0.0 }
    }

    fn take_step(&mut self, alpha: f64) {
        let n = self.horizon;
        for k in 0..n {
            self.v[k] += self.dv[k] * alpha;
            self.xi[k + 1] += self.dxi[k + 1] * alpha;
            self.nu[k + 1] += self.dnu[k + 1] * alpha;
        }
        for s in self.sides.iter_mut().filter(|s| s.on) {
            s.t += alpha * s.dt;
            s.lam += alpha * s.dlam;
            if s.soft {
                s.sig += alpha * s.dsig;
                s.t2 += alpha * s.dt2;
                s.lam2 += alpha * s.dlam2;
            }
        }
    }

    /// Total slack of the phase-I solution, metres / radians.
    fn phase_one_violation(&self) -> f64 {
        self.sides
            .iter()
            .filter(|s| s.on && s.soft)
            .map(|s| s.sig.max(0.0))
            .sum()
    }

    /// Active-set polish: fixes the sides with `lambda > t` as equalities (soft sides with
    /// `sigma > lambda_2` as a free penalised slack), solves the resulting equality-constrained
    /// QP by an augmented Lagrangian whose inner problems are one Riccati solve each (the
    /// factorisation is shared), and accepts the result only if it is primal and dual feasible
    /// and stationary to the solver's tolerances. A rejected active set is corrected (violated
    /// sides added, wrong-sign ones dropped) and tried again, at most `POLISH_ATTEMPTS` times.
    /// Returns true when accepted; otherwise the interior-point iterate is restored.
    fn polish(&mut self) -> bool {
        let n = self.horizon;
        self.xi_bak.copy_from_slice(&self.xi);
        self.v_bak.copy_from_slice(&self.v);
        self.nu_bak.copy_from_slice(&self.nu);
        self.sides_bak.copy_from_slice(&self.sides);
        let mut hmax: f64 = 1.0;
        for k in 0..n {
            hmax = hmax.max(self.rd[k].amax()).max(self.qd[k + 1].amax());
        }
        // Penalty 1e2 x the largest curvature: each multiplier update shrinks the constraint
        // error by about 1e-2, so POLISH_STEPS updates reach round-off; a larger penalty
        // converges in fewer updates but its round-off (eps * rho) spoils the multipliers.
        let rho = 1e2 * hmax;
        for s in self.sides.iter_mut().filter(|s| s.on) {
            s.act = if s.lam > s.t {
                if s.soft && s.sig > s.lam2 {
                    Act::SoftFree
                } else {
                    Act::Eq
                }
            } else {
                Act::Off
            };
            s.y = s.lam;
        }
        let mut accepted = false;
        for _ in 0..POLISH_ATTEMPTS {
            if self.polish_solve(rho) && self.polish_verify() {
                accepted = true;
                break;
            }
            if !self.polish_adjust() {
                break;
            }
        }
        if !accepted {
            self.xi.copy_from_slice(&self.xi_bak);
            self.v.copy_from_slice(&self.v_bak);
            self.nu.copy_from_slice(&self.nu_bak);
            self.sides.copy_from_slice(&self.sides_bak);
        }
        accepted
    }

    /// Solves the equality-constrained QP of the current active set (from the current point).
    /// False if the factorisation fails.
    fn polish_solve(&mut self, rho: f64) -> bool {
        let n = self.horizon;
        for k in 0..n {
            self.rh[k] = self.rd[k];
            self.qh[k + 1] = self.qd[k + 1];
        }
        for s in self.sides.iter().filter(|s| s.on) {
            let h = match s.act {
                Act::Eq => rho,
                Act::SoftFree => 2.0 * s.rho2,
                Act::Off => 0.0,
            };
            match s.var {
                Var::Xi(j) => self.qh[s.stage][j] += h,
                Var::V(j) => self.rh[s.stage][j] += h,
            }
        }
        if self.factor().is_err() {
            return false;
        }
        for _ in 0..POLISH_STEPS {
            self.polish_gradient(rho);
            self.lq_solve();
            for k in 0..n {
                self.v[k] += self.dv[k];
                self.xi[k + 1] += self.dxi[k + 1];
                self.nu[k + 1] += self.dnu[k + 1];
            }
            let mut cmax: f64 = 0.0;
            for i in 0..self.sides.len() {
                let s = self.sides[i];
                if s.on && s.act == Act::Eq {
                    let c = s.sign * (self.value(s.stage, s.var) - s.bound);
                    self.sides[i].y -= rho * c;
                    cmax = cmax.max(c.abs());
                }
            }
            if cmax <= 1e-14 {
                break;
            }
        }
        true
    }

    /// Corrects the active set after a rejected polish: violated inactive sides become
    /// equalities, equalities with a wrong-sign multiplier are dropped (soft: freed), free soft
    /// slacks that turned negative become equalities. Returns whether anything changed.
    fn polish_adjust(&mut self) -> bool {
        let tol_dual = self.settings.tol_stat_rel * self.gscale;
        let tol_feas = self.settings.tol_feas_abs;
        let mut changed = false;
        for i in 0..self.sides.len() {
            let s = self.sides[i];
            if !s.on {
                continue;
            }
            let w = s.sign * (self.value(s.stage, s.var) - s.bound);
            let (act, y) = match s.act {
                Act::Off if w < -tol_feas => (Act::Eq, 0.0),
                Act::Eq if s.y < -tol_dual => (Act::Off, 0.0),
                Act::Eq if s.soft && s.y > s.rho1 + tol_dual => (Act::SoftFree, s.y),
                Act::SoftFree if -w < -tol_feas => (Act::Eq, s.rho1),
                other => (other, s.y),
            };
            changed |= act != s.act;
            self.sides[i].act = act;
            self.sides[i].y = y;
        }
        changed
    }

    /// Gradient of the polish's augmented Lagrangian at the current point, dynamics multipliers
    /// included, and the dynamics residual (the right-hand side of one Riccati solve).
    fn polish_gradient(&mut self, rho: f64) {
        let n = self.horizon;
        for k in 0..n {
            self.g_v[k] = self.rd[k].component_mul(&self.v[k]) + self.rl[k]
                - self.bt[k].transpose() * self.nu[k + 1];
            self.c[k] =
                -(self.xi[k + 1] - self.at[k] * self.xi[k] - self.bt[k] * self.v[k] - self.ct[k]);
        }
        for k in 1..=n {
            let mut g = self.qd[k].component_mul(&self.xi[k]) + self.ql[k] + self.nu[k];
            if k < n {
                g -= self.at[k].transpose() * self.nu[k + 1];
            }
            self.g_xi[k] = g;
        }
        for i in 0..self.sides.len() {
            let s = self.sides[i];
            if !s.on {
                continue;
            }
            let e = self.value(s.stage, s.var) - s.bound;
            let g = match s.act {
                Act::Eq => -s.sign * s.y + rho * e,
                // sigma = -sign * e, cost rho1 sigma + rho2 sigma^2.
                Act::SoftFree => -s.sign * s.rho1 + 2.0 * s.rho2 * e,
                Act::Off => 0.0,
            };
            match s.var {
                Var::Xi(j) => self.g_xi[s.stage][j] += g,
                Var::V(j) => self.g_v[s.stage][j] += g,
            }
        }
    }

    /// Writes the polished point's slacks and multipliers into the sides and checks the KKT
    /// conditions (signs, feasibility, stationarity) to the solver's tolerances.
    fn polish_verify(&mut self) -> bool {
        let tol_dual = self.settings.tol_stat_rel * self.gscale;
        let tol_feas = self.settings.tol_feas_abs;
        for i in 0..self.sides.len() {
            let s = self.sides[i];
            if !s.on {
                continue;
            }
            let w = s.sign * (self.value(s.stage, s.var) - s.bound);
            let side = &mut self.sides[i];
            match s.act {
                Act::Off => {
                    side.t = w;
                    side.lam = 0.0;
                    side.sig = 0.0;
                    side.t2 = 0.0;
                    side.lam2 = s.rho1;
                }
                Act::Eq => {
                    side.t = w;
                    side.lam = s.y;
                    side.sig = 0.0;
                    side.t2 = 0.0;
                    side.lam2 = s.rho1 - s.y;
                }
                Act::SoftFree => {
                    side.sig = -w;
                    side.t = 0.0;
                    side.lam = s.rho1 + 2.0 * s.rho2 * side.sig;
                    side.t2 = side.sig;
                    side.lam2 = 0.0;
                }
            }
            let sd = *side;
            let bad = sd.t < -tol_feas
                || sd.lam < -tol_dual
                || (s.soft && (sd.t2 < -tol_feas || sd.lam2 < -tol_dual));
            if bad {
                return false;
            }
            // An equality's residual is its constraint error; clamp the slack for the residuals.
            self.sides[i].t = sd.t.max(0.0);
        }
        let (stat, feas, _) = self.residuals();
        stat <= tol_dual && feas <= tol_feas
    }

    /// Writes the iterate into the solution in the problem's layout.
    fn write_solution(&mut self, qp: &MpcQp) {
        let n = self.horizon;
        let sol = &mut self.solution;
        for k in 0..=n {
            for i in 0..NX {
                sol.x[k][i] = self.xi[k][i];
            }
            sol.ey_slack_m[k] = (0.0, 0.0);
            sol.dual_ey[k] = 0.0;
        }
        for k in 0..n {
            sol.u[k][IDX_STEER] = self.xi[k + 1][XI_DELTA];
            sol.u[k][IDX_ACCEL] = self.v[k][IDX_ACCEL];
            for i in 0..NX {
                sol.dual_dynamics[k][i] = self.nu[k + 1][i];
            }
            sol.dual_u[k] = nalgebra::Vector2::zeros();
            sol.dual_steer_step[k] = 0.0;
        }
        let mut max_slack: f64 = 0.0;
        for s in self.sides.iter().filter(|s| s.on) {
            // OSQP sign convention: positive multiplier for an active upper bound.
            let y = -s.sign * s.lam;
            match s.var {
                Var::Xi(IDX_EY) => {
                    sol.dual_ey[s.stage] += y;
                    if s.soft {
                        let sig = s.sig.max(0.0);
                        if s.sign > 0.0 {
                            sol.ey_slack_m[s.stage].0 = sig;
                        } else {
                            sol.ey_slack_m[s.stage].1 = sig;
                        }
                        max_slack = max_slack.max(sig);
                    }
                }
                Var::Xi(_) => sol.dual_u[s.stage - 1][IDX_STEER] += y,
                Var::V(V_DSTEER) => sol.dual_steer_step[s.stage] += y,
                Var::V(_) => sol.dual_u[s.stage][IDX_ACCEL] += y,
            }
        }
        sol.max_ey_slack_m = max_slack;
        sol.slack_active = max_slack > self.settings.slack_active_tol_m;
        sol.cost = qp.cost(&sol.x, &sol.u, &sol.ey_slack_m);
    }
}

/// A starting value strictly inside `[lo, hi]` (either may be infinite): 0 when it is at least
/// a quarter of the box (at most 1) inside, else clamped to that margin.
fn interior_point(lo: f64, hi: f64) -> f64 {
    match (lo.is_finite(), hi.is_finite()) {
        (true, true) => {
            let m = (0.25 * (hi - lo)).min(1.0);
            0.0f64.clamp(lo + m, hi - m)
        }
        (true, false) => 0.0f64.max(lo + 1.0),
        (false, true) => 0.0f64.min(hi - 1.0),
        (false, false) => 0.0,
    }
}
