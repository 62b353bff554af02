//! Blocks and the block bootstrap: samples within a lap are not independent (neighbouring
//! samples share the same corner, the same tyre state), so resampling draws whole blocks.
//!
//! Blocks are laps when there are at least `min_blocks` of them; otherwise the rows (in time
//! order) are cut into `min_blocks` contiguous chunks of equal size, each still several seconds
//! long, far longer than the correlation time of the residuals (a fraction of a second).
//! A replicate draws as many blocks as there are, with replacement; the interval is the
//! percentile interval of the replicates.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// How the rows were grouped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlockKind {
    /// One block per lap.
    Lap,
    /// Contiguous time chunks (fewer laps than `min_blocks`).
    Time,
}

/// Row indices per block.
#[derive(Debug, Clone, PartialEq)]
pub struct Blocks {
    /// How the blocks were made.
    pub kind: BlockKind,
    /// Label of each block (the lap, or the chunk number).
    pub labels: Vec<i32>,
    /// Rows of each block.
    pub rows: Vec<Vec<usize>>,
}

impl Blocks {
    /// Groups rows by `lap` (or in time chunks when there are fewer than `min_blocks` laps).
    pub fn new(lap: &[i32], min_blocks: usize) -> Self {
        let mut labels: Vec<i32> = lap.to_vec();
        labels.sort_unstable();
        labels.dedup();
        if labels.len() >= min_blocks {
            let rows = labels
                .iter()
                .map(|l| (0..lap.len()).filter(|&i| lap[i] == *l).collect())
                .collect();
            return Self {
                kind: BlockKind::Lap,
                labels,
                rows,
            };
        }
        let n = lap.len();
        let k = min_blocks.min(n).max(1);
        let rows: Vec<Vec<usize>> = (0..k)
            .map(|b| (b * n / k..(b + 1) * n / k).collect())
            .collect();
        Self {
            kind: BlockKind::Time,
            labels: (0..k as i32).collect(),
            rows,
        }
    }

    /// Number of blocks.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether there are no blocks.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// One bootstrap replicate: rows of `len()` blocks drawn with replacement.
    pub fn resample(&self, rng: &mut ChaCha8Rng) -> Vec<usize> {
        let mut out = Vec::new();
        for _ in 0..self.len() {
            let b = rng.random_range(0..self.len());
            out.extend_from_slice(&self.rows[b]);
        }
        out
    }

    /// Fold of each row for `k`-fold cross-validation by block (round-robin over blocks).
    pub fn folds(&self, n_rows: usize, k: usize) -> Vec<usize> {
        let mut f = vec![0; n_rows];
        for (b, rows) in self.rows.iter().enumerate() {
            for &i in rows {
                f[i] = b % k;
            }
        }
        f
    }
}

/// Percentile interval `[q, 1 - q]` with `q = (1 - level) / 2` of `values` (NaNs ignored).
pub fn percentile_interval(values: &[f64], level: f64) -> (f64, f64) {
    let mut v: Vec<f64> = values.iter().cloned().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let q = (1.0 - level) / 2.0;
    let at = |p: f64| {
        let h = p * (v.len() - 1) as f64;
        let i = h.floor() as usize;
        let j = (i + 1).min(v.len() - 1);
        v[i] + (h - i as f64) * (v[j] - v[i])
    };
    (at(q), at(1.0 - q))
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    #[test]
    fn laps_or_time_chunks() {
        let lap: Vec<i32> = (0..100).map(|i| i / 10).collect();
        let b = Blocks::new(&lap, 8);
        assert_eq!(b.kind, BlockKind::Lap);
        assert_eq!(b.len(), 10);
        assert!(b.rows.iter().all(|r| r.len() == 10));
        let lap2: Vec<i32> = (0..100).map(|i| i / 50).collect();
        let b2 = Blocks::new(&lap2, 8);
        assert_eq!(b2.kind, BlockKind::Time);
        assert_eq!(b2.len(), 8);
        assert_eq!(b2.rows.iter().map(|r| r.len()).sum::<usize>(), 100);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let r = b.resample(&mut rng);
        assert_eq!(r.len(), 100);
        // Whole blocks: every drawn row's block-mates are drawn as a run.
        assert!(r.chunks(10).all(|c| c.windows(2).all(|w| w[1] == w[0] + 1)));
        let f = b.folds(100, 5);
        assert_eq!(f[0], 0);
        assert_eq!(f[15], 1);
        assert_eq!(f[55], 0);
    }

    #[test]
    fn percentile_interval_of_a_uniform_grid() {
        let v: Vec<f64> = (0..=100).map(|i| i as f64).collect();
        let (lo, hi) = percentile_interval(&v, 0.9);
        assert!((lo - 5.0).abs() < 1e-12 && (hi - 95.0).abs() < 1e-12);
    }
}
