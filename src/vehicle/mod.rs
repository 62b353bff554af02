//! The paper's nominal single-track model (Section III-B), its parameter file, Euler
//! discretisation and linearisation.
//!
//! Input: a vehicle parameter file (`data/vehicles/audi-tt-cup.toml`, schema `pitwall.vehicle`)
//! and a road (the track). Output: `f(x, u)`, the Euler step, and `A, B, D` of
//! `x_{k+1} ~ A x_k + B u_k + D` from num-dual. See [`model`] for the equations and the
//! optional augmentations (`[effects.*]` tables) that `pitwall diagnose` adds.

mod error;
mod linearize;
pub mod model;
mod params;
pub mod signals;

pub use error::VehicleError;
pub use linearize::Linearization;
pub use model::{
    ConstantRoad, Model, ModelOutput, ModelParams, Road, RowSignals, STATE_NAMES, TireParams, idx,
};
pub use params::*;

#[cfg(test)]
mod tests;
