//! Dependence measures between one residual and one candidate feature: Pearson, Spearman,
//! distance correlation, and partial correlation given the other candidates.
//!
//! Distance correlation (Székely, Rizzo and Bakirov 2007) is zero only for independent
//! variables and sees non-monotone dependence (`y = x^2`) that both rank and linear correlation
//! miss. With `a_ij = |x_i - x_j|`, `b_ij = |y_i - y_j|`, row means `a_i.`, grand mean `a..`,
//! and the doubly centred `A_ij = a_ij - a_i. - a_.j + a..`:
//!
//! ```text
//! sum_ij A_ij B_ij = sum_ij a_ij b_ij - 2 n sum_i a_i. b_i. + n^2 a.. b..
//! dCor^2 = dCov^2(x, y) / sqrt(dCov^2(x, x) dCov^2(y, y))
//! ```
//!
//! so one pass over the pairs suffices and no `n x n` matrix is stored. The pass is `O(n^2)`:
//! callers subsample (see `FeatureConfig::dcor_max_samples`). No maintained Rust crate offers
//! distance correlation, hence this implementation.

/// Pearson correlation (NaN when either variance is zero).
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    assert_eq!(x.len(), y.len(), "pearson lengths");
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        let (dx, dy) = (a - mx, b - my);
        sxy += dx * dy;
        sxx += dx * dx;
        syy += dy * dy;
    }
    sxy / (sxx * syy).sqrt()
}

/// Ranks `1..=n`, ties get their average rank.
pub fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for k in i..=j {
            r[idx[k]] = avg;
        }
        i = j + 1;
    }
    r
}

/// Spearman rank correlation.
pub fn spearman(x: &[f64], y: &[f64]) -> f64 {
    pearson(&ranks(x), &ranks(y))
}

/// Distance correlation (the V-statistic, in [0, 1]); 0 when either variable is constant.
pub fn distance_correlation(x: &[f64], y: &[f64]) -> f64 {
    assert_eq!(x.len(), y.len(), "dcor lengths");
    let n = x.len();
    if n < 2 {
        return 0.0;
    }
    let mut ra = vec![0.0; n];
    let mut rb = vec![0.0; n];
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (xi, yi) = (x[i], y[i]);
        let (mut ai, mut bi, mut abi, mut aai, mut bbi) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for j in 0..n {
            let a = (xi - x[j]).abs();
            let b = (yi - y[j]).abs();
            ai += a;
            bi += b;
            abi += a * b;
            aai += a * a;
            bbi += b * b;
        }
        ra[i] = ai;
        rb[i] = bi;
        sab += abi;
        saa += aai;
        sbb += bbi;
    }
    let nf = n as f64;
    for v in ra.iter_mut().chain(rb.iter_mut()) {
        *v /= nf;
    }
    let ga = ra.iter().sum::<f64>() / nf;
    let gb = rb.iter().sum::<f64>() / nf;
    let cross = |s: f64, p: &[f64], q: &[f64], gp: f64, gq: f64| {
        let m: f64 = p.iter().zip(q).map(|(u, v)| u * v).sum();
        (s - 2.0 * nf * m + nf * nf * gp * gq) / (nf * nf)
    };
    let dxy = cross(sab, &ra, &rb, ga, gb).max(0.0);
    let dxx = cross(saa, &ra, &ra, ga, ga);
    let dyy = cross(sbb, &rb, &rb, gb, gb);
    if dxx <= 0.0 || dyy <= 0.0 {
        return 0.0;
    }
    (dxy / (dxx * dyy).sqrt()).sqrt()
}

/// Pearson correlation matrix of columns (each a variable).
pub fn correlation_matrix(cols: &[&[f64]]) -> nalgebra::DMatrix<f64> {
    let k = cols.len();
    let mut r = nalgebra::DMatrix::<f64>::identity(k, k);
    for i in 0..k {
        for j in 0..i {
            let c = pearson(cols[i], cols[j]);
            r[(i, j)] = c;
            r[(j, i)] = c;
        }
    }
    r
}

/// Partial correlations of `y` with each column given all the others, from the inverse of the
/// joint correlation matrix: `rho_i = -P_0i / sqrt(P_00 P_ii)`, `P = R^-1`. A nearly singular
/// `R` (collinear candidates) is regularised by `1e-9` on the diagonal.
pub fn partial_correlations(y: &[f64], cols: &[&[f64]]) -> Vec<f64> {
    let mut all: Vec<&[f64]> = vec![y];
    all.extend_from_slice(cols);
    let mut r = correlation_matrix(&all);
    for i in 0..r.nrows() {
        r[(i, i)] += 1e-9;
    }
    let Some(p) = r.try_inverse() else {
        return vec![f64::NAN; cols.len()];
    };
    (1..=cols.len())
        .map(|i| -p[(0, i)] / (p[(0, 0)] * p[(i, i)]).sqrt())
        .collect()
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    use super::*;

    fn normal(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let d = Normal::new(0.0, 1.0).unwrap();
        (0..n).map(|_| d.sample(&mut rng)).collect()
    }

    #[test]
    fn known_values() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        let y = [2.0, 4.0, 6.0, 8.0, 10.0];
        // Exact linear relation: all three measures are 1 (to round-off).
        assert!((pearson(&x, &y) - 1.0).abs() < 1e-15);
        assert!((spearman(&x, &y) - 1.0).abs() < 1e-15);
        assert!((distance_correlation(&x, &y) - 1.0).abs() < 1e-12);
        // Monotone but non-linear: Spearman 1, Pearson below.
        let y3: Vec<f64> = x.iter().map(|v: &f64| v.powi(5)).collect();
        assert!((spearman(&x, &y3) - 1.0).abs() < 1e-15);
        assert!(pearson(&x, &y3) < 0.95);
        assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), vec![3.5, 1.0, 3.5, 2.0]);
    }

    #[test]
    fn distance_correlation_matches_the_double_centred_definition() {
        let x = normal(60, 1);
        let y: Vec<f64> = x
            .iter()
            .zip(normal(60, 2))
            .map(|(a, e)| a * a + 0.3 * e)
            .collect();
        // Direct definition with n x n matrices.
        let n = x.len();
        let centred = |v: &[f64]| {
            let mut m = nalgebra::DMatrix::<f64>::from_fn(n, n, |i, j| (v[i] - v[j]).abs());
            let rows: Vec<f64> = (0..n).map(|i| m.row(i).sum() / n as f64).collect();
            let g = rows.iter().sum::<f64>() / n as f64;
            for i in 0..n {
                for j in 0..n {
                    m[(i, j)] += g - rows[i] - rows[j];
                }
            }
            m
        };
        let (a, b) = (centred(&x), centred(&y));
        let v = |p: &nalgebra::DMatrix<f64>, q: &nalgebra::DMatrix<f64>| {
            p.component_mul(q).sum() / (n * n) as f64
        };
        let direct = (v(&a, &b) / (v(&a, &a) * v(&b, &b)).sqrt()).sqrt();
        // Same sums in another order: round-off of n^2 = 3600 terms of size ~1.
        assert!((distance_correlation(&x, &y) - direct).abs() < 1e-12);
        // y = x^2 + noise: Pearson near 0 (symmetric x), dCor clearly positive.
        assert!(pearson(&x, &y).abs() < 0.35);
        assert!(direct > 0.4, "{direct}");
    }

    #[test]
    fn independent_variables_have_small_dependence() {
        let x = normal(800, 3);
        let y = normal(800, 4);
        // Sampling sd of Pearson is 1/sqrt(n) = 0.035: 4 sd.
        assert!(pearson(&x, &y).abs() < 0.14);
        // dCor of independent normals at n = 800 is ~0.05 (its bias is O(n^-1/2)).
        assert!(distance_correlation(&x, &y) < 0.12);
    }

    #[test]
    fn partial_correlation_separates_a_collinear_twin() {
        let a = normal(4000, 5);
        let e = normal(4000, 6);
        let twin: Vec<f64> = a.iter().zip(&e).map(|(u, v)| u + 0.1 * v).collect();
        let noise = normal(4000, 7);
        let y: Vec<f64> = a.iter().zip(&noise).map(|(u, v)| u + 0.05 * v).collect();
        assert!(pearson(&a, &twin) > 0.99);
        let p = partial_correlations(&y, &[&a, &twin]);
        // Given a, the twin adds only its own noise: partial correlation ~ 0 (sd 1/sqrt(n)
        // = 0.016, 5 sd). Given the twin, a keeps variance 0.01 against noise 0.0025 in y:
        // partial correlation sqrt(0.01 / 0.0125) = 0.89.
        assert!(p[1].abs() < 0.08, "{p:?}");
        assert!(p[0] > 0.5, "{p:?}");
    }
}
