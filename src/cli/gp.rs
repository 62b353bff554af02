//! `pitwall gp fit|validate|predict`: fit GP compensation models on residual tables, check
//! them on held-out laps, and predict for a table of features.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde_json::{Map, Value, json};

use pitwall::artefact::{Header, sha256_file};
use pitwall::gp::io::{GpTable, read_table, read_table_for_model};
use pitwall::gp::{GpConfig, GpModel, GpNames, Solver};
use pitwall::report::plot::{self, Figure, Series};
use pitwall::report::table::Table;

use super::Outcome;

/// Fit, validate or use Gaussian-process compensation models.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: GpCommand,
}

/// The `gp` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum GpCommand {
    /// Fit one GP per output on a residual table (CSV or Parquet).
    Fit(FitArgs),
    /// Score a model on held-out data: RMSE, NLPD, 95 % coverage, plots.
    Validate(ValidateArgs),
    /// Predict mean and standard deviation for every row of a feature table.
    Predict(PredictArgs),
}

/// Which residual set `--outputs` refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    /// Planning residuals: `--outputs dvy` reads the column `plan_dvy`.
    Plan,
    /// MPC residuals: `--outputs dvy` reads the column `mpc_dvy`.
    Mpc,
}

/// Arguments of `pitwall gp fit`.
#[derive(Debug, clap::Args)]
pub struct FitArgs {
    /// Residual table (Parquet or CSV) holding the feature and output columns.
    pub data: PathBuf,
    /// Residual set; prefixes the output names (`plan_` or `mpc_`). Without it, output
    /// columns are used as named.
    #[arg(long, value_enum)]
    pub target: Option<Target>,
    /// Feature columns, comma separated (e.g. `vy,yaw_rate,steer`).
    #[arg(long, value_delimiter = ',', required = true)]
    pub features: Vec<String>,
    /// Output columns, comma separated (e.g. `dvy,dyaw_rate`).
    #[arg(long, value_delimiter = ',', required = true)]
    pub outputs: Vec<String>,
    /// Model file to write (JSON, schema `pitwall.gp.model`).
    #[arg(long)]
    pub out: PathBuf,
    /// Largest random subset for the hyperparameter fit.
    #[arg(long, default_value_t = 4000)]
    pub max_hyper: usize,
    /// Seed of the subset, restarts and pivots.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Random restarts of the hyperparameter search.
    #[arg(long, default_value_t = 4)]
    pub restarts: usize,
    /// Posterior solver: dense Cholesky, matrix-free CG, or by size.
    #[arg(long, value_enum, default_value_t = Solver::Auto)]
    pub solver: Solver,
    /// Hold out the last N laps (highest `lap` numbers) for `gp validate` on this table.
    #[arg(long, default_value_t = 0)]
    pub holdout_laps: usize,
    /// Refit a model written by `gp fit` on this (grown) table: the hyperparameter search
    /// starts from its hyperparameters and curvature instead of the default and random
    /// starts (`--restarts` is then unused), as the experiment refits lap by lap.
    #[arg(long)]
    pub warm_from: Option<PathBuf>,
    /// Worker threads [default: all cores]; 1 makes the fit bitwise reproducible (parallel
    /// float sums differ in the last bits between runs).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `pitwall gp validate`.
#[derive(Debug, clap::Args)]
pub struct ValidateArgs {
    /// Model file written by `gp fit`.
    pub model: PathBuf,
    /// Test table. If it is the table the model was fitted on, only the laps held out with
    /// `--holdout-laps` are used; rows are never split at random.
    #[arg(long)]
    pub data: PathBuf,
    /// Evaluate only these laps (comma separated; needs a `lap` column).
    #[arg(long, value_delimiter = ',')]
    pub laps: Vec<i64>,
    /// Directory for the plots and the metrics table.
    #[arg(long, default_value = "reports/gp")]
    pub out: PathBuf,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `pitwall gp predict`.
#[derive(Debug, clap::Args)]
pub struct PredictArgs {
    /// Model file written by `gp fit`.
    pub model: PathBuf,
    /// Table with the model's feature columns.
    #[arg(long)]
    pub data: PathBuf,
    /// Output table (`.csv`, or `.parquet`): the features, then `<output>_mean`,
    /// `<output>_std` (latent) and `<output>_std_obs` (with observation noise).
    #[arg(long)]
    pub out: PathBuf,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pitwall gp ...`.
pub fn run(args: Args) -> anyhow::Result<Outcome> {
    match args.command {
        GpCommand::Fit(a) => match a.threads {
            None => fit(a),
            Some(n) => rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|e| anyhow::anyhow!("--threads {n}: {e}"))?
                .install(|| fit(a)),
        },
        GpCommand::Validate(a) => validate(a),
        GpCommand::Predict(a) => predict(a),
    }
}

fn resolve_outputs(target: Option<Target>, outputs: &[String]) -> Vec<String> {
    let prefix = match target {
        Some(Target::Plan) => "plan_",
        Some(Target::Mpc) => "mpc_",
        None => "",
    };
    outputs
        .iter()
        .map(|o| {
            if o.starts_with(prefix) {
                o.clone()
            } else {
                format!("{prefix}{o}")
            }
        })
        .collect()
}

/// Distinct laps, ascending.
fn laps_of(lap: &[i64]) -> Vec<i64> {
    let mut l = lap.to_vec();
    l.sort_unstable();
    l.dedup();
    l
}

fn fit(a: FitArgs) -> anyhow::Result<Outcome> {
    let mut ins = vec![a.data.as_path()];
    ins.extend(a.warm_from.as_deref());
    super::check_outputs(&ins, &[super::Out::File(&a.out)])?;
    let outputs = resolve_outputs(a.target, &a.outputs);
    let table = read_table(&a.data, &a.features, &outputs)?;
    let mut holdout: Vec<i64> = Vec::new();
    let train = if a.holdout_laps > 0 {
        let Some(lap) = &table.lap else {
            bail!(
                "{}: no `lap` column, so laps cannot be held out: drop --holdout-laps and validate on a separate --data file",
                a.data.display()
            );
        };
        let laps = laps_of(lap);
        if laps.len() <= a.holdout_laps {
            bail!(
                "{}: {} laps, cannot hold out {}: lower --holdout-laps",
                a.data.display(),
                laps.len(),
                a.holdout_laps
            );
        }
        holdout = laps[laps.len() - a.holdout_laps..].to_vec();
        let keep: Vec<usize> = (0..table.n)
            .filter(|&i| !holdout.contains(&lap[i]))
            .collect();
        table.select(&keep)
    } else {
        table
    };
    let config = GpConfig {
        max_hyper: a.max_hyper,
        seed: a.seed,
        restarts: a.restarts,
        solver: a.solver,
        ..GpConfig::default()
    };
    config.validate()?;
    let names = GpNames {
        features: a.features.clone(),
        outputs: outputs.clone(),
    };
    let bar = super::progress_bar(2 * outputs.len() as u64, "gp fit");
    let progress = |msg: &str| {
        bar.set_message(msg.to_string());
        bar.inc(1);
    };
    let fitted = match &a.warm_from {
        None => {
            GpModel::fit_with_progress(&train.features, &train.outputs, &names, &config, &progress)
        }
        Some(w) => {
            let (prev, _) = GpModel::load_with_header(w)
                .with_context(|| format!("reading the --warm-from model {}", w.display()))?;
            let prev_names = prev.names();
            if prev_names != names {
                bail!(
                    "{}: fitted on features [{}] and outputs [{}], not [{}] and [{}]: pass the \
                     same --features and --outputs (and --target) as that fit",
                    w.display(),
                    prev_names.features.join(", "),
                    prev_names.outputs.join(", "),
                    names.features.join(", "),
                    names.outputs.join(", ")
                );
            }
            prev.fit_warm(&train.features, &train.outputs, &config)
        }
    };
    let (mut model, report) = fitted.with_context(|| format!("fitting {}", a.data.display()))?;
    bar.finish_and_clear();
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    model.metadata.insert(
        "source_sha256".into(),
        json!(sha256_file(&a.data).unwrap_or_default()),
    );
    model.metadata.insert("holdout_laps".into(), json!(holdout));
    if let Some(t) = a.target {
        model
            .metadata
            .insert("target".into(), json!(format!("{t:?}").to_lowercase()));
    }
    let header = Header::new(pitwall::gp::io::SCHEMA, pitwall::gp::io::VERSION)
        .with_input(&a.data)
        .with_config(&config);
    model
        .save(&a.out, header)
        .with_context(|| format!("writing {}", a.out.display()))?;

    let mut hyper = Map::new();
    let mut lml = Map::new();
    for (o, r) in report.outputs.iter().enumerate() {
        let h = &r.hyperparameters;
        let ls: Map<String, Value> = a
            .features
            .iter()
            .zip(&h.length_scales)
            .map(|(f, l)| (f.clone(), json!(l)))
            .collect();
        hyper.insert(
            r.name.clone(),
            json!({"length_scales": ls, "signal_std": h.signal_std, "noise_std": h.noise_std}),
        );
        lml.insert(r.name.clone(), json!(model.log_marginal_likelihood(o)));
    }
    let summary = json!({
        "model": a.out.display().to_string(),
        "n_train": report.n_train,
        "n_hyper": report.n_hyper,
        "holdout_laps": holdout,
        "hyperparameters": hyper,
        "log_marginal_likelihood": lml,
        "fit_seconds": report.fit_seconds,
        "hyper_seconds": report.hyper_seconds,
        "posterior_seconds": report.posterior_seconds,
        "solver": report.outputs.iter().map(|o| (o.name.clone(), json!(o.posterior.solver))).collect::<Map<_, _>>(),
        "hyper_search": report.outputs.iter().map(|o| (o.name.clone(), json!(o.hyper))).collect::<Map<_, _>>(),
        "warm_from": a.warm_from.as_ref().map(|w| w.display().to_string()),
        "warnings": report.warnings,
    });
    if a.json {
        super::print_json(&summary)?;
    } else {
        eprintln!(
            "fitted {} outputs on {} points ({} for hyperparameters) in {:.1} s -> {}",
            outputs.len(),
            report.n_train,
            report.n_hyper,
            report.fit_seconds,
            a.out.display()
        );
    }
    Ok(Outcome::Ok)
}

/// Rows of `table` to evaluate, and the laps they come from.
fn evaluation_rows(
    a: &ValidateArgs,
    model: &GpModel,
    table: &GpTable,
) -> anyhow::Result<(Vec<usize>, Vec<i64>)> {
    let same_file = model
        .metadata
        .get("source_sha256")
        .and_then(Value::as_str)
        .is_some_and(|s| !s.is_empty() && sha256_file(&a.data).is_ok_and(|h| h == s));
    let holdout: Vec<i64> = model
        .metadata
        .get("holdout_laps")
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .unwrap_or_default();
    let Some(lap) = &table.lap else {
        if !a.laps.is_empty() {
            bail!(
                "{}: no `lap` column for --laps: drop --laps",
                a.data.display()
            );
        }
        if same_file {
            bail!(
                "{} is the table the model was fitted on and has no `lap` column: pass a separate --data file",
                a.data.display()
            );
        }
        return Ok(((0..table.n).collect(), Vec::new()));
    };
    let laps = if !a.laps.is_empty() {
        if same_file && a.laps.iter().any(|l| !holdout.contains(l)) {
            bail!(
                "laps {:?} of {} were used for fitting (held out: {holdout:?}): pass held-out laps only",
                a.laps,
                a.data.display()
            );
        }
        a.laps.clone()
    } else if same_file {
        if holdout.is_empty() {
            bail!(
                "{} is the table the model was fitted on, on all its laps: refit with `gp fit --holdout-laps N` or pass another --data file",
                a.data.display()
            );
        }
        holdout
    } else {
        laps_of(lap)
    };
    let rows: Vec<usize> = (0..table.n).filter(|&i| laps.contains(&lap[i])).collect();
    if rows.is_empty() {
        bail!("{}: no rows in laps {laps:?}", a.data.display());
    }
    Ok((rows, laps))
}

/// Central-interval levels for the calibration curve and their standard-normal half-widths
/// $z = \Phi^{-1}((1 + \text{level})/2)$ (standard table values).
const LEVELS: [(f64, f64); 11] = [
    (0.1, 0.125_661_346_855_074),
    (0.2, 0.253_347_103_135_800),
    (0.3, 0.385_320_466_407_568),
    (0.4, 0.524_400_512_708_041),
    (0.5, 0.674_489_750_196_082),
    (0.6, 0.841_621_233_572_914),
    (0.7, 1.036_433_389_493_79),
    (0.8, 1.281_551_565_544_601),
    (0.9, 1.644_853_626_951_472),
    (0.95, 1.959_963_984_540_054),
    (0.99, 2.575_829_303_548_901),
];

/// Refuses a row of `data` (among `rows`) with a value so far out that it overflows when
/// standardised: its prediction would be NaN, an empty cell or a NaN metric.
fn check_predictable(
    model: &GpModel,
    data: &GpTable,
    rows: &[usize],
    path: &std::path::Path,
) -> anyhow::Result<()> {
    let names = model.names();
    let mut z = vec![0.0; names.features.len()];
    for &row in rows {
        for (zd, c) in z.iter_mut().zip(&data.features) {
            *zd = c[row];
        }
        if let Some(d) = model.unusable_feature(&z) {
            let (mean, std) = model.feature_scaling();
            anyhow::bail!(
                "{}: row {row}: feature `{}` = {:e} is too far from the training data (mean \
                 {:.4}, std {:.4}) to predict at: drop or repair the row",
                path.display(),
                names.features[d],
                z[d],
                mean[d],
                std[d]
            );
        }
    }
    Ok(())
}

fn validate(a: ValidateArgs) -> anyhow::Result<Outcome> {
    super::check_outputs(&[&a.model, &a.data], &[super::Out::Dir(&a.out)])?;
    let (model, _) = GpModel::load_with_header(&a.model)
        .with_context(|| format!("reading {}", a.model.display()))?;
    let names = model.names();
    let all = read_table_for_model(&a.data, &names, true)?;
    let (rows, laps) = evaluation_rows(&a, &model, &all)?;
    check_predictable(&model, &all, &rows, &a.data)?;
    let test = all.select(&rows);
    let pred = model.predict_table(&test.features);
    let n = test.n as f64;
    let run_header = Header::new("pitwall.gp.validation", 1)
        .with_inputs(&[&a.model, &a.data])
        .with_config(&json!({"laps": laps}));
    let fig_header = pitwall::report::derived_header(&run_header, "figure");
    let mut files: Vec<String> = Vec::new();
    let (mut rmse, mut nlpd, mut cov95, mut nominal) =
        (Map::new(), Map::new(), Map::new(), Map::new());
    let mut tab = Table::new();
    let mut cal_series = Vec::new();
    let mut tab_cols: [Vec<f64>; 4] = Default::default();
    for (o, name) in names.outputs.iter().enumerate() {
        let y = &test.outputs[o];
        let mean = &pred.mean[o];
        let sd: Vec<f64> = pred.variance[o]
            .iter()
            .map(|v| (v + pred.noise_variance[o]).sqrt())
            .collect();
        let mut se = 0.0;
        let mut nl = 0.0;
        let mut sq = 0.0;
        for i in 0..test.n {
            let r = y[i] - mean[i];
            se += r * r;
            sq += y[i] * y[i];
            nl += 0.5 * (2.0 * std::f64::consts::PI * sd[i] * sd[i]).ln()
                + r * r / (2.0 * sd[i] * sd[i]);
        }
        let inside = |z: f64| {
            (0..test.n)
                .filter(|&i| (y[i] - mean[i]).abs() <= z * sd[i])
                .count() as f64
                / n
        };
        let (r, l, c, nom) = (
            (se / n).sqrt(),
            nl / n,
            inside(LEVELS[9].1),
            (sq / n).sqrt(),
        );
        rmse.insert(name.clone(), json!(r));
        nlpd.insert(name.clone(), json!(l));
        cov95.insert(name.clone(), json!(c));
        nominal.insert(name.clone(), json!(nom));
        for (col, v) in tab_cols.iter_mut().zip([nom, r, l, c]) {
            col.push(v);
        }
        cal_series.push(Series::line(
            name,
            LEVELS.iter().map(|l| l.0).collect(),
            LEVELS.iter().map(|l| inside(l.1)).collect(),
        ));

        let fig = Figure::new(
            &format!("{name}: GP prediction vs measurement (RMSE {r:.3}, nominal {nom:.3})"),
            &format!("measured {name}"),
            &format!("predicted {name}"),
        );
        let two_sigma: Vec<f64> = sd.iter().map(|s| 2.0 * s).collect();
        let w = plot::predicted_vs_measured(
            &a.out.join(format!("pred_vs_meas_{name}")),
            &fig,
            y,
            mean,
            Some(&two_sigma),
            &fig_header,
        )?;
        files.extend(w.paths().iter().map(|p| p.display().to_string()));

        // Along the lap: the first evaluated lap (or all rows), by `s` when present.
        let idx: Vec<usize> = match (&test.lap, laps.first()) {
            (Some(l), Some(first)) => (0..test.n).filter(|&i| l[i] == *first).collect(),
            _ => (0..test.n).collect(),
        };
        let (xs, xlabel): (Vec<f64>, &str) = match &test.s {
            Some(s) => (idx.iter().map(|&i| s[i]).collect(), "s (m)"),
            None => ((0..idx.len()).map(|i| i as f64).collect(), "sample"),
        };
        let mut order: Vec<usize> = (0..idx.len()).collect();
        order.sort_by(|&p, &q| xs[p].total_cmp(&xs[q]));
        let pick = |v: &[f64]| order.iter().map(|&k| v[idx[k]]).collect::<Vec<f64>>();
        let xo: Vec<f64> = order.iter().map(|&k| xs[k]).collect();
        let lap_note = laps
            .first()
            .map(|l| format!(" (lap {l})"))
            .unwrap_or_default();
        let fig = Figure::new(&format!("{name} along the lap{lap_note}"), xlabel, name);
        let series = [
            Series::line("GP mean ± 2σ", xo.clone(), pick(mean)).with_band(pick(&two_sigma)),
            Series::points("measured", xo, pick(y)),
        ];
        let w = plot::line_plot(
            &a.out.join(format!("residual_along_lap_{name}")),
            &fig,
            &series,
            &fig_header,
        )?;
        files.extend(w.paths().iter().map(|p| p.display().to_string()));
    }
    let fig = Figure::new(
        "Calibration of the central predictive intervals",
        "nominal level",
        "observed fraction inside",
    );
    let w = plot::calibration(&a.out.join("calibration"), &fig, &cal_series, &fig_header)?;
    files.extend(w.paths().iter().map(|p| p.display().to_string()));

    tab.push_str("output", names.outputs.clone());
    let [c0, c1, c2, c3] = tab_cols;
    tab.push_f64("nominal_rms", c0)
        .push_f64("rmse", c1)
        .push_f64("nlpd", c2)
        .push_f64("coverage95", c3);
    tab.push_i64("n_test", vec![test.n as i64; names.outputs.len()]);
    let table_header = pitwall::report::derived_header(&run_header, "table");
    for (ext, path) in [
        ("csv", a.out.join("validation.csv")),
        ("md", a.out.join("validation.md")),
    ] {
        if ext == "csv" {
            tab.write_csv(&path, &table_header)?;
        } else {
            tab.write_markdown(&path, &table_header, 4)?;
        }
        files.push(path.display().to_string());
    }
    let summary = json!({
        "model": a.model.display().to_string(),
        "data": a.data.display().to_string(),
        "n_test": test.n,
        "laps": laps,
        "rmse": rmse,
        "nlpd": nlpd,
        "coverage95": cov95,
        "nominal_rms": nominal,
        "files": files,
    });
    if a.json {
        super::print_json(&summary)?;
    } else {
        eprint!(
            "{}",
            tab.to_markdown_string(&table_header, 4)
                .split("-->\n\n")
                .nth(1)
                .unwrap_or("")
        );
    }
    Ok(Outcome::Ok)
}

fn write_predictions(path: &Path, header: &Header, table: &Table) -> anyhow::Result<()> {
    let ext = pitwall::artefact::extension_lower(path);
    match ext.as_str() {
        "csv" => table.write_csv(path, header)?,
        "parquet" => {
            use polars::prelude::*;
            let cols: Vec<polars::prelude::Column> = table
                .names()
                .iter()
                .map(|n| match table.column(n).expect("own column") {
                    pitwall::report::table::Column::F64(v) => {
                        polars::prelude::Column::new(n.as_str().into(), v)
                    }
                    pitwall::report::table::Column::I64(v) => {
                        polars::prelude::Column::new(n.as_str().into(), v)
                    }
                    pitwall::report::table::Column::Str(v) => {
                        polars::prelude::Column::new(n.as_str().into(), v)
                    }
                })
                .collect();
            let mut df = DataFrame::new_infer_height(cols)?;
            let meta = KeyValueMetadata::from_static(vec![("pitwall".into(), header.to_json())]);
            pitwall::artefact::write_atomic(path, |f| {
                ParquetWriter::new(f)
                    .with_key_value_metadata(Some(meta))
                    .finish(&mut df)
                    .map(|_| ())
                    .map_err(std::io::Error::other)
            })?;
        }
        _ => bail!(
            "{}: unknown output type `.{ext}`: use .csv or .parquet",
            path.display()
        ),
    }
    Ok(())
}

fn predict(a: PredictArgs) -> anyhow::Result<Outcome> {
    super::check_outputs(&[&a.model, &a.data], &[super::Out::File(&a.out)])?;
    let (model, _) = GpModel::load_with_header(&a.model)
        .with_context(|| format!("reading {}", a.model.display()))?;
    let names = model.names();
    let data = read_table_for_model(&a.data, &names, false)?;
    let all_rows: Vec<usize> = (0..data.n).collect();
    check_predictable(&model, &data, &all_rows, &a.data)?;
    let pred = model.predict_table(&data.features);
    let mut table = Table::new();
    for (name, col) in names.features.iter().zip(&data.features) {
        table.push_f64(name, col.clone());
    }
    for (o, name) in names.outputs.iter().enumerate() {
        table.push_f64(&format!("{name}_mean"), pred.mean[o].clone());
        table.push_f64(
            &format!("{name}_std"),
            pred.variance[o].iter().map(|v| v.sqrt()).collect(),
        );
        table.push_f64(
            &format!("{name}_std_obs"),
            pred.variance[o]
                .iter()
                .map(|v| (v + pred.noise_variance[o]).sqrt())
                .collect(),
        );
    }
    let header = Header::new("pitwall.gp.predictions", 1).with_inputs(&[&a.model, &a.data]);
    write_predictions(&a.out, &header, &table)?;
    if a.json {
        super::print_json(
            &json!({"n": data.n, "outputs": names.outputs, "out": a.out.display().to_string()}),
        )?;
    } else {
        eprintln!("predicted {} rows -> {}", data.n, a.out.display());
    }
    Ok(Outcome::Ok)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_prefixes_outputs_once() {
        let o = vec!["dvy".to_string(), "plan_dyaw_rate".to_string()];
        assert_eq!(
            resolve_outputs(Some(Target::Plan), &o),
            vec!["plan_dvy", "plan_dyaw_rate"]
        );
        assert_eq!(resolve_outputs(Some(Target::Mpc), &o[..1]), vec!["mpc_dvy"]);
        assert_eq!(resolve_outputs(None, &o), o);
    }

    #[test]
    fn interval_half_widths_enclose_their_level() {
        // Simpson's rule on the standard normal density, 2000 panels: error ~1e-13.
        for (level, z) in LEVELS {
            let m = 2000;
            let h = z / m as f64;
            let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
            let mut s = pdf(0.0) + pdf(z);
            for k in 1..m {
                s += if k % 2 == 1 { 4.0 } else { 2.0 } * pdf(k as f64 * h);
            }
            let mass = 2.0 * s * h / 3.0;
            // The table has 15 digits; 1e-12 leaves room for the quadrature.
            assert!((mass - level).abs() < 1e-12, "{level}: {mass}");
        }
    }
}
