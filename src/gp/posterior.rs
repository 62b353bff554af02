//! The exact posterior of one output: Gram matrix, faer Cholesky with jitter escalation,
//! weight vector, and the choice between the dense and the matrix-free (CG) path.
//!
//! With $\hat K = K_f + (\sigma_n^2 + j) I$ ($j$ the jitter, normally 0) the posterior mean at
//! $z$ is $k_{zX}^\top \alpha$ with $\alpha = \hat K^{-1} y$, and the latent variance is
//! $k_{zz} - k_{zX}^\top \hat K^{-1} k_{zX}$ (Rasmussen & Williams, eq. 2.25–2.26).
//!
//! Dense path: $\hat K = L L^\top$ by faer's blocked left-looking Cholesky on both cores
//! ($n^3/3$ flops; 3.9 s at $n = 10\,000$), then two triangular solves. The factor is
//! dropped unless [`super::GpConfig::keep_dense_factor`] asks for exact variances.
//!
//! CG path ([`super::cg`]): preconditioned conjugate gradients, multiplying by the stored
//! lower triangle of $\hat K$ when its $8 n^2$ bytes fit in `cg_store_gib`, else
//! matrix-free (no $n \times n$ storage). Both paths share the low-rank variance factor of
//! [`super::predict`], built from the pivoted Cholesky of [`super::cg::pivoted_cholesky`].
//!
//! Jitter: if the factorisation meets a non-positive pivot, $j$ starts at
//! `jitter.start_rel` $\cdot \sigma_f^2$ and grows by `jitter.factor` up to
//! `jitter.max_rel` $\cdot \sigma_f^2$; the jitter used is reported as a warning.

use std::time::Instant;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::{MatMut, MatRef, Par};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cg::{self, LowRank};
use super::kernel::{Hyperparameters, MAX_DIM, Points, kernel_row};
use super::predict::VarianceFactor;
use super::{GpConfig, GpError, JitterPolicy, Solver};

/// What the posterior build did, for one output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PosteriorReport {
    /// The solver used (`cholesky` or `cg`, never `auto`).
    pub solver: Solver,
    /// Training points conditioned on.
    pub n: usize,
    /// Wall time of the whole posterior build (s).
    pub seconds: f64,
    /// Jitter added to the diagonal (standardised units; 0 when none was needed).
    pub jitter: f64,
    /// Conjugate-gradient record (CG path only).
    pub cg: Option<cg::CgReport>,
    /// Rank of the pivoted-Cholesky factor behind the variance cache and the preconditioner.
    pub rank: usize,
    /// Largest Nyström residual variance over the training points, relative to
    /// $\sigma_f^2$ (how much of the prior the low-rank factor misses).
    pub lowrank_residual_rel: f64,
    /// Rows kept in the variance factor.
    pub variance_rows: usize,
}

/// The posterior of one output in standardised units.
pub(crate) struct Posterior {
    pub alpha: Vec<f64>,
    pub variance: VarianceFactor,
    pub dense_factor: Option<Vec<f64>>,
    pub report: PosteriorReport,
    pub warnings: Vec<String>,
}

/// Fills the lower triangle (and diagonal) of the column-major `n x n` buffer with
/// $K_f + d\,I$. The upper triangle is not touched.
pub(crate) fn gram_lower(xs: &Points, sf2: f64, diag_add: f64, buf: &mut [f64]) {
    let n = xs.n();
    assert_eq!(buf.len(), n * n);
    buf.par_chunks_mut(n)
        .with_min_len(8)
        .enumerate()
        .for_each(|(j, col)| {
            let mut a = [0.0; MAX_DIM];
            xs.point(j, &mut a);
            kernel_row(&a, xs, j, sf2, &mut col[j..]);
            col[j] += diag_add;
        });
}

/// Bytes of one dense `n x n` f64 matrix.
pub(crate) fn dense_bytes(n: usize) -> f64 {
    8.0 * (n as f64) * (n as f64)
}

/// Builds $\hat K$ and factors it in place, escalating the jitter on failure. Returns the
/// column-major lower factor (upper triangle undefined) and the jitter used.
pub(crate) fn cholesky_with_jitter(
    xs: &Points,
    sf2: f64,
    sn2: f64,
    policy: &JitterPolicy,
    par: Par,
    name: &str,
) -> Result<(Vec<f64>, f64), GpError> {
    let n = xs.n();
    let mut buf = vec![0.0; n * n];
    let mut jitter = 0.0;
    loop {
        gram_lower(xs, sf2, sn2 + jitter, &mut buf);
        if cholesky_in_place(&mut buf, n, par) {
            return Ok((buf, jitter));
        }
        jitter = if jitter == 0.0 {
            policy.start_rel * sf2
        } else {
            jitter * policy.factor
        };
        if jitter > policy.max_rel * sf2 * (1.0 + 1e-12) {
            return Err(GpError::NotPositiveDefinite {
                output: name.to_string(),
                n,
                jitter: jitter / policy.factor,
            });
        }
    }
}

/// faer's blocked Cholesky on a column-major buffer; `false` on a non-positive pivot.
pub(crate) fn cholesky_in_place(buf: &mut [f64], n: usize, par: Par) -> bool {
    use faer::linalg::cholesky::llt::factor;
    let mut mem = MemBuffer::new(factor::cholesky_in_place_scratch::<f64>(
        n,
        par,
        Default::default(),
    ));
    let a = MatMut::from_column_major_slice_mut(buf, n, n);
    factor::cholesky_in_place(
        a,
        Default::default(),
        par,
        MemStack::new(&mut mem),
        Default::default(),
    )
    .is_ok()
}

/// Solves $L L^\top x = b$ in place (`l` column-major lower, `rhs` column-major `n x k`).
pub(crate) fn solve_llt_in_place(l: &[f64], n: usize, rhs: &mut [f64], par: Par) {
    let k = rhs.len() / n;
    assert_eq!(rhs.len(), n * k);
    let l = MatRef::from_column_major_slice(l, n, n);
    let mut r = MatMut::from_column_major_slice_mut(rhs, n, k);
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(l, r.as_mut(), par);
    faer::linalg::triangular_solve::solve_upper_triangular_in_place(l.transpose(), r.as_mut(), par);
}

/// Sum of the logs of the diagonal of a column-major factor: $\tfrac12 \ln|\hat K|$.
pub(crate) fn half_log_det(l: &[f64], n: usize) -> f64 {
    (0..n).map(|i| l[i * n + i].ln()).sum()
}

/// CG that stops above this relative residual (or 100 times its tolerance, if larger) is
/// redone by Cholesky when the dense factor fits in memory and `n` is at most
/// [`CG_FALLBACK_MAX_N`] (16 384 points: 1.5e12 flops, about a minute here).
const CG_FALLBACK_REL: f64 = 1e-4;
const CG_FALLBACK_MAX_N: usize = 16_384;
/// A relative residual above this leaves a posterior mean with no accuracy at all.
const CG_USELESS_REL: f64 = 0.1;

/// Weights, jitter added and the kept dense factor of an exact (Cholesky) solve.
type ExactSolve = (Vec<f64>, f64, Option<Vec<f64>>);

/// The solver `auto` resolves to for `n` points.
pub(crate) fn resolve_solver(config: &GpConfig, n: usize) -> Solver {
    match config.solver {
        Solver::Auto if n <= config.cholesky_max_n => Solver::Cholesky,
        Solver::Auto => Solver::Cg,
        s => s,
    }
}

/// Conditions one output on all its training points.
///
/// `x` are the standardised inputs, `y` the standardised output, `pool` the seeded random
/// order from which pivots are drawn, `warm` an initial guess of the weights (CG only).
pub(crate) fn condition(
    x: &Points,
    y: &[f64],
    hyper: &Hyperparameters,
    config: &GpConfig,
    pool: &[usize],
    warm: Option<&[f64]>,
    name: &str,
) -> Result<Posterior, GpError> {
    let t0 = Instant::now();
    let n = x.n();
    assert_eq!(y.len(), n);
    let solver = resolve_solver(config, n);
    let xs = x.scaled(&hyper.length_scales);
    let (sf2, sn2) = (hyper.signal_var(), hyper.noise_var());
    let par = Par::rayon(0);
    let mut warnings = Vec::new();

    let pool: Vec<usize> = pool
        .iter()
        .copied()
        .take(config.pivot_pool.max(1))
        .collect();
    let low = LowRank::new(
        &xs,
        sf2,
        &pool,
        config.lowrank_tol_rel,
        config.lowrank_max_rank,
    );

    // The exact solve: the Cholesky solver's, and CG's fallback.
    let exact = || -> Result<ExactSolve, GpError> {
        let (l, jitter) = cholesky_with_jitter(&xs, sf2, sn2, &config.jitter, par, name)?;
        let mut alpha = y.to_vec();
        solve_llt_in_place(&l, n, &mut alpha, par);
        Ok((alpha, jitter, config.keep_dense_factor.then_some(l)))
    };
    let mut solver = solver;
    let (alpha, jitter, dense_factor, cg_report) = match solver {
        Solver::Cholesky | Solver::Auto => {
            let need = dense_bytes(n);
            if need > config.max_dense_gib * (1u64 << 30) as f64 {
                return Err(GpError::TooLargeForDense {
                    n,
                    need_gib: need / (1u64 << 30) as f64,
                    limit_gib: config.max_dense_gib,
                });
            }
            let (alpha, jitter, factor) = exact()?;
            (alpha, jitter, factor, None)
        }
        Solver::Cg => {
            let jitter = 0.0;
            let pre = low.preconditioner(sn2 + jitter);
            // The Gram triangle is stored when it fits: products from memory are about four
            // times faster than recomputing the kernel (see `cg`).
            let stored = (dense_bytes(n) <= config.cg_store_gib * (1u64 << 30) as f64).then(|| {
                let mut buf = vec![0.0; n * n];
                gram_lower(&xs, sf2, sn2 + jitter, &mut buf);
                buf
            });
            let out = cg::pcg(
                &xs,
                sf2,
                sf2 + sn2 + jitter,
                stored.as_deref(),
                y,
                warm,
                &pre,
                config.cg_tol_rel,
                config.cg_max_iters,
            );
            let fits_dense = dense_bytes(n) <= config.max_dense_gib * (1u64 << 30) as f64;
            let rel = out.report.relative_residual;
            // Redo only a harmful result, and only at a size whose factor takes seconds to
            // a minute; a slightly unconverged CG is a good mean and stays a warning.
            let harmful = rel > CG_FALLBACK_REL.max(100.0 * config.cg_tol_rel);
            if !out.report.converged && harmful && fits_dense && n <= CG_FALLBACK_MAX_N {
                // CG failed (an ill-conditioned Gram: tiny noise, hyperparameters tuned on a
                // few points): the exact solve costs more but gives the posterior the model
                // claims to be.
                drop(stored);
                warnings.push(format!(
                    "output `{name}`: CG stopped after {} iterations at relative residual {:.2e} \
                     (tolerance {:.0e}); solved by Cholesky instead",
                    out.report.iterations, out.report.relative_residual, config.cg_tol_rel
                ));
                solver = Solver::Cholesky;
                let (alpha, jitter, factor) = exact()?;
                (alpha, jitter, factor, Some(out.report))
            } else {
                if !out.report.converged && rel > CG_USELESS_REL {
                    return Err(GpError::CgFailed {
                        output: name.to_string(),
                        n,
                        iterations: out.report.iterations,
                        relative_residual: out.report.relative_residual,
                        limit_gib: config.max_dense_gib,
                    });
                }
                if !out.report.converged {
                    warnings.push(format!(
                        "output `{name}`: CG stopped after {} iterations at relative residual \
                         {:.2e} (tolerance {:.0e}); the posterior mean is approximate: raise \
                         `cg_max_iters` or the low-rank rank",
                        out.report.iterations, out.report.relative_residual, config.cg_tol_rel
                    ));
                }
                (out.x, jitter, None, Some(out.report))
            }
        }
    };
    if jitter > 0.0 {
        warnings.push(format!(
            "output `{name}`: Gram matrix was not numerically positive definite; added jitter {jitter:.2e} \
             (standardised units, {:.1e} of the signal variance)",
            jitter / sf2
        ));
    }
    let variance = VarianceFactor::new(&low, sn2 + jitter, config.variance_drop_rel);
    let report = PosteriorReport {
        solver,
        n,
        seconds: t0.elapsed().as_secs_f64(),
        jitter,
        cg: cg_report,
        rank: low.rank(),
        lowrank_residual_rel: low.max_residual / sf2,
        variance_rows: variance.rows(),
    };
    Ok(Posterior {
        alpha,
        variance,
        dense_factor,
        report,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn cholesky_solves_gram_system() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 120;
        let x = Points::new(
            (0..2)
                .map(|_| (0..n).map(|_| rng.random_range(-1.0..1.0)).collect())
                .collect(),
        );
        let (sf2, sn2) = (1.3, 0.01);
        let (l, jitter) =
            cholesky_with_jitter(&x, sf2, sn2, &JitterPolicy::default(), Par::Seq, "t").unwrap();
        assert_eq!(jitter, 0.0);
        let y: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let mut a = y.clone();
        solve_llt_in_place(&l, n, &mut a, Par::Seq);
        // Residual of K a = y with K built directly from f64::exp.
        for i in 0..n {
            let mut s = sn2 * a[i];
            for j in 0..n {
                let r2: f64 = (0..2).map(|d| (x.cols[d][i] - x.cols[d][j]).powi(2)).sum();
                s += sf2 * (-0.5 * r2).exp() * a[j];
            }
            // cond(K) <= 1 + n sf2 / sn2 ~ 1.6e4; times eps and |a| ~ 1e2 gives ~1e-9.
            assert!((s - y[i]).abs() < 1e-8, "row {i}: {s} vs {}", y[i]);
        }
    }

    #[test]
    fn cg_that_fails_is_redone_by_cholesky_or_refused() {
        // Smooth 1-D data, long length scale and almost no noise: the Gram matrix is
        // ill-conditioned and CG without a useful preconditioner stalls in 3 iterations.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let n = 300;
        let x = Points::new(vec![(0..n).map(|_| rng.random_range(-2.0..2.0)).collect()]);
        let y: Vec<f64> = x.cols[0].iter().map(|v| (1.3 * v).sin()).collect();
        let hyper = Hyperparameters {
            length_scales: vec![1.5],
            signal_std: 1.0,
            noise_std: 1e-3,
        };
        let pool: Vec<usize> = (0..n).collect();
        let cfg = GpConfig {
            solver: Solver::Cg,
            cg_max_iters: 3,
            lowrank_max_rank: 1,
            ..GpConfig::default()
        };
        let exact = condition(
            &x,
            &y,
            &hyper,
            &GpConfig {
                solver: Solver::Cholesky,
                ..GpConfig::default()
            },
            &pool,
            None,
            "dvy",
        )
        .unwrap();
        let post = condition(&x, &y, &hyper, &cfg, &pool, None, "dvy").unwrap();
        assert!(
            post.warnings
                .iter()
                .any(|w| w.contains("solved by Cholesky instead")),
            "{:?}",
            post.warnings
        );
        assert_eq!(post.alpha, exact.alpha);
        assert_eq!(post.report.solver, Solver::Cholesky);
        // Without the memory for the exact solve, a useless CG result is refused.
        let tiny = GpConfig {
            max_dense_gib: 1e-9,
            ..cfg
        };
        match condition(&x, &y, &hyper, &tiny, &pool, None, "dvy") {
            Err(GpError::CgFailed {
                output,
                relative_residual,
                ..
            }) => {
                assert_eq!(output, "dvy");
                assert!(relative_residual > CG_USELESS_REL);
            }
            Err(e) => panic!("{e}"),
            Ok(p) => panic!("accepted with warnings {:?}", p.warnings),
        }
    }

    #[test]
    fn duplicated_points_without_noise_need_jitter() {
        // Two identical points and no noise: K is singular, the policy must add jitter.
        let x = Points::new(vec![vec![0.3, 0.3, 1.0]]);
        let (l, jitter) =
            cholesky_with_jitter(&x, 1.0, 0.0, &JitterPolicy::default(), Par::Seq, "t").unwrap();
        assert!(jitter > 0.0 && jitter <= 1e-4, "{jitter}");
        assert!(l[0] > 0.0);
        let strict = JitterPolicy {
            start_rel: 1e-300,
            factor: 10.0,
            max_rel: 1e-299,
        };
        let e = cholesky_with_jitter(&x, 1.0, 0.0, &strict, Par::Seq, "dvy").unwrap_err();
        assert!(
            matches!(e, GpError::NotPositiveDefinite { n: 3, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("dvy"));
    }
}
