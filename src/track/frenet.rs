//! Frenet projection: `(x, y) -> (s, e_y)` and heading error.
//!
//! The foot point `s*` of `p` minimises `|p - r(s)|`, i.e. solves
//! `g(s) = (r(s) - p) . r'(s) = 0`; Newton's method on `g` (with `g' = |r'|^2 + (r - p) . r''`)
//! from the nearest knot converges to round-off in a few steps. The knot is found in a spatial
//! hash (global search) or, for a moving car, only within a window around its last `s`
//! ([`Projector`]): on a figure-eight (Suzuka) the nearest point of the centre line is on the
//! wrong branch at the bridge, and on tracks whose straights run side by side a noisy position
//! can be nearer the other straight than its own.

use std::collections::HashMap;

use super::Track;

/// A position in the track's Frenet frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frenet {
    /// Arc length of the foot point (m, in `[0, L)`).
    pub s: f64,
    /// Signed lateral offset (m, positive to the left).
    pub e_y: f64,
    /// Heading of the centre line at `s` (rad).
    pub psi_track: f64,
}

impl Frenet {
    /// Heading error `psi - psi_track`, wrapped to `(-pi, pi]`.
    pub fn e_psi(&self, psi: f64) -> f64 {
        wrap_angle(psi - self.psi_track)
    }
}

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let w = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + two_pi
    } else {
        w
    }
}

/// Uniform grid of cells holding the indices of the knots inside them.
#[derive(Debug, Clone)]
pub(super) struct SpatialHash {
    cell_m: f64,
    cells: HashMap<(i64, i64), Vec<u32>>,
}

impl SpatialHash {
    pub(super) fn new(points: &[[f64; 2]]) -> Self {
        let cell_m = 10.0;
        let mut cells: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            cells
                .entry(Self::key(cell_m, *p))
                .or_default()
                .push(i as u32);
        }
        Self { cell_m, cells }
    }

    fn key(cell_m: f64, p: [f64; 2]) -> (i64, i64) {
        (
            (p[0] / cell_m).floor() as i64,
            (p[1] / cell_m).floor() as i64,
        )
    }

    /// Indices of knots within (at least) `radius_m` of `p`.
    pub(super) fn near(&self, p: [f64; 2], radius_m: f64) -> impl Iterator<Item = u32> + '_ {
        let r = (radius_m / self.cell_m).ceil() as i64;
        let (cx, cy) = Self::key(self.cell_m, p);
        (cx - r..=cx + r)
            .flat_map(move |i| (cy - r..=cy + r).map(move |j| (i, j)))
            .filter_map(move |k| self.cells.get(&k))
            .flatten()
            .copied()
    }
}

impl Track {
    /// Newton refinement of the foot point from the knot `k0`.
    fn refine(&self, p: [f64; 2], s0: f64) -> Frenet {
        let ds = self.ds_m();
        let mut s = s0;
        for _ in 0..30 {
            let (x, dx, ddx) = self.x.eval_d2(s);
            let (y, dy, ddy) = self.y.eval_d2(s);
            let (rx, ry) = (x - p[0], y - p[1]);
            let g = rx * dx + ry * dy;
            let gp = dx * dx + dy * dy + rx * ddx + ry * ddy;
            // Beyond the centre of curvature g' <= 0 and Newton would run away: take a
            // bounded gradient-like step instead.
            let step = if gp > 1e-9 {
                g / gp
            } else {
                g.signum() * 0.5 * ds
            };
            let step = step.clamp(-2.0 * ds, 2.0 * ds);
            s -= step;
            if step.abs() < 1e-13 * self.length_m().max(1.0) {
                break;
            }
        }
        let s = self.wrap_s(s);
        let [px, py] = self.point(s);
        let t = self.tangent(s);
        let e_y = -(p[0] - px) * t[1] + (p[1] - py) * t[0];
        Frenet {
            s,
            e_y,
            psi_track: t[1].atan2(t[0]),
        }
    }

    fn nearest_knot<I: Iterator<Item = usize>>(&self, p: [f64; 2], it: I) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        for k in it {
            let q = self.grid[k];
            let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2);
            if best.is_none_or(|(_, b)| d2 < b) {
                best = Some((k, d2));
            }
        }
        best
    }

    /// Projects `(x, y)` onto the nearest point of the centre line (global search).
    pub fn project(&self, x: f64, y: f64) -> Frenet {
        let p = [x, y];
        let mut radius = 30.0;
        let mut best = None;
        while best.is_none() && radius < 2000.0 {
            best = self.nearest_knot(p, self.hash.near(p, radius).map(|k| k as usize));
            radius *= 4.0;
        }
        let (k, _) = best
            .or_else(|| self.nearest_knot(p, 0..self.grid.len()))
            .expect("track has knots");
        self.refine(p, k as f64 * self.ds_m())
    }

    /// Projects `(x, y)` searching only within `window_m` of `s_guess` along the track.
    pub fn project_near(&self, x: f64, y: f64, s_guess: f64, window_m: f64) -> Frenet {
        let n = self.grid.len() as isize;
        let ds = self.ds_m();
        let k0 = (self.wrap_s(s_guess) / ds).round() as isize;
        let w = (window_m / ds).ceil() as isize;
        let it = (k0 - w..=k0 + w).map(|k| k.rem_euclid(n) as usize);
        let (k, _) = self.nearest_knot([x, y], it).expect("window is not empty");
        self.refine([x, y], k as f64 * ds)
    }

    /// A projector that follows a car's progress along the track.
    pub fn projector(&self) -> Projector<'_> {
        Projector {
            track: self,
            last_s: None,
            window_ahead_m: 60.0,
            window_behind_m: 20.0,
            jumps: 0,
        }
    }
}

/// Projects a sequence of positions of one car, following its progress: each position is
/// searched near the previous foot point, so crossovers and nearby straights cannot capture
/// it. It falls back to a global search (and counts a jump) when the car is far from the
/// window, e.g. after a gap in the log.
#[derive(Debug, Clone)]
pub struct Projector<'a> {
    track: &'a Track,
    last_s: Option<f64>,
    /// How far ahead of the last foot point to search (m).
    pub window_ahead_m: f64,
    /// How far behind (m).
    pub window_behind_m: f64,
    /// Number of global re-acquisitions so far.
    pub jumps: usize,
}

impl Projector<'_> {
    /// Projects the next position.
    pub fn project(&mut self, x: f64, y: f64) -> Frenet {
        let t = self.track;
        let f = match self.last_s {
            None => t.project(x, y),
            Some(s0) => {
                let ds = t.ds_m();
                let n = t.grid.len() as isize;
                let k0 = (t.wrap_s(s0) / ds).round() as isize;
                let a = (self.window_behind_m / ds).ceil() as isize;
                let b = (self.window_ahead_m / ds).ceil() as isize;
                let it = (k0 - a..=k0 + b).map(|k| k.rem_euclid(n) as usize);
                let (k, d2) = t.nearest_knot([x, y], it).expect("window is not empty");
                let half_width = t
                    .width_left(k as f64 * ds)
                    .max(t.width_right(k as f64 * ds));
                // Far outside the track near the window: re-acquire globally.
                if d2.sqrt() > 3.0 * half_width + 20.0 {
                    self.jumps += 1;
                    t.project(x, y)
                } else {
                    t.refine([x, y], k as f64 * ds)
                }
            }
        };
        self.last_s = Some(f.s);
        f
    }

    /// Forgets the last position (the next call searches globally).
    pub fn reset(&mut self) {
        self.last_s = None;
    }

    /// Starts the search near `s` (m).
    pub fn seed(&mut self, s: f64) {
        self.last_s = Some(s);
    }
}
