//! CSV and Parquet logs, and the column map (TOML) for loggers whose names or units differ.
//!
//! Without a map, columns carry the LOG_FORMAT names (`t, x, y, psi, vx, vy, yaw_rate, steer,
//! accel_cmd`, optional `pedal, ax, ay`) in SI units; other numeric columns pass through into
//! the lap table. A CSV header may start with `# ` (as in the IAC log), and `# key: value`
//! comment lines before it (pitwall's own header block) are skipped.
//!
//! A column map (`--columns map.toml`, format in `data/columns/README.md`) names, per signal,
//! a column with a unit (`deg`, `km/h`, `percent`, ...), a `scale`/`offset`, a time shift
//! `shift_s`, a sum of such terms (`pedal` from throttle and brake), or a derivative of
//! another signal (`accel_cmd = { derivative_of = "vx" }`, Savitzky–Golay on the raw samples).
//! Each conversion applies `value = raw * unit * scale + offset`, then `clamp`.

use std::collections::BTreeMap;
use std::path::Path;

use polars::prelude::*;
use serde::Deserialize;

use super::LogError;
use super::mcap_json::ReadOutcome;
use super::process::{savgol_derivative, savgol_weights};
use super::raw::{ControlSample, ExtraColumn, RawLog, StateSample};
use super::table::read_kv_header;

/// Required signals of a tabular log.
pub const REQUIRED: [&str; 9] = [
    "t",
    "x",
    "y",
    "psi",
    "vx",
    "vy",
    "yaw_rate",
    "steer",
    "accel_cmd",
];
/// Optional signals.
pub const OPTIONAL: [&str; 3] = ["pedal", "ax", "ay"];

/// A column map file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColumnMap {
    /// Description and options.
    #[serde(default)]
    pub map: MapOptions,
    /// Signal name -> source.
    #[serde(default)]
    pub signals: BTreeMap<String, SignalSpec>,
    /// Extra lap-table column name -> source.
    #[serde(default)]
    pub extra: BTreeMap<String, SignalSpec>,
}

/// The `[map]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapOptions {
    /// What logger this map is for.
    #[serde(default)]
    pub name: String,
    /// Pass unmapped numeric columns through (under their own names). Default true.
    #[serde(default = "yes")]
    pub passthrough: bool,
}

fn yes() -> bool {
    true
}

impl Default for MapOptions {
    fn default() -> Self {
        Self {
            name: String::new(),
            passthrough: true,
        }
    }
}

/// Where a signal comes from.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum SignalSpec {
    /// Just a column name (SI units).
    Column(String),
    /// A column with conversions, a sum, or a derivative.
    Spec(Conversion),
}

/// A converted source.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Conversion {
    /// Source column.
    pub column: Option<String>,
    /// Unit of the column (see [`unit_factor`]).
    pub unit: Option<String>,
    /// Extra factor.
    pub scale: Option<f64>,
    /// Added after scaling.
    pub offset: Option<f64>,
    /// Time shift (s): the value at `t` is the column's value at `t + shift_s` (a positive
    /// shift undoes a lag).
    pub shift_s: Option<f64>,
    /// Sum of terms (each a column with its own unit/scale).
    pub sum: Option<Vec<Conversion>>,
    /// Derivative of another signal (by signal name, e.g. `vx`).
    pub derivative_of: Option<String>,
    /// Window of the derivative (s). Default 0.4.
    pub window_s: Option<f64>,
    /// Clamp the result to `[lo, hi]`.
    pub clamp: Option<[f64; 2]>,
}

/// SI factor of a unit name.
pub fn unit_factor(unit: &str) -> Option<f64> {
    Some(match unit {
        "1" | "si" | "rad" | "m" | "s" | "m/s" | "rad/s" | "m/s^2" | "m/s2" => 1.0,
        "deg" | "degree" | "degrees" => std::f64::consts::PI / 180.0,
        "deg/s" => std::f64::consts::PI / 180.0,
        "km/h" | "kmh" | "kph" | "kmph" => 1.0 / 3.6,
        "mph" => 0.44704,
        "percent" | "%" => 0.01,
        "ms" => 1e-3,
        "us" => 1e-6,
        "ns" => 1e-9,
        "km" => 1000.0,
        "g" => 9.80665,
        _ => return None,
    })
}

impl ColumnMap {
    /// Reads and checks a column map.
    pub fn load(path: &Path) -> Result<Self, LogError> {
        let text = crate::artefact::read_text(path).map_err(|e| LogError::io(path, e))?;
        Self::parse(path, &text)
    }

    /// Parses a column map (`path` names it in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Self, LogError> {
        let map: ColumnMap = toml::from_str(text).map_err(|e| LogError::ColumnMap {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let bad = |m: String| LogError::ColumnMap {
            path: path.to_path_buf(),
            message: m,
        };
        for name in map.signals.keys() {
            if !REQUIRED.contains(&name.as_str()) && !OPTIONAL.contains(&name.as_str()) {
                return Err(bad(format!(
                    "[signals] `{name}` is not a LOG_FORMAT signal ({}); put other columns under [extra]",
                    REQUIRED
                        .iter()
                        .chain(&OPTIONAL)
                        .copied()
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
        }
        let core = super::table::LapTable::core_column_names();
        if let Some(name) = map.extra.keys().find(|n| core.contains(n)) {
            if REQUIRED.contains(&name.as_str()) || OPTIONAL.contains(&name.as_str()) {
                return Err(bad(format!(
                    "[extra] `{name}` is a LOG_FORMAT signal: map it under [signals]"
                )));
            }
            return Err(bad(format!(
                "[extra] `{name}` is a column the lap table already has ({}): give the extra \
                 column another name",
                core.join(", ")
            )));
        }
        for (name, spec) in map.signals.iter().chain(&map.extra) {
            if let SignalSpec::Spec(c) = spec {
                check_conversion(c, name, true).map_err(bad)?;
            }
        }
        Ok(map)
    }
}

fn check_conversion(c: &Conversion, name: &str, top: bool) -> Result<(), String> {
    let kinds = c.column.is_some() as u8 + c.sum.is_some() as u8 + c.derivative_of.is_some() as u8;
    if kinds != 1 {
        return Err(format!(
            "`{name}`: give exactly one of `column`, `sum`, `derivative_of`"
        ));
    }
    if let Some(u) = &c.unit
        && unit_factor(u).is_none()
    {
        return Err(format!(
            "`{name}`: unknown unit `{u}` (known: rad, deg, deg/s, m, km, m/s, km/h, mph, percent, s, ms, us, ns, g)"
        ));
    }
    if let Some(terms) = &c.sum {
        if !top {
            return Err(format!("`{name}`: sums do not nest"));
        }
        for t in terms {
            if t.column.is_none() {
                return Err(format!("`{name}`: every term of `sum` needs a `column`"));
            }
            check_conversion(t, name, false)?;
        }
    }
    if let Some(w) = c.window_s
        && !(w > 0.0 && w.is_finite())
    {
        return Err(format!("`{name}`: window_s must be positive and finite"));
    }
    if c.sum.as_ref().is_some_and(|t| t.is_empty()) {
        return Err(format!("`{name}`: `sum` needs at least one term"));
    }
    for (key, v) in [
        ("scale", c.scale),
        ("offset", c.offset),
        ("shift_s", c.shift_s),
    ] {
        if let Some(v) = v
            && !v.is_finite()
        {
            return Err(format!("`{name}`: {key} = {v} must be a finite number"));
        }
    }
    // A shift undoes a sensor or logging lag (tens to hundreds of ms); seconds beyond this
    // move the whole signal off the log and leave its end value held everywhere.
    if let Some(v) = c.shift_s
        && v.abs() > MAX_SHIFT_S
    {
        return Err(format!(
            "`{name}`: shift_s = {v} s is beyond +-{MAX_SHIFT_S} s: a shift undoes a lag of \
             the sensor (typically under 1 s); check the unit (seconds)"
        ));
    }
    if let Some([lo, hi]) = c.clamp
        && !(lo <= hi)
    {
        return Err(format!(
            "`{name}`: clamp = [{lo}, {hi}] must be [low, high] with low <= high (no NaN)"
        ));
    }
    Ok(())
}

/// Largest |shift_s| a column map may give (s).
pub const MAX_SHIFT_S: f64 = 5.0;

/// Reads a CSV or Parquet log (by extension) with an optional column map.
pub fn read_tabular(path: &Path, map: Option<&ColumnMap>) -> Result<ReadOutcome, LogError> {
    let ext = crate::artefact::extension_lower(path);
    let len = std::fs::metadata(path)
        .map_err(|e| LogError::io(path, e))?
        .len();
    if len == 0 {
        return Err(LogError::Empty {
            path: path.to_path_buf(),
            what: "0 bytes".into(),
        });
    }
    if ext == "csv" {
        let bytes = std::fs::read(path).map_err(|e| LogError::io(path, e))?;
        read_csv_bytes(path, &bytes, map)
    } else {
        let header = read_kv_header(path).ok().flatten();
        let file = std::fs::File::open(path).map_err(|e| LogError::io(path, e))?;
        let df = ParquetReader::new(file)
            .finish()
            .map_err(|e| LogError::table(path, e))?;
        let mut out = frame_to_log(path, &df, map)?;
        out.pitwall_header = header;
        Ok(out)
    }
}

/// Reads CSV bytes (tests, fuzzing); `path` names the file in messages.
pub fn read_csv_bytes(
    path: &Path,
    bytes: &[u8],
    map: Option<&ColumnMap>,
) -> Result<ReadOutcome, LogError> {
    let bytes = crate::artefact::strip_bom(bytes);
    let (names, skip) = csv_header(path, bytes)?;
    check_rows(path, bytes, skip, names.len())?;
    let opts = CsvReadOptions::default()
        .with_has_header(false)
        .with_skip_lines(skip)
        .with_infer_schema_length(None)
        .with_raise_if_empty(false);
    let df = opts
        .into_reader_with_file_handle(std::io::Cursor::new(bytes))
        .finish()
        .map_err(|e| LogError::table(path, e))?;
    if df.height() == 0 {
        return Err(LogError::Empty {
            path: path.to_path_buf(),
            what: "a header but no data rows".into(),
        });
    }
    if df.width() != names.len() {
        return Err(LogError::Decode {
            path: path.to_path_buf(),
            what: "the header".into(),
            message: format!(
                "{} column names but {} columns of data: fix the header line",
                names.len(),
                df.width()
            ),
        });
    }
    let mut df = df;
    df.set_column_names(
        &names
            .iter()
            .map(|s| PlSmallStr::from(s.as_str()))
            .collect::<Vec<_>>(),
    )
    .map_err(|e| LogError::Decode {
        path: path.to_path_buf(),
        what: "the header".into(),
        message: format!("{e} (are two columns named alike?)"),
    })?;
    frame_to_log(path, &df, map)
}

/// Finds the column names and the number of lines before the first data row.
fn csv_header(path: &Path, bytes: &[u8]) -> Result<(Vec<String>, usize), LogError> {
    let text = String::from_utf8_lossy(&bytes[..bytes.len().min(1 << 20)]);
    let mut comments: Vec<&str> = Vec::new();
    let mut lines = text.lines().peekable();
    while let Some(l) = lines.peek() {
        if l.trim_start().starts_with('#') || l.trim().is_empty() {
            comments.push(l);
            lines.next();
        } else {
            break;
        }
    }
    let split = |l: &str| -> Vec<String> {
        crate::artefact::split_csv_fields(l, ',')
            .into_iter()
            .map(|c| c.trim().to_string())
            .collect()
    };
    let looks_numeric = |l: &str| {
        l.split(',')
            .all(|f| f.trim().is_empty() || f.trim().parse::<f64>().is_ok())
    };
    match lines.next() {
        Some(first) if !looks_numeric(first) => Ok((split(first), comments.len() + 1)),
        Some(_) => {
            let header = comments
                .iter()
                .rev()
                .find(|l| l.contains(','))
                .ok_or_else(|| LogError::Decode {
                    path: path.to_path_buf(),
                    what: "the header".into(),
                    message: "no header line (the first line is data): add a header with the column names".into(),
                })?;
            let h = header.trim_start().trim_start_matches('#').trim();
            Ok((split(h), comments.len()))
        }
        None => Err(LogError::Empty {
            path: path.to_path_buf(),
            what: "no header and no data rows".into(),
        }),
    }
}

/// Checks the data rows (the lines after the `skip` header and comment lines): UTF-8 text
/// (the header is read leniently: a Latin-1 unit in a column nobody uses is harmless), and
/// as many fields as the header has. A ragged row would be padded with nulls and surface
/// later as NaN samples of some signal; a truncated last line (a logger that was killed)
/// is named as such.
fn check_rows(path: &Path, bytes: &[u8], skip: usize, want: usize) -> Result<(), LogError> {
    let decode = |what: String, message: String| LogError::Decode {
        path: path.to_path_buf(),
        what,
        message,
    };
    let mut start = 0;
    for _ in 0..skip {
        match bytes[start..].iter().position(|&b| b == b'\n') {
            Some(i) => start += i + 1,
            None => return Ok(()),
        }
    }
    let data = &bytes[start..];
    if let Some(m) = crate::artefact::utf8_problem_at(data, skip + 1) {
        return Err(decode("the CSV text".into(), m));
    }
    let text = std::str::from_utf8(data).expect("checked");
    let mut bad = None;
    crate::artefact::scan_csv(text, ',', |line, fields| {
        if fields.len() != want {
            bad = Some((skip + line, fields.len()));
            return false;
        }
        true
    });
    match bad {
        Some((line, n)) => Err(decode(
            format!("line {line}"),
            format!(
                "{n} fields where the header has {want}: {}",
                // Counted only on this error path: a second pass over a good file is waste.
                if line == skip + text.lines().count() && n < want {
                    "the last line is cut short (was the recording stopped mid-write?): drop it"
                } else {
                    "fix or drop the row"
                }
            ),
        )),
        None => Ok(()),
    }
}

/// A column as f64 with nulls; `None` when missing.
fn column_f64(
    path: &Path,
    df: &DataFrame,
    name: &str,
) -> Result<Option<Vec<Option<f64>>>, LogError> {
    let Ok(c) = df.column(name) else {
        return Ok(None);
    };
    let strict = c.cast(&DataType::Float64);
    let c = match strict {
        Ok(c) => c,
        Err(e) => return Err(LogError::table(path, e)),
    };
    let v: Vec<Option<f64>> = c
        .f64()
        .map_err(|e| LogError::table(path, e))?
        .iter()
        .collect();
    Ok(Some(v))
}

struct Ctx<'a> {
    path: &'a Path,
    df: &'a DataFrame,
    t: Vec<f64>,
    used: Vec<String>,
    warnings: Vec<String>,
}

impl Ctx<'_> {
    fn found(&self) -> String {
        self.df
            .get_column_names()
            .iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }

    fn raw_column(&mut self, signal: &str, name: &str) -> Result<Vec<f64>, LogError> {
        let v = column_f64(self.path, self.df, name)?.ok_or_else(|| LogError::MissingColumn {
            path: self.path.to_path_buf(),
            signal: signal.into(),
            column: name.into(),
            found: self.found(),
            fix: "fix the column name in the column map (--columns)".into(),
        })?;
        let dtype = self.df.column(name).map(|c| c.dtype().clone()).ok();
        if let Some(i) = v.iter().position(Option::is_none)
            && matches!(dtype, Some(DataType::String))
        {
            return Err(LogError::Decode {
                path: self.path.to_path_buf(),
                what: format!("column `{name}` (signal `{signal}`)"),
                message: format!("row {} is not a number: make the column numeric", i + 1),
            });
        }
        self.used.push(name.to_string());
        // Empty cells are missing values: NaN, reported by the finiteness check if required.
        Ok(v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
    }

    fn convert(
        &mut self,
        signal: &str,
        c: &Conversion,
        resolved: &BTreeMap<String, Vec<f64>>,
    ) -> Result<Vec<f64>, LogError> {
        let mut v = if let Some(col) = &c.column {
            self.raw_column(signal, col)?
        } else if let Some(terms) = &c.sum {
            let mut acc = vec![0.0; self.t.len()];
            for term in terms {
                let part = self.convert(signal, term, resolved)?;
                acc.iter_mut().zip(part).for_each(|(a, p)| *a += p);
            }
            acc
        } else {
            let of = c.derivative_of.as_deref().expect("checked: one source");
            let base = resolved.get(of).ok_or_else(|| LogError::ColumnMap {
                path: self.path.to_path_buf(),
                message: format!("`{signal}`: derivative_of = \"{of}\" is not a signal mapped before it (order: {})", REQUIRED.join(", ")),
            })?;
            let window_s = c.window_s.unwrap_or(0.4);
            let d = self.derivative(signal, base, window_s)?;
            self.warnings.push(format!(
                "{}: `{signal}` is not in the log; derived as d({of})/dt (Savitzky–Golay, {window_s} s window) as the column map says",
                self.path.display()
            ));
            d
        };
        let factor =
            c.unit.as_deref().and_then(unit_factor).unwrap_or(1.0) * c.scale.unwrap_or(1.0);
        let offset = c.offset.unwrap_or(0.0);
        if factor != 1.0 || offset != 0.0 {
            v.iter_mut().for_each(|x| *x = *x * factor + offset);
        }
        if let Some(shift) = c.shift_s {
            v = shift_series(&self.t, &v, shift);
        }
        if let Some([lo, hi]) = c.clamp {
            v.iter_mut().for_each(|x| *x = x.clamp(lo, hi));
        }
        Ok(v)
    }

    fn derivative(&self, signal: &str, y: &[f64], window_s: f64) -> Result<Vec<f64>, LogError> {
        let n = self.t.len();
        let mut dts: Vec<f64> = self.t.windows(2).map(|w| w[1] - w[0]).collect();
        dts.sort_by(f64::total_cmp);
        let dt = dts.get(dts.len() / 2).copied().unwrap_or(0.0);
        if !(dt > 0.0) {
            return Err(LogError::TooShort {
                path: self.path.to_path_buf(),
                message: format!("`{signal}`: too few samples to derive it"),
            });
        }
        // Savitzky–Golay assumes a uniform step; 1 % covers logger jitter.
        if dts[dts.len() - 1] > 1.01 * dt || dts[0] < 0.99 * dt {
            return Err(LogError::ColumnMap {
                path: self.path.to_path_buf(),
                message: format!(
                    "`{signal}`: derivative_of needs uniformly spaced time stamps (steps {:.4}..{:.4} s): resample the log first",
                    dts[0],
                    dts[dts.len() - 1]
                ),
            });
        }
        let mut w = ((window_s / dt).round() as usize) | 1;
        w = w.max(5);
        if n < w {
            return Err(LogError::TooShort {
                path: self.path.to_path_buf(),
                message: format!("`{signal}`: {n} samples, fewer than the derivative window ({w})"),
            });
        }
        Ok(savgol_derivative(y, dt, &savgol_weights(w, 2)))
    }
}

/// `v` evaluated at `t + shift` by linear interpolation (held at the ends).
fn shift_series(t: &[f64], v: &[f64], shift: f64) -> Vec<f64> {
    let n = t.len();
    t.iter()
        .map(|&tk| {
            let tq = tk + shift;
            let k = t.partition_point(|&x| x < tq);
            if k == 0 {
                v[0]
            } else if k >= n {
                v[n - 1]
            } else {
                let w = (tq - t[k - 1]) / (t[k] - t[k - 1]);
                v[k - 1] + w * (v[k] - v[k - 1])
            }
        })
        .collect()
}

/// Turns a DataFrame into a raw log through the column map.
fn frame_to_log(
    path: &Path,
    df: &DataFrame,
    map: Option<&ColumnMap>,
) -> Result<ReadOutcome, LogError> {
    let default_map = ColumnMap::default();
    let map = map.unwrap_or(&default_map);
    let spec_of = |name: &str| -> SignalSpec {
        map.signals
            .get(name)
            .cloned()
            .unwrap_or_else(|| SignalSpec::Column(name.to_string()))
    };
    let mut ctx = Ctx {
        path,
        df,
        t: Vec::new(),
        used: Vec::new(),
        warnings: Vec::new(),
    };
    let mut resolved: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let missing_fix = |signal: &str| -> String {
        match signal {
            "accel_cmd" => {
                "name its column in a column map (--columns map.toml), or derive it there: \
                            accel_cmd = { derivative_of = \"vx\" } (see data/columns/README.md)"
                    .into()
            }
            _ => "name its column in a column map (--columns map.toml, see data/columns/README.md)"
                .into(),
        }
    };
    for signal in REQUIRED.iter().chain(&OPTIONAL) {
        let required = REQUIRED.contains(signal);
        let spec = spec_of(signal);
        let values = match &spec {
            SignalSpec::Column(col) => {
                if df.column(col).is_err() {
                    if required {
                        return Err(LogError::MissingColumn {
                            path: path.to_path_buf(),
                            signal: signal.to_string(),
                            column: col.clone(),
                            found: ctx.found(),
                            fix: missing_fix(signal),
                        });
                    }
                    continue;
                }
                ctx.raw_column(signal, col)?
            }
            SignalSpec::Spec(c) => ctx.convert(signal, c, &resolved)?,
        };
        if *signal == "t" {
            ctx.t = values.clone();
        }
        resolved.insert(signal.to_string(), values);
    }
    let mut extra = Vec::new();
    let core = super::table::LapTable::core_column_names();
    for (name, spec) in &map.extra {
        let v = match spec {
            SignalSpec::Column(col) => ctx.raw_column(name, col)?,
            SignalSpec::Spec(c) => ctx.convert(name, c, &resolved)?,
        };
        extra.push(ExtraColumn {
            name: name.clone(),
            values: v,
        });
    }
    if map.map.passthrough {
        for name in df.get_column_names().iter().map(|s| s.as_str()) {
            let taken = ctx.used.iter().any(|u| u == name) || extra.iter().any(|e| e.name == name);
            let numeric = df
                .column(name)
                .map(|c| c.dtype().is_primitive_numeric())
                .unwrap_or(false);
            if !taken && numeric && core.iter().any(|c| c == name) {
                ctx.warnings.push(format!(
                    "{}: column `{name}` is not passed through: the lap table computes its own \
                     `{name}`; a column map can keep it under another name ([extra] \
                     log_{name} = \"{name}\")",
                    path.display()
                ));
                continue;
            }
            if !taken
                && numeric
                && let Some(v) = column_f64(path, df, name)?
            {
                extra.push(ExtraColumn {
                    name: name.to_string(),
                    values: v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect(),
                });
            }
        }
    }
    let get = |name: &str| resolved.get(name);
    let r = |name: &str| get(name).expect("required signals resolved");
    let (t, x, y, psi, vx, vy, wz, steer, acc) = (
        r("t"),
        r("x"),
        r("y"),
        r("psi"),
        r("vx"),
        r("vy"),
        r("yaw_rate"),
        r("steer"),
        r("accel_cmd"),
    );
    let opt = |name: &str, k: usize| get(name).map(|v| v[k]).filter(|v| v.is_finite());
    let n = t.len();
    let state = (0..n)
        .map(|k| StateSample {
            t: t[k],
            x: x[k],
            y: y[k],
            psi: psi[k],
            vx: vx[k],
            vy: vy[k],
            yaw_rate: wz[k],
            ax: opt("ax", k),
            ay: opt("ay", k),
        })
        .collect();
    let control = (0..n)
        .map(|k| ControlSample {
            t: t[k],
            steer: steer[k],
            accel_cmd: acc[k],
            pedal: opt("pedal", k),
        })
        .collect();
    Ok(ReadOutcome {
        log: RawLog {
            state,
            control,
            extra_channels: Vec::new(),
            extra_columns: extra,
            control_on_state_times: true,
        },
        warnings: ctx.warnings,
        pitwall_header: None,
    })
}

/// Path of a column map, for messages.
pub fn describe(map: Option<&Path>) -> String {
    map.map(|p| p.display().to_string())
        .unwrap_or_else(|| "LOG_FORMAT names".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    const CSV: &str = "# schema: pitwall.log\n# config: {\"a\":1,\"b\":2}\n\
        t,x,y,psi,vx,vy,yaw_rate,steer,accel_cmd,wheel\n\
        0.0,1,2,0.1,10,0,0,0.01,0.5,7\n\
        0.1,2,2,0.1,10,0,0,0.02,0.5,8\n";

    #[test]
    fn csv_with_comment_block_reads_values_exactly() {
        let out = read_csv_bytes(Path::new("a.csv"), CSV.as_bytes(), None).unwrap();
        let l = &out.log;
        assert_eq!(l.state.len(), 2);
        assert_eq!(
            (l.state[1].t, l.state[1].x, l.control[1].steer),
            (0.1, 2.0, 0.02)
        );
        assert!(l.control_on_state_times);
        assert_eq!(l.extra_columns[0].name, "wheel");
        assert_eq!(l.extra_columns[0].values, vec![7.0, 8.0]);
    }

    #[test]
    fn columns_named_like_lap_table_columns_are_not_passed_through_or_mapped() {
        // A log column `s` (or `lap`) would collide with the lap table's own: it is left
        // out with a warning naming the column-map fix.
        let csv = CSV
            .replace("accel_cmd,wheel", "accel_cmd,s")
            .replace("0.5,7", "0.5,3");
        let out = read_csv_bytes(
            Path::new("a.csv"),
            csv.replace("0.5,8", "0.5,4").as_bytes(),
            None,
        )
        .unwrap();
        assert!(out.log.extra_columns.is_empty());
        assert!(
            out.warnings
                .iter()
                .any(|w| w.contains("`s` is not passed through") && w.contains("log_s")),
            "{:?}",
            out.warnings
        );
        // Under [extra] it is an error when the map is read.
        let e = ColumnMap::parse(Path::new("m.toml"), "[extra]\nlap = \"wheel\"\n").unwrap_err();
        let e = e.to_string();
        assert!(
            e.contains("m.toml") && e.contains("[extra] `lap`") && e.contains("another name"),
            "{e}"
        );
        let ok = ColumnMap::parse(Path::new("m.toml"), "[extra]\nlog_s = \"s\"\n").unwrap();
        let out = read_csv_bytes(Path::new("a.csv"), csv.as_bytes(), Some(&ok)).unwrap();
        assert_eq!(out.log.extra_columns[0].name, "log_s");
    }

    #[test]
    fn header_starting_with_hash_and_a_map_with_units() {
        let csv = "# time(s),px,py,head(deg),v(km/h),vy,r(deg/s),delta(deg),thr(%),brk\n\
            100.0,0,0,90,36,0,0,1,50,0\n100.04,0.4,0,90,36,0,0,2,0,1000\n100.08,0.8,0,90,36,0,0,3,0,0\n\
            100.12,1.2,0,90,36,0,0,3,0,0\n100.16,1.6,0,90,36,0,0,3,0,0\n";
        let map = ColumnMap::parse(
            Path::new("m.toml"),
            r#"
            [map]
            passthrough = false
            [signals]
            t = "time(s)"
            x = "px"
            y = "py"
            psi = { column = "head(deg)", unit = "deg" }
            vx = { column = "v(km/h)", unit = "km/h" }
            vy = "vy"
            yaw_rate = { column = "r(deg/s)", unit = "deg/s" }
            steer = { column = "delta(deg)", unit = "deg" }
            accel_cmd = { derivative_of = "vx", window_s = 0.2 }
            pedal = { sum = [{ column = "thr(%)", unit = "percent" }, { column = "brk", scale = -0.002 }], clamp = [-1, 1] }
            "#,
        )
        .unwrap();
        let out = read_csv_bytes(Path::new("b.csv"), csv.as_bytes(), Some(&map)).unwrap();
        let l = &out.log;
        // 1e-15: one multiplication by pi/180 or 1/3.6.
        assert!((l.state[0].psi - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        assert!((l.state[0].vx - 10.0).abs() < 1e-14);
        assert!((l.control[1].steer - 2f64.to_radians()).abs() < 1e-15);
        assert_eq!(l.control[0].pedal, Some(0.5));
        assert_eq!(l.control[1].pedal, Some(-1.0)); // -2 clamped
        // d(vx)/dt of a constant: 0 (1e-9: SG weights sum to 0 up to round-off, / dt).
        assert!(l.control.iter().all(|c| c.accel_cmd.abs() < 1e-9));
        assert!(l.extra_columns.is_empty());
        assert!(
            out.warnings
                .iter()
                .any(|w| w.contains("derived as d(vx)/dt")),
            "{:?}",
            out.warnings
        );
    }

    #[test]
    fn a_short_or_long_row_is_refused_by_line_and_not_read_as_nan() {
        let short = CSV.replace("0.1,2,2,0.1,10,0,0,0.02,0.5,8", "0.1,2,2,0.1");
        let m = read_csv_bytes(Path::new("r.csv"), short.as_bytes(), None)
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("r.csv")
                && m.contains("line 5")
                && m.contains("4 fields where the header has 10"),
            "{m}"
        );
        let long = CSV.replace(",7\n", ",7,9\n");
        let m = read_csv_bytes(Path::new("r.csv"), long.as_bytes(), None)
            .unwrap_err()
            .to_string();
        assert!(m.contains("line 4") && m.contains("11 fields"), "{m}");
        let mid = CSV.replace("0.0,1,2,0.1,10,0,0,0.01,0.5,7", "0.0,1,2");
        let m = read_csv_bytes(Path::new("r.csv"), mid.as_bytes(), None)
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("line 4") && m.contains("fix or drop the row"),
            "{m}"
        );
        // A quoted number is one field.
        let text = CSV.replace(",7\n", ",\"7\"\n");
        let out = read_csv_bytes(Path::new("q.csv"), text.as_bytes(), None).unwrap();
        assert_eq!(out.log.extra_columns[0].values, vec![7.0, 8.0]);
        let quoted = CSV.replace(",wheel\n", ",\"wheel, left\"\n");
        let out = read_csv_bytes(Path::new("q.csv"), quoted.as_bytes(), None).unwrap();
        assert_eq!(out.log.extra_columns[0].name, "wheel, left");
        assert_eq!(out.log.extra_columns[0].values, vec![7.0, 8.0]);
    }

    #[test]
    fn non_utf8_data_is_located_but_a_latin1_header_is_read() {
        let mut bytes = CSV.replace("wheel", "wheel_deg").into_bytes();
        let i = bytes.windows(3).position(|w| w == b"deg").unwrap();
        bytes.splice(i..i + 3, [0xb0]); // Latin-1 degree sign in an unused column's name
        let out = read_csv_bytes(Path::new("l.csv"), &bytes, None).unwrap();
        assert_eq!(out.log.state.len(), 2);
        let n = bytes.len();
        bytes[n - 2] = 0xe9; // in the last data row
        let m = read_csv_bytes(Path::new("l.csv"), &bytes, None)
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("l.csv") && m.contains("not UTF-8") && m.contains("line 5, column"),
            "{m}"
        );
    }

    #[test]
    fn a_byte_order_mark_is_not_part_of_the_first_line() {
        let with_bom = format!("\u{feff}{CSV}");
        let out = read_csv_bytes(Path::new("b.csv"), with_bom.as_bytes(), None).unwrap();
        assert_eq!(out.log.state.len(), 2);
        let bare = format!("\u{feff}{}", CSV.split_once("}\n").unwrap().1);
        let out = read_csv_bytes(Path::new("b.csv"), bare.as_bytes(), None).unwrap();
        assert_eq!(out.log.state[1].x, 2.0);
    }

    #[test]
    fn missing_accel_cmd_names_the_fix() {
        let csv = "t,x,y,psi,vx,vy,yaw_rate,steer\n0,0,0,0,0,0,0,0\n";
        let e = read_csv_bytes(Path::new("c.csv"), csv.as_bytes(), None).unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains("c.csv") && m.contains("accel_cmd") && m.contains("derivative_of"),
            "{m}"
        );
    }

    #[test]
    fn bad_maps_are_refused_with_the_reason() {
        let p = Path::new("m.toml");
        let e = ColumnMap::parse(p, "[signals]\nspeed = \"v\"\n").unwrap_err();
        assert!(e.to_string().contains("not a LOG_FORMAT signal"), "{e}");
        let e = ColumnMap::parse(
            p,
            "[signals]\nsteer = { column = \"d\", unit = \"grad\" }\n",
        )
        .unwrap_err();
        assert!(e.to_string().contains("unknown unit `grad`"), "{e}");
        let e = ColumnMap::parse(p, "[signals]\nsteer = { unit = \"deg\" }\n").unwrap_err();
        assert!(e.to_string().contains("exactly one of"), "{e}");
        // A reversed or NaN clamp and a non-finite scale are refused when the map is read
        // (they reached f64::clamp, which panics, or made the signal all NaN).
        for (spec, want) in [
            ("clamp = [1.0, -1.0]", "low <= high"),
            ("clamp = [nan, 1.0]", "low <= high"),
            ("scale = inf", "scale = inf must be a finite number"),
            ("shift_s = nan", "shift_s = NaN must be a finite number"),
            ("shift_s = 1000", "shift_s = 1000 s is beyond +-5 s"),
            ("shift_s = -5.5", "shift_s = -5.5 s is beyond +-5 s"),
        ] {
            let text = format!("[signals]\npedal = {{ column = \"p\", {spec} }}\n");
            let e = ColumnMap::parse(p, &text).unwrap_err().to_string();
            assert!(
                e.contains("m.toml") && e.contains("`pedal`") && e.contains(want),
                "{e}"
            );
        }
        let e = ColumnMap::parse(p, "[signals]\npedal = { sum = [] }\n").unwrap_err();
        assert!(e.to_string().contains("at least one term"), "{e}");
    }

    #[test]
    fn shift_undoes_a_lag() {
        let t: Vec<f64> = (0..10).map(|k| k as f64 * 0.1).collect();
        let v: Vec<f64> = t.iter().map(|t| 3.0 * t).collect();
        let s = shift_series(&t, &v, 0.2);
        // 1e-12: linear interpolation of a linear function, round-off only.
        assert!((s[3] - 3.0 * 0.5).abs() < 1e-12);
        assert_eq!(s[9], v[9]); // held at the end
    }
}
