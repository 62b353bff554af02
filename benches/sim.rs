//! `cargo bench --bench sim`: one lap of Spa (7 km) with every effect on, the plant at 500 Hz
//! (RK4) and the baseline driver at 20 Hz, truth recorded. Target (issue #2): under 2 s per
//! lap on the 2-core machine. Prints the wall time of each repetition, the best and the median,
//! the real-time factor, and the time per plant step; then the same for writing the MCAP log.

use std::path::Path;
use std::time::Instant;

use pitwall::artefact::Header;
use pitwall::sim::{self, BaselineConfig, EffectsConfig, StopReason};
use pitwall::track::Track;
use pitwall::vehicle::VehicleParams;

fn spa() -> Track {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let p = here
        .ancestors()
        .map(|a| a.join("shared/tracks/Spa.csv"))
        .find(|p| p.is_file())
        .expect("../shared/tracks/Spa.csv beside the repository");
    Track::from_csv(&p).expect("Spa builds")
}

fn main() {
    let track = spa();
    let vehicle = VehicleParams::builtin_default();
    let effects = EffectsConfig::real_car();
    let config = BaselineConfig::default();
    let reps = 7;
    let mut times = Vec::new();
    let mut last = None;
    for k in 0..reps {
        let mut c = config.clone();
        c.plant.seed = k;
        let t0 = Instant::now();
        let run = sim::run_baseline(&track, &vehicle, &effects, &c, &mut |_, _| {})
            .expect("simulation runs");
        let wall = t0.elapsed().as_secs_f64();
        assert_eq!(run.stop, StopReason::Completed, "{}", run.stop.message());
        println!(
            "rep {k}: lap {:.3} s simulated in {:.3} s wall",
            run.lap_times_s[0], wall
        );
        times.push(wall);
        last = Some(run);
    }
    times.sort_by(f64::total_cmp);
    let run = last.unwrap();
    let steps = run.sim_time_s * config.plant.rate_hz;
    let median = times[reps as usize / 2];
    println!(
        "Spa ({:.0} m), all {} effects on, 500 Hz RK4 + 20 Hz driver + truth at 100 Hz:",
        track.length_m(),
        effects.names_on().len()
    );
    println!(
        "  best {:.3} s, median {:.3} s per lap (target < 2 s); {:.0}x real time; {:.2} us per plant step",
        times[0],
        median,
        run.sim_time_s / median,
        median / steps * 1e6
    );

    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("spa.mcap");
    let mut h = Header::new(sim::io::LOG_SCHEMA, sim::io::LOG_VERSION);
    h.created_utc = "2024-01-01T00:00:00Z".into();
    let t0 = Instant::now();
    sim::io::write_recording(&p, &run.recording, &h).unwrap();
    println!(
        "  writing the MCAP log ({} state, {} control, {} truth messages, {:.1} MB): {:.3} s",
        run.recording.state.len(),
        run.recording.control.len(),
        run.recording.truth.len(),
        std::fs::metadata(&p).unwrap().len() as f64 / 1e6,
        t0.elapsed().as_secs_f64()
    );
}
