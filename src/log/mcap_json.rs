//! Streamed MCAP reading: the container (records, chunks, CRCs, truncation) and the JSON
//! messages of `/vehicle/state` and `/vehicle/control`; CDR channels are handed to
//! [`super::ros2`].
//!
//! The file is read record by record through a buffered reader, so memory scales with the
//! largest record (one chunk), not with the file. Each chunk is decompressed and checked
//! against its CRC by [`super::chunk`] (before any record is decoded); samples decoded from a
//! chunk are committed only when the chunk checks out, so a corrupt chunk is either an error
//! naming its byte offset or, with `skip_bad_chunks`, a warning. A file cut short (a recorder
//! killed mid-write) keeps every complete record before the cut and says where it stopped.
//!
//! JSON messages are flat objects of numbers (`{"t":0.01,"x":...}`). They are decoded by a
//! small scanner that only accepts that shape and parses numbers with `str::parse::<f64>`
//! (correctly rounded), because a general JSON parser costs several times more per message
//! and the ingest target is 2 million messages per second per core; anything else (nested
//! values, escapes, strings) falls back to `serde_json`.

use std::collections::BTreeMap;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use mcap::records::{Record, op};

use super::LogError;
use super::chunk::ChunkDecoder;
use super::raw::{ControlSample, RawLog, StateSample};
use super::ros2;

/// Default JSON state topic (LOG_FORMAT).
pub const STATE_TOPIC: &str = "/vehicle/state";
/// Default JSON control topic (LOG_FORMAT).
pub const CONTROL_TOPIC: &str = "/vehicle/control";

/// Largest record or decompressed chunk accepted (bytes): guards allocations against a
/// corrupt length field.
const MAX_RECORD_BYTES: u64 = 1 << 30;

/// Options of the MCAP readers.
#[derive(Debug, Clone, Default)]
pub struct McapOptions {
    /// State topic; default `/vehicle/state` (JSON) or `/odom` (ROS 2).
    pub state_topic: Option<String>,
    /// Control topic; default `/vehicle/control` (JSON) or `/cmd` (ROS 2).
    pub control_topic: Option<String>,
    /// Drop the messages of chunks that fail their CRC check (with a warning) instead of
    /// failing.
    pub skip_bad_chunks: bool,
}

/// What a reader returns: the raw log, the warnings, and the pitwall header if the file had one.
#[derive(Debug, Clone, Default)]
pub struct ReadOutcome {
    /// The samples.
    pub log: RawLog,
    /// Problems that did not stop reading (truncation, skipped chunks, topic fallbacks).
    pub warnings: Vec<String>,
    /// The JSON of the `pitwall` metadata record / Parquet key, if present.
    pub pitwall_header: Option<String>,
}

/// How a channel's messages are decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    JsonState,
    JsonControl,
    Odometry,
    Ackermann,
    Ignored,
}

#[derive(Debug)]
struct ChannelInfo {
    topic: String,
    encoding: String,
    schema_name: String,
    role: Role,
    state: Vec<StateSample>,
    control: Vec<ControlSample>,
    /// Messages seen on this channel (for error messages).
    count: usize,
}

/// Reads an MCAP file with JSON or CDR messages (see the module docs).
pub fn read_mcap(path: &Path, options: &McapOptions) -> Result<ReadOutcome, LogError> {
    let file = std::fs::File::open(path).map_err(|e| LogError::io(path, e))?;
    let file_len = file.metadata().map_err(|e| LogError::io(path, e))?.len();
    if file_len == 0 {
        return Err(LogError::Empty {
            path: path.to_path_buf(),
            what: "0 bytes".into(),
        });
    }
    let mut reader = McapDecoder::new(path, options);
    reader.read_all(BufReader::with_capacity(1 << 16, file), file_len)?;
    reader.finish()
}

/// Reads MCAP bytes already in memory (tests, fuzzing). Same behaviour as [`read_mcap`].
pub fn read_mcap_bytes(
    path: &Path,
    bytes: &[u8],
    options: &McapOptions,
) -> Result<ReadOutcome, LogError> {
    if bytes.is_empty() {
        return Err(LogError::Empty {
            path: path.to_path_buf(),
            what: "0 bytes".into(),
        });
    }
    let mut reader = McapDecoder::new(path, options);
    reader.read_all(bytes, bytes.len() as u64)?;
    reader.finish()
}

struct McapDecoder<'o> {
    path: PathBuf,
    options: &'o McapOptions,
    schemas: BTreeMap<u16, (String, String)>,
    channels: BTreeMap<u16, ChannelInfo>,
    warnings: Vec<String>,
    pitwall_header: Option<String>,
    messages: usize,
    /// Log time of the last message kept (ns).
    last_log_time: Option<u64>,
    /// Chunk decompression buffers, reused across chunks.
    chunk: ChunkDecoder,
}

/// Where the record stream ended.
enum End {
    /// Footer and end magic read.
    Complete,
    /// The file ended at `offset` inside or before a record.
    Truncated { offset: u64, inside: &'static str },
}

impl<'o> McapDecoder<'o> {
    fn new(path: &Path, options: &'o McapOptions) -> Self {
        Self {
            path: path.to_path_buf(),
            options,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            warnings: Vec::new(),
            pitwall_header: None,
            messages: 0,
            last_log_time: None,
            chunk: ChunkDecoder::default(),
        }
    }

    fn mcap_err(&self, offset: u64, message: impl Into<String>) -> LogError {
        LogError::Mcap {
            path: self.path.clone(),
            offset,
            message: message.into(),
        }
    }

    fn read_all<R: Read>(&mut self, mut src: R, file_len: u64) -> Result<(), LogError> {
        let mut magic = [0u8; 8];
        let n = read_full(&mut src, &mut magic).map_err(|e| LogError::io(&self.path, e))?;
        if n < 8 || magic != mcap::MAGIC {
            return Err(self.mcap_err(0, "no MCAP magic at the start"));
        }
        let mut offset = 8u64;
        let mut body = Vec::new();
        let end = loop {
            let mut head = [0u8; 9];
            let n = read_full(&mut src, &mut head).map_err(|e| LogError::io(&self.path, e))?;
            if n == 0 {
                break End::Truncated {
                    offset,
                    inside: "between records (no footer)",
                };
            }
            if n < 9 {
                break End::Truncated {
                    offset: offset + n as u64,
                    inside: "a record header",
                };
            }
            let opcode = head[0];
            let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
            let remaining = file_len.saturating_sub(offset + 9);
            if len > remaining {
                break End::Truncated {
                    offset: file_len,
                    inside: record_name(opcode),
                };
            }
            if len > MAX_RECORD_BYTES {
                return Err(self.mcap_err(
                    offset,
                    format!("record of {len} bytes (limit {MAX_RECORD_BYTES})"),
                ));
            }
            body.resize(len as usize, 0);
            let n = read_full(&mut src, &mut body).map_err(|e| LogError::io(&self.path, e))?;
            if n < body.len() {
                break End::Truncated {
                    offset: offset + 9 + n as u64,
                    inside: record_name(opcode),
                };
            }
            if opcode == op::FOOTER {
                let mut tail = [0u8; 8];
                let n = read_full(&mut src, &mut tail).map_err(|e| LogError::io(&self.path, e))?;
                if n < 8 || tail != mcap::MAGIC {
                    self.warnings.push(format!(
                        "{}: no MCAP end magic after the footer at byte {offset}; all records were read",
                        self.path.display()
                    ));
                }
                break End::Complete;
            }
            self.handle_record(offset, opcode, &body)?;
            offset += 9 + len;
        };
        if let End::Truncated { offset, inside } = end {
            let kept = match self.last_log_time {
                Some(t) => format!(
                    "kept the {} messages before it (up to log time {:.3} s)",
                    self.messages,
                    t as f64 * 1e-9
                ),
                None => "no message before it".into(),
            };
            self.warnings.push(format!(
                "{}: file truncated: it ends at byte {offset} of {file_len} inside {inside}; {kept} \
                 (was the recorder stopped before it finished the file?)",
                self.path.display()
            ));
        }
        Ok(())
    }

    fn handle_record(&mut self, offset: u64, opcode: u8, body: &[u8]) -> Result<(), LogError> {
        match opcode {
            op::MESSAGE => {
                let (channel_id, log_time, data) = split_message(body).ok_or_else(|| {
                    self.mcap_err(offset, "message record shorter than its header")
                })?;
                self.handle_message(channel_id, log_time, data)
            }
            op::CHUNK => self.handle_chunk(offset, body),
            op::SCHEMA | op::CHANNEL | op::METADATA => {
                let record = mcap::parse_record(opcode, body).map_err(|e| {
                    self.mcap_err(offset, format!("bad {} record: {e}", record_name(opcode)))
                })?;
                self.handle_meta(offset, record)
            }
            // Indexes, statistics, attachments, summary: not needed for a linear read.
            _ => Ok(()),
        }
    }

    fn handle_meta(&mut self, offset: u64, record: Record<'_>) -> Result<(), LogError> {
        match record {
            Record::Schema { header, data } => {
                self.schemas.insert(
                    header.id,
                    (header.name, String::from_utf8_lossy(&data).into_owned()),
                );
            }
            Record::Channel(ch) => {
                if self.channels.contains_key(&ch.id) {
                    return Ok(()); // repeated in the summary or in later chunks
                }
                let schema_name = if ch.schema_id == 0 {
                    String::new()
                } else {
                    match self.schemas.get(&ch.schema_id) {
                        Some((name, _)) => name.clone(),
                        None => {
                            return Err(self.mcap_err(
                                offset,
                                format!(
                                    "channel `{}` refers to unknown schema {}",
                                    ch.topic, ch.schema_id
                                ),
                            ));
                        }
                    }
                };
                let role = self.role_of(&ch.topic, &ch.message_encoding, &schema_name);
                self.channels.insert(
                    ch.id,
                    ChannelInfo {
                        topic: ch.topic,
                        encoding: ch.message_encoding,
                        schema_name,
                        role,
                        state: Vec::new(),
                        control: Vec::new(),
                        count: 0,
                    },
                );
            }
            Record::Metadata(m) if m.name == "pitwall" => {
                self.pitwall_header = m.metadata.get("header").cloned();
            }
            _ => {}
        }
        Ok(())
    }

    fn role_of(&self, topic: &str, encoding: &str, schema_name: &str) -> Role {
        match encoding {
            "json" => {
                let state = self.options.state_topic.as_deref().unwrap_or(STATE_TOPIC);
                let control = self
                    .options
                    .control_topic
                    .as_deref()
                    .unwrap_or(CONTROL_TOPIC);
                if topic == state {
                    Role::JsonState
                } else if topic == control {
                    Role::JsonControl
                } else {
                    Role::Ignored
                }
            }
            "cdr" => match ros2::normalise_type(schema_name) {
                ros2::ODOMETRY => Role::Odometry,
                ros2::ACKERMANN => Role::Ackermann,
                _ => Role::Ignored,
            },
            _ => Role::Ignored,
        }
    }

    fn handle_message(
        &mut self,
        channel_id: u16,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), LogError> {
        let path = &self.path;
        let Some(ch) = self.channels.get_mut(&channel_id) else {
            return Err(LogError::Mcap {
                path: path.clone(),
                offset: 0,
                message: format!(
                    "message on unknown channel {channel_id} (its channel record is missing)"
                ),
            });
        };
        let index = ch.count;
        ch.count += 1;
        let log_time_s = log_time as f64 * 1e-9;
        let err = |topic: &str, message: String| LogError::Decode {
            path: path.clone(),
            what: format!("message {index} on {topic}"),
            message,
        };
        match ch.role {
            Role::JsonState => {
                let s = decode_json_state(data, log_time_s).map_err(|m| err(&ch.topic, m))?;
                ch.state.push(s);
            }
            Role::JsonControl => {
                let c = decode_json_control(data, log_time_s).map_err(|m| err(&ch.topic, m))?;
                ch.control.push(c);
            }
            Role::Odometry => {
                let s = ros2::decode_odometry(data).map_err(|m| err(&ch.topic, m))?;
                ch.state.push(s);
            }
            Role::Ackermann => {
                let c = ros2::decode_ackermann(data).map_err(|m| err(&ch.topic, m))?;
                ch.control.push(c);
            }
            Role::Ignored => return Ok(()),
        }
        self.messages += 1;
        self.last_log_time = Some(self.last_log_time.map_or(log_time, |t| t.max(log_time)));
        Ok(())
    }

    fn handle_chunk(&mut self, offset: u64, body: &[u8]) -> Result<(), LogError> {
        let Record::Chunk { header, data } = mcap::parse_record(op::CHUNK, body)
            .map_err(|e| self.mcap_err(offset, format!("bad chunk record: {e}")))?
        else {
            unreachable!("parse_record(CHUNK) returns a chunk");
        };
        let (start_s, end_s) = (
            header.message_start_time as f64 * 1e-9,
            header.message_end_time as f64 * 1e-9,
        );
        if header.uncompressed_size > MAX_RECORD_BYTES {
            return self.bad_chunk(
                offset,
                format!("declared size {} bytes", header.uncompressed_size),
                start_s,
                end_s,
            );
        }
        // Samples are committed only if the whole chunk decodes and checks out.
        let mark: Vec<(u16, usize, usize, usize)> = self
            .channels
            .iter()
            .map(|(&id, c)| (id, c.state.len(), c.control.len(), c.count))
            .collect();
        let (messages_before, last_before) = (self.messages, self.last_log_time);
        // Decompression and CRC come first, so nothing of a corrupt chunk is decoded.
        let mut decoder = std::mem::take(&mut self.chunk);
        let mut failure: Option<ChunkFailure> = None;
        match decoder.decode(
            &header.compression,
            &data,
            header.uncompressed_size as usize,
            header.uncompressed_crc,
        ) {
            Err(m) => failure = Some(ChunkFailure::Corrupt(m)),
            Ok(records) => {
                let mut pos = 0usize;
                while pos < records.len() {
                    let Some(head) = records.get(pos..pos + 9) else {
                        failure = Some(ChunkFailure::Corrupt(format!(
                            "a record header is cut off at byte {pos} of the content"
                        )));
                        break;
                    };
                    let opcode = head[0];
                    let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
                    let start = pos + 9;
                    if len > (records.len() - start) as u64 {
                        failure = Some(ChunkFailure::Corrupt(format!(
                            "a record at byte {pos} of the content claims {len} bytes, more than \
                             the chunk holds"
                        )));
                        break;
                    }
                    let rec = &records[start..start + len as usize];
                    pos = start + len as usize;
                    let r = match opcode {
                        op::MESSAGE => match split_message(rec) {
                            Some((ch, t, d)) => self.handle_message(ch, t, d),
                            None => {
                                Err(self.mcap_err(offset, "message record shorter than its header"))
                            }
                        },
                        op::SCHEMA | op::CHANNEL | op::METADATA => {
                            match mcap::parse_record(opcode, rec) {
                                Ok(rec) => self.handle_meta(offset, rec),
                                Err(e) => {
                                    Err(self.mcap_err(offset, format!("bad record in chunk: {e}")))
                                }
                            }
                        }
                        _ => Ok(()),
                    };
                    if let Err(e) = r {
                        failure = Some(ChunkFailure::Decode(e));
                        break;
                    }
                }
            }
        }
        self.chunk = decoder;
        match failure {
            None => Ok(()),
            Some(failure) => {
                for (id, ns, nc, count) in mark {
                    if let Some(c) = self.channels.get_mut(&id) {
                        c.state.truncate(ns);
                        c.control.truncate(nc);
                        c.count = count;
                    }
                }
                self.messages = messages_before;
                self.last_log_time = last_before;
                match failure {
                    // The CRC was checked before any record was yielded, so a message that
                    // does not decode is the writer's doing, not corruption.
                    ChunkFailure::Decode(e) => Err(e),
                    ChunkFailure::Corrupt(m) => self.bad_chunk(offset, m, start_s, end_s),
                }
            }
        }
    }

    fn bad_chunk(
        &mut self,
        offset: u64,
        message: String,
        start_s: f64,
        end_s: f64,
    ) -> Result<(), LogError> {
        if self.options.skip_bad_chunks {
            self.warnings.push(format!(
                "{}: skipped the corrupt chunk at byte {offset} ({message}): its messages \
                 (log time {start_s:.3}..{end_s:.3} s) are missing",
                self.path.display()
            ));
            Ok(())
        } else {
            Err(LogError::BadChunkCrc {
                path: self.path.clone(),
                offset,
                message,
                start_s,
                end_s,
            })
        }
    }

    fn finish(self) -> Result<ReadOutcome, LogError> {
        let McapDecoder {
            path,
            options,
            channels,
            mut warnings,
            pitwall_header,
            ..
        } = self;
        let listing = || {
            if channels.is_empty() {
                "none".to_string()
            } else {
                channels
                    .values()
                    .map(|c| format!("{} [{}, {}]", c.topic, c.schema_name, c.encoding))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        };
        let state_ch = pick_channel(
            &path,
            &channels,
            options.state_topic.as_deref(),
            &[STATE_TOPIC, ros2::ODOM_TOPIC],
            &[Role::JsonState, Role::Odometry],
            "state: x, y, psi, vx, vy, yaw_rate",
            "--odom-topic",
            &mut warnings,
        )
        .ok_or_else(|| LogError::MissingChannel {
            path: path.clone(),
            topic: options.state_topic.clone().unwrap_or_else(|| format!("{STATE_TOPIC}` or `{}", ros2::ODOM_TOPIC)),
            what: "state: JSON t, x, y, psi, vx, vy, yaw_rate, or nav_msgs/msg/Odometry".into(),
            found: listing(),
            fix: "record the state on that topic, or name the topic that carries it with --odom-topic".into(),
        })?;
        let control_ch = pick_channel(
            &path,
            &channels,
            options.control_topic.as_deref(),
            &[CONTROL_TOPIC, ros2::CMD_TOPIC],
            &[Role::JsonControl, Role::Ackermann],
            "control: steer, accel_cmd",
            "--cmd-topic",
            &mut warnings,
        )
        .ok_or_else(|| LogError::MissingChannel {
            path: path.clone(),
            topic: options
                .control_topic
                .clone()
                .unwrap_or_else(|| format!("{CONTROL_TOPIC}` or `{}", ros2::CMD_TOPIC)),
            what: "control: JSON t, steer, accel_cmd, or ackermann_msgs/msg/AckermannDriveStamped".into(),
            found: listing(),
            fix: "record the commands on that topic, or name the topic that carries them with --cmd-topic".into(),
        })?;
        let mut channels = channels;
        let state = std::mem::take(&mut channels.get_mut(&state_ch).expect("picked").state);
        let control = std::mem::take(&mut channels.get_mut(&control_ch).expect("picked").control);
        let log = RawLog {
            state,
            control,
            ..Default::default()
        };
        if log.state.is_empty() && log.control.is_empty() {
            return Err(LogError::Empty {
                path,
                what: "the state and control channels hold no messages".into(),
            });
        }
        Ok(ReadOutcome {
            log,
            warnings,
            pitwall_header,
        })
    }
}

enum ChunkFailure {
    Corrupt(String),
    Decode(LogError),
}

/// Chooses the channel for one stream: the requested topic, else a default topic, else the
/// only channel of a known type (with a warning).
#[allow(clippy::too_many_arguments)]
fn pick_channel(
    path: &Path,
    channels: &BTreeMap<u16, ChannelInfo>,
    requested: Option<&str>,
    defaults: &[&str],
    roles: &[Role],
    what: &str,
    flag: &str,
    warnings: &mut Vec<String>,
) -> Option<u16> {
    let find = |topic: &str| {
        channels
            .iter()
            .find(|(_, c)| c.topic == topic && roles.contains(&c.role))
            .map(|(&id, _)| id)
    };
    if let Some(topic) = requested {
        return find(topic);
    }
    for topic in defaults {
        if let Some(id) = find(topic) {
            return Some(id);
        }
    }
    let candidates: Vec<(&u16, &ChannelInfo)> = channels
        .iter()
        .filter(|(_, c)| roles.contains(&c.role))
        .collect();
    if candidates.len() == 1 {
        let (id, c) = candidates[0];
        warnings.push(format!(
            "{}: no default topic for the {what}; using `{}` ({}), the only channel of that type \
             (pass {flag} to choose explicitly)",
            path.display(),
            c.topic,
            c.schema_name
        ));
        return Some(*id);
    }
    None
}

fn record_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "the header record",
        op::FOOTER => "the footer record",
        op::SCHEMA => "a schema record",
        op::CHANNEL => "a channel record",
        op::MESSAGE => "a message record",
        op::CHUNK => "a chunk record",
        op::MESSAGE_INDEX => "a message index record",
        op::CHUNK_INDEX => "a chunk index record",
        op::STATISTICS => "the statistics record",
        op::METADATA => "a metadata record",
        op::DATA_END => "the data end record",
        _ => "a record",
    }
}

/// Splits a message record body: channel id (u16), sequence (u32), log time (u64), publish
/// time (u64), data.
fn split_message(body: &[u8]) -> Option<(u16, u64, &[u8])> {
    if body.len() < 22 {
        return None;
    }
    let channel = u16::from_le_bytes([body[0], body[1]]);
    let log_time = u64::from_le_bytes(body[6..14].try_into().ok()?);
    Some((channel, log_time, &body[22..]))
}

/// Reads until `buf` is full or EOF; returns the bytes read.
fn read_full<R: Read>(src: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match src.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

// ---------------------------------------------------------------------------------------------
// JSON messages

const STATE_FIELDS: [&str; 9] = ["t", "x", "y", "psi", "vx", "vy", "yaw_rate", "ax", "ay"];
const CONTROL_FIELDS: [&str; 4] = ["t", "steer", "accel_cmd", "pedal"];

/// Decodes a `/vehicle/state` JSON message; `log_time_s` is used when it has no `t`.
pub fn decode_json_state(data: &[u8], log_time_s: f64) -> Result<StateSample, String> {
    let mut v = [None; 9];
    decode_fields(data, &STATE_FIELDS, &mut v)?;
    let req = |i: usize| v[i].ok_or_else(|| missing(STATE_FIELDS[i], &v[i]));
    Ok(StateSample {
        t: v[0].unwrap_or(log_time_s),
        x: req(1)?,
        y: req(2)?,
        psi: req(3)?,
        vx: req(4)?,
        vy: req(5)?,
        yaw_rate: req(6)?,
        ax: v[7],
        ay: v[8],
    })
}

/// Decodes a `/vehicle/control` JSON message; `log_time_s` is used when it has no `t`.
pub fn decode_json_control(data: &[u8], log_time_s: f64) -> Result<ControlSample, String> {
    let mut v = [None; 4];
    decode_fields(data, &CONTROL_FIELDS, &mut v)?;
    let req = |i: usize| v[i].ok_or_else(|| missing(CONTROL_FIELDS[i], &v[i]));
    Ok(ControlSample {
        t: v[0].unwrap_or(log_time_s),
        steer: req(1)?,
        accel_cmd: req(2)?,
        pedal: v[3],
    })
}

fn missing(field: &str, _v: &Option<f64>) -> String {
    format!(
        "no number in field `{field}` (absent or null; a NaN/inf sample?): every message needs it (LOG_FORMAT.md)"
    )
}

/// Fills `out[i]` with the number in field `names[i]` (None when absent or null).
fn decode_fields(data: &[u8], names: &[&str], out: &mut [Option<f64>]) -> Result<(), String> {
    // Writers keep the field order, so the search starts after the previous match.
    let mut next = 0;
    let fast = scan_flat_object(data, |key, value| {
        let mut i = next;
        for _ in 0..names.len() {
            if i >= names.len() {
                i = 0;
            }
            if short_eq(names[i].as_bytes(), key) {
                out[i] = value;
                next = i + 1;
                break;
            }
            i += 1;
        }
    });
    if fast.is_ok() {
        return Ok(());
    }
    out.iter_mut().for_each(|o| *o = None);
    let map: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(data).map_err(|e| {
            let nan = if data.windows(3).any(|w| w == b"NaN")
                || data.windows(8).any(|w| w == b"Infinity")
            {
                " (NaN and Infinity are not JSON numbers: drop those samples)"
            } else {
                ""
            };
            format!("not a JSON object: {e}{nan}")
        })?;
    for (i, name) in names.iter().enumerate() {
        match map.get(*name) {
            None | Some(serde_json::Value::Null) => {}
            Some(serde_json::Value::Number(n)) => out[i] = n.as_f64(),
            Some(other) => {
                return Err(format!(
                    "field `{name}` is {other}, expected a number in SI units"
                ));
            }
        }
    }
    Ok(())
}

/// Byte equality of short keys, inline: slice `==` calls `memcmp`, whose call overhead was a
/// tenth of the reader's time on keys of 1-8 bytes.
#[inline]
fn short_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x == y)
}

/// Scans a flat JSON object whose values are numbers or null, calling `f(key, value)` per
/// member. Returns `Err(())` for any other shape (the caller falls back to serde_json), so it
/// never has to be a complete JSON parser. It accepts ASCII only (keys are checked byte by
/// byte, everything else it accepts is ASCII by construction), so it needs no UTF-8 pass;
/// anything else goes to serde_json, which validates UTF-8.
fn scan_flat_object(data: &[u8], mut f: impl FnMut(&[u8], Option<f64>)) -> Result<(), ()> {
    let b = data;
    let mut i = skip_ws(b, 0);
    if b.get(i) != Some(&b'{') {
        return Err(());
    }
    i = skip_ws(b, i + 1);
    if b.get(i) == Some(&b'}') {
        return if skip_ws(b, i + 1) == b.len() {
            Ok(())
        } else {
            Err(())
        };
    }
    loop {
        if b.get(i) != Some(&b'"') {
            return Err(());
        }
        let key_start = i + 1;
        let mut j = key_start;
        while j < b.len() && b[j] != b'"' {
            if b[j] == b'\\' || b[j] >= 0x80 || b[j] < 0x20 {
                return Err(());
            }
            j += 1;
        }
        if j >= b.len() {
            return Err(());
        }
        let key = &b[key_start..j];
        i = skip_ws(b, j + 1);
        if b.get(i) != Some(&b':') {
            return Err(());
        }
        i = skip_ws(b, i + 1);
        let value = if let Some((v, end)) = json_number(b, i) {
            i = end;
            Some(v)
        } else if b[i..].starts_with(b"null") {
            i += 4;
            None
        } else {
            return Err(());
        };
        f(key, value);
        i = skip_ws(b, i);
        match b.get(i) {
            Some(b',') => i = skip_ws(b, i + 1),
            Some(b'}') => {
                return if skip_ws(b, i + 1) == b.len() {
                    Ok(())
                } else {
                    Err(())
                };
            }
            _ => return Err(()),
        }
    }
}

/// The JSON number starting at `i` and where it ends, if one does:
/// `-? (0 | [1-9][0-9]*) (. [0-9]+)? ([eE] [+-]? [0-9]+)?`, correctly rounded.
///
/// One pass: `fast_float2` (Eisel–Lemire, the algorithm of `str::parse`) parses and reports
/// the length, and only what its grammar accepts beyond JSON's is refused here (a leading
/// `+` or `.`, `inf`/`nan`, leading zeros, a `.` without digits after it). Scanning the
/// grammar first and then parsing cost a quarter of the reader's time.
fn json_number(s: &[u8], i: usize) -> Option<(f64, usize)> {
    let rest = s.get(i..)?;
    let digits_from = usize::from(rest.first() == Some(&b'-'));
    match rest.get(digits_from) {
        Some(b'0') if matches!(rest.get(digits_from + 1), Some(b'0'..=b'9')) => return None,
        Some(b'0'..=b'9') => {}
        _ => return None,
    }
    let (v, len) = fast_float2::parse_partial::<f64, _>(rest).ok()?;
    let num = &rest[..len];
    if let Some(dot) = num.iter().position(|&c| c == b'.')
        && !matches!(num.get(dot + 1), Some(b'0'..=b'9'))
    {
        return None;
    }
    // A number must end at a delimiter (`1e`, `1.2.3`, `1x` are not numbers).
    match rest.get(len) {
        Some(b',' | b'}' | b' ' | b'\t' | b'\n' | b'\r') | None => Some((v, i + len)),
        _ => None,
    }
}

fn skip_ws(b: &[u8], mut i: usize) -> usize {
    while i < b.len() && matches!(b[i], b' ' | b'\t' | b'\n' | b'\r') {
        i += 1;
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_scanner_matches_serde_json_bit_for_bit() {
        let text = br#"{"t": 0.1, "x":-1.2345678901234567e3,"y":5e-324 ,"psi":3.141592653589793,
            "vx":17.000000000000004,"vy":-0.0,"yaw_rate":1e308,"ax":null}"#;
        let s = decode_json_state(text, 99.0).unwrap();
        let v: serde_json::Value = serde_json::from_slice(text).unwrap();
        assert_eq!(s.t.to_bits(), v["t"].as_f64().unwrap().to_bits());
        assert_eq!(s.x.to_bits(), v["x"].as_f64().unwrap().to_bits());
        assert_eq!(s.y.to_bits(), v["y"].as_f64().unwrap().to_bits());
        assert_eq!(s.vx.to_bits(), v["vx"].as_f64().unwrap().to_bits());
        assert_eq!(s.vy.to_bits(), (-0.0f64).to_bits());
        assert_eq!(s.ax, None);
        assert_eq!(s.ay, None);
    }

    #[test]
    fn nested_or_string_members_fall_back_to_serde() {
        let text = br#"{"meta":{"a":[1,2]},"name":"car \"7\"","t":1.5,"steer":0.1,"accel_cmd":-2}"#;
        let c = decode_json_control(text, 0.0).unwrap();
        assert_eq!((c.t, c.steer, c.accel_cmd, c.pedal), (1.5, 0.1, -2.0, None));
    }

    #[test]
    fn non_ascii_keys_go_through_serde_and_invalid_utf8_is_refused() {
        let text = "{\"t\u{e9}\":9,\"t\":1.25,\"steer\":-0.5e-1,\"accel_cmd\":0}";
        let c = decode_json_control(text.as_bytes(), 0.0).unwrap();
        assert_eq!((c.t, c.steer, c.accel_cmd), (1.25, -0.05, 0.0));
        let e =
            decode_json_control(b"{\"\xff\":1,\"steer\":0.1,\"accel_cmd\":1}", 0.0).unwrap_err();
        assert!(e.contains("JSON"), "{e}");
    }

    #[test]
    fn missing_t_uses_log_time_and_bad_values_are_errors() {
        let c = decode_json_control(br#"{"steer":0.1,"accel_cmd":1}"#, 2.5).unwrap();
        assert_eq!(c.t, 2.5);
        let e = decode_json_control(br#"{"t":0,"steer":0.1}"#, 0.0).unwrap_err();
        assert!(e.contains("accel_cmd"), "{e}");
        let e = decode_json_control(br#"{"t":0,"steer":NaN,"accel_cmd":1}"#, 0.0).unwrap_err();
        assert!(e.contains("NaN"), "{e}");
        let e = decode_json_control(br#"{"t":0,"steer":"0.1","accel_cmd":1}"#, 0.0).unwrap_err();
        assert!(e.contains("steer"), "{e}");
        for bad in [
            &b"{\"t\":01}"[..],
            b"{\"t\":1.}",
            b"{\"t\":.5}",
            b"{\"t\":1e}",
            b"{\"t\":+1}",
            b"{\"t\":1.e5}",
            b"{\"t\":-.5}",
            b"{\"t\":-}",
            b"{\"t\":-01}",
            b"{\"t\":inf}",
            b"{\"t\":1.5e+}",
        ] {
            // Not JSON numbers: the scanner refuses, serde_json rejects, so an error results.
            assert!(
                decode_json_control(bad, 0.0).is_err(),
                "{}",
                String::from_utf8_lossy(bad)
            );
        }
    }
}
