//! The same QP in general sparse form (OSQP's `min 1/2 z'Pz + q'z s.t. l <= Az <= u`), and
//! Clarabel solving it: the independent cross-check of the structured solver, and the layout the
//! benchmark's instances use. Allocates; not for the control loop.
//!
//! Layout (that of `shared/bench/mpc/gen_qp.py`): `z = [x_0..x_N (6 each), u_0..u_{N-1} (2 each),
//! then, when the track bounds are soft, sigma_lo,1..N, sigma_hi,1..N]`; rows: `x_0 = x_init` (6),
//! the dynamics `x_{k+1} - A_k x_k - B_k u_k = D_k` (6 per step), the track bounds (one row per
//! stage when hard; when soft `e_y + sigma_lo >= w_r` and `e_y - sigma_hi <= w_l`), the input
//! boxes (2 per step), the steering steps `delta_k - delta_{k-1}` (one per step, only when
//! bounded) and, when soft, `sigma >= 0` (2 per stage).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};

use super::QpError;
use super::problem::{
    CostWeights, IDX_ACCEL, IDX_EY, IDX_STEER, InputVector, MpcQp, NU, NX, StateVector,
};

/// A QP in OSQP form. `p_upper` holds the upper triangle of `P`.
#[derive(Debug, Clone)]
pub struct SparseQp {
    /// Upper triangle of the Hessian, `n x n`.
    pub p_upper: CscMatrix<f64>,
    /// Linear cost, `n`.
    pub q: Vec<f64>,
    /// Constraint matrix, `m x n`.
    pub a: CscMatrix<f64>,
    /// Lower bounds, `m` (`-inf` when absent).
    pub l: Vec<f64>,
    /// Upper bounds, `m` (`+inf` when absent).
    pub u: Vec<f64>,
    /// Constant so that `1/2 z'Pz + q'z + objective_constant` is the true cost `J`.
    pub objective_constant: f64,
}

/// Column-compressed matrix from triplets (duplicates summed, explicit zeros kept).
fn csc_from_triplets(m: usize, n: usize, mut t: Vec<(usize, usize, f64)>) -> CscMatrix<f64> {
    t.sort_by_key(|e| (e.1, e.0));
    let mut colptr = vec![0usize; n + 1];
    let mut rowval = Vec::with_capacity(t.len());
    let mut nzval: Vec<f64> = Vec::with_capacity(t.len());
    let mut last: Option<(usize, usize)> = None;
    for (r, c, v) in t {
        if last == Some((r, c)) {
            *nzval.last_mut().expect("entry exists") += v;
            continue;
        }
        rowval.push(r);
        nzval.push(v);
        colptr[c + 1] += 1;
        last = Some((r, c));
    }
    for j in 0..n {
        colptr[j + 1] += colptr[j];
    }
    CscMatrix::new(m, n, colptr, rowval, nzval)
}

impl SparseQp {
    /// Builds the sparse form of `qp` (layout in the module docs).
    pub fn from_mpc(qp: &MpcQp) -> Self {
        let n_h = qp.horizon();
        let nxv = NX * (n_h + 1);
        let iu = |k: usize, j: usize| nxv + NU * k + j;
        let soft = qp.ey_softening();
        let nsig = if soft.is_some() { 2 * n_h } else { 0 };
        let isig_lo = |k: usize| nxv + NU * n_h + (k - 1);
        let isig_hi = |k: usize| nxv + NU * n_h + n_h + (k - 1);
        let n = nxv + NU * n_h + nsig;
        let w = qp.weights();
        // Cost.
        let mut pt = Vec::new();
        let mut q = vec![0.0; n];
        let mut c0 = 0.0;
        for k in 1..=n_h {
            let wx = qp.w_x(k);
            let xr = qp.x_ref(k);
            for i in 0..NX {
                pt.push((NX * k + i, NX * k + i, 2.0 * wx[i]));
                q[NX * k + i] = -2.0 * wx[i] * xr[i];
                c0 += wx[i] * xr[i] * xr[i];
            }
        }
        for k in 0..n_h {
            let diag = if k + 1 < n_h { 2.0 } else { 1.0 };
            pt.push((iu(k, IDX_STEER), iu(k, IDX_STEER), 2.0 * w.w_ddelta * diag));
            if k + 1 < n_h {
                pt.push((iu(k, IDX_STEER), iu(k + 1, IDX_STEER), -2.0 * w.w_ddelta));
            }
            let ur = qp.u_ref(k);
            for j in 0..NU {
                if w.w_u[j] != 0.0 {
                    pt.push((iu(k, j), iu(k, j), 2.0 * w.w_u[j]));
                }
                q[iu(k, j)] += -2.0 * w.w_u[j] * ur[j];
                c0 += w.w_u[j] * ur[j] * ur[j];
            }
        }
        let sp = qp.steer_prev_rad();
        q[iu(0, IDX_STEER)] += -2.0 * w.w_ddelta * sp;
        c0 += w.w_ddelta * sp * sp;
        if let Some(p) = soft {
            for k in 1..=n_h {
                for idx in [isig_lo(k), isig_hi(k)] {
                    if p.l2 != 0.0 {
                        pt.push((idx, idx, 2.0 * p.l2));
                    }
                    q[idx] = p.l1;
                }
            }
        }
        let p_upper = csc_from_triplets(n, n, pt);
        // Constraints.
        let mut at = Vec::new();
        let (mut l, mut u) = (Vec::new(), Vec::new());
        let x0 = qp.x_init();
        for i in 0..NX {
            at.push((i, i, 1.0));
            l.push(x0[i]);
            u.push(x0[i]);
        }
        for k in 0..n_h {
            let r0 = NX * (k + 1);
            let (a, b, d) = (qp.a(k), qp.b(k), qp.d(k));
            for i in 0..NX {
                at.push((r0 + i, NX * (k + 1) + i, 1.0));
                for j in 0..NX {
                    at.push((r0 + i, NX * k + j, -a[(i, j)]));
                }
                for j in 0..NU {
                    at.push((r0 + i, iu(k, j), -b[(i, j)]));
                }
                l.push(d[i]);
                u.push(d[i]);
            }
        }
        let mut row = nxv;
        for k in 1..=n_h {
            let (lo, hi) = qp.ey_bounds(k);
            if soft.is_some() {
                at.push((row, NX * k + IDX_EY, 1.0));
                at.push((row, isig_lo(k), 1.0));
                l.push(lo);
                u.push(f64::INFINITY);
                row += 1;
                at.push((row, NX * k + IDX_EY, 1.0));
                at.push((row, isig_hi(k), -1.0));
                l.push(f64::NEG_INFINITY);
                u.push(hi);
                row += 1;
            } else {
                at.push((row, NX * k + IDX_EY, 1.0));
                l.push(lo);
                u.push(hi);
                row += 1;
            }
        }
        for k in 0..n_h {
            let (lo, hi) = qp.input_bounds(k);
            for j in 0..NU {
                at.push((row, iu(k, j), 1.0));
                l.push(lo[j]);
                u.push(hi[j]);
                row += 1;
            }
        }
        let dmax = qp.steer_step_max_rad();
        if dmax.is_finite() {
            for k in 0..n_h {
                at.push((row, iu(k, IDX_STEER), 1.0));
                let prev = if k == 0 {
                    sp
                } else {
                    at.push((row, iu(k - 1, IDX_STEER), -1.0));
                    0.0
                };
                l.push(prev - dmax);
                u.push(prev + dmax);
                row += 1;
            }
        }
        if soft.is_some() {
            for k in 1..=n_h {
                for idx in [isig_lo(k), isig_hi(k)] {
                    at.push((row, idx, 1.0));
                    l.push(0.0);
                    u.push(f64::INFINITY);
                    row += 1;
                }
            }
        }
        let a = csc_from_triplets(row, n, at);
        Self {
            p_upper,
            q,
            a,
            l,
            u,
            objective_constant: c0,
        }
    }

    /// Number of variables.
    pub fn n(&self) -> usize {
        self.q.len()
    }

    /// `1/2 z'Pz + q'z + objective_constant`.
    pub fn objective(&self, z: &[f64]) -> f64 {
        let p = &self.p_upper;
        let mut f = self.objective_constant;
        for j in 0..p.n {
            f += self.q[j] * z[j];
            for idx in p.colptr[j]..p.colptr[j + 1] {
                let i = p.rowval[idx];
                let v = p.nzval[idx] * z[i] * z[j];
                f += if i == j { 0.5 * v } else { v };
            }
        }
        f
    }
}

/// Result of the Clarabel cross-check.
#[derive(Debug, Clone)]
pub struct ReferenceSolution {
    /// Clarabel's status.
    pub status: SolverStatus,
    /// Full primal vector in the [`SparseQp`] layout.
    pub z: Vec<f64>,
    /// States `x_0..x_N`.
    pub x: Vec<StateVector>,
    /// Inputs `u_0..u_{N-1}`.
    pub u: Vec<InputVector>,
    /// True cost `J`.
    pub cost: f64,
}

/// Solves `qp` with Clarabel (sparse, general) at tolerance `tol` (gap and feasibility).
pub fn solve_with_clarabel(qp: &MpcQp, tol: f64) -> Result<ReferenceSolution, QpError> {
    qp.validate()?;
    let sq = SparseQp::from_mpc(qp);
    let n = sq.n();
    // OSQP form -> Clarabel: equality rows in the zero cone, each finite side a row of
    // `A z + s = b, s >= 0`.
    let a = &sq.a;
    let m = a.m;
    let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); m];
    for j in 0..a.n {
        for idx in a.colptr[j]..a.colptr[j + 1] {
            rows[a.rowval[idx]].push((j, a.nzval[idx]));
        }
    }
    let mut t = Vec::new();
    let mut b = Vec::new();
    let mut r = 0;
    for (row, (&lo, &hi)) in rows.iter().zip(sq.l.iter().zip(&sq.u)) {
        if lo == hi {
            t.extend(row.iter().map(|&(j, v)| (r, j, v)));
            b.push(hi);
            r += 1;
        }
    }
    let n_eq = r;
    for (row, (&lo, &hi)) in rows.iter().zip(sq.l.iter().zip(&sq.u)) {
        if lo != hi {
            if hi.is_finite() {
                t.extend(row.iter().map(|&(j, v)| (r, j, v)));
                b.push(hi);
                r += 1;
            }
            if lo.is_finite() {
                t.extend(row.iter().map(|&(j, v)| (r, j, -v)));
                b.push(-lo);
                r += 1;
            }
        }
    }
    let ac = csc_from_triplets(r, n, t);
    let cones: Vec<SupportedConeT<f64>> = vec![ZeroConeT(n_eq), NonnegativeConeT(r - n_eq)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(tol)
        .tol_gap_rel(tol)
        .tol_feas(tol)
        .max_iter(200)
        .build()
        .expect("valid Clarabel settings");
    let mut solver = DefaultSolver::new(&sq.p_upper, &sq.q, &ac, &b, &cones, settings)
        .expect("consistent Clarabel dimensions");
    solver.solve();
    let z = solver.solution.x.clone();
    let n_h = qp.horizon();
    let nxv = NX * (n_h + 1);
    let x = (0..=n_h)
        .map(|k| StateVector::from_column_slice(&z[NX * k..NX * (k + 1)]))
        .collect();
    let u = (0..n_h)
        .map(|k| InputVector::new(z[nxv + NU * k + IDX_STEER], z[nxv + NU * k + IDX_ACCEL]))
        .collect();
    let cost = sq.objective(&z);
    Ok(ReferenceSolution {
        status: solver.solution.status,
        z,
        x,
        u,
        cost,
    })
}

/// Dense copy of a CSC matrix (row-major `m x n`), for comparisons on small problems.
pub fn to_dense(a: &CscMatrix<f64>) -> Vec<Vec<f64>> {
    let mut d = vec![vec![0.0; a.n]; a.m];
    for (j, w) in a.colptr.windows(2).enumerate() {
        for idx in w[0]..w[1] {
            d[a.rowval[idx]][j] += a.nzval[idx];
        }
    }
    d
}

/// Largest absolute difference between two sparse QPs of the same shape (P, q, A, l, u and the
/// objective constant, entry by entry as dense arrays; infinite bounds must match exactly).
/// Returns `None` when the shapes differ.
pub fn max_abs_difference(x: &SparseQp, y: &SparseQp) -> Option<f64> {
    if x.p_upper.n != y.p_upper.n || x.a.m != y.a.m || x.a.n != y.a.n {
        return None;
    }
    let mut diff: f64 = 0.0;
    let mut dense = |a: &CscMatrix<f64>, b: &CscMatrix<f64>| {
        for (ra, rb) in to_dense(a).iter().zip(to_dense(b).iter()) {
            for (va, vb) in ra.iter().zip(rb) {
                diff = diff.max((va - vb).abs());
            }
        }
    };
    dense(&x.p_upper, &y.p_upper);
    dense(&x.a, &y.a);
    let mut vec_diff = |a: &[f64], b: &[f64]| {
        for (va, vb) in a.iter().zip(b) {
            let d = if va == vb { 0.0 } else { (va - vb).abs() };
            diff = diff.max(if d.is_nan() { f64::INFINITY } else { d });
        }
    };
    vec_diff(&x.q, &y.q);
    vec_diff(&x.l, &y.l);
    vec_diff(&x.u, &y.u);
    vec_diff(&[x.objective_constant], &[y.objective_constant]);
    Some(diff)
}

/// Where each stored value of the constraint matrix of an OSQP-layout QP (hard track bounds, no
/// steering-step rows) goes in the stage data: `(stage, column, row)`, column < 6 for `A_k`,
/// 6..8 for `B_k` (values stored negated), `None` for the identity and bound rows.
#[derive(Debug, Clone)]
pub struct OsqpLayoutMap {
    horizon: usize,
    targets: Vec<Option<(usize, usize, usize)>>,
}

impl OsqpLayoutMap {
    /// Builds the map from the sparsity pattern of `a` (the layout of the module docs).
    pub fn new(a: &CscMatrix<f64>, horizon: usize) -> Result<Self, QpError> {
        let n_h = horizon;
        let nxv = NX * (n_h + 1);
        let bad = |fix: &'static str| QpError::InvalidParameter {
            field: "A (OSQP layout)",
            value: a.nnz() as f64,
            fix,
        };
        if a.n != nxv + NU * n_h || a.m < nxv {
            return Err(bad(
                "expected n = 6(N+1) + 2N columns and at least 6(N+1) rows",
            ));
        }
        let mut targets = Vec::with_capacity(a.nnz());
        for col in 0..a.n {
            for idx in a.colptr[col]..a.colptr[col + 1] {
                let row = a.rowval[idx];
                let t = if (NX..nxv).contains(&row) {
                    let k = row / NX - 1;
                    let i = row % NX;
                    if col == NX * (k + 1) + i {
                        None
                    } else if (NX * k..NX * (k + 1)).contains(&col) {
                        Some((k, col - NX * k, i))
                    } else if (nxv + NU * k..nxv + NU * (k + 1)).contains(&col) {
                        Some((k, NX + col - nxv - NU * k, i))
                    } else {
                        return Err(bad(
                            "a dynamics row has an entry outside its stage's blocks",
                        ));
                    }
                } else {
                    None
                };
                targets.push(t);
            }
        }
        Ok(Self { horizon, targets })
    }

    /// Writes `A_k, B_k` from the constraint values `values` (same pattern as at construction)
    /// and `x_init`, `D_k` from `l_eq` (the first `6(N+1)` lower bounds) into `qp`, in place.
    #[track_caller]
    pub fn update(&self, values: &[f64], l_eq: &[f64], qp: &mut MpcQp) {
        assert_eq!(
            values.len(),
            self.targets.len(),
            "constraint values of another pattern"
        );
        assert_eq!(qp.horizon(), self.horizon, "QP of another horizon");
        for (v, t) in values.iter().zip(&self.targets) {
            if let Some((k, col, row)) = *t {
                let d = qp.dynamics_mut(k);
                if col < NX {
                    d.a[(row, col)] = -v;
                } else {
                    d.b[(row, col - NX)] = -v;
                }
            }
        }
        let steer_prev = qp.steer_prev_rad();
        qp.set_initial(&StateVector::from_column_slice(&l_eq[..NX]), steer_prev);
        for k in 0..self.horizon {
            let d = qp.dynamics_mut(k);
            for i in 0..NX {
                d.d[i] = l_eq[NX * (k + 1) + i];
            }
        }
    }
}

/// Reads an OSQP-layout QP (hard track bounds, no steering-step rows; the layout of
/// `shared/bench/mpc/gen_qp.py`) into the stage form. Weights come from `P`'s diagonal, the
/// references from `q`, the previous steering angle from `q[steer_0]`.
pub fn mpc_from_osqp(sq: &SparseQp, horizon: usize) -> Result<MpcQp, QpError> {
    let n_h = horizon;
    let nxv = NX * (n_h + 1);
    let iu = |k: usize, j: usize| nxv + NU * k + j;
    let pd = to_dense(&sq.p_upper);
    let map = OsqpLayoutMap::new(&sq.a, n_h)?;
    if sq.a.m != nxv + n_h + NU * n_h {
        return Err(QpError::InvalidParameter {
            field: "A (OSQP layout)",
            value: sq.a.m as f64,
            fix: "expected 6(N+1) + N + 2N rows (x_init, dynamics, e_y, inputs)",
        });
    }
    let mut qp = MpcQp::new(n_h);
    let mut weights = CostWeights::default();
    for i in 0..NX {
        weights.w_x[i] = 0.5 * pd[NX + i][NX + i];
        weights.w_x_terminal[i] = 0.5 * pd[NX * n_h + i][NX * n_h + i];
    }
    weights.w_ddelta = if n_h >= 2 {
        -0.5 * pd[iu(0, IDX_STEER)][iu(1, IDX_STEER)]
    } else {
        0.5 * pd[iu(0, IDX_STEER)][iu(0, IDX_STEER)]
    };
    weights.w_u = [0.0; NU];
    qp.set_weights(weights);
    for k in 1..=n_h {
        let w = qp.w_x(k);
        let mut xr = StateVector::zeros();
        for i in 0..NX {
            if w[i] == 0.0 {
                return Err(QpError::InvalidParameter {
                    field: "P (state weight)",
                    value: 0.0,
                    fix: "every state needs a positive weight to recover its reference from q",
                });
            }
            xr[i] = -sq.q[NX * k + i] / (2.0 * w[i]);
        }
        qp.set_state_reference(k, &xr);
    }
    let steer_prev = -sq.q[iu(0, IDX_STEER)] / (2.0 * weights.w_ddelta);
    qp.set_initial(&StateVector::zeros(), steer_prev);
    map.update(&sq.a.nzval, &sq.l[..nxv], &mut qp);
    for k in 1..=n_h {
        let r = nxv + k - 1;
        qp.set_ey_bounds(k, sq.l[r], sq.u[r]);
    }
    for k in 0..n_h {
        let r = nxv + n_h + NU * k;
        qp.set_input_bounds(
            k,
            &InputVector::new(sq.l[r], sq.l[r + 1]),
            &InputVector::new(sq.u[r], sq.u[r + 1]),
        );
    }
    Ok(qp)
}
