//! Equation-error residuals, effect signatures and open-loop replays of a vehicle on chosen
//! rows of a lap table: the measurements every score of the diagnosis is made of.
//!
//! Signals that act over time (`steering_lag`, `tire_relaxation`, a suspension lag) are filtered over whole
//! contiguous segments (their history starts at the segment's first sample), then the chosen
//! rows are evaluated: `r_i = xdot_i - f(x_i, u_i; theta)` for `vx, vy, yaw_rate`.

use crate::residual::{LapData, SampledRoad};
use crate::sysid::problem::{MAX_RK4_STEP_S, rk4_step, rk4_step_with_slip};
use crate::vehicle::{Model, signals};

/// The fitted states: `vx, vy, yaw_rate`.
pub const FIT_STATES: [&str; 3] = ["dvx", "dvy", "dyaw_rate"];

/// The contiguous segments with at least one masked row, each with its road and the model's
/// signals.
fn masked_segments<'a>(
    data: &'a LapData,
    model: &'a Model,
    mask: &'a [bool],
) -> impl Iterator<
    Item = (
        std::ops::Range<usize>,
        (SampledRoad, signals::SegmentSignals),
    ),
> + 'a {
    assert_eq!(mask.len(), data.len(), "row mask length");
    data.segment_ranges()
        .into_iter()
        .filter(|r| mask[r.clone()].iter().any(|&m| m))
        .map(|r| (r.clone(), data.segment_signals(model, r)))
}

/// Model derivatives `f(x_i, u_i)` of `vx, vy, yaw_rate` at the rows where `mask` is true, in
/// row order.
pub fn model_derivatives(data: &LapData, model: &Model, mask: &[bool]) -> Vec<[f64; 3]> {
    let mut out = Vec::new();
    for (r, (road, sig)) in masked_segments(data, model, mask) {
        for (j, i) in r.enumerate() {
            if !mask[i] {
                continue;
            }
            let u = sig.input(j, data.accel_cmd_m_s2[i]);
            let f = model.derivatives_with(&model.params, &road, &data.x[i], &u, sig.row(j));
            out.push([f[0], f[1], f[2]]);
        }
    }
    out
}

/// Equation-error residuals `xdot - f` of `vx, vy, yaw_rate` at the masked rows.
pub fn residuals(data: &LapData, model: &Model, mask: &[bool]) -> Vec<[f64; 3]> {
    let f = model_derivatives(data, model, mask);
    let rows = (0..data.len()).filter(|&i| mask[i]);
    f.iter()
        .zip(rows)
        .map(|(f, i)| std::array::from_fn(|j| data.xdot[i][j] - f[j]))
        .collect()
}

/// One-step prediction errors: for each masked row `i` whose next row is the next sample of
/// the same segment and masked too, `x_{i+1} - Phi_h(x_i)` for `vx, vy, yaw_rate`, where
/// `Phi_h` integrates the model (RK4, the row's input held, relaxed slips as states) from the
/// measured state over the sample step `h`. Unlike equation errors these use no
/// differentiated data: the Savitzky–Golay derivative smooths over 0.4 s, so at a braking
/// point it leads the measured state and the model's `f` does not, and whatever is fitted to
/// equation errors there absorbs that artefact. Returns the row `i` with each error (not
/// finite where the prediction diverged).
pub fn one_step_errors(data: &LapData, model: &Model, mask: &[bool]) -> Vec<(usize, [f64; 3])> {
    let mut out = Vec::new();
    for (r, (road, sig)) in masked_segments(data, model, mask) {
        for i in r.start..r.end - 1 {
            if !(mask[i] && mask[i + 1]) {
                continue;
            }
            let h = data.t_s[i + 1] - data.t_s[i];
            let m = (h / MAX_RK4_STEP_S).ceil().max(1.0) as usize;
            let u = sig.input(i - r.start, data.accel_cmd_m_s2[i]);
            let row = sig.row(i - r.start);
            let mut x = data.x[i];
            let mut slip = row.slip_rad;
            for _ in 0..m {
                (x, slip) = rk4_step_with_slip(
                    model,
                    &model.params,
                    &road,
                    &x,
                    slip.as_ref(),
                    &u,
                    row.ax_load_m_s2,
                    h / m as f64,
                );
            }
            // A diverged prediction stays in the list as non-finite errors, so that the lists
            // of two vehicles on the same rows pair up row by row.
            let xm = data.x[i + 1];
            out.push((i, [xm[0] - x[0], xm[1] - x[1], xm[2] - x[2]]));
        }
    }
    out
}

/// Sum of squares per state.
pub fn sse(r: &[[f64; 3]]) -> [f64; 3] {
    std::array::from_fn(|j| r.iter().map(|v| v[j] * v[j]).sum())
}

/// RMS per state.
pub fn rms(r: &[[f64; 3]]) -> [f64; 3] {
    let n = r.len().max(1) as f64;
    let s = sse(r);
    std::array::from_fn(|j| (s[j] / n).sqrt())
}

/// Integrated autocorrelation time (samples) of each state's series, `1 + 2 sum rho_k` summed
/// to the first non-positive `rho_k` (rows are treated as one series; gaps between laps are
/// few against the lap length).
pub fn autocorrelation_time(r: &[[f64; 3]]) -> [f64; 3] {
    std::array::from_fn(|j| {
        let v: Vec<f64> = r.iter().map(|x| x[j]).collect();
        let n = v.len();
        if n < 20 {
            return 1.0;
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        if var <= 0.0 {
            return 1.0;
        }
        let mut tau = 1.0;
        for lag in 1..(n / 4).min(400) {
            let c = (0..n - lag)
                .map(|i| (v[i] - mean) * (v[i + lag] - mean))
                .sum::<f64>()
                / (n - lag) as f64;
            let rho = c / var;
            if rho <= 0.0 {
                break;
            }
            tau += 2.0 * rho;
        }
        tau
    })
}

/// An open-loop replay of recorded inputs from a measured start.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayRun {
    /// Time since the start (s).
    pub t_s: Vec<f64>,
    /// Simulated states until the replay stopped (left the road, stopped or diverged).
    pub x: Vec<[f64; 6]>,
    /// RMS error of `vx, vy, yaw_rate, e_psi, e_y` over the first 5 s.
    pub rms_5s: [f64; 5],
    /// Time until the simulated `e_y` is 1 m off the measured one (s; the replay's length when
    /// it never is).
    pub time_to_1m_s: f64,
}

/// The rows of the longest contiguous run of fast rows in `lap`.
pub fn longest_run(data: &LapData, lap: i32, min_speed: f64) -> Vec<usize> {
    let rows: Vec<usize> = (0..data.len())
        .filter(|&i| data.lap[i] == lap && data.x[i][0] >= min_speed)
        .collect();
    let mut best: &[usize] = &[];
    let mut start = 0;
    for k in 1..=rows.len() {
        if k == rows.len()
            || rows[k] != rows[k - 1] + 1
            || data.segment[rows[k]] != data.segment[rows[k - 1]]
        {
            if k - start > best.len() {
                best = &rows[start..k];
            }
            start = k;
        }
    }
    best.to_vec()
}

/// Replays `rows` (one contiguous run) with the model (steady-state slips: relaxation is not
/// simulated).
pub fn replay(data: &LapData, model: &Model, rows: &[usize]) -> Option<ReplayRun> {
    if rows.len() < 3 {
        return None;
    }
    let seg = data
        .segment_ranges()
        .into_iter()
        .find(|r| r.contains(&rows[0]))?;
    let (road, sig) = data.segment_signals(model, seg.clone());
    let mut x = data.x[rows[0]];
    let mut xs = vec![x];
    for w in rows.windows(2) {
        let h = data.t_s[w[1]] - data.t_s[w[0]];
        let m = (h / MAX_RK4_STEP_S).ceil().max(1.0) as usize;
        let u = sig.input(w[0] - seg.start, data.accel_cmd_m_s2[w[0]]);
        let ax_load = sig.row(w[0] - seg.start).ax_load_m_s2;
        for _ in 0..m {
            x = rk4_step(model, &model.params, &road, &x, &u, ax_load, h / m as f64);
        }
        if !x.iter().all(|v| v.is_finite()) || x[0] < 1.0 || x[4].abs() > 50.0 {
            break;
        }
        xs.push(x);
    }
    let t0 = data.t_s[rows[0]];
    let t_s: Vec<f64> = rows[..xs.len()].iter().map(|&i| data.t_s[i] - t0).collect();
    let k5 = t_s.iter().take_while(|&&t| t <= 5.0).count().max(1);
    let rms_5s = std::array::from_fn(|j| {
        (xs[..k5]
            .iter()
            .zip(rows)
            .map(|(s, &i)| (s[j] - data.x[i][j]).powi(2))
            .sum::<f64>()
            / k5 as f64)
            .sqrt()
    });
    let time_to_1m_s = xs
        .iter()
        .zip(rows)
        .zip(&t_s)
        .find(|((s, i), _)| (s[4] - data.x[**i][4]).abs() > 1.0)
        .map_or(*t_s.last().unwrap_or(&0.0), |(_, t)| *t);
    Some(ReplayRun {
        t_s,
        x: xs,
        rms_5s,
        time_to_1m_s,
    })
}

/// Simulation-error residuals: the masked rows are cut into windows of at most `horizon`
/// consecutive rows; each window starts at the measured state (and, with `tire_relaxation`,
/// at the relaxed slip of the recorded signals) and is integrated with RK4 and the recorded
/// (lagged) inputs held between samples; the residual of each later row is
/// `x_simulated - x_measured` for `vx, vy, yaw_rate`. It uses no differentiated data, so it is
/// free of the Savitzky–Golay smoothing that equation errors see at every step of a 20 Hz
/// command (a smoothing a steering lag would otherwise "explain").
pub fn sim_residuals(
    data: &LapData,
    model: &Model,
    mask: &[bool],
    horizon: usize,
) -> Vec<[f64; 3]> {
    use rayon::prelude::*;
    let horizon = horizon.max(2);
    let segments: Vec<_> = masked_segments(data, model, mask).collect();
    // Windows `(segment, start, end)` of consecutive masked rows.
    let mut windows = Vec::new();
    for (q, (r, _)) in segments.iter().enumerate() {
        let mut k = r.start;
        while k < r.end {
            if !mask[k] {
                k += 1;
                continue;
            }
            let start = k;
            let mut end = k + 1;
            while end < r.end && mask[end] && end - start < horizon {
                end += 1;
            }
            windows.push((q, start, end));
            k = end;
        }
    }
    // The windows are independent: one half per core (as sysid's passes, see its TASKS).
    let per_task = windows.len().div_ceil(2).max(1);
    let runs: Vec<Vec<[f64; 3]>> = windows
        .par_iter()
        .with_min_len(per_task)
        .map(|&(q, start, end)| {
            let (r, (road, sig)) = &segments[q];
            let mut out = Vec::with_capacity(end - start);
            let mut x = data.x[start];
            let mut slip = sig.row(start - r.start).slip_rad;
            let mut ok = true;
            for i in start..end - 1 {
                let h = data.t_s[i + 1] - data.t_s[i];
                let m = (h / MAX_RK4_STEP_S).ceil().max(1.0) as usize;
                // With a lag, `sig.steer` is already the mean road-wheel angle over the interval.
                let u = sig.input(i - r.start, data.accel_cmd_m_s2[i]);
                let ax_load = sig.row(i - r.start).ax_load_m_s2;
                for _ in 0..m {
                    let hm = h / m as f64;
                    (x, slip) = rk4_step_with_slip(
                        model,
                        &model.params,
                        road,
                        &x,
                        slip.as_ref(),
                        &u,
                        ax_load,
                        hm,
                    );
                }
                if !x.iter().all(|v| v.is_finite()) || x[0] < 0.5 {
                    ok = false;
                }
                let xm = data.x[i + 1];
                out.push(if ok {
                    [x[0] - xm[0], x[1] - xm[1], x[2] - xm[2]]
                } else {
                    // A diverged window counts as a large error, not as a missing one.
                    [10.0, 10.0, 10.0]
                });
            }
            out
        })
        .collect();
    runs.concat()
}
