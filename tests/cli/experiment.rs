//! `pitwall experiment` end to end: the real binary on a small oval in a temp dir (one
//! iteration of Non-GPR and Double-GPR), the JSON summary, the files, resume and bad input.

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common::{pitwall, show};

fn json(o: &Output) -> serde_json::Value {
    assert_eq!(o.status.code(), Some(0), "{}", show(o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("not JSON ({e}):\n{}", show(o)))
}

/// A counter-clockwise oval: 150 m straights, R = 80 m ends, 7 m each side (TUM layout).
fn write_oval(dir: &Path) -> PathBuf {
    use std::f64::consts::{FRAC_PI_2, PI};
    let (r, l, w, ds) = (80.0f64, 150.0f64, 7.0, 2.0);
    let (n, m) = ((l / ds) as usize, (PI * r / ds) as usize);
    let mut s = String::from("# x_m,y_m,w_tr_right_m,w_tr_left_m\n");
    let mut put = |x: f64, y: f64| s.push_str(&format!("{x:.6},{y:.6},{w},{w}\n"));
    for i in 0..n {
        put(i as f64 * ds, -r);
    }
    for i in 0..m {
        let a = -FRAC_PI_2 + PI * i as f64 / m as f64;
        put(l + r * a.cos(), r * a.sin());
    }
    for i in 0..n {
        put(l - i as f64 * ds, r);
    }
    for i in 0..m {
        let a = FRAC_PI_2 + PI * i as f64 / m as f64;
        put(r * a.cos(), r * a.sin());
    }
    let p = dir.join("oval.csv");
    std::fs::write(&p, s).unwrap();
    p
}

#[test]
fn quick_experiment_writes_table2_figures_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let track = write_oval(dir.path());
    let out = dir.path().join("exp");
    let args = [
        "experiment",
        "--track",
        track.to_str().unwrap(),
        "--preset",
        "quick",
        "--iterations",
        "1",
        "--max-hyper",
        "300",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ];
    let j = json(&pitwall(&args));
    // quick: Non-GPR and Double-GPR, 1 trial: iteration 0 + 2 methods x 1 iteration.
    assert_eq!(j["iterations_run"], 3, "{j:#}");
    let rows = j["table2"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["method"].as_str().unwrap()).collect();
    assert_eq!(names, ["Non-GPR", "Double-GPR"]);
    for key in ["plan_s", "drive_s", "gp_fit_s", "total_s"] {
        assert!(j["seconds"][key].as_f64().unwrap() >= 0.0, "{key}: {j:#}");
    }
    assert!(!j["findings"].as_array().unwrap().is_empty());
    for f in [
        "table2.md",
        "table2.csv",
        "verdict.md",
        "summary.json",
        "fig4_planned_lap_time.png",
        "fig4_planned_lap_time.svg",
        "experiment.json",
        "nominal_time_plan.parquet",
        "trial0/it00/metrics.json",
        "trial0/double-gpr/it01/plan.parquet",
        "trial0/double-gpr/it01/metrics.json",
        "trial0/shared_it01/gp_mpc.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing:\n{j:#}");
    }
    // The closed-loop figures need a completed lap (the MPC may fail on this oval).
    let completed = [
        "trial0/it00",
        "trial0/non-gpr/it01",
        "trial0/double-gpr/it01",
    ]
    .iter()
    .any(|d| {
        let m: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(d).join("metrics.json")).unwrap(),
        )
        .unwrap();
        m["closed_loop_lap_time_s"].is_number()
    });
    for f in [
        "fig4_closed_loop_lap_time.png",
        "fig4_lap_time_difference.svg",
    ] {
        assert_eq!(out.join(f).is_file(), completed, "{f}:\n{j:#}");
    }
    // A second run into the same folder needs --resume ...
    let mut again: Vec<&str> = args.to_vec();
    let o = pitwall(&again);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    // ... with which a finished experiment only re-renders its reports.
    again.push("--resume");
    let j2 = json(&pitwall(&again));
    assert_eq!(j2["iterations_run"], 0);
    assert_eq!(j2["iterations_resumed"], 3);
    assert_eq!(j2["table2"], j["table2"]);
}

#[test]
fn bad_arguments_name_the_setting_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("exp");
    let o_str = out.to_str().unwrap();
    let o = pitwall(&[
        "experiment",
        "--methods",
        "non-gpr,best-gpr",
        "--out",
        o_str,
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("best-gpr"));
    let o = pitwall(&["experiment", "--iterations", "0", "--out", o_str]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("iterations"));
    let o = pitwall(&[
        "experiment",
        "--methods",
        "double-gpr,double-gpr",
        "--out",
        o_str,
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("once"));
    let o = pitwall(&[
        "experiment",
        "--track",
        "/nonexistent/track.csv",
        "--out",
        o_str,
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/track.csv"));
    assert!(!out.exists(), "nothing is written on bad input");
    // An --out that is a file (here the track itself) is named before any work starts.
    let track = write_oval(dir.path());
    let before = std::fs::read(&track).unwrap();
    let o = pitwall(&[
        "experiment",
        "--track",
        track.to_str().unwrap(),
        "--out",
        track.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("also an input"));
    let plain = dir.path().join("plain.txt");
    std::fs::write(&plain, "notes").unwrap();
    let o = pitwall(&["experiment", "--out", plain.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is a file"));
    // So is an --out inside a file.
    let inside = plain.join("exp");
    let o = pitwall(&["experiment", "--out", inside.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", show(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("plain.txt is a file"), "{err}");
    assert_eq!(std::fs::read(&track).unwrap(), before);
    assert_eq!(std::fs::read(&plain).unwrap(), b"notes");
}
