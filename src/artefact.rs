//! The shared header and version check for every file pitwall writes, and atomic writes.
//!
//! Every artefact carries a [`Header`]: `schema` (e.g. `pitwall.sysid.params`), an integer
//! `version`, `pitwall_version`, `created_utc`, `inputs` (path + SHA-256) and `config` (the
//! settings used). Where it goes depends on the container:
//! JSON/TOML: a top-level `header` table; Parquet: the key-value metadata (key `pitwall`);
//! CSV/Markdown: a `# key: value` block; plots: a sidecar `.json`; MCAP: a metadata record.
//!
//! Writes go to a temporary file in the destination directory and are renamed into place, so
//! a failed run never leaves a half-written artefact.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Errors of reading or writing an artefact.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ArtefactError {
    /// An I/O failure on `path`.
    #[error("{path}: {source}")]
    Io {
        /// The file that failed.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file's schema is not the one the reader expects.
    #[error("{path}: schema is `{found}`, expected `{expected}`: pass a {expected} file")]
    WrongSchema {
        /// The file.
        path: PathBuf,
        /// Schema in the file.
        found: String,
        /// Schema the reader expects.
        expected: String,
    },
    /// The file is newer than this build can read.
    #[error(
        "{path}: schema {schema} v{found}; this build reads <= v{max}: upgrade pitwall or re-create the file"
    )]
    TooNew {
        /// The file.
        path: PathBuf,
        /// Schema name.
        schema: String,
        /// Version in the file.
        found: u32,
        /// Newest version this build reads.
        max: u32,
    },
    /// The file has no pitwall header.
    #[error("{path}: no pitwall header ({what}); was it written by pitwall?")]
    NoHeader {
        /// The file.
        path: PathBuf,
        /// What was missing.
        what: String,
    },
    /// The header or body could not be (de)serialised.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// A file an artefact was made from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputRef {
    /// Path as given by the user.
    pub path: String,
    /// SHA-256 of the file's bytes (hex), or empty when the input is not a file.
    pub sha256: String,
}

/// The header every pitwall artefact carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Schema name, e.g. `pitwall.gp.model`.
    pub schema: String,
    /// Schema version (integer; a rename, removal or unit change bumps it).
    pub version: u32,
    /// Version of pitwall that wrote the file.
    pub pitwall_version: String,
    /// Creation time, RFC 3339 UTC. Empty for deterministic recordings (see [`Header::new`]).
    #[serde(default)]
    pub created_utc: String,
    /// Input files with their SHA-256.
    #[serde(default)]
    pub inputs: Vec<InputRef>,
    /// The settings used.
    #[serde(default, skip_serializing_if = "serde_json::Value::is_null")]
    pub config: serde_json::Value,
}

impl Header {
    /// A header for `schema` v`version`, stamped with the current time.
    ///
    /// If the environment variable `SOURCE_DATE_EPOCH` is set (the reproducible-builds
    /// convention), its value is used as the creation time instead, so that two runs with the
    /// same inputs and seed give byte-identical files.
    pub fn new(schema: &str, version: u32) -> Self {
        Self {
            schema: schema.to_string(),
            version,
            pitwall_version: env!("CARGO_PKG_VERSION").to_string(),
            created_utc: now_utc(),
            inputs: Vec::new(),
            config: serde_json::Value::Null,
        }
    }

    /// Adds an input file (hashing it; an unreadable file gets an empty hash).
    pub fn with_input(mut self, path: &Path) -> Self {
        let sha256 = sha256_file(path).unwrap_or_default();
        self.inputs.push(InputRef {
            path: path.display().to_string(),
            sha256,
        });
        self
    }

    /// Adds several input files.
    pub fn with_inputs<P: AsRef<Path>>(mut self, paths: &[P]) -> Self {
        for p in paths {
            self = self.with_input(p.as_ref());
        }
        self
    }

    /// Sets the configuration record.
    pub fn with_config<C: Serialize>(mut self, config: &C) -> Self {
        self.config = serde_json::to_value(config).unwrap_or(serde_json::Value::Null);
        self
    }

    /// Checks that this header is `expected` at a version this build reads.
    pub fn check(
        &self,
        path: &Path,
        expected: &str,
        max_version: u32,
    ) -> Result<(), ArtefactError> {
        if self.schema != expected {
            return Err(ArtefactError::WrongSchema {
                path: path.to_path_buf(),
                found: self.schema.clone(),
                expected: expected.to_string(),
            });
        }
        if self.version > max_version {
            return Err(ArtefactError::TooNew {
                path: path.to_path_buf(),
                schema: self.schema.clone(),
                found: self.version,
                max: max_version,
            });
        }
        Ok(())
    }

    /// The header as a `# key: value` comment block (CSV, Markdown).
    pub fn to_comment_block(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!("# schema: {}\n", self.schema));
        s.push_str(&format!("# version: {}\n", self.version));
        s.push_str(&format!("# pitwall_version: {}\n", self.pitwall_version));
        s.push_str(&format!("# created_utc: {}\n", self.created_utc));
        for i in &self.inputs {
            s.push_str(&format!("# input: {} sha256={}\n", i.path, i.sha256));
        }
        if !self.config.is_null() {
            s.push_str(&format!("# config: {}\n", self.config));
        }
        s
    }

    /// The header as compact JSON (Parquet key-value metadata, MCAP metadata).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("header serialises")
    }
}

/// The file's extension in lower case (`""` without one): what the readers and writers
/// dispatch on.
pub fn extension_lower(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

/// Current UTC time in RFC 3339, or `SOURCE_DATE_EPOCH` when set.
pub fn now_utc() -> String {
    if let Ok(v) = std::env::var("SOURCE_DATE_EPOCH")
        && let Ok(secs) = v.trim().parse::<i64>()
        && let Some(t) = chrono::DateTime::from_timestamp(secs, 0)
    {
        return t.to_rfc3339_opts(chrono::SecondsFormat::Secs, true);
    }
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
}

/// SHA-256 of a file, hex encoded.
pub fn sha256_file(path: &Path) -> Result<String, ArtefactError> {
    let io = |source| ArtefactError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

/// SHA-256 of bytes, hex encoded.
pub fn sha256_bytes(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The temporary files outputs are written through (`.pitwall-*<suffix>`, renamed onto the
/// output): created 0666 less the umask, like any other file, not tempfile's private 0600,
/// which the rename would have kept on every output.
pub(crate) fn temp_builder(suffix: &str) -> tempfile::Builder<'static, '_> {
    let mut b = tempfile::Builder::new();
    b.prefix(".pitwall-").suffix(suffix);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        b.permissions(std::fs::Permissions::from_mode(0o666));
    }
    b
}

/// Writes a file atomically: `write` fills a temporary file next to `path`, which is then
/// renamed onto `path`. On error nothing is left behind. Parent directories are created.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<(), ArtefactError>
where
    F: FnOnce(&mut std::fs::File) -> std::io::Result<()>,
{
    let io = |source| ArtefactError::Io {
        path: path.to_path_buf(),
        source,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(io)?;
    // The temporary file's own name means nothing to the user: name the folder instead.
    let mut tmp = temp_builder(".tmp").tempfile_in(&dir).map_err(|e| {
        io(std::io::Error::new(
            e.kind(),
            format!("cannot create a file in {} ({})", dir.display(), e.kind()),
        ))
    })?;
    write(tmp.as_file_mut()).map_err(io)?;
    tmp.as_file_mut().flush().map_err(io)?;
    tmp.as_file().sync_all().map_err(io)?;
    let tmp = STAGED.with(|s| match s.borrow_mut().as_mut() {
        Some(staged) => {
            staged.push((tmp, path.to_path_buf()));
            None
        }
        None => Some(tmp),
    });
    if let Some(tmp) = tmp {
        tmp.persist(path).map_err(|e| io(e.error))?;
    }
    Ok(())
}

thread_local! {
    /// Files written by [`write_atomic`] inside [`write_together`] on this thread, waiting to
    /// be renamed onto their paths.
    static STAGED: std::cell::RefCell<Option<Vec<(tempfile::NamedTempFile, PathBuf)>>> =
        const { std::cell::RefCell::new(None) };
}

/// Ends a [`write_together`] scope even if its closure panics, deleting what it staged.
struct StageGuard;

impl Drop for StageGuard {
    fn drop(&mut self) {
        STAGED.with(|s| s.borrow_mut().take());
    }
}

/// Runs `f` with every [`write_atomic`] it makes on this thread staged: each file is written
/// and synced to its temporary file as usual, but renamed onto its path only once `f` has
/// succeeded, all together. If `f` fails (or panics) none of them appears. For commands whose
/// outputs belong together (a table and its summary): a failure writing the second must not
/// leave the first beside an old second. The renames themselves run one after the other; on
/// one file system they do not fail for lack of space. Nested calls join the outer one.
pub fn write_together<R, E: From<ArtefactError>>(f: impl FnOnce() -> Result<R, E>) -> Result<R, E> {
    if STAGED.with(|s| s.borrow().is_some()) {
        return f();
    }
    STAGED.with(|s| *s.borrow_mut() = Some(Vec::new()));
    let guard = StageGuard;
    let r = f();
    let staged = STAGED.with(|s| s.borrow_mut().take()).unwrap_or_default();
    drop(guard);
    let r = r?;
    for (tmp, path) in staged {
        tmp.persist(&path).map_err(|e| ArtefactError::Io {
            path: path.clone(),
            source: e.error,
        })?;
    }
    Ok(r)
}

/// Writes bytes atomically (see [`write_atomic`]).
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<(), ArtefactError> {
    write_atomic(path, |f| f.write_all(bytes))
}

/// An artefact stored as JSON with a top-level `header`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JsonArtefact<T> {
    /// The header.
    pub header: Header,
    /// The body.
    #[serde(flatten)]
    pub body: T,
}

/// Writes `body` as pretty JSON with `header`, atomically.
pub fn write_json<T: Serialize>(
    path: &Path,
    header: &Header,
    body: &T,
) -> Result<(), ArtefactError> {
    #[derive(Serialize)]
    struct Out<'a, T> {
        header: &'a Header,
        #[serde(flatten)]
        body: &'a T,
    }
    let text =
        serde_json::to_string_pretty(&Out { header, body }).map_err(|e| ArtefactError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    write_bytes_atomic(path, format!("{text}\n").as_bytes())
}

/// `bytes` without a leading UTF-8 byte-order mark (spreadsheet exports write one; it is not
/// part of the first line or name).
pub fn strip_bom(bytes: &[u8]) -> &[u8] {
    bytes.strip_prefix(b"\xef\xbb\xbf").unwrap_or(bytes)
}

/// Where `bytes` stop being UTF-8, as a message with the fix: a file saved in another
/// encoding (Latin-1, UTF-16 from a spreadsheet) otherwise gets only "invalid utf-8".
/// `None` when they are UTF-8.
pub fn utf8_problem(bytes: &[u8]) -> Option<String> {
    utf8_problem_at(bytes, 1)
}

/// As [`utf8_problem`], for `bytes` that start at line `first_line` of their file.
pub fn utf8_problem_at(bytes: &[u8], first_line: usize) -> Option<String> {
    let e = std::str::from_utf8(bytes).err()?;
    let at = e.valid_up_to();
    let before = &bytes[..at];
    let line = first_line + before.iter().filter(|&&b| b == b'\n').count();
    let col = 1 + before.iter().rev().take_while(|&&b| b != b'\n').count();
    let utf16 = bytes.starts_with(&[0xff, 0xfe]) || bytes.starts_with(&[0xfe, 0xff]);
    Some(format!(
        "not UTF-8 text: byte 0x{:02x} at line {line}, column {col}{}; save the file as UTF-8 \
         (e.g. `iconv -f {} -t utf-8 IN > OUT`)",
        bytes[at],
        if utf16 {
            " (the file starts like UTF-16)"
        } else {
            ""
        },
        if utf16 { "utf-16" } else { "latin1" }
    ))
}

/// Reads a text file; a file that is not UTF-8 gets an `InvalidData` error saying where and
/// how to convert it ([`utf8_problem`]).
pub fn read_text(path: &Path) -> std::io::Result<String> {
    let bytes = std::fs::read(path)?;
    match utf8_problem(&bytes) {
        Some(m) => Err(std::io::Error::new(std::io::ErrorKind::InvalidData, m)),
        None => Ok(String::from_utf8(bytes).expect("checked")),
    }
}

/// The fields of one CSV line separated by `sep` (quoting as in [`scan_csv`]).
pub fn split_csv_fields(line: &str, sep: char) -> Vec<String> {
    let mut out = Vec::new();
    scan_csv(line, sep, |_, fields| {
        out = fields.to_vec();
        false
    });
    if out.is_empty() {
        out.push(String::new());
    }
    out
}

/// Scans CSV text record by record, calling `record(line, fields)` (`line` 1-based, where the
/// record starts) until it returns false. Quoting as RFC 4180 and polars: a double quote at
/// the start of a field opens quoting, inside which separators and newlines separate
/// nothing and `""` is a quote; elsewhere a quote is an ordinary character. Blank lines and
/// lines starting with `#` are skipped, as the readers skip them. The field buffer is reused,
/// so a long file costs no allocation per row.
pub fn scan_csv(text: &str, sep: char, mut record: impl FnMut(usize, &[String]) -> bool) {
    let mut fields: Vec<String> = Vec::new();
    let mut n = 0usize; // fields of the current record in use
    let mut line = 1usize;
    let mut start_line = 1usize;
    let mut quoted = false;
    let mut at_field_start = true;
    let mut at_record_start = true;
    let mut chars = text.chars().peekable();
    let new_field = |fields: &mut Vec<String>, n: &mut usize| {
        if *n < fields.len() {
            fields[*n].clear();
        } else {
            fields.push(String::new());
        }
        *n += 1;
    };
    while let Some(c) = chars.next() {
        if at_record_start {
            // Skip blank and comment lines between records.
            if c == '\n' {
                line += 1;
                continue;
            }
            if c == '\r' && chars.peek() == Some(&'\n') {
                continue;
            }
            if c == '#' {
                for d in chars.by_ref() {
                    if d == '\n' {
                        line += 1;
                        break;
                    }
                }
                continue;
            }
            at_record_start = false;
            start_line = line;
            n = 0;
            new_field(&mut fields, &mut n);
            at_field_start = true;
        }
        if quoted {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    chars.next();
                    fields[n - 1].push('"');
                }
                '"' => quoted = false,
                c => {
                    if c == '\n' {
                        line += 1;
                    }
                    fields[n - 1].push(c);
                }
            }
            continue;
        }
        match c {
            '"' if at_field_start => {
                quoted = true;
                at_field_start = false;
            }
            '\r' if chars.peek() == Some(&'\n') => {}
            '\n' => {
                line += 1;
                at_record_start = true;
                if !record(start_line, &fields[..n]) {
                    return;
                }
            }
            c if c == sep => {
                new_field(&mut fields, &mut n);
                at_field_start = true;
            }
            c => {
                fields[n - 1].push(c);
                at_field_start = false;
            }
        }
    }
    if !at_record_start {
        record(start_line, &fields[..n]);
    }
}

/// Reads a JSON artefact, checking its schema and version.
pub fn read_json<T: for<'de> Deserialize<'de>>(
    path: &Path,
    schema: &str,
    max_version: u32,
) -> Result<(Header, T), ArtefactError> {
    let text = read_text(path).map_err(|source| ArtefactError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| ArtefactError::Format {
            path: path.to_path_buf(),
            message: format!("not valid JSON: {e}"),
        })?;
    let header: Header = match value.get("header") {
        Some(h) => serde_json::from_value(h.clone()).map_err(|e| ArtefactError::Format {
            path: path.to_path_buf(),
            message: format!("bad header: {e}"),
        })?,
        None => {
            return Err(ArtefactError::NoHeader {
                path: path.to_path_buf(),
                what: "no `header` object".into(),
            });
        }
    };
    header.check(path, schema, max_version)?;
    let body: T = serde_json::from_value(value).map_err(|e| ArtefactError::Format {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    Ok((header, body))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Body {
        a: f64,
        names: Vec<String>,
    }

    #[test]
    fn csv_records_follow_rfc4180_quoting() {
        let mut got = Vec::new();
        scan_csv(
            "# c\na,\"b,c\",d\r\n\n1,\"x\ny\",\"q\"\"\"\n12\" rim,3\n#x\nlast",
            ',',
            |line, f| {
                got.push((line, f.to_vec()));
                true
            },
        );
        let v = |x: &[&str]| x.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            got,
            vec![
                (2, v(&["a", "b,c", "d"])),
                (4, v(&["1", "x\ny", "q\""])),
                (6, v(&["12\" rim", "3"])),
                (8, v(&["last"])),
            ]
        );
        assert_eq!(split_csv_fields("a;\"b;c\"", ';'), v(&["a", "b;c"]));
        assert_eq!(split_csv_fields("", ','), v(&[""]));
    }

    #[test]
    fn non_utf8_text_is_located_and_the_fix_named() {
        assert_eq!(utf8_problem("vx,vy\n1,2\n".as_bytes()), None);
        let m = utf8_problem(b"t,vx\n0,1\n2,\xe9\n").unwrap();
        assert!(
            m.contains("0xe9") && m.contains("line 3, column 3") && m.contains("iconv -f latin1"),
            "{m}"
        );
        let m = utf8_problem(b"\xff\xfet\x00").unwrap();
        assert!(
            m.contains("line 1, column 1") && m.contains("UTF-16"),
            "{m}"
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("v.toml");
        std::fs::write(&p, b"mass_kg = 1\xff\n").unwrap();
        let e = read_text(&p).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidData);
        assert!(e.to_string().contains("line 1, column 12"), "{e}");
    }

    #[test]
    fn json_round_trip_and_version_check() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.json");
        let body = Body {
            a: 1.5,
            names: vec!["vy".into()],
        };
        let h = Header::new("pitwall.test", 2).with_config(&serde_json::json!({"k": 1}));
        write_json(&p, &h, &body).unwrap();
        let (h2, b2): (Header, Body) = read_json(&p, "pitwall.test", 2).unwrap();
        assert_eq!(h2, h);
        assert_eq!(b2, body);
        let e = read_json::<Body>(&p, "pitwall.test", 1).unwrap_err();
        assert!(
            matches!(
                e,
                ArtefactError::TooNew {
                    found: 2,
                    max: 1,
                    ..
                }
            ),
            "{e}"
        );
        let e = read_json::<Body>(&p, "pitwall.other", 9).unwrap_err();
        assert!(matches!(e, ArtefactError::WrongSchema { .. }), "{e}");
    }

    #[test]
    fn failed_atomic_write_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.bin");
        let r = write_atomic(&p, |f| {
            f.write_all(b"half")?;
            Err(std::io::Error::other("boom"))
        });
        assert!(r.is_err());
        assert!(!p.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn files_written_together_appear_together_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("table.bin"), dir.path().join("summary.bin"));
        std::fs::write(&b, b"old").unwrap();
        // The second write fails: the first is not renamed into place and the old second
        // stays as it was.
        let r: Result<(), ArtefactError> = write_together(|| {
            write_bytes_atomic(&a, b"new table")?;
            assert!(!a.exists(), "staged, not yet renamed");
            write_atomic(&b, |_| Err(std::io::Error::other("disk full")))
        });
        assert!(r.is_err());
        assert!(!a.exists());
        assert_eq!(std::fs::read(&b).unwrap(), b"old");
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temporary left"
        );
        // A failure after both writes (the closure's own error) also discards both.
        let r: Result<(), ArtefactError> = write_together(|| {
            write_bytes_atomic(&a, b"new table")?;
            write_bytes_atomic(&b, b"new summary")?;
            Err(ArtefactError::Io {
                path: a.clone(),
                source: std::io::Error::other("later step failed"),
            })
        });
        assert!(r.is_err() && !a.exists());
        assert_eq!(std::fs::read(&b).unwrap(), b"old");
        // Success: both, and outside the scope writes are immediate again.
        write_together(|| -> Result<(), ArtefactError> {
            write_bytes_atomic(&a, b"new table")?;
            write_bytes_atomic(&b, b"new summary")
        })
        .unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), b"new table");
        assert_eq!(std::fs::read(&b).unwrap(), b"new summary");
        let c = dir.path().join("c.bin");
        write_bytes_atomic(&c, b"now").unwrap();
        assert!(c.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
    }

    #[test]
    fn sha256_of_known_bytes() {
        // SHA-256("abc") from FIPS 180-2, appendix B.1.
        assert_eq!(
            sha256_bytes(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
