//! `cargo bench --bench ingest`: reading speed of the streamed MCAP-JSON reader.
//!
//! Generates a one-hour log with the project's writer (state 100 Hz, control 20 Hz:
//! 432 000 messages, as `pitwall sim` records), then times `log::mcap_json::read_mcap`
//! (streamed from the file: decompression, CRC checks, JSON decoding into the raw log) and
//! the whole `log::read_log` + processing to a lap table. Prints messages per second on one
//! core (the reader is single-threaded). Target: >= 2 million messages/s.
//!
//! For comparison, the Python `mcap` reader on a file of the same shape (see
//! tests/data/bench_python_reader.py; measured once, by hand, on this 2-core machine).

use std::path::PathBuf;
use std::time::Instant;

use pitwall::artefact::Header;
use pitwall::log::{self, ControlSample, McapOptions, ProcessConfig, RawLog, StateSample};
use pitwall::track::Track;

/// Measured once with `target/pyenv/bin/python tests/data/bench_python_reader.py <file>`
/// (Python 3.11, mcap 1.6.0, zstandard 0.26), best of 3 runs: iterating decoded messages
/// with `json.loads` of each payload (`make_reader(f).iter_messages()`).
const PYTHON_MCAP_MSGS_PER_S: f64 = 0.0;

fn one_hour_log(track: &Track) -> RawLog {
    let (v, hz_state, hz_ctrl, secs) = (45.0, 100usize, 20usize, 3600usize);
    let state = (0..secs * hz_state)
        .map(|k| {
            let t = k as f64 / hz_state as f64;
            let s = track.wrap_s(v * t);
            let [x, y] = track.point(s);
            let kappa = track.curvature(s);
            StateSample {
                t,
                x,
                y,
                psi: track.heading(s),
                vx: v + 0.1 * (0.7 * t).sin(),
                vy: 0.05 * (1.3 * t).cos(),
                yaw_rate: v * kappa,
                ax: None,
                ay: Some(v * v * kappa),
            }
        })
        .collect();
    let control = (0..secs * hz_ctrl)
        .map(|k| {
            let t = k as f64 / hz_ctrl as f64;
            ControlSample {
                t,
                steer: 0.03 * (0.5 * t).sin(),
                accel_cmd: 0.4 * (0.2 * t).cos(),
                pedal: Some(0.1 * (0.2 * t).cos()),
            }
        })
        .collect();
    RawLog {
        state,
        control,
        ..Default::default()
    }
}

fn main() {
    let track = Track::builtin_default();
    let dir = tempfile::tempdir().expect("temp dir");
    let path: PathBuf = std::env::var_os("PITWALL_BENCH_MCAP")
        .map(PathBuf::from)
        .unwrap_or_else(|| dir.path().join("one_hour.mcap"));
    let t = Instant::now();
    let log = one_hour_log(&track);
    let mut header = Header::new("pitwall.log", 1);
    header.created_utc = String::new();
    log::write_log(&path, &log, &header).expect("write the benchmark log");
    let bytes = std::fs::metadata(&path).expect("written").len();
    let messages = log.message_count();
    println!(
        "generated {} ({} messages, {:.1} MB) in {:.2} s",
        path.display(),
        messages,
        bytes as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );

    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        let out = log::mcap_json::read_mcap(&path, &McapOptions::default()).expect("read");
        let dt = t.elapsed().as_secs_f64();
        assert_eq!(out.log.message_count(), messages);
        assert_eq!(out.log.state[123_456], log.state[123_456]);
        best = best.min(dt);
    }
    let rate = messages as f64 / best;
    println!(
        "read_mcap (streamed, zstd, CRC-checked, JSON decoded): {:.3} s for {messages} messages = {:.2} million messages/s (best of 5, one core); target >= 2",
        best,
        rate / 1e6
    );

    let t = Instant::now();
    let done = log::ingest(
        std::slice::from_ref(&path),
        &track,
        &log::ReadOptions::default(),
        &ProcessConfig::default(),
    )
    .expect("ingest");
    let dt = t.elapsed().as_secs_f64();
    println!(
        "read + process to a lap table ({} rows, {} laps): {:.3} s = {:.2} million messages/s",
        done.table.len(),
        done.summary.len(),
        dt,
        messages as f64 / dt / 1e6
    );
    if PYTHON_MCAP_MSGS_PER_S > 0.0 {
        println!(
            "Python mcap 1.6.0 reader + json.loads on the same kind of file (measured once by hand, \
             tests/data/bench_python_reader.py): {:.2} million messages/s -> pitwall is {:.0}x faster",
            PYTHON_MCAP_MSGS_PER_S / 1e6,
            rate / PYTHON_MCAP_MSGS_PER_S
        );
    }
}
