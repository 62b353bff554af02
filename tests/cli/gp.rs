//! `pitwall gp fit|validate|predict` end to end: the real binary in a temporary directory.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn pitwall(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pitwall"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("binary runs")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON object ({e}):\n{}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// A smooth 3-feature, 2-output table with noise (deterministic LCG, no RNG crate needed).
fn write_table(path: &Path, n: usize, seed: u64, laps: Option<usize>, prefix: &str) {
    let mut s = seed;
    let mut u = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    let mut text = String::from("# schema: test\n");
    text.push_str(&format!("vy,yaw_rate,steer,{prefix}y1,{prefix}y2"));
    text.push_str(if laps.is_some() { ",lap,s\n" } else { "\n" });
    for i in 0..n {
        let (a, b, c) = (u(), u(), 0.1 * u());
        let y1 = (2.0 * a).sin() + b * c * 5.0 + 0.05 * u();
        let y2 = (a - b).tanh() + 0.05 * u();
        text.push_str(&format!("{a},{b},{c},{y1},{y2}"));
        if let Some(l) = laps {
            text.push_str(&format!(
                ",{},{}",
                1 + i * l / n,
                (i % (n / l)) as f64 * 2.0
            ));
        }
        text.push('\n');
    }
    std::fs::write(path, text).unwrap();
}

fn dir() -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().to_path_buf();
    (d, p)
}

/// Removes every wall-clock timing (`seconds`, `*_seconds`) from a JSON value.
fn drop_timings(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !(k == "seconds" || k.ends_with("_seconds")));
            m.values_mut().for_each(drop_timings);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(drop_timings),
        _ => {}
    }
}

#[test]
fn fit_validate_predict_on_csv_tables() {
    let (_keep, d) = dir();
    write_table(&d.join("train.csv"), 300, 1, None, "");
    write_table(&d.join("test.csv"), 200, 2, None, "");
    // The fit of this test; `extra` adds flags.
    let fit_into = |out: &str, extra: &[&str]| {
        let mut args = vec![
            "gp",
            "fit",
            "train.csv",
            "--features",
            "vy,yaw_rate,steer",
            "--outputs",
            "y1,y2",
            "--out",
            out,
            "--restarts",
            "1",
            "--json",
        ];
        args.extend_from_slice(extra);
        json(&pitwall(&d, &args))
    };
    let fit = fit_into("m.gp", &[]);
    assert_eq!(fit["n_train"], 300);
    for key in ["fit_seconds", "log_marginal_likelihood", "hyperparameters"] {
        assert!(!fit[key].is_null(), "missing {key}: {fit}");
    }
    let h = &fit["hyperparameters"]["y1"];
    assert!(
        h["length_scales"]["vy"].as_f64().unwrap() > 0.0 && h["noise_std"].as_f64().unwrap() > 0.0,
        "{fit}"
    );
    assert!(fit["log_marginal_likelihood"]["y2"].is_f64(), "{fit}");
    let model: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("m.gp")).unwrap()).unwrap();
    assert_eq!(model["header"]["schema"], "pitwall.gp.model");
    assert_eq!(model["header"]["inputs"][0]["path"], "train.csv");
    // With one worker thread two fits are bitwise the same (everything but the header's
    // creation time and the wall-clock timings).
    let one_thread = |out: &str| {
        fit_into(out, &["--threads", "1"]);
        let mut m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(out)).unwrap()).unwrap();
        m.as_object_mut().unwrap().remove("header");
        drop_timings(&mut m);
        m
    };
    assert_eq!(one_thread("t1.gp"), one_thread("t2.gp"));

    let val = json(&pitwall(
        &d,
        &[
            "gp", "validate", "m.gp", "--data", "test.csv", "--out", "rep", "--json",
        ],
    ));
    for o in ["y1", "y2"] {
        let (rmse, nominal) = (
            val["rmse"][o].as_f64().unwrap(),
            val["nominal_rms"][o].as_f64().unwrap(),
        );
        // Noise std is 0.05/sqrt(3) ~ 0.03 and the signal ~0.6: a working GP beats the
        // nominal residual by far.
        assert!(
            rmse < 0.3 * nominal,
            "{o}: rmse {rmse} vs nominal {nominal}"
        );
        let c = val["coverage95"][o].as_f64().unwrap();
        // 200 test points: binomial std 0.015 around 0.95; 0.85 is > 6 std away.
        assert!(c > 0.85, "{o}: coverage {c}");
        assert!(val["nlpd"][o].is_f64());
    }
    assert_eq!(val["n_test"], 200);
    for f in [
        "rep/pred_vs_meas_y1.png",
        "rep/pred_vs_meas_y2.svg",
        "rep/calibration.json",
        "rep/residual_along_lap_y1.png",
        "rep/validation.csv",
        "rep/validation.md",
    ] {
        assert!(d.join(f).exists(), "{f} missing");
    }

    let pred = json(&pitwall(
        &d,
        &[
            "gp", "predict", "m.gp", "--data", "test.csv", "--out", "p.csv", "--json",
        ],
    ));
    assert_eq!(pred["n"], 200);
    let text = std::fs::read_to_string(d.join("p.csv")).unwrap();
    let head = text.lines().find(|l| !l.starts_with('#')).unwrap();
    assert_eq!(
        head,
        "vy,yaw_rate,steer,y1_mean,y1_std,y1_std_obs,y2_mean,y2_std,y2_std_obs"
    );
    assert_eq!(text.lines().filter(|l| !l.starts_with('#')).count(), 201);
    json(&pitwall(
        &d,
        &[
            "gp",
            "predict",
            "m.gp",
            "--data",
            "test.csv",
            "--out",
            "p.parquet",
            "--json",
        ],
    ));
    assert!(d.join("p.parquet").exists());

    // A value that overflows when standardised: refused by row and column, nothing written
    // (it used to come out as empty cells).
    let text = std::fs::read_to_string(d.join("test.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let row3 = lines.iter().position(|l| !l.starts_with('#')).unwrap() + 4;
    let rest = lines[row3].split_once(',').unwrap().1.to_string();
    // vy has a standard deviation of about 0.58: standardising -1.79e308 overflows.
    lines[row3] = format!("-1.79e308,{rest}");
    std::fs::write(d.join("far.csv"), lines.join("\n") + "\n").unwrap();
    let out = pitwall(
        &d,
        &[
            "gp",
            "predict",
            "m.gp",
            "--data",
            "far.csv",
            "--out",
            "far_p.csv",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("far.csv") && err.contains("row 3") && err.contains("`vy`"),
        "{err}"
    );
    assert!(!d.join("far_p.csv").exists());
    // `gp validate` on it: the same refusal, not NaN metrics.
    let out = pitwall(
        &d,
        &[
            "gp", "validate", "m.gp", "--data", "far.csv", "--out", "far_rep", "--json",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("row 3") && err.contains("`vy`"), "{err}");
    assert!(!d.join("far_rep").exists());
}

#[test]
fn validation_splits_by_lap_never_by_row() {
    let (_keep, d) = dir();
    write_table(&d.join("res.csv"), 400, 3, Some(4), "plan_");
    let fit = json(&pitwall(
        &d,
        &[
            "gp",
            "fit",
            "res.csv",
            "--target",
            "plan",
            "--features",
            "vy,yaw_rate,steer",
            "--outputs",
            "y1,y2",
            "--out",
            "m.gp",
            "--holdout-laps",
            "1",
            "--restarts",
            "1",
            "--json",
        ],
    ));
    assert_eq!(fit["holdout_laps"], serde_json::json!([4]));
    assert_eq!(fit["n_train"], 300);
    let val = json(&pitwall(
        &d,
        &[
            "gp", "validate", "m.gp", "--data", "res.csv", "--out", "rep", "--json",
        ],
    ));
    assert_eq!(val["laps"], serde_json::json!([4]));
    assert_eq!(val["n_test"], 100);
    assert!(val["rmse"]["plan_y1"].is_f64(), "{val}");
    // Asking for a lap the model was trained on is refused.
    let out = pitwall(
        &d,
        &[
            "gp", "validate", "m.gp", "--data", "res.csv", "--laps", "2", "--json",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("were used for fitting"));
    // Without held-out laps, validating on the training table is refused.
    json(&pitwall(
        &d,
        &[
            "gp",
            "fit",
            "res.csv",
            "--target",
            "plan",
            "--features",
            "vy,yaw_rate,steer",
            "--outputs",
            "y1",
            "--out",
            "all.gp",
            "--restarts",
            "1",
            "--json",
        ],
    ));
    let out = pitwall(
        &d,
        &["gp", "validate", "all.gp", "--data", "res.csv", "--json"],
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--holdout-laps"), "{err}");
    assert!(out.stdout.is_empty());
}

#[test]
fn bad_input_is_reported_with_file_column_and_fix() {
    let (_keep, d) = dir();
    write_table(&d.join("t.csv"), 50, 4, None, "");
    let out = pitwall(
        &d,
        &[
            "gp",
            "fit",
            "t.csv",
            "--features",
            "vy,beta",
            "--outputs",
            "y1",
            "--out",
            "m.gp",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("t.csv") && err.contains("no column `beta`") && err.contains("--features"),
        "{err}"
    );
    assert!(!d.join("m.gp").exists());

    // Line 7 (after the comment and header lines: data row 5) gets NaN in its first field.
    let text: String = std::fs::read_to_string(d.join("t.csv"))
        .unwrap()
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 7 {
                let (_, rest) = l.split_once(',').unwrap();
                format!("NaN,{rest}\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    std::fs::write(d.join("nan.csv"), text).unwrap();
    let out = pitwall(
        &d,
        &[
            "gp",
            "fit",
            "nan.csv",
            "--features",
            "vy",
            "--outputs",
            "y1",
            "--out",
            "m.gp",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("nan.csv") && err.contains("not finite"),
        "{err}"
    );

    write_table(&d.join("few.csv"), 5, 5, None, "");
    let out = pitwall(
        &d,
        &[
            "gp",
            "fit",
            "few.csv",
            "--features",
            "vy",
            "--outputs",
            "y1",
            "--out",
            "m.gp",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("5 rows, at least 10"));

    let out = pitwall(&d, &["gp", "validate", "missing.gp", "--data", "t.csv"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.gp"));
}

/// `gp fit --warm-from`: a refit on a grown table starts from the earlier model and reaches
/// the optimum a cold fit on the same table reaches, with fewer evaluations; a model of other
/// columns is refused with the fix named.
#[test]
fn warm_refit_on_grown_data_reaches_the_cold_optimum() {
    let (_keep, d) = dir();
    write_table(&d.join("small.csv"), 400, 1, None, "");
    // The grown table: the first 400 rows again, then 200 new ones (as laps accumulate).
    write_table(&d.join("grown.csv"), 600, 1, None, "");
    let fit = |data: &str, out: &str, warm: Option<&str>, feats: &str| {
        let mut args = vec![
            "gp",
            "fit",
            data,
            "--features",
            feats,
            "--outputs",
            "y1,y2",
            "--out",
            out,
            "--json",
        ];
        if let Some(w) = warm {
            args.extend(["--warm-from", w]);
        }
        pitwall(&d, &args)
    };
    json(&fit("small.csv", "small.gp", None, "vy,yaw_rate,steer"));
    let cold = json(&fit("grown.csv", "cold.gp", None, "vy,yaw_rate,steer"));
    let warm = json(&fit(
        "grown.csv",
        "warm.gp",
        Some("small.gp"),
        "vy,yaw_rate,steer",
    ));
    assert_eq!(warm["warm_from"], "small.gp");
    assert_eq!(warm["n_train"], 600);
    for o in ["y1", "y2"] {
        let (lc, lw) = (
            cold["log_marginal_likelihood"][o].as_f64().unwrap(),
            warm["log_marginal_likelihood"][o].as_f64().unwrap(),
        );
        // The same optimum: the search stops at a per-point gradient of 1e-4, which leaves
        // the log likelihood within ~1e-3 nats of the optimum on 600 points.
        assert!((lc - lw).abs() < 1e-2, "{o}: cold {lc}, warm {lw}");
        let (ec, ew) = (
            cold["hyper_search"][o]["evaluations"].as_u64().unwrap(),
            warm["hyper_search"][o]["evaluations"].as_u64().unwrap(),
        );
        assert!(ew < ec, "{o}: warm {ew} evaluations, cold {ec}");
    }
    // Other feature columns: refused, naming the model file and the fix.
    let bad = fit("grown.csv", "bad.gp", Some("small.gp"), "vy,yaw_rate");
    assert_eq!(bad.status.code(), Some(2), "{bad:?}");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("small.gp") && err.contains("--features"),
        "{err}"
    );
    assert!(!d.join("bad.gp").exists());
}
