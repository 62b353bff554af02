//! Riccati recursion for the equality-constrained LQ problem that every interior-point
//! iteration solves (the Newton system in stage form).
//!
//! Given, for the augmented state `xi` (7) and input `v` (2), diagonal stage Hessians
//! `Qhat_k = diag(qh_k)`, `Rhat_k = diag(rh_k)`, gradients `g_xi,k`, `g_v,k`, dynamics
//! `dxi_{k+1} = At_k dxi_k + Bt_k dv_k + c_k` and `dxi_0 = 0`, it minimises
//! `sum_k 1/2 dxi'Qhat dxi + g_xi'dxi + 1/2 dv'Rhat dv + g_v'dv` and returns the step and the
//! dynamics multipliers `dnu_k = -(P_k dxi_k + p_k)`.
//!
//! Backward (factorisation, once per iteration):
//! `Rbar = Rhat + Bt'P Bt`, `Sbar = Bt'P At`, `K = -Rbar^{-1} Sbar`,
//! `P_k = Qhat + At'P At + Sbar'K`. Vector pass (twice per iteration, predictor and corrector):
//! `rho = P c + p`, `rbar = g_v + Bt'rho`, `kff = -Rbar^{-1} rbar`, `p_k = g_xi + At'rho + K'rbar`.
//! Cost: about 1000 multiply-adds per stage for the factorisation, 150 for a vector pass.
//!
//! Hand-written because no maintained crate solves stage-structured LQ problems (HPIPM is C);
//! the 7x7 blocks are nalgebra fixed-size matrices on the stack.

use nalgebra::{SMatrix, SVector};

/// Augmented state dimension: the six states plus the previous steering angle.
pub(crate) const NXA: usize = 7;
/// Input dimension: steering change and acceleration.
pub(crate) const NV: usize = 2;

pub(crate) type V7 = SVector<f64, NXA>;
pub(crate) type V2 = SVector<f64, NV>;
pub(crate) type M7 = SMatrix<f64, NXA, NXA>;
pub(crate) type M72 = SMatrix<f64, NXA, NV>;
pub(crate) type M27 = SMatrix<f64, NV, NXA>;

/// Regularisation added to `Rbar`'s diagonal: keeps the 2x2 Cholesky defined when an input has
/// neither weight nor bound; it enters only the Newton matrix, so the iterates still converge to
/// the exact optimum (1e-11 is below every input curvature of a racing MPC, >= 1e-3).
const REG_R: f64 = 1e-11;

/// Storage of the recursion, one entry per stage, allocated once.
#[derive(Debug, Clone)]
pub(crate) struct Riccati {
    /// `P_k`, k = 0..=N (entry 0 unused).
    p: Vec<M7>,
    /// `p_k`.
    pv: Vec<V7>,
    /// Gains `K_k`, k = 0..N-1.
    k: Vec<M27>,
    /// Feed-forward `kff_k`.
    kff: Vec<V2>,
    /// Cholesky factor of `Rbar_k` as `[l11, l21, l22]`.
    chol: Vec<[f64; 3]>,
}

/// The LQ data read by the recursion (borrowed from the solver's workspace).
pub(crate) struct LqData<'a> {
    /// `At_k`, k = 0..N-1.
    pub at: &'a [M7],
    /// `Bt_k`.
    pub bt: &'a [M72],
    /// Diagonal of `Qhat_k`, k = 0..=N (entry 0 unused).
    pub qh: &'a [V7],
    /// Diagonal of `Rhat_k`, k = 0..N-1.
    pub rh: &'a [V2],
}

/// The right-hand side of one vector pass.
pub(crate) struct LqRhs<'a> {
    /// `g_xi,k`, k = 0..=N (entry 0 unused).
    pub g_xi: &'a [V7],
    /// `g_v,k`.
    pub g_v: &'a [V2],
    /// `c_k` (minus the dynamics residual).
    pub c: &'a [V7],
}

/// The step returned by a vector pass.
pub(crate) struct LqStep<'a> {
    /// `dxi_k`, k = 0..=N (entry 0 is zero).
    pub dxi: &'a mut [V7],
    /// `dv_k`.
    pub dv: &'a mut [V2],
    /// `dnu_k`, k = 1..=N (entry 0 unused).
    pub dnu: &'a mut [V7],
}

/// The factorisation met a non-positive pivot (the Newton matrix is not positive definite on
/// the inputs of stage `stage`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct NotPositiveDefinite {
    #[allow(dead_code)]
    pub stage: usize,
}

impl Riccati {
    pub(crate) fn new(horizon: usize) -> Self {
        let n = horizon;
        Self {
            p: vec![M7::zeros(); n + 1],
            pv: vec![V7::zeros(); n + 1],
            k: vec![M27::zeros(); n],
            kff: vec![V2::zeros(); n],
            chol: vec![[1.0, 0.0, 1.0]; n],
        }
    }

    /// Backward factorisation: `P_k`, `K_k` and the Cholesky factors of `Rbar_k`.
    pub(crate) fn factor(&mut self, d: &LqData<'_>) -> Result<(), NotPositiveDefinite> {
        let n = self.k.len();
        self.p[n] = M7::from_diagonal(&d.qh[n]);
        for k in (0..n).rev() {
            let (p_lo, p_hi) = self.p.split_at_mut(k + 1);
            let p1 = &p_hi[0];
            let at = &d.at[k];
            let bt = &d.bt[k];
            let f = p1 * at; // P At (7x7)
            let g = p1 * bt; // P Bt (7x2)
            let mut rbar = bt.transpose() * g;
            rbar[(0, 0)] += d.rh[k][0] + REG_R;
            rbar[(1, 1)] += d.rh[k][1] + REG_R;
            let sbar = g.transpose() * at; // Bt'P At (2x7)
            // 2x2 Cholesky of Rbar.
            let a00 = rbar[(0, 0)];
            if a00.is_nan() || a00 <= 0.0 {
                return Err(NotPositiveDefinite { stage: k });
            }
            let l11 = a00.sqrt();
            let l21 = 0.5 * (rbar[(1, 0)] + rbar[(0, 1)]) / l11;
            let s22 = rbar[(1, 1)] - l21 * l21;
            if s22.is_nan() || s22 <= 0.0 {
                return Err(NotPositiveDefinite { stage: k });
            }
            let l22 = s22.sqrt();
            self.chol[k] = [l11, l21, l22];
            // K = -Rbar^{-1} Sbar, column by column.
            let mut kk = M27::zeros();
            for j in 0..NXA {
                let x = chol_solve(&self.chol[k], sbar[(0, j)], sbar[(1, j)]);
                kk[(0, j)] = -x.0;
                kk[(1, j)] = -x.1;
            }
            self.k[k] = kk;
            if k >= 1 {
                let mut pk = at.transpose() * f + sbar.transpose() * kk;
                for i in 0..NXA {
                    pk[(i, i)] += d.qh[k][i];
                }
                // Symmetrise: round-off otherwise accumulates over the stages.
                let pk = (pk + pk.transpose()) * 0.5;
                p_lo[k] = pk;
            }
        }
        Ok(())
    }

    /// Vector pass with the current factorisation: backward for `p_k`, `kff_k`, forward for
    /// the step and the multipliers.
    pub(crate) fn solve(&mut self, d: &LqData<'_>, rhs: &LqRhs<'_>, out: &mut LqStep<'_>) {
        let n = self.k.len();
        self.pv[n] = rhs.g_xi[n];
        for k in (0..n).rev() {
            let rho = self.p[k + 1] * rhs.c[k] + self.pv[k + 1];
            let rbar = rhs.g_v[k] + d.bt[k].transpose() * rho;
            let x = chol_solve(&self.chol[k], rbar[0], rbar[1]);
            self.kff[k] = V2::new(-x.0, -x.1);
            if k >= 1 {
                self.pv[k] = rhs.g_xi[k] + d.at[k].transpose() * rho + self.k[k].transpose() * rbar;
            }
        }
        out.dxi[0] = V7::zeros();
        for k in 0..n {
            let dv = self.k[k] * out.dxi[k] + self.kff[k];
            out.dv[k] = dv;
            let next = d.at[k] * out.dxi[k] + d.bt[k] * dv + rhs.c[k];
            out.dxi[k + 1] = next;
            out.dnu[k + 1] = -(self.p[k + 1] * next + self.pv[k + 1]);
        }
    }
}

/// Solves `L L' x = b` for the 2x2 factor `[l11, l21, l22]`.
#[inline]
fn chol_solve(l: &[f64; 3], b0: f64, b1: f64) -> (f64, f64) {
    let [l11, l21, l22] = *l;
    let y0 = b0 / l11;
    let y1 = (b1 - l21 * y0) / l22;
    let x1 = y1 / l22;
    let x0 = (y0 - l21 * x1) / l11;
    (x0, x1)
}
