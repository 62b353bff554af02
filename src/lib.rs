//! pitwall: recorded racing laps in, identified vehicle models, GP error compensation,
//! time-optimal plans and MPC tracking out.
//!
//! Built from Su et al., "Double-Iterative Gaussian Process Regression for Modeling Error
//! Compensation in Autonomous Racing". Data flows one way, and every stage reads and writes
//! files a user can open:
//!
//! ```text
//!  track CSV ─┐
//!             ├─ sim (high-fidelity plant) ──► logs (MCAP / CSV / Parquet)
//!  vehicle ───┘                                   │
//!                                       log (ingest) ▼
//!                                        lap table (Parquet)
//!                                                 │
//!                              residual ──► residual table ──► features (selection)
//!                                 │                │
//!                              sysid ◄─────────────┤
//!                           (vehicle.toml)         ▼
//!                                 │             gp (fitted .gp models)
//!                                 ▼                │
//!                 plan (curvature / time-optimal) ◄┤
//!                                 │                │
//!                                 ▼                ▼
//!                          mpc (drive the plant) ──► new logs
//!                                 │
//!               experiment (iterative double GPR), diagnose (missing effects), report
//! ```
//!
//! Units: SI throughout, angles in radians; names carry units (`lap_time_s`, `mass_kg`).
#![warn(missing_docs)]
// Numeric code indexes several arrays with one loop counter; iterator chains would hide that.
#![allow(clippy::needless_range_loop)]
// `!(x > 0.0)` is the deliberate idiom that also rejects NaN when validating inputs.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod artefact;
pub mod diagnose;
pub mod experiment;
pub mod features;
pub mod gp;
pub mod log;
pub mod mpc;
pub mod plan;
pub mod report;
pub mod residual;
pub mod sim;
pub mod sysid;
pub mod track;
pub mod vehicle;
