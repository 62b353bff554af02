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

/// Measured once (2025-12-12) with `target/pyenv/bin/python tests/data/bench_python_reader.py
/// target/one_hour.mcap` on the file this benchmark wrote (`PITWALL_BENCH_MCAP`), Python
/// 3.11, mcap 1.6.0, zstandard 0.26, best of 3, wall clock on this shared 2-core machine
/// (load average ~8 at the time): `make_reader(f).iter_messages()` plus `json.loads` of
/// each payload: 432 000 messages in 9.56 s; without `json.loads`: 5.67 s.
const PYTHON_MCAP_MSGS_PER_S: f64 = 432_000.0 / 9.561;
/// The same, iterating without decoding the JSON.
const PYTHON_MCAP_ITER_ONLY_MSGS_PER_S: f64 = 432_000.0 / 5.667;

/// CPU time of the calling thread (s), from /proc/thread-self/schedstat (Linux, ns): the
/// machine is shared, so wall time overstates the cost per core when other jobs run.
fn thread_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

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
    let mut best_cpu = f64::INFINITY;
    for _ in 0..5 {
        let (t, c0) = (Instant::now(), thread_cpu_s());
        let out = log::mcap_json::read_mcap(&path, &McapOptions::default()).expect("read");
        let dt = t.elapsed().as_secs_f64();
        if let (Some(a), Some(b)) = (c0, thread_cpu_s()) {
            best_cpu = best_cpu.min(b - a);
        }
        assert_eq!(out.log.message_count(), messages);
        assert_eq!(out.log.state[123_456], log.state[123_456]);
        best = best.min(dt);
    }
    let rate = messages as f64 / best;
    println!(
        "read_mcap (streamed, lz4 chunks, CRC-checked, JSON decoded), best of 5: wall {:.3} s = {:.2} million messages/s",
        best,
        rate / 1e6
    );
    if best_cpu.is_finite() {
        println!(
            "  per core (thread CPU time {:.3} s): {:.2} million messages/s; target >= 2",
            best_cpu,
            messages as f64 / best_cpu / 1e6
        );
    }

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
    println!(
        "note: Python mcap 1.6.0 on the same file, measured once by hand (wall clock, loaded machine, \
         tests/data/bench_python_reader.py): {:.3} million messages/s with json.loads, {:.3} without; \
         pitwall's wall-clock rate above is {:.0}x the former",
        PYTHON_MCAP_MSGS_PER_S / 1e6,
        PYTHON_MCAP_ITER_ONLY_MSGS_PER_S / 1e6,
        rate / PYTHON_MCAP_MSGS_PER_S
    );
}
