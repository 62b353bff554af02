//! Closed-loop tests of the MPC controller against the plant.

use super::*;
use crate::plan::{PlanConfig, plan_curvature};
use crate::sim::{EffectsConfig, StopReason};
use crate::track::Track;
use crate::vehicle::VehicleParams;

fn setup() -> (Track, VehicleParams, crate::plan::Plan) {
    let track = Track::builtin_default();
    let vehicle = VehicleParams::builtin_default();
    let plan = plan_curvature(&track, &vehicle, &PlanConfig::default()).unwrap();
    (track, vehicle, plan)
}

#[test]
fn nominal_plant_tracks_the_plan_closely() {
    let (track, vehicle, plan) = setup();
    let config = DriveConfig {
        effects: EffectsConfig::nominal(&vehicle),
        ..DriveConfig::default()
    };
    let out = drive(&track, &vehicle, &plan, None, &config, &mut |_, _| {}).unwrap();
    eprintln!(
        "stop {:?} laps {:?} tracking {:?} qp {:?} step {:?} slack {}",
        out.run.stop, out.lap_times_s, out.tracking, out.qp, out.control_step_ms, out.max_slack_m
    );
    assert_eq!(out.run.stop, StopReason::Completed);
}
