//! `pitwall plan` end to end: the real binary on a small circle track in a temp dir.

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common::{pitwall, show};

/// A counter-clockwise circle of radius `r`, `w` m each side, in the TUM CSV layout.
fn write_circle(dir: &Path, name: &str, r: f64, w: f64) -> PathBuf {
    let mut s = String::from("# x_m,y_m,w_tr_right_m,w_tr_left_m\n");
    let n = 300;
    for i in 0..n {
        let a = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
        s.push_str(&format!("{:.6},{:.6},{w},{w}\n", r * a.cos(), r * a.sin()));
    }
    let p = dir.join(name);
    std::fs::write(&p, s).unwrap();
    p
}

fn json(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("not JSON ({e}):\n{}", show(o)))
}

#[test]
fn curvature_then_time_then_single_warm_step() {
    let dir = tempfile::tempdir().unwrap();
    let track = write_circle(dir.path(), "circle.csv", 50.0, 5.0);
    let t = track.to_str().unwrap();
    let curv = dir.path().join("curv.parquet");
    let o = pitwall(&[
        "plan",
        "--track",
        t,
        "--mode",
        "curvature",
        "--out",
        curv.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", show(&o));
    let jc = json(&o);
    for key in [
        "lap_time_s",
        "solve_seconds",
        "converged",
        "max_constraint_violation",
    ] {
        assert!(jc.get(key).is_some(), "missing `{key}`: {jc}");
    }
    assert!(curv.exists());

    let time = dir.path().join("time.parquet");
    let o = pitwall(&[
        "plan",
        "--track",
        t,
        "--mode",
        "time",
        "--out",
        time.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", show(&o));
    let jt = json(&o);
    assert_eq!(jt["converged"], true, "{jt}");
    assert_eq!(jt["status"], "converged", "{jt}");
    let (lt, lc) = (
        jt["lap_time_s"].as_f64().unwrap(),
        jc["lap_time_s"].as_f64().unwrap(),
    );
    assert!(
        lt < lc,
        "time-optimal {lt} s slower than curvature-optimal {lc} s"
    );
    // Converged means the dynamics hold to the SQP's feasibility tolerance (1e-6, scaled).
    assert!(
        jt["max_constraint_violation"].as_f64().unwrap() <= 1e-6,
        "{jt}"
    );

    // The plan file is readable and self-describing.
    let plan = pitwall::plan::Plan::load(&time).unwrap();
    assert_eq!(plan.summary.lap_time_s, lt);
    let (header, _) = pitwall::plan::io::read(&time).unwrap();
    assert_eq!(header.schema, "pitwall.plan");
    assert!(
        header
            .inputs
            .iter()
            .any(|i| i.path == t && !i.sha256.is_empty())
    );

    // One warm step from the converged plan: still converged or a flagged step limit.
    let warm = dir.path().join("warm.parquet");
    let o = pitwall(&[
        "plan",
        "--track",
        t,
        "--warm",
        time.to_str().unwrap(),
        "--steps",
        "1",
        "--out",
        warm.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", show(&o));
    let jw = json(&o);
    assert!(jw["iterations"].as_u64().unwrap() <= 1, "{jw}");
    let lw = jw["lap_time_s"].as_f64().unwrap();
    // 1e-6 relative: a converged start moves by at most the solver's tolerance.
    assert!(
        (lw - lt).abs() < 1e-6 * lt,
        "warm step moved the lap time: {lw} vs {lt}"
    );
}

#[test]
fn bad_inputs_fail_with_a_message_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let track = write_circle(dir.path(), "circle.csv", 50.0, 1.0);
    let t = track.to_str().unwrap();
    let out = dir.path().join("never.parquet");
    let o_str = out.to_str().unwrap();

    // The car (1.98 m + 2 x 0.2 m = 2.38 m) does not fit on a 2.0 m track.
    let o = pitwall(&["plan", "--track", t, "--mode", "curvature", "--out", o_str]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("too narrow") && err.contains("--margin-m"),
        "{err}"
    );

    let o = pitwall(&["plan", "--track", "/nonexistent/track.csv", "--out", o_str]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/track.csv"));

    let wide = write_circle(dir.path(), "wide.csv", 50.0, 5.0);
    let w = wide.to_str().unwrap();
    let o = pitwall(&[
        "plan",
        "--track",
        w,
        "--mode",
        "curvature",
        "--gp",
        "x.gp",
        "--out",
        o_str,
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--mode time"));

    let o = pitwall(&["plan", "--track", w, "--ds", "100", "--out", o_str]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("ds"),
        "{}",
        show(&o)
    );

    // A warm start from another track is refused.
    let small = write_circle(dir.path(), "small.csv", 40.0, 5.0);
    let plan_small = dir.path().join("small.parquet");
    let o = pitwall(&[
        "plan",
        "--track",
        small.to_str().unwrap(),
        "--mode",
        "curvature",
        "--out",
        plan_small.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", show(&o));
    let o = pitwall(&[
        "plan",
        "--track",
        w,
        "--warm",
        plan_small.to_str().unwrap(),
        "--out",
        o_str,
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("same track"),
        "{}",
        show(&o)
    );

    // A warm start that is not a plan file.
    let o = pitwall(&["plan", "--track", w, "--warm", t, "--out", o_str]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(!out.exists(), "a failed run left {out:?}");
}

#[test]
fn iteration_limit_is_flagged_and_the_best_point_written() {
    let dir = tempfile::tempdir().unwrap();
    let track = write_circle(dir.path(), "circle.csv", 50.0, 5.0);
    let out = dir.path().join("short.parquet");
    let o = pitwall(&[
        "plan",
        "--track",
        track.to_str().unwrap(),
        "--max-iter",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    // Ran, but the solve did not converge: exit 1, the file written and flagged.
    assert_eq!(o.status.code(), Some(1), "{}", show(&o));
    let j = json(&o);
    assert_eq!(j["converged"], false);
    assert_eq!(j["status"], "max_iterations");
    let plan = pitwall::plan::Plan::load(&out).unwrap();
    assert!(!plan.summary.converged);
    assert!(plan.vx_m_s.iter().all(|v| v.is_finite() && *v > 0.0));
    assert!(String::from_utf8_lossy(&o.stderr).contains("did not converge"));
}

/// `--mode curvature --drivable`: the same line re-timed under the model, reported with the
/// quasi-steady lap time beside it and the pin; with `--mode time` it is a clear error.
#[test]
fn drivable_curvature_plan_reports_both_lap_times() {
    let dir = tempfile::tempdir().unwrap();
    let track = write_circle(dir.path(), "ring.csv", 60.0, 5.0);
    let out = dir.path().join("drivable.parquet");
    let o = pitwall(&[
        "plan",
        "--track",
        track.to_str().unwrap(),
        "--mode",
        "curvature",
        "--drivable",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", show(&o));
    let j = json(&o);
    assert_eq!(j["mode"], "curvature", "{j}");
    assert_eq!(j["pinned_path_m"], 0.01, "{j}");
    assert_eq!(j["converged"], true, "{j}");
    let lap = j["lap_time_s"].as_f64().unwrap();
    let quasi = j["start_lap_time_s"].as_f64().unwrap();
    // On a circle the steady state is the whole lap: no transients, so the re-timed lap is
    // the quasi-steady one up to the solver's tolerances (0.1 %).
    assert!((lap - quasi).abs() < 1e-3 * quasi, "{lap} vs {quasi}");
    assert!(out.exists());

    let bad = dir.path().join("bad.parquet");
    let o = pitwall(&[
        "plan",
        "--track",
        track.to_str().unwrap(),
        "--mode",
        "time",
        "--drivable",
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--mode curvature"),
        "{}",
        show(&o)
    );
    assert!(!bad.exists());
}
