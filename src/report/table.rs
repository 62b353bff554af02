//! Tables: write CSV and Markdown with a `# key: value` header block; read any CSV or
//! Parquet file (polars), pull typed columns out of it with errors that name the file and
//! the column, and run SQL over it.
//!
//! CSV files start with [`Header::to_comment_block`] (`# schema: ...` lines), then a header
//! row. Floats are written in shortest round-trip form (scientific below 1e-5 and from
//! 1e16), NaN as an empty field. Markdown files carry the same block inside an HTML comment
//! (so it does not render as headings), then a pipe table. [`read_table`] skips `#` lines,
//! so pitwall's CSVs read back directly.

use std::fmt::Write as _;
use std::path::Path;

use polars::prelude::*;

use super::ReportError;
use crate::artefact::{self, Header};

/// One column of a [`Table`].
#[derive(Debug, Clone, PartialEq)]
pub enum Column {
    /// Floating point values.
    F64(Vec<f64>),
    /// Integers.
    I64(Vec<i64>),
    /// Text.
    Str(Vec<String>),
}

impl Column {
    fn len(&self) -> usize {
        match self {
            Column::F64(v) => v.len(),
            Column::I64(v) => v.len(),
            Column::Str(v) => v.len(),
        }
    }
}

/// A small column table for reports.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    names: Vec<String>,
    columns: Vec<Column>,
}

/// Shortest round-trip text of `v` (scientific for very small or large magnitudes).
pub fn format_f64(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else if v != 0.0 && v.is_finite() && (v.abs() < 1e-5 || v.abs() >= 1e16) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// `v` with `digits` significant digits (for Markdown).
pub fn format_sig(v: f64, digits: usize) -> String {
    if !v.is_finite() {
        return if v.is_nan() {
            "–".into()
        } else {
            format!("{v}")
        };
    }
    if v == 0.0 {
        return "0".into();
    }
    let mag = v.abs().log10().floor() as i32;
    if !(-4..=6).contains(&mag) {
        return format!("{:.*e}", digits.saturating_sub(1), v);
    }
    let decimals = (digits as i32 - 1 - mag).max(0) as usize;
    format!("{v:.decimals$}")
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

impl Table {
    /// An empty table.
    pub fn new() -> Self {
        Self::default()
    }

    #[track_caller]
    fn push(&mut self, name: &str, col: Column) {
        if let Some(first) = self.columns.first() {
            assert_eq!(
                first.len(),
                col.len(),
                "column `{name}` has a different length"
            );
        }
        self.names.push(name.to_string());
        self.columns.push(col);
    }

    /// Appends a float column.
    #[track_caller]
    pub fn push_f64(&mut self, name: &str, values: Vec<f64>) -> &mut Self {
        self.push(name, Column::F64(values));
        self
    }

    /// Appends an integer column.
    #[track_caller]
    pub fn push_i64(&mut self, name: &str, values: Vec<i64>) -> &mut Self {
        self.push(name, Column::I64(values));
        self
    }

    /// Appends a text column.
    #[track_caller]
    pub fn push_str(&mut self, name: &str, values: Vec<String>) -> &mut Self {
        self.push(name, Column::Str(values));
        self
    }

    /// Rows.
    pub fn n_rows(&self) -> usize {
        self.columns.first().map_or(0, Column::len)
    }

    /// Column names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The column called `name`.
    pub fn column(&self, name: &str) -> Option<&Column> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| &self.columns[i])
    }

    fn cell(&self, c: usize, r: usize, digits: Option<usize>) -> String {
        match &self.columns[c] {
            Column::F64(v) => match digits {
                Some(d) => format_sig(v[r], d),
                None => format_f64(v[r]),
            },
            Column::I64(v) => v[r].to_string(),
            Column::Str(v) => v[r].clone(),
        }
    }

    /// CSV text: header block, header row, rows.
    pub fn to_csv_string(&self, header: &Header) -> String {
        let mut s = header.to_comment_block();
        let names: Vec<String> = self.names.iter().map(|n| csv_field(n)).collect();
        s.push_str(&names.join(","));
        s.push('\n');
        for r in 0..self.n_rows() {
            let row: Vec<String> = (0..self.columns.len())
                .map(|c| csv_field(&self.cell(c, r, None)))
                .collect();
            s.push_str(&row.join(","));
            s.push('\n');
        }
        s
    }

    /// Markdown text with floats at `digits` significant digits.
    pub fn to_markdown_string(&self, header: &Header, digits: usize) -> String {
        let mut s = String::from("<!--\n");
        s.push_str(&header.to_comment_block());
        s.push_str("-->\n\n");
        let esc = |t: &str| t.replace('|', "\\|");
        let _ = writeln!(
            s,
            "| {} |",
            self.names
                .iter()
                .map(|n| esc(n))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        let align: Vec<&str> = self
            .columns
            .iter()
            .map(|c| {
                if matches!(c, Column::Str(_)) {
                    "---"
                } else {
                    "---:"
                }
            })
            .collect();
        let _ = writeln!(s, "|{}|", align.join("|"));
        for r in 0..self.n_rows() {
            let row: Vec<String> = (0..self.columns.len())
                .map(|c| esc(&self.cell(c, r, Some(digits))))
                .collect();
            let _ = writeln!(s, "| {} |", row.join(" | "));
        }
        s
    }

    /// Writes CSV atomically.
    pub fn write_csv(&self, path: &Path, header: &Header) -> Result<(), ReportError> {
        Ok(artefact::write_bytes_atomic(
            path,
            self.to_csv_string(header).as_bytes(),
        )?)
    }

    /// Writes Markdown atomically.
    pub fn write_markdown(
        &self,
        path: &Path,
        header: &Header,
        digits: usize,
    ) -> Result<(), ReportError> {
        Ok(artefact::write_bytes_atomic(
            path,
            self.to_markdown_string(header, digits).as_bytes(),
        )?)
    }
}

/// Reads a CSV file's text for polars: refuses text that is not UTF-8 (saying where) and a
/// header that names one column twice (polars would rename the second copy and every reader
/// by name would silently take the first); returns the text from the header on, without a
/// byte-order mark or the comment and blank lines before it (polars takes a blank line
/// there for an empty header).
fn csv_text(path: &Path, sep: char) -> Result<String, ReportError> {
    let read = |message: String| ReportError::Read {
        path: path.to_path_buf(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| read(e.to_string()))?;
    if let Some(m) = crate::artefact::utf8_problem(&bytes) {
        return Err(read(m));
    }
    let mut text = std::str::from_utf8(crate::artefact::strip_bom(&bytes))
        .expect("checked")
        .to_owned();
    // The header is the first record that is not blank or a `#` comment.
    let mut names = Vec::new();
    let mut header_line = 1;
    crate::artefact::scan_csv(&text, sep, |line, fields| {
        names = fields.to_vec();
        header_line = line;
        false
    });
    for (j, name) in names.iter().enumerate() {
        // Empty names (a spreadsheet's trailing empty columns) get generated names.
        if name.is_empty() {
            continue;
        }
        if let Some(i) = names[..j].iter().position(|n| n == name) {
            return Err(read(format!(
                "the header names column `{name}` twice (columns {} and {}): rename one, or drop \
                 the copy",
                i + 1,
                j + 1
            )));
        }
    }
    let start: usize = text
        .split_inclusive('\n')
        .take(header_line - 1)
        .map(str::len)
        .sum();
    text.drain(..start);
    Ok(text)
}

/// Reads a CSV (`.csv`, `#` lines skipped) or Parquet (`.parquet`) file.
pub fn read_table(path: &Path) -> Result<DataFrame, ReportError> {
    let read = |message: String| ReportError::Read {
        path: path.to_path_buf(),
        message,
    };
    if !path.exists() {
        return Err(read("no such file".into()));
    }
    let ext = crate::artefact::extension_lower(path);
    match ext.as_str() {
        "csv" | "txt" | "tsv" => {
            let sep = if ext == "tsv" { b'\t' } else { b',' };
            let text = csv_text(path, sep as char)?;
            CsvReadOptions::default()
                .with_has_header(true)
                .with_infer_schema_length(Some(10_000))
                .map_parse_options(|p| p.with_comment_prefix(Some("#")).with_separator(sep))
                .into_reader_with_file_handle(std::io::Cursor::new(text.into_bytes()))
                .finish()
                .map_err(|e| read(format!("not a readable CSV table ({e})")))
        }
        "parquet" | "pq" => {
            let f = std::fs::File::open(path).map_err(|e| read(e.to_string()))?;
            ParquetReader::new(f)
                .finish()
                .map_err(|e| read(format!("not a readable Parquet file ({e})")))
        }
        _ => Err(read(format!(
            "unknown table type `.{ext}`: pass a .csv or .parquet file"
        ))),
    }
}

/// Column names of a table.
pub fn column_names(df: &DataFrame) -> Vec<String> {
    df.get_column_names()
        .iter()
        .map(|s| s.to_string())
        .collect()
}

/// Whether the table has a column `name`.
pub fn has_column(df: &DataFrame, name: &str) -> bool {
    df.column(name).is_ok()
}

fn missing(df: &DataFrame, path: &Path, name: &str, hint: &str) -> ReportError {
    ReportError::MissingColumn {
        path: path.to_path_buf(),
        column: name.to_string(),
        available: column_names(df).join(", "),
        hint: hint.to_string(),
    }
}

/// A numeric column as f64; nulls and non-numeric text are errors naming the row.
/// `hint` completes the missing-column message (e.g. "pass `--features` with existing columns").
pub fn column_f64(
    df: &DataFrame,
    path: &Path,
    name: &str,
    hint: &str,
) -> Result<Vec<f64>, ReportError> {
    let col = df.column(name).map_err(|_| missing(df, path, name, hint))?;
    let bad = |row: usize, message: String| ReportError::BadValue {
        path: path.to_path_buf(),
        column: name.to_string(),
        row,
        message,
    };
    // Polars' CSV inference reads a float column whose first value is `NaN` as text: parse
    // text columns here so that such values reach the finiteness check with their row.
    if col.dtype() == &DataType::String {
        let ca = col.str().map_err(|e| bad(0, e.to_string()))?;
        return ca
            .iter()
            .enumerate()
            .map(|(i, v)| match v {
                None => Err(bad(i, "missing value: fill or drop the row".into())),
                Some(t) => t.trim().parse::<f64>().map_err(|_| {
                    bad(
                        i,
                        format!(
                            "`{t}` is not a number (the column is not numeric): make it numeric"
                        ),
                    )
                }),
            })
            .collect();
    }
    if !col.dtype().is_primitive_numeric() && !col.dtype().is_bool() {
        return Err(bad(
            0,
            format!(
                "type {} is not numeric: choose a numeric column",
                col.dtype()
            ),
        ));
    }
    let cast = col
        .cast(&DataType::Float64)
        .map_err(|e| bad(0, e.to_string()))?;
    let ca = cast.f64().map_err(|e| bad(0, e.to_string()))?;
    ca.iter()
        .enumerate()
        .map(|(i, v)| v.ok_or_else(|| bad(i, "missing value: fill or drop the row".into())))
        .collect()
}

/// An integer column (e.g. `lap`); nulls are errors.
pub fn column_i64(
    df: &DataFrame,
    path: &Path,
    name: &str,
    hint: &str,
) -> Result<Vec<i64>, ReportError> {
    let col = df.column(name).map_err(|_| missing(df, path, name, hint))?;
    let bad = |row: usize, message: String| ReportError::BadValue {
        path: path.to_path_buf(),
        column: name.to_string(),
        row,
        message,
    };
    if !col.dtype().is_integer() {
        return Err(bad(
            0,
            format!("type {} is not an integer type", col.dtype()),
        ));
    }
    let cast = col
        .cast(&DataType::Int64)
        .map_err(|e| bad(0, e.to_string()))?;
    let ca = cast.i64().map_err(|e| bad(0, e.to_string()))?;
    ca.iter()
        .enumerate()
        .map(|(i, v)| v.ok_or_else(|| bad(i, "missing value: fill or drop the row".into())))
        .collect()
}

/// A text column; nulls become empty strings.
pub fn column_str(
    df: &DataFrame,
    path: &Path,
    name: &str,
    hint: &str,
) -> Result<Vec<String>, ReportError> {
    let col = df.column(name).map_err(|_| missing(df, path, name, hint))?;
    let cast = col
        .cast(&DataType::String)
        .map_err(|e| ReportError::BadValue {
            path: path.to_path_buf(),
            column: name.to_string(),
            row: 0,
            message: e.to_string(),
        })?;
    let ca = cast.str().expect("cast to String gives a string column");
    Ok(ca.iter().map(|v| v.unwrap_or("").to_string()).collect())
}

/// Runs `sql` over the table in `path`, which is registered as `t`
/// (e.g. `SELECT lap, avg(vx) FROM t GROUP BY lap`).
pub fn query(path: &Path, sql: &str) -> Result<DataFrame, ReportError> {
    let df = read_table(path)?;
    let mut ctx = polars::sql::SQLContext::new();
    ctx.register("t", df.lazy());
    ctx.execute(sql)
        .and_then(|lf| lf.collect())
        .map_err(|e| ReportError::Read {
            path: path.to_path_buf(),
            message: format!("SQL query failed ({e}): {sql}"),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Table {
        let mut t = Table::new();
        t.push_str("output", vec!["y1".into(), "a,b".into()])
            .push_f64("rmse", vec![0.15, 1e-7])
            .push_i64("n", vec![3, 4])
            .push_f64("nlpd", vec![f64::NAN, -0.5]);
        t
    }

    #[test]
    fn csv_round_trips_through_the_reader() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        let h = Header::new("pitwall.test", 1);
        sample().write_csv(&p, &h).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(
            text.starts_with("# schema: pitwall.test\n# version: 1\n"),
            "{text}"
        );
        assert!(text.contains("\"a,b\",1e-7,4,-0.5"), "{text}");
        let df = read_table(&p).unwrap();
        assert_eq!(column_f64(&df, &p, "rmse", "").unwrap(), vec![0.15, 1e-7]);
        assert_eq!(column_i64(&df, &p, "n", "").unwrap(), vec![3, 4]);
        assert_eq!(
            column_str(&df, &p, "output", "").unwrap(),
            vec!["y1", "a,b"]
        );
        let e = column_f64(&df, &p, "nlpd", "").unwrap_err();
        assert!(matches!(&e, ReportError::BadValue { row: 0, .. }), "{e}");
        let e = column_f64(&df, &p, "vy", "pass --features with existing columns").unwrap_err();
        assert!(
            e.to_string().contains("no column `vy`")
                && e.to_string().contains("output, rmse, n, nlpd"),
            "{e}"
        );
        let e = column_f64(&df, &p, "output", "").unwrap_err();
        assert!(e.to_string().contains("not numeric"), "{e}");
        let q = query(&p, "SELECT sum(n) AS s FROM t").unwrap();
        assert_eq!(column_i64(&q, &p, "s", "").unwrap(), vec![7]);
    }

    #[test]
    fn markdown_hides_the_header_and_formats_digits() {
        let md = sample().to_markdown_string(&Header::new("pitwall.test", 1), 3);
        assert!(md.starts_with("<!--\n# schema: pitwall.test\n"), "{md}");
        assert!(
            md.contains(
                "| output | rmse | n | nlpd |\n|---|---:|---:|---:|\n| y1 | 0.150 | 3 | – |"
            ),
            "{md}"
        );
        assert!(md.contains("| a,b | 1.00e-7 | 4 | -0.500 |"), "{md}");
    }

    #[test]
    fn a_header_naming_a_column_twice_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("dup.csv");
        std::fs::write(&p, "# schema: x\nvy,\"a,b\",steer,vy\n1,2,3,4\n").unwrap();
        let e = read_table(&p).unwrap_err().to_string();
        assert!(
            e.contains("dup.csv") && e.contains("`vy` twice") && e.contains("columns 1 and 4"),
            "{e}"
        );
        std::fs::write(&p, b"vy,steer\n1,\xe92\n").unwrap();
        let e = read_table(&p).unwrap_err().to_string();
        assert!(
            e.contains("not UTF-8") && e.contains("line 2, column 3"),
            "{e}"
        );
        // A byte-order mark, a blank line before the header and empty trailing names.
        for text in [
            "\u{feff}# c\n\nvy,steer,,\n1,2,,\n",
            "# c\r\n\r\nvy,steer,,\r\n1,2,,\r\n",
            "\nvy,steer,,\n1,2,,\n",
        ] {
            std::fs::write(&p, text).unwrap();
            let df = read_table(&p).unwrap();
            assert_eq!(df.shape(), (1, 4), "{text:?}");
            assert_eq!(column_f64(&df, &p, "steer", "").unwrap(), vec![2.0]);
        }
        std::fs::write(&p, "\u{feff}\nvy,steer,vy\n1,2,3\n").unwrap();
        let e = read_table(&p).unwrap_err().to_string();
        assert!(e.contains("`vy` twice"), "{e}");
        // A separator inside quotes is part of the name, not a second column.
        std::fs::write(&p, "\"a,b\",a,b\n1,2,3\n").unwrap();
        assert_eq!(read_table(&p).unwrap().width(), 3);
    }

    #[test]
    fn unreadable_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let e = read_table(&dir.path().join("nope.csv")).unwrap_err();
        assert!(
            e.to_string().contains("nope.csv") && e.to_string().contains("no such file"),
            "{e}"
        );
        let p = dir.path().join("x.json");
        std::fs::write(&p, "{}").unwrap();
        let e = read_table(&p).unwrap_err();
        assert!(
            e.to_string().contains("pass a .csv or .parquet file"),
            "{e}"
        );
    }
}
