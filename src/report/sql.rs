//! SQL over lap tables: polars SQL on named Parquet tables, results as a DataFrame, CSV
//! (with the pitwall `# key: value` header block), Parquet or JSON rows.
//!
//! `pitwall query queries/lap_summary.sql --table laps=laps.parquet` registers each
//! `NAME=FILE` as a table and runs the file's single SQL statement (comments with `--` are
//! fine). Tables are read whole: lap tables are small (an hour at 20 Hz is 72 000 rows).

use std::path::{Path, PathBuf};

use polars::prelude::*;
use polars::sql::SQLContext;

use crate::artefact::{self, Header};

/// Errors of the SQL runner.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SqlError {
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// The query failed (syntax, unknown column or table).
    #[error("{path}: the query failed: {message}; tables: {tables}")]
    Query {
        /// The SQL file.
        path: PathBuf,
        /// Polars' message.
        message: String,
        /// The registered tables with their columns.
        tables: String,
    },
    /// The SQL file is not one query (a SELECT, or WITH ... SELECT).
    #[error(
        "{path}: `{found}` is not a query: pitwall query runs one SELECT (or WITH ... SELECT) \
         statement over copies of the tables and writes nothing back"
    )]
    NotAQuery {
        /// The SQL file.
        path: PathBuf,
        /// The statement's first word.
        found: String,
    },
    /// Two `--table` arguments give one name.
    #[error("--table {0}: the name is given twice; give each table its own name")]
    DuplicateTable(String),
    /// A `--table` argument is malformed.
    #[error("--table `{0}`: write NAME=FILE.parquet, e.g. --table laps=laps.parquet")]
    TableArg(String),
    /// Output problems.
    #[error(transparent)]
    Artefact(#[from] artefact::ArtefactError),
}

/// Parses `NAME=FILE`.
pub fn parse_table_arg(s: &str) -> Result<(String, PathBuf), SqlError> {
    match s.split_once('=') {
        Some((name, file))
            if !name.is_empty()
                && !file.is_empty()
                && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') =>
        {
            Ok((name.to_string(), PathBuf::from(file)))
        }
        _ => Err(SqlError::TableArg(s.to_string())),
    }
}

/// Reads a table file (Parquet, or CSV by extension).
pub fn read_table(path: &Path) -> Result<DataFrame, SqlError> {
    let err = |e: &dyn std::fmt::Display| SqlError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let ext = crate::artefact::extension_lower(path);
    if ext == "csv" {
        CsvReadOptions::default()
            .with_parse_options(CsvParseOptions::default().with_comment_prefix(Some("#")))
            .try_into_reader_with_file_path(Some(path.to_path_buf()))
            .and_then(|r| r.finish())
            .map_err(|e| err(&e))
    } else {
        let f = std::fs::File::open(path).map_err(|e| err(&e))?;
        ParquetReader::new(f).finish().map_err(|e| err(&e))
    }
}

/// The first word of `sql` after `--` and `/* */` comments.
fn first_word(sql: &str) -> String {
    let mut rest = sql.trim_start_matches('\u{feff}').trim_start();
    loop {
        if let Some(r) = rest.strip_prefix("--") {
            rest = r.split_once('\n').map_or("", |(_, b)| b).trim_start();
        } else if let Some(r) = rest.strip_prefix("/*") {
            rest = r.split_once("*/").map_or("", |(_, b)| b).trim_start();
        } else {
            break;
        }
    }
    if rest.starts_with('(') {
        return "(".into();
    }
    rest.chars()
        .take_while(|c| c.is_ascii_alphabetic())
        .collect()
}

/// Runs `sql` (read from `sql_path`, which names it in errors) over the named tables.
pub fn run_query(
    sql_path: &Path,
    sql: &str,
    tables: &[(String, PathBuf)],
) -> Result<DataFrame, SqlError> {
    let sql = sql.trim_start_matches('\u{feff}');
    let first = first_word(sql);
    if !(first.eq_ignore_ascii_case("select")
        || first.eq_ignore_ascii_case("with")
        || first.starts_with('('))
    {
        return Err(SqlError::NotAQuery {
            path: sql_path.to_path_buf(),
            found: if first.is_empty() {
                "(empty)".into()
            } else {
                first
            },
        });
    }
    for (i, (name, _)) in tables.iter().enumerate() {
        if tables[..i].iter().any(|(n, _)| n == name) {
            return Err(SqlError::DuplicateTable(name.clone()));
        }
    }
    let mut ctx = SQLContext::new();
    let mut listing = Vec::new();
    for (name, path) in tables {
        let df = read_table(path)?;
        listing.push(format!(
            "{name} ({})",
            df.get_column_names()
                .iter()
                .map(|c| c.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ));
        ctx.register(name, df.lazy());
    }
    let qerr = |e: PolarsError| SqlError::Query {
        path: sql_path.to_path_buf(),
        message: e.to_string(),
        tables: if listing.is_empty() {
            "none (pass --table NAME=FILE)".into()
        } else {
            listing.join("; ")
        },
    };
    ctx.execute(sql).and_then(|lf| lf.collect()).map_err(qerr)
}

/// The result as JSON rows `[{column: value, ...}, ...]`.
pub fn to_json_rows(df: &DataFrame) -> Vec<serde_json::Value> {
    let cols = df.columns();
    (0..df.height())
        .map(|i| {
            let mut row = serde_json::Map::new();
            for c in cols {
                let v = match c.get(i) {
                    Ok(AnyValue::Null) | Err(_) => serde_json::Value::Null,
                    Ok(AnyValue::Boolean(b)) => b.into(),
                    Ok(AnyValue::String(s)) => s.into(),
                    Ok(AnyValue::StringOwned(s)) => s.as_str().into(),
                    Ok(AnyValue::Float64(x)) => {
                        serde_json::Number::from_f64(x).map_or(serde_json::Value::Null, Into::into)
                    }
                    Ok(AnyValue::Float32(x)) => serde_json::Number::from_f64(x as f64)
                        .map_or(serde_json::Value::Null, Into::into),
                    Ok(v) => match v.extract::<i64>() {
                        Some(n) => n.into(),
                        None => v.to_string().into(),
                    },
                };
                row.insert(c.name().to_string(), v);
            }
            serde_json::Value::Object(row)
        })
        .collect()
}

/// Writes the result to `path`: CSV with the header's `# key: value` block, or Parquet with
/// the header in its key-value metadata; atomically.
pub fn write_result(path: &Path, df: &mut DataFrame, header: &Header) -> Result<(), SqlError> {
    let ext = crate::artefact::extension_lower(path);
    let other = |e: PolarsError| std::io::Error::other(e.to_string());
    if ext == "parquet" {
        artefact::write_atomic(path, |f| {
            ParquetWriter::new(&mut *f)
                .with_key_value_metadata(Some(crate::log::table::kv_metadata(header)))
                .finish(df)
                .map(|_| ())
                .map_err(other)
        })?;
    } else {
        artefact::write_atomic(path, |f| {
            use std::io::Write;
            f.write_all(header.to_comment_block().as_bytes())?;
            CsvWriter::new(&mut *f).finish(df).map_err(other)
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_over_a_parquet_table() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.parquet");
        let mut df = df!("lap" => [0i32, 1, 1, 2], "vx" => [1.0, 2.0, 4.0, 8.0]).unwrap();
        ParquetWriter::new(std::fs::File::create(&p).unwrap())
            .finish(&mut df)
            .unwrap();
        let tables = vec![parse_table_arg(&format!("laps={}", p.display())).unwrap()];
        let sql = "-- mean speed per lap\nSELECT lap, AVG(vx) AS vx_mean FROM laps GROUP BY lap ORDER BY lap";
        let out = run_query(Path::new("q.sql"), sql, &tables).unwrap();
        let rows = to_json_rows(&out);
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[1]["vx_mean"], 3.0);
        assert_eq!(rows[2]["lap"], 2);
        let e = run_query(Path::new("q.sql"), "SELECT nope FROM laps", &tables).unwrap_err();
        assert!(
            e.to_string().contains("q.sql") && e.to_string().contains("laps (lap, vx)"),
            "{e}"
        );
        assert!(parse_table_arg("laps").is_err());
        // Only queries run, and each table name is given once.
        for (sql, word) in [
            ("DROP TABLE laps", "DROP"),
            ("-- c\n/* d */ delete FROM laps", "delete"),
            ("-- only a comment", "(empty)"),
        ] {
            let e = run_query(Path::new("q.sql"), sql, &tables).unwrap_err();
            assert!(
                matches!(&e, SqlError::NotAQuery { found, .. } if found == word),
                "{sql}: {e}"
            );
        }
        for ok in [
            "\u{feff}SELECT * FROM laps",
            "select*from laps",
            "(SELECT lap FROM laps)",
        ] {
            assert!(run_query(Path::new("q.sql"), ok, &tables).is_ok(), "{ok}");
        }
        let with = "/* x */ WITH f AS (SELECT vx FROM laps) SELECT COUNT(*) AS n FROM f";
        assert_eq!(
            run_query(Path::new("q.sql"), with, &tables)
                .unwrap()
                .height(),
            1
        );
        let twice = vec![tables[0].clone(), tables[0].clone()];
        let e = run_query(Path::new("q.sql"), "SELECT * FROM laps", &twice).unwrap_err();
        assert!(
            matches!(e, SqlError::DuplicateTable(ref n) if n == "laps"),
            "{e}"
        );
        let csv = dir.path().join("r.csv");
        let mut out = out;
        write_result(&csv, &mut out, &Header::new("pitwall.query", 1)).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        assert!(
            text.starts_with("# schema: pitwall.query\n") && text.contains("lap,vx_mean\n0,1.0\n"),
            "{text}"
        );
    }
}
