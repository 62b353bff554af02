//! Gaussian-process regression: exact ARD-RBF GPs, marginal-likelihood hyperparameters,
//! scalable posterior solves, fast batched prediction, and the `.gp` model artefact.
//!
//! **Owns.** Fitting compensation functions $g_a(z)$ (the paper's eq. 3–5): one independent
//! GP per output (e.g. `dvy`, `dyaw_rate`) over a shared feature vector
//! (e.g. $z = [v_y, r, \delta]$).
//!
//! **Input.** Feature columns and output columns (one `Vec<f64>` per column, equal lengths)
//! plus their names and a [`GpConfig`]. **Output.** A [`GpModel`] (saved as JSON, schema
//! `pitwall.gp.model`, see [`io`]) and a [`FitReport`].
//!
//! **Maths.** Features and outputs are z-scored on the training set and the transform is
//! stored. Per output, with the kernel of [`kernel`],
//! $\mu(z) = k_{zX}^\top (K + \sigma_n^2 I)^{-1} y$ and
//! $\operatorname{var} f(z) = k_{zz} - k_{zX}^\top (K + \sigma_n^2 I)^{-1} k_{zX}$.
//! Hyperparameters maximise the log marginal likelihood on a seeded random subset of at most
//! `max_hyper` points ([`hyper`]); the posterior conditions on all points, by dense faer
//! Cholesky ([`posterior`]) or by preconditioned CG ([`cg`]) for large $n$;
//! prediction uses cached weights and a low-rank variance factor ([`predict`]).
//!
//! **Iterative use.** [`GpModel::refit_posterior`] keeps hyperparameters and standardisation
//! and conditions on new data; when the new data extend the old (same leading rows) the CG
//! path starts from the old weights. [`GpModel::fit_warm`] re-tunes hyperparameters
//! starting from a previous model's.

pub mod cg;
mod error;
pub mod hyper;
pub mod io;
pub mod kernel;
pub mod posterior;
pub mod predict;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

pub use error::GpError;
pub use hyper::{HyperReport, StageReport, StartReport};
pub use kernel::Hyperparameters;
pub use posterior::PosteriorReport;
pub use predict::{GpPredictor, Prediction, TablePrediction};

use kernel::{MAX_DIM, Points};
use predict::{OutputCache, VarianceFactor};

/// Which linear solver conditions the posterior.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Solver {
    /// Dense Cholesky up to `cholesky_max_n` points, CG above.
    Auto,
    /// Dense faer Cholesky ($8 n^2$ bytes, $n^3/3$ flops).
    Cholesky,
    /// Preconditioned conjugate gradients: on the stored Gram triangle when it fits in
    /// `cg_store_gib`, else matrix-free ($O(n m)$ memory).
    Cg,
}

/// How much diagonal jitter to try when the Gram matrix is numerically indefinite
/// (relative to the signal variance $\sigma_f^2$).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct JitterPolicy {
    /// First jitter tried (1e-10).
    pub start_rel: f64,
    /// Growth factor between tries (10).
    pub factor: f64,
    /// Largest jitter before giving up (1e-4).
    pub max_rel: f64,
}

impl Default for JitterPolicy {
    fn default() -> Self {
        Self {
            start_rel: 1e-10,
            factor: 10.0,
            max_rel: 1e-4,
        }
    }
}

/// Settings of a GP fit. Units: "standardised" means after z-scoring features and outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GpConfig {
    /// Largest random subset the hyperparameters are tuned on (4000, the paper's).
    pub max_hyper: usize,
    /// Random restarts of the hyperparameter search besides the default start (4).
    pub restarts: usize,
    /// Seed of the subset, the restarts and the pivot pool (0).
    pub seed: u64,
    /// Subset size on which all restarts run before the best is polished (500).
    pub screen_n: usize,
    /// L-BFGS iteration limit per restart on the screening subset (100).
    pub max_iters_screen: u64,
    /// L-BFGS iteration limit of each polishing stage (30).
    pub max_iters_polish: u64,
    /// L-BFGS stops when the gradient norm of $-\log p / n$ is below this (1e-4).
    pub tol_grad: f64,
    /// ... or when $-\log p / n$ changes by less than this between iterations (1e-10).
    pub tol_cost: f64,
    /// Floor of the noise variance, standardised (1e-6, i.e. noise std >= 0.1 % of the
    /// output's std).
    pub noise_var_min: f64,
    /// Posterior solver (`auto`).
    pub solver: Solver,
    /// Largest `n` for which `auto` picks the dense Cholesky (4096).
    pub cholesky_max_n: usize,
    /// Memory limit of the dense path in GiB (8).
    pub max_dense_gib: f64,
    /// Largest Gram matrix the CG path stores, in GiB ($8 n^2$ bytes; 4, i.e. up to 23 170
    /// points): its products then read memory instead of recomputing kernel values, about
    /// six times faster. Above it, and at 0, CG is matrix-free.
    pub cg_store_gib: f64,
    /// CG stops at this relative residual $\|y - \hat K\alpha\|/\|y\|$ (1e-10).
    pub cg_tol_rel: f64,
    /// CG iteration limit (500).
    pub cg_max_iters: usize,
    /// Pivoted Cholesky stops when the largest remaining prior variance is below this
    /// fraction of $\sigma_f^2$ (1e-9; at 1e-8 the low-rank variance missed 1e-4 relative
    /// agreement with the exact one on the 5000-point test).
    pub lowrank_tol_rel: f64,
    /// ... or at this rank (512).
    pub lowrank_max_rank: usize,
    /// Points the pivots are chosen from (a seeded random pool; 4096).
    pub pivot_pool: usize,
    /// Variance-factor rows whose weight $\lambda/(\lambda+\sigma^2)$ is below this are
    /// dropped; bounds the variance error by this fraction of $\sigma_f^2$ (1e-9).
    pub variance_drop_rel: f64,
    /// Jitter escalation.
    pub jitter: JitterPolicy,
    /// Z-score features and outputs (true). Off only for tests with known units.
    pub standardise: bool,
    /// Fewest rows a fit accepts (10).
    pub min_rows: usize,
    /// Keep the dense Cholesky factor in memory for [`GpModel::predict_exact_variance`]
    /// (false; costs $8 n^2$ bytes per output and is never saved).
    pub keep_dense_factor: bool,
}

impl Default for GpConfig {
    fn default() -> Self {
        Self {
            max_hyper: 4000,
            restarts: 4,
            seed: 0,
            screen_n: 500,
            max_iters_screen: 100,
            max_iters_polish: 30,
            tol_grad: 1e-4,
            tol_cost: 1e-10,
            noise_var_min: 1e-6,
            solver: Solver::Auto,
            cholesky_max_n: 4096,
            max_dense_gib: 8.0,
            cg_store_gib: 4.0,
            cg_tol_rel: 1e-10,
            cg_max_iters: 500,
            lowrank_tol_rel: 1e-9,
            lowrank_max_rank: 512,
            pivot_pool: 4096,
            variance_drop_rel: 1e-9,
            jitter: JitterPolicy::default(),
            standardise: true,
            min_rows: 10,
            keep_dense_factor: false,
        }
    }
}

impl GpConfig {
    /// Checks every setting's range.
    pub fn validate(&self) -> Result<(), GpError> {
        let bad = |field: &'static str, message: &str| {
            Err(GpError::InvalidConfig {
                field,
                message: message.into(),
            })
        };
        if self.max_hyper < 2 {
            return bad("max_hyper", "must be at least 2 (the paper uses 4000)");
        }
        // Each restart is a full L-BFGS search on the screening subset: past a few dozen
        // they cost minutes and find the same optimum (the default is 4).
        if self.restarts > MAX_RESTARTS {
            return bad(
                "restarts",
                "must be at most 64 random starts (default 4); more find the same optimum",
            );
        }
        if self.screen_n < 2 {
            return bad("screen_n", "must be at least 2 (default 500)");
        }
        if self.max_iters_screen == 0 || self.max_iters_polish == 0 {
            return bad("max_iters_screen", "iteration limits must be positive");
        }
        if !(self.tol_grad > 0.0) || !(self.tol_cost >= 0.0) {
            return bad(
                "tol_grad",
                "tolerances must be positive (tol_grad) and non-negative (tol_cost)",
            );
        }
        if !(self.noise_var_min > 0.0 && self.noise_var_min < 1.0) {
            return bad(
                "noise_var_min",
                "must be in (0, 1) standardised units (default 1e-6)",
            );
        }
        if !(self.max_dense_gib > 0.0) {
            return bad("max_dense_gib", "must be positive");
        }
        if !(self.cg_store_gib >= 0.0 && self.cg_store_gib.is_finite()) {
            return bad(
                "cg_store_gib",
                "must be 0 (matrix-free CG) or a positive size in GiB",
            );
        }
        if !(self.cg_tol_rel > 0.0 && self.cg_tol_rel < 1.0) || self.cg_max_iters == 0 {
            return bad("cg_tol_rel", "must be in (0, 1) with cg_max_iters >= 1");
        }
        if !(self.lowrank_tol_rel >= 0.0 && self.lowrank_tol_rel < 1.0)
            || self.lowrank_max_rank == 0
        {
            return bad(
                "lowrank_tol_rel",
                "must be in [0, 1) with lowrank_max_rank >= 1",
            );
        }
        if self.pivot_pool == 0 {
            return bad("pivot_pool", "must be at least 1");
        }
        if !(self.variance_drop_rel >= 0.0 && self.variance_drop_rel < 1.0) {
            return bad("variance_drop_rel", "must be in [0, 1)");
        }
        let j = &self.jitter;
        if !(j.start_rel > 0.0 && j.factor > 1.0 && j.max_rel >= j.start_rel) {
            return bad(
                "jitter",
                "need start_rel > 0, factor > 1 and max_rel >= start_rel",
            );
        }
        if self.min_rows == 0 {
            return bad("min_rows", "must be at least 1");
        }
        Ok(())
    }
}

/// Largest number of random restarts of the hyperparameter search.
pub const MAX_RESTARTS: usize = 64;

/// Names of the feature and output columns.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct GpNames {
    /// Feature names, in the order of the feature columns.
    pub features: Vec<String>,
    /// Output names, in the order of the output columns.
    pub outputs: Vec<String>,
}

impl GpNames {
    /// Names from string slices.
    pub fn new(features: &[&str], outputs: &[&str]) -> Self {
        Self {
            features: features.iter().map(|s| s.to_string()).collect(),
            outputs: outputs.iter().map(|s| s.to_string()).collect(),
        }
    }
}

/// Affine standardisation of the features: $z_s = (z - \text{mean}) / \text{std}$.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Scaling {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

/// One output's GP (standardised units inside).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct OutputGp {
    pub name: String,
    pub y_mean: f64,
    pub y_std: f64,
    pub hyper: Hyperparameters,
    /// On the hyperparameter subset, original units; `None` when hyperparameters were given.
    pub log_marginal_likelihood: Option<f64>,
    pub alpha: Vec<f64>,
    pub variance: VarianceFactor,
    pub posterior: PosteriorReport,
    /// Curvature the hyperparameter search ended with (see [`hyper::HyperFit::hessian`]); a
    /// warm refit starts from it.
    pub hyper_hessian: Option<Vec<f64>>,
}

/// A fitted multi-output GP: independent GPs sharing one feature vector.
#[derive(Debug, Clone)]
pub struct GpModel {
    pub(crate) feature_names: Vec<String>,
    pub(crate) scaling: Scaling,
    /// Standardised training inputs.
    pub(crate) train: Points,
    pub(crate) outputs: Vec<OutputGp>,
    pub(crate) caches: Vec<OutputCache>,
    pub(crate) dense_factors: Vec<Option<Arc<Vec<f64>>>>,
    pub(crate) config: GpConfig,
    /// Free-form provenance saved with the model (e.g. held-out laps, source table).
    pub metadata: BTreeMap<String, serde_json::Value>,
}

/// Everything about one output's fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputReport {
    /// Output name.
    pub name: String,
    /// Hyperparameters in the data's units.
    pub hyperparameters: Hyperparameters,
    /// Hyperparameters in standardised units (what the model stores).
    pub hyperparameters_standardised: Hyperparameters,
    /// Log marginal likelihood of the hyperparameter subset (data units), when fitted.
    pub log_marginal_likelihood: Option<f64>,
    /// The hyperparameter search, when one ran.
    pub hyper: Option<HyperReport>,
    /// The posterior build.
    pub posterior: PosteriorReport,
}

/// What a fit did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// Training points conditioned on.
    pub n_train: usize,
    /// Points the hyperparameters were tuned on (0 when they were given).
    pub n_hyper: usize,
    /// Wall time of the whole fit (s).
    pub fit_seconds: f64,
    /// Of which hyperparameter search (s).
    pub hyper_seconds: f64,
    /// Of which posterior builds (s).
    pub posterior_seconds: f64,
    /// Per output.
    pub outputs: Vec<OutputReport>,
    /// Jitter, non-converged CG and similar notes.
    pub warnings: Vec<String>,
}

/// Checked, standardised training data.
struct Prepared {
    x: Points,
    y: Vec<Vec<f64>>,
    scaling: Scaling,
    y_scaling: Vec<(f64, f64)>,
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

#[track_caller]
fn check_columns(
    features: &[Vec<f64>],
    outputs: &[Vec<f64>],
    names: &GpNames,
    config: &GpConfig,
) -> Result<usize, GpError> {
    assert_eq!(
        features.len(),
        names.features.len(),
        "one name per feature column"
    );
    assert_eq!(
        outputs.len(),
        names.outputs.len(),
        "one name per output column"
    );
    assert!(
        !features.is_empty() && !outputs.is_empty(),
        "at least one feature and one output"
    );
    let n = features[0].len();
    assert!(
        features.iter().chain(outputs).all(|c| c.len() == n),
        "columns of equal length"
    );
    if features.len() > MAX_DIM {
        return Err(GpError::InvalidConfig {
            field: "features",
            message: format!(
                "{} features; at most {MAX_DIM} are supported: select fewer",
                features.len()
            ),
        });
    }
    let mut seen = std::collections::BTreeSet::new();
    for name in names.features.iter().chain(&names.outputs) {
        if !seen.insert(name) {
            return Err(GpError::InvalidConfig {
                field: "names",
                message: format!("column `{name}` is listed twice"),
            });
        }
    }
    if n < config.min_rows {
        return Err(GpError::TooFewRows {
            context: "training data".into(),
            rows: n,
            min: config.min_rows,
        });
    }
    for (col, name) in features
        .iter()
        .zip(&names.features)
        .chain(outputs.iter().zip(&names.outputs))
    {
        if let Some((row, &value)) = col.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(GpError::NonFinite {
                context: "training data".into(),
                column: name.clone(),
                row,
                value,
            });
        }
        let (mean, std) = mean_std(col);
        if !(mean.is_finite() && std.is_finite())
            && let Some((row, &value)) = col
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        {
            return Err(GpError::Overflow {
                context: "training data".into(),
                column: name.clone(),
                row,
                value,
            });
        }
    }
    Ok(n)
}

fn prepare(
    features: &[Vec<f64>],
    outputs: &[Vec<f64>],
    names: &GpNames,
    config: &GpConfig,
    scaling: Option<&Scaling>,
    y_scaling: Option<Vec<(f64, f64)>>,
) -> Result<Prepared, GpError> {
    check_columns(features, outputs, names, config)?;
    let constant = |name: &str, value: f64| GpError::Constant {
        context: "training data".into(),
        column: name.to_string(),
        value,
    };
    let scaling = match scaling {
        Some(s) => s.clone(),
        None if config.standardise => {
            let mut s = Scaling {
                mean: vec![],
                std: vec![],
            };
            for (c, name) in features.iter().zip(&names.features) {
                let (m, sd) = mean_std(c);
                if !(sd > 1e-12 * m.abs().max(1e-300)) {
                    return Err(constant(name, c[0]));
                }
                s.mean.push(m);
                s.std.push(sd);
            }
            s
        }
        None => Scaling {
            mean: vec![0.0; features.len()],
            std: vec![1.0; features.len()],
        },
    };
    let y_scaling = match y_scaling {
        Some(v) => v,
        None => {
            let mut v = Vec::new();
            for (c, name) in outputs.iter().zip(&names.outputs) {
                if config.standardise {
                    let (m, sd) = mean_std(c);
                    if !(sd > 1e-12 * m.abs().max(1e-300)) {
                        return Err(constant(name, c[0]));
                    }
                    v.push((m, sd));
                } else {
                    v.push((0.0, 1.0));
                }
            }
            v
        }
    };
    let x = Points::new(
        features
            .iter()
            .enumerate()
            .map(|(d, c)| {
                c.iter()
                    .map(|v| (v - scaling.mean[d]) / scaling.std[d])
                    .collect()
            })
            .collect(),
    );
    let y = outputs
        .iter()
        .zip(&y_scaling)
        .map(|(c, (m, s))| c.iter().map(|v| (v - m) / s).collect())
        .collect();
    Ok(Prepared {
        x,
        y,
        scaling,
        y_scaling,
    })
}

/// The seeded order of the training points: its prefixes are the hyperparameter subsets and
/// the pivot pool.
///
/// Point `i` is placed by the `i`-th draw of the seeded generator (ties by index), not by a
/// shuffle of all `n` points, so the order is a uniformly random permutation whose
/// restriction to the first `m` points is the order for `m` points. When laps are appended
/// to the data (the experiment's growing set, with the same seed), a prefix of the new order
/// is the old prefix with some of its points displaced by new ones: each refit's subset is
/// still a uniform random subset of all points, but mostly the previous fit's, so a warm
/// hyperparameter refit starts near its optimum.
fn seeded_order(n: usize, seed: u64) -> Vec<usize> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut keyed: Vec<(u64, usize)> = (0..n).map(|i| (rng.random::<u64>(), i)).collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// How each output's hyperparameters are obtained.
enum HyperSource<'a> {
    /// Search from the default and random starts.
    Search,
    /// Search from these (standardised units), with the curvature each previous search
    /// ended with, when known.
    Warm(Vec<(Hyperparameters, Option<Vec<f64>>)>),
    /// Use these (standardised units), no search.
    Fixed(&'a [Hyperparameters], Vec<Option<f64>>),
}

impl GpModel {
    /// Fits hyperparameters and posterior for every output.
    ///
    /// `features[d]` is the column of feature `d` and `outputs[o]` that of output `o` (all of
    /// equal length); `names` names them in the same order.
    pub fn fit(
        features: &[Vec<f64>],
        outputs: &[Vec<f64>],
        names: &GpNames,
        config: &GpConfig,
    ) -> Result<(GpModel, FitReport), GpError> {
        Self::fit_with_progress(features, outputs, names, config, &|_| {})
    }

    /// [`GpModel::fit`] calling `progress` before each stage ("`dvy`: hyperparameters",
    /// "`dvy`: posterior"; two calls per output), e.g. to move a progress bar.
    pub fn fit_with_progress(
        features: &[Vec<f64>],
        outputs: &[Vec<f64>],
        names: &GpNames,
        config: &GpConfig,
        progress: &dyn Fn(&str),
    ) -> Result<(GpModel, FitReport), GpError> {
        config.validate()?;
        let data = prepare(features, outputs, names, config, None, None)?;
        Self::build(data, names, config, HyperSource::Search, None, progress)
    }

    /// Like [`GpModel::fit`] on new data, but the hyperparameter search starts from this
    /// model's hyperparameters (converted to the new data's standardisation) instead of the
    /// default and random starts. Names come from this model.
    pub fn fit_warm(
        &self,
        features: &[Vec<f64>],
        outputs: &[Vec<f64>],
        config: &GpConfig,
    ) -> Result<(GpModel, FitReport), GpError> {
        config.validate()?;
        let names = self.names();
        let data = prepare(features, outputs, &names, config, None, None)?;
        let warm = self
            .outputs
            .iter()
            .zip(&data.y_scaling)
            .map(|(o, (_, ys))| {
                let h = o
                    .hyper
                    .to_original_units(&self.scaling.std, o.y_std)
                    .from_original_units(&data.scaling.std, *ys);
                (h, o.hyper_hessian.clone())
            })
            .collect();
        Self::build(data, &names, config, HyperSource::Warm(warm), None, &|_| {})
    }

    /// A posterior with given hyperparameters (data units, one per output), no search.
    pub fn condition(
        features: &[Vec<f64>],
        outputs: &[Vec<f64>],
        names: &GpNames,
        hyperparameters: &[Hyperparameters],
        config: &GpConfig,
    ) -> Result<(GpModel, FitReport), GpError> {
        config.validate()?;
        assert_eq!(
            hyperparameters.len(),
            outputs.len(),
            "one set of hyperparameters per output"
        );
        let data = prepare(features, outputs, names, config, None, None)?;
        let std: Vec<Hyperparameters> = hyperparameters
            .iter()
            .zip(&data.y_scaling)
            .map(|(h, (_, ys))| h.from_original_units(&data.scaling.std, *ys))
            .collect();
        let lml = vec![None; std.len()];
        Self::build(
            data,
            names,
            config,
            HyperSource::Fixed(&std, lml),
            None,
            &|_| {},
        )
    }

    /// A new posterior on `features`/`outputs` (all data, typically the old plus new laps)
    /// with this model's hyperparameters, standardisation and settings.
    ///
    /// Cost: the dense path refactors ($n^3/3$); the CG path (used above
    /// `cholesky_max_n` points) needs a few kernel products of $n^2/2$ values, and when the
    /// first rows of the new data are this model's training inputs it starts from the old
    /// weights padded with zeros, so the initial residual is only the new points' prediction
    /// error. This is the choice for the lap-by-lap experiment (about 18 000 points): no
    /// $n^3$ work at all; see `cargo bench --bench gp` for the measured time.
    pub fn refit_posterior(
        &self,
        features: &[Vec<f64>],
        outputs: &[Vec<f64>],
    ) -> Result<(GpModel, FitReport), GpError> {
        self.refit_posterior_with(features, outputs, &self.config)
    }

    /// [`GpModel::refit_posterior`] with other solver settings.
    pub fn refit_posterior_with(
        &self,
        features: &[Vec<f64>],
        outputs: &[Vec<f64>],
        config: &GpConfig,
    ) -> Result<(GpModel, FitReport), GpError> {
        config.validate()?;
        let names = self.names();
        let y_scaling = self.outputs.iter().map(|o| (o.y_mean, o.y_std)).collect();
        let data = prepare(
            features,
            outputs,
            &names,
            config,
            Some(&self.scaling),
            Some(y_scaling),
        )?;
        // Warm start only when the old training inputs are a prefix of the new ones.
        let n_old = self.train.n();
        let extends = data.x.n() >= n_old
            && data
                .x
                .cols
                .iter()
                .zip(&self.train.cols)
                .all(|(new, old)| new[..n_old] == old[..]);
        let warm: Option<Vec<Vec<f64>>> = extends.then(|| {
            self.outputs
                .iter()
                .map(|o| {
                    let mut a = o.alpha.clone();
                    a.resize(data.x.n(), 0.0);
                    a
                })
                .collect()
        });
        let hyper: Vec<Hyperparameters> = self.outputs.iter().map(|o| o.hyper.clone()).collect();
        let lml = self
            .outputs
            .iter()
            .map(|o| o.log_marginal_likelihood)
            .collect();
        let mut model = Self::build(
            data,
            &names,
            config,
            HyperSource::Fixed(&hyper, lml),
            warm,
            &|_| {},
        )?;
        model.0.metadata = self.metadata.clone();
        Ok(model)
    }

    fn build(
        data: Prepared,
        names: &GpNames,
        config: &GpConfig,
        source: HyperSource<'_>,
        warm_alpha: Option<Vec<Vec<f64>>>,
        progress: &dyn Fn(&str),
    ) -> Result<(GpModel, FitReport), GpError> {
        let t0 = Instant::now();
        let n = data.x.n();
        let order = seeded_order(n, config.seed);
        let mut outputs = Vec::new();
        let mut reports = Vec::new();
        let mut dense = Vec::new();
        let mut warnings = Vec::new();
        let (mut hyper_seconds, mut posterior_seconds) = (0.0, 0.0);
        let mut n_hyper = 0;
        for (o, name) in names.outputs.iter().enumerate() {
            let y = &data.y[o];
            let (ym, ys) = data.y_scaling[o];
            progress(&format!("`{name}`: hyperparameters"));
            let (hyper, lml, hrep, hessian) = match &source {
                HyperSource::Fixed(h, lml) => (h[o].clone(), lml[o], None, None),
                HyperSource::Search | HyperSource::Warm(_) => {
                    let warm = match &source {
                        HyperSource::Warm(w) => Some(hyper::WarmStart {
                            hyper: &w[o].0,
                            hessian: w[o].1.as_deref(),
                        }),
                        _ => None,
                    };
                    let seed = config
                        .seed
                        .wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(o as u64 + 1));
                    let fit = hyper::fit(&data.x, y, &order, config, warm, seed, name)?;
                    hyper_seconds += fit.report.seconds;
                    n_hyper = fit.report.n_hyper;
                    if fit.report.max_jitter > 0.0 {
                        warnings.push(format!(
                            "output `{name}`: some likelihood evaluations needed jitter up to {:.1e}",
                            fit.report.max_jitter
                        ));
                    }
                    // Standardised -> data units: p(y) = p(y_s) / ys^n.
                    let lml = fit.lml_std - fit.report.n_hyper as f64 * ys.ln();
                    (fit.hyper, Some(lml), Some(fit.report), fit.hessian)
                }
            };
            let warm = warm_alpha.as_ref().map(|w| &w[o][..]);
            progress(&format!("`{name}`: posterior"));
            let post = posterior::condition(&data.x, y, &hyper, config, &order, warm, name)?;
            posterior_seconds += post.report.seconds;
            warnings.extend(post.warnings);
            reports.push(OutputReport {
                name: name.clone(),
                hyperparameters: hyper.to_original_units(&data.scaling.std, ys),
                hyperparameters_standardised: hyper.clone(),
                log_marginal_likelihood: lml,
                hyper: hrep,
                posterior: post.report.clone(),
            });
            dense.push(post.dense_factor.map(Arc::new));
            outputs.push(OutputGp {
                name: name.clone(),
                y_mean: ym,
                y_std: ys,
                hyper,
                log_marginal_likelihood: lml,
                alpha: post.alpha,
                variance: post.variance,
                posterior: post.report,
                hyper_hessian: hessian,
            });
        }
        let model = GpModel::from_parts(
            names.features.clone(),
            data.scaling,
            data.x,
            outputs,
            dense,
            config.clone(),
            BTreeMap::new(),
        );
        let report = FitReport {
            n_train: n,
            n_hyper,
            fit_seconds: t0.elapsed().as_secs_f64(),
            hyper_seconds,
            posterior_seconds,
            outputs: reports,
            warnings,
        };
        Ok((model, report))
    }

    pub(crate) fn from_parts(
        feature_names: Vec<String>,
        scaling: Scaling,
        train: Points,
        outputs: Vec<OutputGp>,
        dense_factors: Vec<Option<Arc<Vec<f64>>>>,
        config: GpConfig,
        metadata: BTreeMap<String, serde_json::Value>,
    ) -> Self {
        let caches = outputs
            .iter()
            .map(|o| OutputCache {
                xs: train.scaled(&o.hyper.length_scales),
                xu: train
                    .subset(&o.variance.pivots)
                    .scaled(&o.hyper.length_scales),
                sf2: o.hyper.signal_var(),
            })
            .collect();
        Self {
            feature_names,
            scaling,
            train,
            outputs,
            caches,
            dense_factors,
            config,
            metadata,
        }
    }

    /// Feature and output names.
    pub fn names(&self) -> GpNames {
        GpNames {
            features: self.feature_names.clone(),
            outputs: self.output_names(),
        }
    }

    /// Feature names, in the order predictions expect them.
    pub fn feature_names(&self) -> &[String] {
        &self.feature_names
    }

    /// Output names, in the order predictions return them.
    pub fn output_names(&self) -> Vec<String> {
        self.outputs.iter().map(|o| o.name.clone()).collect()
    }

    /// Number of features.
    pub fn n_features(&self) -> usize {
        self.feature_names.len()
    }

    /// Number of outputs.
    pub fn n_outputs(&self) -> usize {
        self.outputs.len()
    }

    /// Number of training points.
    pub fn n_train(&self) -> usize {
        self.train.n()
    }

    /// Hyperparameters of output `o` in the data's units.
    pub fn hyperparameters(&self, o: usize) -> Hyperparameters {
        let out = &self.outputs[o];
        out.hyper.to_original_units(&self.scaling.std, out.y_std)
    }

    /// Log marginal likelihood of output `o` on its hyperparameter subset (data units).
    pub fn log_marginal_likelihood(&self, o: usize) -> Option<f64> {
        self.outputs[o].log_marginal_likelihood
    }

    /// How output `o`'s posterior was built.
    pub fn posterior_report(&self, o: usize) -> &PosteriorReport {
        &self.outputs[o].posterior
    }

    /// The settings the model was built with (used again by [`GpModel::refit_posterior`]).
    pub fn config(&self) -> &GpConfig {
        &self.config
    }

    /// Training inputs in the data's units, one column per feature.
    pub fn training_features(&self) -> Vec<Vec<f64>> {
        self.train
            .cols
            .iter()
            .enumerate()
            .map(|(d, c)| {
                c.iter()
                    .map(|v| v * self.scaling.std[d] + self.scaling.mean[d])
                    .collect()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, StandardNormal};

    /// The seeded order is a permutation, and appending points keeps the old points' relative
    /// order: the 4000-point subset of the grown set is the old subset less the points new
    /// ones displaced (the experiment's refits rely on it).
    #[test]
    fn seeded_order_is_a_permutation_stable_under_appended_points() {
        let (m, n) = (6000, 9000);
        let small = seeded_order(m, 11);
        let big = seeded_order(n, 11);
        let mut sorted = big.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..n).collect::<Vec<_>>());
        let restricted: Vec<usize> = big.iter().copied().filter(|&i| i < m).collect();
        assert_eq!(restricted, small);
        let old: std::collections::HashSet<usize> = small[..4000].iter().copied().collect();
        let kept = big[..4000].iter().filter(|i| old.contains(i)).count();
        let new = big[..4000].iter().filter(|&&i| i >= m).count();
        // Every old point of the new subset was in the old subset; about n - m of n are new.
        assert_eq!(kept + new, 4000);
        assert!(
            (new as f64 - 4000.0 * 3000.0 / 9000.0).abs() < 150.0,
            "{new} new"
        );
        // Another seed, another order.
        assert_ne!(seeded_order(m, 12), small);
    }

    fn randn(rng: &mut rand_chacha::ChaCha8Rng) -> f64 {
        Distribution::<f64>::sample(&StandardNormal, rng)
    }

    /// A draw from a GP prior with known hyperparameters at `n` uniform points in
    /// `[-half_width, half_width]^d`, plus noise: the only data for which "the true length
    /// scale" is defined.
    fn prior_draw(
        n: usize,
        truth: &Hyperparameters,
        half_width: f64,
        seed: u64,
    ) -> (Vec<Vec<f64>>, Vec<f64>, Vec<f64>) {
        let d = truth.length_scales.len();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let x: Vec<Vec<f64>> = (0..d)
            .map(|_| {
                (0..n)
                    .map(|_| rng.random_range(-half_width..half_width))
                    .collect()
            })
            .collect();
        let k = faer::Mat::<f64>::from_fn(n, n, |i, j| {
            let r2: f64 = (0..d)
                .map(|k| ((x[k][i] - x[k][j]) / truth.length_scales[k]).powi(2))
                .sum();
            truth.signal_var() * (-0.5 * r2).exp() + if i == j { 1e-8 } else { 0.0 }
        });
        let l = k
            .llt(faer::Side::Lower)
            .expect("prior covariance with 1e-8 jitter is SPD");
        let z = faer::Mat::<f64>::from_fn(n, 1, |_, _| randn(&mut rng));
        let f = l.L() * &z;
        let f: Vec<f64> = (0..n).map(|i| f[(i, 0)]).collect();
        let y = f
            .iter()
            .map(|v| v + truth.noise_std * randn(&mut rng))
            .collect();
        (x, f, y)
    }

    fn split(cols: &[Vec<f64>], at: usize) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        (
            cols.iter().map(|c| c[..at].to_vec()).collect(),
            cols.iter().map(|c| c[at..].to_vec()).collect(),
        )
    }

    /// Fraction of held-out observations inside the 95 % predictive interval.
    fn coverage95(model: &GpModel, x: &[Vec<f64>], y: &[f64]) -> f64 {
        let p = model.predict_table(x);
        let nv = p.noise_variance[0];
        let inside = (0..y.len())
            .filter(|&i| (y[i] - p.mean[0][i]).abs() <= 1.959_964 * (p.variance[0][i] + nv).sqrt())
            .count();
        inside as f64 / y.len() as f64
    }

    #[test]
    fn one_dimensional_recovery_and_coverage() {
        let truth = Hyperparameters {
            length_scales: vec![0.5],
            signal_std: 1.0,
            noise_std: 0.1,
        };
        let (x, _, y) = prior_draw(2500, &truth, 5.0, 10);
        let (xtr, xte) = split(&x, 500);
        let config = GpConfig {
            restarts: 2,
            ..GpConfig::default()
        };
        let (model, report) = GpModel::fit(
            &xtr,
            &[y[..500].to_vec()],
            &GpNames::new(&["x"], &["y"]),
            &config,
        )
        .unwrap();
        let h = model.hyperparameters(0);
        // 500 points over 20 length scales: the noise std is estimated to ~3 % (1/sqrt(2n))
        // and the length scale to ~10 %; 15 % and 25 % are 4-5 and 2-3 standard errors.
        assert!((h.noise_std / 0.1 - 1.0).abs() < 0.15, "{h:?}");
        assert!((h.length_scales[0] / 0.5 - 1.0).abs() < 0.25, "{h:?}");
        let c = coverage95(&model, &xte, &y[500..]);
        // The band; 2000 held-out points give a binomial std of 0.005 around 0.95.
        assert!((0.93..=0.97).contains(&c), "coverage {c}");
        assert_eq!(report.n_hyper, 500);
        assert!(report.outputs[0].log_marginal_likelihood.is_some());
    }

    #[test]
    fn three_dimensional_recovery_and_coverage() {
        let truth = Hyperparameters {
            length_scales: vec![0.8, 1.5, 3.0],
            signal_std: 1.0,
            noise_std: 0.15,
        };
        let (x, _, y) = prior_draw(2800, &truth, 2.5, 20);
        let (xtr, xte) = split(&x, 800);
        let config = GpConfig {
            restarts: 2,
            ..GpConfig::default()
        };
        let names = GpNames::new(&["a", "b", "c"], &["y"]);
        let (model, _) = GpModel::fit(&xtr, &[y[..800].to_vec()], &names, &config).unwrap();
        let h = model.hyperparameters(0);
        // Noise to ~2.5 % (1/sqrt(2n)), so 15 % is 6 standard errors; length scales of a
        // single 3-D draw over 2-6 length scales per axis are known to ~15-20 %, the longest
        // (3.0 over a width of 5) worst: 35 % allows ~2 standard errors for it.
        assert!((h.noise_std / 0.15 - 1.0).abs() < 0.15, "{h:?}");
        for (got, want) in h.length_scales.iter().zip(&truth.length_scales) {
            assert!((got / want - 1.0).abs() < 0.35, "{h:?}");
        }
        let c = coverage95(&model, &xte, &y[800..]);
        assert!((0.93..=0.97).contains(&c), "coverage {c}");
    }

    #[test]
    fn one_point_gp_matches_closed_form() {
        let h = Hyperparameters {
            length_scales: vec![0.7],
            signal_std: 1.3,
            noise_std: 0.4,
        };
        let config = GpConfig {
            standardise: false,
            min_rows: 1,
            ..GpConfig::default()
        };
        let (model, _) = GpModel::condition(
            &[vec![0.5]],
            &[vec![2.0]],
            &GpNames::new(&["x"], &["y"]),
            std::slice::from_ref(&h),
            &config,
        )
        .unwrap();
        for z in [0.5, 0.9, -1.0, 3.0] {
            let k = h.signal_var() * (-0.5 * ((z - 0.5) / 0.7f64).powi(2)).exp();
            let s = h.signal_var() + h.noise_var();
            let (mean, var) = (k * 2.0 / s, h.signal_var() - k * k / s);
            let p = model.predict(&[z]);
            // A handful of roundings on values of order 1.
            assert!(
                (p.mean[0] - mean).abs() < 1e-14,
                "{z}: {} vs {mean}",
                p.mean[0]
            );
            assert!(
                (p.variance[0] - var).abs() < 1e-14,
                "{z}: {} vs {var}",
                p.variance[0]
            );
            assert!((p.noise_variance[0] - 0.16).abs() < 1e-15);
        }
    }

    fn three_d_data(n: usize, seed: u64) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let x: Vec<Vec<f64>> = (0..3)
            .map(|_| (0..n).map(|_| rng.random_range(-2.0..2.0)).collect())
            .collect();
        let y0 = (0..n)
            .map(|i| (1.5 * x[0][i]).sin() * x[1][i] + 0.1 * randn(&mut rng))
            .collect();
        let y1 = (0..n)
            .map(|i| (x[2][i] - x[0][i]).tanh() + 0.05 * randn(&mut rng))
            .collect();
        (x, vec![y0, y1])
    }

    #[test]
    fn cg_and_cholesky_agree_on_5000_points() {
        let (x, y) = three_d_data(5000, 3);
        let names = GpNames::new(&["a", "b", "c"], &["y0", "y1"]);
        let h = [
            Hyperparameters {
                length_scales: vec![0.8, 1.5, 3.0],
                signal_std: 1.0,
                noise_std: 0.1,
            },
            Hyperparameters {
                length_scales: vec![1.5, 4.0, 1.5],
                signal_std: 0.8,
                noise_std: 0.05,
            },
        ];
        let dense_cfg = GpConfig {
            solver: Solver::Cholesky,
            keep_dense_factor: true,
            ..GpConfig::default()
        };
        let (dense, _) = GpModel::condition(&x, &y, &names, &h, &dense_cfg).unwrap();
        // CG on the stored Gram triangle (0.2 GB fits in the default 4 GiB) and matrix-free.
        for (cg_store_gib, stored) in [(4.0, true), (0.0, false)] {
            let cg_cfg = GpConfig {
                solver: Solver::Cg,
                cg_store_gib,
                ..GpConfig::default()
            };
            cg_matches_dense(&x, &y, &names, &h, &cg_cfg, stored, &dense);
        }
    }

    fn cg_matches_dense(
        x: &[Vec<f64>],
        y: &[Vec<f64>],
        names: &GpNames,
        h: &[Hyperparameters],
        cg_cfg: &GpConfig,
        stored: bool,
        dense: &GpModel,
    ) {
        let (cg, rep) = GpModel::condition(x, y, names, h, cg_cfg).unwrap();
        for o in &rep.outputs {
            eprintln!("{:?}", o.posterior);
            let c = o.posterior.cg.as_ref().unwrap();
            assert!(c.converged && c.relative_residual <= 1e-10, "{c:?}");
            assert_eq!(c.stored_gram, stored, "{c:?}");
        }
        let (xt, _) = three_d_data(400, 4);
        let rows: Vec<f64> = (0..400)
            .flat_map(|i| (0..3).map(move |d| (d, i)))
            .map(|(d, i)| xt[d][i])
            .collect();
        let mut m_dense = vec![0.0; 800];
        let mut m_cg = vec![0.0; 800];
        let mut v_cg = vec![0.0; 800];
        dense.predict_mean_into(&rows, &mut m_dense);
        // 400 x 2 x 5000 kernel values: split over threads, and bitwise the one-point means.
        const { assert!(400 * 2 * 5000 >= predict::PARALLEL_MEAN_WORK) };
        for i in (0..400).step_by(37) {
            assert_eq!(
                dense.predict_mean(&rows[i * 3..i * 3 + 3])[..],
                m_dense[i * 2..i * 2 + 2]
            );
        }
        cg.predictor(400).predict_into(&rows, &mut m_cg, &mut v_cg);
        let v_exact = dense.predict_exact_variance(&rows).unwrap();
        for o in 0..2 {
            let scale = (0..400)
                .map(|i| m_dense[i * 2 + o].abs())
                .fold(0.0, f64::max);
            let worst = (0..400)
                .map(|i| (m_cg[i * 2 + o] - m_dense[i * 2 + o]).abs())
                .fold(0.0, f64::max);
            // The tolerance; CG at 1e-10 relative residual gives ~1e-9 here.
            assert!(
                worst <= 1e-6 * scale,
                "output {o}: mean differs by {worst:e} (scale {scale})"
            );
            let worst_v = (0..400)
                .map(|i| (v_cg[i * 2 + o] - v_exact[i * 2 + o]).abs() / v_exact[i * 2 + o])
                .fold(0.0, f64::max);
            let worst_abs = (0..400)
                .map(|i| (v_cg[i * 2 + o] - v_exact[i * 2 + o]).abs())
                .fold(0.0, f64::max);
            let vmin = (0..400)
                .map(|i| v_exact[i * 2 + o])
                .fold(f64::INFINITY, f64::min);
            eprintln!(
                "o{o}: rel {worst_v:e} abs {worst_abs:e} vmin {vmin:e} noise {:e}",
                cg.noise_variances()[o]
            );
            // The tolerance for the low-rank variance against the exact one.
            assert!(
                worst_v <= 1e-4,
                "output {o}: variance differs by {worst_v:e} relative"
            );
        }
    }

    #[test]
    fn refit_posterior_warm_starts_and_matches_a_fresh_posterior() {
        let (x, y) = three_d_data(1500, 5);
        let names = GpNames::new(&["a", "b", "c"], &["y0", "y1"]);
        let h = [
            Hyperparameters {
                length_scales: vec![0.8, 1.5, 3.0],
                signal_std: 1.0,
                noise_std: 0.1,
            },
            Hyperparameters {
                length_scales: vec![1.5, 4.0, 1.5],
                signal_std: 0.8,
                noise_std: 0.05,
            },
        ];
        let cfg = GpConfig {
            solver: Solver::Cg,
            ..GpConfig::default()
        };
        let (xa, _) = split(&x, 1000);
        let ya: Vec<Vec<f64>> = y.iter().map(|c| c[..1000].to_vec()).collect();
        let (first, _) = GpModel::condition(&xa, &ya, &names, &h, &cfg).unwrap();
        let (grown, rep) = first.refit_posterior(&x, &y).unwrap();
        assert!(
            rep.outputs
                .iter()
                .all(|o| o.posterior.cg.as_ref().unwrap().warm_started)
        );
        assert_eq!(grown.n_train(), 1500);
        // Hyperparameters and standardisation are kept.
        assert_eq!(grown.outputs[0].hyper, first.outputs[0].hyper);
        assert_eq!(grown.scaling, first.scaling);
        let dense_cfg = GpConfig {
            solver: Solver::Cholesky,
            ..GpConfig::default()
        };
        let (fresh, _) = first.refit_posterior_with(&x, &y, &dense_cfg).unwrap();
        for z in [[0.1, -0.5, 1.0], [1.9, 1.2, -0.3]] {
            let (a, b) = (grown.predict_mean(&z), fresh.predict_mean(&z));
            for (p, q) in a.iter().zip(&b) {
                // Both solve the same system; CG to 1e-10 relative residual.
                assert!((p - q).abs() < 1e-7 * (1.0 + q.abs()), "{p} vs {q}");
            }
        }
        // Data that do not extend the old set: no warm start.
        let (xb, _) = split(&x, 500);
        let yb: Vec<Vec<f64>> = y.iter().map(|c| c[500..].to_vec()).collect();
        let xb2: Vec<Vec<f64>> = x.iter().map(|c| c[500..].to_vec()).collect();
        let _ = xb;
        let (_, rep) = first.refit_posterior(&xb2, &yb).unwrap();
        assert!(
            rep.outputs
                .iter()
                .all(|o| !o.posterior.cg.as_ref().unwrap().warm_started)
        );
    }

    #[test]
    fn warm_started_fit_reaches_the_cold_optimum_with_fewer_evaluations() {
        let (x, y) = three_d_data(600, 6);
        let names = GpNames::new(&["a", "b", "c"], &["y0", "y1"]);
        let cfg = GpConfig {
            restarts: 1,
            screen_n: 200,
            ..GpConfig::default()
        };
        let (cold, cold_rep) = GpModel::fit(&x, &y, &names, &cfg).unwrap();
        let (warm, warm_rep) = cold.fit_warm(&x, &y, &cfg).unwrap();
        for o in 0..2 {
            let (a, b) = (cold.hyperparameters(o), warm.hyperparameters(o));
            for (p, q) in a.length_scales.iter().zip(&b.length_scales) {
                // Same optimum to the L-BFGS tolerance (gradient 1e-4 per point). A feature the
                // output does not depend on (y1 ignores b) has a flat likelihood as its length
                // scale grows: any value beyond 100x the input span (4) switches it off alike
                // (kernel factor within exp(-1/2 (4/400)^2) = 0.99995 of 1).
                let off = |l: f64| l > 100.0 * 4.0;
                assert!(
                    (p / q - 1.0).abs() < 0.02 || (off(*p) && off(*q)),
                    "{a:?} vs {b:?}"
                );
            }
            let (la, lb) = (
                cold.log_marginal_likelihood(o).unwrap(),
                warm.log_marginal_likelihood(o).unwrap(),
            );
            // The warm start must not end at a worse optimum (1e-6 relative: L-BFGS tolerance).
            assert!(lb >= la - 1e-6 * la.abs(), "LML warm {lb} vs cold {la}");
            let evals = |r: &FitReport| r.outputs[o].hyper.as_ref().unwrap().evaluations;
            assert!(
                evals(&warm_rep) < evals(&cold_rep),
                "{} vs {}",
                evals(&warm_rep),
                evals(&cold_rep)
            );
        }
    }

    #[test]
    fn refit_on_grown_data_from_the_saved_curvature_is_one_stage_to_the_same_optimum() {
        // The lap-by-lap case: a model fitted on the first laps, saved, loaded and re-tuned on
        // more data. Its final curvature lets the refit skip the screening stages.
        let (x, y) = three_d_data(900, 8);
        let names = GpNames::new(&["a", "b", "c"], &["y0", "y1"]);
        let cfg = GpConfig {
            restarts: 1,
            screen_n: 100,
            ..GpConfig::default()
        };
        let head = |v: &[Vec<f64>]| v.iter().map(|c| c[..500].to_vec()).collect::<Vec<_>>();
        let (first, _) = GpModel::fit(&head(&x), &head(&y), &names, &cfg).unwrap();
        // On these data y1's last Newton stage converges (its curvature is kept) and y0's
        // stalls in a line search and L-BFGS finishes (no curvature: its refit is staged).
        let kept: Vec<bool> = first
            .outputs
            .iter()
            .map(|o| o.hyper_hessian.is_some())
            .collect();
        assert_eq!(kept, [false, true]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.json");
        first
            .save(&path, crate::artefact::Header::new(io::SCHEMA, io::VERSION))
            .unwrap();
        let (loaded, _) = GpModel::load_with_header(&path).unwrap();
        for (a, b) in loaded.outputs.iter().zip(&first.outputs) {
            assert_eq!(a.hyper_hessian, b.hyper_hessian, "saved bit for bit");
        }
        let (fast, fast_rep) = loaded.fit_warm(&x, &y, &cfg).unwrap();
        // The same refit without the curvature: the staged search from the warm point.
        let mut plain = loaded.clone();
        for o in &mut plain.outputs {
            o.hyper_hessian = None;
        }
        let (staged, staged_rep) = plain.fit_warm(&x, &y, &cfg).unwrap();
        for o in 0..2 {
            let (hf, hs) = (
                fast_rep.outputs[o].hyper.as_ref().unwrap(),
                staged_rep.outputs[o].hyper.as_ref().unwrap(),
            );
            assert_eq!(hs.stages.len(), 3);
            if !kept[o] {
                // Without curvature the refit is the staged one (same runs; timings differ).
                assert_eq!(hf.evaluations, hs.evaluations, "output {o}");
                assert_eq!(hf.stages.len(), 3, "output {o}");
                continue;
            }
            assert_eq!(hf.stages.len(), 1, "one stage on the full subset");
            assert_eq!(hf.stages[0].n, 900.min(cfg.max_hyper));
            let (lf, ls) = (
                fast.log_marginal_likelihood(o).unwrap(),
                staged.log_marginal_likelihood(o).unwrap(),
            );
            // Same optimum: both stop at a gradient below 1e-4 per point, where the
            // likelihood is flat to about n |g|^2 / lambda_min ~ 1e-4 nats.
            assert!((lf - ls).abs() < 1e-3, "output {o}: LML {lf} vs {ls}");
            eprintln!(
                "output {o}: {} evaluations from the saved curvature, {} staged; LML {lf:.5} vs {ls:.5}",
                hf.evaluations, hs.evaluations
            );
            assert!(hf.evaluations < hs.evaluations);
        }
    }

    #[test]
    fn batched_predictor_matches_single_point_predictions() {
        let (x, y) = three_d_data(300, 7);
        let names = GpNames::new(&["a", "b", "c"], &["y0", "y1"]);
        let h = [
            Hyperparameters {
                length_scales: vec![0.8, 1.5, 3.0],
                signal_std: 1.0,
                noise_std: 0.1,
            },
            Hyperparameters {
                length_scales: vec![1.5, 4.0, 1.5],
                signal_std: 0.8,
                noise_std: 0.05,
            },
        ];
        let (model, _) = GpModel::condition(&x, &y, &names, &h, &GpConfig::default()).unwrap();
        // 7 rows with a batch of 3: exercises the chunking; one row is NaN.
        let mut rows: Vec<f64> = (0..21).map(|i| (i as f64 * 0.37).sin() * 2.0).collect();
        rows[10] = f64::NAN;
        let mut pred = model.predictor(3);
        let (mut mean, mut var, mut mean_only) = (vec![0.0; 14], vec![0.0; 14], vec![0.0; 14]);
        pred.predict_into(&rows, &mut mean, &mut var);
        pred.set_parallel(true);
        pred.predict_mean_into(&rows, &mut mean_only);
        for i in 0..7 {
            let p = model.predict(&rows[i * 3..i * 3 + 3]);
            for o in 0..2 {
                if i == 3 {
                    assert!(
                        mean[i * 2 + o].is_nan() && var[i * 2 + o].is_nan() && p.mean[o].is_nan()
                    );
                    continue;
                }
                // The means: same arithmetic in the same order, bit-identical.
                assert_eq!(mean[i * 2 + o], p.mean[o]);
                assert_eq!(mean_only[i * 2 + o], p.mean[o]);
                // The variance is one matrix product per batch, whose summation order
                // depends on the batch's shape; it is the prior variance minus a quadratic
                // form of about its size, so the two agree to round-off of the prior.
                let out = &model.outputs[o];
                let prior = (out.hyper.signal_std * out.y_std).powi(2);
                let (vb, vs) = (var[i * 2 + o], p.variance[o]);
                assert!(
                    (vb - vs).abs() <= 1e-13 * prior,
                    "{vb} vs {vs} (prior {prior})"
                );
            }
        }
    }

    #[test]
    fn bad_input_gets_clear_errors() {
        let names = GpNames::new(&["vy", "steer"], &["dvy"]);
        let good = || {
            (
                vec![
                    (0..20).map(|i| i as f64).collect::<Vec<_>>(),
                    (0..20).map(|i| (i as f64).sin()).collect(),
                ],
                vec![(0..20).map(|i| (i as f64).cos()).collect::<Vec<_>>()],
            )
        };
        let cfg = GpConfig::default();

        let (mut x, y) = good();
        x[1][7] = f64::NAN;
        let e = GpModel::fit(&x, &y, &names, &cfg).unwrap_err();
        assert!(
            matches!(&e, GpError::NonFinite { column, row: 7, .. } if column == "steer"),
            "{e}"
        );
        assert!(
            e.to_string().contains("`steer`") && e.to_string().contains("row 7"),
            "{e}"
        );

        let (x, mut y) = good();
        y[0][3] = f64::INFINITY;
        let e = GpModel::fit(&x, &y, &names, &cfg).unwrap_err();
        assert!(
            matches!(&e, GpError::NonFinite { column, .. } if column == "dvy"),
            "{e}"
        );
        // Finite but so large that the spread overflows: refused (it made a model file with
        // null fields that nothing could read).
        let (x, mut y) = good();
        y[0][4] = 1e300;
        let e = GpModel::fit(&x, &y, &names, &cfg).unwrap_err();
        assert!(
            matches!(&e, GpError::Overflow { column, row: 4, .. } if column == "dvy"),
            "{e}"
        );

        let (x, y) = good();
        let short: Vec<Vec<f64>> = x.iter().map(|c| c[..5].to_vec()).collect();
        let e = GpModel::fit(&short, &[y[0][..5].to_vec()], &names, &cfg).unwrap_err();
        assert!(
            matches!(
                e,
                GpError::TooFewRows {
                    rows: 5,
                    min: 10,
                    ..
                }
            ),
            "{e}"
        );

        let (mut x, y) = good();
        x[0] = vec![3.0; 20];
        let e = GpModel::fit(&x, &y, &names, &cfg).unwrap_err();
        assert!(
            matches!(&e, GpError::Constant { column, .. } if column == "vy"),
            "{e}"
        );

        let (x, y) = good();
        let e = GpModel::fit(&x, &y, &GpNames::new(&["vy", "vy"], &["dvy"]), &cfg).unwrap_err();
        assert!(
            matches!(e, GpError::InvalidConfig { field: "names", .. }),
            "{e}"
        );

        let bad = GpConfig {
            cg_tol_rel: 0.0,
            ..GpConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(GpError::InvalidConfig {
                field: "cg_tol_rel",
                ..
            })
        ));
        let bad = GpConfig {
            jitter: JitterPolicy {
                factor: 1.0,
                ..JitterPolicy::default()
            },
            ..GpConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(GpError::InvalidConfig {
                field: "jitter",
                ..
            })
        ));
        let bad = GpConfig {
            restarts: 1_000_000,
            ..GpConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(GpError::InvalidConfig {
                field: "restarts",
                ..
            })
        ));
        assert!(GpConfig::default().validate().is_ok());

        let dense = GpConfig {
            solver: Solver::Cholesky,
            max_dense_gib: 1e-6,
            ..GpConfig::default()
        };
        let h = [Hyperparameters {
            length_scales: vec![1.0, 1.0],
            signal_std: 1.0,
            noise_std: 0.1,
        }];
        let (x, y) = good();
        let e = GpModel::condition(&x, &y, &names, &h, &dense).unwrap_err();
        assert!(matches!(e, GpError::TooLargeForDense { n: 20, .. }), "{e}");
        assert!(e.to_string().contains("--solver cg"), "{e}");
    }
}
