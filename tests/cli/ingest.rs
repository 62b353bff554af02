//! `pitwall ingest` and `pitwall query` end to end, the readers against files written by
//! other tools (tests/data/, see its README), every bad input of issue #3, and a property
//! test (bounded fuzzing) of the MCAP, CDR and CSV readers.

use std::path::{Path, PathBuf};

use pitwall::artefact::Header;
use pitwall::log::{
    self, ControlSample, LapTable, McapOptions, RawLog, ReadOptions, StateSample, mcap_json, ros2,
    table, tabular, write_log, write_ros2_mcap,
};
use pitwall::track::Track;
use proptest::prelude::*;

use crate::common::*;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn header() -> Header {
    let mut h = Header::new("pitwall.log", 1);
    h.created_utc = "2024-01-01T00:00:00Z".into();
    h
}

/// A car driving the centre line of the built-in track at `v` m/s from `s0` for `laps`
/// laps: state at 100 Hz, control at 20 Hz. The analytic lap time is `L / v`.
fn track_log(track: &Track, v: f64, s0: f64, laps: f64) -> RawLog {
    let l = track.length_m();
    let duration = laps * l / v;
    let ns = (duration * 100.0) as usize;
    let state = (0..ns)
        .map(|k| {
            let t = k as f64 / 100.0;
            let s = track.wrap_s(s0 + v * t);
            let [x, y] = track.point(s);
            StateSample {
                t,
                x,
                y,
                psi: track.heading(s),
                vx: v,
                vy: 0.0,
                yaw_rate: v * track.curvature(s),
                ax: None,
                ay: Some(v * v * track.curvature(s)),
            }
        })
        .collect();
    let control = (0..ns / 5)
        .map(|k| ControlSample {
            t: k as f64 / 20.0,
            steer: 0.02 * ((k % 40) as f64 / 40.0 - 0.5),
            accel_cmd: 0.0,
            pedal: Some(0.3),
        })
        .collect();
    RawLog {
        state,
        control,
        ..Default::default()
    }
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

// ---------------------------------------------------------------------------------------------
// End to end

#[test]
fn ingest_mcap_csv_parquet_and_ros2_give_the_analytic_lap_time() {
    let track = Track::builtin_default();
    let (v, l) = (40.0, track.length_m());
    let log = track_log(&track, v, l - 150.0, 2.3);
    let dir = tmp();
    let mcap = dir.path().join("run.mcap");
    let csv = dir.path().join("run.csv");
    let pq = dir.path().join("run.parquet");
    let bag = dir.path().join("bag");
    std::fs::create_dir(&bag).unwrap();
    write_log(&mcap, &log, &header()).unwrap();
    write_log(&csv, &log, &header()).unwrap();
    write_log(&pq, &log, &header()).unwrap();
    write_ros2_mcap(&bag.join("bag_0.mcap"), &log, &header(), "/odom", "/cmd").unwrap();
    std::fs::write(
        bag.join("metadata.yaml"),
        "rosbag2_bagfile_information:\n  storage_identifier: mcap\n",
    )
    .unwrap();
    for input in [&mcap, &csv, &pq, &bag] {
        let out = dir.path().join("laps.parquet");
        let r = run(&["ingest", s(input), "--out", s(&out), "--json"]);
        let j = json_of(&r);
        assert_eq!(j["laps"], 2, "{input:?}: {j}");
        for t in j["lap_times_s"].as_array().unwrap() {
            // 1e-4 s: the samples lie on the centre line, so s_total is linear in t up to
            // the projection's Newton tolerance (~1e-9 m) and the spline's resampling of
            // its own arc length (~1e-6 relative, 40 m/s): far below a millisecond.
            let t = t.as_f64().unwrap();
            assert!((t - l / v).abs() < 1e-4, "{input:?}: {t} vs {}", l / v);
        }
        assert_eq!(j["files"][0], s(input));
        assert!(j["samples"].as_u64().unwrap() > 2000);
        let (h, tab) = LapTable::read_parquet(&out).unwrap();
        assert_eq!(h.schema, "pitwall.laps");
        assert!(h.inputs.iter().any(|i| i.sha256.len() == 64), "{h:?}");
        assert_eq!(tab.len() as u64, j["samples"].as_u64().unwrap());
        // The car drives the centre line: e_y ~ 0 (1e-6 m: Newton projection tolerance
        // plus linear interpolation of 100 Hz points on curves of radius > 30 m: chord
        // sagitta (0.4 m)^2 / (8 r) < 1e-3 m at 20 Hz resampling points that are exact
        // 100 Hz samples).
        let max_ey = tab.e_y.iter().fold(0.0f64, |m, e| m.max(e.abs()));
        assert!(max_ey < 1e-3, "{input:?}: {max_ey}");
        // s_dot = v (SG derivative of a linear function; 1e-3: the projection noise above
        // divided by the 0.4 s window).
        assert!(tab.s_dot.iter().all(|d| (d - v).abs() < 1e-3), "{input:?}");
        let (hs, summary) = table::read_summary(&table::summary_path(&out)).unwrap();
        assert_eq!(hs.schema, "pitwall.lap_summary");
        assert_eq!(summary.iter().filter(|l| l.lap_complete).count(), 2);
    }
}

#[test]
fn lap_table_columns_are_exactly_the_documented_ones() {
    let track = Track::builtin_default();
    let dir = tmp();
    let mcap = dir.path().join("run.mcap");
    write_log(&mcap, &track_log(&track, 50.0, 0.0, 1.2), &header()).unwrap();
    let out = dir.path().join("laps.parquet");
    json_of(&run(&["ingest", s(&mcap), "--out", s(&out), "--json"]));
    let df = pitwall::report::sql::read_table(&out).unwrap();
    let names: Vec<String> = df
        .get_column_names()
        .iter()
        .map(|c| c.to_string())
        .collect();
    let expected = "t x y psi vx vy yaw_rate steer accel_cmd pedal ax ay lap lap_complete lap_time_s s s_total \
                    e_y e_psi kappa grade_rad bank_rad vx_dot vy_dot yaw_rate_dot e_psi_dot e_y_dot s_dot source_file";
    assert_eq!(names.join(" "), expected);
    let sdf = pitwall::report::sql::read_table(&table::summary_path(&out)).unwrap();
    let names: Vec<String> = sdf
        .get_column_names()
        .iter()
        .map(|c| c.to_string())
        .collect();
    assert_eq!(
        names.join(" "),
        "lap lap_complete t_start_s lap_time_s distance_m max_speed_m_s max_abs_ay_m_s2 samples source_file progress_m"
    );
}

#[test]
fn queries_run_over_the_lap_table() {
    let track = Track::builtin_default();
    let dir = tmp();
    let mcap = dir.path().join("run.mcap");
    write_log(
        &mcap,
        &track_log(&track, 40.0, track.length_m() - 100.0, 2.5),
        &header(),
    )
    .unwrap();
    let out = dir.path().join("laps.parquet");
    let ing = json_of(&run(&["ingest", s(&mcap), "--out", s(&out), "--json"]));
    let queries = Path::new(env!("CARGO_MANIFEST_DIR")).join("queries");
    let laps_arg = format!("laps={}", s(&out));

    let j = json_of(&run(&[
        "query",
        s(&queries.join("lap_summary.sql")),
        "--table",
        &laps_arg,
        "--json",
    ]));
    let rows = j["data"].as_array().unwrap();
    let complete: Vec<_> = rows.iter().filter(|r| r["lap_complete"] == true).collect();
    assert_eq!(complete.len(), 2, "{j}");
    for (r, t) in complete.iter().zip(ing["lap_times_s"].as_array().unwrap()) {
        // The query's lap time is the last sample's lap_time_s: within one 20 Hz step of the
        // interpolated lap time.
        let q = r["lap_time_s"].as_f64().unwrap();
        assert!((q - t.as_f64().unwrap()).abs() <= 0.05 + 1e-9, "{q} vs {t}");
        // Constant 40 m/s: mean and max speed are 40 (1e-9: round-off of the mean).
        assert!(
            (r["mean_speed_m_s"].as_f64().unwrap() - 40.0).abs() < 1e-9,
            "{r}"
        );
    }

    let csv = dir.path().join("hist.csv");
    let j = json_of(&run(&[
        "query",
        s(&queries.join("speed_histogram.sql")),
        "--table",
        &laps_arg,
        "--out",
        s(&csv),
        "--json",
    ]));
    // Every sample is at 40 m/s: one bin per lap, [40, 45), holding all of the lap's samples.
    let rows = j["data"].as_array().unwrap();
    let total: i64 = rows.iter().map(|r| r["samples"].as_i64().unwrap()).sum();
    assert_eq!(total as u64, ing["samples"].as_u64().unwrap());
    assert!(
        rows.iter()
            .all(|r| r["speed_bin_m_s"].as_f64().unwrap() == 40.0),
        "{j}"
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.starts_with("# schema: pitwall.query\n"), "{text}");

    let sum_arg = format!("summary={}", s(&table::summary_path(&out)));
    let j = json_of(&run(&[
        "query",
        s(&queries.join("lap_times.sql")),
        "--table",
        &sum_arg,
        "--json",
    ]));
    assert_eq!(j["rows"], 2, "{j}");
    // Without --out or --json the rows are printed, as CSV: a header line and one line per
    // row (polars' own display prints only the shape in this build).
    let r = run(&[
        "query",
        s(&queries.join("lap_times.sql")),
        "--table",
        &sum_arg,
    ]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let lines: Vec<&str> = r.stdout.lines().collect();
    assert_eq!(lines.len(), 3, "{}", r.stdout);
    let cols: Vec<&str> = lines[0].split(',').collect();
    assert_eq!(
        cols,
        j["columns"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap())
            .collect::<Vec<_>>()
    );
    // An output that is an input is refused before anything is written: the lap table stays.
    let before = std::fs::read(&out).unwrap();
    let r = run(&["ingest", s(&mcap), "--out", s(&mcap)]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("also an input"), "{}", r.stderr);
    // The same log twice would double its laps: refused.
    let r = run(&[
        "ingest",
        s(&mcap),
        s(&mcap),
        "--out",
        s(&dir.path().join("twice.parquet")),
    ]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("given twice"), "{}", r.stderr);
    // A lap table named .csv would be Parquet bytes the next stage reads as CSV: refused.
    let as_csv = dir.path().join("laps.csv");
    let r = run(&["ingest", s(&mcap), "--out", s(&as_csv)]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("name it .parquet"), "{}", r.stderr);
    assert!(!as_csv.exists());
    let r = run(&[
        "query",
        s(&queries.join("lap_summary.sql")),
        "--table",
        &laps_arg,
        "--out",
        s(&out),
    ]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("also an input"), "{}", r.stderr);
    assert_eq!(std::fs::read(&out).unwrap(), before);
    // A sidecar path that is a folder fails before the main file is written.
    let blocked = dir.path().join("blocked.parquet");
    std::fs::create_dir(table::summary_path(&blocked)).unwrap();
    let r = run(&["ingest", s(&mcap), "--out", s(&blocked)]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("is a folder"), "{}", r.stderr);
    assert!(!blocked.exists());
    // A bad query names the SQL file and the tables it could use.
    let bad = dir.path().join("bad.sql");
    std::fs::write(&bad, "SELECT nope FROM laps").unwrap();
    let r = run(&["query", s(&bad), "--table", &laps_arg]);
    assert_eq!(r.code, 2);
    assert!(
        r.stderr.contains("bad.sql") && r.stderr.contains("laps (t, x, y"),
        "{}",
        r.stderr
    );
}

#[test]
fn iac_real_log_ingests_with_its_column_map() {
    let log = shared().join("realdata/Putnam_park2023_run4_2.csv");
    let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/columns/iac_putnam.toml");
    let dir = tmp();
    let out = dir.path().join("iac.parquet");
    let j = json_of(&run(&[
        "ingest",
        s(&log),
        "--columns",
        s(&map),
        "--track",
        s(&data("putnam_park.csv")),
        "--out",
        s(&out),
        "--json",
    ]));
    // The README of realdata: 476 s at 25 Hz, about 2.6 laps, vx up to 32.4 m/s. With the
    // start line at the bounds' first point: an out-lap, one flying lap, a partial lap.
    assert_eq!(j["laps"], 1, "{j}");
    let lap = j["lap_times_s"][0].as_f64().unwrap();
    assert!((140.0..180.0).contains(&lap), "{lap}");
    let w = j["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_str().unwrap())
        .collect::<Vec<_>>()
        .join("\n");
    // The quirks are handled and reported.
    for needle in [
        "Unix time",
        "heading spikes",
        "heading steps",
        "derived as d(vx)/dt",
        "yaw_rate lags",
        "ax lags",
    ] {
        assert!(w.contains(needle), "missing `{needle}` in:\n{w}");
    }
    let (_, tab) = LapTable::read_parquet(&out).unwrap();
    // t counts from the first sample; 476 s at 20 Hz.
    assert_eq!(tab.t[0], 0.0);
    assert!((tab.t[tab.len() - 1] - 476.0).abs() < 0.1);
    let vmax = tab.vx.iter().fold(0.0f64, |m, v| m.max(*v));
    // 32.4 m/s from the README; resampling 25 -> 20 Hz can only lower a peak.
    assert!((31.5..=32.4).contains(&vmax), "{vmax}");
    assert!(tab.extra.iter().any(|e| e.name == "wheel_fl_m_s"));
    assert!(
        tab.pedal
            .iter()
            .all(|p| p.is_some_and(|p| (-1.0..=1.0).contains(&p)))
    );
}

// ---------------------------------------------------------------------------------------------
// Interoperability: files written by other tools, compared before resampling

fn expected(name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(data(name)).unwrap()).unwrap()
}

#[test]
fn python_mcap_json_file_reads_to_the_exact_values() {
    let out = log::read_log(&data("python_json.mcap"), &ReadOptions::default()).unwrap();
    let e = expected("python_json.expected.json");
    let es = e["state"].as_array().unwrap();
    let ec = e["control"].as_array().unwrap();
    assert_eq!(out.log.state.len(), es.len());
    assert_eq!(out.log.control.len(), ec.len());
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64();
    for (s, x) in out.log.state.iter().zip(es) {
        // Bit-exact: both sides parse the same shortest decimal with correct rounding; `t`
        // comes from the message, not from the MCAP log time (1 s later).
        assert_eq!(
            (s.t, s.x, s.y, s.psi, s.vx, s.vy, s.yaw_rate, s.ax, s.ay),
            (
                f(x, "t").unwrap(),
                f(x, "x").unwrap(),
                f(x, "y").unwrap(),
                f(x, "psi").unwrap(),
                f(x, "vx").unwrap(),
                f(x, "vy").unwrap(),
                f(x, "yaw_rate").unwrap(),
                f(x, "ax"),
                f(x, "ay")
            )
        );
    }
    for (c, x) in out.log.control.iter().zip(ec) {
        assert_eq!(
            (c.t, c.steer, c.accel_cmd, c.pedal),
            (
                f(x, "t").unwrap(),
                f(x, "steer").unwrap(),
                f(x, "accel_cmd").unwrap(),
                f(x, "pedal")
            )
        );
    }
}

#[test]
fn rosbags_bag_directory_reads_to_the_source_values() {
    let out = log::read_log(&data("rosbags_bag"), &ReadOptions::default()).unwrap();
    let e = expected("rosbags_bag.expected.json");
    let es = e["state"].as_array().unwrap();
    let ec = e["control"].as_array().unwrap();
    assert_eq!(
        (out.log.state.len(), out.log.control.len()),
        (es.len(), ec.len())
    );
    let stamp =
        |x: &serde_json::Value| x["sec"].as_f64().unwrap() + x["nanosec"].as_f64().unwrap() * 1e-9;
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap();
    for (s, x) in out.log.state.iter().zip(es) {
        assert_eq!(s.t, stamp(x)); // same formula, same operations
        assert_eq!(
            (s.x, s.y, s.vx, s.vy, s.yaw_rate),
            (
                f(x, "x"),
                f(x, "y"),
                f(x, "vx"),
                f(x, "vy"),
                f(x, "yaw_rate")
            )
        );
        // 4e-16 rad: Python's math.atan2 and Rust's f64::atan2 may differ in the last ulp
        // (|psi| <= pi, ulp 4.4e-16).
        assert!(
            (s.psi - f(x, "psi")).abs() <= 4.5e-16,
            "{} vs {}",
            s.psi,
            f(x, "psi")
        );
    }
    for (c, x) in out.log.control.iter().zip(ec) {
        // float32 on the wire: exact after widening.
        assert_eq!(
            (c.t, c.steer, c.accel_cmd),
            (stamp(x), f(x, "steer"), f(x, "accel_cmd"))
        );
    }
    // The .mcap alone reads the same.
    let alone = log::read_log(
        &data("rosbags_bag/rosbags_bag.mcap"),
        &ReadOptions::default(),
    )
    .unwrap();
    assert_eq!(alone.log.state, out.log.state);
}

// ---------------------------------------------------------------------------------------------
// Bad input: a clear error naming the file and the fix, exit code 2, and no output file

/// Runs ingest on `input` expecting failure; checks the message and that `--out` was not
/// touched (a pre-existing file keeps its bytes, no temporary is left).
fn fails(input: &Path, extra: &[&str], needles: &[&str]) -> String {
    let dir = tmp();
    let out = dir.path().join("laps.parquet");
    std::fs::write(&out, b"old").unwrap();
    let mut args = vec!["ingest", s(input), "--out", s(&out)];
    args.extend_from_slice(extra);
    let r = run(&args);
    assert_eq!(r.code, 2, "stderr: {}", r.stderr);
    let file = input.file_name().unwrap().to_str().unwrap();
    assert!(
        r.stderr.contains(file),
        "error does not name {file}: {}",
        r.stderr
    );
    for n in needles {
        assert!(r.stderr.contains(n), "missing `{n}` in: {}", r.stderr);
    }
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    assert_eq!(std::fs::read(&out).unwrap(), b"old");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "a temporary was left behind"
    );
    r.stderr
}

fn write_csv(dir: &Path, name: &str, log: &RawLog) -> PathBuf {
    let p = dir.join(name);
    write_log(&p, log, &header()).unwrap();
    p
}

#[test]
fn truncated_mcap_keeps_what_is_readable() {
    let track = Track::builtin_default();
    let dir = tmp();
    let full = dir.path().join("full.mcap");
    write_log(
        &full,
        &track_log(&track, 60.0, track.length_m() - 100.0, 3.0),
        &header(),
    )
    .unwrap();
    let bytes = std::fs::read(&full).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 4 / 5]).unwrap();
    let out = dir.path().join("laps.parquet");
    let j = json_of(&run(&["ingest", s(&cut), "--out", s(&out), "--json"]));
    let w = j["warnings"].to_string();
    assert!(
        w.contains("cut.mcap: file truncated") && w.contains("ends at byte"),
        "{w}"
    );
    assert!(j["laps"].as_u64().unwrap() >= 1);
    // Cut in the first record: nothing readable.
    std::fs::write(&cut, &bytes[..40]).unwrap();
    fails(&cut, &[], &["state"]);
}

#[test]
fn bad_chunk_crc_is_refused_with_the_way_out() {
    let track = Track::builtin_default();
    let dir = tmp();
    let p = dir.path().join("crc.mcap");
    write_log(
        &p,
        &track_log(&track, 60.0, track.length_m() - 100.0, 3.0),
        &header(),
    )
    .unwrap();
    let mut bytes = std::fs::read(&p).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&p, &bytes).unwrap();
    fails(&p, &[], &["CRC", "--skip-bad-chunks"]);
    let out = dir.path().join("laps.parquet");
    let j = json_of(&run(&[
        "ingest",
        s(&p),
        "--out",
        s(&out),
        "--skip-bad-chunks",
        "--json",
    ]));
    assert!(
        j["warnings"]
            .to_string()
            .contains("skipped the corrupt chunk"),
        "{j}"
    );
}

#[test]
fn missing_channel_and_missing_column() {
    let track = Track::builtin_default();
    let dir = tmp();
    let log = track_log(&track, 60.0, track.length_m() - 100.0, 1.5);
    let p = dir.path().join("run.mcap");
    write_log(&p, &log, &header()).unwrap();
    fails(
        &p,
        &["--cmd-topic", "/nope"],
        &["no channel `/nope`", "/vehicle/control [", "--cmd-topic"],
    );
    let csv = write_csv(dir.path(), "nosteer.csv", &log);
    let text = std::fs::read_to_string(&csv)
        .unwrap()
        .replace(",steer,", ",steering,");
    std::fs::write(&csv, text).unwrap();
    fails(&csv, &[], &["no column `steer`", "column map"]);
}

#[test]
fn non_monotonic_and_duplicate_time_stamps() {
    let track = Track::builtin_default();
    let dir = tmp();
    let mut log = track_log(&track, 60.0, track.length_m() - 100.0, 1.5);
    log.state.swap(100, 101);
    let p = dir.path().join("back.mcap");
    write_log(&p, &RawLog { ..log.clone() }, &header()).unwrap_err(); // the writer refuses too
    // Write through CSV text instead: swap two data rows.
    log.state.swap(100, 101);
    let csv = write_csv(dir.path(), "back.csv", &log);
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    let first_data = lines
        .iter()
        .position(|l| l.starts_with("0.0,") || l.starts_with("0,"))
        .unwrap();
    lines.swap(first_data + 50, first_data + 51);
    std::fs::write(&csv, lines.join("\n")).unwrap();
    fails(&csv, &[], &["go backwards", "sort the log"]);
    let mut lines: Vec<&str> = text.lines().collect();
    let dup = lines[first_data + 50];
    lines[first_data + 51] = dup;
    let csv2 = dir.path().join("dup.csv");
    std::fs::write(&csv2, lines.join("\n")).unwrap();
    fails(&csv2, &[], &["repeats", "remove the duplicate"]);
}

#[test]
fn nan_and_inf_values() {
    let track = Track::builtin_default();
    let dir = tmp();
    let csv = write_csv(
        dir.path(),
        "nan.csv",
        &track_log(&track, 60.0, track.length_m() - 100.0, 1.5),
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let k = lines.len() / 2;
    let mut f: Vec<String> = lines[k].split(',').map(String::from).collect();
    f[4] = "NaN".into(); // vx
    lines[k] = f.join(",");
    let mut f: Vec<String> = lines[k + 3].split(',').map(String::from).collect();
    f[4] = "inf".into();
    lines[k + 3] = f.join(",");
    std::fs::write(&csv, lines.join("\n")).unwrap();
    fails(&csv, &[], &["`vx` has 2 NaN/inf values", "drop or fill"]);
    // In JSON MCAP a NaN is not even JSON.
    let bytes = mcap_json::decode_json_state(
        br#"{"t":0,"x":NaN,"y":0,"psi":0,"vx":0,"vy":0,"yaw_rate":0}"#,
        0.0,
    );
    assert!(
        bytes
            .unwrap_err()
            .contains("NaN and Infinity are not JSON numbers")
    );
}

#[test]
fn steer_in_degrees_is_refused_with_a_hint_to_the_column_map() {
    let track = Track::builtin_default();
    let dir = tmp();
    let mut log = track_log(&track, 60.0, track.length_m() - 100.0, 1.5);
    for c in &mut log.control {
        c.steer = (c.steer.abs() * 5.0 + 0.05).to_degrees() * 40.0 / 57.0 + 1.5; // > 1.2 always
    }
    let csv = write_csv(dir.path(), "deg.csv", &log);
    fails(
        &csv,
        &[],
        &["looks like degrees", "unit = \"deg\"", "--columns"],
    );
    // With the map it reads: the same file, steer declared in degrees.
    let map = dir.path().join("deg.toml");
    std::fs::write(
        &map,
        "[signals]\nsteer = { column = \"steer\", unit = \"deg\" }\n",
    )
    .unwrap();
    let out = dir.path().join("laps.parquet");
    json_of(&run(&[
        "ingest",
        s(&csv),
        "--columns",
        s(&map),
        "--out",
        s(&out),
        "--json",
    ]));
}

#[test]
fn a_log_that_never_goes_round() {
    let track = Track::builtin_default();
    let dir = tmp();
    let p = dir.path().join("short.mcap");
    write_log(&p, &track_log(&track, 60.0, 100.0, 0.5), &header()).unwrap();
    fails(&p, &[], &["no complete lap", "--allow-partial", "--track"]);
    let out = dir.path().join("laps.parquet");
    let j = json_of(&run(&[
        "ingest",
        s(&p),
        "--out",
        s(&out),
        "--allow-partial",
        "--json",
    ]));
    assert_eq!(j["laps"], 0);
    assert_eq!(j["partial_laps"], 1);
}

#[test]
fn empty_file_and_directory_without_a_bag() {
    let dir = tmp();
    for name in ["empty.mcap", "empty.csv", "empty.parquet"] {
        let p = dir.path().join(name);
        std::fs::write(&p, b"").unwrap();
        fails(&p, &[], &["empty"]);
    }
    let header_only = dir.path().join("header.csv");
    std::fs::write(&header_only, "t,x,y,psi,vx,vy,yaw_rate,steer,accel_cmd\n").unwrap();
    fails(&header_only, &[], &["no data rows"]);
    let bagless = dir.path().join("nobag");
    std::fs::create_dir(&bagless).unwrap();
    std::fs::write(bagless.join("notes.txt"), "x").unwrap();
    fails(
        &bagless,
        &[],
        &["holds no .mcap file", "ros2 bag record -s mcap"],
    );
    std::fs::write(
        bagless.join("metadata.yaml"),
        "storage_identifier: sqlite3\n",
    )
    .unwrap();
    fails(&bagless, &[], &["sqlite3", "ros2 bag convert"]);
    let txt = dir.path().join("run.txt");
    std::fs::write(&txt, "x").unwrap();
    fails(&txt, &[], &["unknown log format"]);
}

#[test]
fn wrong_track_is_named() {
    let track = Track::builtin_default();
    let dir = tmp();
    let p = dir.path().join("elsewhere.mcap");
    write_log(
        &p,
        &track_log(&track, 60.0, track.length_m() - 100.0, 1.5),
        &header(),
    )
    .unwrap();
    let spa = shared().join("tracks/Spa.csv");
    fails(
        &p,
        &["--track", s(&spa)],
        &["not driven on this track", "--track"],
    );
}

// ---------------------------------------------------------------------------------------------
// Property tests: the readers never panic, whatever the bytes (bounded fuzzing in CI)

fn valid_mcap() -> Vec<u8> {
    let dir = tmp();
    let p = dir.path().join("f.mcap");
    let track = Track::builtin_default();
    write_log(&p, &track_log(&track, 60.0, 0.0, 0.02), &header()).unwrap();
    std::fs::read(p).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn mcap_reader_survives_corruption(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8), cut in any::<usize>()) {
        let mut bytes = valid_mcap_cached().clone();
        for (i, b) in flips {
            let k = i % bytes.len();
            bytes[k] ^= b | 1;
        }
        let len = 1 + cut % bytes.len();
        bytes.truncate(len);
        let opts = McapOptions { skip_bad_chunks: cut % 2 == 0, ..Default::default() };
        let _ = mcap_json::read_mcap_bytes(Path::new("fuzz.mcap"), &bytes, &opts);
    }

    #[test]
    fn cdr_decoders_survive_any_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..800)) {
        let _ = ros2::decode_odometry(&bytes);
        let _ = ros2::decode_ackermann(&bytes);
    }

    #[test]
    fn cdr_decoders_survive_corrupted_messages(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
        let st = StateSample { t: 1.0, x: 2.0, y: 3.0, psi: 0.5, vx: 10.0, vy: 0.1, yaw_rate: 0.2, ax: None, ay: None };
        let mut a = ros2::encode_odometry(&st);
        let mut b = ros2::encode_ackermann(&ControlSample { t: 1.0, steer: 0.1, accel_cmd: 1.0, pedal: None });
        for (i, v) in flips {
            let (ka, kb) = (i % a.len(), i % b.len());
            a[ka] ^= v;
            b[kb] ^= v;
        }
        let _ = ros2::decode_odometry(&a);
        let _ = ros2::decode_ackermann(&b);
    }

    #[test]
    fn json_decoder_survives_any_text(text in "[{}\":,0-9.eE+\\- a-z_\\[\\]]{0,120}") {
        let _ = mcap_json::decode_json_state(text.as_bytes(), 0.0);
        let _ = mcap_json::decode_json_control(text.as_bytes(), 0.0);
    }

    #[test]
    fn csv_reader_survives_any_text(text in "(#[ a-z:,]{0,20}\n){0,2}[a-z_,]{0,40}\n([0-9.,eE+\\-naif \"]{0,60}\n){0,6}") {
        let _ = tabular::read_csv_bytes(Path::new("fuzz.csv"), text.as_bytes(), None);
    }
}

fn valid_mcap_cached() -> &'static Vec<u8> {
    static CELL: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    CELL.get_or_init(valid_mcap)
}
