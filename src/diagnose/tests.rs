//! Known answers: the model's own laps have zero residuals; the score is the BIC difference;
//! an effect hidden in the model's own laps is found with its magnitude.

use std::sync::OnceLock;

use super::eval;
use super::*;
use crate::residual::LapData;
use crate::residual::synthetic::{SyntheticConfig, generate};
use crate::track::Track;
use crate::vehicle::{Model, SteeringOffset, VehicleParams};

/// The built-in circuit at half scale (2.25 km): short laps for fast tests.
fn half_track() -> &'static Track {
    static T: OnceLock<Track> = OnceLock::new();
    T.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let text = include_str!("../../data/tracks/pitwall-ring.csv");
        let mut out = String::from("# x_m,y_m,w_tr_right_m,w_tr_left_m\n");
        for line in text.lines().filter(|l| !l.starts_with('#')) {
            let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            out.push_str(&format!(
                "{},{},{},{}\n",
                v[0] * 0.5,
                v[1] * 0.5,
                v[2],
                v[3]
            ));
        }
        let p = dir.path().join("half.csv");
        std::fs::write(&p, out).unwrap();
        Track::from_csv(&p).unwrap()
    })
}

fn nominal() -> VehicleParams {
    let mut v = VehicleParams::builtin_default();
    v.effects = Default::default();
    v
}

/// Two laps of the model itself with a steering offset of 0.003 rad (exact derivatives).
fn offset_laps() -> &'static (VehicleParams, LapData) {
    static D: OnceLock<(VehicleParams, LapData)> = OnceLock::new();
    D.get_or_init(|| {
        let mut truth = nominal();
        truth.effects.steering_offset = Some(SteeringOffset {
            steer_offset: 0.003,
        });
        let cfg = SyntheticConfig {
            laps: 2,
            ..Default::default()
        };
        let d = generate(&truth, half_track(), &cfg, None);
        (truth, d)
    })
}

#[test]
fn the_models_own_laps_have_zero_equation_and_simulation_error() {
    let (truth, d) = offset_laps();
    let mask: Vec<bool> = d.x.iter().map(|x| x[0] >= 5.0).collect();
    let m = Model::new(truth);
    let eq = eval::rms(&eval::residuals(d, &m, &mask));
    // The generator records f(x, u) itself: round-off only.
    assert!(eq.iter().all(|&v| v < 1e-9), "{eq:?}");
    let sim = eval::rms(&eval::sim_residuals(d, &m, &mask, 20));
    // Same model, same held inputs; RK4 at 10 ms against the generator's 5 ms substeps over
    // 1 s windows: O(h^4) differences, far below 1e-5 m/s.
    assert!(sim.iter().all(|&v| v < 1e-5), "{sim:?}");
    // The nominal model (no offset) is measurably wrong on the same laps.
    let wrong = eval::rms(&eval::sim_residuals(d, &Model::new(&nominal()), &mask, 20));
    assert!(wrong[1] > 100.0 * sim[1].max(1e-9), "{wrong:?}");
}

#[test]
fn the_score_is_the_bic_difference_of_the_held_out_fit() {
    // Alternating signs: no autocorrelation, N_eff = N.
    let n = 400;
    let base: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            let s = if i % 2 == 0 { 2.0 } else { -2.0 };
            [s, s, s]
        })
        .collect();
    let cand: Vec<[f64; 3]> = base.iter().map(|r| [r[0] / 2.0, r[1], r[2]]).collect();
    let (gain, score, n_eff, explained) = search::score_of(&eval::sse(&base), &cand, 2);
    assert!((n_eff - n as f64).abs() < 1e-9, "{n_eff}");
    // 2 ln LR = N ln(SSE_b / SSE_c) = 400 ln 4 on the first state, 0 on the others.
    assert!((gain - 400.0 * 4f64.ln()).abs() < 1e-9, "{gain}");
    assert!((score - (gain - 2.0 * 400f64.ln())).abs() < 1e-9, "{score}");
    assert!((explained[0] - 0.75).abs() < 1e-12 && explained[1].abs() < 1e-12);
}

#[test]
fn a_steering_offset_hidden_in_the_models_own_laps_is_found_with_its_magnitude() {
    let (_, d) = offset_laps();
    let mut cfg = DiagnoseConfig::new(half_track().length_m());
    // Three candidates that all act on the lateral balance keep the test short.
    cfg.candidates = vec![Effect::SteeringOffset, Effect::RoadBank, Effect::AeroDrag];
    cfg.max_effects = 2;
    let r = diagnose(d, &nominal(), &cfg, &|_| {}).unwrap();
    assert!(!r.effects.is_empty(), "{:#?}", r.rounds);
    assert_eq!(r.effects[0].name, "steering_offset");
    let v = r.effects[0].parameters["steer_offset"];
    // Exact derivatives and no noise: only the nominal parameters' trade-off with the offset
    // (both shift the lateral balance) moves it; 2 % of 0.003 rad is 0.06 mrad.
    assert!((v - 0.003).abs() < 0.02 * 0.003, "{v}");
    assert!(
        r.sim_gap_after[1] < 0.1 * r.sim_gap_before[1],
        "{:?}",
        r.sim_gap_after
    );
}
