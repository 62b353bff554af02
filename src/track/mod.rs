//! Track geometry: the closed centre line as an arc-length spline, its curvature, widths,
//! grade and bank as functions of `s`, and the Frenet projection `(x, y) -> (s, e_y, e_psi)`.
//!
//! Input: a TUM racetrack-database CSV ([`io`]) or the built-in default circuit. Output: a
//! [`Track`] that every other stage queries.
//!
//! Construction, in order:
//! 1. validate the points (finite, positive widths, closed, long enough);
//! 2. fit a periodic cubic P-spline `c(u)` to `x(u), y(u)` against chord length `u`, with a
//!    second-difference penalty whose weight `lambda = (l_s / h)^4` sets a smoothing length
//!    `l_s` (cut-off wavelength about `2 pi l_s`): surveyed centre lines have metre-level noise
//!    that would otherwise become curvature spikes, because curvature is a second derivative;
//! 3. measure arc length along `c(u)` (5-point Gauss–Legendre per knot span) and resample at
//!    uniform `ds` (default 1 m); the final representation is a periodic cubic interpolating
//!    spline `r(s) = (x(s), y(s))`, C2, so heading and curvature
//!    `kappa = (x' y'' - y' x'') / |r'|^3` are continuous;
//! 4. widths are corrected for the lateral shift that smoothing gave the centre line (the
//!    bounds are physical and stay where they were), smoothed lightly, and clamped so that
//!    `1 - kappa e_y > 0` holds everywhere inside the bounds;
//! 5. elevation gives the grade `theta(s) = atan(dz/ds)`; banking is smoothed;
//! 6. the centre line is checked for self-intersections: a transversal crossing far apart in
//!    `s` is a crossover (Suzuka's bridge) and is recorded; anything else is an error.
//!
//! Sign conventions: `s` grows in the driving direction (the order of the points), `e_y` is
//! positive to the left, curvature is positive in left-hand corners, bank is positive when
//! the left edge is lower.

mod check;
mod error;
mod frenet;
pub mod io;
pub mod spline;

use std::path::Path;

pub use error::TrackError;
pub use frenet::{Frenet, Projector};
pub use io::RawTrack;
use spline::{PeriodicCubic, PeriodicPSpline};

/// The built-in default circuit (the project's own design; see `data/tracks/README.md`).
pub const DEFAULT_TRACK_CSV: &str = include_str!("../../data/tracks/pitwall-ring.csv");
/// Name of the built-in default circuit.
pub const DEFAULT_TRACK_NAME: &str = "pitwall-ring";

/// Settings of track construction.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrackConfig {
    /// Smoothing length of the centre line (m); the cut-off wavelength is about 2π times this.
    /// `None`: chosen from the survey noise estimated from the points (see [`Track::survey`]).
    pub smoothing_length_m: Option<f64>,
    /// With automatic smoothing: the curvature noise (1/m, one standard deviation) that the
    /// smoothing aims to leave.
    pub target_curvature_noise_1_m: f64,
    /// Smoothing length of elevation (m): surveys of height are noisier than of position.
    pub elevation_smoothing_m: f64,
    /// Smoothing length of widths and bank (m).
    pub width_smoothing_m: f64,
    /// Spacing of the final arc-length spline (m).
    pub ds_m: f64,
    /// Shortest accepted circuit (m).
    pub min_length_m: f64,
    /// A crossing of the centre line with itself is a legitimate crossover (a bridge) only if
    /// the two branches are at least this far apart along the track (m)...
    pub crossover_min_separation_m: f64,
    /// ...and cross at at least this angle (rad).
    pub crossover_min_angle_rad: f64,
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            smoothing_length_m: None,
            target_curvature_noise_1_m: 5e-4,
            elevation_smoothing_m: 15.0,
            width_smoothing_m: 3.0,
            ds_m: 1.0,
            min_length_m: 200.0,
            crossover_min_separation_m: 200.0,
            crossover_min_angle_rad: 0.35,
        }
    }
}

/// A place where the centre line passes over (or under) itself.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Crossover {
    /// Arc length of the first branch (m).
    pub s1_m: f64,
    /// Arc length of the second branch (m).
    pub s2_m: f64,
    /// Crossing angle (rad).
    pub angle_rad: f64,
}

/// A closed circuit: centre line, widths, grade and bank as functions of arc length `s`.
#[derive(Debug, Clone)]
pub struct Track {
    name: String,
    x: PeriodicCubic,
    y: PeriodicCubic,
    kappa: PeriodicCubic,
    w_left: PeriodicCubic,
    w_right: PeriodicCubic,
    z: Option<PeriodicCubic>,
    grade: Option<PeriodicCubic>,
    bank: Option<PeriodicCubic>,
    /// Centre-line points at the knots, for searching.
    grid: Vec<[f64; 2]>,
    hash: frenet::SpatialHash,
    crossovers: Vec<Crossover>,
    warnings: Vec<String>,
    raw_points: usize,
    survey: Survey,
}

/// What construction learnt about the source points.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Survey {
    /// Median spacing of the source points (m).
    pub point_spacing_m: f64,
    /// Estimated lateral position noise of the source points (m, one standard deviation).
    pub noise_m: f64,
    /// Smoothing length used (m).
    pub smoothing_length_m: f64,
}

/// Smoothing length that leaves about `target` (1/m) of curvature noise from white lateral
/// noise `sigma` at spacing `h`.
///
/// For the second-difference P-spline the filter is `H(w) = 1 / (1 + (w l)^4)`, so the
/// curvature noise (second derivative) has variance
/// `sigma^2 h / pi * int_0^inf w^4 H(w)^2 dw = sigma^2 h / pi * (pi / (8 sqrt 2)) l^-5`,
/// i.e. `std = sigma * sqrt(0.0884 h) * l^-2.5`; solve for `l`, within 4..25 m (below 4 m the
/// spline starts to overshoot the points of tight chicanes; above 25 m hairpins are rounded off).
fn automatic_smoothing_m(sigma: f64, h: f64, target: f64) -> f64 {
    let l = (sigma * (0.0884 * h).sqrt() / target).powf(0.4);
    l.clamp(4.0, 25.0)
}

impl Track {
    /// Reads a TUM track CSV with default settings.
    pub fn from_csv(path: &Path) -> Result<Self, TrackError> {
        Self::from_csv_with(path, &TrackConfig::default())
    }

    /// Reads a TUM track CSV.
    pub fn from_csv_with(path: &Path, config: &TrackConfig) -> Result<Self, TrackError> {
        let raw = io::read_csv(path)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "track".into());
        Self::from_raw(&raw, &name, path, config)
    }

    /// The built-in default circuit.
    pub fn builtin_default() -> Self {
        let p = Path::new("<builtin pitwall-ring>");
        let raw = io::parse_csv(DEFAULT_TRACK_CSV, p).expect("built-in track parses");
        Self::from_raw(&raw, DEFAULT_TRACK_NAME, p, &TrackConfig::default())
            .expect("built-in track is valid")
    }

    /// Loads `path`, or the built-in default when `path` is `None`.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self, TrackError> {
        match path {
            Some(p) => Self::from_csv(p),
            None => Ok(Self::builtin_default()),
        }
    }

    /// Builds a track from raw points (`path` names the source in messages).
    pub fn from_raw(
        raw: &RawTrack,
        name: &str,
        path: &Path,
        config: &TrackConfig,
    ) -> Result<Self, TrackError> {
        let mut warnings = Vec::new();
        let raw = check::validate_raw(raw, path, config, &mut warnings)?;
        let n = raw.len();

        // 2. chord-length parameter and P-spline smoothing of the centre line.
        let mut u = Vec::with_capacity(n);
        let mut acc = 0.0;
        for i in 0..n {
            u.push(acc);
            let j = (i + 1) % n;
            acc += (raw.x_m[j] - raw.x_m[i]).hypot(raw.y_m[j] - raw.y_m[i]);
        }
        let period_u = acc;
        let mut steps: Vec<f64> = (0..n)
            .map(|i| {
                let j = (i + 1) % n;
                (raw.x_m[j] - raw.x_m[i]).hypot(raw.y_m[j] - raw.y_m[i])
            })
            .collect();
        steps.sort_by(f64::total_cmp);
        let median_step = steps[n / 2];
        // Knot spacing: about the point spacing (never finer than 1 m, never more than 6000
        // basis functions: the dense normal-equation solve is O(m^3)).
        let h_target = median_step.max(1.0);
        let m = ((period_u / h_target).round() as usize).clamp(8, 6000);
        let h = period_u / m as f64;
        let lam = |len: f64| (len / h).powi(4).max(1e-6);
        let noise_m = check::survey_noise_m(&raw);
        let smoothing_m = config.smoothing_length_m.unwrap_or_else(|| {
            automatic_smoothing_m(noise_m, median_step, config.target_curvature_noise_1_m)
        });
        let centre = PeriodicPSpline::fit(&u, &[&raw.x_m, &raw.y_m], period_u, m, lam(smoothing_m));

        // 3. arc length along the smoothed curve, by knot span.
        let speed = |uu: f64| {
            let (_, dx, _) = centre.eval_d2(0, uu);
            let (_, dy, _) = centre.eval_d2(1, uu);
            dx.hypot(dy)
        };
        let gl = |a: f64, b: f64| gauss_legendre_5(&speed, a, b);
        let mut span_s = Vec::with_capacity(m + 1);
        span_s.push(0.0);
        for j in 0..m {
            let a = j as f64 * h;
            span_s.push(span_s[j] + gl(a, a + h));
        }
        let length = span_s[m];
        let nk = ((length / config.ds_m).round() as usize).max(16);
        let ds = length / nk as f64;

        // Parameter u at each uniform arc length s_k (Newton on the span integral).
        let mut uk = Vec::with_capacity(nk);
        let mut j = 0usize;
        for k in 0..nk {
            let sk = k as f64 * ds;
            while j + 1 < m && span_s[j + 1] <= sk {
                j += 1;
            }
            let a = j as f64 * h;
            let mut uu = a + h * (sk - span_s[j]) / (span_s[j + 1] - span_s[j]);
            for _ in 0..8 {
                let f = span_s[j] + gl(a, uu) - sk;
                let step = f / speed(uu);
                uu -= step;
                if step.abs() < 1e-12 * h {
                    break;
                }
            }
            uk.push(uu);
        }

        let mut xs = Vec::with_capacity(nk);
        let mut ys = Vec::with_capacity(nk);
        let mut ks = Vec::with_capacity(nk);
        for &uu in &uk {
            let (x, dx, ddx) = centre.eval_d2(0, uu);
            let (y, dy, ddy) = centre.eval_d2(1, uu);
            xs.push(x);
            ys.push(y);
            ks.push((dx * ddy - dy * ddx) / (dx * dx + dy * dy).powf(1.5));
        }

        // 4. widths relative to the smoothed centre line.
        let mut wl = Vec::with_capacity(n);
        let mut wr = Vec::with_capacity(n);
        for (i, &ui) in u.iter().enumerate() {
            let (cx, dx, _) = centre.eval_d2(0, ui);
            let (cy, dy, _) = centre.eval_d2(1, ui);
            let norm = dx.hypot(dy);
            let (nx, ny) = (-dy / norm, dx / norm);
            let delta = (raw.x_m[i] - cx) * nx + (raw.y_m[i] - cy) * ny;
            wl.push(raw.w_left_m[i] + delta);
            wr.push(raw.w_right_m[i] - delta);
        }
        let widths =
            PeriodicPSpline::fit(&u, &[&wl, &wr], period_u, m, lam(config.width_smoothing_m));
        let mut wls = Vec::with_capacity(nk);
        let mut wrs = Vec::with_capacity(nk);
        let mut clamped = 0usize;
        for (k, &uu) in uk.iter().enumerate() {
            let mut l = widths.eval_d2(0, uu).0.max(0.5);
            let mut r = widths.eval_d2(1, uu).0.max(0.5);
            // Keep 1 - kappa e_y > 0.1 inside the bounds (the Frenet frame is singular at the
            // centre of curvature).
            let kap = ks[k];
            if kap > 0.0 && l > 0.9 / kap {
                l = 0.9 / kap;
                clamped += 1;
            }
            if kap < 0.0 && r > 0.9 / -kap {
                r = 0.9 / -kap;
                clamped += 1;
            }
            wls.push(l);
            wrs.push(r);
        }
        if clamped > 0 {
            warnings.push(format!(
                "{clamped} of {nk} points: a width exceeded 0.9x the radius of curvature and was clamped"
            ));
        }

        // 5. elevation -> grade; bank.
        let (z, grade) = match &raw.z_m {
            Some(zr) => {
                let zs =
                    PeriodicPSpline::fit(&u, &[zr], period_u, m, lam(config.elevation_smoothing_m));
                let mut zk = Vec::with_capacity(nk);
                let mut gk = Vec::with_capacity(nk);
                for &uu in &uk {
                    let (zv, dz, _) = zs.eval_d2(0, uu);
                    zk.push(zv);
                    gk.push((dz / speed(uu)).atan());
                }
                (
                    Some(PeriodicCubic::interpolate(&zk, ds)),
                    Some(PeriodicCubic::interpolate(&gk, ds)),
                )
            }
            None => (None, None),
        };
        let bank = raw.bank_rad.as_ref().map(|br| {
            let bs = PeriodicPSpline::fit(&u, &[br], period_u, m, lam(config.width_smoothing_m));
            let bk: Vec<f64> = uk.iter().map(|&uu| bs.eval_d2(0, uu).0).collect();
            PeriodicCubic::interpolate(&bk, ds)
        });

        let grid: Vec<[f64; 2]> = xs.iter().zip(&ys).map(|(&x, &y)| [x, y]).collect();
        let hash = frenet::SpatialHash::new(&grid);
        let mut track = Self {
            name: name.to_string(),
            x: PeriodicCubic::interpolate(&xs, ds),
            y: PeriodicCubic::interpolate(&ys, ds),
            kappa: PeriodicCubic::interpolate(&ks, ds),
            w_left: PeriodicCubic::interpolate(&wls, ds),
            w_right: PeriodicCubic::interpolate(&wrs, ds),
            z,
            grade,
            bank,
            grid,
            hash,
            crossovers: Vec::new(),
            warnings,
            raw_points: n,
            survey: Survey {
                point_spacing_m: median_step,
                noise_m,
                smoothing_length_m: smoothing_m,
            },
        };
        track.crossovers = check::find_crossovers(&track, path, config)?;
        for c in &track.crossovers {
            track.warnings.push(format!(
                "centre line crosses itself at s = {:.0} m / {:.0} m (angle {:.0} deg): treated as a crossover (bridge)",
                c.s1_m,
                c.s2_m,
                c.angle_rad.to_degrees()
            ));
        }
        Ok(track)
    }

    /// Name (file stem or the built-in name).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Length of the centre line (m).
    pub fn length_m(&self) -> f64 {
        self.x.period()
    }

    /// Spacing of the arc-length grid (m).
    pub fn ds_m(&self) -> f64 {
        self.x.spacing()
    }

    /// Number of points in the source file.
    pub fn raw_points(&self) -> usize {
        self.raw_points
    }

    /// Point spacing, estimated survey noise and the smoothing used.
    pub fn survey(&self) -> Survey {
        self.survey
    }

    /// Warnings raised while building (clamped widths, crossovers, dropped points).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Crossovers (bridges) of the centre line.
    pub fn crossovers(&self) -> &[Crossover] {
        &self.crossovers
    }

    /// Maps any `s` into `[0, L)`.
    pub fn wrap_s(&self, s: f64) -> f64 {
        let l = self.length_m();
        let w = s.rem_euclid(l);
        if w >= l { 0.0 } else { w }
    }

    /// Signed shortest distance along the track from `a` to `b` (m), in `[-L/2, L/2)`.
    pub fn ds_between(&self, a: f64, b: f64) -> f64 {
        let l = self.length_m();
        (b - a + 0.5 * l).rem_euclid(l) - 0.5 * l
    }

    /// Centre-line point at `s` (m).
    pub fn point(&self, s: f64) -> [f64; 2] {
        [self.x.eval(s), self.y.eval(s)]
    }

    /// Unit tangent at `s`.
    pub fn tangent(&self, s: f64) -> [f64; 2] {
        let (_, dx, _) = self.x.eval_d2(s);
        let (_, dy, _) = self.y.eval_d2(s);
        let n = dx.hypot(dy);
        [dx / n, dy / n]
    }

    /// Heading of the centre line at `s` (rad, counter-clockwise from +x, in (-pi, pi]).
    pub fn heading(&self, s: f64) -> f64 {
        let (_, dx, _) = self.x.eval_d2(s);
        let (_, dy, _) = self.y.eval_d2(s);
        dy.atan2(dx)
    }

    /// Curvature at `s` (1/m, positive in left-hand corners).
    pub fn curvature(&self, s: f64) -> f64 {
        self.kappa.eval(s)
    }

    /// Curvature at a dual number `s` (exact derivatives with respect to `s`).
    pub fn curvature_dual<T: num_dual::DualNum<f64>>(&self, s: T) -> T {
        self.kappa.eval_dual(s)
    }

    /// Distance from the centre line to the left bound at `s` (m).
    pub fn width_left(&self, s: f64) -> f64 {
        self.w_left.eval(s)
    }

    /// Distance from the centre line to the right bound at `s` (m).
    pub fn width_right(&self, s: f64) -> f64 {
        self.w_right.eval(s)
    }

    /// Road grade at `s` (rad, positive uphill); 0 when the file has no elevation.
    pub fn grade_rad(&self, s: f64) -> f64 {
        self.grade.as_ref().map_or(0.0, |g| g.eval(s))
    }

    /// Road grade at a dual number `s`.
    pub fn grade_dual<T: num_dual::DualNum<f64>>(&self, s: T) -> T {
        match &self.grade {
            Some(g) => g.eval_dual(s),
            None => T::from(0.0),
        }
    }

    /// Elevation at `s` (m); 0 when the file has none.
    pub fn elevation_m(&self, s: f64) -> f64 {
        self.z.as_ref().map_or(0.0, |z| z.eval(s))
    }

    /// Bank angle at `s` (rad, positive when the left edge is lower); 0 when the file has none.
    pub fn bank_rad(&self, s: f64) -> f64 {
        self.bank.as_ref().map_or(0.0, |b| b.eval(s))
    }

    /// Whether the source had elevation (`z_m`).
    pub fn has_elevation(&self) -> bool {
        self.grade.is_some()
    }

    /// Whether the source had banking (`bank_rad`).
    pub fn has_bank(&self) -> bool {
        self.bank.is_some()
    }

    /// The point at arc length `s` and lateral offset `e_y` (left positive).
    pub fn frenet_to_xy(&self, s: f64, e_y: f64) -> [f64; 2] {
        let p = self.point(s);
        let t = self.tangent(s);
        [p[0] - e_y * t[1], p[1] + e_y * t[0]]
    }

    /// Centre-line points at the arc-length knots (spacing [`Track::ds_m`]).
    pub fn grid_points(&self) -> &[[f64; 2]] {
        &self.grid
    }

    /// Left and right bounds sampled every `step_m` (for plots and edge checks).
    pub fn bounds(&self, step_m: f64) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let n = (self.length_m() / step_m).ceil() as usize;
        let ds = self.length_m() / n as f64;
        let left = (0..=n)
            .map(|k| self.frenet_to_xy(k as f64 * ds, self.width_left(k as f64 * ds)))
            .collect();
        let right = (0..=n)
            .map(|k| self.frenet_to_xy(k as f64 * ds, -self.width_right(k as f64 * ds)))
            .collect();
        (left, right)
    }
}

/// 5-point Gauss–Legendre quadrature of `f` over `[a, b]`.
fn gauss_legendre_5(f: &impl Fn(f64) -> f64, a: f64, b: f64) -> f64 {
    const X: [f64; 5] = [
        0.0,
        -0.538_469_310_105_683,
        0.538_469_310_105_683,
        -0.906_179_845_938_664,
        0.906_179_845_938_664,
    ];
    const W: [f64; 5] = [
        0.568_888_888_888_889,
        0.478_628_670_499_366,
        0.478_628_670_499_366,
        0.236_926_885_056_189,
        0.236_926_885_056_189,
    ];
    let (c, r) = (0.5 * (a + b), 0.5 * (b - a));
    X.iter().zip(&W).map(|(x, w)| w * f(c + r * x)).sum::<f64>() * r
}

#[cfg(test)]
mod tests;
