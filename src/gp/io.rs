//! The `.gp` model artefact: JSON, schema `pitwall.gp.model`, version 1.
//!
//! Layout (top level, beside the common `header`):
//!
//! | key | content |
//! |---|---|
//! | `feature_names` | feature column names, in prediction order |
//! | `feature_mean`, `feature_std` | standardisation, $z_s = (z - \text{mean})/\text{std}$ |
//! | `n_train` | training points |
//! | `train_features_standardised` | training inputs $z_s$, one array per feature |
//! | `config` | the [`GpConfig`] used (also in `header.config`) |
//! | `metadata` | provenance (held-out laps, source table, ...) |
//! | `outputs[]` | per output: `name`, `y_mean`, `y_std`, `hyperparameters` (standardised), `hyperparameters_original_units` (for reading only), `log_marginal_likelihood`, `alpha` (weights, length `n_train`), `variance_pivots` and `variance_factor` (row-major $H$, see [`super::predict`]), `posterior` (the build report), optional `hyper_hessian` (the curvature a warm refit starts from) |
//!
//! The data the model came from is named, with its SHA-256, in `header.inputs`. Floats are
//! written in shortest round-trip form, so a loaded model predicts bit for bit like the saved
//! one. Readers accept versions <= [`VERSION`]; a rename, removal or unit change bumps it.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::kernel::{Hyperparameters, Points};
use super::predict::VarianceFactor;
use super::{GpConfig, GpError, GpModel, OutputGp, PosteriorReport, Scaling};
use crate::artefact::{self, Header};

/// Schema name of model files.
pub const SCHEMA: &str = "pitwall.gp.model";
/// Newest schema version this build writes and reads.
pub const VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct ModelFile {
    feature_names: Vec<String>,
    feature_mean: Vec<f64>,
    feature_std: Vec<f64>,
    n_train: usize,
    train_features_standardised: Vec<Vec<f64>>,
    config: GpConfig,
    #[serde(default)]
    metadata: BTreeMap<String, serde_json::Value>,
    outputs: Vec<OutputFile>,
}

#[derive(Serialize, Deserialize)]
struct OutputFile {
    name: String,
    y_mean: f64,
    y_std: f64,
    hyperparameters: Hyperparameters,
    hyperparameters_original_units: Hyperparameters,
    log_marginal_likelihood: Option<f64>,
    alpha: Vec<f64>,
    variance_pivots: Vec<usize>,
    variance_factor: Vec<f64>,
    posterior: PosteriorReport,
    /// Per-point cost Hessian the hyperparameter search ended with (row-major, log
    /// coordinates); absent in older files and for given hyperparameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    hyper_hessian: Option<Vec<f64>>,
}

impl GpModel {
    /// Writes the model atomically. `header` supplies inputs and config; its schema and
    /// version are set to this module's.
    pub fn save(&self, path: &Path, header: Header) -> Result<(), GpError> {
        let mut header = header;
        header.schema = SCHEMA.to_string();
        header.version = VERSION;
        let body = ModelFile {
            feature_names: self.feature_names.clone(),
            feature_mean: self.scaling.mean.clone(),
            feature_std: self.scaling.std.clone(),
            n_train: self.n_train(),
            train_features_standardised: self.train.cols.clone(),
            config: self.config.clone(),
            metadata: self.metadata.clone(),
            outputs: self
                .outputs
                .iter()
                .map(|o| OutputFile {
                    name: o.name.clone(),
                    y_mean: o.y_mean,
                    y_std: o.y_std,
                    hyperparameters: o.hyper.clone(),
                    hyperparameters_original_units: o
                        .hyper
                        .to_original_units(&self.scaling.std, o.y_std),
                    log_marginal_likelihood: o.log_marginal_likelihood,
                    alpha: o.alpha.clone(),
                    variance_pivots: o.variance.pivots.clone(),
                    variance_factor: o.variance.h.clone(),
                    posterior: o.posterior.clone(),
                    hyper_hessian: o.hyper_hessian.clone(),
                })
                .collect(),
        };
        artefact::write_json(path, &header, &body)?;
        Ok(())
    }

    /// Reads a model and checks that its features are `expected_features`, in that order.
    pub fn load(path: &Path, expected_features: &[&str]) -> Result<GpModel, GpError> {
        let (model, _) = Self::load_with_header(path)?;
        if model
            .feature_names
            .iter()
            .map(String::as_str)
            .ne(expected_features.iter().copied())
        {
            return Err(GpError::FeatureMismatch {
                path: path.to_path_buf(),
                expected: expected_features.join(","),
                found: model.feature_names.join(","),
            });
        }
        Ok(model)
    }

    /// Reads a model whatever its features, with its header.
    pub fn load_with_header(path: &Path) -> Result<(GpModel, Header), GpError> {
        let (header, f): (Header, ModelFile) = artefact::read_json(path, SCHEMA, VERSION)?;
        let corrupt = |message: String| GpError::CorruptModel {
            path: path.to_path_buf(),
            message,
        };
        let d = f.feature_names.len();
        let n = f.n_train;
        if d == 0 || d > super::kernel::MAX_DIM {
            return Err(corrupt(format!(
                "{d} features (1..={} allowed)",
                super::kernel::MAX_DIM
            )));
        }
        if f.feature_mean.len() != d
            || f.feature_std.len() != d
            || f.train_features_standardised.len() != d
        {
            return Err(corrupt(
                "standardisation or training inputs do not match `feature_names`".into(),
            ));
        }
        if f.feature_std.iter().any(|s| !(*s > 0.0 && s.is_finite())) {
            return Err(corrupt("`feature_std` must be positive".into()));
        }
        if n == 0 || f.train_features_standardised.iter().any(|c| c.len() != n) {
            return Err(corrupt(format!(
                "training inputs must have `n_train` = {n} rows"
            )));
        }
        if f.outputs.is_empty() {
            return Err(corrupt("no outputs".into()));
        }
        let mut outputs = Vec::new();
        for o in f.outputs {
            let m = o.variance_pivots.len();
            let bad_hyper = o.hyperparameters.length_scales.len() != d
                || o.hyperparameters
                    .length_scales
                    .iter()
                    .chain([&o.hyperparameters.signal_std, &o.hyperparameters.noise_std])
                    .any(|v| !(*v > 0.0 && v.is_finite()));
            if bad_hyper || !(o.y_std > 0.0) {
                return Err(corrupt(format!(
                    "output `{}`: hyperparameters or `y_std` invalid",
                    o.name
                )));
            }
            if o.alpha.len() != n {
                return Err(corrupt(format!(
                    "output `{}`: `alpha` has {} entries, expected {n}",
                    o.name,
                    o.alpha.len()
                )));
            }
            if o.variance_pivots.iter().any(|&p| p >= n)
                || (m > 0 && o.variance_factor.len() % m != 0)
                || (m == 0 && !o.variance_factor.is_empty())
            {
                return Err(corrupt(format!(
                    "output `{}`: variance factor does not match its pivots",
                    o.name
                )));
            }
            outputs.push(OutputGp {
                name: o.name,
                y_mean: o.y_mean,
                y_std: o.y_std,
                hyper: o.hyperparameters,
                log_marginal_likelihood: o.log_marginal_likelihood,
                alpha: o.alpha,
                variance: VarianceFactor {
                    pivots: o.variance_pivots,
                    h: o.variance_factor,
                },
                posterior: o.posterior,
                hyper_hessian: o.hyper_hessian,
            });
        }
        let dense = vec![None; outputs.len()];
        let model = GpModel::from_parts(
            f.feature_names,
            Scaling {
                mean: f.feature_mean,
                std: f.feature_std,
            },
            Points::new(f.train_features_standardised),
            outputs,
            dense,
            f.config,
            f.metadata,
        );
        Ok((model, header))
    }
}

/// Columns of a data table, read for a GP.
#[derive(Debug, Clone, PartialEq)]
pub struct GpTable {
    /// One column per requested feature.
    pub features: Vec<Vec<f64>>,
    /// One column per requested output (empty when none were asked for).
    pub outputs: Vec<Vec<f64>>,
    /// The `lap` column, when the table has one.
    pub lap: Option<Vec<i64>>,
    /// Arc length `s` (m), when the table has it (for plots along the lap).
    pub s: Option<Vec<f64>>,
    /// Rows.
    pub n: usize,
}

impl GpTable {
    /// The rows at `idx`, in that order.
    pub fn select(&self, idx: &[usize]) -> GpTable {
        let pick = |c: &Vec<f64>| idx.iter().map(|&i| c[i]).collect::<Vec<f64>>();
        GpTable {
            features: self.features.iter().map(pick).collect(),
            outputs: self.outputs.iter().map(pick).collect(),
            lap: self
                .lap
                .as_ref()
                .map(|l| idx.iter().map(|&i| l[i]).collect()),
            s: self.s.as_ref().map(pick),
            n: idx.len(),
        }
    }
}

/// Reads `features` and `outputs` (exact column names) from a CSV or Parquet table, plus
/// `lap` and `s` when present. Missing columns and non-finite values are errors naming the
/// file, the column and the row.
pub fn read_table(
    path: &Path,
    features: &[String],
    outputs: &[String],
) -> Result<GpTable, GpError> {
    read_table_with(
        path,
        features,
        outputs,
        "pass `--features` with columns of this table",
        "pass `--outputs` (and `--target`) naming columns of this table",
    )
}

/// Reads the columns a fitted model needs (its features, and its outputs when `outputs`),
/// for `gp validate` and `gp predict`: a missing column is one the model was fitted on, not
/// a flag to change.
pub fn read_table_for_model(
    path: &Path,
    names: &crate::gp::GpNames,
    outputs: bool,
) -> Result<GpTable, GpError> {
    let hint = |what: &str, cols: &[String]| {
        format!(
            "the model was fitted on the {what} {}: give a table with those columns (e.g. the \
             residual table of the same kind)",
            cols.join(", ")
        )
    };
    read_table_with(
        path,
        &names.features,
        if outputs { &names.outputs } else { &[] },
        &hint("features", &names.features),
        &hint("outputs", &names.outputs),
    )
}

fn read_table_with(
    path: &Path,
    features: &[String],
    outputs: &[String],
    feature_hint: &str,
    output_hint: &str,
) -> Result<GpTable, GpError> {
    use crate::report::{ReportError, table};
    let df = table::read_table(path)?;
    let read = |name: &str, hint: &str| -> Result<Vec<f64>, GpError> {
        let v = table::column_f64(&df, path, name, hint)?;
        if let Some((row, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(ReportError::BadValue {
                path: path.to_path_buf(),
                column: name.to_string(),
                row,
                message: format!("value {x} is not finite: drop or repair the row"),
            }
            .into());
        }
        Ok(v)
    };
    let features = features
        .iter()
        .map(|f| read(f, feature_hint))
        .collect::<Result<Vec<_>, _>>()?;
    let outputs = outputs
        .iter()
        .map(|o| read(o, output_hint))
        .collect::<Result<Vec<_>, _>>()?;
    let lap = if table::has_column(&df, "lap") {
        Some(table::column_i64(&df, path, "lap", "")?)
    } else {
        None
    };
    let s = if table::has_column(&df, "s") {
        Some(table::column_f64(&df, path, "s", "")?)
    } else {
        None
    };
    Ok(GpTable {
        features,
        outputs,
        lap,
        s,
        n: df.height(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::GpNames;

    fn small_model() -> GpModel {
        let n = 40;
        let x0: Vec<f64> = (0..n).map(|i| i as f64 * 0.1).collect();
        let x1: Vec<f64> = (0..n).map(|i| ((i * 7) % 11) as f64).collect();
        let y0: Vec<f64> = x0.iter().map(|v| v.sin()).collect();
        let y1: Vec<f64> = x0.iter().zip(&x1).map(|(a, b)| a * 0.3 - b * 0.1).collect();
        let h = vec![
            Hyperparameters {
                length_scales: vec![0.5, 3.0],
                signal_std: 1.0,
                noise_std: 0.1,
            },
            Hyperparameters {
                length_scales: vec![2.0, 5.0],
                signal_std: 0.5,
                noise_std: 0.05,
            },
        ];
        GpModel::condition(
            &[x0, x1],
            &[y0, y1],
            &GpNames::new(&["vy", "steer"], &["dvy", "dyaw_rate"]),
            &h,
            &GpConfig::default(),
        )
        .unwrap()
        .0
    }

    #[test]
    fn table_reading_names_missing_columns_and_bad_values() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.csv");
        std::fs::write(
            &p,
            "# schema: x\nvy,steer,plan_dvy,lap\n0.1,0.0,1.0,1\n0.2,0.1,NaN,2\n",
        )
        .unwrap();
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        let e = read_table(&p, &s(&["vy", "yaw_rate"]), &[]).unwrap_err();
        assert!(
            e.to_string().contains("no column `yaw_rate`") && e.to_string().contains("--features"),
            "{e}"
        );
        let e = read_table(&p, &s(&["vy"]), &s(&["plan_dvy"])).unwrap_err();
        assert!(
            e.to_string().contains("`plan_dvy`, row 1") && e.to_string().contains("not finite"),
            "{e}"
        );
        // Columns a model needs: the message names the model's columns, not a flag.
        let names = crate::gp::GpNames::new(&["vy", "yaw_rate"], &["plan_dvy"]);
        let e = read_table_for_model(&p, &names, false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no column `yaw_rate`")
                && e.contains("fitted on the features vy, yaw_rate")
                && !e.contains("--features"),
            "{e}"
        );
        let t = read_table(&p, &s(&["vy", "steer"]), &[]).unwrap();
        assert_eq!(t.lap, Some(vec![1, 2]));
        assert_eq!(t.select(&[1]).features, vec![vec![0.2], vec![0.1]]);
    }

    #[test]
    fn round_trip_predicts_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.gp");
        let mut model = small_model();
        model
            .metadata
            .insert("holdout_laps".into(), serde_json::json!([7, 8]));
        model
            .save(&path, Header::new("ignored", 0).with_config(model.config()))
            .unwrap();
        let back = GpModel::load(&path, &["vy", "steer"]).unwrap();
        assert_eq!(back.metadata, model.metadata);
        assert_eq!(back.output_names(), vec!["dvy", "dyaw_rate"]);
        for z in [[0.3, 2.0], [1.7, 9.5], [-1.0, 0.0]] {
            assert_eq!(back.predict(&z), model.predict(&z));
        }
        let (_, header) = GpModel::load_with_header(&path).unwrap();
        assert_eq!((header.schema.as_str(), header.version), (SCHEMA, VERSION));
    }

    #[test]
    fn refuses_wrong_features_newer_versions_and_other_schemas() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.gp");
        small_model()
            .save(&path, Header::new(SCHEMA, VERSION))
            .unwrap();
        let e = GpModel::load(&path, &["steer", "vy"]).unwrap_err();
        assert!(matches!(e, GpError::FeatureMismatch { .. }), "{e}");
        assert!(e.to_string().contains("vy,steer"), "{e}");

        let text = std::fs::read_to_string(&path).unwrap();
        let newer = text.replacen("\"version\": 1", "\"version\": 2", 1);
        std::fs::write(&path, newer).unwrap();
        let e = GpModel::load(&path, &["vy", "steer"]).unwrap_err();
        assert!(
            matches!(
                e,
                GpError::Artefact(artefact::ArtefactError::TooNew {
                    found: 2,
                    max: 1,
                    ..
                })
            ),
            "{e}"
        );

        let other = text.replacen(SCHEMA, "pitwall.sysid.params", 1);
        std::fs::write(&path, other).unwrap();
        let e = GpModel::load(&path, &["vy", "steer"]).unwrap_err();
        assert!(
            matches!(
                e,
                GpError::Artefact(artefact::ArtefactError::WrongSchema { .. })
            ),
            "{e}"
        );

        // A truncated weight vector is caught, not used.
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["outputs"][0]["alpha"].as_array_mut().unwrap().pop();
        std::fs::write(&path, v.to_string()).unwrap();
        let e = GpModel::load(&path, &["vy", "steer"]).unwrap_err();
        assert!(matches!(e, GpError::CorruptModel { .. }), "{e}");
    }
}
