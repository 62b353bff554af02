//! End-to-end tests of the `pitwall` command line, one module per command.
//!
//! One test binary rather than one per file: each links all of polars (about 0.5 GB with
//! line tables), so eight binaries cost minutes of linking and gigabytes of disk in CI.

mod common;
mod diagnose;
mod drive;
mod experiment;
mod gp;
mod ingest;
mod plan;
mod resid;
mod sim;
