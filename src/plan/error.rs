//! Errors of planning: bad settings, tracks the car does not fit on, unreadable plan files.
//!
//! A solve that does not converge is not an error: it is a [`super::SolveStatus`] in the plan.

use std::path::PathBuf;

/// What can go wrong while planning or reading a plan.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// A setting is out of range.
    #[error("plan setting `{field}` = {value}: must be {need}")]
    BadConfig {
        /// Setting name (the CLI flag without dashes).
        field: &'static str,
        /// The value.
        value: f64,
        /// What is allowed.
        need: String,
    },
    /// The car plus margin does not fit between the track bounds somewhere.
    #[error(
        "track `{track}` is too narrow at s = {s_m:.1} m: {width_m:.2} m wide, but the car needs \
         {needed_m:.2} m (chassis width {chassis_m:.2} m + 2 x margin {margin_m:.2} m): lower \
         `--margin-m` or check the track widths"
    )]
    TrackTooNarrow {
        /// Track name.
        track: String,
        /// Where (m).
        s_m: f64,
        /// Track width there (m).
        width_m: f64,
        /// Width the car needs (m).
        needed_m: f64,
        /// Chassis width of the vehicle file (m).
        chassis_m: f64,
        /// Safety margin per side (m).
        margin_m: f64,
    },
    /// The track is too short for the grid.
    #[error(
        "track `{track}` is {length_m:.1} m long: with ds = {ds_m} m that is {stages} stages; need at least {min}: lower `--ds`"
    )]
    TooFewStages {
        /// Track name.
        track: String,
        /// Length (m).
        length_m: f64,
        /// Grid spacing (m).
        ds_m: f64,
        /// Stages it gives.
        stages: usize,
        /// Minimum.
        min: usize,
    },
    /// The vehicle cannot drive even the slowest allowed speed through a corner.
    #[error(
        "vehicle cannot corner at s = {s_m:.1} m (path curvature {kappa_1_m:.4} 1/m) even at \
         vx_min = {vx_min_m_s} m/s: check `limits.steer_max_rad` and the tyre data, or the track"
    )]
    NoSteadyState {
        /// Where (m).
        s_m: f64,
        /// Path curvature there (1/m).
        kappa_1_m: f64,
        /// The lowest speed tried (m/s).
        vx_min_m_s: f64,
    },
    /// The warm-start plan does not belong to this track.
    #[error(
        "{path}: warm-start plan is for a track {plan_length_m:.1} m long, this track is \
         {track_length_m:.1} m: pass a plan made on the same track"
    )]
    WarmTrackMismatch {
        /// The plan file.
        path: PathBuf,
        /// Length recorded in the plan (m).
        plan_length_m: f64,
        /// Length of the track given (m).
        track_length_m: f64,
    },
    /// The warm-start plan has this track's length but lies elsewhere (another layout).
    #[error(
        "{path}: warm-start plan does not lie on this track: at s = {at_s_m:.0} m its point \
         is {gap_m:.1} m from where its e_y puts it here (a plan made on the reversed track, or \
         on another layout of the same length?): pass a plan made on the same track"
    )]
    WarmOtherLayout {
        /// The plan's track name.
        path: PathBuf,
        /// Largest distance (m).
        gap_m: f64,
        /// Where (m).
        at_s_m: f64,
    },
    /// A compensation model cannot be evaluated on plan quantities.
    #[error("{source_name}: compensation feature `{feature}` is not a plan quantity: {fix}")]
    Compensation {
        /// The model file or name.
        source_name: String,
        /// The feature.
        feature: String,
        /// What to do.
        fix: String,
    },
    /// A compensation model file cannot be used.
    #[error("{path}: cannot use as a planning compensation: {message}")]
    CompensationModel {
        /// The model file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// The QP solver failed outright (not a status: setup or numerical breakdown).
    #[error("QP solver (Clarabel) failed: {0}")]
    Qp(String),
    /// A plan file is missing a column or has bad values.
    #[error("{path}: {message}")]
    BadPlanFile {
        /// The file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// Reading or writing an artefact failed.
    #[error(transparent)]
    Artefact(#[from] crate::artefact::ArtefactError),
}
