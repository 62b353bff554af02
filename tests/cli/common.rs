//! Helpers shared by the CLI tests: run the `pitwall` binary, read its JSON, find `../shared`.
// Each test module uses a different subset of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The `pitwall` binary of this build.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pitwall"))
}

/// `../shared` beside the repository (CI, main checkout) or further up (a worktree).
pub fn shared() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    root.ancestors()
        .map(|p| p.join("shared"))
        .find(|p| p.join("realdata").exists())
        .expect("../shared/realdata next to the repository (CI copies it there)")
}

/// A path as `&str` (test paths are UTF-8).
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// What one run of the binary printed.
pub struct Run {
    /// Exit code (-1: killed by a signal).
    pub code: i32,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

fn collect(mut cmd: Command) -> Run {
    let out = cmd.output().expect("run pitwall");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// Runs `pitwall args` in the current directory.
pub fn run(args: &[&str]) -> Run {
    let mut cmd = bin();
    cmd.args(args);
    collect(cmd)
}

/// Runs `pitwall args` in `dir`, with a fixed `SOURCE_DATE_EPOCH` (reproducible headers).
pub fn run_in(dir: &Path, args: &[&str]) -> Run {
    let mut cmd = bin();
    cmd.current_dir(dir)
        .env("SOURCE_DATE_EPOCH", "1700000000")
        .args(args);
    collect(cmd)
}

/// The JSON summary of a run that must have succeeded.
pub fn json_of(r: &Run) -> serde_json::Value {
    assert_eq!(r.code, 0, "stderr:\n{}", r.stderr);
    serde_json::from_str(&r.stdout).unwrap_or_else(|e| panic!("{e}: {}", r.stdout))
}

/// The JSON summary of a run whatever its exit code (commands print it on failure too).
pub fn json_any(r: &Run) -> serde_json::Value {
    serde_json::from_str(&r.stdout).unwrap_or_else(|e| panic!("{e}: {}\n{}", r.stdout, r.stderr))
}

/// Runs `pitwall args` and returns its raw output (for tests that check the exit status).
pub fn pitwall(args: &[&str]) -> std::process::Output {
    bin().args(args).output().expect("run pitwall")
}

/// An output's status, stdout and stderr, for assertion messages.
pub fn show(o: &std::process::Output) -> String {
    format!(
        "status {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}
