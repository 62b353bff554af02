//! Reading and writing the TUM racetrack-database CSV layout.
//!
//! `# x_m,y_m,w_tr_right_m,w_tr_left_m[,z_m][,bank_rad]`, one row per centre-line point of a
//! closed circuit, the last point not repeating the first.

use std::path::Path;

use super::TrackError;

/// The centre-line points of a track file as read, before smoothing.
#[derive(Debug, Clone, Default)]
pub struct RawTrack {
    /// Centre-line x (m).
    pub x_m: Vec<f64>,
    /// Centre-line y (m).
    pub y_m: Vec<f64>,
    /// Distance from the centre line to the right bound (m).
    pub w_right_m: Vec<f64>,
    /// Distance from the centre line to the left bound (m).
    pub w_left_m: Vec<f64>,
    /// Elevation (m), when the file has `z_m`.
    pub z_m: Option<Vec<f64>>,
    /// Banking (rad, positive when the left edge is lower), when the file has `bank_rad`.
    pub bank_rad: Option<Vec<f64>>,
    /// 1-based line number of each point in its file (for error messages).
    pub line: Vec<usize>,
}

impl RawTrack {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.x_m.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.x_m.is_empty()
    }
}

const REQUIRED: [&str; 4] = ["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"];

/// Reads a TUM track CSV.
pub fn read_csv(path: &Path) -> Result<RawTrack, TrackError> {
    let text = crate::artefact::read_text(path).map_err(|source| TrackError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_csv(&text, path)
}

/// Parses TUM track CSV text (`path` is used in messages only).
pub fn parse_csv(text: &str, path: &Path) -> Result<RawTrack, TrackError> {
    let perr = |line: usize, message: String| TrackError::Parse {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut columns: Option<Vec<String>> = None;
    let mut raw = RawTrack::default();
    let mut idx = [0usize; 4];
    let mut iz = None;
    let mut ib = None;
    for (ln0, line) in text.lines().enumerate() {
        let ln = ln0 + 1;
        let t = line.trim();
        if t.is_empty() {
            continue;
        }
        if columns.is_none() {
            let header = t.trim_start_matches('#').trim();
            let names: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
            let looks_numeric = names.iter().all(|n| n.parse::<f64>().is_ok());
            let names = if looks_numeric {
                if names.len() != 4 {
                    return Err(perr(
                        ln,
                        format!(
                            "no header line and {} columns: add the header `# {}` (plus `,z_m,bank_rad` if present)",
                            names.len(),
                            REQUIRED.join(",")
                        ),
                    ));
                }
                REQUIRED.iter().map(|s| s.to_string()).collect()
            } else {
                names
            };
            for (k, want) in REQUIRED.iter().enumerate() {
                idx[k] = names.iter().position(|n| n == want).ok_or_else(|| {
                    perr(
                        ln,
                        format!(
                            "missing column `{want}` in header `{header}`: the TUM layout is `# {}`",
                            REQUIRED.join(",")
                        ),
                    )
                })?;
            }
            iz = names.iter().position(|n| n == "z_m");
            ib = names.iter().position(|n| n == "bank_rad");
            if iz.is_some() {
                raw.z_m = Some(Vec::new());
            }
            if ib.is_some() {
                raw.bank_rad = Some(Vec::new());
            }
            columns = Some(names);
            if !looks_numeric {
                continue;
            }
        }
        if t.starts_with('#') {
            continue;
        }
        let names = columns.as_ref().expect("header parsed");
        let fields: Vec<&str> = t.split(',').map(str::trim).collect();
        if fields.len() != names.len() {
            return Err(perr(
                ln,
                format!("{} fields, the header has {}", fields.len(), names.len()),
            ));
        }
        let num = |k: usize| -> Result<f64, TrackError> {
            let v: f64 = fields[k].parse().map_err(|_| {
                perr(
                    ln,
                    format!("`{}` in column `{}` is not a number", fields[k], names[k]),
                )
            })?;
            if !v.is_finite() {
                return Err(TrackError::NotFinite {
                    path: path.to_path_buf(),
                    line: ln,
                    column: names[k].clone(),
                    value: fields[k].to_string(),
                });
            }
            Ok(v)
        };
        raw.x_m.push(num(idx[0])?);
        raw.y_m.push(num(idx[1])?);
        let wr = num(idx[2])?;
        let wl = num(idx[3])?;
        for (v, k) in [(wr, idx[2]), (wl, idx[3])] {
            if v <= 0.0 {
                return Err(TrackError::BadWidth {
                    path: path.to_path_buf(),
                    line: ln,
                    column: names[k].clone(),
                    value: v,
                });
            }
        }
        raw.w_right_m.push(wr);
        raw.w_left_m.push(wl);
        if let (Some(k), Some(z)) = (iz, raw.z_m.as_mut()) {
            z.push(num(k)?);
        }
        if let (Some(k), Some(b)) = (ib, raw.bank_rad.as_mut()) {
            b.push(num(k)?);
        }
        raw.line.push(ln);
    }
    Ok(raw)
}

/// Writes points in the TUM layout (with `z_m`/`bank_rad` when present).
pub fn to_csv_string(raw: &RawTrack) -> String {
    let mut s = String::from("# x_m,y_m,w_tr_right_m,w_tr_left_m");
    if raw.z_m.is_some() {
        s.push_str(",z_m");
    }
    if raw.bank_rad.is_some() {
        s.push_str(",bank_rad");
    }
    s.push('\n');
    for i in 0..raw.len() {
        s.push_str(&format!(
            "{:.4},{:.4},{:.4},{:.4}",
            raw.x_m[i], raw.y_m[i], raw.w_right_m[i], raw.w_left_m[i]
        ));
        if let Some(z) = &raw.z_m {
            s.push_str(&format!(",{:.4}", z[i]));
        }
        if let Some(b) = &raw.bank_rad {
            s.push_str(&format!(",{:.6}", b[i]));
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_tum_header_and_optional_columns() {
        let t = "# x_m,y_m,w_tr_right_m,w_tr_left_m,z_m\n0,0,5,5,1\n1,0,5,5,2\n";
        let r = parse_csv(t, Path::new("t.csv")).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r.z_m.as_deref(), Some(&[1.0, 2.0][..]));
        assert!(r.bank_rad.is_none());
    }

    #[test]
    fn nan_names_line_and_column() {
        let t = "# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,5,5\n1,NaN,5,5\n";
        let e = parse_csv(t, Path::new("t.csv")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("t.csv:3") && msg.contains("y_m"), "{msg}");
    }

    #[test]
    fn missing_column_says_the_layout() {
        let t = "# x_m,y_m,w_right\n0,0,5\n";
        let e = parse_csv(t, Path::new("t.csv")).unwrap_err().to_string();
        assert!(e.contains("w_tr_right_m"), "{e}");
    }

    #[test]
    fn negative_width_is_refused() {
        let t = "# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,-5,5\n";
        let e = parse_csv(t, Path::new("t.csv")).unwrap_err();
        assert!(matches!(e, TrackError::BadWidth { line: 2, .. }), "{e}");
    }
}
