//! `pitwall query`: run a SQL file over lap tables (polars SQL).

use std::path::PathBuf;

use anyhow::Context;
use serde_json::json;

use pitwall::artefact::Header;
use pitwall::report::sql;

/// Run a SQL query (polars SQL) over lap tables, e.g. `pitwall query queries/lap_summary.sql
/// --table laps=laps.parquet`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The SQL file (one SELECT statement).
    pub sql: PathBuf,
    /// A table for the query: NAME=FILE (Parquet, or CSV by extension); repeatable.
    #[arg(long = "table", value_parser = parse_table, required = true)]
    pub tables: Vec<(String, PathBuf)>,
    /// Write the result here (.csv with a `# key: value` header, or .parquet) instead of
    /// printing it.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the result as JSON on stdout (`rows`, `columns`, `data`).
    #[arg(long)]
    pub json: bool,
}

fn parse_table(s: &str) -> Result<(String, PathBuf), String> {
    sql::parse_table_arg(s).map_err(|e| e.to_string())
}

/// Runs `pitwall query`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    if let Some(out) = &args.out {
        let mut ins = vec![args.sql.as_path()];
        ins.extend(args.tables.iter().map(|t| t.1.as_path()));
        super::check_outputs(&ins, &[super::Out::File(out)])?;
    }
    let text = pitwall::artefact::read_text(&args.sql)
        .with_context(|| format!("reading {}", args.sql.display()))?;
    let mut df = sql::run_query(&args.sql, &text, &args.tables)?;
    if let Some(out) = &args.out {
        let mut inputs = vec![args.sql.clone()];
        inputs.extend(args.tables.iter().map(|t| t.1.clone()));
        let header = Header::new("pitwall.query", 1).with_inputs(&inputs).with_config(&json!({
            "tables": args.tables.iter().map(|(n, p)| format!("{n}={}", p.display())).collect::<Vec<_>>(),
        }));
        sql::write_result(out, &mut df, &header)?;
    }
    if args.json {
        super::print_json(&json!({
            "query": args.sql.display().to_string(),
            "rows": df.height(),
            "columns": df.get_column_names().iter().map(|c| c.as_str()).collect::<Vec<_>>(),
            "data": sql::to_json_rows(&df),
            "out": args.out.as_ref().map(|p| p.display().to_string()),
        }))?;
    } else if args.out.is_none() {
        // As CSV: polars' table display needs its `fmt` feature, which is left out to keep
        // the build small (without it `{df}` prints only the shape).
        use polars::prelude::{CsvWriter, SerWriter};
        let mut out = std::io::stdout().lock();
        CsvWriter::new(&mut out)
            .finish(&mut df)
            .with_context(|| format!("printing the result of {}", args.sql.display()))?;
    } else {
        eprintln!(
            "wrote {} ({} rows)",
            args.out.as_ref().expect("checked").display(),
            df.height()
        );
    }
    Ok(super::Outcome::Ok)
}
