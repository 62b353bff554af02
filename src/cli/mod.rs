//! Subcommand glue: one file per subcommand, each with `Args` and `run`.

pub mod diagnose;
pub mod drive;
pub mod experiment;
pub mod features;
pub mod gp;
pub mod info;
pub mod ingest;
pub mod plan;
pub mod query;
pub mod residuals;
pub mod sim;
pub mod sysid;

use std::path::Path;
use std::process::ExitCode;

/// What a subcommand reports back to `main`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(dead_code)] // CheckFailed is used by the commands that run checks as they land
pub enum Outcome {
    /// Ran and every check passed.
    Ok,
    /// Ran, but a check failed (exit code 1).
    CheckFailed,
}

/// Turns a subcommand result into the process exit code, printing the error chain once.
pub fn finish(result: anyhow::Result<Outcome>) -> ExitCode {
    match result {
        Ok(Outcome::Ok) => ExitCode::SUCCESS,
        Ok(Outcome::CheckFailed) => ExitCode::from(1),
        Err(e) => {
            if is_broken_pipe(&e) {
                return ExitCode::SUCCESS;
            }
            eprintln!("error: {}", chain_message(&e));
            ExitCode::from(2)
        }
    }
}

/// The error and its causes joined by ": ", leaving out a cause whose text the message so far
/// already shows (the file errors print `path: source` and also return `source` as their
/// cause, which `{:#}` would print twice).
fn chain_message(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let m = cause.to_string();
        if out.contains(&m) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&m);
    }
    out
}

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// What a command will write: a file or a folder.
#[derive(Debug, Clone, Copy)]
pub enum Out<'a> {
    /// A file, written by rename from a temporary file.
    File(&'a Path),
    /// A folder the command fills.
    Dir(&'a Path),
    /// A file written as Parquet, so it must be named `.parquet` or `.pq` (the next stage
    /// picks the reader by the extension).
    Parquet(&'a Path),
}

/// Checks every output of a command before it does any work: an output that is one of the
/// command's inputs (it would replace the data it was made from), a Parquet output not named
/// `.parquet`, an output inside a file, a file where a folder is needed or a folder where a
/// file is needed fails here, so a failure never leaves the outputs written before it
/// behind.
pub fn check_outputs(inputs: &[&Path], outputs: &[Out<'_>]) -> anyhow::Result<()> {
    let same = |a: &Path, b: &Path| match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    for o in outputs {
        let (path, want_dir) = match *o {
            Out::File(p) => (p, false),
            Out::Dir(p) => (p, true),
            Out::Parquet(p) => (p, false),
        };
        if let Some(input) = inputs.iter().find(|i| same(i, path)) {
            anyhow::bail!(
                "{}: this output is also an input ({}); writing it would replace the data it is \
                 made from: pass another output path",
                path.display(),
                input.display()
            );
        }
        if matches!(o, Out::Parquet(_))
            && !matches!(
                pitwall::artefact::extension_lower(path).as_str(),
                "parquet" | "pq"
            )
        {
            anyhow::bail!(
                "{}: this output is written as Parquet, and the stages after this one choose \
                 their reader by the extension: name it .parquet (or .pq; `pitwall query` \
                 turns a table into CSV)",
                path.display()
            );
        }
        // A folder on the way that is a file fails at the first write, after the work.
        if let Some(blocker) = path
            .ancestors()
            .skip(1)
            .find(|a| !a.as_os_str().is_empty() && a.is_file())
        {
            anyhow::bail!(
                "{}: {} is a file, so this output cannot be written inside it: pass an output \
                 path in a folder",
                path.display(),
                blocker.display()
            );
        }
        match std::fs::metadata(path) {
            Ok(m) if m.is_dir() && !want_dir => anyhow::bail!(
                "{}: is a folder, and a file is written here: pass a file path (or remove the \
                 folder)",
                path.display()
            ),
            Ok(m) if !m.is_dir() && want_dir => anyhow::bail!(
                "{}: is a file, and a folder of outputs is written here: pass a folder path (or \
                 remove the file)",
                path.display()
            ),
            _ => {}
        }
    }
    Ok(())
}

/// Prints a JSON value on stdout (the machine-readable summary of `--json`).
pub fn print_json(value: &serde_json::Value) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    serde_json::to_writer_pretty(&mut out, value)?;
    writeln!(out)?;
    Ok(())
}

/// A progress bar on stderr (hidden when stderr is not a terminal or in `--json` mode is
/// still fine: indicatif hides itself when stderr is not a TTY).
#[allow(dead_code)] // used by the long-running commands as they land
pub fn progress_bar(len: u64, message: &str) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(len);
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "{msg:24} [{bar:32}] {pos}/{len} {per_sec} eta {eta}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb.set_message(message.to_string());
    pb
}

/// The track, the vehicle (nominal model) and the plant's resolved effects of a command that
/// drives the plant (`sim`, `drive`, `experiment`): built-in defaults where a path is absent.
pub fn load_plant_setup(
    track: Option<&std::path::Path>,
    vehicle: Option<&std::path::Path>,
    effects: &str,
) -> anyhow::Result<(
    pitwall::track::Track,
    pitwall::vehicle::VehicleParams,
    pitwall::sim::EffectsConfig,
)> {
    use anyhow::Context;
    let track = pitwall::track::Track::load_or_default(track).context("loading the track")?;
    let vehicle =
        pitwall::vehicle::VehicleParams::load_or_default(vehicle).context("loading the vehicle")?;
    let effects = pitwall::sim::EffectsConfig::from_spec(effects, &vehicle)
        .context("reading --effects")?
        .resolved(&vehicle);
    Ok((track, vehicle, effects))
}
