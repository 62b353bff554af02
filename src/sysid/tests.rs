use super::*;
use crate::residual::synthetic::{SyntheticConfig, generate};
use crate::residual::{LapData, ResidualConfig};
use crate::track::Track;
use crate::vehicle::{Model, VehicleParams};

/// The true vehicle: the built-in one with every effect off and non-zero Pacejka E (so that
/// a relative error of E means something).
fn truth() -> VehicleParams {
    let mut v = VehicleParams::builtin_default();
    v.effects = Default::default();
    v.tire.front.e = 0.3;
    v.tire.rear.e = -0.4;
    v
}

/// Every free parameter moved by 30 % (C downwards: it must stay below 2).
fn perturbed(v: &VehicleParams) -> VehicleParams {
    let mut p = v.clone();
    p.chassis.izz_kg_m2 *= 1.3;
    p.tire.front.b *= 0.7;
    p.tire.front.c *= 0.7;
    p.tire.front.e *= 1.3;
    p.tire.front.mu *= 1.3;
    p.tire.rear.b *= 1.3;
    p.tire.rear.c *= 0.7;
    p.tire.rear.e *= 0.7;
    p.tire.rear.mu *= 0.7;
    p.aero.cxw_kg_per_m *= 1.3;
    p.resistance.rx_n *= 0.7;
    p
}

/// Laps beyond the grip limit (the speed profile asks for 1.05 mu g: the understeering car
/// runs wide with the front tyres past their peak, so the whole front curve is seen), with a
/// lateral dither, and optional noise: that of a good state estimate and of Savitzky-Golay
/// derivatives.
fn laps(v: &VehicleParams, laps: usize, seed: u64, noise: bool) -> LapData {
    let (state_noise, derivative_noise) = if noise {
        (
            [0.005, 0.002, 0.0005, 0.0005, 0.005, 0.005],
            [0.02, 0.02, 0.005, 0.001, 0.01, 0.01],
        )
    } else {
        ([0.0; 6], [0.0; 6])
    };
    let cfg = SyntheticConfig {
        laps,
        grip_fraction: 1.05,
        dither_m_s2: 1.5,
        state_noise,
        derivative_noise,
        seed,
        ..Default::default()
    };
    generate(v, &Track::builtin_default(), &cfg, None)
}

fn noisy_laps(v: &VehicleParams, n: usize, seed: u64) -> LapData {
    laps(v, n, seed, true)
}

/// True value and relative error (absolute for a parameter whose true value is 0).
fn error_of(e: &ParamEstimate, truth: &VehicleParams) -> (f64, f64) {
    let id = ParamId::ALL.iter().find(|p| p.name() == e.name).unwrap();
    let t = id
        .get(&crate::vehicle::ModelParams::from_vehicle(truth))
        .unwrap();
    (t, (e.value - t).abs() / t.abs().max(1e-12))
}

fn print(r: &SysidResult, truth: &VehicleParams) {
    for e in &r.parameters {
        let (t, rel) = error_of(e, truth);
        eprintln!(
            "{:>9}: true {:>10.5} start {:>10.5} fit {:>10.5} +- {:.2e} (error {:.3} %)",
            e.name,
            t,
            e.initial,
            e.value,
            e.std_err,
            100.0 * rel
        );
    }
    eprintln!(
        "rms before {:?}\nrms after  {:?}\nwarnings {:#?}",
        r.rms_before, r.rms_after, r.warnings
    );
}

#[test]
fn recovers_every_parameter_from_noise_free_laps_and_30_percent_off() {
    let truth = truth();
    let data = laps(&truth, 3, 7, false);
    let free = parse_free(DEFAULT_FREE).unwrap();
    // Equation error alone: exact derivatives make it exact (the refinement integrates with
    // its own step, see `shooting_refinement_keeps_a_noise_free_fit_at_the_truth`).
    let cfg = SysidConfig {
        shooting: None,
        ..Default::default()
    };
    let r = identify(&data, &perturbed(&truth), &free, &cfg).unwrap();
    print(&r, &truth);
    assert!(r.converged);
    assert!(r.identifiability.identifiable);
    for e in &r.parameters {
        let (t, rel) = error_of(e, &truth);
        // Noise-free data from the model itself: the minimum is the truth, and the solver
        // stops at a relative step of 1e-8; 1e-6 leaves room for the conditioning.
        assert!(rel < 1e-6, "{}: {} vs {t}", e.name, e.value);
    }
    for j in 0..3 {
        // Zero residual at the truth: round-off of derivatives of size 1-10.
        assert!(r.rms_after[j] < 1e-8, "state {j}: {}", r.rms_after[j]);
        assert!(r.rms_before[j] > 1e-2, "state {j}: the start was not off");
    }
}

#[test]
fn with_noise_recovers_the_parameters_and_reaches_the_noise_floor() {
    let truth = truth();
    let data = noisy_laps(&truth, 3, 7);
    let free = parse_free(DEFAULT_FREE).unwrap();
    // The derivative columns here are exact plus white noise (no smoothing), the case the
    // equation error is unbiased for; the refinement's pinned noisy nodes would only add
    // correlated errors.
    let cfg = SysidConfig {
        shooting: None,
        ..Default::default()
    };
    let r = identify(&data, &perturbed(&truth), &free, &cfg).unwrap();
    print(&r, &truth);
    assert!(r.converged, "{:#?}", r.warnings);
    let mut failures = Vec::new();
    for e in &r.parameters {
        let (t, rel) = error_of(e, &truth);
        // Yaw inertia and peak friction are determined to well below 1 % by these data: the
        // issue's 3 %. The tyre shape factors B, C, E are only as well determined as the data
        // allow: within 3 % or within three of their standard errors, whichever is larger.
        let tol = if matches!(e.name.as_str(), "izz" | "front_mu" | "rear_mu") {
            0.03
        } else if e.name.starts_with("front_") || e.name.starts_with("rear_") {
            (3.0 * e.std_err / t.abs()).max(0.03)
        } else {
            continue;
        };
        if rel >= tol {
            failures.push(format!(
                "{}: {} vs {t} ({:.2} % > {:.2} %)",
                e.name,
                e.value,
                100.0 * rel,
                100.0 * tol
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
    // The noise floor: the residual RMS of the true parameters on the same held-out rows.
    let held: Vec<usize> = (0..data.len())
        .filter(|&i| r.laps_holdout.contains(&data.lap[i]) && data.x[i][0] >= 5.0)
        .collect();
    let floor = crate::residual::compute(
        &data.select(&held),
        &Model::new(&truth),
        &ResidualConfig {
            min_speed_m_s: 5.0,
            ..Default::default()
        },
    )
    .unwrap();
    for j in 0..3 {
        let v = &floor.set.plan[j];
        let f = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        // Parameter errors of a few standard errors add O(n / N) = 11 / 4000 of the noise
        // variance; 2 % above the floor covers that and the edge rows the residual
        // computation drops.
        assert!(
            r.rms_after[j] < 1.02 * f,
            "state {j}: {} vs floor {f}",
            r.rms_after[j]
        );
        assert!(
            r.rms_before[j] > 2.0 * f,
            "state {j}: the start was not off"
        );
    }
    assert_eq!(r.laps_holdout, vec![3]);
    let rp = r.replay.as_ref().unwrap();
    // The identified model replays the held-out lap's first 5 s better than the start.
    assert!(rp.rms_5s_identified[2] < rp.rms_5s_initial[2], "{rp:?}");
}

#[test]
fn mild_laps_do_not_determine_the_front_tyre_shape_and_say_so() {
    let truth = truth();
    let cfg = SyntheticConfig {
        laps: 3,
        grip_fraction: 0.8,
        state_noise: [0.005, 0.002, 0.0005, 0.0005, 0.005, 0.005],
        derivative_noise: [0.02, 0.02, 0.005, 0.001, 0.01, 0.01],
        seed: 7,
        ..Default::default()
    };
    let data = generate(&truth, &Track::builtin_default(), &cfg, None);
    let free = parse_free(DEFAULT_FREE).unwrap();
    let cfg = SysidConfig {
        shooting: None,
        ..Default::default()
    };
    let r = identify(&data, &truth, &free, &cfg).unwrap();
    print(&r, &truth);
    // Below 0.8 mu g the front slip stays under half its peak value: B, C and E trade off.
    let names: Vec<&str> = r
        .identifiability
        .weakest
        .iter()
        .map(|(n, _)| n.as_str())
        .collect();
    assert!(
        names.contains(&"front_e") && names.contains(&"front_c"),
        "{names:?}"
    );
    assert!(
        r.warnings.iter().any(|w| w.contains("front_e")),
        "{:#?}",
        r.warnings
    );
}

/// Straight-line running: accelerating and coasting, no steering.
fn straight_line(v: &VehicleParams) -> LapData {
    let model = Model::new(v);
    let road = crate::vehicle::ConstantRoad::default();
    let mut d = LapData {
        path: "<straight>".into(),
        ..Default::default()
    };
    let mut x = [20.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let dt = 0.05;
    for k in 0..2400 {
        let t = k as f64 * dt;
        let ax = if (t / 20.0).floor() as i64 % 2 == 0 {
            2.5
        } else {
            -0.3
        };
        let u = [0.0, ax];
        let f = model.f(&road, &x, &u);
        d.t_s.push(t);
        d.lap.push((t / 40.0).floor() as i32 + 1);
        d.lap_complete.push(true);
        d.s_m.push(x[5]);
        d.x.push(x);
        d.xdot.push(f);
        d.steer_rad.push(0.0);
        d.accel_cmd_m_s2.push(ax);
        d.kappa_1_m.push(0.0);
        d.grade_rad.push(0.0);
        d.source_file.push("straight".into());
        for _ in 0..10 {
            x = crate::sysid::problem::rk4_step(
                &model,
                &model.params,
                &crate::residual::SampledRoad::new(&[0.0], &[0.0], &[0.0]),
                &x,
                &u,
                None,
                dt / 10.0,
            );
        }
    }
    d.assign_segments();
    d
}

#[test]
fn straight_line_data_do_not_identify_the_tyres_and_say_so() {
    let truth = truth();
    let data = straight_line(&truth);
    let mut start = truth.clone();
    start.aero.cxw_kg_per_m *= 1.2;
    start.resistance.rx_n *= 0.8;
    let free = parse_free("cxw,rx,front_b").unwrap();
    let cfg = SysidConfig {
        shooting: None,
        ..Default::default()
    };
    let r = identify(&data, &start, &free, &cfg).unwrap();
    assert!(!r.identifiability.identifiable);
    assert_eq!(
        r.identifiability.weakest.len(),
        1,
        "{:?}",
        r.identifiability.weakest
    );
    assert_eq!(r.identifiability.weakest[0].0, "front_b");
    assert!(
        r.warnings
            .iter()
            .any(|w| w.contains("front_b") && w.contains("not identifiable")),
        "{:?}",
        r.warnings
    );
    // Drag and rolling resistance are seen and recovered (noise-free: to solver tolerance).
    let cxw = r.parameters.iter().find(|p| p.name == "cxw").unwrap();
    let rx = r.parameters.iter().find(|p| p.name == "rx").unwrap();
    assert!(
        (cxw.value / truth.aero.cxw_kg_per_m - 1.0).abs() < 1e-6,
        "{cxw:?}"
    );
    assert!(
        (rx.value / truth.resistance.rx_n - 1.0).abs() < 1e-6,
        "{rx:?}"
    );
}

#[test]
fn a_fit_stopped_early_reports_non_convergence_and_keeps_the_best_point() {
    let truth = truth();
    let data = noisy_laps(&truth, 2, 3);
    let start = perturbed(&truth);
    let free = parse_free(DEFAULT_FREE).unwrap();
    let cfg = SysidConfig {
        max_iters: 1,
        reweight_passes: 0,
        shooting: None,
        ..Default::default()
    };
    let r = identify(&data, &start, &free, &cfg).unwrap();
    assert!(!r.converged);
    assert!(
        r.warnings.iter().any(|w| w.contains("did not converge")),
        "{:?}",
        r.warnings
    );
    let st = &r.stages[0];
    assert_eq!(st.iterations, 1);
    assert!(st.cost_best < st.cost_start);
}

#[test]
fn too_few_samples_says_how_many_are_needed() {
    let truth = truth();
    let data = noisy_laps(&truth, 1, 5);
    let short = data.select(&(500..600).collect::<Vec<_>>());
    let free = parse_free(DEFAULT_FREE).unwrap();
    let e = identify(&short, &truth, &free, &SysidConfig::default()).unwrap_err();
    let msg = e.to_string();
    // 11 free parameters x 20 samples each.
    assert!(msg.contains("at least 220"), "{msg}");
    assert!(
        matches!(e, SysidError::TooFewSamples { have: 100, .. }),
        "{e}"
    );
}

#[test]
fn bad_holdout_and_missing_effects_are_errors() {
    let truth = truth();
    let data = noisy_laps(&truth, 1, 5);
    let free = parse_free("izz").unwrap();
    let cfg = SysidConfig {
        holdout: Holdout::Laps(vec![7]),
        ..Default::default()
    };
    let e = identify(&data, &truth, &free, &cfg).unwrap_err();
    assert!(e.to_string().contains("lap 7"), "{e}");
    let e = identify(&data, &truth, &[ParamId::ClA], &SysidConfig::default()).unwrap_err();
    assert!(e.to_string().contains("aero_downforce"), "{e}");
}

#[test]
fn identified_vehicle_file_round_trips_with_provenance() {
    let truth = truth();
    let data = noisy_laps(&truth, 2, 9);
    let free = parse_free("izz,cxw").unwrap();
    let cfg = SysidConfig {
        shooting: None,
        ..Default::default()
    };
    let r = identify(&data, &perturbed(&truth), &free, &cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let laps = dir.path().join("laps.parquet");
    std::fs::write(&laps, b"stand-in").unwrap();
    let v = io::identified_vehicle(&r, &[&laps], &cfg);
    let out = dir.path().join("identified.toml");
    io::write_vehicle(&out, &v).unwrap();
    let back = VehicleParams::load(&out).unwrap();
    assert_eq!(back.chassis.izz_kg_m2, r.parameters[0].value);
    let prov = back.provenance.unwrap();
    assert_eq!(prov["schema"].as_str(), Some("pitwall.sysid"));
    assert!(prov["parameters"]["izz"]["std_err"].as_float().unwrap() > 0.0);
    assert_eq!(
        back.header.inputs[0].sha256,
        crate::artefact::sha256_bytes(b"stand-in")
    );
}

#[test]
fn shooting_refinement_keeps_a_noise_free_fit_at_the_truth() {
    let truth = truth();
    let data = laps(&truth, 2, 7, false);
    let free = parse_free(DEFAULT_FREE).unwrap();
    let cfg = SysidConfig {
        shooting: Some(ShootingConfig {
            horizon_s: 1.0,
            max_iters: 30,
            window_stride: 1,
        }),
        ..Default::default()
    };
    let r = identify(&data, &perturbed(&truth), &free, &cfg).unwrap();
    print(&r, &truth);
    assert_eq!(r.stages.last().unwrap().stage, "multiple_shooting");
    assert!(r.converged);
    for e in &r.parameters {
        let (t, rel) = error_of(e, &truth);
        // The refinement integrates with RK4 at 10 ms where the data were made at 5 ms: its
        // integration error (~1e-7 of the state over a 1 s window) moves the minimum by far
        // less than 0.1 %.
        assert!(rel < 1e-3, "{}: {} vs {t}", e.name, e.value);
    }
}
