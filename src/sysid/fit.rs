//! The identification run: data split, equation-error fit with reweighting, simulation-error
//! refinement, uncertainty, identifiability, validation and replay.

use std::ops::Range;

use argmin::core::observers::ObserverMode;
use argmin::core::{Executor, State, TerminationReason};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::SysidError;
use super::lm::{IterLog, LeastSquares, LevenbergMarquardt, LogObserver};
use super::params::{ParamId, Scaled, scale_free};
use super::problem::{
    EquationError, FitData, FitRow, MultipleShooting, params_at, rk4_step, shooting_windows,
};
use crate::residual::{LapData, SampledRoad};
use crate::vehicle::{G_M_S2, Model, ModelParams, RowSignals, VehicleParams};

/// Shooting windows `(first row, rows)`.
type Windows = Vec<(usize, usize)>;

/// Which laps are held out for validation.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Holdout {
    /// The last complete lap when there are two or more, else the last lap (when there are
    /// at least two laps).
    Last,
    /// None: validate on the training data (said so in the result).
    None,
    /// These laps.
    Laps(Vec<i32>),
}

/// Settings of the simulation-error refinement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShootingConfig {
    /// Horizon of each window (s); default 1.
    pub horizon_s: f64,
    /// Iterations of the solver; default 30.
    pub max_iters: u64,
    /// Every how many windows one is used (1: all); a screening's coarser, cheaper pass.
    #[serde(default = "one")]
    pub window_stride: usize,
}

fn one() -> usize {
    1
}

/// Settings of the identification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SysidConfig {
    /// Samples slower than this are not used (m/s); default 5 (slip angles need speed).
    pub min_speed_m_s: f64,
    /// Held-out laps; default the last lap.
    pub holdout: Holdout,
    /// States whose equations are fitted; default `vx, vy, yaw_rate` (the kinematic ones have
    /// no parameters).
    pub fit_states: [bool; 6],
    /// Iterations of the equation-error solver per pass; default 100.
    pub max_iters: u64,
    /// Extra equation-error passes with weights `1 / RMS` re-estimated at the solution;
    /// default 2.
    pub reweight_passes: usize,
    /// Simulation-error refinement; default on, 1 s windows. It uses no differentiated data,
    /// so it is free of the bias that smoothed (Savitzky–Golay) derivatives give the equation
    /// error when inputs step at the control rate. Its nodes are pinned to the measured
    /// states, so noise on those states enters every residual of a window: its standard
    /// errors are optimistic on noisy data.
    pub shooting: Option<ShootingConfig>,
    /// Samples required per free parameter; default 20.
    pub samples_per_param: usize,
    /// Converged when an accepted step lowers the cost by less than this fraction; 1e-10.
    pub tol_cost_rel: f64,
    /// Converged when the largest step in scaled parameters is below this; 1e-8.
    pub tol_step: f64,
    /// Non-identifiable when the smallest eigenvalue of the unit-diagonal information matrix
    /// is below this fraction of the largest; default 1e-8.
    pub tol_identifiable: f64,
    /// Warn when a relative standard error exceeds this; default 0.25.
    pub max_rel_std_err: f64,
}

impl Default for SysidConfig {
    fn default() -> Self {
        Self {
            min_speed_m_s: 5.0,
            holdout: Holdout::Last,
            fit_states: [true, true, true, false, false, false],
            max_iters: 100,
            reweight_passes: 2,
            shooting: Some(ShootingConfig {
                horizon_s: 1.0,
                max_iters: 30,
                window_stride: 1,
            }),
            samples_per_param: 20,
            tol_cost_rel: 1e-10,
            tol_step: 1e-8,
            tol_identifiable: 1e-8,
            max_rel_std_err: 0.25,
        }
    }
}

impl SysidConfig {
    /// Checks every setting.
    pub fn validate(&self) -> Result<(), SysidError> {
        let bad = |name: &str, value: String, need: &str| {
            Err(SysidError::InvalidConfig {
                name: name.into(),
                value,
                need: need.into(),
            })
        };
        if !(self.min_speed_m_s.is_finite() && self.min_speed_m_s > 0.0) {
            return bad(
                "min-speed",
                self.min_speed_m_s.to_string(),
                "a positive speed (m/s)",
            );
        }
        if !self.fit_states[..3].iter().any(|&b| b) {
            return bad(
                "fit-states",
                "none".into(),
                "at least one of vx, vy, yaw_rate",
            );
        }
        if self.max_iters == 0 {
            return bad("max-iters", "0".into(), ">= 1");
        }
        if let Some(s) = &self.shooting
            && !(s.horizon_s.is_finite() && s.horizon_s > 0.0 && s.horizon_s <= 10.0)
        {
            // Open-loop simulations longer than a few seconds drift off any real car (and
            // the cost grows with the horizon); 10 s is far beyond the useful range.
            return bad(
                "shooting-horizon",
                s.horizon_s.to_string(),
                "in (0, 10] s (or 0 to turn it off)",
            );
        }
        if self.samples_per_param == 0 {
            return bad("samples-per-param", "0".into(), ">= 1");
        }
        Ok(())
    }
}

/// One estimated parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamEstimate {
    /// Name (`izz`, `front_b`, ...).
    pub name: String,
    /// Unit.
    pub unit: String,
    /// Key in the vehicle file.
    pub key: String,
    /// Starting value.
    pub initial: f64,
    /// Estimate.
    pub value: f64,
    /// Standard error from the Gauss–Newton covariance.
    pub std_err: f64,
}

/// How one solver stage went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageLog {
    /// `equation_error`, `equation_error_reweighted_<k>` or `multiple_shooting`.
    pub stage: String,
    /// Iterations.
    pub iterations: u64,
    /// Cost at the start and at the best point.
    pub cost_start: f64,
    /// Best cost.
    pub cost_best: f64,
    /// Why it stopped.
    pub termination: String,
    /// Whether it converged.
    pub converged: bool,
    /// Weights `1 / RMS` per state used.
    pub weights: [f64; 6],
    /// The iteration log.
    pub log: Vec<IterLog>,
}

/// Identifiability from the scaled information matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identifiability {
    /// Eigenvalues of the unit-diagonal information matrix, ascending.
    pub eigenvalues: Vec<f64>,
    /// `lambda_max / lambda_min`.
    pub condition_number: f64,
    /// The eigenvector of the smallest eigenvalue, components above 0.2 in magnitude:
    /// the parameter combination the data determine least (in scaled, relative units).
    pub weakest: Vec<(String, f64)>,
    /// Whether the smallest eigenvalue is above `tol_identifiable` times the largest.
    pub identifiable: bool,
}

/// An open-loop replay of recorded inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Replay {
    /// The lap replayed.
    pub lap: i32,
    /// Time (s).
    pub t_s: Vec<f64>,
    /// Measured states.
    pub measured: Vec<[f64; 6]>,
    /// Simulated with the starting parameters (until it left the road or stopped).
    pub initial: Vec<[f64; 6]>,
    /// Simulated with the identified parameters.
    pub identified: Vec<[f64; 6]>,
    /// RMS error of each state over the replay (initial parameters).
    pub rms_initial: [f64; 6],
    /// RMS error of each state over the replay (identified parameters).
    pub rms_identified: [f64; 6],
    /// RMS over the first 5 s (initial).
    pub rms_5s_initial: [f64; 6],
    /// RMS over the first 5 s (identified).
    pub rms_5s_identified: [f64; 6],
}

/// Everything an identification run produces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SysidResult {
    /// The vehicle with the identified values.
    pub vehicle: VehicleParams,
    /// Estimates in the order of the free list.
    pub parameters: Vec<ParamEstimate>,
    /// Correlation matrix of the estimates.
    pub correlation: Vec<Vec<f64>>,
    /// Identifiability analysis.
    pub identifiability: Identifiability,
    /// Solver stages.
    pub stages: Vec<StageLog>,
    /// Whether every stage converged.
    pub converged: bool,
    /// Human-readable warnings.
    pub warnings: Vec<String>,
    /// Equation-error RMS per state on the validation rows, starting parameters.
    pub rms_before: [f64; 6],
    /// Equation-error RMS per state on the validation rows, identified parameters.
    pub rms_after: [f64; 6],
    /// The same on the training rows.
    pub rms_train_before: [f64; 6],
    /// The same on the training rows.
    pub rms_train_after: [f64; 6],
    /// What the validation rows are (`held-out laps [..]` or `training data`).
    pub validation_on: String,
    /// Laps fitted on.
    pub laps_fit: Vec<i32>,
    /// Laps held out.
    pub laps_holdout: Vec<i32>,
    /// Samples fitted on.
    pub samples_fit: usize,
    /// Samples validated on.
    pub samples_holdout: usize,
    /// Integrated autocorrelation time of the final equation-error residuals (samples): the
    /// standard errors assume independent samples and are too small by about its square root.
    pub autocorrelation_samples: f64,
    /// Open-loop replay of one validation lap.
    pub replay: Option<Replay>,
}

/// Row indices of `data` to use: fast enough, in `laps` (or not in them).
fn rows_of(data: &LapData, laps: &[i32], inside: bool, min_speed: f64) -> Vec<usize> {
    (0..data.len())
        .filter(|&i| laps.contains(&data.lap[i]) == inside && data.x[i][0] >= min_speed)
        .collect()
}

/// Quantile of the friction the laps' lateral acceleration needs, `m |vy' + r vx| / F_z`
/// (`F_z` with the model's downforce): robust to a few noisy derivative samples.
const FRICTION_NEEDED_QUANTILE: f64 = 0.99;

/// The friction coefficient that the training rows' lateral acceleration needs (its
/// [`FRICTION_NEEDED_QUANTILE`]), or `None` without rows.
///
/// In a steady corner (`r' = 0`) each axle carries lateral force in proportion to its static
/// load, so each axle's utilisation equals the car's `a_y / g`: neither axle's `mu` can be
/// below it.
fn friction_needed(data: &LapData, rows: &[usize], model: &Model) -> Option<f64> {
    let p = &model.params;
    let m = p.mass_kg;
    let mut need: Vec<f64> = rows
        .iter()
        .map(|&i| {
            let (x, xd) = (&data.x[i], &data.xdot[i]);
            let lift = p
                .downforce
                .map_or(0.0, |(cla, _)| 0.5 * model.rho_kg_m3 * cla * x[0] * x[0]);
            m * (xd[1] + x[2] * x[0]).abs() / (m * G_M_S2 + lift)
        })
        .filter(|v| v.is_finite())
        .collect();
    if need.is_empty() {
        return None;
    }
    need.sort_by(f64::total_cmp);
    let k = ((need.len() - 1) as f64 * FRICTION_NEEDED_QUANTILE).round() as usize;
    Some(need[k])
}

/// Starts a free friction coefficient that is below what the laps need at that need instead.
///
/// Why: an axle whose curve peaks below the forces the data show is a local minimum of the
/// equation error. From `mu` 30 % low and `C` high (a curve that peaks early and falls off),
/// Levenberg-Marquardt flattens the curve (`C` -> 0.5, `E` -> -10, `mu` x2) rather than raise
/// its peak. The start only moves up: a start above the need is the user's information.
fn raise_friction_start(scaled: &mut [Scaled], need: f64, warnings: &mut Vec<String>) {
    for s in scaled.iter_mut() {
        if matches!(s.id, ParamId::FrontMu | ParamId::RearMu) && s.theta0 < need {
            warnings.push(format!(
                "`{}` starts at {need:.3}, not at the vehicle file's {:.3}: the laps' lateral \
                 acceleration needs at least that friction ({:.0}th percentile)",
                s.id.name(),
                s.theta0,
                100.0 * FRICTION_NEEDED_QUANTILE
            ));
            *s = Scaled::new(s.id, need);
        }
    }
}

/// Per-segment roads, and the model inputs (lagged steer) and signals over the whole table.
struct Signals {
    roads: Vec<SampledRoad>,
    road_of_row: Vec<usize>,
    u: Vec<[f64; 2]>,
    row: Vec<RowSignals<f64>>,
}

fn signals_of(data: &LapData, model: &Model) -> Signals {
    let mut out = Signals {
        roads: Vec::new(),
        road_of_row: vec![0; data.len()],
        u: vec![[0.0; 2]; data.len()],
        row: vec![RowSignals::NONE; data.len()],
    };
    for (k, r) in data.segment_ranges().into_iter().enumerate() {
        let (road, sig) = data.segment_signals(model, r.clone());
        out.roads.push(road);
        for (j, i) in r.enumerate() {
            out.road_of_row[i] = k;
            out.u[i] = sig.input(j, data.accel_cmd_m_s2[i]);
            out.row[i] = sig.row(j);
        }
    }
    out
}

fn fit_data(data: &LapData, sig: &Signals, rows: &[usize]) -> FitData {
    let fr = rows
        .iter()
        .enumerate()
        .map(|(k, &i)| FitRow {
            road: sig.road_of_row[i],
            t_s: data.t_s[i],
            x: data.x[i],
            u: sig.u[i],
            xdot: data.xdot[i],
            signals: sig.row[i],
            next_contiguous: rows
                .get(k + 1)
                .is_some_and(|&j| j == i + 1 && data.segment[j] == data.segment[i]),
        })
        .collect();
    FitData {
        roads: sig.roads.clone(),
        rows: fr,
    }
}

fn rms_per_state(res: &[[f64; 6]]) -> [f64; 6] {
    let n = res.len().max(1) as f64;
    std::array::from_fn(|j| (res.iter().map(|r| r[j] * r[j]).sum::<f64>() / n).sqrt())
}

/// Weights `1 / RMS` of the fitted states; an RMS below 1e-9 (noise-free data fitted exactly)
/// counts as 1e-9 so that the state keeps its (large) weight instead of dropping out.
fn weights_from(rms: &[f64; 6], fit: &[bool; 6]) -> [f64; 6] {
    std::array::from_fn(|j| if fit[j] { 1.0 / rms[j].max(1e-9) } else { 0.0 })
}

fn run_lm<P: LeastSquares>(
    problem: P,
    p0: DVector<f64>,
    max_iters: u64,
    config: &SysidConfig,
    stage: &str,
    weights: [f64; 6],
) -> Result<(DVector<f64>, StageLog), SysidError> {
    let obs = LogObserver::default();
    let log = obs.log.clone();
    let cost_start = problem
        .cost(&p0)
        .map_err(|e| SysidError::Solver(e.to_string()))?;
    let res = Executor::new(
        problem,
        LevenbergMarquardt::new(config.tol_cost_rel, config.tol_step),
    )
    .configure(|s| s.param(p0.clone()).max_iters(max_iters))
    .add_observer(obs, ObserverMode::Always)
    .run()
    .map_err(|e| SysidError::Solver(format!("{stage}: {e}")))?;
    let st = res.state();
    let best = st.get_best_param().cloned().unwrap_or(p0);
    let reason = st.get_termination_reason().cloned();
    let converged = matches!(reason, Some(TerminationReason::SolverConverged))
        || matches!(reason, Some(TerminationReason::SolverExit(_)) if st.get_best_cost() < cost_start);
    let log = log.lock().map(|l| l.clone()).unwrap_or_default();
    Ok((
        best,
        StageLog {
            stage: stage.into(),
            iterations: st.get_iter(),
            cost_start,
            cost_best: st.get_best_cost(),
            termination: reason.map_or("unknown".into(), |r| r.text().to_string()),
            converged,
            weights,
            log,
        },
    ))
}

/// Integrated autocorrelation time (samples) of a series within contiguous runs:
/// `1 + 2 sum_k rho_k`, summed until the first negative `rho_k`.
fn autocorrelation_time(v: &[f64], runs: &[Range<usize>]) -> f64 {
    let n = v.len() as f64;
    if n < 10.0 {
        return 1.0;
    }
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    if var <= 0.0 {
        return 1.0;
    }
    let mut tau = 1.0;
    for lag in 1..200 {
        let (mut s, mut c) = (0.0, 0.0);
        for r in runs {
            for i in r.start..r.end.saturating_sub(lag) {
                s += (v[i] - mean) * (v[i + lag] - mean);
                c += 1.0;
            }
        }
        if c < 10.0 {
            break;
        }
        let rho = s / c / var;
        if rho <= 0.0 {
            break;
        }
        tau += 2.0 * rho;
    }
    tau
}

fn contiguous_runs(fd: &FitData) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, r) in fd.rows.iter().enumerate() {
        if !r.next_contiguous {
            out.push(start..i + 1);
            start = i + 1;
        }
    }
    if start < fd.rows.len() {
        out.push(start..fd.rows.len());
    }
    out
}

/// Open-loop replay of rows `rows` (one contiguous run) with parameters `p`.
fn replay_run(
    model: &Model,
    p: &ModelParams<f64>,
    data: &LapData,
    sig: &Signals,
    rows: &[usize],
) -> Vec<[f64; 6]> {
    let mut x = data.x[rows[0]];
    let mut out = vec![x];
    for w in rows.windows(2) {
        let road = &sig.roads[sig.road_of_row[w[0]]];
        let h = data.t_s[w[1]] - data.t_s[w[0]];
        let m = (h / super::problem::MAX_RK4_STEP_S).ceil().max(1.0) as usize;
        for _ in 0..m {
            let ax_load = sig.row[w[0]].ax_load_m_s2;
            x = rk4_step(model, p, road, &x, &sig.u[w[0]], ax_load, h / m as f64);
        }
        // Off the road, stopped or diverged: the replay ends here.
        if !x.iter().all(|v| v.is_finite()) || x[0] < 1.0 || x[4].abs() > 50.0 {
            break;
        }
        out.push(x);
    }
    out
}

fn replay(
    model: &Model,
    p_init: &ModelParams<f64>,
    p_fit: &ModelParams<f64>,
    data: &LapData,
    sig: &Signals,
    lap: i32,
    min_speed: f64,
) -> Option<Replay> {
    // The longest contiguous run of fast rows in the lap.
    let rows = rows_of(data, &[lap], true, min_speed);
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
    if best.len() < 3 {
        return None;
    }
    let initial = replay_run(model, p_init, data, sig, best);
    let identified = replay_run(model, p_fit, data, sig, best);
    let t0 = data.t_s[best[0]];
    let rms = |sim: &[[f64; 6]], horizon: f64| -> [f64; 6] {
        let k = sim
            .iter()
            .enumerate()
            .take_while(|(k, _)| data.t_s[best[*k]] - t0 <= horizon)
            .count()
            .max(1);
        std::array::from_fn(|j| {
            (sim[..k]
                .iter()
                .zip(best)
                .map(|(s, &i)| (s[j] - data.x[i][j]).powi(2))
                .sum::<f64>()
                / k as f64)
                .sqrt()
        })
    };
    Some(Replay {
        lap,
        t_s: best.iter().map(|&i| data.t_s[i]).collect(),
        measured: best.iter().map(|&i| data.x[i]).collect(),
        rms_initial: rms(&initial, f64::INFINITY),
        rms_identified: rms(&identified, f64::INFINITY),
        rms_5s_initial: rms(&initial, 5.0),
        rms_5s_identified: rms(&identified, 5.0),
        initial,
        identified,
    })
}

/// Identifies the free parameters of `vehicle` from `data` (see the module docs).
///
/// A fit that does not converge is not an error: `converged` is false, a warning says so, and
/// the best point found is returned.
pub fn identify(
    data: &LapData,
    vehicle: &VehicleParams,
    free: &[ParamId],
    config: &SysidConfig,
) -> Result<SysidResult, SysidError> {
    config.validate()?;
    if free.is_empty() {
        return Err(SysidError::NothingFree);
    }
    let model = Model::new(vehicle);
    let base = model.params.clone();
    let mut scaled: Vec<Scaled> = scale_free(free, &base)?;
    let n = scaled.len();
    let mut warnings = Vec::new();

    let laps = data.laps();
    let holdout: Vec<i32> = match &config.holdout {
        Holdout::None => Vec::new(),
        Holdout::Laps(v) => {
            for l in v {
                if !laps.contains(l) {
                    return Err(SysidError::UnknownLap {
                        lap: *l,
                        laps: laps
                            .iter()
                            .map(|l| l.to_string())
                            .collect::<Vec<_>>()
                            .join(", "),
                    });
                }
            }
            v.clone()
        }
        Holdout::Last => {
            if laps.len() < 2 {
                warnings.push(
                    "only one lap: nothing held out, validation uses the training data".to_string(),
                );
                Vec::new()
            } else {
                let complete: Vec<i32> = laps
                    .iter()
                    .copied()
                    .filter(|l| (0..data.len()).any(|i| data.lap[i] == *l && data.lap_complete[i]))
                    .collect();
                // The last complete lap, unless it is the only one (then fitting needs it).
                if complete.len() >= 2 {
                    vec![*complete.last().expect("two complete laps")]
                } else {
                    vec![*laps.last().expect("two laps")]
                }
            }
        }
    };
    let train_rows = rows_of(data, &holdout, false, config.min_speed_m_s);
    let hold_rows = if holdout.is_empty() {
        train_rows.clone()
    } else {
        rows_of(data, &holdout, true, config.min_speed_m_s)
    };
    let need = config.samples_per_param * n;
    if train_rows.len() < need {
        return Err(SysidError::TooFewSamples {
            have: train_rows.len(),
            need,
            n_free: n,
            per_param: config.samples_per_param,
            min_speed_m_s: config.min_speed_m_s,
        });
    }
    if let Some(need) = friction_needed(data, &train_rows, &model) {
        raise_friction_start(&mut scaled, need, &mut warnings);
    }
    let sig = signals_of(data, &model);
    let train = fit_data(data, &sig, &train_rows);
    let hold = fit_data(data, &sig, &hold_rows);

    // Stage 1: equation error, reweighted.
    let mut p = DVector::<f64>::zeros(n);
    let mut stages = Vec::new();
    let eq = |w: [f64; 6]| EquationError {
        model: &model,
        base: base.clone(),
        free: scaled.clone(),
        data: &train,
        weights: w,
    };
    let rms0 = rms_per_state(&eq([0.0; 6]).residuals(&p));
    let mut weights = weights_from(&rms0, &config.fit_states);
    // Continuation: the Pacejka curvature factors E only shape the curve near its peak. With
    // B and C far off, E alone bends the curve towards its bound (E -> 1) before B and C move,
    // a local minimum on the bound; fitting everything else first (E at its start) avoids it.
    let is_e = |s: &Scaled| matches!(s.id, ParamId::FrontE | ParamId::RearE);
    if scaled.iter().any(is_e) && !scaled.iter().all(is_e) {
        let keep: Vec<usize> = (0..n).filter(|&i| !is_e(&scaled[i])).collect();
        let sub = EquationError {
            model: &model,
            base: base.clone(),
            free: keep.iter().map(|&i| scaled[i]).collect(),
            data: &train,
            weights,
        };
        let p0 = DVector::from_iterator(keep.len(), keep.iter().map(|&i| p[i]));
        let (ps, log) = run_lm(
            sub,
            p0,
            config.max_iters,
            config,
            "equation_error_shape_fixed",
            weights,
        )?;
        for (k, &i) in keep.iter().enumerate() {
            p[i] = ps[k];
        }
        // This stage only prepares the start: its convergence does not count.
        let mut log = log;
        log.converged = true;
        stages.push(log);
        weights = weights_from(
            &rms_per_state(&eq([0.0; 6]).residuals(&p)),
            &config.fit_states,
        );
    }
    for pass in 0..=config.reweight_passes {
        let name = if pass == 0 {
            "equation_error".to_string()
        } else {
            format!("equation_error_reweighted_{pass}")
        };
        let (pn, log) = run_lm(
            eq(weights),
            p.clone(),
            config.max_iters,
            config,
            &name,
            weights,
        )?;
        p = pn;
        stages.push(log);
        let rms = rms_per_state(&eq([0.0; 6]).residuals(&p));
        let w_new = weights_from(&rms, &config.fit_states);
        let change = (0..6)
            .filter(|&j| weights[j] > 0.0)
            .map(|j| (w_new[j] / weights[j] - 1.0).abs())
            .fold(0.0, f64::max);
        weights = w_new;
        if change < 0.05 {
            break;
        }
    }

    // Stage 2: simulation error over short horizons.
    // The refinement's windows and weights, when it ran (for the covariance).
    let mut final_shooting: Option<(Windows, [f64; 6])> = None;
    if let Some(sh) = &config.shooting {
        let step = data.sample_step_s().unwrap_or(0.05);
        let horizon = ((sh.horizon_s / step).round() as usize).max(2);
        let windows: Windows = shooting_windows(&train, horizon)
            .into_iter()
            .step_by(sh.window_stride.max(1))
            .collect();
        let unit_weights = || MultipleShooting {
            model: &model,
            base: base.clone(),
            free: scaled.clone(),
            data: &train,
            weights: [1.0; 6],
            windows: windows.clone(),
        };
        let ms = unit_weights();
        let r = ms.residuals(&p);
        if windows.is_empty() || !r.iter().all(|x| x.iter().all(|v| v.is_finite())) {
            warnings.push(
                "simulation-error refinement skipped: no window of consecutive samples could \
                 be simulated"
                    .into(),
            );
        } else {
            let w = weights_from(&rms_per_state(&r), &config.fit_states);
            let ms = MultipleShooting { weights: w, ..ms };
            let (pn, log) = run_lm(ms, p.clone(), sh.max_iters, config, "multiple_shooting", w)?;
            p = pn;
            stages.push(log);
            // Weights at the solution, for the covariance.
            let w = weights_from(
                &rms_per_state(&unit_weights().residuals(&p)),
                &config.fit_states,
            );
            final_shooting = Some((windows, w));
        }
    }

    // Covariance from the last problem at the solution, weights 1/RMS there (so the weighted
    // residuals have unit variance; s^2 corrects what remains).
    let (cost, h, n_res) = match &final_shooting {
        Some((windows, w)) => {
            let ms = MultipleShooting {
                model: &model,
                base: base.clone(),
                free: scaled.clone(),
                data: &train,
                weights: *w,
                windows: windows.clone(),
            };
            let (c, h, _) = ms
                .normal_equations(&p)
                .map_err(|e| SysidError::Solver(e.to_string()))?;
            let per_window: usize = windows.iter().map(|(_, l)| l - 1).sum();
            (c, h, per_window * w.iter().filter(|v| **v > 0.0).count())
        }
        None => {
            let e = eq(weights);
            let (c, h, _) = e
                .normal_equations(&p)
                .map_err(|e| SysidError::Solver(e.to_string()))?;
            (
                c,
                h,
                train.rows.len() * weights.iter().filter(|v| **v > 0.0).count(),
            )
        }
    };
    let s2 = 2.0 * cost / (n_res as f64 - n as f64).max(1.0);
    let svd = h.clone().svd(true, true);
    let hmax = svd.singular_values.max();
    let cov_p: DMatrix<f64> = svd
        .pseudo_inverse(1e-14 * hmax)
        .unwrap_or_else(|_| DMatrix::from_element(n, n, f64::NAN))
        * s2;
    let evals: Vec<(f64, f64)> = scaled
        .iter()
        .zip(p.iter())
        .map(|(s, &pi)| s.eval(pi))
        .collect();
    let hdiag_max = (0..n).map(|i| h[(i, i)]).fold(0.0, f64::max);
    // A parameter the data do not see at all has a zero row in J^T W J: its error is unbounded
    // (the pseudo-inverse would report 0).
    let std_theta: Vec<f64> = (0..n)
        .map(|i| {
            if h[(i, i)] <= 1e-14 * hdiag_max {
                f64::INFINITY
            } else {
                evals[i].1.abs() * cov_p[(i, i)].max(0.0).sqrt()
            }
        })
        .collect();
    let correlation: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    let d = (cov_p[(i, i)] * cov_p[(j, j)]).sqrt();
                    if d > 0.0 {
                        cov_p[(i, j)] / d * (evals[i].1 * evals[j].1).signum()
                    } else {
                        f64::NAN
                    }
                })
                .collect()
        })
        .collect();

    // Identifiability: the information matrix scaled to unit diagonal.
    let dscale: Vec<f64> = (0..n).map(|i| h[(i, i)].max(1e-300).sqrt()).collect();
    let hs = DMatrix::from_fn(n, n, |i, j| h[(i, j)] / (dscale[i] * dscale[j]));
    let eig = nalgebra::SymmetricEigen::new(hs);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let lmin = eig.eigenvalues[order[0]];
    let lmax = eig.eigenvalues[order[n - 1]];
    let v = eig.eigenvectors.column(order[0]);
    // Back to p units: the weak direction of p is D^-1 v (normalised).
    let vp: Vec<f64> = (0..n).map(|i| v[i] / dscale[i]).collect();
    let norm = vp.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-300);
    let mut weakest: Vec<(String, f64)> = scaled
        .iter()
        .zip(&vp)
        .map(|(s, x)| (s.id.name().to_string(), x / norm))
        .filter(|(_, x)| x.abs() > 0.2)
        .collect();
    weakest.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
    // No information at all (a zero or NaN information matrix: the residuals do not move
    // with the free parameters) has no ratio to report.
    let no_info = !(lmax > 0.0 && lmax.is_finite());
    let identifiable = !no_info && lmin > config.tol_identifiable * lmax;
    if no_info {
        warnings.push(format!(
            "not identifiable from these data: the residuals do not change with the free \
             parameters ({}), so the information matrix is zero: free other parameters, or \
             record data that excite these",
            scaled
                .iter()
                .map(|s| s.id.name())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let combo = weakest
        .iter()
        .map(|(nm, x)| format!("{x:+.2} {nm}"))
        .collect::<Vec<_>>()
        .join(" ");
    if !identifiable && !no_info {
        warnings.push(format!(
            "not identifiable from these data: the information matrix is near-singular \
             (lambda_min / lambda_max = {:.1e}); the data do not determine the combination \
             [{combo}] of relative changes: fix one of these parameters (drop it from --free) or \
             record data that excite it",
            lmin / lmax
        ));
    }
    let parameters: Vec<ParamEstimate> = scaled
        .iter()
        .enumerate()
        .map(|(i, s)| ParamEstimate {
            name: s.id.name().into(),
            unit: s.id.unit().into(),
            key: s.id.vehicle_key(vehicle).into(),
            initial: s.id.get(&base).unwrap_or(f64::NAN),
            value: evals[i].0,
            std_err: std_theta[i],
        })
        .collect();
    for (s, e) in scaled.iter().zip(&parameters) {
        if let Some(u) = s.position(e.value)
            && !(1e-3..=1.0 - 1e-3).contains(&u)
        {
            warnings.push(format!(
                "`{}` = {} is at its {} bound: the data push it out of the plausible range, a sign \
                 of a model error (a missing effect, a lag or bias in the log) or of a parameter \
                 the data do not excite",
                e.name,
                e.value,
                if u < 0.5 { "lower" } else { "upper" }
            ));
        }
    }
    for e in &parameters {
        let rel = e.std_err / e.value.abs().max(1e-12);
        if identifiable && rel > config.max_rel_std_err {
            warnings.push(format!(
                "`{}` is poorly determined: {} +- {:.3} ({:.0} %); the weakest combination is [{combo}]",
                e.name,
                e.value,
                e.std_err,
                100.0 * rel
            ));
        }
    }

    let converged = stages.iter().all(|s| s.converged);
    if !converged {
        let bad: Vec<&str> = stages
            .iter()
            .filter(|s| !s.converged)
            .map(|s| s.stage.as_str())
            .collect();
        warnings.push(format!(
            "the fit did not converge ({}: {}); the best point found is kept",
            bad.join(", "),
            stages
                .iter()
                .find(|s| !s.converged)
                .map_or("", |s| s.termination.as_str())
        ));
    }

    // Validation.
    let p_fit = params_at(&base, &scaled, &p);
    let zero = DVector::<f64>::zeros(n);
    let eq_on = |d: &FitData, q: &DVector<f64>| {
        rms_per_state(
            &EquationError {
                model: &model,
                base: base.clone(),
                free: scaled.clone(),
                data: d,
                weights: [0.0; 6],
            }
            .residuals(q),
        )
    };
    let final_res = eq(weights).residuals(&p);
    let runs = contiguous_runs(&train);
    let autocorrelation_samples = (0..6)
        .filter(|&j| config.fit_states[j])
        .map(|j| {
            let v: Vec<f64> = final_res.iter().map(|r| r[j]).collect();
            autocorrelation_time(&v, &runs)
        })
        .fold(1.0, f64::max);
    let mut vehicle_out = vehicle.clone();
    for e in scaled.iter().zip(&evals) {
        e.0.id.write(&mut vehicle_out, e.1.0);
    }
    let replay_lap = holdout.first().copied().or_else(|| laps.last().copied());
    let replay =
        replay_lap.and_then(|l| replay(&model, &base, &p_fit, data, &sig, l, config.min_speed_m_s));
    let laps_fit: Vec<i32> = laps
        .iter()
        .copied()
        .filter(|l| !holdout.contains(l))
        .collect();
    Ok(SysidResult {
        vehicle: vehicle_out,
        parameters,
        correlation,
        identifiability: Identifiability {
            eigenvalues: order.iter().map(|&i| eig.eigenvalues[i]).collect(),
            condition_number: if no_info {
                f64::INFINITY
            } else {
                lmax / lmin.max(1e-300)
            },
            weakest,
            identifiable,
        },
        stages,
        converged,
        warnings,
        rms_before: eq_on(&hold, &zero),
        rms_after: eq_on(&hold, &p),
        rms_train_before: eq_on(&train, &zero),
        rms_train_after: eq_on(&train, &p),
        validation_on: if holdout.is_empty() {
            "training data (no held-out lap)".into()
        } else {
            format!("held-out laps {holdout:?}")
        },
        laps_fit,
        laps_holdout: holdout,
        samples_fit: train.rows.len(),
        samples_holdout: hold.rows.len(),
        autocorrelation_samples,
        replay,
    })
}
