//! Greedy forward selection by held-out fit gain, held out by block (lap).
//!
//! Closed-loop data are strongly collinear (steer, yaw rate and `vx * yaw_rate` often
//! correlate above 0.99), so ranking candidates by their correlation with the residual picks
//! redundant twins. Instead, starting from the empty set, each step adds the candidate that
//! most raises the cross-validated `R^2` of a flexible regression of the residual(s) on the
//! selected set, and stops when the best gain is below `min_gain`. A twin of a selected
//! feature adds (almost) nothing held out, so it is not picked.
//!
//! The regression is a ridge fit on all monomials of total degree `<= degree` of the
//! standardised features (degree 3 by default: it represents additive curvature such as
//! saturating tyre forces and pairwise products such as `vx * yaw_rate`), fitted on the
//! training folds and scored on the held-out fold; folds are whole blocks (laps), so the score
//! measures generalisation to an unseen lap, not interpolation between neighbouring samples.
//! With several targets (the paper compensates `dvy` and `dyaw_rate` with one feature vector)
//! the score is the mean held-out `R^2` over the targets.
//!
//! `R^2_cv = 1 - sum_f SSE_f / sum_f sum_{i in f} (y_i - mean_train_f(y))^2`.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Settings of the held-out regression.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitSettings {
    /// Total polynomial degree of the regression (1).
    pub degree: usize,
    /// Ridge weight relative to the mean diagonal of the Gram matrix (1).
    pub ridge_rel: f64,
    /// Number of folds (blocks are dealt round-robin).
    pub folds: usize,
}

/// One step of the forward selection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionStep {
    /// The best candidate at this step.
    pub feature: String,
    /// Held-out score with it added.
    pub score: f64,
    /// Gain over the previous step.
    pub gain: f64,
    /// Whether the gain reached `min_gain` (the last step of a stopped search is not).
    pub accepted: bool,
    /// Second-best candidate and its score.
    pub runner_up: Option<(String, f64)>,
}

/// The outcome of a forward selection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// Residual names the score averages over.
    pub targets: Vec<String>,
    /// Score of the empty set (predicting the training mean).
    pub baseline: f64,
    /// The steps taken.
    pub steps: Vec<SelectionStep>,
    /// Selected features, in order of selection.
    pub selected: Vec<String>,
    /// Score of the selected set.
    pub score: f64,
}

fn monomials(k: usize, degree: usize) -> Vec<Vec<usize>> {
    let mut out = vec![vec![0; k]];
    let mut frontier = vec![vec![0; k]];
    for _ in 0..degree {
        let mut next = Vec::new();
        for m in &frontier {
            // Only raise variables at or after the last non-zero one: each monomial once.
            let last = m.iter().rposition(|&e| e > 0).unwrap_or(0);
            for v in last..k {
                let mut n = m.clone();
                n[v] += 1;
                next.push(n);
            }
        }
        out.extend(next.iter().cloned());
        frontier = next;
    }
    out
}

fn basis(z: &[Vec<f64>], i: usize, monos: &[Vec<usize>], phi: &mut [f64]) {
    for (p, m) in monos.iter().enumerate() {
        let mut v = 1.0;
        for (j, &e) in m.iter().enumerate() {
            for _ in 0..e {
                v *= z[j][i];
            }
        }
        phi[p] = v;
    }
}

fn standardise(x: &[f64]) -> Vec<f64> {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let sd = (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n).sqrt();
    let sd = if sd > 0.0 { sd } else { 1.0 };
    x.iter().map(|v| (v - m) / sd).collect()
}

/// Held-out `R^2` of each target regressed on `feats` (rows `fold[i]` in `0..settings.folds`).
pub fn cv_r2(
    targets: &[&[f64]],
    feats: &[&[f64]],
    fold: &[usize],
    settings: &FitSettings,
) -> Vec<f64> {
    let n = fold.len();
    let k = settings.folds;
    let z: Vec<Vec<f64>> = feats.iter().map(|f| standardise(f)).collect();
    let monos = monomials(feats.len(), settings.degree);
    let p = monos.len();
    let nt = targets.len();
    // Per-fold sums: Gram, cross products with each target, target sums and counts.
    let mut gram = vec![DMatrix::<f64>::zeros(p, p); k];
    let mut xty = vec![DMatrix::<f64>::zeros(p, nt); k];
    let mut ysum = vec![vec![0.0; nt]; k];
    let mut cnt = vec![0.0; k];
    let mut phi = vec![0.0; p];
    for i in 0..n {
        basis(&z, i, &monos, &mut phi);
        let f = fold[i];
        let g = &mut gram[f];
        for a in 0..p {
            for b in 0..=a {
                g[(a, b)] += phi[a] * phi[b];
            }
            for t in 0..nt {
                xty[f][(a, t)] += phi[a] * targets[t][i];
            }
        }
        for t in 0..nt {
            ysum[f][t] += targets[t][i];
        }
        cnt[f] += 1.0;
    }
    let g_all: DMatrix<f64> = gram.iter().sum();
    let c_all: DMatrix<f64> = xty.iter().sum();
    let mut sse = vec![0.0; nt];
    let mut sst = vec![0.0; nt];
    for f in 0..k {
        if cnt[f] == 0.0 {
            continue;
        }
        let mut g = &g_all - &gram[f];
        for a in 0..p {
            for b in 0..a {
                g[(b, a)] = g[(a, b)];
            }
        }
        let c = &c_all - &xty[f];
        let tr = (0..p).map(|a| g[(a, a)]).sum::<f64>() / p as f64;
        let mut lambda = settings.ridge_rel * tr.max(1e-300);
        let coef = loop {
            let mut gr = g.clone();
            for a in 1..p {
                gr[(a, a)] += lambda;
            }
            gr[(0, 0)] += 1e-12 * tr;
            if let Some(ch) = gr.cholesky() {
                break ch.solve(&c);
            }
            lambda *= 100.0;
            if lambda > tr {
                break DMatrix::zeros(p, nt);
            }
        };
        let n_train: f64 = cnt.iter().sum::<f64>() - cnt[f];
        let mean_train: Vec<f64> = (0..nt)
            .map(|t| (ysum.iter().map(|s| s[t]).sum::<f64>() - ysum[f][t]) / n_train.max(1.0))
            .collect();
        for i in (0..n).filter(|&i| fold[i] == f) {
            basis(&z, i, &monos, &mut phi);
            let ph = DVector::from_column_slice(&phi);
            for t in 0..nt {
                let pred = ph.dot(&coef.column(t));
                let y = targets[t][i];
                sse[t] += (y - pred) * (y - pred);
                sst[t] += (y - mean_train[t]) * (y - mean_train[t]);
            }
        }
    }
    (0..nt)
        .map(|t| {
            if sst[t] > 0.0 {
                1.0 - sse[t] / sst[t]
            } else {
                0.0
            }
        })
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Mean held-out `R^2` over `targets` of the feature subset `names` of `cands`.
pub fn score_subset(
    targets: &[(String, &[f64])],
    cands: &[(String, &[f64])],
    names: &[String],
    fold: &[usize],
    settings: &FitSettings,
) -> f64 {
    let feats: Vec<&[f64]> = names
        .iter()
        .map(|n| {
            cands
                .iter()
                .find(|(c, _)| c == n)
                .expect("known candidate")
                .1
        })
        .collect();
    let ys: Vec<&[f64]> = targets.iter().map(|(_, y)| *y).collect();
    mean(&cv_r2(&ys, &feats, fold, settings))
}

/// Greedy forward selection (see the module docs).
pub fn forward_select(
    targets: &[(String, &[f64])],
    cands: &[(String, &[f64])],
    fold: &[usize],
    settings: &FitSettings,
    min_gain: f64,
    max_features: usize,
) -> Selection {
    let baseline = score_subset(targets, cands, &[], fold, settings);
    let mut selected: Vec<String> = Vec::new();
    let mut current = baseline;
    let mut steps = Vec::new();
    while selected.len() < max_features.min(cands.len()) {
        use rayon::prelude::*;
        let mut trials: Vec<(String, f64)> = cands
            .par_iter()
            .filter(|(c, _)| !selected.contains(c))
            .map(|(c, _)| {
                let mut s = selected.clone();
                s.push(c.clone());
                (c.clone(), score_subset(targets, cands, &s, fold, settings))
            })
            .collect();
        trials.sort_by(|a, b| b.1.total_cmp(&a.1));
        let Some((best, score)) = trials.first().cloned() else {
            break;
        };
        let gain = score - current;
        let accepted = gain >= min_gain;
        steps.push(SelectionStep {
            feature: best.clone(),
            score,
            gain,
            accepted,
            runner_up: trials.get(1).cloned(),
        });
        if !accepted {
            break;
        }
        selected.push(best);
        current = score;
    }
    Selection {
        targets: targets.iter().map(|(n, _)| n.clone()).collect(),
        baseline,
        steps,
        selected,
        score: current,
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    use super::*;

    #[test]
    fn monomial_count_is_the_binomial() {
        // Monomials of degree <= d in k variables: C(k + d, d).
        assert_eq!(monomials(3, 3).len(), 20);
        assert_eq!(monomials(5, 3).len(), 56);
        assert_eq!(monomials(0, 3).len(), 1);
        assert_eq!(monomials(2, 1), vec![vec![0, 0], vec![1, 0], vec![0, 1]]);
    }

    #[test]
    fn cubic_data_are_fitted_exactly_held_out() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let d = Normal::new(0.0, 1.0).unwrap();
        let x: Vec<f64> = (0..2000).map(|_| d.sample(&mut rng)).collect();
        let w: Vec<f64> = (0..2000).map(|_| d.sample(&mut rng)).collect();
        let y: Vec<f64> = x
            .iter()
            .zip(&w)
            .map(|(a, b)| a * a * a - 2.0 * a * b + 0.5)
            .collect();
        let fold: Vec<usize> = (0..2000).map(|i| i / 400).collect();
        let s = FitSettings {
            degree: 3,
            ridge_rel: 1e-10,
            folds: 5,
        };
        let r2 = cv_r2(&[&y], &[&x, &w], &fold, &s);
        // In the span of the basis: only the ridge (1e-10) and round-off remain.
        assert!(r2[0] > 1.0 - 1e-8, "{r2:?}");
        // Without w, the product term is unexplained: 4 Var(a b) / Var(y) = 4 / 19.
        let r2x = cv_r2(&[&y], &[&x], &fold, &s);
        assert!((r2x[0] - (1.0 - 4.0 / 19.0)).abs() < 0.05, "{r2x:?}");
    }
}
