//! `cargo bench --bench gp`: the GP core on the shared benchmark data, beside the peers.
//!
//! Data and protocol: `../shared/bench/gp/README.md` (found by walking up from the crate, or
//! `PITWALL_BENCH_GP_DIR`). For each n in 1000, 4000, 10 000, 20 000: fit both outputs with
//! the default settings (hyperparameters on a seeded subset of at most 4000 points, posterior
//! on all n), then time predict-30 (the first 30 test points, both outputs, one call) and
//! score the 2000 test points (RMSE and NLPD against y, original units). Extra sections:
//! the machine's dense-Cholesky rate, the dense posterior at n = 10 000 against one
//! Cholesky, exact against low-rank variance, CG against Cholesky at n = 20 000, the
//! lap-by-lap refit at 18 000 points, and n = 100 000 by the matrix-free path (generated with
//! the same model as `gen_data.py`, fresh noise). Heavy sections run in child processes so
//! that each peak-memory figure (VmHWM) is its own.
//!
//! Arguments (after `--`): `quick` skips the n = 20 000 dense check and n = 100 000;
//! `only=<section>` runs one section (`chol`, `n1000`, `n4000`, `n10000`, `n20000`,
//! `dense10000`, `cg20000`, `refit`, `n100000`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use pitwall::gp::{GpConfig, GpModel, GpNames, Hyperparameters, Solver};
use pitwall::report::table;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::{Value, json};

const FEATURES: [&str; 3] = ["vy", "yaw_rate", "steer"];
const OUTPUTS: [&str; 2] = ["y1", "y2"];

fn data_dir() -> PathBuf {
    if let Ok(d) = std::env::var("PITWALL_BENCH_GP_DIR") {
        return PathBuf::from(d);
    }
    let mut p = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let cand = p.join("shared/bench/gp");
        if cand.join("README.md").exists() {
            return cand;
        }
        let cand = p.join("../shared/bench/gp");
        if cand.join("README.md").exists() {
            return cand;
        }
        if !p.pop() {
            panic!("shared/bench/gp not found above the crate: set PITWALL_BENCH_GP_DIR");
        }
    }
}

struct Data {
    x: Vec<Vec<f64>>,
    y: Vec<Vec<f64>>,
    f: Option<Vec<Vec<f64>>>,
}

fn read(path: &Path, with_f: bool) -> Data {
    let df = table::read_table(path).unwrap_or_else(|e| panic!("{e}"));
    let col = |n: &str| table::column_f64(&df, path, n, "").unwrap_or_else(|e| panic!("{e}"));
    Data {
        x: FEATURES.iter().map(|n| col(n)).collect(),
        y: OUTPUTS.iter().map(|n| col(n)).collect(),
        f: with_f.then(|| ["f1", "f2"].iter().map(|n| col(n)).collect()),
    }
}

fn names() -> GpNames {
    GpNames::new(&FEATURES, &OUTPUTS)
}

fn peak_rss_gib() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / (1024.0 * 1024.0))
}

fn rows(x: &[Vec<f64>], n: usize) -> Vec<f64> {
    (0..n).flat_map(|i| x.iter().map(move |c| c[i])).collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Median wall time of `f` in microseconds.
fn time_us(reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..reps.min(20) {
        f();
    }
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e6
            })
            .collect(),
    )
}

/// RMSE against y, NLPD, RMSE against the noise-free f, per output.
fn score(model: &GpModel, test: &Data) -> Value {
    let p = model.predict_table(&test.x);
    let n = test.y[0].len() as f64;
    let mut out = serde_json::Map::new();
    for (o, name) in OUTPUTS.iter().enumerate() {
        let nv = p.noise_variance[o];
        let (mut se, mut nlpd, mut se_f) = (0.0, 0.0, 0.0);
        for i in 0..test.y[o].len() {
            let (m, v) = (p.mean[o][i], p.variance[o][i] + nv);
            let r = test.y[o][i] - m;
            se += r * r;
            nlpd += 0.5 * (2.0 * std::f64::consts::PI * v).ln() + r * r / (2.0 * v);
            if let Some(f) = &test.f {
                se_f += (f[o][i] - m).powi(2);
            }
        }
        out.insert(
            name.to_string(),
            json!({"rmse": (se / n).sqrt(), "nlpd": nlpd / n, "rmse_f": (se_f / n).sqrt()}),
        );
    }
    Value::Object(out)
}

fn predict30(model: &GpModel, test: &Data) -> Value {
    let z = rows(&test.x, 30);
    let k = model.n_outputs();
    let (mut m, mut v) = (vec![0.0; 30 * k], vec![0.0; 30 * k]);
    let mut pred = model.predictor(30);
    let mean_seq = time_us(300, || pred.predict_mean_into(&z, &mut m));
    let both_seq = time_us(300, || pred.predict_into(&z, &mut m, &mut v));
    pred.set_parallel(true);
    let mean_par = time_us(300, || pred.predict_mean_into(&z, &mut m));
    let both_par = time_us(300, || pred.predict_into(&z, &mut m, &mut v));
    json!({"mean_us": mean_seq, "mean_var_us": both_seq, "mean_us_2threads": mean_par, "mean_var_us_2threads": both_par})
}

fn fit_section(n: usize, dir: &Path) -> Value {
    let train = read(&dir.join(format!("train_n{n}.csv")), false);
    let test = read(&dir.join("test_n2000.csv"), true);
    let cfg = GpConfig::default();
    let t = Instant::now();
    let (model, rep) = GpModel::fit(&train.x, &train.y, &names(), &cfg).expect("fit");
    let total = t.elapsed().as_secs_f64();
    let post: Vec<Value> = rep
        .outputs
        .iter()
        .map(|o| serde_json::to_value(&o.posterior).unwrap())
        .collect();
    let hyper: Vec<Value> = rep
        .outputs
        .iter()
        .map(|o| {
            let h = o.hyper.as_ref().unwrap();
            json!({"evaluations": h.evaluations, "seconds": h.seconds,
                   "stages": h.stages.iter().map(|s| json!({"n": s.n, "seconds": s.seconds,
                        "evals": s.starts.iter().map(|r| r.evaluations).sum::<usize>()})).collect::<Vec<_>>(),
                   "hyperparameters": o.hyperparameters, "lml": o.log_marginal_likelihood})
        })
        .collect();
    json!({
        "n": n, "fit_seconds": total, "hyper_seconds": rep.hyper_seconds, "posterior_seconds": rep.posterior_seconds,
        "solver": format!("{:?}", rep.outputs[0].posterior.solver).to_lowercase(),
        "predict30": predict30(&model, &test), "score": score(&model, &test),
        "posterior": post, "hyper": hyper, "peak_rss_gib": peak_rss_gib(), "warnings": rep.warnings,
    })
}

/// faer's dense Cholesky on a kernel matrix (the posterior's own workload), best of `reps`.
fn cholesky_rate(n: usize, reps: usize) -> Value {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::cholesky::llt::factor;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let x: Vec<[f64; 3]> = (0..n)
        .map(|_| {
            let mut p = [0.0; 3];
            for v in &mut p {
                *v = Distribution::<f64>::sample(&StandardNormal, &mut rng);
            }
            p
        })
        .collect();
    let k = faer::Mat::<f64>::from_fn(n, n, |i, j| {
        let r2: f64 = (0..3).map(|d| (x[i][d] - x[j][d]).powi(2)).sum();
        (-0.5 * r2 / 2.0).exp() + if i == j { 0.05 } else { 0.0 }
    });
    let par = faer::Par::rayon(0);
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let mut a = k.clone();
        let mut mem = MemBuffer::new(factor::cholesky_in_place_scratch::<f64>(
            n,
            par,
            Default::default(),
        ));
        let t = Instant::now();
        factor::cholesky_in_place(
            a.as_mut(),
            Default::default(),
            par,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .expect("SPD");
        best = best.min(t.elapsed().as_secs_f64());
    }
    let flops = (n as f64).powi(3) / 3.0;
    json!({"n": n, "seconds": best, "gflops": flops / best / 1e9})
}

/// Hyperparameters handed over by the parent (from the section fitted on the same file), or
/// fitted here.
fn hyper_for(train: &Data) -> Vec<Hyperparameters> {
    if let Ok(text) = std::env::var("PITWALL_BENCH_HYPER")
        && let Ok(h) = serde_json::from_str::<Vec<Hyperparameters>>(&text)
    {
        return h;
    }
    let (auto, _) = GpModel::fit(&train.x, &train.y, &names(), &GpConfig::default()).expect("fit");
    (0..2).map(|o| auto.hyperparameters(o)).collect()
}

fn dense10000(dir: &Path) -> Value {
    let train = read(&dir.join("train_n10000.csv"), false);
    let test = read(&dir.join("test_n2000.csv"), true);
    // Hyperparameters of the default fit, then both posteriors with them.
    let hyper = hyper_for(&train);
    let dense_cfg = GpConfig {
        solver: Solver::Cholesky,
        keep_dense_factor: true,
        max_dense_gib: 16.0,
        ..GpConfig::default()
    };
    let (dense, rep) =
        GpModel::condition(&train.x, &train.y, &names(), &hyper, &dense_cfg).expect("dense");
    let cg_cfg = GpConfig {
        solver: Solver::Cg,
        ..GpConfig::default()
    };
    let (cg, cg_rep) =
        GpModel::condition(&train.x, &train.y, &names(), &hyper, &cg_cfg).expect("cg");
    let z = rows(&test.x, 30);
    let mut exact = Vec::new();
    let exact_us = time_us(5, || exact = dense.predict_exact_variance(&z).unwrap());
    // Low-rank against exact variance on all 2000 test points.
    let zall = rows(&test.x, 2000);
    let ex_all = dense.predict_exact_variance(&zall).unwrap();
    let (mut m, mut v) = (vec![0.0; 4000], vec![0.0; 4000]);
    dense.predictor(2000).predict_into(&zall, &mut m, &mut v);
    let nv = dense.noise_variances();
    let mut err = Vec::new();
    for o in 0..2 {
        let rel = (0..2000)
            .map(|i| (v[i * 2 + o] - ex_all[i * 2 + o]).abs() / ex_all[i * 2 + o])
            .fold(0.0, f64::max);
        let rel_pred = (0..2000)
            .map(|i| (v[i * 2 + o] - ex_all[i * 2 + o]).abs() / (ex_all[i * 2 + o] + nv[o]))
            .fold(0.0, f64::max);
        err.push(json!({"max_rel_latent": rel, "max_rel_predictive": rel_pred}));
    }
    let (mut mc, mut md) = (vec![0.0; 4000], vec![0.0; 4000]);
    cg.predict_mean_into(&zall, &mut mc);
    dense.predict_mean_into(&zall, &mut md);
    let mean_rel = mean_agreement(&mc, &md);
    json!({
        "dense_posterior_seconds": rep.posterior_seconds / 2.0,
        "cg_posterior_seconds": cg_rep.posterior_seconds / 2.0,
        "exact_variance_predict30_us": exact_us,
        "lowrank_vs_exact": err, "cg_vs_dense_mean_rel": mean_rel,
        "cg": cg_rep.outputs.iter().map(|o| serde_json::to_value(&o.posterior).unwrap()).collect::<Vec<_>>(),
        "peak_rss_gib": peak_rss_gib(),
    })
}

fn mean_agreement(a: &[f64], b: &[f64]) -> Vec<f64> {
    (0..2)
        .map(|o| {
            let scale = (0..a.len() / 2)
                .map(|i| b[i * 2 + o].abs())
                .fold(0.0, f64::max);
            (0..a.len() / 2)
                .map(|i| (a[i * 2 + o] - b[i * 2 + o]).abs())
                .fold(0.0, f64::max)
                / scale
        })
        .collect()
}

fn cg20000(dir: &Path) -> Value {
    let train = read(&dir.join("train_n20000.csv"), false);
    let test = read(&dir.join("test_n2000.csv"), true);
    let hyper = hyper_for(&train);
    let (auto, _) =
        GpModel::condition(&train.x, &train.y, &names(), &hyper, &GpConfig::default()).expect("cg");
    let dense_cfg = GpConfig {
        solver: Solver::Cholesky,
        ..GpConfig::default()
    };
    let (dense, rep) =
        GpModel::condition(&train.x, &train.y, &names(), &hyper, &dense_cfg).expect("dense");
    let zall = rows(&test.x, 2000);
    let (mut mc, mut md) = (vec![0.0; 4000], vec![0.0; 4000]);
    auto.predict_mean_into(&zall, &mut mc);
    dense.predict_mean_into(&zall, &mut md);
    json!({"dense_posterior_seconds": rep.posterior_seconds / 2.0, "cg_vs_dense_mean_rel": mean_agreement(&mc, &md), "peak_rss_gib": peak_rss_gib()})
}

fn refit(dir: &Path) -> Value {
    // Lap-by-lap use: a model on the first 10 000 points, then new data up to 18 000.
    let big = read(&dir.join("train_n20000.csv"), false);
    let head = |n: usize| -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        (
            big.x.iter().map(|c| c[..n].to_vec()).collect(),
            big.y.iter().map(|c| c[..n].to_vec()).collect(),
        )
    };
    let (x10, y10) = head(10_000);
    let (model, _) = GpModel::fit(&x10, &y10, &names(), &GpConfig::default()).expect("fit");
    let mut out = Vec::new();
    let mut prev = model;
    for n in [14_000, 18_000] {
        let (x, y) = head(n);
        let t = Instant::now();
        let (next, rep) = prev.refit_posterior(&x, &y).expect("refit");
        let secs = t.elapsed().as_secs_f64();
        let cg: Vec<_> = rep.outputs.iter().map(|o| o.posterior.cg.clone()).collect();
        out.push(json!({"n": n, "seconds_both_outputs": secs, "cg": cg}));
        prev = next;
    }
    Value::Array(out)
}

/// The generator of `gen_data.py` (same distribution and residual model), seeded ChaCha8.
fn generate(n: usize, seed: u64) -> Data {
    const M: f64 = 800.0;
    const IZ: f64 = 1000.0;
    const LF: f64 = 1.2;
    const LR: f64 = 1.4;
    const VX: f64 = 15.0;
    const CF: f64 = 60000.0;
    const CR: f64 = 70000.0;
    const G: f64 = 9.81;
    const MU: f64 = 1.4;
    let l = LF + LR;
    let df = MU * M * G * LR / l;
    let dr = MU * M * G * LF / l;
    let (cf_true, cr_true) = (1.1 * CF, 0.95 * CR);
    let std = [0.5, 0.4, 0.05];
    let corr = [[1.0, 0.5, 0.4], [0.5, 1.0, 0.8], [0.4, 0.8, 1.0]];
    let mut cov = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            cov[i][j] = corr[i][j] * std[i] * std[j];
        }
    }
    let mut ch = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| ch[i][k] * ch[j][k]).sum();
            ch[i][j] = if i == j {
                (cov[i][i] - s).sqrt()
            } else {
                (cov[i][j] - s) / ch[j][j]
            };
        }
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut randn = || Distribution::<f64>::sample(&StandardNormal, &mut rng);
    let mut x: Vec<Vec<f64>> = (0..3).map(|_| Vec::with_capacity(n)).collect();
    let mut y: Vec<Vec<f64>> = (0..2).map(|_| Vec::with_capacity(n)).collect();
    for _ in 0..n {
        let e = [randn(), randn(), randn()];
        let z: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|k| ch[i][k] * e[k]).sum())
            .collect();
        let (vy, r, d) = (z[0], z[1], z[2]);
        let af = d - (vy + LF * r) / VX;
        let ar = -(vy - LR * r) / VX;
        let (ff_lin, fr_lin) = (CF * af, CR * ar);
        let (ff, fr) = (
            df * (cf_true * af / df).tanh(),
            dr * (cr_true * ar / dr).tanh(),
        );
        let cd = d.cos();
        let dvy = (ff * cd + fr) / M - (ff_lin * cd + fr_lin) / M;
        let dr_ = (LF * ff * cd - LR * fr) / IZ - (LF * ff_lin * cd - LR * fr_lin) / IZ;
        for (c, v) in x.iter_mut().zip(&z) {
            c.push(*v);
        }
        y[0].push(dvy + 0.15 * randn());
        y[1].push(dr_ + 0.10 * randn());
    }
    Data { x, y, f: None }
}

fn n100000(dir: &Path) -> Value {
    let train = generate(100_000, 2024);
    let test = read(&dir.join("test_n2000.csv"), true);
    let t = Instant::now();
    let (model, rep) =
        GpModel::fit(&train.x, &train.y, &names(), &GpConfig::default()).expect("fit");
    let total = t.elapsed().as_secs_f64();
    json!({
        "n": 100_000, "fit_seconds": total, "hyper_seconds": rep.hyper_seconds, "posterior_seconds": rep.posterior_seconds,
        "cg": rep.outputs.iter().map(|o| serde_json::to_value(&o.posterior).unwrap()).collect::<Vec<_>>(),
        "tol": GpConfig::default().cg_tol_rel,
        "score": score(&model, &test), "predict30": predict30(&model, &test), "peak_rss_gib": peak_rss_gib(),
    })
}

fn run_section(name: &str, dir: &Path) -> Value {
    match name {
        "chol" => json!([cholesky_rate(4000, 3), cholesky_rate(10_000, 1)]),
        "n1000" => fit_section(1000, dir),
        "n4000" => fit_section(4000, dir),
        "n10000" => fit_section(10_000, dir),
        "n20000" => fit_section(20_000, dir),
        "dense10000" => dense10000(dir),
        "cg20000" => cg20000(dir),
        "refit" => refit(dir),
        "n100000" => n100000(dir),
        other => panic!("unknown section {other}"),
    }
}

/// Runs a section in a child process (own peak memory), returning its JSON; `hyper` hands
/// over hyperparameters fitted by an earlier section.
fn child(name: &str, hyper: Option<&Value>) -> Value {
    eprintln!("-- section {name} ...");
    let t = Instant::now();
    let mut cmd = std::process::Command::new(std::env::current_exe().expect("own path"));
    if let Some(h) = hyper {
        cmd.env("PITWALL_BENCH_HYPER", h.to_string());
    }
    let out = cmd
        .arg(format!("child={name}"))
        .stderr(std::process::Stdio::inherit())
        .output()
        .expect("child runs");
    assert!(out.status.success(), "section {name} failed");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{') || l.starts_with('['))
        .unwrap_or("null");
    eprintln!("   done in {:.1} s", t.elapsed().as_secs_f64());
    serde_json::from_str(line).expect("child prints JSON")
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// The peers' figures, quoted from `../shared/bench/gp/README.md` (not measured here).
fn peers(n: usize) -> &'static str {
    match n {
        1000 => {
            "sklearn 6.0 s (idle; 68.3 loaded), RMSE 0.156/0.109, NLPD -0.445/-0.829, pred 0.49/14.1 ms; GPyTorch 24.5 s"
        }
        4000 => {
            "sklearn 149 s (idle), RMSE 0.152/0.103, NLPD -0.468/-0.857; GPyTorch 441.7 s, not converged"
        }
        10000 => {
            "sklearn infeasible (12 GiB/eval); scipy fixed-hyper 50.2 s, RMSE 0.150/0.104, NLPD -0.440/-0.823, pred 1.95/484 ms; GPyTorch LOVE 2.0-6.3 ms"
        }
        20000 => {
            "scipy fixed-hyper 119.9 s (1 thread), RMSE 0.150/0.102, NLPD -0.433/-0.823, pred 3.78/656 ms"
        }
        _ => "",
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = data_dir();
    if let Some(name) = args.iter().find_map(|a| a.strip_prefix("child=")) {
        let v = run_section(name, &dir);
        println!("{}", serde_json::to_string(&v).unwrap());
        return;
    }
    let quick = args.iter().any(|a| a == "quick");
    let only = args
        .iter()
        .find_map(|a| a.strip_prefix("only="))
        .map(str::to_string);
    let mut sections = vec![
        "chol",
        "n1000",
        "n4000",
        "n10000",
        "n20000",
        "dense10000",
        "refit",
    ];
    if !quick {
        sections.extend(["cg20000", "n100000"]);
    }
    if let Some(o) = &only {
        sections.retain(|s| s == o);
    }
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    eprintln!(
        "data: {}  kernel SIMD: {}  rayon threads: {}  load: {}",
        dir.display(),
        pitwall::gp::kernel::simd_name(),
        rayon::current_num_threads(),
        load.trim()
    );
    let mut res = serde_json::Map::new();
    for s in &sections {
        let from = match *s {
            "dense10000" => res.get("n10000"),
            "cg20000" => res.get("n20000"),
            _ => None,
        };
        let hyper = from.map(|r| {
            Value::Array(
                r["hyper"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|h| h["hyperparameters"].clone())
                    .collect(),
            )
        });
        let v = child(s, hyper.as_ref());
        res.insert(s.to_string(), v);
    }
    let load_end = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();

    println!(
        "\n## pitwall GP benchmark (2-core machine, load at start {} / end {})\n",
        load.split_whitespace().next().unwrap_or("?"),
        load_end.split_whitespace().next().unwrap_or("?")
    );
    if let Some(c) = res.get("chol") {
        for r in c.as_array().unwrap() {
            println!(
                "dense Cholesky (faer, 2 threads) n = {}: {:.3} s, {:.1} GFLOP/s",
                r["n"],
                f(&r["seconds"]),
                f(&r["gflops"])
            );
        }
        println!();
    }
    println!(
        "| n | solver | hyper s | posterior s | fit total s | predict-30 mean µs | mean+var µs (2 threads) | RMSE y1 / y2 | NLPD y1 / y2 | RMSE vs f y1 / y2 | peak GiB | peers (README, not re-measured) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for n in [1000usize, 4000, 10_000, 20_000, 100_000] {
        let Some(r) = res.get(&format!("n{n}")) else {
            continue;
        };
        let p = &r["predict30"];
        let s = &r["score"];
        println!(
            "| {n} | {} | {:.2} | {:.2} | {:.2} | {:.0} ({:.0}) | {:.0} ({:.0}) | {:.3} / {:.3} | {:.3} / {:.3} | {:.3} / {:.3} | {:.2} | {} |",
            r["solver"].as_str().unwrap_or("cg"),
            f(&r["hyper_seconds"]),
            f(&r["posterior_seconds"]),
            f(&r["fit_seconds"]),
            f(&p["mean_us"]),
            f(&p["mean_us_2threads"]),
            f(&p["mean_var_us"]),
            f(&p["mean_var_us_2threads"]),
            f(&s["y1"]["rmse"]),
            f(&s["y2"]["rmse"]),
            f(&s["y1"]["nlpd"]),
            f(&s["y2"]["nlpd"]),
            f(&s["y1"]["rmse_f"]),
            f(&s["y2"]["rmse_f"]),
            f(&r["peak_rss_gib"]),
            peers(n)
        );
    }
    println!();
    if let Some(d) = res.get("dense10000") {
        let chol = res
            .get("chol")
            .and_then(|c| c.as_array())
            .and_then(|a| a.get(1))
            .map(|r| f(&r["seconds"]));
        let dp = f(&d["dense_posterior_seconds"]);
        println!(
            "n = 10 000, per output: dense posterior {:.2} s ({}), CG posterior {:.2} s; exact-variance predict-30 {:.0} µs; low-rank variance vs exact: max rel (latent) {:.1e} / {:.1e}, max rel (predictive) {:.1e} / {:.1e}; CG vs dense mean max rel {:.1e} / {:.1e}",
            dp,
            chol.map_or("no Cholesky timing".into(), |c| format!(
                "{:.2}x one dense Cholesky",
                dp / c
            )),
            f(&d["cg_posterior_seconds"]),
            f(&d["exact_variance_predict30_us"]),
            f(&d["lowrank_vs_exact"][0]["max_rel_latent"]),
            f(&d["lowrank_vs_exact"][1]["max_rel_latent"]),
            f(&d["lowrank_vs_exact"][0]["max_rel_predictive"]),
            f(&d["lowrank_vs_exact"][1]["max_rel_predictive"]),
            f(&d["cg_vs_dense_mean_rel"][0]),
            f(&d["cg_vs_dense_mean_rel"][1]),
        );
    }
    if let Some(d) = res.get("cg20000") {
        println!(
            "n = 20 000: dense posterior {:.1} s per output; CG vs dense mean max rel {:.1e} / {:.1e} (target 1e-4); peak {:.2} GiB",
            f(&d["dense_posterior_seconds"]),
            f(&d["cg_vs_dense_mean_rel"][0]),
            f(&d["cg_vs_dense_mean_rel"][1]),
            f(&d["peak_rss_gib"])
        );
    }
    if let Some(d) = res.get("refit") {
        for r in d.as_array().unwrap() {
            println!(
                "refit_posterior to n = {}: {:.2} s (both outputs); CG {}",
                r["n"],
                f(&r["seconds_both_outputs"]),
                r["cg"]
            );
        }
    }
    if let Some(d) = res.get("n100000") {
        println!("n = 100 000 CG detail: {}", d["cg"]);
    }
    println!(
        "\nraw: {}",
        serde_json::to_string(&Value::Object(res)).unwrap()
    );
}
