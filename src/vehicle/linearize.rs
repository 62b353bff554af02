//! Euler discretisation `x_{k+1} = x_k + f(x_k, u_k) dt` and its linearisation
//! `x_{k+1} ~ A x_k + B u_k + D` around a nominal point, with `A`, `B` from num-dual (exact
//! forward-mode derivatives, not finite differences).

use nalgebra::{SMatrix, SVector};
use num_dual::{DualSVec64, jacobian};

use super::model::{Model, Road};

/// The linearised, discretised model at one nominal point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearization {
    /// `d x_{k+1} / d x_k` (1).
    pub a: SMatrix<f64, 6, 6>,
    /// `d x_{k+1} / d u_k`.
    pub b: SMatrix<f64, 6, 2>,
    /// Offset: `F(x_bar, u_bar) - A x_bar - B u_bar`.
    pub d: SVector<f64, 6>,
    /// The nonlinear step at the nominal point `F(x_bar, u_bar)`.
    pub x_next: SVector<f64, 6>,
}

impl Model {
    /// One explicit Euler step.
    pub fn step_euler<R: Road>(&self, road: &R, x: &[f64; 6], u: &[f64; 2], dt_s: f64) -> [f64; 6] {
        let f = self.f(road, x, u);
        std::array::from_fn(|i| x[i] + f[i] * dt_s)
    }

    /// Linearises the Euler step around `(x_bar, u_bar)`.
    pub fn linearize_euler<R: Road>(
        &self,
        road: &R,
        x_bar: &[f64; 6],
        u_bar: &[f64; 2],
        dt_s: f64,
    ) -> Linearization {
        let z = SVector::<f64, 8>::from_fn(|i, _| if i < 6 { x_bar[i] } else { u_bar[i - 6] });
        let p = self.params.lift::<DualSVec64<8>>();
        let (fx, jac) = jacobian(
            |z: SVector<DualSVec64<8>, 8>| {
                let x: [DualSVec64<8>; 6] = std::array::from_fn(|i| z[i]);
                let u = [z[6], z[7]];
                let f = self.derivatives(&p, road, &x, &u);
                SVector::<DualSVec64<8>, 6>::from_fn(|i, _| x[i] + f[i] * dt_s)
            },
            &z,
        );
        let a: SMatrix<f64, 6, 6> = jac.fixed_view::<6, 6>(0, 0).into_owned();
        let b: SMatrix<f64, 6, 2> = jac.fixed_view::<6, 2>(0, 6).into_owned();
        let xb = SVector::<f64, 6>::from_column_slice(x_bar);
        let ub = SVector::<f64, 2>::from_column_slice(u_bar);
        Linearization {
            a,
            b,
            d: fx - a * xb - b * ub,
            x_next: fx,
        }
    }

    /// Jacobians of the continuous-time `f` with respect to `x` and `u` at `(x, u)`.
    pub fn jacobian_continuous<R: Road>(
        &self,
        road: &R,
        x: &[f64; 6],
        u: &[f64; 2],
    ) -> (SMatrix<f64, 6, 6>, SMatrix<f64, 6, 2>) {
        let lin = self.linearize_euler(road, x, u, 1.0);
        (lin.a - SMatrix::<f64, 6, 6>::identity(), lin.b)
    }
}
