use std::path::Path;

use super::synthetic::{SyntheticConfig, generate};
use super::*;
use crate::track::Track;
use crate::vehicle::{Model, VehicleParams};

fn laps(rate_hz: f64, substeps: usize, laps: usize) -> (VehicleParams, LapData) {
    let v = VehicleParams::builtin_default();
    let cfg = SyntheticConfig {
        laps,
        rate_hz,
        substeps,
        ..Default::default()
    };
    let d = generate(&v, &Track::builtin_default(), &cfg, None);
    (v, d)
}

#[test]
fn noise_free_model_laps_have_zero_planning_residual() {
    let (v, d) = laps(20.0, 10, 1);
    let out = compute(&d, &Model::new(&v), &ResidualConfig::default()).unwrap();
    assert!(out.set.len() > 1000);
    for j in 0..6 {
        let m = out.set.plan[j].iter().fold(0.0f64, |a, b| a.max(b.abs()));
        // The derivative columns are f(x, u) itself at the samples, and the sampled road
        // reproduces kappa and grade exactly at the samples: only round-off remains.
        assert!(m < 1e-9, "state {j}: max |y_plan| = {m}");
    }
}

#[test]
fn planning_residual_recovers_a_known_disturbance() {
    let v = VehicleParams::builtin_default();
    let dist = |x: &[f64; 6], u: &[f64; 2]| [0.0, 0.3 + 0.1 * x[1], -2.0 * u[0], 0.0, 0.0, 0.0];
    let cfg = SyntheticConfig {
        laps: 1,
        ..Default::default()
    };
    let d = generate(&v, &Track::builtin_default(), &cfg, Some(&dist));
    let out = compute(&d, &Model::new(&v), &ResidualConfig::default()).unwrap();
    let set = &out.set;
    let vy = set.column("vy").unwrap();
    let steer = set.column("steer").unwrap();
    for k in 0..set.len() {
        // Round-off only (as above); the disturbance is O(1).
        assert!((set.plan[1][k] - (0.3 + 0.1 * vy[k])).abs() < 1e-9);
        assert!((set.plan[2][k] + 2.0 * steer[k]).abs() < 1e-9);
        assert!(set.plan[0][k].abs() < 1e-9);
    }
}

/// Same trajectory (same RK4 step 5 ms, same 20 Hz control) recorded at 20 and 100 Hz.
/// Linearised at the current sample so that the road's sampling (the slope of kappa and grade
/// between samples enters `A`) does not differ between the two tables.
#[test]
fn mpc_residual_does_not_depend_on_the_table_rate_when_dt_is_a_whole_number_of_steps() {
    let (v, d20) = laps(20.0, 10, 1);
    let (_, d100) = laps(100.0, 2, 1);
    let model = Model::new(&v);
    let cfg = ResidualConfig {
        linearize_at: LinearizationPoint::Current,
        ..Default::default()
    };
    let r20 = compute(&d20, &model, &cfg).unwrap();
    let r100 = compute(&d100, &model, &cfg).unwrap();
    assert!(!r20.diagnostics.interpolated && !r100.diagnostics.interpolated);
    let mut j100 = 0;
    let mut compared = 0;
    let mut max_y = 0.0f64;
    for k in 0..r20.set.len() {
        let t = r20.set.t_s[k];
        while j100 < r100.set.len() && r100.set.t_s[j100] < t - 1e-9 {
            j100 += 1;
        }
        if j100 >= r100.set.len() || (r100.set.t_s[j100] - t).abs() > 1e-9 {
            continue;
        }
        compared += 1;
        for s in 0..6 {
            let a = r20.set.mpc[s][k];
            let b = r100.set.mpc[s][j100];
            max_y = max_y.max(a.abs());
            // The two integrations take the same RK4 steps with time stamps that differ by
            // round-off (k/100 + j h vs k/20 + j h): agreement to ~1e-12 relative of states of
            // size 1e3 (s), so 1e-8 absolute.
            assert!((a - b).abs() < 1e-8, "t {t} state {s}: {a} vs {b}");
        }
    }
    assert!(compared > 1000, "{compared}");
    // And the target is not trivially zero (the Euler step at 50 ms is not exact).
    assert!(max_y > 1e-3, "{max_y}");
}

#[test]
fn interpolated_lookup_is_within_the_linear_interpolation_bound() {
    let (v, d25) = laps(25.0, 8, 1);
    let (_, d100) = laps(100.0, 2, 1);
    let model = Model::new(&v);
    let cfg = ResidualConfig {
        linearize_at: LinearizationPoint::Current,
        ..Default::default()
    };
    let r25 = compute(&d25, &model, &cfg).unwrap();
    let r100 = compute(&d100, &model, &cfg).unwrap();
    assert!(r25.diagnostics.interpolated);
    // Interpolation error of x(t + dt) between samples h = 40 ms apart is at most
    // max|x''| h^2 / 8; x'' from second differences of the 100 Hz table.
    let h100 = 0.01;
    let mut acc = [0.0f64; 6];
    for w in d100.x.windows(3) {
        for j in 0..6 {
            acc[j] = acc[j].max(((w[2][j] - 2.0 * w[1][j] + w[0][j]) / (h100 * h100)).abs());
        }
    }
    let mut j100 = 0;
    let mut compared = 0;
    for k in 0..r25.set.len() {
        let t = r25.set.t_s[k];
        while j100 < r100.set.len() && r100.set.t_s[j100] < t - 1e-9 {
            j100 += 1;
        }
        if j100 >= r100.set.len() || (r100.set.t_s[j100] - t).abs() > 1e-9 {
            continue;
        }
        compared += 1;
        for s in 0..6 {
            let bound = acc[s] * 0.04 * 0.04 / 8.0;
            let err = (r25.set.mpc[s][k] - r100.set.mpc[s][j100]).abs();
            // 1.1: x'' from second differences is itself an average over 20 ms; 1e-8 for
            // round-off (see the whole-step test).
            assert!(
                err <= 1.1 * bound + 1e-8,
                "t {t} state {s}: {err} > {bound}"
            );
        }
    }
    assert!(compared > 1000);
}

#[test]
fn linearisation_error_in_the_mpc_target_is_a_second_order_remainder() {
    // Control at 100 Hz so that inputs, like states, change by O(dt) over a shift of dt.
    let v = VehicleParams::builtin_default();
    let cfg = SyntheticConfig {
        laps: 1,
        rate_hz: 100.0,
        control_hz: 100.0,
        substeps: 2,
        ..Default::default()
    };
    let d = generate(&v, &Track::builtin_default(), &cfg, None);
    let model = Model::new(&v);
    let run = |dt: f64, at: LinearizationPoint| {
        let cfg = ResidualConfig {
            dt_s: dt,
            linearize_at: at,
            ..Default::default()
        };
        compute(&d, &model, &cfg).unwrap().set
    };
    // Previous minus Current = F(x_k) - F(x_bar) - A (x_k - x_bar) - B (u_k - u_bar) with
    // F = x + f dt and x_k - x_bar = O(dt): the Taylor remainder (1/2) f'' [dx, dx] dt is O(dt^3).
    let rem = |dt: f64| {
        let p = run(dt, LinearizationPoint::Previous);
        let c = run(dt, LinearizationPoint::Current);
        let (mut s, mut n) = (0.0, 0.0);
        let mut j = 0;
        for k in 0..p.len() {
            while j < c.len() && c.t_s[j] < p.t_s[k] - 1e-9 {
                j += 1;
            }
            if j >= c.len() || (c.t_s[j] - p.t_s[k]).abs() > 1e-9 {
                continue;
            }
            // yaw_rate carries the tyre nonlinearity.
            let d = p.mpc[2][k] - c.mpc[2][k];
            s += d * d;
            n += 1.0;
        }
        (s / n).sqrt()
    };
    let r40 = rem(0.04);
    let r20 = rem(0.02);
    let ratio = r40 / r20;
    // Halving the shift divides a cubic remainder by 8; the next Taylor term (relative size
    // dt / tau with tau ~ 0.3 s the lateral time constant, about 0.13 at 40 ms) moves it by
    // less than 25 %: 6..10.
    assert!(
        (6.0..10.0).contains(&ratio),
        "ratio {ratio} ({r40} vs {r20})"
    );
}

#[test]
fn wrapped_s_without_s_total_is_unwrapped_and_mpc_ds_has_no_lap_jump() {
    let (v, d) = laps(20.0, 10, 2);
    let df = d.to_dataframe().unwrap();
    let df_no_total = df.drop("s_total").unwrap();
    let a = LapData::from_dataframe(&df, Path::new("a")).unwrap();
    let b = LapData::from_dataframe(&df_no_total, Path::new("b")).unwrap();
    assert!(b.s_total_reconstructed && !a.s_total_reconstructed);
    let mut max_err = 0.0f64;
    for (xa, xb) in a.x.iter().zip(&b.x) {
        max_err = max_err.max((xa[5] - xb[5]).abs());
    }
    // One wrap; the trapezoid of s_dot over a 50 ms step is exact to s''' dt^3 / 12 ~ 1e-4 m.
    assert!(max_err < 1e-2, "{max_err}");
    let model = Model::new(&v);
    let ra = compute(&a, &model, &ResidualConfig::default()).unwrap();
    let rb = compute(&b, &model, &ResidualConfig::default()).unwrap();
    let lap_len = Track::builtin_default().length_m();
    let worst = ra.set.mpc[5].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    // A wrapped difference would be one lap (4.5 km); the Euler error of s over 50 ms is cm.
    assert!(worst < 1.0, "{worst} vs lap {lap_len}");
    for (x, y) in ra.set.mpc[5].iter().zip(&rb.set.mpc[5]) {
        assert!((x - y).abs() < 1e-2);
    }
    // Both laps are there.
    assert_eq!(a.laps(), vec![1, 2]);
}

#[test]
fn missing_column_names_the_column_and_the_file() {
    let (_, d) = laps(20.0, 10, 1);
    let df = d.to_dataframe().unwrap().drop("vy_dot").unwrap();
    let e = LapData::from_dataframe(&df, Path::new("laps.parquet")).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("vy_dot") && msg.contains("laps.parquet"),
        "{msg}"
    );
    assert!(matches!(e, ResidualError::MissingColumn { .. }));
}

#[test]
fn non_finite_rows_are_dropped_and_counted() {
    let (_, mut d) = laps(20.0, 10, 1);
    d.x[10][1] = f64::NAN;
    d.xdot[20][2] = f64::INFINITY;
    let df = d.to_dataframe().unwrap();
    let back = LapData::from_dataframe(&df, Path::new("x")).unwrap();
    assert_eq!(back.rows_dropped, 2);
    assert_eq!(back.len(), d.len() - 2);
}

#[test]
fn too_few_rows_is_an_error_not_a_panic() {
    let (v, d) = laps(20.0, 10, 1);
    let short = d.select(&[100, 101]);
    let e = compute(&short, &Model::new(&v), &ResidualConfig::default()).unwrap_err();
    assert!(matches!(e, ResidualError::TooFewRows { .. }), "{e}");
    let one = d.select(&[100]);
    assert!(compute(&one, &Model::new(&v), &ResidualConfig::default()).is_err());
}

#[test]
fn bad_settings_are_rejected() {
    let bad = ResidualConfig {
        dt_s: 0.0,
        ..Default::default()
    };
    assert!(bad.validate().is_err());
    let bad = ResidualConfig {
        min_speed_m_s: -1.0,
        ..Default::default()
    };
    assert!(bad.validate().is_err());
}

#[test]
fn rows_out_of_time_order_are_refused_but_appended_tables_are_kept() {
    let (_, d) = laps(20.0, 10, 1);
    let df = d.to_dataframe().unwrap();
    let e = LapData::from_dataframe(&df.reverse(), Path::new("rev.parquet")).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(e, ResidualError::NotTimeOrdered { backward, steps, row: 1, .. }
            if backward == steps && steps == d.len() - 1),
        "{msg}"
    );
    assert!(
        msg.contains("rev.parquet") && msg.contains("`t`") && msg.contains("sort"),
        "{msg}"
    );
    // The same table twice, one after the other: one backward step, a segment break.
    let twice = df.vstack(&df).unwrap();
    let back = LapData::from_dataframe(&twice, Path::new("twice.parquet")).unwrap();
    assert_eq!(back.len(), 2 * d.len());
    assert_eq!(back.segment_ranges().len(), 2 * d.segment_ranges().len());
    // Short blocks appended (runs of 40 rows): kept; runs of 5 rows: refused.
    let block = d.to_dataframe().unwrap().slice(100, 40);
    let three = block.vstack(&block).unwrap().vstack(&block).unwrap();
    assert_eq!(
        LapData::from_dataframe(&three, Path::new("b"))
            .unwrap()
            .len(),
        120
    );
    // 20 blocks of 5 rows in reverse order: every junction goes back.
    let mut shuffled = df.slice(195, 5);
    for k in (0..19).rev() {
        shuffled = shuffled.vstack(&df.slice(100 + 5 * k, 5)).unwrap();
    }
    let e = LapData::from_dataframe(&shuffled, Path::new("s")).unwrap_err();
    assert!(matches!(e, ResidualError::NotTimeOrdered { .. }), "{e}");
}
