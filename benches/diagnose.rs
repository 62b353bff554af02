//! `cargo bench --bench diagnose`: a diagnosis of 3 laps of the built-in circuit (about 7000
//! samples at 20 Hz, plus the partial lap: ~10 000 rows read) with every candidate effect of
//! EFFECTS.md. Target (issue #9): under 60 s on the 2-core machine. The laps come from
//! `pitwall sim` (aero downforce and drag hidden) and `pitwall ingest`; the diagnosis itself
//! (nominal sysid, every candidate in every greedy round, localisation) is timed in-process.
//! Prints the wall time of each repetition, the best and the worst, and what was found.

use std::process::Command;
use std::time::Instant;

use pitwall::diagnose::{DiagnoseConfig, diagnose, locate};
use pitwall::residual::io as rio;
use pitwall::track::Track;
use pitwall::vehicle::VehicleParams;

fn main() {
    let dir = tempfile::tempdir().expect("temp dir");
    let bin = env!("CARGO_BIN_EXE_pitwall");
    let mcap = dir.path().join("laps.mcap");
    let laps = dir.path().join("laps.parquet");
    let run = |args: &[&str]| {
        let out = Command::new(bin).args(args).output().expect("run pitwall");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    run(&[
        "sim",
        "--effects",
        "none,-power_limit,aero_downforce,aero_drag",
        "--laps",
        "4",
        "--out",
        mcap.to_str().unwrap(),
    ]);
    run(&[
        "ingest",
        mcap.to_str().unwrap(),
        "--out",
        laps.to_str().unwrap(),
    ]);
    let data = rio::read_lap_table(&laps).expect("lap table");
    let track = Track::builtin_default();
    let mut vehicle = VehicleParams::builtin_default();
    vehicle.effects = Default::default();
    let config = DiagnoseConfig::new(track.length_m());
    let n_laps = data.laps().len();
    println!(
        "diagnose: {} rows, {} laps, {} candidates, up to {} effects",
        data.len(),
        n_laps,
        config.candidates.len(),
        config.max_effects
    );
    let reps = 2;
    let mut times = Vec::new();
    for k in 0..reps {
        let t0 = Instant::now();
        let d = diagnose(&data, &vehicle, &config, &|_| {}).expect("diagnosis runs");
        let _ = locate(&data, &d, &config);
        let wall = t0.elapsed().as_secs_f64();
        times.push(wall);
        let found: Vec<String> = d
            .effects
            .iter()
            .map(|e| format!("{} {:?}", e.name, e.parameters))
            .collect();
        println!("rep {k}: {wall:.2} s; found {found:?}");
    }
    times.sort_by(f64::total_cmp);
    println!(
        "diagnose: best {:.2} s, worst {:.2} s (target < 60 s) -> {}",
        times[0],
        times[reps - 1],
        if times[reps - 1] < 60.0 {
            "PASS"
        } else {
            "FAIL"
        }
    );
}
