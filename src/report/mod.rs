//! Figures (plotters), tables (Markdown, CSV) and SQL queries over tables (and lap tables,
//! [`sql`]), shared by every
//! stage that reports something.
//!
//! **Input.** Numbers and labels from a stage, plus the [`Header`] of the run.
//! **Output.** Files: every figure as `<stem>.png`, `<stem>.svg` and a sidecar
//! `<stem>.json` holding the header and what was plotted ([`plot`]); every table as CSV or
//! Markdown with a `# key: value` header block ([`table`]). Reading goes the other way:
//! [`table::read_table`] loads any CSV or Parquet file through polars, and
//! [`table::query`] runs SQL over one.
//!
//! Text is drawn with DejaVu Sans embedded in the binary (`data/fonts/DejaVuSans.ttf`,
//! registered with plotters' `ab_glyph` backend on first use), so figures render the same on
//! machines without system fonts. All writes are atomic ([`crate::artefact::write_atomic`]).

pub mod plot;
pub mod sql;
pub mod table;

use std::path::PathBuf;

use crate::artefact::{ArtefactError, Header};

/// Errors of reading tables and writing figures or tables.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// The file could not be read as a table.
    #[error("{path}: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What failed and the fix.
        message: String,
    },
    /// A column the caller needs is not in the table.
    #[error("{path}: no column `{column}` (columns: {available}): {hint}")]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The missing column.
        column: String,
        /// Columns the file has (comma separated).
        available: String,
        /// How to fix it.
        hint: String,
    },
    /// A column has a value the caller cannot use.
    #[error("{path}: column `{column}`, row {row}: {message}")]
    BadValue {
        /// The file.
        path: PathBuf,
        /// The column.
        column: String,
        /// Zero-based data row.
        row: usize,
        /// What is wrong and the fix.
        message: String,
    },
    /// A figure could not be drawn.
    #[error("{path}: drawing failed: {message}")]
    Plot {
        /// The figure file.
        path: PathBuf,
        /// The backend's message.
        message: String,
    },
    /// A figure got no data or mismatched data.
    #[error("{what}: {message}")]
    BadInput {
        /// Which figure or table.
        what: String,
        /// What is wrong.
        message: String,
    },
    /// Writing an output failed.
    #[error(transparent)]
    Artefact(#[from] ArtefactError),
}

/// The embedded font (DejaVu Sans, see `data/fonts/LICENSE-DejaVu.txt`).
pub(crate) static FONT: &[u8] = include_bytes!("../../data/fonts/DejaVuSans.ttf");

/// Registers the embedded font as `sans-serif` (normal and bold) once per process.
pub(crate) fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        use plotters::style::FontStyle;
        for style in [
            FontStyle::Normal,
            FontStyle::Bold,
            FontStyle::Italic,
            FontStyle::Oblique,
        ] {
            // The bytes are a valid TrueType file compiled into the binary; failure is a bug.
            plotters::style::register_font("sans-serif", style, FONT)
                .unwrap_or_else(|_| panic!("embedded DejaVu Sans is a valid font"));
        }
    });
}

/// A header for a figure or table (schema `pitwall.report.<kind>`, version 1) derived from
/// the header of the run that made it, keeping its inputs and config.
pub fn derived_header(run: &Header, kind: &str) -> Header {
    let mut h = Header::new(&format!("pitwall.report.{kind}"), 1);
    h.inputs = run.inputs.clone();
    h.config = run.config.clone();
    h
}
