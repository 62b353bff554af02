//! Benchmark of the MPC QP solver on the instances of `shared/bench/mpc/` (see its README):
//! for N = 20, 30, 50 and the `fixed` and `relin` 500-step sequences, the wall-clock time per QP
//! (in-place data update + solve), the first-steer / first-accel / cost errors against the exact
//! optimum (`ref_N*.json`), and the ratio to each peer row of the README.
//!
//! Run: `cargo bench --bench mpc_qp`. Data: `$PITWALL_BENCH_MPC` or `../shared/bench/mpc`
//! (`../../shared/...` from a worktree). The relin sequences for N = 20 and 50 are not shipped;
//! regenerate them (numpy + scipy, e.g. in a venv under `target/`) with
//! `python -c "import sys; sys.path.insert(0, 'SHARED/bench/mpc'); import gen_qp; [gen_qp.dump(n, 'target/bench_mpc', None) for n in (20, 50)]"`
//! (`gen_qp.py`'s own main also needs the clarabel Python package for its reference solutions)
//! and point `PITWALL_BENCH_MPC_RELIN` at the directory if it is not `target/bench_mpc`;
//! missing ones are skipped with the reason printed. The references `ref_N*.json` (shipped)
//! cover both modes for every N.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pitwall::mpc::qp::io::{find_bench_dir, read_instance, read_reference, read_relin};
use pitwall::mpc::qp::sparse::{OsqpLayoutMap, SparseQp, max_abs_difference, mpc_from_osqp};
use pitwall::mpc::qp::{QpSettings, QpSolver, QpStatus, StateVector};

/// CPU time of the calling thread, seconds. Other agents share the two cores, so wall-clock
/// time per QP includes preemption; the peers' figures (README) are CPU times too.
/// `clock_gettime` comes from the C library std already links; no crate wraps it in std.
fn thread_cpu_s() -> f64 {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clock_id: i32, tp: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3; // Linux
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the call only writes it.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Timed passes over each sequence (after one warm-up pass); the table shows the pass with the
/// lowest median, since other processes share the two cores.
const PASSES: usize = 3;

/// Peer rows of the README (CPU ms per QP, median / p99, fixed mode) for N = 20, 30, 50.
const PEERS: [(&str, [(f64, f64); 3]); 6] = [
    ("cvxpy + ECOS", [(4.17, 4.94), (5.89, 7.07), (11.4, 15.8)]),
    (
        "cvxpy + Clarabel",
        [(2.95, 3.89), (3.76, 4.45), (5.38, 7.75)],
    ),
    (
        "OSQP eps 1e-3",
        [(0.147, 0.335), (0.209, 0.403), (0.339, 0.644)],
    ),
    (
        "OSQP eps 1e-5 + polish",
        [(1.10, 1.77), (1.68, 3.78), (2.53, 5.39)],
    ),
    (
        "Clarabel direct",
        [(0.772, 1.07), (1.13, 1.47), (1.88, 2.41)],
    ),
    (
        "acados + HPIPM full cond.",
        [(0.109, 0.277), (0.189, 0.462), (0.461, 1.21)],
    ),
];
/// acados full condensing, relin mode medians (README).
const ACADOS_RELIN_MED: [f64; 3] = [0.20, 0.33, 0.71];

struct Row {
    n: usize,
    mode: &'static str,
    med_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    wall_med_ms: f64,
    wall_p99_ms: f64,
    passes: Vec<(f64, f64)>,
    max_steer_err: f64,
    max_accel_err: f64,
    med_accel_err: f64,
    max_cost_rel_err: f64,
    iters_med: u32,
    iters_max: u32,
    not_solved: usize,
    polished: usize,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Per step: the data changed in place for that step (`None`: fixed mode).
type RelinRecords<'a> = Option<(&'a OsqpLayoutMap, &'a [Vec<f64>], usize)>;

/// One 500-step sequence and its exact optima.
struct Sequence<'a> {
    x_init: &'a [[f64; 6]],
    steer_prev: &'a [f64],
    relin: RelinRecords<'a>,
    ref_u0: &'a [[f64; 2]],
    ref_cost: &'a [f64],
}

fn run_sequence(
    n: usize,
    mode: &'static str,
    base: &pitwall::mpc::qp::MpcQp,
    seq: Sequence<'_>,
) -> Row {
    let Sequence {
        x_init,
        steer_prev,
        relin,
        ref_u0,
        ref_cost,
    } = seq;
    let mut qp = base.clone();
    let mut solver = QpSolver::new(n, QpSettings::default()).expect("default settings are valid");
    let steps = x_init.len();
    let mut best: Option<(Vec<f64>, f64, Vec<f64>)> = None;
    let mut passes = Vec::new();
    let (mut es, mut ea, mut ec) = (vec![0.0; steps], vec![0.0; steps], vec![0.0; steps]);
    let mut iters = vec![0u32; steps];
    let (mut not_solved, mut polished) = (0, 0);
    for pass in 0..=PASSES {
        let mut times = vec![0.0; steps];
        let mut walls = vec![0.0; steps];
        for i in 0..steps {
            let t0 = Instant::now();
            let c0 = thread_cpu_s();
            // In-place update of what changes at this step, then the solve (both timed, as the
            // peers' "data update" rows).
            if let Some((map, records, nnz)) = relin {
                let rec = &records[i];
                map.update(&rec[..nnz], &rec[nnz..], &mut qp);
            }
            qp.set_initial(&StateVector::from_column_slice(&x_init[i]), steer_prev[i]);
            let sol = solver.solve(&qp).expect("benchmark data are valid");
            times[i] = (thread_cpu_s() - c0) * 1e3;
            walls[i] = t0.elapsed().as_secs_f64() * 1e3;

            if pass == 0 {
                es[i] = (sol.u[0][0] - ref_u0[i][0]).abs();
                ea[i] = (sol.u[0][1] - ref_u0[i][1]).abs();
                ec[i] = (sol.cost - ref_cost[i]).abs() / ref_cost[i];
                iters[i] = sol.iterations;
                not_solved += usize::from(sol.status != QpStatus::Solved);
                polished += usize::from(sol.polished);
            }
        }
        if pass == 0 {
            continue; // warm-up
        }
        let mut sorted = times.clone();
        sorted.sort_by(f64::total_cmp);
        let med = percentile(&sorted, 50.0);
        passes.push((med, percentile(&sorted, 99.0)));
        if best.as_ref().is_none_or(|b| med < b.1) {
            walls.sort_by(f64::total_cmp);
            best = Some((sorted, med, walls));
        }
    }
    let (sorted, med, walls) = best.expect("at least one timed pass");
    let mut ea_sorted = ea.clone();
    ea_sorted.sort_by(f64::total_cmp);
    let mut it_sorted = iters.clone();
    it_sorted.sort();
    Row {
        n,
        mode,
        med_ms: med,
        p99_ms: percentile(&sorted, 99.0),
        max_ms: *sorted.last().expect("steps"),
        wall_med_ms: percentile(&walls, 50.0),
        wall_p99_ms: percentile(&walls, 99.0),
        passes,
        max_steer_err: es.iter().copied().fold(0.0, f64::max),
        max_accel_err: ea.iter().copied().fold(0.0, f64::max),
        med_accel_err: percentile(&ea_sorted, 50.0),
        max_cost_rel_err: ec.iter().copied().fold(0.0, f64::max),
        iters_med: it_sorted[steps / 2],
        iters_max: *it_sorted.last().expect("steps"),
        not_solved,
        polished,
    }
}

fn relin_path(dir: &Path, n: usize) -> Option<PathBuf> {
    let name = format!("seq_relin_N{n}.json");
    let shipped = dir.join("data").join(&name);
    if shipped.is_file() {
        return Some(shipped);
    }
    let regen = std::env::var_os("PITWALL_BENCH_MPC_RELIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench_mpc"));
    let p = regen.join(&name);
    p.is_file().then_some(p)
}

fn main() {
    let Some(dir) = find_bench_dir(Path::new(env!("CARGO_MANIFEST_DIR"))) else {
        eprintln!("shared/bench/mpc not found: set PITWALL_BENCH_MPC to its directory");
        std::process::exit(2);
    };
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "MPC QP benchmark on {} (load average at start: {})",
        dir.display(),
        load.trim()
    );
    println!(
        "time = thread CPU ms per QP (in-place update + solve; wall clock beside it), best of {PASSES} passes by median; peers: CPU ms (README)"
    );
    let mut rows = Vec::new();
    for n in [20usize, 30, 50] {
        let inst = match read_instance(&dir.join(format!("data/qp_N{n}.json"))) {
            Ok(i) => i,
            Err(e) => {
                println!("N={n}: skipped ({e})");
                continue;
            }
        };
        let reference =
            read_reference(&dir.join(format!("data/ref_N{n}.json"))).expect("reference file");
        let qp = mpc_from_osqp(&inst.qp, n).expect("benchmark layout");
        // The conversion must reproduce the file's QP (values recovered and multiplied back).
        let diff = max_abs_difference(&SparseQp::from_mpc(&qp), &inst.qp).expect("same shapes");
        println!("N={n}: stage form reproduces the CSC data to {diff:.1e} (max abs difference)");
        assert!(diff < 1e-9, "conversion of the benchmark data is wrong");
        let fixed = Sequence {
            x_init: &inst.x_init,
            steer_prev: &inst.steer_prev,
            relin: None,
            ref_u0: &reference.fixed_u0,
            ref_cost: &reference.fixed_cost,
        };
        rows.push(run_sequence(n, "fixed", &qp, fixed));
        match relin_path(&dir, n).map(|p| read_relin(&p)) {
            None => println!(
                "N={n} relin: skipped (no seq_relin_N{n}.json in data/ or target/bench_mpc: regenerate it with gen_qp.dump({n}, 'target/bench_mpc', None), numpy + scipy; see this file's docs)"
            ),
            Some(Err(e)) => println!("N={n} relin: skipped ({e})"),
            Some(Ok(seq)) => {
                let map = OsqpLayoutMap::new(&inst.qp.a, n).expect("benchmark layout");
                // Check the per-step update against the file on the first and last step.
                for i in [0, seq.records.len() - 1] {
                    let mut q2 = qp.clone();
                    let rec = &seq.records[i];
                    map.update(&rec[..seq.nnz_a], &rec[seq.nnz_a..], &mut q2);
                    let x0 = *q2.x_init();
                    q2.set_initial(&x0, inst.steer_prev[i]);
                    let mut expect = inst.qp.clone();
                    expect.a.nzval.copy_from_slice(&rec[..seq.nnz_a]);
                    expect.l[..seq.n_rows_eq].copy_from_slice(&rec[seq.nnz_a..]);
                    expect.u[..seq.n_rows_eq].copy_from_slice(&rec[seq.nnz_a..]);
                    expect.q[inst.idx_steer0] = -2.0 * inst.w_dsteer * inst.steer_prev[i];
                    let sp0 = -inst.qp.q[inst.idx_steer0] / (2.0 * inst.w_dsteer);
                    expect.objective_constant +=
                        inst.w_dsteer * (inst.steer_prev[i].powi(2) - sp0 * sp0);
                    let d = max_abs_difference(&SparseQp::from_mpc(&q2), &expect).expect("shapes");
                    assert!(
                        d < 1e-9,
                        "relin step {i}: update differs from the file by {d:e}"
                    );
                }
                let x_init: Vec<[f64; 6]> = seq
                    .records
                    .iter()
                    .map(|r| r[seq.nnz_a..seq.nnz_a + 6].try_into().expect("6 values"))
                    .collect();
                let relin = Sequence {
                    x_init: &x_init,
                    steer_prev: &inst.steer_prev,
                    relin: Some((&map, &seq.records, seq.nnz_a)),
                    ref_u0: &reference.relin_u0,
                    ref_cost: &reference.relin_cost,
                };
                rows.push(run_sequence(n, "relin", &qp, relin));
            }
        }
    }
    println!();
    println!(
        "| N | mode | CPU median ms | CPU p99 ms | CPU max ms | wall median/p99 ms | passes CPU (med/p99) | max steer err rad | max accel err m/s2 (median) | max rel cost err | iters med/max | not solved | polished |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        let passes: Vec<String> = r
            .passes
            .iter()
            .map(|(m, p)| format!("{m:.3}/{p:.3}"))
            .collect();
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3}/{:.3} | {} | {:.1e} | {:.1e} ({:.1e}) | {:.1e} | {}/{} | {} | {}/500 |",
            r.n,
            r.mode,
            r.med_ms,
            r.p99_ms,
            r.max_ms,
            r.wall_med_ms,
            r.wall_p99_ms,
            passes.join(" "),
            r.max_steer_err,
            r.max_accel_err,
            r.med_accel_err,
            r.max_cost_rel_err,
            r.iters_med,
            r.iters_max,
            r.not_solved,
            r.polished
        );
    }
    println!();
    println!(
        "Speed-up vs peers (peer time / ours; fixed rows vs the README's fixed-mode figures, relin vs acados relin medians):"
    );
    println!("| N | mode | peer | median ratio | p99 ratio |");
    println!("|---|---|---|---|---|");
    for r in &rows {
        let j = match r.n {
            20 => 0,
            30 => 1,
            _ => 2,
        };
        if r.mode == "fixed" {
            for (name, figs) in PEERS {
                let (pm, pp) = figs[j];
                println!(
                    "| {} | fixed | {} | {:.2} | {:.2} |",
                    r.n,
                    name,
                    pm / r.med_ms,
                    pp / r.p99_ms
                );
            }
        } else {
            println!(
                "| {} | relin | acados + HPIPM full cond. (relin) | {:.2} | - |",
                r.n,
                ACADOS_RELIN_MED[j] / r.med_ms
            );
        }
    }
    println!();
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average at the end: {}", load.trim());
    for r in rows.iter().filter(|r| r.n == 30) {
        let ok = r.med_ms <= 0.3 && r.p99_ms <= 1.0 && r.max_steer_err <= 1e-6 && r.not_solved == 0;
        println!(
            "target N=30 {} (CPU time): median <= 0.3 ms, p99 <= 1 ms, first steer <= 1e-6 rad on every step: {}",
            r.mode,
            if ok { "met" } else { "NOT met" }
        );
    }
}
