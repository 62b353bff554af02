//! `pitwall diagnose` end to end (issue #9): every effect of `../shared/spec/EFFECTS.md` hidden
//! in plant laps (the nominal vehicle file without it, the track CSV without grade and bank
//! columns), the null case, two hidden effects, a parameter error alone, and the real IAC log.
//!
//! Laps are driven by `pitwall sim` on a half-scale copy of the built-in circuit (2.25 km,
//! same grade and banking angles) to keep the suite fast: 3 laps give 2 complete laps (one
//! fitted, one held out) of about 1600 samples each at 20 Hz.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use pitwall::track::Track;
use pitwall::vehicle::VehicleParams;

use crate::common::*;

/// A directory kept for the whole test binary: the tracks and the nominal vehicle.
struct Fixture {
    dir: PathBuf,
    /// Half-scale circuit with `z_m` and `bank_rad` (the plant drives it).
    track_full: PathBuf,
    /// The same without grade and bank columns (what the diagnosis gets).
    track_flat: PathBuf,
    /// The nominal vehicle: built-in, no effects.
    vehicle: PathBuf,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        // Under cargo's own scratch folder (`target/tmp`), one fixed name emptied at start: a
        // static is never dropped, so a TempDir here would never be removed, and a folder per
        // process under /tmp left some 360 MB of logs behind on every run.
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("diagnose-fixture");
        if dir.exists() {
            std::fs::remove_dir_all(&dir).unwrap();
        }
        std::fs::create_dir_all(&dir).unwrap();
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("data/tracks/pitwall-ring.csv"),
        )
        .unwrap();
        let (mut full, mut flat) = (String::new(), String::new());
        for line in text.lines() {
            if line.starts_with('#') {
                full.push_str("# x_m,y_m,w_tr_right_m,w_tr_left_m,z_m,bank_rad\n");
                flat.push_str("# x_m,y_m,w_tr_right_m,w_tr_left_m\n");
                continue;
            }
            let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            // Half the plan and the elevation: same grades, banking and widths.
            full.push_str(&format!(
                "{:.4},{:.4},{:.3},{:.3},{:.3},{:.5}\n",
                v[0] * 0.5,
                v[1] * 0.5,
                v[2],
                v[3],
                v[4] * 0.5,
                v[5]
            ));
            flat.push_str(&format!(
                "{:.4},{:.4},{:.3},{:.3}\n",
                v[0] * 0.5,
                v[1] * 0.5,
                v[2],
                v[3]
            ));
        }
        let track_full = dir.join("half.csv");
        let track_flat = dir.join("half_flat.csv");
        std::fs::write(&track_full, full).unwrap();
        std::fs::write(&track_flat, flat).unwrap();
        let vehicle = dir.join("nominal.toml");
        nominal().save(&vehicle).unwrap();
        Fixture {
            dir,
            track_full,
            track_flat,
            vehicle,
        }
    })
}

/// The nominal vehicle file: the built-in car without any `[effects.*]` table, with the
/// plant's brake split: without its `brake_balance` extra the plant brakes on the rear axle
/// only, and the model's combined-slip and load-transfer terms read the split from the file.
fn nominal() -> VehicleParams {
    let mut v = VehicleParams::builtin_default();
    v.effects = Default::default();
    v.chassis.brake_balance_front = 0.0;
    v
}

/// Plant laps with `effects` (a `--effects` list added to the nominal plant: no power limit,
/// no grade), ingested against the flat track.
fn laps(tag: &str, effects: &str, seed: u64) -> PathBuf {
    laps_at(tag, effects, seed, 0.8)
}

/// The same at a chosen fraction of the grip limit of the driver's speed profile.
fn laps_at(tag: &str, effects: &str, seed: u64, aggressiveness: f64) -> PathBuf {
    let f = fixture();
    let mcap = f.dir.join(format!("{tag}.mcap"));
    let out = f.dir.join(format!("{tag}.parquet"));
    let mut spec = "none,-power_limit,-road_grade".to_string();
    if !effects.is_empty() {
        spec = format!("{spec},{effects}");
    }
    let seed = seed.to_string();
    let aggr = aggressiveness.to_string();
    json_of(&run(&[
        "sim",
        "--driver-aggressiveness",
        &aggr,
        "--track",
        s(&f.track_full),
        "--effects",
        &spec,
        "--laps",
        "3",
        "--seed",
        &seed,
        "--out",
        s(&mcap),
        "--json",
    ]));
    json_of(&run(&[
        "ingest",
        s(&mcap),
        "--track",
        s(&f.track_flat),
        "--out",
        s(&out),
        "--json",
    ]));
    out
}

fn diagnose(laps: &Path, vehicle: &Path, tag: &str) -> serde_json::Value {
    let f = fixture();
    let out = f.dir.join(format!("out_{tag}"));
    let j = json_of(&run(&[
        "diagnose",
        s(laps),
        "--track",
        s(&f.track_flat),
        "--vehicle",
        s(vehicle),
        "--out",
        s(&out),
        "--json",
    ]));
    eprintln!("{tag}: {}", j["verdict"]);
    eprintln!("{tag}: effects {}", j["effects"]);
    for r in j["rounds"].as_array().unwrap() {
        for c in r["candidates"].as_array().unwrap() {
            eprintln!(
                "{tag}: round {} {:>28} score {:>10.1} {}",
                r["round"],
                c["name"].as_str().unwrap(),
                c["score"].as_f64().unwrap_or(f64::NAN),
                c["parameters"]
            );
        }
    }
    j
}

const STATES: [&str; 3] = ["dvx", "dvy", "dyaw_rate"];

/// The plant's default magnitudes (data/effects/default.toml) and the state each effect acts
/// on most.
fn truth(effect: &str) -> (&'static str, f64, usize) {
    match effect {
        "aero_downforce" => ("cl_a", 1.2, 1),
        "aero_drag" => ("cxw", 0.25, 0),
        "rolling_resistance" => ("rx", 200.0, 0),
        "load_transfer_longitudinal" => ("h_cg", 0.5136, 2),
        "tire_load_sensitivity" => ("k_load", 0.12, 1),
        "combined_slip" => ("ellipse_exponent", 2.0, 1),
        // A 20 Hz log hardly separates the 10 ms delay from the 40 ms lag: the diagnosis fits
        // one lag with the same mean delay, tau + delay = 0.05 s, which is what is compared.
        "steering_lag" => ("tau_steer", 0.05, 2),
        "steering_offset" => ("steer_offset", 0.003, 1),
        "power_limit" => ("p_max", 200_000.0, 0),
        "tire_relaxation" => ("sigma", 0.4, 1),
        "road_grade" => ("theta", f64::NAN, 0),
        "road_bank" => ("phi", f64::NAN, 1),
        _ => unreachable!("{effect}"),
    }
}

/// The acceptance for one hidden effect.
fn check_effect(effect: &str) {
    let f = fixture();
    let data = match effect {
        // The grade is on in the nominal plant when the track has elevation.
        "road_grade" => {
            let mcap = f.dir.join("grade.mcap");
            let out = f.dir.join("grade.parquet");
            json_of(&run(&[
                "sim",
                "--track",
                s(&f.track_full),
                "--effects",
                "none,-power_limit",
                "--laps",
                "3",
                "--out",
                s(&mcap),
                "--json",
            ]));
            json_of(&run(&[
                "ingest",
                s(&mcap),
                "--track",
                s(&f.track_flat),
                "--out",
                s(&out),
                "--json",
            ]));
            out
        }
        // The baseline driver plans with the nominal friction circle: with the friction
        // ellipse it leaves the half-scale track at 0.8, 0.7 and 0.6 of the limit (braking
        // into the hairpin at s = 600 m), so it drives at 0.5.
        "combined_slip" => laps_at(effect, effect, 0, 0.5),
        e => laps(e, e, 0),
    };
    let j = diagnose(&data, &f.vehicle, effect);
    let found = j["effects"].as_array().unwrap();
    assert!(!found.is_empty(), "{effect}: nothing found");
    assert_eq!(found[0]["name"], effect, "{effect}: found {}", j["effects"]);
    let (param, tv, state) = truth(effect);
    let rel = if tv.is_finite() {
        let mut v = found[0]["parameters"][param].as_f64().unwrap();
        if effect == "steering_lag" {
            v += found[0]["parameters"]["delay"].as_f64().unwrap();
        }
        (v - tv).abs() / tv.abs()
    } else {
        // Profiles: RMS difference from the track's own profile along the track (every
        // metre, so wherever the knots are), relative to its RMS.
        let track = Track::from_csv(&f.track_full).unwrap();
        let v = VehicleParams::load(Path::new(j["vehicle"].as_str().unwrap())).unwrap();
        let p = if effect == "road_grade" {
            v.effects.road_grade.unwrap().profile
        } else {
            v.effects.road_bank.unwrap().profile
        };
        let (mut e2, mut t2) = (0.0, 0.0);
        for sk in (0..p.length_m.floor() as usize).map(|i| i as f64) {
            let vk = p.eval(sk);
            let t = if effect == "road_grade" {
                track.grade_rad(sk)
            } else {
                track.bank_rad(sk)
            };
            e2 += (vk - t).powi(2);
            t2 += t * t;
        }
        (e2 / t2).sqrt()
    };
    let st = STATES[state];
    let before = j["gap_before"][st].as_f64().unwrap();
    let after = j["gap_after"][st].as_f64().unwrap();
    eprintln!(
        "{effect}: magnitude error {:.1} %, {st} gap {before:.4e} -> {after:.4e} ({:.0} % less)",
        100.0 * rel,
        100.0 * (1.0 - after / before)
    );
    // The acceptance: magnitude within 25 %, affected state's held-out RMS halved.
    assert!(
        rel <= 0.25,
        "{effect}: magnitude off by {:.1} %",
        100.0 * rel
    );
    assert!(
        after <= 0.5 * before,
        "{effect}: {st} {before} -> {after} (less than halved)"
    );
}

#[test]
fn hidden_aero_downforce() {
    check_effect("aero_downforce");
}
#[test]
fn hidden_aero_drag() {
    check_effect("aero_drag");
}
#[test]
fn hidden_rolling_resistance() {
    check_effect("rolling_resistance");
}
#[test]
fn hidden_road_grade() {
    check_effect("road_grade");
}
#[test]
fn hidden_road_bank() {
    check_effect("road_bank");
}
#[test]
fn hidden_load_transfer_longitudinal() {
    check_effect("load_transfer_longitudinal");
}
#[test]
fn hidden_tire_load_sensitivity() {
    check_effect("tire_load_sensitivity");
}
#[test]
fn hidden_combined_slip() {
    check_effect("combined_slip");
}
#[test]
fn hidden_steering_lag() {
    check_effect("steering_lag");
}
#[test]
fn hidden_steering_offset() {
    check_effect("steering_offset");
}
#[test]
fn hidden_power_limit() {
    check_effect("power_limit");
}
#[test]
fn hidden_tire_relaxation() {
    check_effect("tire_relaxation");
}

/// Laps of the nominal plant (no noise): shared by the parameter-error test and the report
/// checks.
fn null_laps() -> &'static PathBuf {
    static L: OnceLock<PathBuf> = OnceLock::new();
    L.get_or_init(|| laps("null", "", 0))
}

/// Also the "LAPS: a lap table or any log ingest reads": this diagnosis is given the
/// simulator's MCAP itself, which it ingests on the fly (the other tests give lap tables).
#[test]
fn null_laps_give_none_and_a_report_with_its_figures() {
    let f = fixture();
    null_laps();
    let j = diagnose(&f.dir.join("null.mcap"), &f.vehicle, "null");
    assert_eq!(j["input"], "log");
    assert!(
        j["laps_train"].as_array().unwrap().len() + j["laps_holdout"].as_array().unwrap().len()
            >= 2,
        "{} {}",
        j["laps_train"],
        j["laps_holdout"]
    );
    assert_eq!(
        j["effects"].as_array().unwrap().len(),
        0,
        "{}",
        j["effects"]
    );
    for st in STATES {
        assert!(j["gap_before"][st].is_number() && j["gap_after"][st].is_number());
    }
    let out = f.dir.join("out_null");
    let md = std::fs::read_to_string(out.join("diagnose.md")).unwrap();
    assert!(md.contains("`none`"), "{md}");
    for fig in [
        "map_before.png",
        "map_before.json",
        "along_s_dvy.png",
        "dvy_vs_abs_ay_m_s2.png",
    ] {
        assert!(out.join(fig).exists(), "{fig}");
    }
    assert!(VehicleParams::load(&out.join("vehicle.toml")).is_ok());
}

/// Yaw inertia 20 % high in the vehicle file, nothing missing: the nominal identification
/// corrects it and no effect is named.
#[test]
fn parameter_error_only_is_corrected_not_named() {
    let f = fixture();
    let mut v = nominal();
    v.chassis.izz_kg_m2 *= 1.2;
    let path = f.dir.join("izz_off.toml");
    v.save(&path).unwrap();
    let j = diagnose(null_laps(), &path, "izz");
    assert_eq!(
        j["effects"].as_array().unwrap().len(),
        0,
        "{}",
        j["effects"]
    );
    let izz = j["nominal"]["izz"]["value"].as_f64().unwrap();
    let tv = nominal().chassis.izz_kg_m2;
    // The sysid acceptance on plant laps (issue #4): within 3 %.
    assert!((izz - tv).abs() < 0.03 * tv, "izz {izz} vs {tv}");
}

#[test]
fn two_hidden_effects_are_both_found() {
    let f = fixture();
    let data = laps("two", "aero_downforce,power_limit", 0);
    let j = diagnose(&data, &f.vehicle, "two");
    let names: Vec<&str> = j["effects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["name"].as_str().unwrap())
        .collect();
    assert!(
        names.contains(&"aero_downforce") && names.contains(&"power_limit"),
        "{names:?}"
    );
}

/// The null test: plant laps with sensor noise (the only seeded randomness of the
/// plant once the effects are off) and nothing hidden give `none` on at least 19 of 20 seeds.
/// Twenty diagnoses take several minutes in the debug profile: run with `--ignored`.
#[test]
#[ignore = "20 diagnoses: several minutes; run with --ignored"]
fn null_gives_none_on_19_of_20_seeds() {
    let f = fixture();
    let mut found = Vec::new();
    for seed in 0..20u64 {
        let data = laps(&format!("noise{seed}"), "sensor_noise", seed);
        let j = diagnose(&data, &f.vehicle, &format!("noise{seed}"));
        let n = j["effects"].as_array().unwrap().len();
        if n > 0 {
            found.push((seed, j["effects"].to_string()));
        }
    }
    eprintln!("seeds with a spurious effect: {found:?}");
    assert!(found.len() <= 1, "{found:?}");
}

/// The real IAC AV-21 log, given as the CSV log with its column map: runs and writes a
/// report; what it finds is printed, not asserted.
#[test]
fn iac_log_runs_and_writes_a_report() {
    let f = fixture();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let csv = shared().join("realdata/Putnam_park2023_run4_2.csv");
    let track = root.join("tests/data/putnam_park.csv");
    // Mass and geometry from ../shared/realdata/README.md (as in tests/cli/resid.rs).
    let mut v = nominal();
    v.name = "Dallara AV-21 (IAC)".into();
    v.chassis.mass_kg = 790.0;
    v.chassis.lf_m = 1.248;
    v.chassis.lr_m = 1.7328;
    v.chassis.izz_kg_m2 = 1000.0;
    let veh = f.dir.join("iac.toml");
    v.save(&veh).unwrap();
    let out = f.dir.join("out_iac");
    // The CSV log itself, with its column map: diagnose ingests it.
    let r = run(&[
        "diagnose",
        s(&csv),
        "--columns",
        s(&root.join("data/columns/iac_putnam.toml")),
        "--allow-partial",
        "--track",
        s(&track),
        "--vehicle",
        s(&veh),
        "--out",
        s(&out),
        "--json",
    ]);
    let j = json_of(&r);
    eprintln!("IAC: {}\nIAC effects: {}", j["verdict"], j["effects"]);
    assert_eq!(j["input"], "log");
    assert!(out.join("diagnose.md").exists());
    assert!(VehicleParams::load(&out.join("vehicle.toml")).is_ok());
}

#[test]
fn bad_inputs_name_the_problem_and_write_nothing() {
    let f = fixture();
    let out = f.dir.join("out_bad");
    let r = run(&[
        "diagnose",
        s(&f.dir.join("missing.parquet")),
        "--out",
        s(&out),
    ]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("missing.parquet"), "{}", r.stderr);
    // The cause is named once (the file error shows it and also returns it as its source).
    assert_eq!(r.stderr.matches("No such file").count(), 1, "{}", r.stderr);
    assert!(!out.exists());
    let r = run(&[
        "diagnose",
        s(null_laps()),
        "--track",
        s(&f.track_flat),
        "--candidates",
        "aero_lift",
        "--out",
        s(&out),
    ]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("aero_lift") && r.stderr.contains("aero_downforce"),
        "{}",
        r.stderr
    );
    assert!(!out.exists());
}
