//! Writers of LOG_FORMAT files: MCAP with JSON messages, CSV and Parquet (by extension), and
//! ROS 2 bags (MCAP with CDR messages) for round-trip tests.
//!
//! All writers are atomic (temporary file + rename) and byte-deterministic: the same log and
//! header give the same bytes (lz4 chunks; no clock is read here; the header's
//! `created_utc` honours `SOURCE_DATE_EPOCH`). A log that breaks the LOG_FORMAT contract
//! (NaN/inf, time stamps not strictly increasing) is refused, so nothing is written that
//! pitwall would not read back.
//!
//! Tabular files have a single time base: control is held (zero-order hold) onto the state
//! time stamps, and state samples before the first control sample are left out.

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::artefact::{self, Header};

use super::LogError;
use super::process::align_control;
use super::raw::{ControlSample, RawLog, StateSample};
use super::ros2;
use super::table::kv_metadata;

/// Target uncompressed chunk size (bytes): about 4 s of a 100 Hz + 20 Hz log per chunk, so a
/// truncated file loses little, while chunks stay large enough for zstd and fast reading.
const CHUNK_BYTES: u64 = 512 * 1024;

/// Schema of the header of logs pitwall writes (the simulator's); a Parquet file with this
/// header is a log, not a lap table.
pub const LOG_SCHEMA: &str = "pitwall.log";

/// JSON Schema of `/vehicle/state` messages.
pub const STATE_SCHEMA: &str = r#"{"type":"object","title":"pitwall.vehicle.state","properties":{"t":{"type":"number","description":"time (s)"},"x":{"type":"number","description":"CoG x (m)"},"y":{"type":"number","description":"CoG y (m)"},"psi":{"type":"number","description":"heading (rad)"},"vx":{"type":"number","description":"longitudinal body velocity (m/s)"},"vy":{"type":"number","description":"lateral body velocity (m/s)"},"yaw_rate":{"type":"number","description":"yaw rate (rad/s)"},"ax":{"type":"number","description":"measured longitudinal acceleration (m/s^2)"},"ay":{"type":"number","description":"measured lateral acceleration (m/s^2)"}},"required":["t","x","y","psi","vx","vy","yaw_rate"]}"#;

/// JSON Schema of `/vehicle/control` messages.
pub const CONTROL_SCHEMA: &str = r#"{"type":"object","title":"pitwall.vehicle.control","properties":{"t":{"type":"number","description":"time (s)"},"steer":{"type":"number","description":"front road-wheel angle (rad)"},"accel_cmd":{"type":"number","description":"longitudinal acceleration command (m/s^2)"},"pedal":{"type":"number","description":"pedal command in [-1, 1]"}},"required":["t","steer","accel_cmd"]}"#;

/// Writes `log` to `path` as MCAP-JSON (`.mcap`), CSV (`.csv`) or Parquet (`.parquet`),
/// carrying `header` (MCAP: metadata record `pitwall`; CSV: `# key: value` lines; Parquet:
/// key-value metadata `pitwall`).
pub fn write_log(path: &Path, log: &RawLog, header: &Header) -> Result<(), LogError> {
    check_output_format(path)?;
    log.validate(path)?;
    match crate::artefact::extension_lower(path).as_str() {
        "mcap" => write_mcap_json(path, log, header),
        "csv" => write_csv(path, log, header),
        _ => write_parquet(path, log, header),
    }
}

/// Whether [`write_log`] can write to `path` (by its extension): commands that record a run
/// check it before running, not after.
pub fn check_output_format(path: &Path) -> Result<(), LogError> {
    match crate::artefact::extension_lower(path).as_str() {
        "mcap" | "csv" | "parquet" | "pq" => Ok(()),
        ext => Err(LogError::UnknownOutputFormat {
            path: path.to_path_buf(),
            ext: ext.to_string(),
        }),
    }
}

/// Writes `log` as a ROS 2 bag file (MCAP, CDR): state as `nav_msgs/msg/Odometry` on
/// `odom_topic`, control as `ackermann_msgs/msg/AckermannDriveStamped` on `cmd_topic`
/// (float32 fields: steer and accel_cmd are rounded to f32).
pub fn write_ros2_mcap(
    path: &Path,
    log: &RawLog,
    header: &Header,
    odom_topic: &str,
    cmd_topic: &str,
) -> Result<(), LogError> {
    log.validate(path)?;
    write_mcap(path, header, "ros2", |w| {
        let s = w.add_schema(ros2::ODOMETRY, "ros2msg", ros2::ODOMETRY_MSG.as_bytes())?;
        let c = w.add_schema(ros2::ACKERMANN, "ros2msg", ros2::ACKERMANN_MSG.as_bytes())?;
        let meta = BTreeMap::new();
        let sc = w.add_channel(s, odom_topic, "cdr", &meta)?;
        let cc = w.add_channel(c, cmd_topic, "cdr", &meta)?;
        let mut seq = [0u32; 2];
        for ev in merged(log) {
            let (channel, idx, t, data) = match ev {
                Event::State(s) => (sc, 0, s.t, ros2::encode_odometry(s)),
                Event::Control(c) => (cc, 1, c.t, ros2::encode_ackermann(c)),
                Event::Extra(..) => continue,
            };
            put(w, channel, &mut seq[idx], t, &data)?;
        }
        Ok(())
    })
}

fn io_other(e: impl std::fmt::Display) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

type McapW<'a> = mcap::Writer<BufWriter<&'a mut std::fs::File>>;

fn write_mcap<F>(path: &Path, header: &Header, profile: &str, body: F) -> Result<(), LogError>
where
    F: FnOnce(&mut McapW<'_>) -> mcap::McapResult<()>,
{
    artefact::write_atomic(path, |f| {
        let mut w = mcap::WriteOptions::new()
            .profile(profile)
            // lz4 decompresses several times faster than zstd (the reading target is 2
            // million messages/s per core); the files are about 1.3x larger.
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(Some(CHUNK_BYTES))
            .create(BufWriter::new(f))
            .map_err(io_other)?;
        let mut meta = BTreeMap::new();
        meta.insert("header".to_string(), header.to_json());
        w.write_metadata(&mcap::records::Metadata {
            name: "pitwall".into(),
            metadata: meta,
        })
        .map_err(io_other)?;
        body(&mut w).map_err(io_other)?;
        w.finish().map_err(io_other)?;
        let mut inner = w.into_inner();
        inner.flush()
    })?;
    Ok(())
}

fn log_time_ns(t: f64) -> u64 {
    // Negative times have no MCAP log time; the `t` field keeps the real value.
    (t * 1e9).round().max(0.0) as u64
}

fn put(
    w: &mut McapW<'_>,
    channel: u16,
    seq: &mut u32,
    t: f64,
    data: &[u8],
) -> mcap::McapResult<()> {
    let ns = log_time_ns(t);
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time: ns,
            publish_time: ns,
        },
        data,
    )?;
    *seq = seq.wrapping_add(1);
    Ok(())
}

enum Event<'a> {
    State(&'a StateSample),
    Control(&'a ControlSample),
    Extra(usize, &'a super::raw::ExtraMessage),
}

/// All messages in time order; ties go state, control, extras (in channel order).
fn merged(log: &RawLog) -> Vec<Event<'_>> {
    let mut events: Vec<(f64, usize, usize, Event<'_>)> = Vec::with_capacity(log.message_count());
    for (i, s) in log.state.iter().enumerate() {
        events.push((s.t, 0, i, Event::State(s)));
    }
    for (i, c) in log.control.iter().enumerate() {
        events.push((c.t, 1, i, Event::Control(c)));
    }
    for (k, ch) in log.extra_channels.iter().enumerate() {
        for (i, m) in ch.messages.iter().enumerate() {
            events.push((m.t, 2 + k, i, Event::Extra(k, m)));
        }
    }
    // Stable and total: (time, stream, index) with times already checked finite.
    events.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    events.into_iter().map(|e| e.3).collect()
}

/// Appends `"name":value` with the shortest round-trip decimal of `value`.
fn push_field(buf: &mut Vec<u8>, name: &str, value: f64, first: bool) {
    if !first {
        buf.push(b',');
    }
    // `{:?}` of an f64 is the shortest decimal that parses back to the same bits, and is a
    // valid JSON number for finite values (`1e-7`, `-0.0`, `12.5`).
    write!(buf, "\"{name}\":{value:?}").expect("write to Vec");
}

/// The JSON text of a state message.
pub fn state_json(s: &StateSample, buf: &mut Vec<u8>) {
    buf.clear();
    buf.push(b'{');
    push_field(buf, "t", s.t, true);
    push_field(buf, "x", s.x, false);
    push_field(buf, "y", s.y, false);
    push_field(buf, "psi", s.psi, false);
    push_field(buf, "vx", s.vx, false);
    push_field(buf, "vy", s.vy, false);
    push_field(buf, "yaw_rate", s.yaw_rate, false);
    if let Some(v) = s.ax.filter(|v| v.is_finite()) {
        push_field(buf, "ax", v, false);
    }
    if let Some(v) = s.ay.filter(|v| v.is_finite()) {
        push_field(buf, "ay", v, false);
    }
    buf.push(b'}');
}

/// The JSON text of a control message.
pub fn control_json(c: &ControlSample, buf: &mut Vec<u8>) {
    buf.clear();
    buf.push(b'{');
    push_field(buf, "t", c.t, true);
    push_field(buf, "steer", c.steer, false);
    push_field(buf, "accel_cmd", c.accel_cmd, false);
    if let Some(v) = c.pedal.filter(|v| v.is_finite()) {
        push_field(buf, "pedal", v, false);
    }
    buf.push(b'}');
}

fn write_mcap_json(path: &Path, log: &RawLog, header: &Header) -> Result<(), LogError> {
    write_mcap(path, header, "", |w| {
        let s = w.add_schema(
            "pitwall.vehicle.state",
            "jsonschema",
            STATE_SCHEMA.as_bytes(),
        )?;
        let c = w.add_schema(
            "pitwall.vehicle.control",
            "jsonschema",
            CONTROL_SCHEMA.as_bytes(),
        )?;
        let meta = BTreeMap::new();
        let sc = w.add_channel(s, super::mcap_json::STATE_TOPIC, "json", &meta)?;
        let cc = w.add_channel(c, super::mcap_json::CONTROL_TOPIC, "json", &meta)?;
        let mut extra_ids = Vec::new();
        for ch in &log.extra_channels {
            let schema = ch.schema.as_deref().unwrap_or(r#"{"type":"object"}"#);
            let id = w.add_schema(&ch.schema_name, "jsonschema", schema.as_bytes())?;
            extra_ids.push(w.add_channel(id, &ch.topic, "json", &meta)?);
        }
        let mut seq = vec![0u32; 2 + extra_ids.len()];
        let mut buf = Vec::with_capacity(256);
        for ev in merged(log) {
            match ev {
                Event::State(s) => {
                    state_json(s, &mut buf);
                    put(w, sc, &mut seq[0], s.t, &buf)?;
                }
                Event::Control(c) => {
                    control_json(c, &mut buf);
                    put(w, cc, &mut seq[1], c.t, &buf)?;
                }
                Event::Extra(k, m) => {
                    let data = serde_json::to_vec(&m.data)
                        .map_err(|e| mcap::McapError::Io(io_other(e)))?;
                    put(w, extra_ids[k], &mut seq[2 + k], m.t, &data)?;
                }
            }
        }
        Ok(())
    })
}

/// The single-time-base columns of a tabular file: (name, values, present).
fn tabular_columns(log: &RawLog) -> Vec<(&'static str, Vec<Option<f64>>)> {
    let (aligned, first) = align_control(&log.state, &log.control);
    let state = &log.state[first..];
    let col =
        |f: &dyn Fn(&StateSample) -> f64| state.iter().map(|s| Some(f(s))).collect::<Vec<_>>();
    let mut cols = vec![
        ("t", col(&|s| s.t)),
        ("x", col(&|s| s.x)),
        ("y", col(&|s| s.y)),
        ("psi", col(&|s| s.psi)),
        ("vx", col(&|s| s.vx)),
        ("vy", col(&|s| s.vy)),
        ("yaw_rate", col(&|s| s.yaw_rate)),
        ("steer", aligned.iter().map(|c| Some(c.steer)).collect()),
        (
            "accel_cmd",
            aligned.iter().map(|c| Some(c.accel_cmd)).collect(),
        ),
    ];
    let pedal: Vec<Option<f64>> = aligned.iter().map(|c| c.pedal).collect();
    let ax: Vec<Option<f64>> = state.iter().map(|s| s.ax).collect();
    let ay: Vec<Option<f64>> = state.iter().map(|s| s.ay).collect();
    for (name, v) in [("pedal", pedal), ("ax", ax), ("ay", ay)] {
        if v.iter().any(Option::is_some) {
            cols.push((name, v));
        }
    }
    cols
}

fn write_csv(path: &Path, log: &RawLog, header: &Header) -> Result<(), LogError> {
    let cols = tabular_columns(log);
    let rows = cols[0].1.len();
    artefact::write_atomic(path, |f| {
        let mut w = BufWriter::new(f);
        w.write_all(header.to_comment_block().as_bytes())?;
        let names: Vec<&str> = cols.iter().map(|c| c.0).collect();
        writeln!(w, "{}", names.join(","))?;
        for r in 0..rows {
            for (k, (_, v)) in cols.iter().enumerate() {
                if k > 0 {
                    w.write_all(b",")?;
                }
                if let Some(x) = v[r].filter(|x| x.is_finite()) {
                    write!(w, "{x:?}")?;
                }
            }
            w.write_all(b"\n")?;
        }
        w.flush()
    })?;
    Ok(())
}

fn write_parquet(path: &Path, log: &RawLog, header: &Header) -> Result<(), LogError> {
    use polars::prelude::*;
    let cols = tabular_columns(log);
    let columns: Vec<Column> = cols
        .into_iter()
        .map(|(name, v)| {
            Column::new(
                name.into(),
                v.into_iter()
                    .map(|x| x.filter(|x| x.is_finite()))
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    let mut df = DataFrame::new_infer_height(columns).map_err(|e| LogError::table(path, e))?;
    artefact::write_atomic(path, |f| {
        ParquetWriter::new(&mut *f)
            .with_key_value_metadata(Some(kv_metadata(header)))
            .finish(&mut df)
            .map(|_| ())
            .map_err(io_other)
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::mcap_json::{McapOptions, read_mcap, read_mcap_bytes};
    use crate::log::raw::{ExtraChannel, ExtraMessage};
    use crate::log::{ReadOptions, read_log};

    /// A log with awkward values: long decimals, tiny and negative numbers, optional fields
    /// present on some samples only.
    pub(crate) fn sample_log(n_state: usize) -> RawLog {
        let state = (0..n_state)
            .map(|k| {
                let t = k as f64 * 0.01;
                StateSample {
                    t,
                    x: 100.0 * (0.1 * t).cos() + 1e-9 * k as f64,
                    y: -50.0 * (0.1 * t).sin(),
                    psi: (0.3 * t).sin() * 3.0,
                    vx: 30.0 + 1.0 / 3.0,
                    vy: -1e-300 * k as f64,
                    yaw_rate: 0.1 * (t + 0.1).ln(),
                    ax: (k % 3 == 0).then_some(0.25 * k as f64),
                    ay: Some(std::f64::consts::E * k as f64),
                }
            })
            .collect();
        let control = (0..n_state.div_ceil(5))
            .map(|k| ControlSample {
                t: k as f64 * 0.05,
                steer: 0.01 * (k as f64).sqrt(),
                accel_cmd: -2.0 + 0.1 * k as f64,
                pedal: (k % 2 == 0).then_some(0.5),
            })
            .collect();
        RawLog {
            state,
            control,
            extra_channels: vec![ExtraChannel {
                topic: "/pitwall/truth".into(),
                schema_name: "pitwall.truth".into(),
                schema: None,
                messages: vec![ExtraMessage {
                    t: 0.0,
                    data: serde_json::json!({"vx": 1.0, "note": "ignored"}),
                }],
            }],
            ..Default::default()
        }
    }

    fn header() -> Header {
        let mut h = Header::new("pitwall.log", 1);
        h.created_utc = "2024-01-01T00:00:00Z".into();
        h
    }

    #[test]
    fn mcap_json_round_trips_bit_for_bit_and_is_deterministic() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        let log = sample_log(1000);
        write_log(&a, &log, &header()).unwrap();
        write_log(&b, &log, &header()).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        let back = read_mcap(&a, &McapOptions::default()).unwrap();
        assert!(back.warnings.is_empty(), "{:?}", back.warnings);
        assert_eq!(back.log.state, log.state);
        assert_eq!(back.log.control, log.control);
        let h: Header = serde_json::from_str(back.pitwall_header.as_deref().unwrap()).unwrap();
        assert_eq!(h, header());
        // Only the files pitwall writes: no temporary left over.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }

    #[test]
    fn csv_and_parquet_hold_control_on_state_times() {
        let dir = tempfile::tempdir().unwrap();
        let log = sample_log(200);
        for name in ["a.csv", "a.parquet"] {
            let p = dir.path().join(name);
            write_log(&p, &log, &header()).unwrap();
            let back = read_log(&p, &ReadOptions::default()).unwrap();
            assert_eq!(back.log.state.len(), 200, "{name}");
            for (k, (s, c)) in back.log.state.iter().zip(&back.log.control).enumerate() {
                assert_eq!(*s, log.state[k], "{name} row {k}");
                // The last command issued at or before the state sample (compared as floats:
                // 3 * 0.05 > 15 * 0.01 in binary).
                let held = log.control.iter().rev().find(|c| c.t <= s.t).unwrap();
                assert_eq!(
                    (c.steer, c.accel_cmd, c.pedal),
                    (held.steer, held.accel_cmd, held.pedal),
                    "{name} row {k}"
                );
            }
        }
    }

    #[test]
    fn ros2_bag_round_trips_to_f32_for_control() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bag.mcap");
        let mut log = sample_log(300);
        log.state.iter_mut().for_each(|s| {
            s.ax = None;
            s.ay = None;
        });
        write_ros2_mcap(&p, &log, &header(), "/odom", "/cmd").unwrap();
        let back = read_mcap(&p, &McapOptions::default()).unwrap();
        for (s, r) in log.state.iter().zip(&back.log.state) {
            // 1e-9 s: stamps are whole nanoseconds; psi through a quaternion: a few ulps
            // of pi (|psi| < 3 here, so no wrap).
            assert!((s.t - r.t).abs() < 1e-9);
            assert!((s.psi - r.psi).abs() < 1e-14, "{} {}", s.psi, r.psi);
            assert_eq!(
                (s.x, s.y, s.vx, s.vy, s.yaw_rate),
                (r.x, r.y, r.vx, r.vy, r.yaw_rate)
            );
        }
        for (c, r) in log.control.iter().zip(&back.log.control) {
            assert_eq!(
                (r.steer, r.accel_cmd),
                (c.steer as f32 as f64, c.accel_cmd as f32 as f64)
            );
        }
    }

    #[test]
    fn truncated_file_keeps_the_complete_chunks_and_says_where() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.mcap");
        let log = sample_log(30_000); // several chunks
        write_log(&p, &log, &header()).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let cut = &bytes[..bytes.len() * 2 / 3];
        let out = read_mcap_bytes(Path::new("cut.mcap"), cut, &McapOptions::default()).unwrap();
        let n = out.log.state.len();
        assert!(n > 1000 && n < 30_000, "{n}");
        assert_eq!(out.log.state[..], log.state[..n]);
        let w = out.warnings.join("\n");
        assert!(
            w.contains("cut.mcap: file truncated") && w.contains(&format!("of {}", cut.len())),
            "{w}"
        );
        // Cut inside the very first record: nothing readable is an error naming the file.
        let e = read_mcap_bytes(Path::new("cut.mcap"), &bytes[..30], &McapOptions::default())
            .unwrap_err();
        assert!(e.to_string().contains("cut.mcap"), "{e}");
    }

    #[test]
    fn a_chunk_with_a_bad_crc_is_an_error_or_skipped_on_request() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.mcap");
        write_log(&p, &sample_log(30_000), &header()).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        // Flip a byte in the middle of the file (inside a chunk's compressed data).
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0x55;
        let e =
            read_mcap_bytes(Path::new("bad.mcap"), &bytes, &McapOptions::default()).unwrap_err();
        assert!(matches!(e, LogError::BadChunkCrc { .. }), "{e}");
        assert!(e.to_string().contains("--skip-bad-chunks"), "{e}");
        let opts = McapOptions {
            skip_bad_chunks: true,
            ..Default::default()
        };
        let out = read_mcap_bytes(Path::new("bad.mcap"), &bytes, &opts).unwrap();
        assert!(
            out.warnings
                .iter()
                .any(|w| w.contains("skipped the corrupt chunk")),
            "{:?}",
            out.warnings
        );
        assert!(out.log.state.len() < 30_000 && out.log.state.len() > 20_000);
    }

    #[test]
    fn missing_channel_names_the_topics_found() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.mcap");
        write_log(&p, &sample_log(10), &header()).unwrap();
        let opts = McapOptions {
            control_topic: Some("/ctrl".into()),
            ..Default::default()
        };
        let e = read_mcap(&p, &opts).unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains("/ctrl") && m.contains("/vehicle/control [pitwall.vehicle.control, json]"),
            "{m}"
        );
    }

    #[test]
    fn writer_refuses_what_the_reader_would_refuse() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.mcap");
        let mut log = sample_log(10);
        log.state[3].vx = f64::NAN;
        assert!(matches!(
            write_log(&p, &log, &header()),
            Err(LogError::NonFinite { .. })
        ));
        assert!(!p.exists());
        let e = write_log(&dir.path().join("a.txt"), &sample_log(10), &header()).unwrap_err();
        assert!(matches!(e, LogError::UnknownOutputFormat { .. }), "{e}");
        assert!(
            e.to_string().contains("a.txt") && e.to_string().contains(".mcap"),
            "{e}"
        );
    }
}
