//! Ingest processing: raw log -> lap table, one function per step, run in this order by
//! [`process_log`]:
//!
//! 0. [`check_steer_units`], [`check_units`], [`despike_heading`]: refuse degrees and a
//!    time base or speed the positions contradict, repair single-sample
//!    heading spikes (and report heading steps the yaw rate does not explain);
//! 1. [`align_control`]: control onto state time stamps by zero-order hold
//!    `u(t_k) = u_j`, `j = max{ j : t_j^u <= t_k }`;
//! 2. [`resample`]: uniform grid `t_k = k / rate` (linear interpolation, heading along the
//!    shorter arc, held commands stay held);
//! 3. [`unwrap_heading`]: remove the `2 pi` jumps;
//! 4. [`frenet_project`]: `(x, y, psi) -> (s, e_y, e_psi)` following the car's progress,
//!    `kappa, grade, bank` at `s`, unwrapped progress `s_total`;
//! 5. [`segment_laps`]: a lap starts when `s_total` first reaches a multiple of the track
//!    length `L` (the crossing time is interpolated between samples); partial laps are kept and
//!    flagged;
//! 6. [`derivatives`]: Savitzky–Golay first derivatives of `vx, vy, yaw_rate, e_psi, e_y, s`;
//! 7. [`summarise_laps`]: lap time, distance, max speed, max |a_y| per lap, with
//!    `a_y = vy_dot + vx yaw_rate` (kinematic, so it does not depend on an IMU).
//!
//! ## Savitzky–Golay
//! A degree-`p` polynomial is fitted by least squares to each window of `w = 2m + 1` samples
//! and differentiated at the sample; near the ends the first/last full window is used and the
//! polynomial is differentiated off-centre. The weights `h = e_1' (A'A)^{-1} A'`, with the
//! Vandermonde matrix `A_{ik} = (i - m)^k`, come from nalgebra's SVD pseudo-inverse (no Rust
//! crate in this build offers Savitzky–Golay; the solve itself is the crate's).

use std::path::Path;

use super::LogError;
use super::raw::{ControlSample, ExtraColumn, RawLog, StateSample};
use super::table::{LapSummary, LapTable};

/// The projection of a point onto the track centre line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length (m), in [0, L).
    pub s: f64,
    /// Lateral offset (m), positive to the left.
    pub e_y: f64,
    /// Centre-line heading at `s` (rad).
    pub psi_track: f64,
}

/// What ingest needs from a track: implemented by [`crate::track::Track`], and by analytic
/// tracks in tests (a circle has known lap times).
pub trait TrackGeometry {
    /// Centre-line length L (m).
    fn length_m(&self) -> f64;
    /// Projects a trajectory, following the car's progress (crossovers such as Suzuka's
    /// bridge must not capture it). Returns one projection per point and the number of times
    /// the follower had to re-acquire the car globally.
    fn project_path(&self, x: &[f64], y: &[f64]) -> (Vec<Projection>, usize);
    /// Curvature at `s` (1/m), positive for left turns.
    fn curvature(&self, s: f64) -> f64;
    /// Road grade at `s` (rad), 0 without elevation.
    fn grade_rad(&self, s: f64) -> f64;
    /// Bank angle at `s` (rad), 0 without banking.
    fn bank_rad(&self, s: f64) -> f64;
}

impl TrackGeometry for crate::track::Track {
    fn length_m(&self) -> f64 {
        crate::track::Track::length_m(self)
    }
    fn project_path(&self, x: &[f64], y: &[f64]) -> (Vec<Projection>, usize) {
        let mut p = self.projector();
        let out = x
            .iter()
            .zip(y)
            .map(|(&x, &y)| {
                let f = p.project(x, y);
                Projection {
                    s: f.s,
                    e_y: f.e_y,
                    psi_track: f.psi_track,
                }
            })
            .collect();
        (out, p.jumps)
    }
    fn curvature(&self, s: f64) -> f64 {
        crate::track::Track::curvature(self, s)
    }
    fn grade_rad(&self, s: f64) -> f64 {
        crate::track::Track::grade_rad(self, s)
    }
    fn bank_rad(&self, s: f64) -> f64 {
        crate::track::Track::bank_rad(self, s)
    }
}

/// Settings of the processing steps.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ProcessConfig {
    /// Resampling rate (Hz). Default 20.
    pub rate_hz: f64,
    /// Savitzky–Golay window (samples, odd, >= order + 2). Default 9 (0.4 s at 20 Hz).
    pub sg_window: usize,
    /// Savitzky–Golay polynomial degree. Default 3.
    pub sg_order: usize,
    /// A log starting within this distance after the line starts lap 1 at once (m). Default 2.
    pub start_tolerance_m: f64,
    /// Keep a log without any complete lap (else an error). Default false.
    pub allow_partial: bool,
    /// |steer| above this (rad) for longer than `steer_stretch_s` means degrees. Default 1.2.
    pub steer_limit_rad: f64,
    /// See `steer_limit_rad` (s). Default 0.5.
    pub steer_stretch_s: f64,
    /// A heading change per sample this much beyond `yaw_rate dt` is a jump (rad). Default 0.05.
    pub heading_jump_rad: f64,
    /// Median |e_y| above this means the log is not on the track (m). Default 30.
    pub max_median_e_y_m: f64,
}

impl Default for ProcessConfig {
    fn default() -> Self {
        Self {
            rate_hz: 20.0,
            sg_window: 9,
            sg_order: 3,
            start_tolerance_m: 2.0,
            allow_partial: false,
            steer_limit_rad: 1.2,
            steer_stretch_s: 0.5,
            heading_jump_rad: 0.05,
            max_median_e_y_m: 30.0,
        }
    }
}

impl ProcessConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), LogError> {
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 10_000.0) {
            return Err(LogError::Config(format!(
                "--rate {} Hz: pass a rate in (0, 10000]",
                self.rate_hz
            )));
        }
        // The order first: the window's lower limit depends on it.
        if self.sg_order == 0 || self.sg_order > 6 {
            return Err(LogError::Config(format!(
                "--sg-order {}: pass 1..=6",
                self.sg_order
            )));
        }
        // The smallest odd window above the order + 1 points a fit of that order needs.
        let min_window = (self.sg_order + 2) | 1;
        if self.sg_window.is_multiple_of(2) || self.sg_window < min_window || self.sg_window > 1001
        {
            return Err(LogError::Config(format!(
                "--sg-window {}: pass an odd window of {min_window} to 1001 samples for \
                 --sg-order {}",
                self.sg_window, self.sg_order
            )));
        }
        Ok(())
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

// ---------------------------------------------------------------------------------------------
// Step 0: checks and repairs on the raw log

/// Refuses a steering column that looks like degrees: |steer| > `limit` rad for longer than
/// `stretch_s` in a row.
pub fn check_steer_units(
    path: &Path,
    control: &[ControlSample],
    limit: f64,
    stretch_s: f64,
) -> Result<(), LogError> {
    let mut longest = 0.0f64;
    let mut run_start: Option<f64> = None;
    let mut max_abs = 0.0f64;
    for (i, c) in control.iter().enumerate() {
        max_abs = max_abs.max(c.steer.abs());
        if c.steer.abs() > limit {
            let start = *run_start.get_or_insert(c.t);
            // A run lasts until the next sample (the command is held), or its last stamp.
            let end = control.get(i + 1).map_or(c.t, |n| n.t);
            longest = longest.max(end - start);
        } else {
            run_start = None;
        }
    }
    if longest > stretch_s {
        return Err(LogError::SteerLooksLikeDegrees {
            path: path.to_path_buf(),
            max_abs,
            longest_s: longest,
        });
    }
    Ok(())
}

/// Below this many metres (or radians) of motion the unit checks cannot judge a log.
const UNIT_CHECK_MIN_M: f64 = 50.0;
const UNIT_CHECK_MIN_RAD: f64 = 3.0;

/// The unit a ratio of about `10^(3k)` between a time-integrated signal and its measured
/// change points to (`t` in ms, us or ns), if it is that close to a power of 1000.
fn power_of_thousand(ratio: f64) -> Option<&'static str> {
    let k = ratio.log10() / 3.0;
    let r = k.round();
    if (k - r).abs() > 0.15 {
        return None;
    }
    match r as i64 {
        1 => Some("ms"),
        2 => Some("us"),
        3 => Some("ns"),
        _ => None,
    }
}

/// A ratio for a message: plain near 1, in e-notation far from it.
fn show_ratio(r: f64) -> String {
    if (0.01..100.0).contains(&r) {
        format!("{r:.3}")
    } else {
        format!("{r:.3e}")
    }
}

/// Checks the units of `t`, the speeds and the yaw rate against the positions and the
/// heading they must integrate to: `sum |v| dt` against the distance `x, y` advance, and
/// `sum yaw_rate dt` against the heading change, over chunks of 0.5 s. A time base in ms or
/// ns makes both integrals 10^3 or 10^9 too large (a nanosecond clock would ask the resampler
/// for ~10^11 rows), a speed in km/h or mph 3.6 or 2.24 times, a yaw rate in deg/s 57.3
/// times (a heading in degrees: 1/57.3). The speed ratio must lie in [0.5, 2] and the yaw
/// one in [0.2, 5] (heading noise makes it less exact); a speed ratio outside [0.8, 1.25]
/// is a warning. Only samples in motion (|v| >= 2 m/s) count; steps over 10 times the
/// median are gaps.
pub fn check_units(path: &Path, state: &[StateSample]) -> Result<Vec<String>, LogError> {
    let mut warnings = Vec::new();
    if state.len() < 3 {
        return Ok(warnings);
    }
    let mut dts: Vec<f64> = state.windows(2).map(|w| w[1].t - w[0].t).collect();
    dts.sort_by(f64::total_cmp);
    let max_dt = 10.0 * dts[dts.len() / 2];
    // Sums over chunks of at least 0.5 s, so that sensor noise (which adds to every
    // sample-to-sample step at a high rate) cancels within a chunk: a chunk's displacement
    // against its integrated speed, its heading change against its integrated yaw rate.
    let (mut moved_m, mut speed_m, mut turned_rad, mut rate_rad) = (0.0, 0.0, 0.0, 0.0);
    let mut start = &state[0];
    let (mut c_speed, mut c_dpsi, mut c_rate) = (0.0, 0.0, 0.0);
    for w in state.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let dt = b.t - a.t;
        let (va, vb) = (a.vx.hypot(a.vy), b.vx.hypot(b.vy));
        let usable = dt <= max_dt && va.min(vb) >= 2.0;
        if usable {
            c_speed += 0.5 * (va + vb) * dt;
            // A heading step above 1 rad per sample is a wrap or a spike, not motion.
            let dpsi = wrap_pi(b.psi - a.psi);
            if dpsi.abs() < 1.0 {
                c_dpsi += dpsi;
                c_rate += 0.5 * (a.yaw_rate + b.yaw_rate) * dt;
            }
        }
        if !usable || b.t - start.t >= 0.5 {
            let end = if usable { b } else { a };
            moved_m += (end.x - start.x).hypot(end.y - start.y);
            speed_m += c_speed;
            turned_rad += c_dpsi.abs();
            rate_rad += c_rate.abs();
            (c_speed, c_dpsi, c_rate) = (0.0, 0.0, 0.0);
            start = b;
        }
    }
    let name = path.display();
    if moved_m > UNIT_CHECK_MIN_M || speed_m > UNIT_CHECK_MIN_M {
        let ratio = speed_m / moved_m.max(1e-9);
        if !(0.5..=2.0).contains(&ratio) {
            let near = |x: f64| (ratio / x - 1.0).abs() < 0.1;
            let fix = match power_of_thousand(ratio) {
                _ if near(3.6) || near(2.237) => format!(
                    "vx/vy look like {}: give a column map (--columns map.toml) with `unit = \
                     \"{}\"` for them",
                    if near(3.6) { "km/h" } else { "mph" },
                    if near(3.6) { "km/h" } else { "mph" }
                ),
                Some(u) => format!(
                    "t looks like it is in {u}: give a column map (--columns map.toml) with \
                     `t = {{ column = \"<name>\", unit = \"{u}\" }}`"
                ),
                None => "check that t is in s, x/y in m and vx/vy in m/s (a column map \
                         converts units: see data/columns/README.md)"
                    .to_string(),
            };
            return Err(LogError::Units {
                path: path.to_path_buf(),
                message: format!(
                    "the speed (vx, vy) integrated over t gives {speed_m:.4e} m while the \
                     positions x/y advance {moved_m:.4e} m ({} times as far): {fix}",
                    show_ratio(ratio)
                ),
            });
        }
        if !(0.8..=1.25).contains(&ratio) {
            warnings.push(format!(
                "{name}: the speed (vx, vy) integrated over t covers {ratio:.2} times the \
                 distance x/y advance: check the calibration of vx, vy and x, y"
            ));
        }
    }
    if turned_rad > UNIT_CHECK_MIN_RAD || rate_rad > UNIT_CHECK_MIN_RAD {
        let ratio = rate_rad / turned_rad.max(1e-9);
        // 57.3 is yaw_rate in deg/s; 1/57.3 a heading in degrees (its steps look small).
        if !(0.2..=5.0).contains(&ratio) {
            // Within a factor of 2 of 57.3 (or 1/57.3): degrees, with room for heading
            // noise, which makes the per-sample heading steps less exact.
            let deg = 180.0 / std::f64::consts::PI;
            let unit_fix = "give a column map (--columns map.toml) with that unit (see \
                            data/columns/README.md)";
            let which = if (0.5 * deg..=2.0 * deg).contains(&ratio) {
                format!("yaw_rate looks like deg/s (`unit = \"deg/s\"`); {unit_fix}")
            } else if (0.5 / deg..=2.0 / deg).contains(&ratio) {
                format!("psi looks like degrees (`unit = \"deg\"`); {unit_fix}")
            } else if ratio > 1.0 {
                "psi barely moves for this yaw rate (a frozen heading?): check the psi column"
                    .to_string()
            } else {
                "yaw_rate barely moves for this heading (no gyro?): check the yaw_rate column"
                    .to_string()
            };
            return Err(LogError::Units {
                path: path.to_path_buf(),
                message: format!(
                    "the yaw rate integrated over t turns {rate_rad:.4e} rad while the \
                     heading psi turns {turned_rad:.4e} rad ({} times as far): {which}",
                    show_ratio(ratio)
                ),
            });
        }
    }
    Ok(warnings)
}

/// What [`despike_heading`] found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeadingRepair {
    /// Single-sample spikes replaced by the mean of their neighbours.
    pub spikes: usize,
    /// Largest spike (rad).
    pub max_spike_rad: f64,
    /// Heading steps not explained by the yaw rate (kept, reported).
    pub steps: usize,
    /// Largest step (rad).
    pub max_step_rad: f64,
    /// Time of the largest step (s).
    pub max_step_t: f64,
}

/// Replaces single-sample heading spikes (a jump out and straight back, larger than
/// `jump_rad` beyond what `yaw_rate dt` explains) by the mean of the neighbours, and counts
/// heading steps that the yaw rate does not explain.
pub fn despike_heading(state: &mut [StateSample], jump_rad: f64) -> HeadingRepair {
    let mut rep = HeadingRepair::default();
    let n = state.len();
    let excess = |a: &StateSample, b: &StateSample| {
        let dpsi = wrap_pi(b.psi - a.psi);
        dpsi - 0.5 * (a.yaw_rate + b.yaw_rate) * (b.t - a.t)
    };
    let mut i = 1;
    while i + 1 < n {
        let d1 = excess(&state[i - 1], &state[i]);
        let d2 = excess(&state[i], &state[i + 1]);
        let across = excess(&state[i - 1], &state[i + 1]);
        if d1.abs() > jump_rad
            && d2.abs() > jump_rad
            && d1.signum() != d2.signum()
            && across.abs() <= jump_rad
        {
            let (a, b) = (state[i - 1].psi, state[i + 1].psi);
            let w = (state[i].t - state[i - 1].t) / (state[i + 1].t - state[i - 1].t);
            state[i].psi = wrap_pi(a + w * wrap_pi(b - a));
            rep.spikes += 1;
            rep.max_spike_rad = rep.max_spike_rad.max(d1.abs());
            i += 2;
            continue;
        }
        i += 1;
    }
    for i in 1..n {
        let d = excess(&state[i - 1], &state[i]);
        if d.abs() > jump_rad {
            rep.steps += 1;
            if d.abs() > rep.max_step_rad {
                rep.max_step_rad = d.abs();
                rep.max_step_t = state[i].t;
            }
        }
    }
    rep
}

// ---------------------------------------------------------------------------------------------
// Step 1: align

/// Holds control onto the state time stamps (zero-order hold). Returns one control sample
/// per state sample from index `first`, the first state sample at or after the first command
/// (earlier samples have no command and are left out).
pub fn align_control(
    state: &[StateSample],
    control: &[ControlSample],
) -> (Vec<ControlSample>, usize) {
    let Some(c0) = control.first() else {
        return (Vec::new(), state.len());
    };
    let first = state.partition_point(|s| s.t < c0.t);
    let mut out = Vec::with_capacity(state.len() - first);
    let mut j = 0;
    for s in &state[first..] {
        while j + 1 < control.len() && control[j + 1].t <= s.t {
            j += 1;
        }
        out.push(ControlSample {
            t: s.t,
            ..control[j]
        });
    }
    (out, first)
}

/// Signals on one time base (after alignment, then after resampling).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Signals {
    /// Time (s); after resampling, since the first sample.
    pub t: Vec<f64>,
    /// x (m).
    pub x: Vec<f64>,
    /// y (m).
    pub y: Vec<f64>,
    /// Heading (rad).
    pub psi: Vec<f64>,
    /// vx (m/s).
    pub vx: Vec<f64>,
    /// vy (m/s).
    pub vy: Vec<f64>,
    /// Yaw rate (rad/s).
    pub yaw_rate: Vec<f64>,
    /// Steer (rad).
    pub steer: Vec<f64>,
    /// Acceleration command (m/s^2).
    pub accel_cmd: Vec<f64>,
    /// Pedal (1), if any.
    pub pedal: Vec<Option<f64>>,
    /// Measured ax (m/s^2), if any.
    pub ax: Vec<Option<f64>>,
    /// Measured ay (m/s^2), if any.
    pub ay: Vec<Option<f64>>,
    /// Passed-through columns.
    pub extra: Vec<ExtraColumn>,
    /// Control values are held commands (ZOH when resampling) rather than measurements.
    pub control_held: bool,
}

/// Step 1 as a table: the state columns with the held control.
pub fn align(raw: &RawLog) -> (Signals, usize) {
    let (ctrl, first) = align_control(&raw.state, &raw.control);
    let st = &raw.state[first..];
    let col = |f: fn(&StateSample) -> f64| st.iter().map(f).collect::<Vec<_>>();
    let sig = Signals {
        t: col(|s| s.t),
        x: col(|s| s.x),
        y: col(|s| s.y),
        psi: col(|s| s.psi),
        vx: col(|s| s.vx),
        vy: col(|s| s.vy),
        yaw_rate: col(|s| s.yaw_rate),
        steer: ctrl.iter().map(|c| c.steer).collect(),
        accel_cmd: ctrl.iter().map(|c| c.accel_cmd).collect(),
        pedal: ctrl
            .iter()
            .map(|c| c.pedal.filter(|v| v.is_finite()))
            .collect(),
        ax: st.iter().map(|s| s.ax.filter(|v| v.is_finite())).collect(),
        ay: st.iter().map(|s| s.ay.filter(|v| v.is_finite())).collect(),
        extra: raw
            .extra_columns
            .iter()
            .map(|c| ExtraColumn {
                name: c.name.clone(),
                values: c.values[first..].to_vec(),
            })
            .collect(),
        control_held: !raw.control_on_state_times,
    };
    (sig, first)
}

// ---------------------------------------------------------------------------------------------
// Step 2: resample

/// Resamples onto `t_k = t_0 + k / rate_hz`, `t_k <= t_end`; the output time is relative to
/// `t_0`. Returns the signals and the largest gap between raw samples (s).
pub fn resample(sig: &Signals, rate_hz: f64) -> (Signals, f64) {
    let n = sig.t.len();
    assert!(n >= 1, "resample needs a sample");
    let t0 = sig.t[0];
    let span = sig.t[n - 1] - t0;
    // 1e-9: keep the last grid point when span * rate is an integer up to rounding.
    let m = (span * rate_hz + 1e-9).floor() as usize + 1;
    let mut out = Signals {
        control_held: sig.control_held,
        extra: sig
            .extra
            .iter()
            .map(|c| ExtraColumn {
                name: c.name.clone(),
                values: Vec::with_capacity(m),
            })
            .collect(),
        ..Default::default()
    };
    let mut j = 0usize;
    let lerp = |a: f64, b: f64, w: f64| a + w * (b - a);
    let lerp_opt = |a: Option<f64>, b: Option<f64>, w: f64| Some(lerp(a?, b?, w));
    for k in 0..m {
        let tk_rel = k as f64 / rate_hz;
        let tk = t0 + tk_rel;
        while j + 1 < n && sig.t[j + 1] <= tk {
            j += 1;
        }
        let (i0, i1) = if j + 1 < n { (j, j + 1) } else { (j, j) };
        let w = if i1 > i0 {
            ((tk - sig.t[i0]) / (sig.t[i1] - sig.t[i0])).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.t.push(tk_rel);
        out.x.push(lerp(sig.x[i0], sig.x[i1], w));
        out.y.push(lerp(sig.y[i0], sig.y[i1], w));
        out.psi.push(wrap_pi(
            sig.psi[i0] + w * wrap_pi(sig.psi[i1] - sig.psi[i0]),
        ));
        out.vx.push(lerp(sig.vx[i0], sig.vx[i1], w));
        out.vy.push(lerp(sig.vy[i0], sig.vy[i1], w));
        out.yaw_rate
            .push(lerp(sig.yaw_rate[i0], sig.yaw_rate[i1], w));
        // Held commands: the value at or before t_k (w < 1 means i0; w == 1 means t_k hit i1).
        let hold = if w >= 1.0 { i1 } else { i0 };
        if sig.control_held {
            out.steer.push(sig.steer[hold]);
            out.accel_cmd.push(sig.accel_cmd[hold]);
            out.pedal.push(sig.pedal[hold]);
        } else {
            out.steer.push(lerp(sig.steer[i0], sig.steer[i1], w));
            out.accel_cmd
                .push(lerp(sig.accel_cmd[i0], sig.accel_cmd[i1], w));
            out.pedal.push(lerp_opt(sig.pedal[i0], sig.pedal[i1], w));
        }
        out.ax.push(lerp_opt(sig.ax[i0], sig.ax[i1], w));
        out.ay.push(lerp_opt(sig.ay[i0], sig.ay[i1], w));
        for (o, c) in out.extra.iter_mut().zip(&sig.extra) {
            o.values.push(lerp(c.values[i0], c.values[i1], w));
        }
    }
    let max_gap = sig.t.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    (out, max_gap)
}

// ---------------------------------------------------------------------------------------------
// Step 3: unwrap heading

/// Removes `2 pi` jumps so that consecutive headings differ by less than `pi`.
pub fn unwrap_heading(psi: &mut [f64]) {
    for i in 1..psi.len() {
        psi[i] = psi[i - 1] + wrap_pi(psi[i] - psi[i - 1]);
    }
}

// ---------------------------------------------------------------------------------------------
// Step 4: Frenet projection

/// Track coordinates of every sample.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrenetColumns {
    /// Arc length (m), in [0, L).
    pub s: Vec<f64>,
    /// Unwrapped progress (m).
    pub s_total: Vec<f64>,
    /// Lateral offset (m), positive left.
    pub e_y: Vec<f64>,
    /// Heading error (rad), `psi - psi_track(s)` wrapped to (-pi, pi].
    pub e_psi: Vec<f64>,
    /// Curvature at s (1/m).
    pub kappa: Vec<f64>,
    /// Grade at s (rad).
    pub grade_rad: Vec<f64>,
    /// Bank at s (rad).
    pub bank_rad: Vec<f64>,
}

/// Projects the samples onto the track, following progress (see
/// [`TrackGeometry::project_path`]), and unwraps the progress. Fails when the car is far
/// from the track for most of the log (wrong track or frame). Returns the columns and the
/// number of global re-acquisitions.
pub fn frenet_project<T: TrackGeometry + ?Sized>(
    path: &Path,
    track: &T,
    sig: &Signals,
    max_median_e_y_m: f64,
) -> Result<(FrenetColumns, usize), LogError> {
    let l = track.length_m();
    let (proj, jumps) = track.project_path(&sig.x, &sig.y);
    let mut f = FrenetColumns::default();
    for (k, p) in proj.iter().enumerate() {
        let s_total = match f.s_total.last() {
            Some(&st) => {
                let mut ds = (p.s - proj[k - 1].s).rem_euclid(l);
                if ds >= 0.5 * l {
                    ds -= l;
                }
                st + ds
            }
            None => p.s,
        };
        f.s.push(p.s);
        f.s_total.push(s_total);
        f.e_y.push(p.e_y);
        f.e_psi.push(wrap_pi(sig.psi[k] - p.psi_track));
        f.kappa.push(track.curvature(p.s));
        f.grade_rad.push(track.grade_rad(p.s));
        f.bank_rad.push(track.bank_rad(p.s));
    }
    let mut abs: Vec<f64> = f.e_y.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let median = abs.get(abs.len() / 2).copied().unwrap_or(0.0);
    if median > max_median_e_y_m {
        return Err(LogError::OffTrack {
            path: path.to_path_buf(),
            median_abs_e_y_m: median,
        });
    }
    Ok((f, jumps))
}

// ---------------------------------------------------------------------------------------------
// Step 5: laps

/// Lap segmentation of one log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Laps {
    /// Lap of each sample (0 = before the first crossing).
    pub lap: Vec<i32>,
    /// Whether the sample's lap is complete.
    pub lap_complete: Vec<bool>,
    /// Time since the lap started (s).
    pub lap_time_s: Vec<f64>,
    /// Start-line crossing times (s); lap n starts at `crossings[n - 1]`.
    pub crossings: Vec<f64>,
}

/// Splits the samples into laps at the start-line crossings (`s_total` reaching a multiple
/// of `length_m`, interpolated linearly between samples). A log that starts within
/// `start_tolerance_m` after the line counts its start as a crossing.
pub fn segment_laps(t: &[f64], s_total: &[f64], length_m: f64, start_tolerance_m: f64) -> Laps {
    let n = t.len();
    let mut crossings = Vec::new();
    if n == 0 {
        return Laps::default();
    }
    let s0 = s_total[0];
    let mut next = (s0 / length_m).floor() + 1.0;
    let s0_in_lap = s0 - (next - 1.0) * length_m;
    if s0_in_lap <= start_tolerance_m {
        // Extrapolate back to the line, by at most one sample interval.
        let dt = if n > 1 { t[1] - t[0] } else { 0.0 };
        let sdot = if n > 1 {
            (s_total[1] - s_total[0]) / dt
        } else {
            0.0
        };
        let back = if sdot > 0.0 {
            (s0_in_lap / sdot).min(dt)
        } else {
            0.0
        };
        crossings.push(t[0] - back);
    }
    for k in 1..n {
        while s_total[k] >= next * length_m && s_total[k - 1] < next * length_m {
            let target = next * length_m;
            let w = (target - s_total[k - 1]) / (s_total[k] - s_total[k - 1]);
            crossings.push(t[k - 1] + w * (t[k] - t[k - 1]));
            next += 1.0;
        }
        // A jump back over the line does not un-count a lap: only new maxima cross.
        if s_total[k] >= next * length_m {
            next = (s_total[k] / length_m).floor() + 1.0;
        }
    }
    let mut laps = Laps {
        crossings,
        ..Default::default()
    };
    let mut c = 0usize;
    for &tk in t {
        while c < laps.crossings.len() && laps.crossings[c] <= tk {
            c += 1;
        }
        laps.lap.push(c as i32);
        laps.lap_complete.push(c >= 1 && c < laps.crossings.len());
        let start = if c == 0 { t[0] } else { laps.crossings[c - 1] };
        laps.lap_time_s.push(tk - start);
    }
    laps
}

/// A lap that holds an interpolated gap longer than this (s) is not complete.
pub const GAP_LAP_LIMIT_S: f64 = 0.5;

/// Marks every lap that overlaps one of `gaps` (start, end times on the clock of `t`) as not
/// complete, and returns those laps.
pub fn unmark_laps_with_gaps(laps: &mut Laps, t: &[f64], gaps: &[(f64, f64)]) -> Vec<i32> {
    let mut broken: Vec<i32> = Vec::new();
    for &(a, b) in gaps {
        // The samples bracketing the gap belong to the lap(s) it falls in.
        for k in 0..t.len() {
            let inside = t[k] >= a && t[k] <= b;
            let next_inside = k + 1 < t.len() && t[k] < a && t[k + 1] > a;
            if (inside || next_inside) && laps.lap_complete[k] && !broken.contains(&laps.lap[k]) {
                broken.push(laps.lap[k]);
            }
        }
    }
    broken.sort_unstable();
    for k in 0..t.len() {
        if broken.contains(&laps.lap[k]) {
            laps.lap_complete[k] = false;
        }
    }
    broken
}

// ---------------------------------------------------------------------------------------------
// Step 6: derivatives

/// Savitzky–Golay first-derivative weights for a window of `window` samples and degree
/// `order`, for each evaluation position `j = 0..window` inside the window (row `m` is the
/// centred filter). Multiply by `1/dt`.
pub fn savgol_weights(window: usize, order: usize) -> Vec<Vec<f64>> {
    assert!(
        window % 2 == 1 && window >= order + 2,
        "bad Savitzky–Golay window {window}/{order}"
    );
    let m = (window / 2) as f64;
    let a = nalgebra::DMatrix::from_fn(window, order + 1, |i, k| (i as f64 - m).powi(k as i32));
    // 1e-12: the Vandermonde matrix of distinct integer nodes has full column rank; the
    // threshold only guards against round-off in the SVD.
    let pinv = a
        .pseudo_inverse(1e-12)
        .expect("SVD of a full-rank Vandermonde matrix");
    (0..window)
        .map(|j| {
            let x = j as f64 - m;
            // d/dx of [1, x, x^2, ...] at x.
            let d: Vec<f64> = (0..=order)
                .map(|k| {
                    if k == 0 {
                        0.0
                    } else {
                        k as f64 * x.powi(k as i32 - 1)
                    }
                })
                .collect();
            (0..window)
                .map(|i| (0..=order).map(|k| d[k] * pinv[(k, i)]).sum())
                .collect()
        })
        .collect()
}

/// Savitzky–Golay first derivative of uniformly sampled `y` (step `dt`). Needs
/// `y.len() >= window`.
pub fn savgol_derivative(y: &[f64], dt: f64, weights: &[Vec<f64>]) -> Vec<f64> {
    let w = weights.len();
    let n = y.len();
    assert!(n >= w, "savgol_derivative needs {w} samples, got {n}");
    let m = w / 2;
    (0..n)
        .map(|k| {
            let (start, j) = if k < m {
                (0, k)
            } else if k + m >= n {
                (n - w, k - (n - w))
            } else {
                (k - m, m)
            };
            weights[j]
                .iter()
                .zip(&y[start..start + w])
                .map(|(h, v)| h * v)
                .sum::<f64>()
                / dt
        })
        .collect()
}

/// The state derivatives of the lap table.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Derivatives {
    /// d vx / dt (m/s^2).
    pub vx_dot: Vec<f64>,
    /// d vy / dt (m/s^2).
    pub vy_dot: Vec<f64>,
    /// d yaw_rate / dt (rad/s^2).
    pub yaw_rate_dot: Vec<f64>,
    /// d e_psi / dt (rad/s).
    pub e_psi_dot: Vec<f64>,
    /// d e_y / dt (m/s).
    pub e_y_dot: Vec<f64>,
    /// d s / dt (m/s).
    pub s_dot: Vec<f64>,
}

/// Savitzky–Golay derivatives of `vx, vy, yaw_rate, e_psi` (unwrapped first), `e_y`, `s_total`.
pub fn derivatives(
    sig: &Signals,
    fr: &FrenetColumns,
    dt: f64,
    window: usize,
    order: usize,
) -> Derivatives {
    let w = savgol_weights(window, order);
    let mut e_psi = fr.e_psi.clone();
    unwrap_heading(&mut e_psi);
    Derivatives {
        vx_dot: savgol_derivative(&sig.vx, dt, &w),
        vy_dot: savgol_derivative(&sig.vy, dt, &w),
        yaw_rate_dot: savgol_derivative(&sig.yaw_rate, dt, &w),
        e_psi_dot: savgol_derivative(&e_psi, dt, &w),
        e_y_dot: savgol_derivative(&fr.e_y, dt, &w),
        s_dot: savgol_derivative(&fr.s_total, dt, &w),
    }
}

// ---------------------------------------------------------------------------------------------
// Step 7: per-lap summary

/// One summary row per lap present in `table` (rows of one source file).
pub fn summarise_laps(table: &LapTable, laps: &Laps, source_file: &str) -> Vec<LapSummary> {
    let n = table.t.len();
    if n == 0 {
        return Vec::new();
    }
    // Driven path length P (m) at each sample, interpolated at crossing times.
    let mut path = vec![0.0; n];
    for k in 1..n {
        path[k] = path[k - 1] + (table.x[k] - table.x[k - 1]).hypot(table.y[k] - table.y[k - 1]);
    }
    let at = |values: &[f64], tq: f64| -> f64 {
        let k = table.t.partition_point(|&t| t < tq);
        if k == 0 {
            return values[0];
        }
        if k >= n {
            return values[n - 1];
        }
        let w = (tq - table.t[k - 1]) / (table.t[k] - table.t[k - 1]);
        values[k - 1] + w * (values[k] - values[k - 1])
    };
    let mut out = Vec::new();
    let mut k = 0;
    while k < n {
        let lap = table.lap[k];
        let mut e = k;
        while e + 1 < n && table.lap[e + 1] == lap {
            e += 1;
        }
        let complete = table.lap_complete[k];
        let t_start = if lap == 0 {
            table.t[0]
        } else {
            laps.crossings[lap as usize - 1]
        };
        let t_end = if complete {
            laps.crossings[lap as usize]
        } else {
            table.t[e]
        };
        let rows = k..=e;
        let max_speed = rows
            .clone()
            .map(|i| table.vx[i].hypot(table.vy[i]))
            .fold(0.0, f64::max);
        let max_ay = rows
            .clone()
            .map(|i| (table.vy_dot[i] + table.vx[i] * table.yaw_rate[i]).abs())
            .fold(0.0, f64::max);
        out.push(LapSummary {
            lap,
            lap_complete: complete,
            t_start_s: t_start,
            lap_time_s: t_end - t_start,
            distance_m: at(&path, t_end) - at(&path, t_start),
            progress_m: at(&table.s_total, t_end) - at(&table.s_total, t_start),
            max_speed_m_s: max_speed,
            max_abs_ay_m_s2: max_ay,
            samples: (e - k + 1) as i64,
            source_file: source_file.to_string(),
        });
        k = e + 1;
    }
    out
}

// ---------------------------------------------------------------------------------------------
// The pipeline

/// The result of processing one log.
#[derive(Debug, Clone, Default)]
pub struct Processed {
    /// The lap table rows of this log.
    pub table: LapTable,
    /// Its per-lap summary.
    pub summary: Vec<LapSummary>,
    /// What was repaired or looks suspicious.
    pub warnings: Vec<String>,
}

/// Runs steps 0-7 on one raw log (`source_file` names it in the table and in messages).
pub fn process_log<T: TrackGeometry + ?Sized>(
    path: &Path,
    mut raw: RawLog,
    track: &T,
    cfg: &ProcessConfig,
) -> Result<Processed, LogError> {
    cfg.validate()?;
    raw.validate(path)?;
    let name = path.display().to_string();
    let mut warnings = Vec::new();

    // 0. checks and repairs
    check_steer_units(path, &raw.control, cfg.steer_limit_rad, cfg.steer_stretch_s)?;
    warnings.extend(check_units(path, &raw.state)?);
    let rep = despike_heading(&mut raw.state, cfg.heading_jump_rad);
    if rep.spikes > 0 {
        warnings.push(format!(
            "{name}: psi: {} single-sample heading spikes (largest {:.3} rad) replaced by the mean of their neighbours",
            rep.spikes, rep.max_spike_rad
        ));
    }
    if rep.steps > 0 {
        warnings.push(format!(
            "{name}: psi: {} heading steps of more than {} rad that the yaw rate does not explain \
             (largest {:.3} rad at t = {:.2} s of the raw clock); kept as recorded",
            rep.steps,
            cfg.heading_jump_rad,
            rep.max_step_rad,
            rep.max_step_t - raw.state[0].t
        ));
    }
    let t_first = raw.state[0].t;
    if t_first > 1e8 {
        let when = chrono::DateTime::from_timestamp(t_first.floor() as i64, 0)
            .map(|d| d.to_rfc3339_opts(chrono::SecondsFormat::Secs, true))
            .unwrap_or_default();
        warnings.push(format!(
            "{name}: t: time stamps are absolute (Unix time, first sample {when}); the lap table \
             counts t from the first sample"
        ));
    }

    // 1. align
    let (aligned, first) = align(&raw);
    if first > 0 {
        warnings.push(format!(
            "{name}: {first} state samples before the first control sample (t < {:.3} s) were left out",
            raw.control[0].t - t_first
        ));
    }
    let min_span = (cfg.sg_window as f64) / cfg.rate_hz;
    if aligned.t.len() < 2 || aligned.t[aligned.t.len() - 1] - aligned.t[0] < min_span {
        return Err(LogError::TooShort {
            path: path.to_path_buf(),
            message: format!(
                "the state and control overlap for less than {min_span:.2} s (the derivative \
                 window): record a longer log, or lower --sg-window"
            ),
        });
    }

    // 2. resample
    let raw_dt = {
        let mut d: Vec<f64> = aligned.t.windows(2).map(|w| w[1] - w[0]).collect();
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    };
    let (mut sig, max_gap) = resample(&aligned, cfg.rate_hz);
    let dt = 1.0 / cfg.rate_hz;
    if max_gap > (5.0 * raw_dt).max(2.0 * dt) {
        warnings.push(format!(
            "{name}: gap of {max_gap:.3} s between samples (typical {raw_dt:.3} s): values were interpolated across it"
        ));
    }
    if raw_dt > 1.5 * dt {
        warnings.push(format!(
            "{name}: recorded at {:.1} Hz, resampled up to {} Hz: the extra samples are interpolated",
            1.0 / raw_dt,
            cfg.rate_hz
        ));
    }

    // 3. unwrap heading
    unwrap_heading(&mut sig.psi);

    // 4. Frenet projection
    let (fr, jumps) = frenet_project(path, track, &sig, cfg.max_median_e_y_m)?;
    if jumps > 0 {
        warnings.push(format!(
            "{name}: the projection lost the car {jumps} times and searched the whole track again \
             (gaps in the log, or the car far off the centre line)"
        ));
    }

    // 5. laps
    let mut laps = segment_laps(&sig.t, &fr.s_total, track.length_m(), cfg.start_tolerance_m);
    let gap_limit = (5.0 * raw_dt).max(GAP_LAP_LIMIT_S);
    let gaps: Vec<(f64, f64)> = aligned
        .t
        .windows(2)
        .filter(|w| w[1] - w[0] > gap_limit)
        .map(|w| (w[0] - aligned.t[0], w[1] - aligned.t[0]))
        .collect();
    let broken = unmark_laps_with_gaps(&mut laps, &sig.t, &gaps);
    if !broken.is_empty() {
        warnings.push(format!(
            "{name}: lap(s) {broken:?} hold a gap of more than {gap_limit:.2} s between samples \
             (interpolated): they are kept as partial laps, since their lap time and \
             derivatives are not measured across the gap"
        ));
    }
    let complete = {
        let mut c: Vec<i32> = (0..sig.t.len())
            .filter(|&k| laps.lap_complete[k])
            .map(|k| laps.lap[k])
            .collect();
        c.dedup();
        c.len()
    };
    if complete == 0 && !cfg.allow_partial && !broken.is_empty() {
        return Err(LogError::TooShort {
            path: path.to_path_buf(),
            message: format!(
                "no complete lap: every lap that crosses the start line twice (laps \
                 {broken:?}) holds a gap of more than {gap_limit:.2} s between samples; record \
                 a lap without gaps, or pass --allow-partial to keep them as partial laps"
            ),
        });
    }
    if complete == 0 && !cfg.allow_partial {
        let covered = fr.s_total.last().unwrap_or(&0.0) - fr.s_total[0];
        return Err(LogError::NoCompleteLap {
            path: path.to_path_buf(),
            covered_m: covered,
            track_length_m: track.length_m(),
            crossings: laps.crossings.len(),
        });
    }

    // 6. derivatives
    let d = derivatives(&sig, &fr, dt, cfg.sg_window, cfg.sg_order);
    lag_warnings(&name, &sig, &d, dt, &mut warnings);

    let n = sig.t.len();
    let table = LapTable {
        t: sig.t,
        x: sig.x,
        y: sig.y,
        psi: sig.psi,
        vx: sig.vx,
        vy: sig.vy,
        yaw_rate: sig.yaw_rate,
        steer: sig.steer,
        accel_cmd: sig.accel_cmd,
        pedal: sig.pedal,
        ax: sig.ax,
        ay: sig.ay,
        lap: laps.lap.clone(),
        lap_complete: laps.lap_complete.clone(),
        lap_time_s: laps.lap_time_s.clone(),
        s: fr.s,
        s_total: fr.s_total,
        e_y: fr.e_y,
        e_psi: fr.e_psi,
        kappa: fr.kappa,
        grade_rad: fr.grade_rad,
        bank_rad: fr.bank_rad,
        vx_dot: d.vx_dot,
        vy_dot: d.vy_dot,
        yaw_rate_dot: d.yaw_rate_dot,
        e_psi_dot: d.e_psi_dot,
        e_y_dot: d.e_y_dot,
        s_dot: d.s_dot,
        source_file: vec![name.clone(); n],
        extra: sig.extra,
    };

    // 7. summary
    let summary = summarise_laps(&table, &laps, &name);
    Ok(Processed {
        table,
        summary,
        warnings,
    })
}

/// Reports signals that lag the derivative they should match (cross-correlation): the yaw
/// rate against d(psi)/dt, and a measured ax against d(vx)/dt. Lags of 0.1 s or more are
/// worth knowing before identification; they are reported, not corrected.
fn lag_warnings(name: &str, sig: &Signals, d: &Derivatives, dt: f64, warnings: &mut Vec<String>) {
    let n = sig.t.len();
    let max_lag = (2.0 / dt).round() as usize;
    if n < 4 * max_lag {
        return;
    }
    let w = savgol_weights(9, 2);
    let psi_dot = savgol_derivative(&sig.psi, dt, &w);
    let mut pairs: Vec<(&str, &str, Vec<f64>, &[f64])> =
        vec![("yaw_rate", "d(psi)/dt", sig.yaw_rate.clone(), &psi_dot)];
    if sig.ax.iter().all(Option::is_some) {
        pairs.push((
            "ax",
            "d(vx)/dt",
            sig.ax.iter().map(|v| v.unwrap_or(0.0)).collect(),
            &d.vx_dot,
        ));
    }
    for (signal, reference, a, b) in pairs {
        if let Some((lag, r)) = best_lag(&a, b, max_lag) {
            let lag_s = lag as f64 * dt;
            if lag_s.abs() >= 0.1 && r > 0.5 {
                warnings.push(format!(
                    "{name}: {signal} lags {reference} by {lag_s:.2} s (cross-correlation {r:.2}); \
                     a column map can shift it (`shift_s`), see data/columns/README.md"
                ));
            }
        }
    }
}

/// The lag (samples, positive when `a` comes late) maximising the correlation of `a[k]` with
/// `b[k - lag]`, and that correlation.
fn best_lag(a: &[f64], b: &[f64], max_lag: usize) -> Option<(i64, f64)> {
    let n = a.len();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let mut best: Option<(i64, f64)> = None;
    for lag in -(max_lag as i64)..=(max_lag as i64) {
        let (sa, sb) = if lag >= 0 {
            (&a[lag as usize..], &b[..n - lag as usize])
        } else {
            (&a[..n - (-lag) as usize], &b[(-lag) as usize..])
        };
        let (ma, mb) = (mean(sa), mean(sb));
        let mut num = 0.0;
        let mut da = 0.0;
        let mut db = 0.0;
        for (x, y) in sa.iter().zip(sb) {
            num += (x - ma) * (y - mb);
            da += (x - ma) * (x - ma);
            db += (y - mb) * (y - mb);
        }
        if da <= 0.0 || db <= 0.0 {
            continue;
        }
        let r = num / (da * db).sqrt();
        if best.is_none_or(|(_, rb)| r > rb) {
            best = Some((lag, r));
        }
    }
    best
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::f64::consts::{PI, TAU};

    /// A circle of radius `r` about the origin, driven counter-clockwise, s = 0 at (r, 0).
    pub struct Circle {
        pub r: f64,
    }

    impl TrackGeometry for Circle {
        fn length_m(&self) -> f64 {
            TAU * self.r
        }
        fn project_path(&self, x: &[f64], y: &[f64]) -> (Vec<Projection>, usize) {
            let p = x
                .iter()
                .zip(y)
                .map(|(&x, &y)| {
                    let th = y.atan2(x).rem_euclid(TAU);
                    Projection {
                        s: (th * self.r).rem_euclid(self.length_m()),
                        e_y: self.r - x.hypot(y),
                        psi_track: wrap_pi(th + 0.5 * PI),
                    }
                })
                .collect();
            (p, 0)
        }
        fn curvature(&self, _s: f64) -> f64 {
            1.0 / self.r
        }
        fn grade_rad(&self, _s: f64) -> f64 {
            0.0
        }
        fn bank_rad(&self, _s: f64) -> f64 {
            0.0
        }
    }

    /// A car driving the circle at `v` m/s on the centre line for `duration` s, state at
    /// `state_hz`, control at `control_hz`, starting at angle `th0`.
    pub fn circle_log(
        r: f64,
        v: f64,
        duration: f64,
        state_hz: f64,
        control_hz: f64,
        th0: f64,
    ) -> RawLog {
        let w = v / r;
        let ns = (duration * state_hz).round() as usize + 1;
        let nc = (duration * control_hz).round() as usize + 1;
        let state = (0..ns)
            .map(|k| {
                let t = k as f64 / state_hz;
                let th = th0 + w * t;
                StateSample {
                    t,
                    x: r * th.cos(),
                    y: r * th.sin(),
                    psi: wrap_pi(th + 0.5 * PI),
                    vx: v,
                    vy: 0.0,
                    yaw_rate: w,
                    ax: None,
                    ay: Some(v * w),
                }
            })
            .collect();
        let control = (0..nc)
            .map(|k| ControlSample {
                t: k as f64 / control_hz,
                steer: 0.05 + 0.001 * (k % 50) as f64,
                accel_cmd: 0.0,
                pedal: Some(0.2),
            })
            .collect();
        RawLog {
            state,
            control,
            ..Default::default()
        }
    }

    #[test]
    fn time_speed_and_yaw_units_are_checked_against_the_positions_and_heading() {
        let p = Path::new("u.csv");
        // 60 s round a 100 m circle at 20 m/s, 1 kHz, with heading and position noise
        // that dwarfs each sample's step: consistent units pass without a warning.
        let mut log = circle_log(100.0, 20.0, 60.0, 1000.0, 20.0, 0.0);
        let mut seed = 7u64;
        let mut noise = |amp: f64| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            amp * ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5)
        };
        for st in &mut log.state {
            st.psi = wrap_pi(st.psi + noise(0.02));
            st.x += noise(0.1);
            st.y += noise(0.1);
        }
        assert_eq!(check_units(p, &log.state).unwrap(), Vec::<String>::new());
        // Time in ms or ns: refused, naming the unit and the column-map fix.
        for (scale, unit) in [(1e3, "\"ms\""), (1e9, "\"ns\"")] {
            let mut l = log.clone();
            for st in &mut l.state {
                st.t = 1.7e9 * scale + st.t * scale;
            }
            let e = check_units(p, &l.state).unwrap_err().to_string();
            assert!(e.starts_with("u.csv: ") && e.contains(unit), "{e}");
        }
        // Speed in km/h or mph: refused, naming the unit; 1.5 times: a warning.
        for (scale, unit) in [(3.6, "km/h"), (2.237, "mph")] {
            let mut l = log.clone();
            for st in &mut l.state {
                st.vx *= scale;
            }
            let e = check_units(p, &l.state).unwrap_err().to_string();
            assert!(e.contains(&format!("look like {unit}")), "{e}");
        }
        let mut l = log.clone();
        for st in &mut l.state {
            st.vx *= 1.5;
        }
        let w = check_units(p, &l.state).unwrap();
        assert!(w.len() == 1 && w[0].contains("1.50 times"), "{w:?}");
        // Yaw rate in deg/s, or the heading in degrees: refused, naming the column.
        let mut l = log.clone();
        for st in &mut l.state {
            st.yaw_rate = st.yaw_rate.to_degrees();
        }
        let e = check_units(p, &l.state).unwrap_err().to_string();
        assert!(e.contains("yaw_rate looks like deg/s"), "{e}");
        let mut l = log.clone();
        for st in &mut l.state {
            st.psi = st.psi.to_degrees();
        }
        let e = check_units(p, &l.state).unwrap_err().to_string();
        assert!(e.contains("psi looks like degrees"), "{e}");
        // A yaw rate of zero throughout is not called a unit problem.
        let mut l = log.clone();
        for st in &mut l.state {
            st.yaw_rate = 0.0;
        }
        let e = check_units(p, &l.state).unwrap_err().to_string();
        assert!(e.contains("yaw_rate barely moves"), "{e}");
        // A car standing still (or barely moving) is not judged.
        let mut l = log.clone();
        for st in &mut l.state {
            st.vx = 1.0;
        }
        assert!(check_units(p, &l.state).unwrap().is_empty());
    }

    #[test]
    fn zoh_takes_the_last_command_at_or_before() {
        let log = circle_log(100.0, 10.0, 1.0, 100.0, 20.0, 0.0);
        let (c, first) = align_control(&log.state, &log.control);
        assert_eq!(first, 0);
        for (s, a) in log.state.iter().zip(&c) {
            // Command k was issued at k / 20 s; the held one is floor(t * 20) (t on a 1/100 grid:
            // 1e-9 absorbs the rounding of k/100 * 20).
            let k = (s.t * 20.0 + 1e-9).floor();
            assert_eq!(a.steer, 0.05 + 0.001 * k, "t = {}", s.t);
        }
    }

    #[test]
    fn state_before_the_first_command_is_left_out() {
        let mut log = circle_log(100.0, 10.0, 1.0, 100.0, 20.0, 0.0);
        for c in &mut log.control {
            c.t += 0.025;
        }
        let (c, first) = align_control(&log.state, &log.control);
        assert_eq!(first, 3); // t = 0, 0.01, 0.02 precede the first command at 0.025
        assert_eq!(c.len(), log.state.len() - 3);
    }

    #[test]
    fn resample_is_exact_for_linear_signals_and_holds_commands() {
        let mut sig = Signals {
            t: vec![10.0, 10.3, 10.5, 11.0],
            control_held: true,
            ..Default::default()
        };
        for &t in &sig.t.clone() {
            sig.x.push(2.0 * t);
            sig.y.push(-t);
            sig.psi.push(0.0);
            sig.vx.push(t);
            sig.vy.push(0.0);
            sig.yaw_rate.push(0.0);
            sig.steer.push(t);
            sig.accel_cmd.push(0.0);
            sig.pedal.push(None);
            sig.ax.push(Some(t));
            sig.ay.push(None);
        }
        let (r, gap) = resample(&sig, 10.0);
        assert_eq!(r.t.len(), 11);
        // 1e-12: a few roundings of values of size 20.
        assert!((gap - 0.5).abs() < 1e-12);
        for k in 0..r.t.len() {
            let t = 10.0 + r.t[k];
            assert!((r.x[k] - 2.0 * t).abs() < 1e-12, "{k}");
            assert!((r.ax[k].unwrap() - t).abs() < 1e-12);
            let held = sig.t.iter().rev().find(|&&ts| ts <= t + 1e-12).unwrap();
            assert_eq!(r.steer[k], *held, "{k}");
        }
    }

    #[test]
    fn heading_resamples_across_the_wrap_and_unwraps() {
        let sig = Signals {
            t: vec![0.0, 1.0],
            x: vec![0.0; 2],
            y: vec![0.0; 2],
            psi: vec![PI - 0.1, -PI + 0.1],
            vx: vec![0.0; 2],
            vy: vec![0.0; 2],
            yaw_rate: vec![0.0; 2],
            steer: vec![0.0; 2],
            accel_cmd: vec![0.0; 2],
            pedal: vec![None; 2],
            ax: vec![None; 2],
            ay: vec![None; 2],
            extra: vec![],
            control_held: false,
        };
        let (mut r, _) = resample(&sig, 2.0);
        // Midpoint of the shorter arc is pi itself (wrapped to +pi or -pi).
        assert!((r.psi[1].abs() - PI).abs() < 1e-12, "{}", r.psi[1]);
        unwrap_heading(&mut r.psi);
        // 1e-12: round-off of angles of size pi.
        assert!((r.psi[2] - (PI + 0.1)).abs() < 1e-12, "{:?}", r.psi);
    }

    #[test]
    fn single_sample_spike_is_removed_and_steps_are_counted() {
        let mut log = circle_log(50.0, 5.0, 2.0, 25.0, 25.0, 0.0);
        let truth: Vec<f64> = log.state.iter().map(|s| s.psi).collect();
        log.state[20].psi += 0.4;
        for s in &mut log.state[40..] {
            s.psi = wrap_pi(s.psi + 0.2);
        }
        let rep = despike_heading(&mut log.state, 0.05);
        assert_eq!(rep.spikes, 1);
        assert_eq!(rep.steps, 1);
        // 0.2 rad step was not corrected; at sample 40 it is the step itself.
        assert!((rep.max_step_rad - 0.2).abs() < 1e-9, "{rep:?}");
        // The spike is replaced by the mean of the neighbours; on a circle at constant yaw
        // rate that is the true heading (1e-12: round-off of angles of size pi).
        assert!((wrap_pi(log.state[20].psi - truth[20])).abs() < 1e-12);
    }

    #[test]
    fn steer_in_degrees_is_refused_but_a_short_glitch_is_not() {
        let p = Path::new("deg.csv");
        let mk = |v: Vec<f64>| -> Vec<ControlSample> {
            v.into_iter()
                .enumerate()
                .map(|(k, steer)| ControlSample {
                    t: k as f64 * 0.05,
                    steer,
                    accel_cmd: 0.0,
                    pedal: None,
                })
                .collect()
        };
        let mut deg = vec![0.0; 10];
        deg.extend(vec![15.0; 30]); // 1.5 s at 15 "rad"
        let e = check_steer_units(p, &mk(deg), 1.2, 0.5).unwrap_err();
        assert!(e.to_string().contains("unit = \"deg\""), "{e}");
        let mut glitch = vec![0.0; 10];
        glitch.extend(vec![3.0; 3]);
        glitch.extend(vec![0.0; 10]);
        check_steer_units(p, &mk(glitch), 1.2, 0.5).unwrap();
    }

    #[test]
    fn savgol_weights_match_the_closed_form() {
        // Window 5, degree 2: centred weights (-2, -1, 0, 1, 2) / 10 (Savitzky & Golay 1964,
        // also scipy.signal.savgol_coeffs(5, 2, deriv=1) up to its reversed order).
        let w = savgol_weights(5, 2);
        for (h, e) in w[2].iter().zip([-0.2, -0.1, 0.0, 0.1, 0.2]) {
            // 1e-14: SVD round-off on a 5x3 matrix with entries <= 4.
            assert!((h - e).abs() < 1e-14, "{:?}", w[2]);
        }
    }

    #[test]
    fn savgol_is_exact_for_polynomials_up_to_its_degree_including_the_ends() {
        let dt = 0.05;
        let t: Vec<f64> = (0..40).map(|k| k as f64 * dt).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|t| 1.0 - 2.0 * t + 0.5 * t * t - 0.3 * t * t * t)
            .collect();
        let dy = savgol_derivative(&y, dt, &savgol_weights(9, 3));
        for (k, t) in t.iter().enumerate() {
            let exact = -2.0 + t - 0.9 * t * t;
            // 1e-10: weights from an SVD (1e-15 relative) times values ~1, divided by dt.
            assert!(
                (dy[k] - exact).abs() < 1e-10,
                "k = {k}: {} vs {exact}",
                dy[k]
            );
        }
    }

    #[test]
    fn laps_on_a_circle_have_the_analytic_lap_time() {
        let (r, v) = (100.0, 20.0);
        let lap_time = TAU * r / v; // 31.4159 s
        // Start a quarter lap before the line, drive 2.6 laps.
        let log = circle_log(r, v, 2.6 * lap_time, 100.0, 20.0, -0.5 * PI);
        let out = process_log(
            Path::new("circle.mcap"),
            log,
            &Circle { r },
            &ProcessConfig::default(),
        )
        .unwrap();
        let complete: Vec<_> = out.summary.iter().filter(|l| l.lap_complete).collect();
        assert_eq!(complete.len(), 2, "{:?}", out.summary);
        for l in &complete {
            // 1e-9 s: crossing times are interpolated linearly in s_total, which is exactly
            // linear in t here; error is round-off on t ~ 100 s.
            assert!((l.lap_time_s - lap_time).abs() < 1e-9, "{l:?}");
            // distance: chords of the 20 Hz polygon are shorter than the arc by
            // (v dt)^2 / (24 r^2) relative = 4.2e-6, i.e. 2.6e-3 m over 628 m.
            assert!((l.distance_m - TAU * r).abs() < 3e-3, "{l:?}");
            assert!((l.max_speed_m_s - v).abs() < 1e-9);
            // a_y = vx * yaw_rate = v^2 / r = 4 m/s^2 (vy_dot = 0).
            assert!((l.max_abs_ay_m_s2 - v * v / r).abs() < 1e-9);
        }
        // The first lap starts a quarter lap in: t = lap_time / 4.
        assert!((out.summary[1].t_start_s - 0.25 * lap_time).abs() < 1e-9);
        assert_eq!(out.summary[0].lap, 0);
        assert!(!out.summary[0].lap_complete && !out.summary.last().unwrap().lap_complete);
        // Frenet: on the centre line, heading along it, curvature 1/r; s_dot = v.
        let tab = &out.table;
        for k in 0..tab.t.len() {
            // 1e-9: trigonometric round-off at r = 100 m.
            assert!(tab.e_y[k].abs() < 1e-9 && tab.e_psi[k].abs() < 1e-9, "{k}");
            assert!((tab.kappa[k] - 0.01).abs() < 1e-15);
            // The SG cubic differentiates the linear s_total exactly (1e-9 relative).
            assert!((tab.s_dot[k] - v).abs() < 1e-7, "{k}: {}", tab.s_dot[k]);
        }
        // psi is unwrapped: it grows by 2 pi per lap.
        let dpsi = tab.psi[tab.psi.len() - 1] - tab.psi[0];
        let expected = v / r * tab.t[tab.t.len() - 1];
        // 1e-9: round-off of ~1600 unwrapping steps of size 0.01 rad.
        assert!(
            (dpsi - expected).abs() < 1e-9 && dpsi > 2.5 * TAU,
            "{dpsi} vs {expected}"
        );
    }

    #[test]
    fn a_log_starting_on_the_line_starts_lap_one() {
        let (r, v) = (50.0, 10.0);
        let lap_time = TAU * r / v;
        let log = circle_log(r, v, 1.5 * lap_time, 100.0, 20.0, 0.0);
        let out = process_log(
            Path::new("c.mcap"),
            log,
            &Circle { r },
            &ProcessConfig::default(),
        )
        .unwrap();
        assert_eq!(out.summary[0].lap, 1);
        assert!(out.summary[0].lap_complete);
        // 1e-9: see the lap-time test above.
        assert!(
            (out.summary[0].lap_time_s - lap_time).abs() < 1e-9,
            "{:?}",
            out.summary[0]
        );
    }

    #[test]
    fn a_lap_with_a_gap_is_kept_as_partial() {
        // 100 s round a 50 m circle at 10 m/s (31.4 s laps, the first crossing at 29.9 s):
        // laps 1 (29.9-61.3 s) and 2 (61.3-92.7 s) are complete.
        let (r, v) = (50.0, 10.0);
        let log = circle_log(r, v, 100.0, 100.0, 20.0, 0.3);
        let p = Path::new("gap.csv");
        let cfg = ProcessConfig::default();
        let whole = process_log(p, log.clone(), &Circle { r }, &cfg).unwrap();
        let complete = |o: &Processed| -> Vec<i32> {
            o.summary
                .iter()
                .filter(|l| l.lap_complete)
                .map(|l| l.lap)
                .collect()
        };
        assert_eq!(complete(&whole), vec![1, 2]);
        // 2 s of state missing inside lap 2 (t = 70-72 s): lap 2 becomes partial.
        let mut gappy = log.clone();
        gappy.state.retain(|st| !(st.t > 70.0 && st.t < 72.0));
        let out = process_log(p, gappy, &Circle { r }, &cfg).unwrap();
        assert_eq!(complete(&out), vec![1]);
        assert!(
            out.warnings
                .iter()
                .any(|w| w.contains("lap(s) [2]") && w.contains("gap")),
            "{:?}",
            out.warnings
        );
        // A gap of 0.3 s (below the 0.5 s limit) leaves the lap complete.
        let mut short = log.clone();
        short.state.retain(|st| !(st.t > 70.0 && st.t < 70.3));
        let out = process_log(p, short, &Circle { r }, &cfg).unwrap();
        assert_eq!(complete(&out), vec![1, 2]);
        // Gaps in every complete lap: refused unless partial laps are allowed.
        let mut both = log;
        let in_a_gap = |t: f64| (t > 40.0 && t < 42.0) || (t > 70.0 && t < 72.0);
        both.state.retain(|st| !in_a_gap(st.t));
        let e = process_log(p, both.clone(), &Circle { r }, &cfg).unwrap_err();
        assert!(e.to_string().contains("laps [1, 2]"), "{e}");
        let cfg = ProcessConfig {
            allow_partial: true,
            ..Default::default()
        };
        assert!(complete(&process_log(p, both, &Circle { r }, &cfg).unwrap()).is_empty());
    }

    #[test]
    fn no_complete_lap_is_an_error_unless_partial_is_allowed() {
        let (r, v) = (50.0, 10.0);
        let log = circle_log(r, v, 20.0, 100.0, 20.0, 0.3);
        let e = process_log(
            Path::new("short.mcap"),
            log.clone(),
            &Circle { r },
            &ProcessConfig::default(),
        )
        .unwrap_err();
        assert!(matches!(e, LogError::NoCompleteLap { .. }), "{e}");
        assert!(
            e.to_string().contains("short.mcap") && e.to_string().contains("--allow-partial"),
            "{e}"
        );
        let cfg = ProcessConfig {
            allow_partial: true,
            ..Default::default()
        };
        let out = process_log(Path::new("short.mcap"), log, &Circle { r }, &cfg).unwrap();
        assert!(out.summary.iter().all(|l| !l.lap_complete));
    }

    #[test]
    fn a_log_off_the_track_is_refused() {
        let mut log = circle_log(50.0, 10.0, 40.0, 100.0, 20.0, 0.0);
        for s in &mut log.state {
            s.x += 500.0;
        }
        let e = process_log(
            Path::new("far.mcap"),
            log,
            &Circle { r: 50.0 },
            &ProcessConfig::default(),
        )
        .unwrap_err();
        assert!(matches!(e, LogError::OffTrack { .. }), "{e}");
    }

    #[test]
    fn yaw_rate_lag_is_reported() {
        let (r, v) = (30.0, 10.0);
        let mut log = circle_log(r, v, 40.0, 50.0, 50.0, 0.0);
        // Make the path a slalom-ish circle with a varying yaw rate, then delay yaw_rate 0.3 s.
        let n = log.state.len();
        let psi: Vec<f64> = log
            .state
            .iter()
            .map(|s| s.psi + 0.2 * (0.8 * s.t).sin())
            .collect();
        let rate: Vec<f64> = log
            .state
            .iter()
            .map(|s| v / r + 0.16 * (0.8 * s.t).cos())
            .collect();
        for k in 0..n {
            log.state[k].psi = wrap_pi(psi[k]);
            log.state[k].yaw_rate = rate[k.saturating_sub(15)];
        }
        let out = process_log(
            Path::new("lag.mcap"),
            log,
            &Circle { r },
            &ProcessConfig::default(),
        )
        .unwrap();
        assert!(
            out.warnings
                .iter()
                .any(|w| w.contains("yaw_rate lags d(psi)/dt by 0.30 s")),
            "{:?}",
            out.warnings
        );
    }

    #[test]
    fn savitzky_golay_windows_outside_their_range_name_both_limits() {
        for w in [3, 4, 8, 1003] {
            let cfg = ProcessConfig {
                sg_window: w,
                ..ProcessConfig::default()
            };
            let m = cfg.validate().unwrap_err().to_string();
            assert!(
                m.contains(&format!("--sg-window {w}")) && m.contains("5 to 1001"),
                "{m}"
            );
        }
        let cfg = ProcessConfig {
            sg_window: 1001,
            ..ProcessConfig::default()
        };
        assert!(cfg.validate().is_ok());
        // An even order: the lower limit named is odd, so it can be met.
        let cfg = ProcessConfig {
            sg_order: 4,
            sg_window: 5,
            ..ProcessConfig::default()
        };
        let m = cfg.validate().unwrap_err().to_string();
        assert!(m.contains("7 to 1001") && m.contains("--sg-order 4"), "{m}");
        let cfg = ProcessConfig {
            sg_order: 2000,
            ..ProcessConfig::default()
        };
        let m = cfg.validate().unwrap_err().to_string();
        assert!(m.contains("--sg-order 2000: pass 1..=6"), "{m}");
    }
}
