//! "Where": the residual of the nominal identified model localised along the track (bins of
//! `s`) and in operating regime (speed, lateral and longitudinal acceleration, steering rate,
//! front slip angle), before and after the effects found, plus the per-row series the report
//! plots against the regressors the candidate effects predict.

use serde::{Deserialize, Serialize};

use super::eval;
use super::search::{DiagnoseConfig, Diagnosis};
use crate::residual::LapData;
use crate::vehicle::Model;

/// One stretch of track.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// Start and end (m).
    pub s_start_m: f64,
    /// End (m).
    pub s_end_m: f64,
    /// Samples.
    pub samples: usize,
    /// RMS per state (`dvx, dvy, dyaw_rate`) before the effects.
    pub rms_before: [f64; 3],
    /// After.
    pub rms_after: [f64; 3],
    /// `sum_j (rms_j / overall rms_j)^2 / 3`: how much worse than average (1 = average).
    pub excess: f64,
}

/// One bin of one regime variable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegimeBin {
    /// Variable (`speed_m_s`, `abs_ay_m_s2`, `ax_m_s2`, `abs_steer_rate_rad_s`,
    /// `abs_slip_front_rad`).
    pub variable: String,
    /// Bin range.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
    /// Samples.
    pub samples: usize,
    /// RMS per state before.
    pub rms_before: [f64; 3],
    /// After.
    pub rms_after: [f64; 3],
}

/// Where the residual lives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Localization {
    /// The worst stretches of track (largest excess first, at most 8).
    pub segments: Vec<Segment>,
    /// Every regime bin.
    pub regimes: Vec<RegimeBin>,
    /// Per row (all fast rows): arc length (m).
    #[serde(skip)]
    pub s_m: Vec<f64>,
    /// Per row: residual before the effects.
    #[serde(skip)]
    pub before: Vec<[f64; 3]>,
    /// Per row: residual after.
    #[serde(skip)]
    pub after: Vec<[f64; 3]>,
    /// Per row: regressors `(name, values)`.
    #[serde(skip)]
    pub regressors: Vec<(String, Vec<f64>)>,
}

fn rms_of(r: &[[f64; 3]], idx: &[usize]) -> [f64; 3] {
    let n = idx.len().max(1) as f64;
    std::array::from_fn(|j| (idx.iter().map(|&i| r[i][j] * r[i][j]).sum::<f64>() / n).sqrt())
}

/// Localises the residual of `d.nominal_vehicle` (and of `d.vehicle`) on `data`.
pub fn locate(data: &LapData, d: &Diagnosis, config: &DiagnoseConfig) -> Localization {
    let mask: Vec<bool> = (0..data.len())
        .map(|i| data.x[i][0] >= config.min_speed_m_s)
        .collect();
    let rows: Vec<usize> = (0..data.len()).filter(|&i| mask[i]).collect();
    let m0 = Model::new(&d.nominal_vehicle);
    let before = eval::residuals(data, &m0, &mask);
    let after = eval::residuals(data, &Model::new(&d.vehicle), &mask);
    let s_m: Vec<f64> = rows.iter().map(|&i| data.s_m[i]).collect();
    let overall = eval::rms(&before);

    // Regressors.
    let speed: Vec<f64> = rows.iter().map(|&i| data.x[i][0]).collect();
    let ay: Vec<f64> = rows
        .iter()
        .map(|&i| (data.x[i][0] * data.x[i][2]).abs())
        .collect();
    let ax: Vec<f64> = rows.iter().map(|&i| data.accel_cmd_m_s2[i]).collect();
    let mut steer_rate = vec![0.0; rows.len()];
    for (k, &i) in rows.iter().enumerate() {
        let (a, b) = (i.saturating_sub(1), (i + 1).min(data.len() - 1));
        let dt = data.t_s[b] - data.t_s[a];
        if dt > 0.0 && data.segment[a] == data.segment[b] {
            steer_rate[k] = ((data.steer_rad[b] - data.steer_rad[a]) / dt).abs();
        }
    }
    let slip: Vec<f64> = rows
        .iter()
        .map(|&i| {
            let ue = Model::effective_inputs(
                &m0.params,
                &data.x[i],
                &[data.steer_rad[i], data.accel_cmd_m_s2[i]],
            );
            Model::slip_angles(&m0.params, &data.x[i], &ue[0])[0].abs()
        })
        .collect();
    let regressors = vec![
        ("speed_m_s".to_string(), speed),
        ("abs_ay_m_s2".to_string(), ay),
        ("ax_m_s2".to_string(), ax),
        ("abs_steer_rate_rad_s".to_string(), steer_rate),
        ("abs_slip_front_rad".to_string(), slip),
    ];

    // Stretches of track of the knot spacing.
    let length = config.track_length_m;
    let nb = ((length / config.knot_spacing_m).round() as usize).max(1);
    let db = length / nb as f64;
    let mut bins: Vec<Vec<usize>> = vec![Vec::new(); nb];
    for (k, s) in s_m.iter().enumerate() {
        bins[((s.rem_euclid(length) / db) as usize).min(nb - 1)].push(k);
    }
    let mut segments: Vec<Segment> = bins
        .iter()
        .enumerate()
        .filter(|(_, b)| b.len() >= 5)
        .map(|(k, b)| {
            let rb = rms_of(&before, b);
            Segment {
                s_start_m: k as f64 * db,
                s_end_m: (k + 1) as f64 * db,
                samples: b.len(),
                rms_before: rb,
                rms_after: rms_of(&after, b),
                excess: (0..3)
                    .map(|j| (rb[j] / overall[j].max(1e-12)).powi(2))
                    .sum::<f64>()
                    / 3.0,
            }
        })
        .collect();
    segments.sort_by(|a, b| b.excess.total_cmp(&a.excess));
    segments.truncate(8);

    // Regime bins: quintiles of each regressor.
    let mut regimes = Vec::new();
    for (name, v) in &regressors {
        let mut sorted: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        if sorted.len() < 10 {
            continue;
        }
        sorted.sort_by(f64::total_cmp);
        let q = |p: f64| sorted[((sorted.len() - 1) as f64 * p) as usize];
        let edges: Vec<f64> = (0..=5).map(|k| q(k as f64 / 5.0)).collect();
        for b in 0..5 {
            let (lo, hi) = (edges[b], edges[b + 1]);
            let idx: Vec<usize> = (0..v.len())
                .filter(|&k| v[k] >= lo && (v[k] < hi || (b == 4 && v[k] <= hi)))
                .collect();
            if idx.is_empty() {
                continue;
            }
            regimes.push(RegimeBin {
                variable: name.clone(),
                lo,
                hi,
                samples: idx.len(),
                rms_before: rms_of(&before, &idx),
                rms_after: rms_of(&after, &idx),
            });
        }
    }
    Localization {
        segments,
        regimes,
        s_m,
        before,
        after,
        regressors,
    }
}
