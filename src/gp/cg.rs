//! The matrix-free path: pivoted-Cholesky low-rank factor, its Woodbury preconditioner,
//! tiled symmetric kernel products and preconditioned conjugate gradients (the BBMM idea of
//! Gardner et al., 2018, without the GPU and without storing $\hat K$).
//!
//! **Low rank.** Greedy pivoted Cholesky (Harbrecht et al., 2012) on a seeded random pool of
//! at most `pivot_pool` points picks $m$ pivots $U$ until the largest remaining prior
//! variance is below `lowrank_tol_rel` $\sigma_f^2$. All $n$ points then get
//! $\Phi = K_{XU} L_{UU}^{-\top}$ (one triangular solve with $n$ right-hand sides), so
//! $\Phi\Phi^\top$ is the Nyström approximation of $K_f$ on the pivots. Cost
//! $O(p m^2 + n m^2)$, memory $8 n m$ bytes.
//!
//! **Preconditioner.** $P = \Phi\Phi^\top + \sigma^2 I$, applied by Woodbury:
//! $P^{-1} v = \sigma^{-2}\bigl(v - \Phi A^{-1}\Phi^\top v / \sigma^2\bigr)$ with
//! $A = I + \Phi^\top\Phi/\sigma^2 = R R^\top$ ($m \times m$). The preconditioned spectrum
//! lies in $[1, 1 + \|K_f - \Phi\Phi^\top\|/\sigma^2]$, so CG needs a handful of iterations
//! when the Nyström residual is small against the noise.
//!
//! **Products.** $\hat K v$ is computed in tiles of 64 rows by 256 columns, each tile's
//! kernel values evaluated once and used for both $(I, J)$ and $(J, I)$ (half the `exp`s),
//! with rayon over row blocks and one accumulator vector per worker: $n^2/2$ kernel values
//! and $O(n)$ memory per product (100 000 points: 5e9 values, 0.8 MB per worker).
//!
//! **Stored Gram.** When the $n \times n$ buffer fits in `cg_store_gib`, the CG iterations
//! multiply by the lower triangle of $\hat K$ built once ([`super::posterior::gram_lower`])
//! instead: a product then reads $8 n^2/2$ bytes rather than evaluating $n^2/2$ kernel values.
//! On the experiment's 21 654-point fit (2 vCPU AMD EPYC, AVX2) one kernel product took
//! 0.58 s, building the triangle 1.5-2 s and a product from it 0.10 s (bound by the memory
//! bandwidth; faer's product with the full matrix took 0.15 s). The final true residual
//! and the refinement's compensated residuals still use kernel products, so the residual
//! reported is the kernel's own.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::kernel::{
    MAX_DIM, Points, dot, dot_axpy, kernel_dot_axpy, kernel_dot_comp, kernel_row, two_sum,
};

/// Rows per tile of the symmetric product.
const ROW_BLOCK: usize = 64;

/// Pivoted-Cholesky (Nyström) factor of the noise-free Gram matrix.
pub(crate) struct LowRank {
    /// Pivot indices into the training points, in pivot order.
    pub pivots: Vec<usize>,
    /// $\Phi$, column-major `n x m`.
    pub phi: Vec<f64>,
    /// $L_{UU}$ (rows of $\Phi$ at the pivots), column-major `m x m`, lower triangular.
    pub l_uu: Vec<f64>,
    /// Number of points.
    pub n: usize,
    /// Largest residual prior variance $k(x,x) - |\Phi_x|^2$ over the training points.
    pub max_residual: f64,
}

impl LowRank {
    /// Greedy pivoted Cholesky on `pool` (indices into `xs`), extended to all points.
    pub fn new(xs: &Points, sf2: f64, pool: &[usize], tol_rel: f64, max_rank: usize) -> Self {
        let n = xs.n();
        let p = pool.len();
        assert!(p >= 1 && p <= n);
        let xp = xs.subset(pool);
        let max_rank = max_rank.min(p).max(1);
        // Phase 1: greedy on the pool, column-major p x m.
        let mut phi_p = vec![0.0; p * max_rank];
        let mut d = vec![sf2; p];
        let mut local = Vec::with_capacity(max_rank);
        for k in 0..max_rank {
            let (ip, dmax) =
                d.iter()
                    .copied()
                    .enumerate()
                    .fold(
                        (0, f64::NEG_INFINITY),
                        |b, (i, v)| {
                            if v > b.1 { (i, v) } else { b }
                        },
                    );
            if k > 0 && dmax <= tol_rel * sf2 {
                break;
            }
            local.push(ip);
            let (prev, rest) = phi_p.split_at_mut(k * p);
            let col = &mut rest[..p];
            let mut a = [0.0; MAX_DIM];
            xp.point(ip, &mut a);
            kernel_row(&a, &xp, 0, sf2, col);
            for kk in 0..k {
                let prev_col = &prev[kk * p..(kk + 1) * p];
                let c = -prev_col[ip];
                for (ci, &pi) in col.iter_mut().zip(prev_col) {
                    *ci += c * pi;
                }
            }
            let s = dmax.sqrt();
            for ci in col.iter_mut() {
                *ci /= s;
            }
            for (di, &ci) in d.iter_mut().zip(col.iter()) {
                *di = (*di - ci * ci).max(0.0);
            }
            d[ip] = 0.0;
        }
        let m = local.len();
        phi_p.truncate(p * m);
        let mut l_uu = vec![0.0; m * m];
        for c in 0..m {
            for (r, &ip) in local.iter().enumerate().skip(c) {
                l_uu[c * m + r] = phi_p[c * p + ip];
            }
        }
        let pivots: Vec<usize> = local.iter().map(|&i| pool[i]).collect();

        // Phase 2: Phi for every point. When the pool is every point, permute rows.
        let mut phi = vec![0.0; n * m];
        if p == n {
            for c in 0..m {
                for (i, &gi) in pool.iter().enumerate() {
                    phi[c * n + gi] = phi_p[c * p + i];
                }
            }
            return Self {
                pivots,
                phi,
                l_uu,
                n,
                max_residual: d.iter().copied().fold(0.0, f64::max),
            };
        }
        drop(phi_p);
        phi.par_chunks_mut(n)
            .zip(pivots.par_iter())
            .for_each(|(col, &u)| {
                let mut a = [0.0; MAX_DIM];
                xs.point(u, &mut a);
                kernel_row(&a, xs, 0, sf2, col);
            });
        {
            // Phi L_UU^T = K_XU  <=>  L_UU Phi^T = K_UX.
            let l = MatRef::from_column_major_slice(&l_uu, m, m);
            let phit = MatMut::from_column_major_slice_mut(&mut phi, n, m).transpose_mut();
            faer::linalg::triangular_solve::solve_lower_triangular_in_place(l, phit, Par::rayon(0));
        }
        let max_residual = (0..n)
            .into_par_iter()
            .map(|i| {
                let q: f64 = (0..m).map(|c| phi[c * n + i] * phi[c * n + i]).sum();
                (sf2 - q).max(0.0)
            })
            .reduce(|| 0.0, f64::max);
        Self {
            pivots,
            phi,
            l_uu,
            n,
            max_residual,
        }
    }

    pub fn rank(&self) -> usize {
        self.pivots.len()
    }

    pub fn phi_ref(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.phi, self.n, self.rank())
    }

    /// $\Phi^\top \Phi$ (`m x m`, column-major).
    pub fn gram(&self) -> Vec<f64> {
        let m = self.rank();
        let mut g = vec![0.0; m * m];
        let phi = self.phi_ref();
        faer::linalg::matmul::matmul(
            MatMut::from_column_major_slice_mut(&mut g, m, m),
            Accum::Replace,
            phi.transpose(),
            phi,
            1.0,
            Par::rayon(0),
        );
        g
    }

    /// The Woodbury preconditioner for noise variance `sigma2`.
    pub fn preconditioner(&self, sigma2: f64) -> Preconditioner<'_> {
        let m = self.rank();
        let mut a = self.gram();
        for v in a.iter_mut() {
            *v /= sigma2;
        }
        for i in 0..m {
            a[i * m + i] += 1.0;
        }
        // A = I + G / sigma2 has eigenvalues >= 1, so this cannot fail.
        assert!(
            super::posterior::cholesky_in_place(&mut a, m, Par::Seq),
            "I + G/s2 is SPD"
        );
        Preconditioner {
            low: self,
            r: a,
            sigma2,
        }
    }
}

/// $P^{-1}$ for $P = \Phi\Phi^\top + \sigma^2 I$.
pub(crate) struct Preconditioner<'a> {
    low: &'a LowRank,
    /// Cholesky factor of $A = I + \Phi^\top\Phi/\sigma^2$, column-major lower.
    r: Vec<f64>,
    sigma2: f64,
}

impl Preconditioner<'_> {
    /// `out = P^{-1} v`.
    pub fn apply(&self, v: &[f64], out: &mut [f64]) {
        let m = self.low.rank();
        let phi = self.low.phi_ref();
        let mut t = vec![0.0; m];
        let par = Par::rayon(0);
        faer::linalg::matmul::matmul(
            MatMut::from_column_major_slice_mut(&mut t, m, 1),
            Accum::Replace,
            phi.transpose(),
            MatRef::from_column_major_slice(v, v.len(), 1),
            1.0,
            par,
        );
        super::posterior::solve_llt_in_place(&self.r, m, &mut t, Par::Seq);
        out.copy_from_slice(v);
        faer::linalg::matmul::matmul(
            MatMut::from_column_major_slice_mut(out, v.len(), 1),
            Accum::Add,
            phi,
            MatRef::from_column_major_slice(&t, m, 1),
            -1.0 / self.sigma2,
            par,
        );
        for o in out.iter_mut() {
            *o /= self.sigma2;
        }
    }
}

/// `out = (K_f + diag_extra I) v` with `K_f` the kernel of `xs` without its diagonal,
/// i.e. `diag_total` is the whole diagonal entry ($\sigma_f^2 + \sigma_n^2 + j$).
pub(crate) fn symmetric_matvec(xs: &Points, sf2: f64, diag_total: f64, v: &[f64], out: &mut [f64]) {
    let n = xs.n();
    assert!(v.len() == n && out.len() == n);
    let acc = par_accumulate(n, n.div_ceil(ROW_BLOCK), |y, b| {
        let r0 = b * ROW_BLOCK;
        let r1 = (r0 + ROW_BLOCK).min(n);
        let mut a = [0.0; MAX_DIM];
        // Column chunks from the block's first row on; each row uses j > i only.
        let mut c0 = r0;
        while c0 < n {
            let c1 = (c0 + super::kernel::TILE).min(n);
            for i in r0..r1 {
                let s = (i + 1).max(c0);
                if s >= c1 {
                    continue;
                }
                xs.point(i, &mut a);
                let vi = v[i];
                let (lo, hi) = y.split_at_mut(s);
                let row = kernel_dot_axpy(&a, xs, s, sf2, &v[s..c1], vi, &mut hi[..c1 - s]);
                lo[i] += row;
            }
            c0 = c1;
        }
    });
    for ((o, a), vi) in out.iter_mut().zip(&acc).zip(v) {
        *o = a + diag_total * vi;
    }
}

/// The sum over `tasks` rayon tasks of their length-`n` contributions: `body(y, b)` adds task
/// `b`'s into `y`, one accumulator per worker split (the symmetric products write both
/// triangles, so tasks cannot own disjoint output rows).
fn par_accumulate(n: usize, tasks: usize, body: impl Fn(&mut [f64], usize) + Sync) -> Vec<f64> {
    (0..tasks)
        .into_par_iter()
        .fold(
            || vec![0.0; n],
            |mut y, b| {
                body(&mut y, b);
                y
            },
        )
        .reduce(
            || vec![0.0; n],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    *x += y;
                }
                a
            },
        )
}

/// Column blocks per task of [`stored_matvec`].
const COL_BLOCK: usize = 32;

/// `out = A v` for the symmetric `A` whose lower triangle (diagonal included) is stored in the
/// column-major `n x n` buffer `lower` (the upper triangle is not read). Each stored entry
/// is read once and used for both $(i, j)$ and $(j, i)$.
pub(crate) fn stored_matvec(lower: &[f64], v: &[f64], out: &mut [f64]) {
    let n = v.len();
    assert!(lower.len() == n * n && out.len() == n);
    let acc = par_accumulate(n, n.div_ceil(COL_BLOCK), |y, b| {
        for j in b * COL_BLOCK..((b + 1) * COL_BLOCK).min(n) {
            let col = &lower[j * n..(j + 1) * n];
            let (lo, hi) = y.split_at_mut(j + 1);
            let below = dot_axpy(&col[j + 1..], &v[j + 1..], v[j], hi);
            lo[j] += below + col[j] * v[j];
        }
    });
    out.copy_from_slice(&acc);
}

/// The operator CG iterates with: $\hat K$ from kernel values recomputed in every product,
/// or from its stored lower triangle (see the module notes).
enum Gram<'a> {
    Free {
        xs: &'a Points,
        sf2: f64,
        diag_total: f64,
    },
    Stored(&'a [f64]),
}

impl Gram<'_> {
    fn apply(&self, v: &[f64], out: &mut [f64]) {
        match self {
            Gram::Free {
                xs,
                sf2,
                diag_total,
            } => symmetric_matvec(xs, *sf2, *diag_total, v, out),
            Gram::Stored(lower) => stored_matvec(lower, v, out),
        }
    }
}

/// `r = b - (K_f + diag_total I) x` by rows with compensated sums ([`kernel_dot_comp`]):
/// twice the kernel evaluations of [`symmetric_matvec`] (no symmetry), used only when the
/// plain true residual misses the tolerance.
pub(crate) fn residual_compensated(
    xs: &Points,
    sf2: f64,
    diag_total: f64,
    b: &[f64],
    x: &[f64],
    r: &mut [f64],
) {
    let n = xs.n();
    assert!(b.len() == n && x.len() == n && r.len() == n);
    r.par_chunks_mut(ROW_BLOCK)
        .enumerate()
        .for_each(|(blk, rc)| {
            let mut a = [0.0; MAX_DIM];
            for (k, ri) in rc.iter_mut().enumerate() {
                let i = blk * ROW_BLOCK + k;
                xs.point(i, &mut a);
                // K_f has no diagonal: the rows left and right of i, then the diagonal entry
                // and b in one more error-free step each.
                let left = kernel_dot_comp(&a, xs, 0, sf2, &x[..i]);
                let right = kernel_dot_comp(&a, xs, i + 1, sf2, &x[i + 1..]);
                let d = diag_total * x[i];
                let de = diag_total.mul_add(x[i], -d);
                let (s1, e1) = two_sum(left, right);
                let (s2, e2) = two_sum(s1, d);
                let (s3, e3) = two_sum(b[i], -s2);
                *ri = s3 + (e3 - (e1 + e2 + de));
            }
        });
}

/// Record of one CG solve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CgReport {
    /// Iterations (one kernel product each).
    pub iterations: usize,
    /// Final true relative residual $\|y - \hat K \alpha\| / \|y\|$ (recomputed, not the
    /// recursive estimate).
    pub relative_residual: f64,
    /// Whether the relative residual reached the tolerance.
    pub converged: bool,
    /// Whether the iteration started from a previous weight vector.
    pub warm_started: bool,
    /// Whether the iterations multiplied by a stored Gram triangle (else by kernel products).
    #[serde(default)]
    pub stored_gram: bool,
}

pub(crate) struct CgOutcome {
    pub x: Vec<f64>,
    pub report: CgReport,
}

/// Refinement steps of [`pcg`] with a compensated residual, at most.
const MAX_REFINEMENTS: usize = 3;

struct PlainCg {
    x: Vec<f64>,
    iterations: usize,
}

/// Preconditioned CG from `x0` (or zero), stopped when the recursive residual is below
/// `tol_rel` of `|b|` (Saad, *Iterative Methods for Sparse Linear Systems*, alg. 9.1).
fn pcg_plain(
    op: &Gram<'_>,
    b: &[f64],
    x0: Option<&[f64]>,
    pre: &Preconditioner<'_>,
    tol_rel: f64,
    max_iters: usize,
) -> PlainCg {
    let n = b.len();
    let bnorm = dot(b, b).sqrt().max(f64::MIN_POSITIVE);
    let mut x = vec![0.0; n];
    let mut r = b.to_vec();
    let mut ap = vec![0.0; n];
    if let Some(x0) = x0 {
        x.copy_from_slice(x0);
        op.apply(&x, &mut ap);
        for (ri, a) in r.iter_mut().zip(&ap) {
            *ri -= a;
        }
    }
    let mut z = vec![0.0; n];
    pre.apply(&r, &mut z);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let mut iterations = 0;
    let mut rel = dot(&r, &r).sqrt() / bnorm;
    while rel > tol_rel && iterations < max_iters {
        op.apply(&p, &mut ap);
        let pap = dot(&p, &ap);
        if pap <= 0.0 {
            break;
        }
        let step = rz / pap;
        for ((xi, ri), (pi, ai)) in x.iter_mut().zip(r.iter_mut()).zip(p.iter().zip(&ap)) {
            *xi += step * pi;
            *ri -= step * ai;
        }
        iterations += 1;
        rel = dot(&r, &r).sqrt() / bnorm;
        if rel <= tol_rel {
            break;
        }
        pre.apply(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for (pi, zi) in p.iter_mut().zip(&z) {
            *pi = zi + beta * *pi;
        }
    }
    PlainCg { x, iterations }
}

/// Preconditioned conjugate gradients for $\hat K x = b$ (Saad, *Iterative Methods for
/// Sparse Linear Systems*, alg. 9.1), stopped on the recursive residual and checked with one
/// extra product at the end. With `stored` (the lower triangle of $\hat K$, as
/// [`super::posterior::gram_lower`] fills it) the iterations multiply by it; the final check
/// and the refinement's residuals use kernel products either way.
#[allow(clippy::too_many_arguments)]
pub(crate) fn pcg(
    xs: &Points,
    sf2: f64,
    diag_total: f64,
    stored: Option<&[f64]>,
    b: &[f64],
    x0: Option<&[f64]>,
    pre: &Preconditioner<'_>,
    tol_rel: f64,
    max_iters: usize,
) -> CgOutcome {
    let n = b.len();
    let bnorm = dot(b, b).sqrt().max(f64::MIN_POSITIVE);
    let op = match stored {
        Some(lower) => Gram::Stored(lower),
        None => Gram::Free {
            xs,
            sf2,
            diag_total,
        },
    };
    let PlainCg {
        mut x,
        mut iterations,
    } = pcg_plain(&op, b, x0, pre, tol_rel, max_iters);
    let mut r = vec![0.0; n];
    let mut ap = vec![0.0; n];
    // True residual: the recursive one drifts by O(eps * cond) over many iterations.
    symmetric_matvec(xs, sf2, diag_total, &x, &mut ap);
    let mut true_rel = b
        .iter()
        .zip(&ap)
        .map(|(bi, a)| (bi - a) * (bi - a))
        .sum::<f64>()
        .sqrt()
        / bnorm;
    // Below the tolerance by the recursive residual but not by the recomputed one: the
    // plain product's own rounding (sums of n terms, in an order that varies with the
    // threads' work split) is at the tolerance's level. On the 100 000-point benchmark it
    // stalled at 1.2e-10 against 1e-10, and restarts from the plain residual gained
    // nothing. Iterative refinement with a compensated residual measures and removes it:
    // r = b - K x in twice the precision, a correction d from CG on K d = r (plain
    // products suffice for the correction), x += d.
    if true_rel > tol_rel && iterations < max_iters {
        residual_compensated(xs, sf2, diag_total, b, &x, &mut r);
        true_rel = dot(&r, &r).sqrt() / bnorm;
        let mut refinements = 0;
        while true_rel > tol_rel && iterations < max_iters && refinements < MAX_REFINEMENTS {
            refinements += 1;
            // The correction needs only the digits the residual misses by.
            let inner_tol = (0.1 * tol_rel / true_rel).clamp(1e-6, 0.5);
            let left = max_iters - iterations;
            let d = pcg_plain(&op, &r, None, pre, inner_tol, left);
            iterations += d.iterations;
            for (xi, di) in x.iter_mut().zip(&d.x) {
                *xi += di;
            }
            residual_compensated(xs, sf2, diag_total, b, &x, &mut r);
            true_rel = dot(&r, &r).sqrt() / bnorm;
        }
    }
    CgOutcome {
        x,
        report: CgReport {
            iterations,
            relative_residual: true_rel,
            converged: true_rel <= tol_rel,
            warm_started: x0.is_some(),
            stored_gram: stored.is_some(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn points(n: usize, d: usize, seed: u64) -> Points {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        Points::new(
            (0..d)
                .map(|_| (0..n).map(|_| rng.random_range(-1.5..1.5)).collect())
                .collect(),
        )
    }

    fn dense(xs: &Points, sf2: f64, diag: f64) -> Vec<Vec<f64>> {
        let n = xs.n();
        (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| {
                        if i == j {
                            return diag;
                        }
                        let r2: f64 = xs.cols.iter().map(|c| (c[i] - c[j]).powi(2)).sum();
                        sf2 * (-0.5 * r2).exp()
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn compensated_residual_matches_the_dense_residual() {
        let xs = points(333, 3, 9);
        let x: Vec<f64> = (0..333).map(|i| ((i * 5) as f64).sin() * 40.0).collect();
        let b: Vec<f64> = (0..333).map(|i| ((i * 3) as f64).cos()).collect();
        let mut r = vec![0.0; 333];
        residual_compensated(&xs, 0.8, 0.85, &b, &x, &mut r);
        let k = dense(&xs, 0.8, 0.85);
        for i in 0..333 {
            let kx: f64 = k[i].iter().zip(&x).map(|(a, b)| a * b).sum();
            let want = b[i] - kx;
            // The dense reference itself rounds: 333 terms of size <= 34.
            assert!((r[i] - want).abs() < 1e-11, "{i}: {} vs {want}", r[i]);
        }
    }

    #[test]
    fn symmetric_matvec_matches_dense_product() {
        // 333 points: several row blocks and a ragged last column chunk.
        let xs = points(333, 3, 7);
        let v: Vec<f64> = (0..333).map(|i| ((i * 7) as f64).cos()).collect();
        let mut out = vec![0.0; 333];
        symmetric_matvec(&xs, 0.8, 0.85, &v, &mut out);
        let k = dense(&xs, 0.8, 0.85);
        for i in 0..333 {
            let want: f64 = k[i].iter().zip(&v).map(|(a, b)| a * b).sum();
            // 333 terms of size <= 0.85: 1e-12 is ~1000 ulp of the scale.
            assert!((out[i] - want).abs() < 1e-12, "{i}: {} vs {want}", out[i]);
        }
    }

    #[test]
    fn pivoted_cholesky_reconstructs_kernel() {
        let xs = points(400, 2, 11);
        let pool: Vec<usize> = (0..400).rev().collect();
        for (pool, label) in [(&pool[..], "full pool"), (&pool[..150], "partial pool")] {
            let tol = 1e-10;
            let low = LowRank::new(&xs, 1.0, pool, tol, 400);
            let m = low.rank();
            let k = dense(&xs, 1.0, 1.0);
            let mut worst = 0.0f64;
            for i in 0..400 {
                for j in 0..400 {
                    let q: f64 = (0..m)
                        .map(|c| low.phi[c * 400 + i] * low.phi[c * 400 + j])
                        .sum();
                    worst = worst.max((k[i][j] - q).abs());
                }
            }
            // |K - Q|_ij <= sqrt(r_i r_j) <= max residual (Cauchy-Schwarz for the PSD residual).
            assert!(
                worst <= low.max_residual + 1e-12,
                "{label}: {worst} vs {}",
                low.max_residual
            );
            // The stopping rule holds on the pool: every pool point's residual is below tol
            // (plus rounding of the O(1) entries); off-pool points are only bounded above.
            for &i in pool {
                let q: f64 = (0..m).map(|c| low.phi[c * 400 + i].powi(2)).sum();
                assert!(
                    1.0 - q <= tol + 1e-13,
                    "{label}: pool point {i} residual {}",
                    1.0 - q
                );
            }
            if pool.len() == 400 {
                assert!(m < 150, "smooth 2-D kernel should need few pivots, got {m}");
            }
        }
    }

    #[test]
    fn pcg_solves_against_dense_residual() {
        let xs = points(500, 3, 5);
        let (sf2, sn2) = (1.0, 0.01);
        let pool: Vec<usize> = (0..500).collect();
        let low = LowRank::new(&xs, sf2, &pool, 1e-4, 40);
        let pre = low.preconditioner(sn2);
        let b: Vec<f64> = (0..500).map(|i| (i as f64 * 0.1).sin()).collect();
        let out = pcg(&xs, sf2, sf2 + sn2, None, &b, None, &pre, 1e-10, 500);
        assert!(out.report.converged, "{:?}", out.report);
        let k = dense(&xs, sf2, sf2 + sn2);
        let r: f64 = (0..500)
            .map(|i| (b[i] - k[i].iter().zip(&out.x).map(|(a, x)| a * x).sum::<f64>()).powi(2))
            .sum::<f64>()
            .sqrt();
        let bn = b.iter().map(|v| v * v).sum::<f64>().sqrt();
        // The reported residual is the true one, recomputed: it must match the dense check.
        assert!(r / bn <= 1e-10 * 1.01, "{}", r / bn);
        // Warm start from the solution: converges without iterating.
        let again = pcg(
            &xs,
            sf2,
            sf2 + sn2,
            None,
            &b,
            Some(&out.x),
            &pre,
            1e-10,
            500,
        );
        assert_eq!(again.report.iterations, 0);
        assert!(again.report.warm_started);
        // The preconditioner must cut iterations well below unpreconditioned CG's.
        assert!(out.report.iterations < 60, "{:?}", out.report);
        // Iterating with the stored Gram triangle solves the same system: same true residual
        // bound and, up to the solves' rounding, the same solution.
        let mut lower = vec![0.0; 500 * 500];
        super::super::posterior::gram_lower(&xs, sf2, sn2, &mut lower);
        let st = pcg(
            &xs,
            sf2,
            sf2 + sn2,
            Some(&lower),
            &b,
            None,
            &pre,
            1e-10,
            500,
        );
        assert!(
            st.report.converged && st.report.stored_gram,
            "{:?}",
            st.report
        );
        assert!(!out.report.stored_gram);
        let xn = out.x.iter().map(|v| v * v).sum::<f64>().sqrt();
        let dx = out
            .x
            .iter()
            .zip(&st.x)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        // Both residuals are below 1e-10 |b|; cond(K) <= 1 + 500 / 0.01 bounds the gap.
        assert!(dx <= 1e-10 * 5e4 * xn, "{dx} vs |x| {xn}");
    }

    #[test]
    fn stored_matvec_matches_kernel_product() {
        // 333 points: several column blocks and a ragged last one.
        let xs = points(333, 3, 7);
        let v: Vec<f64> = (0..333).map(|i| ((i * 7) as f64).cos()).collect();
        let mut lower = vec![0.0; 333 * 333];
        super::super::posterior::gram_lower(&xs, 0.8, 0.05, &mut lower);
        // The upper triangle must not be read.
        for j in 0..333 {
            for i in 0..j {
                lower[i + j * 333] = f64::NAN;
            }
        }
        let (mut a, mut b) = (vec![0.0; 333], vec![0.0; 333]);
        stored_matvec(&lower, &v, &mut a);
        symmetric_matvec(&xs, 0.8, 0.85, &v, &mut b);
        for i in 0..333 {
            // 333 terms of size <= 0.85 summed in different orders.
            assert!((a[i] - b[i]).abs() < 1e-12, "{i}: {} vs {}", a[i], b[i]);
        }
    }
}
