//! Prediction: mean from the cached weights, variance from a cached low-rank factor.
//!
//! **Mean.** $\mu(z) = \bar y + s_y\, k_{zX}^\top \alpha$: $n$ kernel values per point and
//! output, evaluated by the vectorised loops of [`super::kernel`] (exact, no approximation).
//!
//! **Variance.** With pivots $U$, $\phi(z) = L_{UU}^{-1} k_{Uz}$ and
//! $\Phi^\top\Phi = V \Lambda V^\top$ (see [`super::cg`]), replacing $K_f$ and $k_{zX}$ by
//! their Nyström approximations in $k_{zz} - k_{zX}^\top \hat K^{-1} k_{zX}$ gives
//!
//! $$\operatorname{var} f(z) \approx k_{zz} - \|H k_{Uz}\|^2,\qquad
//!   H = \operatorname{diag}\!\Bigl(\sqrt{\tfrac{\lambda_r}{\lambda_r + \sigma^2}}\Bigr) V^\top L_{UU}^{-1}$$
//!
//! ($m$ kernel values and $m \cdot r$ multiply-adds per point instead of the exact
//! $O(n^2)$ triangular solve). This plays the role of GPyTorch's LOVE cache (Pleiss et
//! al., 2018): a precomputed factor so that a variance costs a small matrix product; here
//! the test vector is projected on the pivots with the kernel itself rather than by grid
//! interpolation. Rows with $\lambda_r/(\lambda_r+\sigma^2) <$ `variance_drop_rel` are
//! dropped; since $\|\phi\|^2 \le k_{zz}$ they change the variance by at most
//! `variance_drop_rel` $\cdot\,\sigma_f^2$. The error against the exact variance is
//! measured in the tests and the benchmark (`cargo bench --bench gp`), which also times the
//! exact triangular-solve variance (it needs the dense factor, kept with
//! [`super::GpConfig::keep_dense_factor`]).
//!
//! [`GpPredictor`] evaluates a batch (e.g. the 30 points of an MPC horizon, all outputs) in
//! one call into caller buffers, allocating nothing after construction.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use super::GpModel;
use super::cg::LowRank;
use super::kernel::{MAX_DIM, Points, kernel_dot, kernel_row};

/// Kernel values per call from which [`GpModel::predict_mean_into`] splits its points over
/// threads: about 0.2 ms of work, against rayon's few microseconds per task. (An MPC
/// horizon of 30 points and 2 outputs on 4 000 training points is 240 000.)
pub const PARALLEL_MEAN_WORK: usize = 200_000;

/// The low-rank variance cache of one output (standardised units).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct VarianceFactor {
    /// Pivot indices into the training points.
    pub pivots: Vec<usize>,
    /// $H$, row-major `rows x m` with `m = pivots.len()`.
    pub h: Vec<f64>,
}

impl VarianceFactor {
    /// Builds $H$ from the pivoted-Cholesky factor and the (noise + jitter) variance.
    pub fn new(low: &LowRank, sigma2: f64, drop_rel: f64) -> Self {
        let m = low.rank();
        let g = low.gram();
        let gm = MatRef::from_column_major_slice(&g, m, m);
        let (lambda, v) = match gm.self_adjoint_eigen(faer::Side::Lower) {
            Ok(e) => {
                let s = e.S().column_vector();
                ((0..m).map(|i| s[i]).collect::<Vec<f64>>(), e.U().to_owned())
            }
            // The EVD of a small SPD matrix does not fail in practice; without it, fall back
            // to the prior variance (safe: over- rather than under-confident).
            Err(_) => {
                return Self {
                    pivots: low.pivots.clone(),
                    h: Vec::new(),
                };
            }
        };
        let keep: Vec<usize> = (0..m)
            .filter(|&r| {
                let l = lambda[r].max(0.0);
                l / (l + sigma2) > drop_rel
            })
            .collect();
        let rows = keep.len();
        // H^T = L_UU^{-T} V_keep D_keep, column-major m x rows.
        let mut ht = vec![0.0; m * rows];
        for (c, &r) in keep.iter().enumerate() {
            let l = lambda[r].max(0.0);
            let d = (l / (l + sigma2)).sqrt();
            for i in 0..m {
                ht[c * m + i] = v[(i, r)] * d;
            }
        }
        if rows > 0 {
            let l = MatRef::from_column_major_slice(&low.l_uu, m, m);
            let rhs = MatMut::from_column_major_slice_mut(&mut ht, m, rows);
            faer::linalg::triangular_solve::solve_upper_triangular_in_place(
                l.transpose(),
                rhs,
                Par::Seq,
            );
        }
        // Column-major m x rows is row-major rows x m: row r of H is column r of H^T.
        Self {
            pivots: low.pivots.clone(),
            h: ht,
        }
    }

    /// Rows kept.
    pub fn rows(&self) -> usize {
        if self.pivots.is_empty() {
            0
        } else {
            self.h.len() / self.pivots.len()
        }
    }
}

/// Everything prediction needs for one output, derived from the stored model.
#[derive(Debug, Clone)]
pub(crate) struct OutputCache {
    /// Training inputs divided by the length scales.
    pub xs: Points,
    /// Pivot inputs divided by the length scales.
    pub xu: Points,
    /// Signal variance (standardised).
    pub sf2: f64,
}

/// `out[p] = |H k_p|^2` for the `p` points in `ku` (row-major `p x m`), through one matrix
/// product into `g` (at least `rows * p`). As a product, `H` is read once per batch;
/// hand-written per-point dot products of the 300 x 300 factor took 0.5 ms per output for
/// 30 points, most of the predict time. The product is formed transposed,
/// $G^\top = K H^\top$ (the batch as its rows): faer runs that 30 x 300 x 300 product in
/// 75 µs against 100 µs for $H K^\top$ on this machine.
fn quad_forms(h: &[f64], m: usize, ku: &[f64], g: &mut [f64], out: &mut [f64]) {
    let p = out.len();
    out.fill(0.0);
    let rows = h.len().checked_div(m).unwrap_or(0);
    if rows == 0 {
        return;
    }
    // Row-major `rows x m` H is column-major `m x rows` H^T.
    let kt = MatRef::from_row_major_slice(&ku[..p * m], p, m);
    let ht = MatRef::from_column_major_slice(h, m, rows);
    let gm = MatMut::from_column_major_slice_mut(&mut g[..rows * p], p, rows);
    faer::linalg::matmul::matmul(gm, Accum::Replace, kt, ht, 1.0, Par::Seq);
    for col in g[..rows * p].chunks_exact(p) {
        for (o, v) in out.iter_mut().zip(col) {
            *o += v * v;
        }
    }
}

/// Standardises a query row and divides it by the length scales.
#[inline]
fn scale_query(model: &GpModel, z: &[f64], ls: &[f64], out: &mut [f64; MAX_DIM]) -> bool {
    let mut finite = true;
    for d in 0..z.len() {
        let v = (z[d] - model.scaling.mean[d]) / model.scaling.std[d] / ls[d];
        finite &= v.is_finite();
        out[d] = v;
    }
    finite
}

/// Mean and latent variance of one output at several points (original units).
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Posterior mean, one per output.
    pub mean: Vec<f64>,
    /// Posterior variance of the latent function (no observation noise), one per output.
    pub variance: Vec<f64>,
    /// Observation-noise variance, one per output (add it for the predictive variance of a
    /// new measurement).
    pub noise_variance: Vec<f64>,
}

/// Predictions for a table of points, by output.
#[derive(Debug, Clone, PartialEq)]
pub struct TablePrediction {
    /// `mean[o][i]`: mean of output `o` at point `i`.
    pub mean: Vec<Vec<f64>>,
    /// `variance[o][i]`: latent variance.
    pub variance: Vec<Vec<f64>>,
    /// Noise variance per output.
    pub noise_variance: Vec<f64>,
}

impl GpModel {
    fn mean_one(&self, o: usize, z: &[f64]) -> f64 {
        let out = &self.outputs[o];
        let cache = &self.caches[o];
        let mut a = [0.0; MAX_DIM];
        if !scale_query(self, z, &out.hyper.length_scales, &mut a) {
            return f64::NAN;
        }
        out.y_mean + out.y_std * kernel_dot(&a, &cache.xs, 0, cache.sf2, &out.alpha)
    }

    fn variance_one(&self, o: usize, z: &[f64], ku: &mut [f64]) -> f64 {
        let out = &self.outputs[o];
        let cache = &self.caches[o];
        let mut a = [0.0; MAX_DIM];
        if !scale_query(self, z, &out.hyper.length_scales, &mut a) {
            return f64::NAN;
        }
        let m = out.variance.pivots.len();
        kernel_row(&a, &cache.xu, 0, cache.sf2, &mut ku[..m]);
        let mut q = [0.0];
        let mut g = vec![0.0; out.variance.rows()];
        quad_forms(&out.variance.h, m, &ku[..m], &mut g, &mut q);
        out.y_std * out.y_std * (cache.sf2 - q[0]).max(0.0)
    }

    /// Posterior mean of every output at one point `z` (original units, one value per
    /// feature in [`GpModel::feature_names`] order). A non-finite `z` gives NaN.
    #[track_caller]
    pub fn predict_mean(&self, z: &[f64]) -> Vec<f64> {
        assert_eq!(z.len(), self.n_features(), "one value per feature");
        (0..self.outputs.len())
            .map(|o| self.mean_one(o, z))
            .collect()
    }

    /// Posterior means of `p` points given row-major in `z_rows` (`p * n_features`), written
    /// row-major into `out` (`p * n_outputs`, `out[i * n_outputs + o]`). Allocates nothing
    /// when run on one thread. Above [`PARALLEL_MEAN_WORK`] kernel values the points are
    /// split over rayon's workers; each mean is computed exactly as on one thread, so the
    /// numbers do not change.
    #[track_caller]
    pub fn predict_mean_into(&self, z_rows: &[f64], out: &mut [f64]) {
        let d = self.n_features();
        let k = self.outputs.len();
        assert_eq!(z_rows.len() % d, 0, "z_rows holds whole rows");
        assert_eq!(
            out.len(),
            z_rows.len() / d * k,
            "out holds one value per point and output"
        );
        let one = |(z, o): (&[f64], &mut [f64])| {
            for (j, v) in o.iter_mut().enumerate() {
                *v = self.mean_one(j, z);
            }
        };
        let p = z_rows.len() / d;
        if p > 1 && p * k * self.n_train() >= PARALLEL_MEAN_WORK {
            z_rows
                .par_chunks_exact(d)
                .zip(out.par_chunks_exact_mut(k))
                .with_max_len(p.div_ceil(rayon::current_num_threads()))
                .for_each(one);
        } else {
            z_rows
                .chunks_exact(d)
                .zip(out.chunks_exact_mut(k))
                .for_each(one);
        }
    }

    /// Mean and latent variance of every output at one point.
    #[track_caller]
    pub fn predict(&self, z: &[f64]) -> Prediction {
        assert_eq!(z.len(), self.n_features(), "one value per feature");
        let mut ku = vec![0.0; self.max_rank()];
        Prediction {
            mean: (0..self.outputs.len())
                .map(|o| self.mean_one(o, z))
                .collect(),
            variance: (0..self.outputs.len())
                .map(|o| self.variance_one(o, z, &mut ku))
                .collect(),
            noise_variance: self.noise_variances(),
        }
    }

    /// Observation-noise variance per output (original units).
    pub fn noise_variances(&self) -> Vec<f64> {
        self.outputs
            .iter()
            .map(|o| o.hyper.noise_var() * o.y_std * o.y_std)
            .collect()
    }

    /// The first feature of the query row `z` that cannot be standardised (its value, or its
    /// distance from the training mean in length scales, is not finite): predictions there
    /// are NaN. `None` when the row is usable.
    pub fn unusable_feature(&self, z: &[f64]) -> Option<usize> {
        let mut a = [0.0; MAX_DIM];
        for o in &self.outputs {
            if !scale_query(self, z, &o.hyper.length_scales, &mut a) {
                return (0..z.len()).find(|&d| !a[d].is_finite());
            }
        }
        None
    }

    /// Mean and standard deviation of each feature of the training data (data units).
    pub fn feature_scaling(&self) -> (&[f64], &[f64]) {
        (&self.scaling.mean, &self.scaling.std)
    }

    fn max_rank(&self) -> usize {
        self.outputs
            .iter()
            .map(|o| o.variance.pivots.len())
            .max()
            .unwrap_or(0)
    }

    /// Mean and latent variance at every row of a table given by columns (one `Vec` per
    /// feature), in parallel over rows.
    #[track_caller]
    pub fn predict_table(&self, features: &[Vec<f64>]) -> TablePrediction {
        assert_eq!(features.len(), self.n_features(), "one column per feature");
        let n = features.first().map_or(0, |c| c.len());
        let k = self.outputs.len();
        let rows: Vec<(Vec<f64>, Vec<f64>)> = (0..n)
            .into_par_iter()
            .map_init(
                || (vec![0.0; self.n_features()], vec![0.0; self.max_rank()]),
                |(z, ku), i| {
                    for (zd, c) in z.iter_mut().zip(features) {
                        *zd = c[i];
                    }
                    let mean = (0..k).map(|o| self.mean_one(o, z)).collect();
                    let var = (0..k).map(|o| self.variance_one(o, z, ku)).collect();
                    (mean, var)
                },
            )
            .collect();
        TablePrediction {
            mean: (0..k)
                .map(|o| rows.iter().map(|r| r.0[o]).collect())
                .collect(),
            variance: (0..k)
                .map(|o| rows.iter().map(|r| r.1[o]).collect())
                .collect(),
            noise_variance: self.noise_variances(),
        }
    }

    /// Exact latent variance $k_{zz} - \|L^{-1} k_{Xz}\|^2$ by triangular solves with the
    /// dense Cholesky factor, for rows of `z_rows`; `None` unless the model was built on the
    /// dense path with [`super::GpConfig::keep_dense_factor`]. Output `[point][output]`.
    /// Costs $O(n^2)$ per point: for checks and benchmarks, not for control loops.
    pub fn predict_exact_variance(&self, z_rows: &[f64]) -> Option<Vec<f64>> {
        let d = self.n_features();
        let p = z_rows.len() / d;
        let k = self.outputs.len();
        let mut out = vec![0.0; p * k];
        for (o, (model, cache)) in self.outputs.iter().zip(&self.caches).enumerate() {
            let l = self.dense_factors.get(o)?.as_ref()?;
            let n = cache.xs.n();
            let mut kz = vec![0.0; n * p];
            for (i, z) in z_rows.chunks_exact(d).enumerate() {
                let mut a = [0.0; MAX_DIM];
                scale_query(self, z, &model.hyper.length_scales, &mut a);
                kernel_row(&a, &cache.xs, 0, cache.sf2, &mut kz[i * n..(i + 1) * n]);
            }
            let lm = MatRef::from_column_major_slice(l, n, n);
            faer::linalg::triangular_solve::solve_lower_triangular_in_place(
                lm,
                MatMut::from_column_major_slice_mut(&mut kz, n, p),
                Par::rayon(0),
            );
            for i in 0..p {
                let q: f64 = kz[i * n..(i + 1) * n].iter().map(|v| v * v).sum();
                out[i * k + o] = model.y_std * model.y_std * (cache.sf2 - q).max(0.0);
            }
        }
        Some(out)
    }

    /// A batched predictor with buffers for up to `max_batch` points per call.
    pub fn predictor(&self, max_batch: usize) -> GpPredictor<'_> {
        let max_batch = max_batch.max(1);
        GpPredictor {
            model: self,
            max_batch,
            scratch: self
                .outputs
                .iter()
                .map(|o| Scratch {
                    ku: vec![0.0; max_batch * o.variance.pivots.len()],
                    g: vec![0.0; max_batch * o.variance.rows()],
                    quad: vec![0.0; max_batch],
                    mean: vec![0.0; max_batch],
                })
                .collect(),
            parallel: false,
        }
    }
}

/// Batched mean and variance for a fixed model, without allocation per call.
///
/// ```no_run
/// # fn demo(model: &pitwall::gp::GpModel) {
/// let mut pred = model.predictor(30);
/// let z = vec![0.0; 30 * model.n_features()]; // 30 rows, row-major
/// let mut mean = vec![0.0; 30 * model.n_outputs()];
/// let mut var = vec![0.0; 30 * model.n_outputs()];
/// pred.predict_into(&z, &mut mean, &mut var); // mean[i * n_outputs + o]
/// # }
/// ```
pub struct GpPredictor<'a> {
    model: &'a GpModel,
    max_batch: usize,
    scratch: Vec<Scratch>,
    parallel: bool,
}

/// Per-output buffers of a [`GpPredictor`].
struct Scratch {
    /// Kernel values at the pivots, row-major `max_batch x m`.
    ku: Vec<f64>,
    /// $(H k_{Uz})^\top$, column-major `p x rows` for a batch of `p` points.
    g: Vec<f64>,
    /// $\|H k_{Uz}\|^2$ per point.
    quad: Vec<f64>,
    /// Means per point.
    mean: Vec<f64>,
}

/// Kernel values at the pivots for `p` points into `ku` (row-major `p x m`) and means into
/// `mean`, for one output.
fn batch_one(model: &GpModel, o: usize, z_rows: &[f64], s: &mut Scratch, want_var: bool) {
    let Scratch { ku, g, quad, mean } = s;
    let out = &model.outputs[o];
    let cache = &model.caches[o];
    let d = model.n_features();
    let m = out.variance.pivots.len();
    let p = z_rows.len() / d;
    for (i, z) in z_rows.chunks_exact(d).enumerate() {
        let mut a = [0.0; MAX_DIM];
        if !scale_query(model, z, &out.hyper.length_scales, &mut a) {
            mean[i] = f64::NAN;
            ku[i * m..(i + 1) * m].fill(f64::NAN);
            continue;
        }
        mean[i] = out.y_mean + out.y_std * kernel_dot(&a, &cache.xs, 0, cache.sf2, &out.alpha);
        if want_var {
            kernel_row(&a, &cache.xu, 0, cache.sf2, &mut ku[i * m..(i + 1) * m]);
        }
    }
    if want_var {
        quad_forms(&out.variance.h, m, &ku[..p * m], g, &mut quad[..p]);
    }
}

impl GpPredictor<'_> {
    /// Runs the outputs on separate rayon workers (worth it from a few thousand training
    /// points on; rayon's job queue may then allocate).
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    /// Means only, `out[i * n_outputs + o]`.
    #[track_caller]
    pub fn predict_mean_into(&mut self, z_rows: &[f64], out: &mut [f64]) {
        self.run(z_rows, out, None);
    }

    /// Means and latent variances (original units), both `[i * n_outputs + o]`.
    #[track_caller]
    pub fn predict_into(&mut self, z_rows: &[f64], mean: &mut [f64], var: &mut [f64]) {
        self.run(z_rows, mean, Some(var));
    }

    #[track_caller]
    fn run(&mut self, z_rows: &[f64], mean_out: &mut [f64], mut var_out: Option<&mut [f64]>) {
        let d = self.model.n_features();
        let k = self.model.n_outputs();
        assert_eq!(z_rows.len() % d, 0, "z_rows holds whole rows");
        let p_all = z_rows.len() / d;
        assert_eq!(
            mean_out.len(),
            p_all * k,
            "mean holds one value per point and output"
        );
        if let Some(v) = var_out.as_deref() {
            assert_eq!(
                v.len(),
                p_all * k,
                "var holds one value per point and output"
            );
        }
        let want_var = var_out.is_some();
        let model = self.model;
        let mut start = 0;
        while start < p_all {
            let p = (p_all - start).min(self.max_batch);
            let zr = &z_rows[start * d..(start + p) * d];
            if self.parallel {
                self.scratch
                    .par_iter_mut()
                    .enumerate()
                    .for_each(|(o, s)| batch_one(model, o, zr, s, want_var));
            } else {
                for (o, s) in self.scratch.iter_mut().enumerate() {
                    batch_one(model, o, zr, s, want_var);
                }
            }
            for o in 0..k {
                let out = &model.outputs[o];
                let sf2 = model.caches[o].sf2;
                let s = &self.scratch[o];
                for i in 0..p {
                    mean_out[(start + i) * k + o] = s.mean[i];
                    if let Some(v) = var_out.as_deref_mut() {
                        let q = s.quad[i];
                        v[(start + i) * k + o] = if q.is_nan() || s.mean[i].is_nan() {
                            f64::NAN
                        } else {
                            out.y_std * out.y_std * (sf2 - q).max(0.0)
                        };
                    }
                }
            }
            start += p;
        }
    }
}
