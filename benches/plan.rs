//! Planner benchmark: curvature-optimal and time-optimal lap times and solve times on the
//! shared tracks, next to TUM's global race-trajectory optimiser
//! (`../shared/bench/planner/README.md`), and the warm-started single update step on Tokyo.
//!
//! The curvature line gets two lap times: its quasi-steady speed profile (what
//! `plan --mode curvature` writes; not drivable by the model, whose yaw and lateral dynamics
//! need distance to build up slip) and the same line re-timed under the model's dynamics
//! ([`plan::plan_curvature_drivable`]). The time-optimal lap is checked against both; only
//! the second compares two laps of the same model (TUM's own figures show the same gap:
//! its minimum-time lap on Monza is slower than its quasi-steady minimum-curvature lap).
//!
//! `cargo bench --bench plan` (release). `PITWALL_BENCH_TRACKS=Tokyo,Monza` picks a subset
//! (file stems, comma separated); `PITWALL_BENCH_DS` sets the grid spacing (default 5 m);
//! `PITWALL_BENCH_WARM_FULL=1` also solves the warm start to convergence;
//! `PITWALL_SHARED_TRACKS` overrides the track directory.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pitwall::plan::compensation::FnCompensation;
use pitwall::plan::{self, IterationLog, Plan, PlanConfig, StagePoint, Start, ZeroCompensation};
use pitwall::track::Track;
use pitwall::vehicle::VehicleParams;

/// TUM GRTO on a 2-core machine, 3 m grid, its own 1200 kg double-track vehicle
/// (`../shared/bench/planner/README.md`): (track, min-curvature lap s, min-curvature wall s,
/// min-time lap s, min-time wall s). Lap times are of another vehicle model: only the run
/// times compare.
const TUM: [(&str, f64, f64, f64, f64); 2] = [
    ("Monza", 134.94, 158.0, 136.59, 716.0),
    ("Spa", 178.24, 228.0, f64::NAN, f64::NAN),
];

/// The shared tracks: `../shared/tracks` next to the checkout, or `PITWALL_SHARED_TRACKS`
/// (a git worktree elsewhere has no `../shared`).
fn shared() -> PathBuf {
    std::env::var_os("PITWALL_SHARED_TRACKS")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/tracks"))
}

struct Row {
    track: String,
    stages: usize,
    curv_lap: f64,
    curv_s: f64,
    drivable_lap: f64,
    drivable_ok: bool,
    drivable_s: f64,
    time_lap: f64,
    time_s: f64,
    iterations: usize,
    status: String,
    violation: f64,
    kkt: f64,
}

fn main() {
    let ds: f64 = std::env::var("PITWALL_BENCH_DS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5.0);
    let only: Option<Vec<String>> = std::env::var("PITWALL_BENCH_TRACKS")
        .ok()
        .map(|v| v.split(',').map(|s| s.trim().to_string()).collect());
    let mut names: Vec<String> = std::fs::read_dir(shared())
        .expect("../shared/tracks")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .collect();
    names.sort();
    // Tokyo (the paper's track) first.
    names.sort_by_key(|n| !n.starts_with("Tokyo"));
    if let Some(o) = &only {
        names.retain(|n| o.iter().any(|s| n.starts_with(s.as_str())));
    }
    let vehicle = VehicleParams::builtin_default();
    let config = PlanConfig {
        ds_m: ds,
        ..PlanConfig::default()
    };
    eprintln!(
        "plan benchmark: vehicle {}, ds {ds} m, {} track(s), threads: 1 (Clarabel is serial)",
        vehicle.name,
        names.len()
    );
    let mut rows = Vec::new();
    let mut tokyo_plan: Option<(Track, Plan)> = None;
    for name in &names {
        let path = shared().join(format!("{name}.csv"));
        let track = match Track::from_csv(&path) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("{name}: track does not load: {e}");
                continue;
            }
        };
        let t0 = Instant::now();
        let curv = match plan::plan_curvature(&track, &vehicle, &config) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("{name}: curvature plan failed: {e}");
                continue;
            }
        };
        let curv_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let mut quiet = |_: &IterationLog| {};
        let time = match plan::plan_time(
            &track,
            &vehicle,
            &config,
            Start::Curvature,
            &ZeroCompensation,
            None,
            &mut quiet,
        ) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("{name}: time plan failed: {e}");
                continue;
            }
        };
        let time_s = t1.elapsed().as_secs_f64();
        // The curvature line re-timed under the model's dynamics: the lap the time-optimal
        // plan must beat (the quasi-steady profile is not drivable by the model).
        let t2 = Instant::now();
        let drivable = match plan::plan_curvature_drivable(&track, &vehicle, &config, &mut quiet) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("{name}: drivable curvature plan failed: {e}");
                continue;
            }
        };
        let drivable_s = t2.elapsed().as_secs_f64();
        let s = &time.summary;
        eprintln!(
            "{name}: {} stages, curvature {:.3} s (quasi-steady) in {:.2} s, {:.3} s drivable ({:?}, start violation {:.2}) in {:.2} s; time {:.3} s in {:.2} s ({} it, {:?}, viol {:.1e}, KKT {:.1e}, QP {:.2} s)",
            s.stages,
            curv.lap_time_s(),
            curv_s,
            drivable.lap_time_s(),
            drivable.summary.status,
            drivable.summary.start_violation.unwrap_or(f64::NAN),
            drivable_s,
            time.lap_time_s(),
            time_s,
            s.iterations,
            s.status,
            s.max_constraint_violation,
            s.optimality_residual,
            s.qp_seconds
        );
        rows.push(Row {
            track: name.clone(),
            stages: s.stages,
            curv_lap: curv.lap_time_s(),
            curv_s,
            drivable_lap: drivable.lap_time_s(),
            drivable_ok: drivable.summary.converged,
            drivable_s,
            time_lap: time.lap_time_s(),
            time_s,
            iterations: s.iterations,
            status: format!("{:?}", s.status),
            violation: s.max_constraint_violation,
            kkt: s.optimality_residual,
        });
        if name.starts_with("Tokyo") {
            tokyo_plan = Some((track, time));
        }
    }

    println!("\n## Planner (pitwall, Audi TT Cup, ds = {ds} m) vs TUM GRTO\n");
    println!(
        "| track | stages | curvature lap, quasi-steady [s] | curvature solve [s] | curvature lap, drivable [s] | drivable solve [s] | time-optimal lap [s] | time-optimal solve [s] | SQP it | status | max viol | KKT | time <= drivable curv | time <= quasi-steady curv | TUM min-curv lap / wall [s] | TUM min-time lap / wall [s] |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        let tum = TUM.iter().find(|t| r.track.starts_with(t.0));
        let (tc, tt) = match tum {
            Some(t) => (
                format!("{:.2} / {:.0}", t.1, t.2),
                if t.3.is_nan() {
                    "-".to_string()
                } else {
                    format!("{:.2} / {:.0}", t.3, t.4)
                },
            ),
            None => ("-".into(), "-".into()),
        };
        println!(
            "| {} | {} | {:.3} | {:.2} | {:.3}{} | {:.2} | {:.3} | {:.2} | {} | {} | {:.1e} | {:.1e} | {} | {} | {} | {} |",
            r.track,
            r.stages,
            r.curv_lap,
            r.curv_s,
            r.drivable_lap,
            if r.drivable_ok {
                ""
            } else {
                " (not converged)"
            },
            r.drivable_s,
            r.time_lap,
            r.time_s,
            r.iterations,
            r.status,
            r.violation,
            r.kkt,
            if r.time_lap <= r.drivable_lap {
                "yes"
            } else {
                "NO"
            },
            if r.time_lap <= r.curv_lap {
                "yes"
            } else {
                "NO"
            },
            tc,
            tt
        );
    }
    println!("\nThe seed paper's nominal planner on Tokyo (its GT Sport tyre model): 78.825 s.");

    if let Some((track, plan)) = tokyo_plan {
        // A warm-started single update step: the converged plan, a changed compensation
        // (a synthetic GP-like offset: 5 % less lateral grip, a small yaw bias), one SQP step.
        let comp = FnCompensation {
            f: |p: &StagePoint| [-0.05 * p.x[0] * p.x[2], 0.2 * p.x[2]],
            label: "synthetic: dvy = -0.05 vx r, dr = 0.2 r".into(),
        };
        // The warm solve to convergence takes as long as a cold one: only on request.
        let full = std::env::var("PITWALL_BENCH_WARM_FULL").is_ok();
        let runs: &[(&str, Option<usize>)] = if full {
            &[("single step", Some(1)), ("to convergence", None)]
        } else {
            &[("single step", Some(1))]
        };
        for &(label, steps) in runs {
            let t = Instant::now();
            let mut quiet = |_: &IterationLog| {};
            match plan::plan_time(
                &track,
                &vehicle,
                &config,
                Start::Warm(&plan),
                &comp,
                steps,
                &mut quiet,
            ) {
                Ok(p) => println!(
                    "Tokyo warm start, new compensation, {label}: {:.3} s wall, {} it, lap {:.3} s, {:?}, viol {:.1e}",
                    t.elapsed().as_secs_f64(),
                    p.summary.iterations,
                    p.lap_time_s(),
                    p.summary.status,
                    p.summary.max_constraint_violation
                ),
                Err(e) => println!("Tokyo warm start {label}: failed: {e}"),
            }
        }
        let t = Instant::now();
        let mut quiet = |_: &IterationLog| {};
        if let Ok(p) = plan::plan_time(
            &track,
            &vehicle,
            &config,
            Start::Warm(&plan),
            &ZeroCompensation,
            Some(1),
            &mut quiet,
        ) {
            println!(
                "Tokyo warm start, same model, single step: {:.3} s wall, {:?}",
                t.elapsed().as_secs_f64(),
                p.summary.status
            );
        }
    }
}
