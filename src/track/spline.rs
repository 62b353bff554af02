//! Periodic splines on uniform knots: an interpolating cubic spline (the track's final
//! representation, evaluable on dual numbers) and a penalised cubic B-spline smoother
//! (P-spline, Eilers & Marx 1996) that removes the noise of surveyed centre lines.
//!
//! Both are written here because they are small and must be periodic: the crates that offer
//! splines (e.g. `splines`) have no periodic smoothing spline, and the cyclic systems here are
//! tiny (cyclic tridiagonal for the interpolant; a dense SPD system of a few thousand unknowns,
//! solved with faer, for the smoother).

use num_dual::DualNum;

/// A periodic cubic interpolating spline on uniform knots `s_i = i * h`, period `n * h`.
///
/// Segment `i` covers `[s_i, s_{i+1})` and is stored as `a + b*t + c*t^2 + d*t^3` with
/// `t = s - s_i` (units of the abscissa).
#[derive(Debug, Clone)]
pub struct PeriodicCubic {
    h: f64,
    coef: Vec<[f64; 4]>,
}

impl PeriodicCubic {
    /// Interpolates `values` at `s_i = i * h` (the last knot connects back to the first).
    ///
    /// # Panics
    /// If fewer than 3 values are given or `h` is not positive (bugs, not input errors).
    #[track_caller]
    pub fn interpolate(values: &[f64], h: f64) -> Self {
        let n = values.len();
        assert!(n >= 3, "periodic spline needs at least 3 knots, got {n}");
        assert!(
            h > 0.0 && h.is_finite(),
            "knot spacing must be positive, got {h}"
        );
        // Second derivatives m_i: m_{i-1} + 4 m_i + m_{i+1} = 6/h^2 (y_{i+1} - 2 y_i + y_{i-1}).
        let rhs: Vec<f64> = (0..n)
            .map(|i| {
                let yp = values[(i + 1) % n];
                let ym = values[(i + n - 1) % n];
                6.0 / (h * h) * (yp - 2.0 * values[i] + ym)
            })
            .collect();
        let m = solve_cyclic_tridiagonal(1.0, 4.0, 1.0, &rhs);
        let coef = (0..n)
            .map(|i| {
                let j = (i + 1) % n;
                let (y0, y1, m0, m1) = (values[i], values[j], m[i], m[j]);
                let b = (y1 - y0) / h - h * (2.0 * m0 + m1) / 6.0;
                [y0, b, m0 / 2.0, (m1 - m0) / (6.0 * h)]
            })
            .collect();
        Self { h, coef }
    }

    /// The period of the spline.
    pub fn period(&self) -> f64 {
        self.h * self.coef.len() as f64
    }

    /// Knot spacing.
    pub fn spacing(&self) -> f64 {
        self.h
    }

    /// Number of knots (= segments).
    pub fn len(&self) -> usize {
        self.coef.len()
    }

    /// True when the spline has no knots (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.coef.is_empty()
    }

    /// Segment index and local offset for `s` (wrapped into the period).
    #[inline]
    fn locate(&self, s: f64) -> (usize, f64) {
        let p = self.period();
        let mut w = s % p;
        if w < 0.0 {
            w += p;
        }
        let mut i = (w / self.h) as usize;
        if i >= self.coef.len() {
            i = self.coef.len() - 1;
        }
        (i, w - i as f64 * self.h)
    }

    /// Value at `s`.
    #[inline]
    pub fn eval(&self, s: f64) -> f64 {
        let (i, t) = self.locate(s);
        let [a, b, c, d] = self.coef[i];
        a + t * (b + t * (c + t * d))
    }

    /// Value, first and second derivative at `s`.
    #[inline]
    pub fn eval_d2(&self, s: f64) -> (f64, f64, f64) {
        let (i, t) = self.locate(s);
        let [a, b, c, d] = self.coef[i];
        (
            a + t * (b + t * (c + t * d)),
            b + t * (2.0 * c + 3.0 * t * d),
            2.0 * c + 6.0 * t * d,
        )
    }

    /// Value at a dual number `s`: derivatives with respect to `s` propagate exactly
    /// (the segment is chosen from the real part).
    #[inline]
    pub fn eval_dual<T: DualNum<f64>>(&self, s: T) -> T {
        let (i, t0) = self.locate(s.re());
        let [a, b, c, d] = self.coef[i];
        // t = s - s_i as a dual number: same derivative parts as s.
        let t = s.clone() - (s.re() - t0);
        ((t.clone() * d + c) * t.clone() + b) * t + a
    }
}

/// Solves a cyclic tridiagonal system with constant coefficients (`lower`, `diag`, `upper`)
/// by the Sherman–Morrison correction of the Thomas algorithm.
fn solve_cyclic_tridiagonal(lower: f64, diag: f64, upper: f64, rhs: &[f64]) -> Vec<f64> {
    let n = rhs.len();
    // A = T + u v^T with u = [gamma, 0, .., 0, lower], v = [1, 0, .., 0, upper / gamma].
    let gamma = -diag;
    let mut dmod = vec![diag; n];
    dmod[0] = diag - gamma;
    dmod[n - 1] = diag - lower * upper / gamma;
    let x = thomas(lower, &dmod, upper, rhs);
    let mut u = vec![0.0; n];
    u[0] = gamma;
    u[n - 1] = lower;
    let z = thomas(lower, &dmod, upper, &u);
    let vx = x[0] + upper / gamma * x[n - 1];
    let vz = z[0] + upper / gamma * z[n - 1];
    let fact = vx / (1.0 + vz);
    x.iter().zip(&z).map(|(xi, zi)| xi - fact * zi).collect()
}

fn thomas(lower: f64, diag: &[f64], upper: f64, rhs: &[f64]) -> Vec<f64> {
    let n = rhs.len();
    let mut c = vec![0.0; n];
    let mut d = vec![0.0; n];
    c[0] = upper / diag[0];
    d[0] = rhs[0] / diag[0];
    for i in 1..n {
        let m = diag[i] - lower * c[i - 1];
        c[i] = upper / m;
        d[i] = (rhs[i] - lower * d[i - 1]) / m;
    }
    let mut x = vec![0.0; n];
    x[n - 1] = d[n - 1];
    for i in (0..n - 1).rev() {
        x[i] = d[i] - c[i] * x[i + 1];
    }
    x
}

/// Uniform cubic B-spline kernel `B(t)`, `t` in knot units; support `(-2, 2)`.
#[inline]
fn bspline(t: f64) -> (f64, f64, f64) {
    // Returns value and first two derivatives with respect to t.
    let a = t.abs();
    let sg = t.signum();
    if a >= 2.0 {
        (0.0, 0.0, 0.0)
    } else if a >= 1.0 {
        let u = 2.0 - a;
        (u * u * u / 6.0, -sg * u * u / 2.0, u)
    } else {
        (
            2.0 / 3.0 - a * a + a * a * a / 2.0,
            sg * (-2.0 * a + 1.5 * a * a),
            -2.0 + 3.0 * a,
        )
    }
}

/// A periodic penalised cubic B-spline (P-spline) fitted to samples of several channels that
/// share abscissae (e.g. x and y of a centre line against chord length).
#[derive(Debug, Clone)]
pub struct PeriodicPSpline {
    /// Knot spacing (units of the abscissa).
    h: f64,
    /// Coefficients per channel, `m` each.
    coef: Vec<Vec<f64>>,
}

impl PeriodicPSpline {
    /// Fits `channels` (each sampled at `u`, period `period`) with `m` basis functions and a
    /// second-difference penalty of weight `lambda` (dimensionless; the filter's cut-off
    /// wavelength is about `2*pi*h*lambda^(1/4)`).
    ///
    /// # Panics
    /// On inconsistent lengths or `m < 4` (bugs).
    #[track_caller]
    pub fn fit(u: &[f64], channels: &[&[f64]], period: f64, m: usize, lambda: f64) -> Self {
        assert!(m >= 4, "P-spline needs at least 4 basis functions");
        for c in channels {
            assert_eq!(c.len(), u.len(), "channel length");
        }
        let h = period / m as f64;
        let mut ata = faer::Mat::<f64>::zeros(m, m);
        let mut atb = faer::Mat::<f64>::zeros(m, channels.len());
        for (k, &uk) in u.iter().enumerate() {
            let (idx, w) = basis_row(uk, h, m);
            for a in 0..4 {
                for b in 0..4 {
                    ata[(idx[a], idx[b])] += w[a] * w[b];
                }
                for (ch, c) in channels.iter().enumerate() {
                    atb[(idx[a], ch)] += w[a] * c[k];
                }
            }
        }
        // Periodic second-difference penalty D^T D: stencil [1, -4, 6, -4, 1].
        let stencil = [(0usize, 6.0), (1, -4.0), (2, 1.0)];
        for i in 0..m {
            for &(off, v) in &stencil {
                let j = (i + off) % m;
                ata[(i, j)] += lambda * v;
                if off != 0 {
                    ata[(j, i)] += lambda * v;
                }
            }
        }
        let llt = ata.as_ref().llt(faer::Side::Lower).expect(
            "P-spline normal matrix is SPD (penalty plus at least one sample per knot span)",
        );
        let sol = faer::linalg::solvers::Solve::solve(&llt, atb.as_ref());
        let coef = (0..channels.len())
            .map(|ch| (0..m).map(|i| sol[(i, ch)]).collect())
            .collect();
        Self { h, coef }
    }

    /// Value, first and second derivative of channel `ch` at `u`.
    pub fn eval_d2(&self, ch: usize, u: f64) -> (f64, f64, f64) {
        let m = self.coef[ch].len();
        let period = self.h * m as f64;
        let uw = u.rem_euclid(period);
        let base = (uw / self.h).floor() as isize;
        let mut v = (0.0, 0.0, 0.0);
        for j in (base - 1)..=(base + 2) {
            let t = uw / self.h - j as f64;
            let (b0, b1, b2) = bspline(t);
            let c = self.coef[ch][j.rem_euclid(m as isize) as usize];
            v.0 += c * b0;
            v.1 += c * b1 / self.h;
            v.2 += c * b2 / (self.h * self.h);
        }
        v
    }
}

/// Indices and weights of the four basis functions that are non-zero at `u`.
fn basis_row(u: f64, h: f64, m: usize) -> ([usize; 4], [f64; 4]) {
    let period = h * m as f64;
    let uw = u.rem_euclid(period);
    let base = (uw / h).floor() as isize;
    let mut idx = [0usize; 4];
    let mut w = [0.0; 4];
    for (k, j) in ((base - 1)..=(base + 2)).enumerate() {
        idx[k] = j.rem_euclid(m as isize) as usize;
        w[k] = bspline(uw / h - j as f64).0;
    }
    (idx, w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolant_reproduces_a_periodic_function() {
        let n = 200;
        let period = 2.0 * std::f64::consts::PI;
        let h = period / n as f64;
        let vals: Vec<f64> = (0..n).map(|i| (i as f64 * h).sin()).collect();
        let sp = PeriodicCubic::interpolate(&vals, h);
        for k in 0..1000 {
            let s = -3.0 + k as f64 * 0.0137;
            let (v, d1, d2) = sp.eval_d2(s);
            // Cubic spline error is O(h^4) for the value, O(h^3) / O(h^2) for the derivatives:
            // h = 0.031 gives ~1e-6, ~3e-5, ~1e-3.
            assert!((v - s.sin()).abs() < 2e-6, "value at {s}");
            assert!((d1 - s.cos()).abs() < 1e-4, "slope at {s}");
            assert!((d2 + s.sin()).abs() < 2e-3, "curvature at {s}");
        }
        // Knots are interpolated to round-off.
        for (i, v) in vals.iter().enumerate() {
            assert!((sp.eval(i as f64 * h) - v).abs() < 1e-12);
        }
    }

    #[test]
    fn dual_evaluation_carries_the_derivative() {
        let n = 50;
        let h = 0.1;
        let vals: Vec<f64> = (0..n).map(|i| ((i as f64) * 0.3).cos()).collect();
        let sp = PeriodicCubic::interpolate(&vals, h);
        for &s in &[0.01, 1.234, 4.99, 7.3] {
            let d = sp.eval_dual(num_dual::Dual64::new(s, 1.0));
            let (v, d1, _) = sp.eval_d2(s);
            assert!((d.re - v).abs() < 1e-14);
            assert!((d.eps - d1).abs() < 1e-12);
        }
    }

    #[test]
    fn pspline_without_penalty_follows_a_smooth_curve_and_filters_noise() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let period = 100.0;
        let n = 400;
        let u: Vec<f64> = (0..n).map(|i| i as f64 * period / n as f64).collect();
        let f = |x: f64| (2.0 * std::f64::consts::PI * x / period).sin() * 10.0;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.2).unwrap();
        let y: Vec<f64> = u.iter().map(|&x| f(x) + noise.sample(&mut rng)).collect();
        let sp = PeriodicPSpline::fit(&u, &[&y], period, 100, 50.0);
        let rms = (u
            .iter()
            .map(|&x| (sp.eval_d2(0, x).0 - f(x)).powi(2))
            .sum::<f64>()
            / n as f64)
            .sqrt();
        // Noise std 0.2 averaged over ~4 samples per knot and smoothed further: well below 0.1.
        assert!(rms < 0.06, "rms {rms}");
    }
}
