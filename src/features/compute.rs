//! The feature analysis: scores with block-bootstrap intervals, collinearity, selection and the
//! comparison with the paper's choice.

use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::FeatureError;
use super::bootstrap::{BlockKind, Blocks, percentile_interval};
use super::select::{FitSettings, Selection, forward_select, score_subset};
use super::stats::{
    correlation_matrix, distance_correlation, partial_correlations, pearson, ranks,
};

/// The paper's feature vector (Section V-B): `z = [V_y, yaw_rate, delta]`.
pub const PAPER_FEATURES: [&str; 3] = ["vy", "yaw_rate", "steer"];

/// Settings of the feature analysis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureConfig {
    /// Bootstrap replicates; default 200.
    pub bootstrap: usize,
    /// Confidence level of the intervals; default 0.95.
    pub level: f64,
    /// Rows per distance-correlation evaluation (random subsample; the pass is O(n^2));
    /// default 800 per replicate, twice that for the point estimate.
    pub dcor_max_samples: usize,
    /// Fewer laps than this: blocks are contiguous time chunks instead; default 8.
    pub min_blocks: usize,
    /// Held-out regression used by the selection.
    pub fit: FitSettings,
    /// Smallest held-out `R^2` gain that adds a feature; default 0.01.
    pub min_gain: f64,
    /// Largest number of features selected; default 5.
    pub max_features: usize,
    /// Rows used by the selection (random subsample above this); default 20000.
    pub max_rows_selection: usize,
    /// Residuals the joint selection explains (the paper compensates dvy and dyaw_rate).
    pub selection_targets: Vec<String>,
    /// Seed of resampling and subsampling.
    pub seed: u64,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            bootstrap: 200,
            level: 0.95,
            dcor_max_samples: 800,
            min_blocks: 8,
            fit: FitSettings {
                degree: 3,
                ridge_rel: 1e-6,
                folds: 5,
            },
            min_gain: 0.01,
            max_features: 5,
            max_rows_selection: 20_000,
            selection_targets: vec!["dvy".into(), "dyaw_rate".into()],
            seed: 0,
        }
    }
}

impl FeatureConfig {
    /// Checks every setting.
    pub fn validate(&self) -> Result<(), FeatureError> {
        let bad = |name: &str, value: String, need: &str| {
            Err(FeatureError::InvalidConfig {
                name: name.into(),
                value,
                need: need.into(),
            })
        };
        if self.bootstrap < 20 {
            return bad(
                "bootstrap",
                self.bootstrap.to_string(),
                "at least 20 replicates for a 95 % percentile interval",
            );
        }
        // Each replicate re-scores every candidate (distance correlation included): 10 000
        // already pins a 95 % interval's ends to a few parts in a thousand.
        if self.bootstrap > 10_000 {
            return bad(
                "bootstrap",
                self.bootstrap.to_string(),
                "at most 10000 replicates (default 200); more do not move the interval",
            );
        }
        if !(self.level > 0.5 && self.level < 1.0) {
            return bad("level", self.level.to_string(), "a level in (0.5, 1)");
        }
        if self.dcor_max_samples < 50 {
            return bad(
                "dcor-max-samples",
                self.dcor_max_samples.to_string(),
                ">= 50",
            );
        }
        if self.fit.folds < 2 {
            return bad("folds", self.fit.folds.to_string(), ">= 2");
        }
        if self.fit.degree == 0 || self.fit.degree > 4 {
            return bad("degree", self.fit.degree.to_string(), "1..=4");
        }
        if !(self.min_gain.is_finite() && self.min_gain >= 0.0) {
            return bad("min-gain", self.min_gain.to_string(), ">= 0");
        }
        if self.max_features == 0 {
            return bad("max-features", "0".into(), ">= 1");
        }
        if self.min_blocks < self.fit.folds {
            return bad(
                "min-blocks",
                self.min_blocks.to_string(),
                "at least the number of folds",
            );
        }
        Ok(())
    }
}

/// The data of the analysis: rows in time order, their laps, the candidates and the targets.
#[derive(Debug, Clone, Default)]
pub struct FeatureInput {
    /// Lap of each row.
    pub lap: Vec<i32>,
    /// Candidate features (name, values).
    pub candidates: Vec<(String, Vec<f64>)>,
    /// Residuals (name without the `plan_`/`mpc_` prefix, values).
    pub targets: Vec<(String, Vec<f64>)>,
}

/// An estimate with its bootstrap interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Point estimate on all rows.
    pub value: f64,
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

/// Dependence of one residual on one candidate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// Residual name.
    pub target: String,
    /// Candidate name.
    pub feature: String,
    /// Pearson correlation.
    pub pearson: Interval,
    /// Spearman rank correlation.
    pub spearman: Interval,
    /// Distance correlation.
    pub dcor: Interval,
    /// Partial correlation given all other candidates (point estimate).
    pub partial: f64,
}

/// Collinearity of the candidates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Collinearity {
    /// Candidates, in order.
    pub features: Vec<String>,
    /// Pearson correlation matrix.
    pub correlation: Vec<Vec<f64>>,
    /// Variance inflation factors `(R^-1)_ii`.
    pub vif: Vec<f64>,
    /// Condition number of the standardised design, `sqrt(lambda_max / lambda_min)` of the
    /// correlation matrix (Belsley: above 30 is strong collinearity).
    pub condition_number: f64,
    /// Pairs with `|r| > 0.9`.
    pub strong_pairs: Vec<(String, String, f64)>,
    /// `vx * yaw_rate` (the lateral-acceleration proxy) against each candidate, when both
    /// `vx` and `yaw_rate` are candidates.
    pub vx_yaw_rate_correlation: Option<Vec<f64>>,
}

/// A paper feature that was not selected, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NotSelected {
    /// The feature.
    pub feature: String,
    /// Held-out score gain if it were added to the selected set.
    pub gain_if_added: f64,
    /// The selected feature it correlates with most, and `|r|`.
    pub closest_selected: Option<(String, f64)>,
}

/// The paper's choice against the selection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperComparison {
    /// The paper's features.
    pub reference: Vec<String>,
    /// Whether the selected set equals the paper's (in any order).
    pub reproduced: bool,
    /// Paper features not selected.
    pub missing: Vec<NotSelected>,
    /// Selected features the paper does not use.
    pub extra: Vec<String>,
    /// Held-out score of the paper's set.
    pub paper_score: f64,
    /// The explanation in words.
    pub explanation: String,
}

/// Everything `pitwall features` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureReport {
    /// Rows analysed.
    pub rows: usize,
    /// Blocks (laps or time chunks).
    pub blocks: usize,
    /// How the blocks were made.
    pub block_kind: BlockKind,
    /// Candidate names.
    pub candidates: Vec<String>,
    /// Scores, by target then candidate.
    pub scores: Vec<Score>,
    /// Collinearity of the candidates.
    pub collinearity: Collinearity,
    /// Selection per target.
    pub per_target: Vec<Selection>,
    /// Joint selection over `selection_targets` (the `selected` list).
    pub joint: Selection,
    /// The paper's choice.
    pub paper: PaperComparison,
}

fn gather(v: &[f64], idx: &[usize]) -> Vec<f64> {
    idx.iter().map(|&i| v[i]).collect()
}

/// Runs the analysis (see the module docs).
pub fn compute(
    input: &FeatureInput,
    config: &FeatureConfig,
) -> Result<FeatureReport, FeatureError> {
    config.validate()?;
    let n = input.lap.len();
    let blocks = Blocks::new(&input.lap, config.min_blocks);
    // Each candidate and target needs some variation per fold; 20 rows per fold and per
    // candidate is a floor below which no held-out score means anything.
    let need = (20 * config.fit.folds * input.candidates.len().max(1)).max(200);
    if n < need || blocks.len() < config.fit.folds {
        return Err(FeatureError::TooFewRows {
            path: "<residual table>".into(),
            have: n,
            blocks: blocks.len(),
            need,
            why: format!(
                "20 rows per fold ({}) per candidate ({}), and at least one block per fold",
                config.fit.folds,
                input.candidates.len()
            ),
        });
    }
    for (name, v) in input.candidates.iter().chain(&input.targets) {
        assert_eq!(v.len(), n, "column {name} length");
    }
    let cand_names: Vec<String> = input.candidates.iter().map(|(c, _)| c.clone()).collect();

    // Bootstrap replicates, shared by all (target, feature) pairs.
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let reps: Vec<Vec<usize>> = (0..config.bootstrap)
        .map(|_| blocks.resample(&mut rng))
        .collect();
    let sub_of = |rows: &[usize], m: usize, rng: &mut ChaCha8Rng| -> Vec<usize> {
        if rows.len() <= m {
            rows.to_vec()
        } else {
            sample(rng, rows.len(), m)
                .into_iter()
                .map(|i| rows[i])
                .collect()
        }
    };
    let all: Vec<usize> = (0..n).collect();
    let dcor_point_rows = sub_of(&all, 2 * config.dcor_max_samples, &mut rng);
    let dcor_reps: Vec<Vec<usize>> = reps
        .iter()
        .map(|r| sub_of(r, config.dcor_max_samples, &mut rng))
        .collect();
    // Spearman intervals resample the rank-transformed data (ranks of all rows), which
    // estimates the same population rank correlation without re-ranking every replicate.
    let cand_ranks: Vec<Vec<f64>> = input.candidates.iter().map(|(_, v)| ranks(v)).collect();
    let target_ranks: Vec<Vec<f64>> = input.targets.iter().map(|(_, v)| ranks(v)).collect();

    let pairs: Vec<(usize, usize)> = (0..input.targets.len())
        .flat_map(|t| (0..input.candidates.len()).map(move |c| (t, c)))
        .collect();
    let partials: Vec<Vec<f64>> = input
        .targets
        .iter()
        .map(|(_, y)| {
            let cols: Vec<&[f64]> = input.candidates.iter().map(|(_, v)| v.as_slice()).collect();
            partial_correlations(y, &cols)
        })
        .collect();
    let scores: Vec<Score> = pairs
        .par_iter()
        .map(|&(t, c)| {
            let y = &input.targets[t].1;
            let x = &input.candidates[c].1;
            let (ry, rx) = (&target_ranks[t], &cand_ranks[c]);
            let mut pe = Vec::with_capacity(reps.len());
            let mut sp = Vec::with_capacity(reps.len());
            let mut dc = Vec::with_capacity(reps.len());
            for (r, d) in reps.iter().zip(&dcor_reps) {
                pe.push(pearson(&gather(x, r), &gather(y, r)));
                sp.push(pearson(&gather(rx, r), &gather(ry, r)));
                dc.push(distance_correlation(&gather(x, d), &gather(y, d)));
            }
            let iv = |value: f64, v: &[f64]| {
                let (lo, hi) = percentile_interval(v, config.level);
                Interval { value, lo, hi }
            };
            Score {
                target: input.targets[t].0.clone(),
                feature: input.candidates[c].0.clone(),
                pearson: iv(pearson(x, y), &pe),
                spearman: iv(pearson(rx, ry), &sp),
                dcor: iv(
                    distance_correlation(
                        &gather(x, &dcor_point_rows),
                        &gather(y, &dcor_point_rows),
                    ),
                    &dc,
                ),
                partial: partials[t][c],
            }
        })
        .collect();

    let collinearity = collinearity(input);

    // Selection on a subsample of rows (folds stay whole blocks).
    let fold_all = blocks.folds(n, config.fit.folds);
    let sel_rows: Vec<usize> = {
        let mut r = sub_of(&all, config.max_rows_selection, &mut rng);
        r.sort_unstable();
        r
    };
    let fold: Vec<usize> = sel_rows.iter().map(|&i| fold_all[i]).collect();
    let cand_sel: Vec<(String, Vec<f64>)> = input
        .candidates
        .iter()
        .map(|(c, v)| (c.clone(), gather(v, &sel_rows)))
        .collect();
    let targ_sel: Vec<(String, Vec<f64>)> = input
        .targets
        .iter()
        .map(|(c, v)| (c.clone(), gather(v, &sel_rows)))
        .collect();
    let cands: Vec<(String, &[f64])> = cand_sel
        .iter()
        .map(|(c, v)| (c.clone(), v.as_slice()))
        .collect();
    let per_target: Vec<Selection> = targ_sel
        .iter()
        .map(|(name, y)| {
            forward_select(
                &[(name.clone(), y.as_slice())],
                &cands,
                &fold,
                &config.fit,
                config.min_gain,
                config.max_features,
            )
        })
        .collect();
    let joint_targets: Vec<(String, &[f64])> = targ_sel
        .iter()
        .filter(|(n, _)| config.selection_targets.contains(n))
        .map(|(n, v)| (n.clone(), v.as_slice()))
        .collect();
    let joint_targets = if joint_targets.is_empty() {
        targ_sel
            .iter()
            .map(|(n, v)| (n.clone(), v.as_slice()))
            .collect()
    } else {
        joint_targets
    };
    let joint = forward_select(
        &joint_targets,
        &cands,
        &fold,
        &config.fit,
        config.min_gain,
        config.max_features,
    );
    let paper = compare_with_paper(&joint, &joint_targets, &cands, &fold, config, &collinearity);

    Ok(FeatureReport {
        rows: n,
        blocks: blocks.len(),
        block_kind: blocks.kind,
        candidates: cand_names,
        scores,
        collinearity,
        per_target,
        joint,
        paper,
    })
}

fn collinearity(input: &FeatureInput) -> Collinearity {
    let cols: Vec<&[f64]> = input.candidates.iter().map(|(_, v)| v.as_slice()).collect();
    let names: Vec<String> = input.candidates.iter().map(|(c, _)| c.clone()).collect();
    let r = correlation_matrix(&cols);
    let k = names.len();
    let eig = nalgebra::SymmetricEigen::new(r.clone());
    let lmax = eig.eigenvalues.max();
    let lmin = eig.eigenvalues.min().max(1e-300);
    let mut reg = r.clone();
    for i in 0..k {
        reg[(i, i)] += 1e-12;
    }
    let vif = reg.try_inverse().map_or(vec![f64::INFINITY; k], |p| {
        (0..k).map(|i| p[(i, i)]).collect()
    });
    let mut strong = Vec::new();
    for i in 0..k {
        for j in 0..i {
            if r[(i, j)].abs() > 0.9 {
                strong.push((names[j].clone(), names[i].clone(), r[(i, j)]));
            }
        }
    }
    let find = |n: &str| {
        input
            .candidates
            .iter()
            .find(|(c, _)| c == n)
            .map(|(_, v)| v)
    };
    let vxr = match (find("vx"), find("yaw_rate")) {
        (Some(vx), Some(r)) => {
            let p: Vec<f64> = vx.iter().zip(r).map(|(a, b)| a * b).collect();
            Some(cols.iter().map(|c| pearson(&p, c)).collect())
        }
        _ => None,
    };
    Collinearity {
        features: names,
        correlation: (0..k)
            .map(|i| (0..k).map(|j| r[(i, j)]).collect())
            .collect(),
        vif,
        condition_number: (lmax / lmin).sqrt(),
        strong_pairs: strong,
        vx_yaw_rate_correlation: vxr,
    }
}

fn compare_with_paper(
    joint: &Selection,
    targets: &[(String, &[f64])],
    cands: &[(String, &[f64])],
    fold: &[usize],
    config: &FeatureConfig,
    col: &Collinearity,
) -> PaperComparison {
    let reference: Vec<String> = PAPER_FEATURES.iter().map(|s| s.to_string()).collect();
    let available: Vec<String> = reference
        .iter()
        .filter(|r| cands.iter().any(|(c, _)| c == *r))
        .cloned()
        .collect();
    let corr = |a: &str, b: &str| -> f64 {
        let i = col.features.iter().position(|f| f == a);
        let j = col.features.iter().position(|f| f == b);
        match (i, j) {
            (Some(i), Some(j)) => col.correlation[i][j],
            _ => f64::NAN,
        }
    };
    let mut missing = Vec::new();
    for r in &reference {
        if joint.selected.contains(r) {
            continue;
        }
        if !available.contains(r) {
            missing.push(NotSelected {
                feature: r.clone(),
                gain_if_added: f64::NAN,
                closest_selected: None,
            });
            continue;
        }
        let mut with = joint.selected.clone();
        with.push(r.clone());
        let gain = score_subset(targets, cands, &with, fold, &config.fit) - joint.score;
        let closest = joint
            .selected
            .iter()
            .map(|s| (s.clone(), corr(r, s).abs()))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        missing.push(NotSelected {
            feature: r.clone(),
            gain_if_added: gain,
            closest_selected: closest,
        });
    }
    let extra: Vec<String> = joint
        .selected
        .iter()
        .filter(|s| !reference.contains(s))
        .cloned()
        .collect();
    let paper_score = score_subset(targets, cands, &available, fold, &config.fit);
    let reproduced = missing.is_empty() && extra.is_empty();
    let mut text = Vec::new();
    if reproduced {
        text.push(format!(
            "The paper's choice [{}] is reproduced (held-out R^2 {:.3}).",
            reference.join(", "),
            joint.score
        ));
    } else {
        text.push(format!(
            "Not reproduced: selected [{}] (held-out R^2 {:.3}); the paper's [{}] scores {:.3}.",
            joint.selected.join(", "),
            joint.score,
            reference.join(", "),
            paper_score
        ));
        if missing.is_empty() {
            text.push(
                "All of the paper's features are selected; the residual also depends on others."
                    .to_string(),
            );
        }
        for m in &missing {
            if m.gain_if_added.is_nan() {
                text.push(format!("`{}` is not among the candidates.", m.feature));
                continue;
            }
            let why = match &m.closest_selected {
                Some((s, r)) if *r > 0.9 => format!(
                    "it is {r:.3}-correlated with the selected `{s}`, so it carries little \
                     information beyond it"
                ),
                Some((s, r)) => format!(
                    "its closest selected feature is `{s}` (|r| = {r:.2}): the residual does not \
                     depend on it beyond the selected set"
                ),
                None => "no feature improves the held-out fit at all".to_string(),
            };
            text.push(format!(
                "`{}` not selected: adding it gains {:.4} in held-out R^2 (threshold {}); {why}.",
                m.feature, m.gain_if_added, config.min_gain
            ));
        }
        for e in &extra {
            let g = joint
                .steps
                .iter()
                .find(|s| &s.feature == e)
                .map_or(f64::NAN, |s| s.gain);
            text.push(format!(
                "`{e}` selected although the paper does not use it: it gains {g:.4} held out."
            ));
        }
    }
    PaperComparison {
        reference,
        reproduced,
        missing,
        extra,
        paper_score,
        explanation: text.join(" "),
    }
}
