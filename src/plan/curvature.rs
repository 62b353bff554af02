//! The minimum-curvature path: a sequence of convex QPs (Clarabel) in the lateral offsets.
//!
//! The path point of stage `k` is `p_k = c_k + e_k n_k` (centre line plus offset along the
//! left normal). Its discrete curvature is the Menger curvature of three neighbours,
//!
//! ```text
//! kappa_k = 2 (p_k - p_{k-1}) x (p_{k+1} - p_k) / (|p_k - p_{k-1}| |p_{k+1} - p_k| |p_{k+1} - p_{k-1}|),
//! ```
//!
//! the curvature of the circle through them. Each step linearises `kappa(e)` around the current
//! offsets `e^0` (Jacobian from num-dual, three non-zeros per row) and solves
//!
//! ```text
//! min_d  1/2 sum_k (h^2 (kappa_k^0 + J_k d))^2 + 1/2 eps |d|^2   s.t.  lo_k <= e^0_k + d_k <= hi_k,
//! ```
//!
//! a Gauss–Newton step on the summed squared curvature (TUM's minimum-curvature QP linearises
//! around the reference line once and optionally re-linearises; this iterates until the step is
//! below a millimetre). The factor `h^2` makes the Hessian entries O(1); the tiny `eps` makes
//! the QP strictly convex on straights, where curvature does not change under a lateral shift.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::SVector;
use num_dual::{DualNum, DualSVec64, jacobian};

use super::PlanError;
use super::grid::Grid;

/// Menger curvature of three points (1/m); positive when turning left.
pub fn menger<T: DualNum<f64> + Copy>(a: [T; 2], b: [T; 2], c: [T; 2]) -> T {
    let (ux, uy) = (b[0] - a[0], b[1] - a[1]);
    let (vx, vy) = (c[0] - b[0], c[1] - b[1]);
    let (wx, wy) = (c[0] - a[0], c[1] - a[1]);
    let cross = ux * vy - uy * vx;
    let lu = (ux * ux + uy * uy).sqrt();
    let lv = (vx * vx + vy * vy).sqrt();
    let lw = (wx * wx + wy * wy).sqrt();
    cross * 2.0 / (lu * lv * lw)
}

/// A path on the grid: offsets and its geometry.
#[derive(Debug, Clone)]
pub struct Path {
    /// Lateral offset of each stage (m).
    pub e_y_m: Vec<f64>,
    /// Path curvature at each stage (1/m).
    pub kappa_1_m: Vec<f64>,
    /// Length of the segment from stage `k` to `k + 1` (m).
    pub seg_m: Vec<f64>,
    /// Path heading minus centre-line heading at each stage (rad).
    pub heading_error_rad: Vec<f64>,
    /// Gauss–Newton iterations used.
    pub iterations: usize,
    /// Largest offset change in the last iteration (m).
    pub last_step_m: f64,
}

/// Geometry of the path with offsets `e`.
pub fn path_geometry(grid: &Grid, e: &[f64]) -> Path {
    let n = grid.n();
    let p: Vec<[f64; 2]> = (0..n).map(|k| grid.point(k, e[k])).collect();
    let mut kappa = Vec::with_capacity(n);
    let mut seg = Vec::with_capacity(n);
    let mut dpsi = Vec::with_capacity(n);
    for k in 0..n {
        let (a, b, c) = (p[(k + n - 1) % n], p[k], p[(k + 1) % n]);
        kappa.push(menger(a, b, c));
        seg.push((c[0] - b[0]).hypot(c[1] - b[1]));
        let heading = (c[1] - a[1]).atan2(c[0] - a[0]);
        dpsi.push(super::grid::wrap_angle(heading - grid.heading_rad[k]));
    }
    Path {
        e_y_m: e.to_vec(),
        kappa_1_m: kappa,
        seg_m: seg,
        heading_error_rad: dpsi,
        iterations: 0,
        last_step_m: 0.0,
    }
}

/// Settings of the minimum-curvature QP.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CurvatureConfig {
    /// Most Gauss–Newton re-linearisations.
    pub max_iterations: usize,
    /// Stop when no offset changes by more than this (m).
    pub tol_step_m: f64,
}

impl Default for CurvatureConfig {
    fn default() -> Self {
        Self {
            max_iterations: 12,
            tol_step_m: 1e-3,
        }
    }
}

/// Minimises the summed squared path curvature within the grid's corridor.
pub fn min_curvature_path(grid: &Grid, config: &CurvatureConfig) -> Result<Path, PlanError> {
    let n = grid.n();
    let h2 = grid.h_m * grid.h_m;
    // Start on the middle of the corridor (the centre line when the car fits symmetrically).
    let mut e: Vec<f64> = (0..n)
        .map(|k| 0.0f64.clamp(grid.ey_lo_m[k], grid.ey_hi_m[k]))
        .collect();
    let mut iterations = 0;
    let mut last_step = f64::INFINITY;
    while iterations < config.max_iterations && last_step > config.tol_step_m {
        iterations += 1;
        // Linearise: kappa_k depends on e_{k-1}, e_k, e_{k+1}.
        let mut rows: Vec<([usize; 3], [f64; 3], f64)> = Vec::with_capacity(n);
        for k in 0..n {
            let idx = [(k + n - 1) % n, k, (k + 1) % n];
            let z = SVector::<f64, 3>::from([e[idx[0]], e[idx[1]], e[idx[2]]]);
            let (val, jac) = jacobian(
                |z: SVector<DualSVec64<3>, 3>| {
                    let pt = |j: usize, ej: DualSVec64<3>| {
                        let (c, nv) = (grid.centre[idx[j]], grid.normal[idx[j]]);
                        [ej * nv[0] + c[0], ej * nv[1] + c[1]]
                    };
                    SVector::<DualSVec64<3>, 1>::from([menger(
                        pt(0, z[0]),
                        pt(1, z[1]),
                        pt(2, z[2]),
                    )])
                },
                &z,
            );
            rows.push((
                idx,
                [jac[(0, 0)] * h2, jac[(0, 1)] * h2, jac[(0, 2)] * h2],
                val[0] * h2,
            ));
        }
        // P = J^T J + eps I (upper triangle), q = J^T kappa0.
        let eps = 1e-8;
        let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
        let mut q = vec![0.0; n];
        for (idx, jr, k0) in &rows {
            for a in 0..3 {
                q[idx[a]] += jr[a] * k0;
                for b in 0..3 {
                    let (r, c) = (idx[a], idx[b]);
                    if r <= c {
                        pi.push(r);
                        pj.push(c);
                        pv.push(jr[a] * jr[b]);
                    }
                }
            }
        }
        for k in 0..n {
            pi.push(k);
            pj.push(k);
            pv.push(eps);
        }
        let p = CscMatrix::new_from_triplets(n, n, pi, pj, pv);
        // d <= hi - e, -d <= e - lo.
        let (mut ai, mut aj, mut av) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::with_capacity(2 * n);
        for k in 0..n {
            ai.push(k);
            aj.push(k);
            av.push(1.0);
            b.push(grid.ey_hi_m[k] - e[k]);
        }
        for k in 0..n {
            ai.push(n + k);
            aj.push(k);
            av.push(-1.0);
            b.push(e[k] - grid.ey_lo_m[k]);
        }
        let a = CscMatrix::new_from_triplets(2 * n, n, ai, aj, av);
        let cones = [NonnegativeConeT(2 * n)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .build()
            .map_err(|e| PlanError::Qp(format!("{e:?}")))?;
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| PlanError::Qp(format!("{e:?}")))?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            s => {
                return Err(PlanError::Qp(format!(
                    "minimum-curvature QP on `{}` ended with {s:?}",
                    grid.track_name
                )));
            }
        }
        let d = &solver.solution.x;
        last_step = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for k in 0..n {
            // Interior-point solutions sit a hair inside or outside bounds: clamp exactly.
            e[k] = (e[k] + d[k]).clamp(grid.ey_lo_m[k], grid.ey_hi_m[k]);
        }
    }
    let mut path = path_geometry(grid, &e);
    path.iterations = iterations;
    path.last_step_m = last_step;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn menger_of_points_on_a_circle() {
        let r = 37.0;
        let pt = |a: f64| [r * a.cos(), r * a.sin()];
        let k: f64 = menger(pt(0.1), pt(0.25), pt(0.32));
        // 1e-12 relative: the circle through three points of a circle is that circle.
        assert!((k - 1.0 / r).abs() < 1e-12 / r, "{k}");
        let k: f64 = menger(pt(0.32), pt(0.25), pt(0.1));
        assert!((k + 1.0 / r).abs() < 1e-12 / r, "clockwise: {k}");
    }
}
