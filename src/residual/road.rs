//! The road under a recorded trajectory: curvature and grade as piecewise-linear functions of
//! unwrapped progress `s_total`, built from the lap table's `kappa` and `grade_rad` columns.
//!
//! Residuals, linearisations and open-loop replays need `kappa(s)` near the recorded
//! trajectory (the Euler step's `A` carries `d kappa / d s`), but not the track file: the lap
//! table already holds the curvature the car saw. Evaluation is generic over dual numbers:
//! `v(s) = v_i + (s - s_i) (v_{i+1} - v_i) / (s_{i+1} - s_i)` on the interval holding `re(s)`,
//! constant beyond the ends.

use num_dual::DualNum;

use crate::vehicle::Road;

/// Curvature and grade sampled along unwrapped progress.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledRoad {
    s_m: Vec<f64>,
    kappa_1_m: Vec<f64>,
    grade_rad: Vec<f64>,
    /// Lookup grid: `cell_start[c]` is the last sample at or before `s_m[0] + c * cell_m`.
    /// A model evaluation looks the road up twice, and a binary search over a few laps'
    /// samples was a fifth of a diagnosis's time; the grid has about one sample per cell, so
    /// the scan from its entry is a step or two.
    cell_start: Vec<usize>,
    cell_m: f64,
}

impl SampledRoad {
    /// A road from samples; they are sorted by `s` and samples closer than 1 mm to the previous
    /// one are dropped (a stopped car repeats `s`). Panics on length mismatch (a bug).
    #[track_caller]
    pub fn new(s_m: &[f64], kappa_1_m: &[f64], grade_rad: &[f64]) -> Self {
        assert!(
            s_m.len() == kappa_1_m.len() && s_m.len() == grade_rad.len(),
            "road sample lengths"
        );
        let mut idx: Vec<usize> = (0..s_m.len()).collect();
        idx.sort_by(|&a, &b| s_m[a].total_cmp(&s_m[b]));
        let mut out = Self {
            s_m: Vec::with_capacity(idx.len()),
            kappa_1_m: Vec::with_capacity(idx.len()),
            grade_rad: Vec::with_capacity(idx.len()),
            cell_start: Vec::new(),
            cell_m: 1.0,
        };
        for i in idx {
            if out.s_m.last().is_some_and(|&l| s_m[i] - l < 1e-3) {
                continue;
            }
            out.s_m.push(s_m[i]);
            out.kappa_1_m.push(kappa_1_m[i]);
            out.grade_rad.push(grade_rad[i]);
        }
        let n = out.s_m.len();
        if n >= 2 {
            let (s0, span) = (out.s_m[0], out.s_m[n - 1] - out.s_m[0]);
            out.cell_m = span / n as f64;
            out.cell_start = (0..n)
                .map(|c| {
                    let at = s0 + c as f64 * out.cell_m;
                    out.s_m.partition_point(|&k| k <= at).max(1) - 1
                })
                .collect();
        }
        out
    }

    /// Index `i` of the interval `[s_m[i], s_m[i + 1])` holding `sr`, for `s_m[0] < sr <
    /// s_m[n - 1]`: the same as `partition_point(|k| k <= sr) - 1`.
    fn interval(&self, sr: f64) -> usize {
        let n = self.s_m.len();
        let c = (((sr - self.s_m[0]) / self.cell_m) as usize).min(self.cell_start.len() - 1);
        let mut i = self.cell_start[c];
        // The cell's start is rounded: step back if it is past `sr`, then forward.
        while i > 0 && self.s_m[i] > sr {
            i -= 1;
        }
        while i + 2 < n && self.s_m[i + 1] <= sr {
            i += 1;
        }
        i
    }

    fn eval<T: DualNum<f64>>(&self, v: &[f64], s: &T) -> T {
        let n = self.s_m.len();
        match n {
            0 => return T::from(0.0),
            1 => return T::from(v[0]),
            _ => {}
        }
        let sr = s.re();
        if sr <= self.s_m[0] {
            return T::from(v[0]);
        }
        if sr >= self.s_m[n - 1] {
            return T::from(v[n - 1]);
        }
        let i = self.interval(sr);
        let slope = (v[i + 1] - v[i]) / (self.s_m[i + 1] - self.s_m[i]);
        (s.clone() - self.s_m[i]) * slope + v[i]
    }

    /// Curvature at `s` (1/m).
    pub fn curvature_at(&self, s: f64) -> f64 {
        self.eval(&self.kappa_1_m, &s)
    }
}

impl Road for SampledRoad {
    fn curvature<T: DualNum<f64>>(&self, s: &T) -> T {
        self.eval(&self.kappa_1_m, s)
    }
    fn grade<T: DualNum<f64>>(&self, s: &T) -> T {
        self.eval(&self.grade_rad, s)
    }
}

#[cfg(test)]
mod tests {
    use num_dual::Dual64;

    use super::*;

    #[test]
    fn interpolates_and_differentiates_between_samples() {
        let road = SampledRoad::new(&[0.0, 10.0, 20.0], &[0.0, 0.01, -0.01], &[0.0, 0.02, 0.02]);
        let k = road.curvature(&Dual64::new(15.0, 1.0));
        // Exactly linear between samples: the value and slope are the chord's.
        assert!((k.re - 0.0).abs() < 1e-15);
        assert!((k.eps - (-0.002)).abs() < 1e-15);
        assert!((road.grade(&5.0) - 0.01).abs() < 1e-15);
        // Beyond the ends the values are held, the slope is zero.
        let k = road.curvature(&Dual64::new(30.0, 1.0));
        assert_eq!((k.re, k.eps), (-0.01, 0.0));
    }

    #[test]
    fn grid_lookup_finds_the_binary_search_interval() {
        // Uneven spacing (a car slowing and speeding up), lookups on, between and near samples.
        let s: Vec<f64> = (0..500)
            .map(|k| {
                let k = k as f64;
                k * (1.0 + 0.9 * (k * 0.05).sin())
            })
            .collect();
        let road = SampledRoad::new(&s, &vec![0.0; s.len()], &vec![0.0; s.len()]);
        let (lo, hi) = (road.s_m[0], road.s_m[road.s_m.len() - 1]);
        let mut probes: Vec<f64> = road
            .s_m
            .iter()
            .flat_map(|&x| [x, x + 1e-9, x - 1e-9])
            .collect();
        probes.extend((0..10_000).map(|k| lo + (hi - lo) * (k as f64 + 0.5) / 10_000.0));
        for sr in probes.into_iter().filter(|&x| x > lo && x < hi) {
            let want = road.s_m.partition_point(|&k| k <= sr) - 1;
            assert_eq!(road.interval(sr), want, "s = {sr}");
        }
    }

    #[test]
    fn repeated_progress_is_dropped_and_order_restored() {
        let road = SampledRoad::new(&[10.0, 0.0, 10.0, 5.0], &[1.0, 0.0, 9.0, 0.5], &[0.0; 4]);
        assert_eq!(road.s_m, vec![0.0, 5.0, 10.0]);
        assert!((road.curvature_at(7.5) - 0.75).abs() < 1e-15);
    }
}
