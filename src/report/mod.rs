//! Figures (plotters), tables (Markdown, CSV) and SQL queries over lap tables.
pub mod sql;
