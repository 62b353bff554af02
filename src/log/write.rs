//! Writers of LOG_FORMAT files: MCAP with JSON messages, CSV and Parquet (by extension), and
//! ROS 2 bags (MCAP with CDR messages) for round-trip tests.
//!
//! All writers are atomic (temporary file + rename) and byte-deterministic: the same log and
//! header give the same bytes (zstd runs single-threaded; no clock is read here; the header's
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

/// JSON Schema of `/vehicle/state` messages.
pub const STATE_SCHEMA: &str = r#"{"type":"object","title":"pitwall.vehicle.state","properties":{"t":{"type":"number","description":"time (s)"},"x":{"type":"number","description":"CoG x (m)"},"y":{"type":"number","description":"CoG y (m)"},"psi":{"type":"number","description":"heading (rad)"},"vx":{"type":"number","description":"longitudinal body velocity (m/s)"},"vy":{"type":"number","description":"lateral body velocity (m/s)"},"yaw_rate":{"type":"number","description":"yaw rate (rad/s)"},"ax":{"type":"number","description":"measured longitudinal acceleration (m/s^2)"},"ay":{"type":"number","description":"measured lateral acceleration (m/s^2)"}},"required":["t","x","y","psi","vx","vy","yaw_rate"]}"#;

/// JSON Schema of `/vehicle/control` messages.
pub const CONTROL_SCHEMA: &str = r#"{"type":"object","title":"pitwall.vehicle.control","properties":{"t":{"type":"number","description":"time (s)"},"steer":{"type":"number","description":"front road-wheel angle (rad)"},"accel_cmd":{"type":"number","description":"longitudinal acceleration command (m/s^2)"},"pedal":{"type":"number","description":"pedal command in [-1, 1]"}},"required":["t","steer","accel_cmd"]}"#;

/// Writes `log` to `path` as MCAP-JSON (`.mcap`), CSV (`.csv`) or Parquet (`.parquet`),
/// carrying `header` (MCAP: metadata record `pitwall`; CSV: `# key: value` lines; Parquet:
/// key-value metadata `pitwall`).
pub fn write_log(path: &Path, log: &RawLog, header: &Header) -> Result<(), LogError> {
    log.validate(path)?;
    match extension(path).as_str() {
        "mcap" => write_mcap_json(path, log, header),
        "csv" => write_csv(path, log, header),
        "parquet" | "pq" => write_parquet(path, log, header),
        ext => Err(LogError::UnknownFormat {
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

fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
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
            .compression(Some(mcap::Compression::Zstd))
            // Multi-threaded zstd is not needed at these sizes, and one thread keeps the
            // output independent of the machine.
            .compression_threads(0)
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

fn put(w: &mut McapW<'_>, channel: u16, seq: &mut u32, t: f64, data: &[u8]) -> mcap::McapResult<()> {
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
        let s = w.add_schema("pitwall.vehicle.state", "jsonschema", STATE_SCHEMA.as_bytes())?;
        let c = w.add_schema("pitwall.vehicle.control", "jsonschema", CONTROL_SCHEMA.as_bytes())?;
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
                    let data = serde_json::to_vec(&m.data).map_err(|e| mcap::McapError::Io(io_other(e)))?;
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
    let col = |f: &dyn Fn(&StateSample) -> f64| state.iter().map(|s| Some(f(s))).collect::<Vec<_>>();
    let mut cols = vec![
        ("t", col(&|s| s.t)),
        ("x", col(&|s| s.x)),
        ("y", col(&|s| s.y)),
        ("psi", col(&|s| s.psi)),
        ("vx", col(&|s| s.vx)),
        ("vy", col(&|s| s.vy)),
        ("yaw_rate", col(&|s| s.yaw_rate)),
        ("steer", aligned.iter().map(|c| Some(c.steer)).collect()),
        ("accel_cmd", aligned.iter().map(|c| Some(c.accel_cmd)).collect()),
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
        .map(|(name, v)| Column::new(name.into(), v.into_iter().map(|x| x.filter(|x| x.is_finite())).collect::<Vec<_>>()))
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
