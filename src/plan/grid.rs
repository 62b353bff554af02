//! The spatial grid of a plan: `N` stages at uniform arc length `h = L / N` (`N = round(L /
//! ds)`), with the track's curvature, grade and the lateral corridor at each stage.
//!
//! The corridor is the track minus the car: `e_y in [-(w_r - b), w_l - b]` with
//! `b = chassis_width / 2 + margin`.

use super::PlanError;
use crate::track::Track;

/// Fewest stages a plan accepts (below this the trapezoidal defects say little).
pub const MIN_STAGES: usize = 16;

/// Track data at the stages of a plan.
#[derive(Debug, Clone)]
pub struct Grid {
    /// Track name.
    pub track_name: String,
    /// Track length (m).
    pub length_m: f64,
    /// Stage spacing `h` (m).
    pub h_m: f64,
    /// Arc length of each stage (m), `k h`.
    pub s_m: Vec<f64>,
    /// Centre-line curvature (1/m).
    pub kappa: Vec<f64>,
    /// Road grade (rad).
    pub grade_rad: Vec<f64>,
    /// Lowest allowed `e_y` (m, right of the centre line is negative).
    pub ey_lo_m: Vec<f64>,
    /// Highest allowed `e_y` (m).
    pub ey_hi_m: Vec<f64>,
    /// Centre-line point (m).
    pub centre: Vec<[f64; 2]>,
    /// Unit left normal of the centre line.
    pub normal: Vec<[f64; 2]>,
    /// Centre-line heading (rad).
    pub heading_rad: Vec<f64>,
}

impl Grid {
    /// Samples `track` every about `ds_m`, with corridor half-width reduction `half_car_m`
    /// (chassis half-width plus margin). `chassis_m` and `margin_m` only name the parts in
    /// the error message.
    pub fn new(track: &Track, ds_m: f64, chassis_m: f64, margin_m: f64) -> Result<Self, PlanError> {
        let length_m = track.length_m();
        let n = (length_m / ds_m).round() as usize;
        if n < MIN_STAGES {
            return Err(PlanError::TooFewStages {
                track: track.name().to_string(),
                length_m,
                ds_m,
                stages: n,
                min: MIN_STAGES,
            });
        }
        let h = length_m / n as f64;
        let half = 0.5 * chassis_m + margin_m;
        let mut g = Grid {
            track_name: track.name().to_string(),
            length_m,
            h_m: h,
            s_m: Vec::with_capacity(n),
            kappa: Vec::with_capacity(n),
            grade_rad: Vec::with_capacity(n),
            ey_lo_m: Vec::with_capacity(n),
            ey_hi_m: Vec::with_capacity(n),
            centre: Vec::with_capacity(n),
            normal: Vec::with_capacity(n),
            heading_rad: Vec::with_capacity(n),
        };
        for k in 0..n {
            let s = k as f64 * h;
            let (wl, wr) = (track.width_left(s), track.width_right(s));
            let (lo, hi) = (-(wr - half), wl - half);
            // A corridor of 1 cm is the least the QPs can work with.
            if hi - lo < 0.01 {
                return Err(PlanError::TrackTooNarrow {
                    track: track.name().to_string(),
                    s_m: s,
                    width_m: wl + wr,
                    needed_m: 2.0 * half + 0.01,
                    chassis_m,
                    margin_m,
                });
            }
            let t = track.tangent(s);
            g.s_m.push(s);
            g.kappa.push(track.curvature(s));
            g.grade_rad.push(track.grade_rad(s));
            g.ey_lo_m.push(lo);
            g.ey_hi_m.push(hi);
            g.centre.push(track.point(s));
            g.normal.push([-t[1], t[0]]);
            g.heading_rad.push(track.heading(s));
        }
        Ok(g)
    }

    /// Number of stages.
    pub fn n(&self) -> usize {
        self.s_m.len()
    }

    /// The point at stage `k` with lateral offset `e_y`.
    pub fn point(&self, k: usize, e_y: f64) -> [f64; 2] {
        let (c, nv) = (self.centre[k], self.normal[k]);
        [c[0] + e_y * nv[0], c[1] + e_y * nv[1]]
    }
}

/// Wraps an angle to `[-pi, pi)`.
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    (a + PI).rem_euclid(2.0 * PI) - PI
}
