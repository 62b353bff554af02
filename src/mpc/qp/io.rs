//! Reading the benchmark QP instances of `shared/bench/mpc/` (the only file access of the QP
//! module): `qp_N*.json` (OSQP form, CSC), `seq_relin_N*.f64` (+ `.json` header) and
//! `ref_N*.json` (the exact optimum of every sequence step).

use std::path::{Path, PathBuf};

use clarabel::algebra::CscMatrix;
use serde::Deserialize;

use super::sparse::SparseQp;

/// A file of the benchmark could not be read or has an unexpected shape.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {reason}")]
pub struct BenchDataError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong and the fix.
    pub reason: String,
}

#[derive(Deserialize)]
struct CscJson {
    nrows: usize,
    ncols: usize,
    colptr: Vec<usize>,
    rowind: Vec<usize>,
    values: Vec<f64>,
}

#[derive(Deserialize)]
struct SequenceJson {
    x_init: Vec<[f64; 6]>,
    steer_prev: Vec<f64>,
}

#[derive(Deserialize)]
struct LayoutJson {
    idx_steer0: usize,
}

#[derive(Deserialize)]
struct ParamsJson {
    w_dsteer: f64,
}

#[derive(Deserialize)]
struct InstanceJson {
    #[serde(rename = "N")]
    n: usize,
    #[serde(rename = "P_upper")]
    p_upper: CscJson,
    q: Vec<f64>,
    #[serde(rename = "A")]
    a: CscJson,
    l: Vec<f64>,
    u: Vec<f64>,
    objective_constant: f64,
    layout: LayoutJson,
    params: ParamsJson,
    sequence: SequenceJson,
}

/// One benchmark instance: the base QP and its 500-step sequence.
#[derive(Debug, Clone)]
pub struct BenchInstance {
    /// Horizon N.
    pub horizon: usize,
    /// The base QP in OSQP form.
    pub qp: SparseQp,
    /// Index of `steer_0` in `z`.
    pub idx_steer0: usize,
    /// Steering-rate weight (to turn `steer_prev` into `q[steer_0]`).
    pub w_dsteer: f64,
    /// Initial state of every sequence step.
    pub x_init: Vec<[f64; 6]>,
    /// Previous steering angle of every sequence step.
    pub steer_prev: Vec<f64>,
}

/// The re-linearised sequence: per step the constraint values and the equality bounds.
#[derive(Debug, Clone)]
pub struct RelinSequence {
    /// Number of stored values of `A` per step.
    pub nnz_a: usize,
    /// Number of equality rows per step (`6(N+1)`).
    pub n_rows_eq: usize,
    /// Per step: `A.values` then `l[0..n_rows_eq]`.
    pub records: Vec<Vec<f64>>,
}

/// The exact optimum of every step: first input and true cost.
#[derive(Debug, Clone)]
pub struct BenchReference {
    /// `u_0` per step, mode `fixed`.
    pub fixed_u0: Vec<[f64; 2]>,
    /// `J` per step, mode `fixed`.
    pub fixed_cost: Vec<f64>,
    /// `u_0` per step, mode `relin`.
    pub relin_u0: Vec<[f64; 2]>,
    /// `J` per step, mode `relin`.
    pub relin_cost: Vec<f64>,
}

fn read(path: &Path) -> Result<Vec<u8>, BenchDataError> {
    std::fs::read(path).map_err(|e| BenchDataError {
        path: path.to_owned(),
        reason: format!("{e}: generate it with shared/bench/mpc/gen_qp.py (numpy + scipy)"),
    })
}

fn json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, BenchDataError> {
    serde_json::from_slice(&read(path)?).map_err(|e| BenchDataError {
        path: path.to_owned(),
        reason: format!("not a benchmark file of the expected layout: {e}"),
    })
}

fn csc(m: CscJson, path: &Path, what: &str) -> Result<CscMatrix<f64>, BenchDataError> {
    let ok = m.colptr.len() == m.ncols + 1
        && m.rowind.len() == m.values.len()
        && m.colptr.last() == Some(&m.values.len())
        && m.rowind.iter().all(|&r| r < m.nrows);
    if !ok {
        return Err(BenchDataError {
            path: path.to_owned(),
            reason: format!("`{what}` is not a consistent CSC matrix: regenerate the file"),
        });
    }
    Ok(CscMatrix::new(
        m.nrows, m.ncols, m.colptr, m.rowind, m.values,
    ))
}

/// Reads `qp_N{N}.json`.
pub fn read_instance(path: &Path) -> Result<BenchInstance, BenchDataError> {
    let j: InstanceJson = json(path)?;
    let p_upper = csc(j.p_upper, path, "P_upper")?;
    let a = csc(j.a, path, "A")?;
    let bad = |reason: &str| BenchDataError {
        path: path.to_owned(),
        reason: reason.to_owned(),
    };
    if j.q.len() != a.n || j.l.len() != a.m || j.u.len() != a.m || p_upper.n != a.n {
        return Err(bad(
            "`q`, `l`, `u` and the matrices disagree in size: regenerate the file",
        ));
    }
    if j.sequence.x_init.len() != j.sequence.steer_prev.len() {
        return Err(bad(
            "`sequence.x_init` and `sequence.steer_prev` differ in length",
        ));
    }
    let qp = SparseQp {
        p_upper,
        q: j.q,
        a,
        l: j.l,
        u: j.u,
        objective_constant: j.objective_constant,
    };
    Ok(BenchInstance {
        horizon: j.n,
        qp,
        idx_steer0: j.layout.idx_steer0,
        w_dsteer: j.params.w_dsteer,
        x_init: j.sequence.x_init,
        steer_prev: j.sequence.steer_prev,
    })
}

#[derive(Deserialize)]
struct RelinHeader {
    file: String,
    steps: usize,
    #[serde(rename = "nnzA")]
    nnz_a: usize,
    n_rows_eq: usize,
}

/// Reads `seq_relin_N{N}.json` and the raw little-endian f64 file it names (same directory).
pub fn read_relin(header_path: &Path) -> Result<RelinSequence, BenchDataError> {
    let h: RelinHeader = json(header_path)?;
    let raw_path = header_path.with_file_name(&h.file);
    let raw = read(&raw_path)?;
    let per = h.nnz_a + h.n_rows_eq;
    if raw.len() != 8 * per * h.steps {
        return Err(BenchDataError {
            path: raw_path,
            reason: format!(
                "{} bytes, expected {} steps x {} f64: regenerate it with shared/bench/mpc/gen_qp.py",
                raw.len(),
                h.steps,
                per
            ),
        });
    }
    let values: Vec<f64> = raw
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().expect("8-byte chunk")))
        .collect();
    let records = values.chunks_exact(per).map(|c| c.to_vec()).collect();
    Ok(RelinSequence {
        nnz_a: h.nnz_a,
        n_rows_eq: h.n_rows_eq,
        records,
    })
}

#[derive(Deserialize)]
struct RefMode {
    u0: Vec<[f64; 2]>,
    #[serde(rename = "J")]
    j: Vec<f64>,
}

#[derive(Deserialize)]
struct RefJson {
    fixed: RefMode,
    relin: RefMode,
}

/// Reads `ref_N{N}.json`.
pub fn read_reference(path: &Path) -> Result<BenchReference, BenchDataError> {
    let r: RefJson = json(path)?;
    Ok(BenchReference {
        fixed_u0: r.fixed.u0,
        fixed_cost: r.fixed.j,
        relin_u0: r.relin.u0,
        relin_cost: r.relin.j,
    })
}

/// The benchmark directory `shared/bench/mpc`: `$PITWALL_BENCH_MPC` if set, else the first of
/// `../shared/bench/mpc`, `../../shared/bench/mpc` (relative to `manifest_dir`) that exists.
pub fn find_bench_dir(manifest_dir: &Path) -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("PITWALL_BENCH_MPC") {
        return Some(PathBuf::from(p));
    }
    ["../shared/bench/mpc", "../../shared/bench/mpc"]
        .iter()
        .map(|r| manifest_dir.join(r))
        .find(|p| p.join("data").is_dir())
}
