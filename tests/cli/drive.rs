//! `pitwall drive` end to end: one lap of the built-in circuit on the nominal plant, the
//! `--json` summary with the issue's keys, the log ingested again by `pitwall ingest`, and a
//! clear error for a plan of another track.

use std::path::Path;

use pitwall::artefact::Header;
use pitwall::plan::{PlanConfig, io as plan_io, plan_curvature};
use pitwall::track::Track;
use pitwall::vehicle::VehicleParams;

use crate::common::*;

/// A curvature-optimal plan of the built-in circuit at 60 % of the grip, written with the
/// library.
fn write_plan(path: &Path) {
    let track = Track::builtin_default();
    let vehicle = VehicleParams::builtin_default();
    let plan = plan_curvature(
        &track,
        &vehicle,
        &PlanConfig {
            friction_circle: Some(0.6),
            ..PlanConfig::default()
        },
    )
    .unwrap();
    plan_io::write(path, &plan, &Header::new("pitwall.plan", 1)).unwrap();
}

#[test]
fn drives_a_lap_reports_the_issue_keys_and_the_log_ingests_again() {
    let dir = tempfile::tempdir().unwrap();
    write_plan(&dir.path().join("plan.parquet"));
    let r = run_in(
        dir.path(),
        &[
            "drive",
            "--plan",
            "plan.parquet",
            "--effects",
            "none",
            "--laps",
            "1",
            "--seed",
            "3",
            "--out",
            "lap.mcap",
            "--json",
        ],
    );
    assert_eq!(r.code, 0, "stderr:\n{}", r.stderr);
    let j = json_any(&r);
    let lap = j["lap_times_s"][0].as_f64().unwrap();
    // The plan at 60 % grip laps in about 105 s; the MPC follows it in time.
    assert!((95.0..115.0).contains(&lap), "{lap}");
    for key in ["e_y_m", "e_vx_mps", "e_psi_rad"] {
        for stat in ["mean", "std"] {
            let v = j["tracking"][key][stat].as_f64().unwrap();
            assert!(v.is_finite() && v >= 0.0, "tracking.{key}.{stat} = {v}");
        }
    }
    // Nominal plant on a slow plan: centimetre tracking on average (a sloppy controller or a
    // broken error statistic gives decimetres).
    assert!(j["tracking"]["e_y_m"]["mean"].as_f64().unwrap() < 0.1);
    for key in ["median_ms", "p99_ms", "max_ms"] {
        assert!(j["qp"][key].as_f64().unwrap() > 0.0, "qp.{key}");
    }
    assert!(j["qp"]["slack_active_steps"].is_u64());
    assert!(j["qp"]["failures"].is_u64());
    assert!(j["control_step_ms"]["median"].as_f64().unwrap() > 0.0);
    assert_eq!(j["stop"]["reason"], "completed");

    let ing = run_in(
        dir.path(),
        &["ingest", "lap.mcap", "--out", "laps.parquet", "--json"],
    );
    assert_eq!(ing.code, 0, "ingest stderr:\n{}", ing.stderr);
    let ij = json_any(&ing);
    // The drive's lap is complete in the lap table too (the log runs past the line), with
    // the same time to within the 20 Hz resampling and the line interpolation.
    assert_eq!(ij["laps"], 1, "{ij}");
    let back = ij["lap_times_s"][0].as_f64().unwrap();
    assert!((back - lap).abs() < 0.1, "{back} vs {lap}");
    assert!(dir.path().join("laps.parquet").is_file());
}

#[test]
fn a_plan_of_another_track_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    write_plan(&dir.path().join("plan.parquet"));
    let track = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/putnam_park.csv");
    let r = run_in(
        dir.path(),
        &[
            "drive",
            "--plan",
            "plan.parquet",
            "--track",
            track.to_str().unwrap(),
            "--out",
            "lap.mcap",
        ],
    );
    assert_eq!(r.code, 2, "stderr:\n{}", r.stderr);
    assert!(r.stderr.contains("--track"), "{}", r.stderr);
    assert!(!dir.path().join("lap.mcap").exists(), "no output on error");
    // An output the log writer cannot write is refused before driving, named once.
    let r = run_in(
        dir.path(),
        &["drive", "--plan", "plan.parquet", "--out", "lap.txt"],
    );
    assert_ne!(r.code, 0, "stderr:\n{}", r.stderr);
    assert_eq!(r.stderr.matches("lap.txt").count(), 1, "{}", r.stderr);
    assert!(r.stderr.contains(".mcap, .csv or .parquet"), "{}", r.stderr);
    assert!(
        !r.stderr.contains("tracking"),
        "it drove first:\n{}",
        r.stderr
    );
}
