//! `pitwall sim` end to end: defaults on a fresh directory, the `--json` summary, the three
//! output formats read back by the ingest readers, byte-identical reruns, the partial log of
//! a run that leaves the track, and clear errors for bad options.

use pitwall::log::{ReadOptions, read_log};

use crate::common::*;

#[test]
fn defaults_drive_one_lap_of_the_builtin_track_and_write_mcap() {
    let dir = tempfile::tempdir().unwrap();
    let r = run_in(dir.path(), &["sim", "--json"]);
    assert_eq!(r.code, 0, "stderr:\n{}", r.stderr);
    let j = json_any(&r);
    assert_eq!(j["laps"], 1);
    let lap = j["lap_times_s"][0].as_f64().unwrap();
    // The built-in 4.5 km circuit at 80 % of the grip limit: 100-130 s.
    assert!((100.0..130.0).contains(&lap), "{lap}");
    let samples = j["samples"].as_u64().unwrap();
    // 100 Hz state records over the lap.
    assert!(
        (samples as f64 - 100.0 * lap).abs() < 2.0,
        "{samples} vs {lap}"
    );
    assert!(j["max_abs_e_y_m"].as_f64().unwrap() < 3.0);
    let fx = j["effects"].as_object().unwrap();
    assert_eq!(fx.len(), 17, "every effect on by default: {fx:?}");
    assert_eq!(fx["aero_downforce"]["cl_a"], 1.2);
    assert_eq!(j["stop"]["reason"], "completed");

    let p = dir.path().join("run.mcap");
    let back = read_log(&p, &ReadOptions::default()).unwrap();
    assert_eq!(back.log.state.len() as u64, samples);
    assert_eq!(
        back.log.control.len() as u64,
        j["control_samples"].as_u64().unwrap()
    );
    let h = back.pitwall_header.unwrap();
    assert!(h.contains("\"schema\":\"pitwall.log\""), "{h}");
    assert!(h.contains("aero_downforce"), "{h}");
    // The truth channel is in the file, with its JSON schema.
    let bytes = std::fs::read(&p).unwrap();
    let topics: Vec<String> = mcap::Summary::read(&bytes)
        .unwrap()
        .unwrap()
        .channels
        .values()
        .map(|c| c.topic.clone())
        .collect();
    for t in ["/vehicle/state", "/vehicle/control", "/pitwall/truth"] {
        assert!(topics.iter().any(|x| x == t), "{t} missing: {topics:?}");
    }
}

#[test]
fn reruns_are_byte_identical_and_seeds_change_the_lap() {
    let dir = tempfile::tempdir().unwrap();
    let args = |out: &str, seed: &str| {
        vec![
            "sim".to_string(),
            "--effects".into(),
            "default".into(),
            "--seed".into(),
            seed.into(),
            "--out".into(),
            out.into(),
            "--json".into(),
        ]
    };
    let go = |out: &str, seed: &str| {
        let a = args(out, seed);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        let r = run_in(dir.path(), &a);
        assert_eq!(r.code, 0, "{}", r.stderr);
        json_any(&r)
    };
    let a = go("a.mcap", "5");
    let b = go("b.mcap", "5");
    let c = go("c.mcap", "6");
    let read = |n: &str| std::fs::read(dir.path().join(n)).unwrap();
    assert_eq!(read("a.mcap"), read("b.mcap"));
    assert_eq!(a["lap_times_s"], b["lap_times_s"]);
    // Latency jitter and noise differ with the seed: another lap time, by a fraction of a
    // second (the paper's GT Sport trials spread by about 0.1 s).
    let (ta, tc) = (
        a["lap_times_s"][0].as_f64().unwrap(),
        c["lap_times_s"][0].as_f64().unwrap(),
    );
    assert!(ta != tc && (ta - tc).abs() < 1.0, "{ta} vs {tc}");
}

#[test]
fn csv_and_parquet_outputs_read_back() {
    let dir = tempfile::tempdir().unwrap();
    for out in ["run.csv", "run.parquet"] {
        let r = run_in(
            dir.path(),
            &[
                "sim",
                "--effects",
                "none,aero_downforce",
                "--out",
                out,
                "--json",
            ],
        );
        assert_eq!(r.code, 0, "{out}: {}", r.stderr);
        let j = json_any(&r);
        assert_eq!(
            j["effects_on"],
            serde_json::json!(["aero_downforce", "road_grade", "power_limit"])
        );
        let back = read_log(&dir.path().join(out), &ReadOptions::default()).unwrap();
        assert_eq!(
            back.log.state.len() as u64,
            j["samples"].as_u64().unwrap(),
            "{out}"
        );
        assert!(back.log.state.iter().all(|s| s.ax.is_some()));
    }
    let csv = std::fs::read_to_string(dir.path().join("run.csv")).unwrap();
    assert!(csv.starts_with("# schema: pitwall.log"), "{}", &csv[..80]);
}

#[test]
fn a_car_that_cannot_be_driven_ends_with_a_message_and_a_partial_log() {
    let dir = tempfile::tempdir().unwrap();
    // A 1.5 s steering delay: no 20 Hz driver keeps the car on the road.
    let r = run_in(
        dir.path(),
        &[
            "sim",
            "--effects",
            "steering_lag:delay=1.5",
            "--out",
            "crash.mcap",
            "--json",
        ],
    );
    assert_eq!(
        r.code, 1,
        "exit 1: ran, but the lap was not completed\n{}",
        r.stderr
    );
    let j = json_any(&r);
    assert_eq!(j["laps"], 0);
    assert_eq!(j["lap_times_s"], serde_json::json!([]));
    let reason = j["stop"]["reason"].as_str().unwrap();
    assert!(["off_track", "spun"].contains(&reason), "{reason}");
    assert!(
        r.stderr.contains("the log holds the run up to there"),
        "{}",
        r.stderr
    );
    let back = read_log(&dir.path().join("crash.mcap"), &ReadOptions::default()).unwrap();
    assert_eq!(back.log.state.len() as u64, j["samples"].as_u64().unwrap());
    assert!(!back.log.state.is_empty());
}

#[test]
fn bad_options_fail_with_the_name_and_the_fix_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&[&str], &str); 8] = [
        (
            &["--effects", "none,aero_downfroce"],
            "unknown effect `aero_downfroce`",
        ),
        (
            &["--effects", "none,steering_lag:tau=1"],
            "has no parameter `tau`",
        ),
        (&["--effects", "nope.toml"], "nope.toml"),
        (&["--track", "no_such_track.csv"], "no_such_track.csv"),
        (&["--driver-aggressiveness", "2"], "--driver-aggressiveness"),
        (&["--plant-rate-hz", "100"], "--plant-rate-hz"),
        (&["--effects", ""], "empty: pass `default`"),
        (&["--laps", "1000000"], "1 to 500"),
    ];
    for (extra, want) in cases {
        let mut args = vec!["sim", "--out", "x.mcap"];
        args.extend_from_slice(extra);
        let r = run_in(dir.path(), &args);
        assert_eq!(r.code, 2, "{extra:?}: {}", r.stderr);
        assert!(
            r.stderr.contains(want),
            "{extra:?}: want `{want}` in\n{}",
            r.stderr
        );
        assert!(!dir.path().join("x.mcap").exists());
    }
    // The help's own example: an effect list starting with `-` is a value, not a flag.
    let r = run_in(
        dir.path(),
        &[
            "sim",
            "--effects",
            "-sensor_noise,-control_latency",
            "--laps",
            "0",
        ],
    );
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("laps") && !r.stderr.contains("unexpected argument"),
        "{}",
        r.stderr
    );
    let r = run_in(dir.path(), &["sim", "--out", "x.txt"]);
    assert_eq!(r.code, 2);
    assert!(
        std::fs::read_dir(dir.path()).unwrap().next().is_none(),
        "nothing written"
    );
}
