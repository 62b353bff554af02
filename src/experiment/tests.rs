//! The experiment end to end on a short configuration (a 1 km oval, 2 iterations, small
//! GP subsets, a capped nominal solve): data-set growth, GP refits and warm starts, resume,
//! reports. One uninterrupted run is shared by the tests that only read it.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use super::store::{self, IterationMetrics, Store};
use super::*;
use crate::sim::EffectsConfig;
use crate::track::Track;
use crate::vehicle::VehicleParams;

/// A counter-clockwise oval: two 150 m straights joined by R = 80 m half circles, 7 m either
/// side of the centre line (TUM CSV layout).
fn write_oval(dir: &Path) -> PathBuf {
    let (r, l, w, ds) = (80.0f64, 150.0f64, 7.0, 2.0);
    let mut pts = Vec::new();
    let n = (l / ds) as usize;
    let m = (std::f64::consts::PI * r / ds) as usize;
    for i in 0..n {
        pts.push((i as f64 * ds, -r));
    }
    for i in 0..m {
        let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / m as f64;
        pts.push((l + r * a.cos(), r * a.sin()));
    }
    for i in 0..n {
        pts.push((l - i as f64 * ds, r));
    }
    for i in 0..m {
        let a = std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / m as f64;
        pts.push((r * a.cos(), r * a.sin()));
    }
    let mut s = String::from("# x_m,y_m,w_tr_right_m,w_tr_left_m\n");
    for (x, y) in pts {
        s.push_str(&format!("{x:.6},{y:.6},{w},{w}\n"));
    }
    let p = dir.join("oval.csv");
    std::fs::write(&p, s).unwrap();
    p
}

/// The short configuration: every method, 2 iterations, 1 trial.
fn short_config() -> ExperimentConfig {
    let mut c = ExperimentConfig {
        methods: Method::ALL.to_vec(),
        iterations: 2,
        trials: 1,
        seed: 7,
        ..Default::default()
    };
    // Small hyperparameter subsets and few restarts: the tests check the bookkeeping, not
    // the fit quality (the GP module's own tests do that).
    c.gp.max_hyper = 300;
    c.gp.screen_n = 150;
    c.gp.restarts = 1;
    // The nominal solve runs to convergence, as in the experiment: from a capped solve's
    // point (constraint violation ~0.4 m on the oval) the single GP step raised the violation
    // and the planner kept its start, so GPR-Plan's plan was bitwise Non-GPR's.
    // Bitwise reproducible, so that resume can be compared exactly.
    c.threads = Some(1);
    c
}

struct Fixture {
    _dir: tempfile::TempDir,
    track_csv: PathBuf,
    out: PathBuf,
    metrics: Vec<IterationMetrics>,
}

fn run_into(track: &Track, out: &Path, config: ExperimentConfig, resume: bool) -> RunOutcome {
    let vehicle = VehicleParams::builtin_default();
    let exp = Experiment {
        track,
        vehicle: &vehicle,
        effects: EffectsConfig::real_car().resolved(&vehicle),
        config,
        store: Store::new(out),
        inputs: Vec::new(),
    };
    exp.run(resume, &mut |_| {}).unwrap()
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let track_csv = write_oval(dir.path());
        let track = Track::from_csv(&track_csv).unwrap();
        let out = dir.path().join("a");
        let r = run_into(&track, &out, short_config(), false);
        Fixture {
            _dir: dir,
            track_csv,
            out,
            metrics: r.metrics,
        }
    })
}

fn find(ms: &[IterationMetrics], method: Option<Method>, it: usize) -> &IterationMetrics {
    ms.iter()
        .find(|m| m.method == method && m.iteration == it)
        .unwrap_or_else(|| panic!("no metrics for {method:?} iteration {it}"))
}

#[test]
fn data_set_after_iteration_i_has_the_laps_of_iterations_0_to_i_of_that_method_only() {
    let f = fixture();
    let s = Store::new(&f.out);
    // 1 shared iteration 0 + 4 methods x 2 iterations.
    assert_eq!(f.metrics.len(), 1 + 4 * 2);
    let it0 = find(&f.metrics, None, 0);
    for m in Method::ALL {
        for i in 1..=2 {
            let me = find(&f.metrics, Some(m), i);
            for info in [&me.gp_plan, &me.gp_mpc].into_iter().flatten() {
                // The GP of iteration i is fitted on the data after iteration i - 1.
                let want: Vec<usize> = (0..i)
                    .filter(|&j| {
                        let mj = if j == 0 {
                            it0
                        } else {
                            find(&f.metrics, Some(m), j)
                        };
                        mj.laps_file.is_some()
                    })
                    .collect();
                assert_eq!(info.data_iterations, want, "{m:?} it {i}");
                for (src, &j) in info.data_sources.iter().zip(&info.data_iterations) {
                    let expect = s.relative(&s.laps(0, m, j));
                    assert_eq!(src, &expect, "{m:?} it {i}: lap of iteration {j}");
                    // Never a lap of another method.
                    for other in Method::ALL.iter().filter(|&&o| o != m) {
                        assert!(j == 0 || !src.contains(other.slug()), "{src}");
                    }
                }
                // Every row of those laps, nothing else: the posterior is on all points.
                let rows: Vec<usize> = info
                    .data_iterations
                    .iter()
                    .map(|&j| {
                        let mj = if j == 0 {
                            it0
                        } else {
                            find(&f.metrics, Some(m), j)
                        };
                        mj.lap_rows
                    })
                    .collect();
                assert_eq!(info.data_rows_per_lap, rows);
                assert_eq!(info.n_train, rows.iter().sum::<usize>());
                assert_eq!(info.n_hyper, info.n_train.min(300));
            }
        }
    }
    // The data set read back from the folder is the concatenation of those laps in order.
    let vehicle = VehicleParams::builtin_default();
    let track = Track::from_csv(&f.track_csv).unwrap();
    let exp = Experiment {
        track: &track,
        vehicle: &vehicle,
        effects: EffectsConfig::real_car(),
        config: short_config(),
        store: Store::new(&f.out),
        inputs: Vec::new(),
    };
    let d2 = exp.dataset(0, Method::DoubleGpr, 2).unwrap();
    let d1 = exp.dataset(0, Method::DoubleGpr, 1).unwrap();
    assert!(d2.rows.len() > d1.rows.len(), "the data grow");
    assert_eq!(
        d2.rows.features[0][..d1.rows.len()],
        d1.rows.features[0][..]
    );
    let lap1 = data::read_lap_rows(
        &s.laps(0, Method::DoubleGpr, 1),
        &vehicle,
        &exp.config.features,
        &exp.config.residual,
    )
    .unwrap();
    assert_eq!(d2.rows.plan[1][d1.rows.len()..], lap1.plan[1][..]);
    // Non-GPR's data are not Double-GPR's after iteration 0.
    let n2 = exp.dataset(0, Method::NonGpr, 2).unwrap();
    assert_eq!(
        n2.rows.features[0][..d1.rows.len()],
        d1.rows.features[0][..]
    );
    assert_ne!(n2.sources[1], d2.sources[1]);
}

#[test]
fn gps_are_refitted_every_iteration_and_warm_started_after_the_first() {
    let f = fixture();
    for m in Method::ALL {
        let a = find(&f.metrics, Some(m), 1);
        let b = find(&f.metrics, Some(m), 2);
        assert_eq!(a.gp_plan.is_some(), m.plan_gp(), "{m:?}");
        assert_eq!(a.gp_mpc.is_some(), m.mpc_gp(), "{m:?}");
        for (ia, ib) in [(&a.gp_plan, &b.gp_plan), (&a.gp_mpc, &b.gp_mpc)] {
            let (Some(ia), Some(ib)) = (ia, ib) else {
                continue;
            };
            // Iteration 1: the shared fit on iteration 0, searched from scratch.
            assert!(ia.shared && !ia.warm_started, "{m:?}");
            // Iteration 2: refitted on more data, from iteration 1's hyperparameters, into
            // the method's own file.
            assert!(ib.warm_started && !ib.shared, "{m:?}");
            assert!(ib.n_train > ia.n_train, "{m:?}");
            assert!(ib.file.contains(m.slug()), "{}", ib.file);
            assert_ne!(ia.hyperparameters, ib.hyperparameters, "{m:?}: refitted");
            // The refit's time splits into its search and its posterior, and the search ran.
            assert!(ib.hyper_evaluations > 0 && ib.hyper_seconds > 0.0, "{m:?}");
            assert!(
                ib.posterior_seconds > 0.0
                    && ib.hyper_seconds + ib.posterior_seconds <= ib.fit_seconds,
                "{m:?}: {} + {} vs {}",
                ib.hyper_seconds,
                ib.posterior_seconds,
                ib.fit_seconds
            );
            let (model, _) = crate::gp::GpModel::load_with_header(&f.out.join(&ib.file)).unwrap();
            assert_eq!(model.n_train(), ib.n_train);
        }
    }
    // Iteration 1's fits are shared: GPR-MPC and Double-GPR use the same MPC GP file.
    let g = find(&f.metrics, Some(Method::GprMpc), 1)
        .gp_mpc
        .as_ref()
        .unwrap();
    let d = find(&f.metrics, Some(Method::DoubleGpr), 1)
        .gp_mpc
        .as_ref()
        .unwrap();
    assert_eq!(g.file, d.file);
    assert_eq!(g.hyperparameters, d.hyperparameters);
    // Methods without a planning GP plan with the nominal model; with one, the planned lap
    // differs from the nominal step's.
    let n1 = find(&f.metrics, Some(Method::NonGpr), 1);
    let p1 = find(&f.metrics, Some(Method::GprPlan), 1);
    assert_eq!(
        n1.planned_lap_time_s,
        find(&f.metrics, Some(Method::GprMpc), 1).planned_lap_time_s
    );
    assert_ne!(n1.planned_lap_time_s, p1.planned_lap_time_s);
}

/// Drops what legitimately differs between two runs: wall times (every `seconds` or
/// `*_seconds` key, down to the GP searches' stages) and the MPC's timings.
fn comparable(m: &IterationMetrics) -> serde_json::Value {
    fn drop_times(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(map) => {
                for (k, x) in map.iter_mut() {
                    if k == "seconds" || k.ends_with("_seconds") {
                        *x = serde_json::Value::Null;
                    } else {
                        drop_times(x);
                    }
                }
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(drop_times),
            _ => {}
        }
    }
    let mut v = serde_json::to_value(m).unwrap();
    v["mpc"] = serde_json::Value::Null;
    drop_times(&mut v);
    v
}

#[test]
fn resume_gives_the_same_result_as_an_uninterrupted_run() {
    let f = fixture();
    let track = Track::from_csv(&f.track_csv).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b");
    // "Interrupted" after iteration 1, then resumed to 2.
    let first = run_into(
        &track,
        &out,
        ExperimentConfig {
            iterations: 1,
            ..short_config()
        },
        false,
    );
    assert_eq!(first.ran, 1 + 4);
    // Simulate a crash inside the last iteration: its metrics (written last) are missing.
    let s = Store::new(&out);
    std::fs::remove_file(s.metrics(0, Method::DoubleGpr, 1)).unwrap();
    let second = run_into(&track, &out, short_config(), true);
    assert_eq!(second.resumed, 1 + 3);
    assert_eq!(second.ran, 1 + 4);
    assert_eq!(second.metrics.len(), f.metrics.len());
    for (a, b) in f.metrics.iter().zip(&second.metrics) {
        // Bitwise: one thread (see `ExperimentConfig::threads`).
        assert_eq!(
            comparable(a),
            comparable(b),
            "{:?} it {}",
            a.method,
            a.iteration
        );
    }
    // Without --resume a used folder is refused, and so is a resume with other settings.
    let vehicle = VehicleParams::builtin_default();
    let mut exp = Experiment {
        track: &track,
        vehicle: &vehicle,
        effects: EffectsConfig::real_car().resolved(&vehicle),
        config: short_config(),
        store: s.clone(),
        inputs: Vec::new(),
    };
    let e = exp.run(false, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("--resume"), "{e}");
    let seed = exp.config.seed;
    exp.config.seed = 8;
    let e = exp.run(true, &mut |_| {}).unwrap_err().to_string();
    // The message names the one setting that differs, not the whole settings.
    assert!(
        e.contains(&format!("`settings.seed` is {seed} there and 8 now")),
        "{e}"
    );
    assert!(e.len() < 400, "{e}");
    exp.config.seed = seed;
    assert!(store::read_manifest(&s.manifest()).is_ok());
    // A resume of a folder that holds no experiment is refused before anything runs.
    let empty = tempfile::tempdir().unwrap();
    exp.store = Store::new(&empty.path().join("none"));
    let e = exp.run(true, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("no experiment to continue"), "{e}");
    assert!(!exp.store.manifest().exists());
}

#[test]
fn reports_are_written_from_the_folder_metrics() {
    let f = fixture();
    let sum = summary::summarise(&f.metrics, &Method::ALL, 2);
    assert_eq!(sum.table.len(), 4);
    assert_eq!(sum.fig5.len(), 4);
    let dir = tempfile::tempdir().unwrap();
    let header = crate::artefact::Header::new("pitwall.experiment.report", 1);
    let files =
        report::write_reports(dir.path(), &sum, &StageSeconds::default(), &header, "test").unwrap();
    for name in [
        "table2.md",
        "table2.csv",
        "summary.json",
        "verdict.md",
        "fig4_planned_lap_time.png",
        "fig4_planned_lap_time.svg",
        "fig5_plan_dvy.png",
        "fig5_mpc_dyaw_rate.svg",
    ] {
        let p = dir.path().join(name);
        assert!(files.contains(&p), "{name} not reported");
        assert!(std::fs::metadata(&p).unwrap().len() > 0, "{name} empty");
    }
    let md = std::fs::read_to_string(dir.path().join("table2.md")).unwrap();
    for m in ["Non-GPR", "GPR-MPC", "GPR-Plan", "Double-GPR", "GT Sport"] {
        assert!(md.contains(m), "{m} missing from table2.md");
    }
    let csv = std::fs::read_to_string(dir.path().join("table2.csv")).unwrap();
    assert!(csv.contains("method,planning_lap_time_s,planning_lap_time_std_s"));
    // The metrics files alone re-create the summary.
    let again: Vec<IterationMetrics> = f
        .metrics
        .iter()
        .map(|m| {
            let s = Store::new(&f.out);
            store::read_metrics(&s.metrics(
                m.trial,
                m.method.unwrap_or(Method::NonGpr),
                m.iteration,
            ))
            .unwrap()
        })
        .collect();
    // Compared as JSON: NaN (a failed lap's lap time) is not equal to itself.
    assert_eq!(
        serde_json::to_value(summary::summarise(&again, &Method::ALL, 2)).unwrap(),
        serde_json::to_value(&sum).unwrap()
    );
}

#[test]
fn resume_check_fills_gp_settings_added_since_a_folder_was_written() {
    let want = ExperimentConfig::default().fingerprint();
    // A folder written before `cg_store_gib` existed.
    let mut old = want.clone();
    let removed = old["gp"].as_object_mut().unwrap().remove("cg_store_gib");
    assert!(removed.is_some());
    assert_ne!(old, want);
    assert_eq!(ExperimentConfig::fingerprint_with_defaults(&old), want);
    // A setting that differs still differs after the defaults are filled in.
    let mut other = old.clone();
    other["gp"]["max_hyper"] = serde_json::json!(2000);
    assert_ne!(ExperimentConfig::fingerprint_with_defaults(&other), want);
    // So does a gp section that is not a GpConfig.
    let mut broken = want.clone();
    broken["gp"] = serde_json::json!("cholesky");
    assert_eq!(ExperimentConfig::fingerprint_with_defaults(&broken), broken);
}
