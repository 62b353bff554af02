//! `pitwall residuals`, `pitwall features` and `pitwall sysid` end to end (issue #4): known
//! answers on laps of the nominal model itself, parameter recovery on laps of the plant with
//! every effect off, every bad input, and the real IAC log (numbers printed, not asserted).

use std::path::Path;

use pitwall::artefact::Header;
use pitwall::residual::synthetic::{SyntheticConfig, generate};
use pitwall::residual::{LapData, ResidualConfig, io as rio};
use pitwall::track::Track;
use pitwall::vehicle::{Model, ModelParams, VehicleParams};
use polars::prelude::*;

use crate::common::*;

/// The true vehicle of the synthetic tests: built-in, every effect off.
fn truth() -> VehicleParams {
    let mut v = VehicleParams::builtin_default();
    v.effects = Default::default();
    v
}

/// Every free parameter moved by 30 % (C downwards: it must stay below 2; E is 0 in the
/// built-in vehicle, so 30 % of it is 0).
fn perturbed(v: &VehicleParams) -> VehicleParams {
    let mut p = v.clone();
    p.chassis.izz_kg_m2 *= 1.3;
    p.tire.front.b *= 0.7;
    p.tire.front.c *= 0.7;
    p.tire.front.mu *= 1.3;
    p.tire.rear.b *= 1.3;
    p.tire.rear.c *= 0.7;
    p.tire.rear.mu *= 0.7;
    p.aero.cxw_kg_per_m *= 1.3;
    p.resistance.rx_n *= 0.7;
    p
}

fn write_laps(path: &Path, d: &LapData) {
    let mut df = d.to_dataframe().unwrap();
    let h = Header::new(rio::LAPS_SCHEMA, rio::LAPS_VERSION);
    rio::write_parquet(path, &mut df, &h).unwrap();
}

fn model_laps(laps: usize) -> LapData {
    let cfg = SyntheticConfig {
        laps,
        ..Default::default()
    };
    generate(&truth(), &Track::builtin_default(), &cfg, None)
}

const STATES: [&str; 6] = ["dvx", "dvy", "dyaw_rate", "de_psi", "de_y", "ds"];

#[test]
fn residuals_of_model_laps_are_zero_for_planning_and_the_table_has_the_contract_columns() {
    let dir = tempfile::tempdir().unwrap();
    let laps = dir.path().join("laps.parquet");
    let veh = dir.path().join("truth.toml");
    let out = dir.path().join("res.parquet");
    write_laps(&laps, &model_laps(1));
    truth().save(&veh).unwrap();
    let r = run(&[
        "residuals",
        s(&laps),
        "--vehicle",
        s(&veh),
        "--out",
        s(&out),
        "--json",
    ]);
    let j = json_of(&r);
    for key in ["rms_plan", "rms_mpc"] {
        for st in STATES {
            assert!(j[key][st].is_number(), "{key}.{st} in {j}");
        }
    }
    for st in STATES {
        // Exact derivatives of the model itself: round-off only.
        assert!(
            j["rms_plan"][st].as_f64().unwrap() < 1e-9,
            "{st}: {}",
            j["rms_plan"][st]
        );
    }
    // The Euler step at 50 ms is not exact: the MPC target is not zero.
    assert!(j["rms_mpc"]["dvy"].as_f64().unwrap() > 1e-4);
    let (df, h) = rio::read_residual_table(&out).unwrap();
    assert_eq!(h.schema, "pitwall.residuals");
    let mut need = vec![
        "t",
        "lap",
        "s",
        "source_file",
        "vx",
        "vy",
        "yaw_rate",
        "steer",
        "accel_cmd",
        "steer_rate",
        "accel_cmd_rate",
    ]
    .into_iter()
    .map(String::from)
    .collect::<Vec<_>>();
    for st in STATES {
        need.push(format!("plan_{st}"));
        need.push(format!("mpc_{st}"));
    }
    for c in &need {
        assert!(df.column(c).is_ok(), "column {c}");
    }
    let summary = std::fs::read_to_string(dir.path().join("res.summary.csv")).unwrap();
    assert!(summary.starts_with("# schema: pitwall.residuals.summary"));
    assert!(summary.contains("\nplan,dvy,all,"), "{summary}");
    assert!(summary.contains("\nmpc,ds,1,"), "{summary}");
}

#[test]
fn residuals_bad_inputs_name_the_problem_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let laps = dir.path().join("laps.parquet");
    let out = dir.path().join("res.parquet");
    let d = model_laps(1);
    // Missing column.
    let mut df = d.to_dataframe().unwrap().drop("yaw_rate_dot").unwrap();
    rio::write_parquet(&laps, &mut df, &Header::new(rio::LAPS_SCHEMA, 1)).unwrap();
    let r = run(&["residuals", s(&laps), "--out", s(&out)]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("yaw_rate_dot") && r.stderr.contains("laps.parquet"),
        "{}",
        r.stderr
    );
    assert!(!out.exists());
    // A vehicle file with a negative mass.
    write_laps(&laps, &d);
    let mut v = truth();
    v.chassis.mass_kg = -5.0;
    let text = toml::to_string(&v).unwrap();
    let veh = dir.path().join("bad.toml");
    std::fs::write(&veh, text).unwrap();
    let r = run(&[
        "residuals",
        s(&laps),
        "--vehicle",
        s(&veh),
        "--out",
        s(&out),
    ]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("chassis.mass_kg"), "{}", r.stderr);
    assert!(!out.exists());
    // A vehicle file with a missing key.
    std::fs::write(&veh, "name = \"x\"\n").unwrap();
    let r = run(&[
        "residuals",
        s(&laps),
        "--vehicle",
        s(&veh),
        "--out",
        s(&out),
    ]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("bad.toml"), "{}", r.stderr);
    // Too few rows: two samples have no neighbour an MPC step away.
    let short = d.select(&[10, 11]);
    write_laps(&laps, &short);
    let r = run(&["residuals", s(&laps), "--out", s(&out)]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("at least"), "{}", r.stderr);
    // A bad setting.
    let r = run(&["residuals", s(&laps), "--out", s(&out), "--dt", "0"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("dt"), "{}", r.stderr);
    assert!(!out.exists());
}

/// A residual table whose `plan_dvy` is a known function of vy and steer plus noise, with
/// `yaw_rate` a 0.99-correlated twin of steer (and `plan_dyaw_rate` linear in both).
fn synthetic_residual_table(path: &Path) {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let nd = Normal::new(0.0, 1.0).unwrap();
    let (laps, per) = (10, 600);
    let n = laps * per;
    let ar = |rng: &mut rand_chacha::ChaCha8Rng| -> Vec<f64> {
        let mut v = Vec::with_capacity(n);
        for _ in 0..laps {
            let mut x: f64 = nd.sample(rng);
            for _ in 0..per {
                x = 0.98 * x + (1.0f64 - 0.98 * 0.98).sqrt() * nd.sample(rng);
                v.push(x);
            }
        }
        v
    };
    let vx: Vec<f64> = ar(&mut rng).iter().map(|v| 30.0 + 8.0 * v).collect();
    let vy = ar(&mut rng);
    let steer = ar(&mut rng);
    let twin: Vec<f64> = steer
        .iter()
        .map(|v| 0.99 * v + (1.0f64 - 0.99 * 0.99).sqrt() * nd.sample(&mut rng))
        .collect();
    let cols = [ar(&mut rng), ar(&mut rng), ar(&mut rng)];
    let dvy: Vec<f64> = (0..n)
        .map(|i| 1.5 * vy[i].tanh() + 0.8 * steer[i] * steer[i] + 0.3 * nd.sample(&mut rng))
        .collect();
    let dr: Vec<f64> = (0..n)
        .map(|i| 0.6 * vy[i] - 0.5 * steer[i] + 0.3 * nd.sample(&mut rng))
        .collect();
    let lap: Vec<i32> = (0..n).map(|i| (i / per) as i32 + 1).collect();
    let mut c = vec![
        Column::new(
            "t".into(),
            (0..n).map(|i| i as f64 * 0.05).collect::<Vec<_>>(),
        ),
        Column::new("lap".into(), lap),
        Column::new("s".into(), vec![0.0; n]),
        Column::new("source_file".into(), vec!["synthetic"; n]),
        Column::new("vx".into(), vx),
        Column::new("vy".into(), vy),
        Column::new("yaw_rate".into(), twin),
        Column::new("steer".into(), steer),
        Column::new("accel_cmd".into(), cols[0].clone()),
        Column::new("steer_rate".into(), cols[1].clone()),
        Column::new("accel_cmd_rate".into(), cols[2].clone()),
    ];
    for st in STATES {
        let v = match st {
            "dvy" => dvy.clone(),
            "dyaw_rate" => dr.clone(),
            _ => (0..n).map(|_| nd.sample(&mut rng)).collect(),
        };
        c.push(Column::new(format!("plan_{st}").into(), v.clone()));
        c.push(Column::new(format!("mpc_{st}").into(), v));
    }
    let mut df = DataFrame::new(n, c).unwrap();
    rio::write_parquet(path, &mut df, &Header::new(rio::RESIDUAL_SCHEMA, 1)).unwrap();
}

#[test]
fn features_selects_the_two_true_candidates_despite_a_collinear_twin() {
    let dir = tempfile::tempdir().unwrap();
    let table = dir.path().join("res.parquet");
    synthetic_residual_table(&table);
    let out = dir.path().join("report");
    let r = run(&[
        "features",
        s(&table),
        "--out",
        s(&out),
        "--bootstrap",
        "40",
        "--json",
    ]);
    let j = json_of(&r);
    let mut sel: Vec<String> = j["selected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    sel.sort();
    assert_eq!(sel, vec!["steer", "vy"], "{j}");
    assert_eq!(j["paper"]["reproduced"], false);
    assert!(
        j["paper"]["explanation"]
            .as_str()
            .unwrap()
            .contains("yaw_rate")
    );
    assert!(j["scores"].as_array().unwrap().len() == 6 * 7);
    for f in [
        "features.md",
        "scores.csv",
        "heatmap_dcor.png",
        "heatmap_dcor.svg",
        "heatmap_dcor.json",
        "heatmap_pearson.png",
        "scatter_plan_dvy_vy.png",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    let md = std::fs::read_to_string(out.join("features.md")).unwrap();
    assert!(
        md.contains("Selection rule") && md.contains("Collinearity"),
        "{md}"
    );
    assert!(md.contains("![Distance correlation"), "figures linked");
    // Bad input: a lap table is not a residual table; an unknown candidate is named.
    let laps = dir.path().join("laps.parquet");
    write_laps(&laps, &model_laps(1));
    let r = run(&["features", s(&laps), "--out", s(&out)]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("pitwall.residuals"), "{}", r.stderr);
    let r = run(&[
        "features",
        s(&table),
        "--out",
        s(&out),
        "--candidates",
        "vy,pedal",
    ]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("pedal"), "{}", r.stderr);
}

fn param(j: &serde_json::Value, name: &str) -> (f64, f64) {
    let p = &j["parameters"][name];
    (
        p["value"].as_f64().unwrap(),
        p["std_err"].as_f64().unwrap_or(f64::INFINITY),
    )
}

#[test]
fn sysid_writes_an_identified_vehicle_and_honours_strict() {
    let dir = tempfile::tempdir().unwrap();
    let laps = dir.path().join("laps.parquet");
    let start = dir.path().join("start.toml");
    let out = dir.path().join("identified.toml");
    write_laps(&laps, &model_laps(2));
    perturbed(&truth()).save(&start).unwrap();
    let r = run(&[
        "sysid",
        s(&laps),
        "--vehicle",
        s(&start),
        "--out",
        s(&out),
        "--free",
        "izz,front_mu,rear_mu,cxw",
        "--json",
    ]);
    let j = json_of(&r);
    for st in STATES {
        assert!(j["rms_before"][st].is_number() && j["rms_after"][st].is_number());
    }
    let (izz, se) = param(&j, "izz");
    // Noise-free model laps; B and C are held at their (wrong) start, so the free
    // parameters absorb part of that: the test checks the plumbing, not recovery.
    assert!(izz.is_finite() && se.is_finite());
    let v = VehicleParams::load(&out).unwrap();
    assert_eq!(v.chassis.izz_kg_m2, izz);
    let prov = v.provenance.unwrap();
    assert_eq!(prov["schema"].as_str(), Some("pitwall.sysid"));
    assert!(dir.path().join("identified_sysid/sysid.md").exists());
    assert!(dir.path().join("identified_sysid/replay_vy.png").exists());
    assert!(dir.path().join("identified_sysid/replay.csv").exists());
    // A fit stopped after one iteration: a warning and exit 0, or exit 1 with --strict; the
    // best point is written either way.
    let base = [
        "sysid",
        s(&laps),
        "--vehicle",
        s(&start),
        "--out",
        s(&out),
        "--max-iters",
        "1",
        "--shooting-horizon",
        "0",
    ];
    std::fs::remove_file(&out).unwrap();
    let r = run(&base);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stderr.contains("did not converge"), "{}", r.stderr);
    assert!(out.exists());
    let mut strict = base.to_vec();
    strict.push("--strict");
    let r = run(&strict);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(r.stderr.contains("did not converge"), "{}", r.stderr);
}

#[test]
fn sysid_bad_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let laps = dir.path().join("laps.parquet");
    let veh = dir.path().join("v.toml");
    let out = dir.path().join("o.toml");
    let d = model_laps(1);
    truth().save(&veh).unwrap();
    // Too few samples: 100 rows for 11 free parameters (20 each are needed).
    write_laps(&laps, &d.select(&(200..300).collect::<Vec<_>>()));
    let r = run(&[
        "sysid",
        s(&laps),
        "--vehicle",
        s(&veh),
        "--out",
        s(&out),
        "--holdout-laps",
        "none",
    ]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("at least 220"), "{}", r.stderr);
    assert!(!out.exists());
    // Unknown parameter, unknown lap, absent effect.
    write_laps(&laps, &d);
    for (free, holdout, needle) in [
        ("izz,tyre", "last", "tyre"),
        ("izz", "9", "lap 9"),
        ("izz,cl_a", "last", "aero_downforce"),
    ] {
        let r = run(&[
            "sysid",
            s(&laps),
            "--vehicle",
            s(&veh),
            "--out",
            s(&out),
            "--free",
            free,
            "--holdout-laps",
            holdout,
        ]);
        assert_eq!(r.code, 2, "{}", r.stderr);
        assert!(r.stderr.contains(needle), "{needle}: {}", r.stderr);
    }
    // A vehicle file with a negative parameter.
    let mut v = truth();
    v.tire.front.mu = -1.0;
    std::fs::write(&veh, toml::to_string(&v).unwrap()).unwrap();
    let r = run(&["sysid", s(&laps), "--vehicle", s(&veh), "--out", s(&out)]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("tire.front.mu"), "{}", r.stderr);
    assert!(!out.exists());
}

/// Every free parameter moved by 30 % the other way: yaw inertia low, the front tyre's peak
/// low and the rear's high (an oversteering start), C up by 0.3 (to 1.9: it must stay below
/// 2, so +19 %).
fn perturbed_the_other_way(v: &VehicleParams) -> VehicleParams {
    let mut p = v.clone();
    p.chassis.izz_kg_m2 *= 0.7;
    p.tire.front.b *= 1.3;
    p.tire.front.c += 0.3;
    p.tire.front.mu *= 0.7;
    p.tire.rear.b *= 0.7;
    p.tire.rear.c += 0.3;
    p.tire.rear.mu *= 1.3;
    p.aero.cxw_kg_per_m *= 0.7;
    p.resistance.rx_n *= 1.3;
    p
}

/// Laps of `pitwall sim --effects none` (the single-track-equivalent plant) at the given
/// fraction of the grip limit, ingested.
fn plant_laps(dir: &Path, aggressiveness: &str) -> std::path::PathBuf {
    let mcap = dir.join(format!("none_{aggressiveness}.mcap"));
    let laps = dir.join(format!("none_{aggressiveness}.parquet"));
    let r = run(&[
        "sim",
        "--effects",
        "none",
        "--laps",
        "4",
        "--driver-aggressiveness",
        aggressiveness,
        "--out",
        s(&mcap),
        "--json",
    ]);
    assert_eq!(json_of(&r)["stop"]["reason"], "completed");
    json_of(&run(&["ingest", s(&mcap), "--out", s(&laps), "--json"]));
    laps
}

/// Issue #4's acceptance test on the plant: laps of `pitwall sim --effects none` at the grip
/// limit, ingested, identified from starts 30 % off in either direction.
///
/// The laps must reach the tyres' peaks: below the limit the B/C/E split is not determined
/// (at 0.97 of the limit the rear tyre stays on the rising part of its curve, the information
/// matrix's condition number is 1e8, and the fit lands at rear B -10 %, rear E 0.24 from any
/// start, the truth included). sysid must say so there, naming the rear C.
#[test]
fn sysid_recovers_the_plant_parameters_from_30_percent_off() {
    let dir = tempfile::tempdir().unwrap();
    let truth = VehicleParams::builtin_default();
    let t = ModelParams::from_vehicle(&truth);
    let out = dir.path().join("identified.toml");
    let start = dir.path().join("start.toml");
    let sysid = |laps: &Path, from: &VehicleParams| {
        from.save(&start).unwrap();
        json_of(&run(&[
            "sysid",
            s(laps),
            "--vehicle",
            s(&start),
            "--out",
            s(&out),
            "--json",
        ]))
    };

    // Below the limit: the weak combination is reported, not hidden.
    let j = sysid(&plant_laps(dir.path(), "0.97"), &perturbed(&truth));
    let weakest: Vec<&str> = j["weakest_combination"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p[0].as_str().unwrap())
        .collect();
    assert_eq!(j["identifiable"], false, "{}", j["warnings"]);
    assert!(weakest.contains(&"rear_c"), "{weakest:?}");

    // At the limit.
    let laps = plant_laps(dir.path(), "1.0");
    for (which, start_vehicle) in [
        ("30 % off", perturbed(&truth)),
        ("30 % off the other way", perturbed_the_other_way(&truth)),
    ] {
        let j = sysid(&laps, &start_vehicle);
        eprintln!(
            "{which}: {}\n{}",
            serde_json::to_string_pretty(&j["parameters"]).unwrap(),
            j["warnings"]
        );
        assert_eq!(j["converged"], true, "{which}: {}", j["warnings"]);
        let mut failures = Vec::new();
        for (name, tv) in [
            ("izz", t.izz_kg_m2),
            ("front_b", t.front.b),
            ("front_c", t.front.c),
            ("front_mu", t.front.mu),
            ("rear_b", t.rear.b),
            ("rear_c", t.rear.c),
            ("rear_mu", t.rear.mu),
        ] {
            let (v, _) = param(&j, name);
            // The acceptance: within 3 %.
            if (v - tv).abs() > 0.03 * tv.abs() {
                failures.push(format!("{name}: {v} vs {tv}"));
            }
        }
        for name in ["front_e", "rear_e"] {
            let (v, _) = param(&j, name);
            // E is 0 in the plant, so a relative error is undefined. E trades off against C
            // (the weakest combination the fit reports on these laps); 0.1 is what an error
            // of 3 % in C moves E by along that direction.
            if v.abs() > 0.1 {
                failures.push(format!("{name}: {v} vs 0"));
            }
        }
        assert!(failures.is_empty(), "{which}: {failures:#?}");
        // The noise floor: residual RMS of the true parameters on the held-out rows.
        let data = rio::read_lap_table(&laps).unwrap();
        let hold: Vec<i32> = j["laps_holdout"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap() as i32)
            .collect();
        let rows: Vec<usize> = (0..data.len())
            .filter(|&i| hold.contains(&data.lap[i]) && data.x[i][0] >= 5.0)
            .collect();
        let floor = pitwall::residual::compute(
            &data.select(&rows),
            &Model::new(&truth),
            &ResidualConfig {
                min_speed_m_s: 5.0,
                ..Default::default()
            },
        )
        .unwrap();
        for (k, st) in STATES[..3].iter().enumerate() {
            let v = &floor.set.plan[k];
            let f = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
            let after = j["rms_after"][st].as_f64().unwrap();
            eprintln!(
                "{which}, {st}: before {} after {after} floor {f}",
                j["rms_before"][st]
            );
            // Within 3 % of the floor (the residual of the true parameters): parameter
            // errors of ~1 % move the residual by a small fraction of the Savitzky-Golay
            // error that makes the floor.
            assert!(after < 1.03 * f, "{which}, {st}: {after} vs {f}");
        }
    }
}

/// The real IAC AV-21 log runs through ingest, residuals, features and sysid with its own mass
/// and geometry; the numbers are printed (see the README's examples), not asserted.
#[test]
fn iac_log_runs_through_residuals_features_and_sysid() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let csv = shared().join("realdata/Putnam_park2023_run4_2.csv");
    let laps = dir.path().join("iac.parquet");
    let r = run(&[
        "ingest",
        s(&csv),
        "--columns",
        s(&root.join("data/columns/iac_putnam.toml")),
        "--track",
        s(&root.join("tests/data/putnam_park.csv")),
        "--out",
        s(&laps),
        "--allow-partial",
        "--json",
    ]);
    json_of(&r);
    // Mass and geometry from ../shared/realdata/README.md; Iz is the repository's 1000 kg m^2
    // placeholder; tyres, drag and rolling resistance start from the built-in car's.
    let mut v = VehicleParams::builtin_default();
    v.name = "Dallara AV-21 (IAC)".into();
    v.effects = Default::default();
    v.chassis.mass_kg = 790.0;
    v.chassis.lf_m = 1.248;
    v.chassis.lr_m = 1.7328;
    v.chassis.izz_kg_m2 = 1000.0;
    let veh = dir.path().join("iac.toml");
    v.save(&veh).unwrap();
    let res = dir.path().join("iac_res.parquet");
    let j = json_of(&run(&[
        "residuals",
        s(&laps),
        "--vehicle",
        s(&veh),
        "--out",
        s(&res),
        "--json",
    ]));
    eprintln!(
        "IAC residual RMS plan {}\nIAC residual RMS mpc {}",
        j["rms_plan"], j["rms_mpc"]
    );
    let feat = dir.path().join("features");
    let j = json_of(&run(&[
        "features",
        s(&res),
        "--out",
        s(&feat),
        "--bootstrap",
        "50",
        "--json",
    ]));
    eprintln!(
        "IAC selected {} (held-out R^2 {}); paper: {}",
        j["selected"], j["held_out_r2"], j["paper"]["explanation"]
    );
    assert!(feat.join("features.md").exists());
    let out = dir.path().join("iac_identified.toml");
    let r = run(&[
        "sysid",
        s(&laps),
        "--vehicle",
        s(&veh),
        "--out",
        s(&out),
        "--json",
    ]);
    let j = json_of(&r);
    eprintln!(
        "IAC sysid parameters {}\nrms before {}\nrms after {}\nwarnings {}",
        j["parameters"], j["rms_before"], j["rms_after"], j["warnings"]
    );
    assert!(out.exists());
    assert!(VehicleParams::load(&out).is_ok());
}
