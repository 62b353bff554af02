use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::*;

/// Smooth, autocorrelated unit-variance signal per lap (AR(1), phi = 0.98: neighbouring
/// samples are nearly equal, as within a corner).
fn ar1(n: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let d = Normal::new(0.0, 1.0).unwrap();
    let phi: f64 = 0.98;
    let s = (1.0 - phi * phi).sqrt();
    let mut v = Vec::with_capacity(n);
    let mut x = d.sample(rng);
    for _ in 0..n {
        x = phi * x + s * d.sample(rng);
        v.push(x);
    }
    v
}

/// Ten laps of candidates; `twin_of` gets a 0.99-correlated twin named `yaw_rate`. The
/// residual `dvy` is `1.5 tanh(vy) + 0.8 steer^2` plus noise; `dyaw_rate` is
/// `0.6 vy - 0.5 steer` plus noise.
fn synthetic(twin_of: &str, seed: u64) -> FeatureInput {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let d = Normal::new(0.0, 1.0).unwrap();
    let laps = 10;
    let per = 800;
    let n = laps * per;
    let mut lap = Vec::new();
    for l in 0..laps {
        lap.extend(std::iter::repeat_n(l as i32 + 1, per));
    }
    let col =
        |rng: &mut ChaCha8Rng| -> Vec<f64> { (0..laps).flat_map(|_| ar1(per, rng)).collect() };
    let vx = col(&mut rng);
    let common = col(&mut rng);
    // vy and steer share a common component (closed-loop data are correlated): r = 0.5.
    let vy: Vec<f64> = col(&mut rng)
        .iter()
        .zip(&common)
        .map(|(a, c)| (a + c) / 2f64.sqrt())
        .collect();
    let steer: Vec<f64> = col(&mut rng)
        .iter()
        .zip(&common)
        .map(|(a, c)| (a + c) / 2f64.sqrt())
        .collect();
    let accel = col(&mut rng);
    let steer_rate = col(&mut rng);
    let accel_rate = col(&mut rng);
    let base = if twin_of == "vy" { &vy } else { &steer };
    // Twin: rho x + sqrt(1 - rho^2) e with rho = 0.99.
    let twin: Vec<f64> = base
        .iter()
        .map(|b| 0.99 * b + (1.0 - 0.99f64 * 0.99).sqrt() * d.sample(&mut rng))
        .collect();
    let dvy: Vec<f64> = (0..n)
        .map(|i| 1.5 * vy[i].tanh() + 0.8 * steer[i] * steer[i] + 0.3 * d.sample(&mut rng))
        .collect();
    let dr: Vec<f64> = (0..n)
        .map(|i| 0.6 * vy[i] - 0.5 * steer[i] + 0.3 * d.sample(&mut rng))
        .collect();
    let zeros = |rng: &mut ChaCha8Rng| (0..n).map(|_| d.sample(rng)).collect::<Vec<f64>>();
    FeatureInput {
        lap,
        candidates: vec![
            ("vx".into(), vx),
            ("vy".into(), vy),
            ("yaw_rate".into(), twin),
            ("steer".into(), steer),
            ("accel_cmd".into(), accel),
            ("steer_rate".into(), steer_rate),
            ("accel_cmd_rate".into(), accel_rate),
        ],
        targets: vec![
            ("dvx".into(), zeros(&mut rng)),
            ("dvy".into(), dvy),
            ("dyaw_rate".into(), dr),
        ],
    }
}

fn quick() -> FeatureConfig {
    FeatureConfig {
        bootstrap: 60,
        dcor_max_samples: 300,
        ..Default::default()
    }
}

fn sorted(v: &[String]) -> Vec<String> {
    let mut v = v.to_vec();
    v.sort();
    v
}

#[test]
fn the_two_true_features_are_selected_despite_a_twin_of_steer() {
    let input = synthetic("steer", 11);
    let r = compute(&input, &quick()).unwrap();
    assert_eq!(
        sorted(&r.joint.selected),
        vec!["steer", "vy"],
        "{:#?}",
        r.joint
    );
    let c = &r.collinearity;
    let i = c.features.iter().position(|f| f == "yaw_rate").unwrap();
    let j = c.features.iter().position(|f| f == "steer").unwrap();
    // The twin is there: r = 0.99 up to sampling error (sd ~ (1 - r^2)/sqrt(n_eff) ~ 1e-3).
    assert!(
        (c.correlation[i][j] - 0.99).abs() < 0.005,
        "{}",
        c.correlation[i][j]
    );
    assert!(c.vif[i] > 20.0 && c.vif[j] > 20.0, "{:?}", c.vif);
    // Per target: dvy depends on vy and steer^2, dyaw_rate on vy and steer.
    for sel in &r.per_target {
        if sel.targets[0] == "dvy" || sel.targets[0] == "dyaw_rate" {
            assert_eq!(sorted(&sel.selected), vec!["steer", "vy"], "{sel:#?}");
        }
    }
    // The paper's set includes the twin: not reproduced, and the reason names the twin.
    assert!(!r.paper.reproduced);
    assert_eq!(r.paper.missing.len(), 1);
    assert_eq!(r.paper.missing[0].feature, "yaw_rate");
    let (closest, corr) = r.paper.missing[0].closest_selected.clone().unwrap();
    assert_eq!(closest, "steer");
    assert!(corr > 0.98);
    assert!(
        r.paper.explanation.contains("yaw_rate"),
        "{}",
        r.paper.explanation
    );
}

#[test]
fn the_two_true_features_are_selected_despite_a_twin_of_vy() {
    let input = synthetic("vy", 12);
    let r = compute(&input, &quick()).unwrap();
    assert_eq!(
        sorted(&r.joint.selected),
        vec!["steer", "vy"],
        "{:#?}",
        r.joint
    );
}

#[test]
fn intervals_cover_zero_for_an_unrelated_feature_and_not_for_a_related_one() {
    let input = synthetic("steer", 13);
    let r = compute(&input, &quick()).unwrap();
    let get = |t: &str, f: &str| {
        r.scores
            .iter()
            .find(|s| s.target == t && s.feature == f)
            .unwrap()
            .clone()
    };
    let unrelated = get("dyaw_rate", "accel_cmd_rate");
    assert!(
        unrelated.pearson.lo < 0.0 && unrelated.pearson.hi > 0.0,
        "{unrelated:?}"
    );
    let related = get("dyaw_rate", "vy");
    assert!(related.pearson.lo > 0.3, "{related:?}");
    // dvy ~ steer^2 is invisible to Pearson (symmetric) but not to distance correlation.
    let sq = get("dvy", "steer");
    assert!(sq.dcor.value > sq.pearson.value.abs() + 0.1, "{sq:?}");
    assert!(sq.dcor.lo > 0.2, "{sq:?}");
    // With ten laps the blocks are laps.
    assert_eq!(r.block_kind, bootstrap::BlockKind::Lap);
    assert_eq!(r.blocks, 10);
}

#[test]
fn too_few_rows_says_how_many_are_needed() {
    let mut input = synthetic("steer", 14);
    input.lap.truncate(100);
    for (_, v) in input.candidates.iter_mut().chain(input.targets.iter_mut()) {
        v.truncate(100);
    }
    let e = compute(&input, &quick()).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("need at least 700"), "{msg}");
}

#[test]
fn replicate_counts_outside_20_to_10000_are_refused_by_name() {
    for n in [5, 1_000_000] {
        let c = FeatureConfig {
            bootstrap: n,
            ..FeatureConfig::default()
        };
        let e = c.validate().unwrap_err();
        assert!(
            matches!(&e, FeatureError::InvalidConfig { name, .. } if name == "bootstrap"),
            "{e}"
        );
    }
    let c = FeatureConfig {
        bootstrap: 10_000,
        ..FeatureConfig::default()
    };
    assert!(c.validate().is_ok());
}
