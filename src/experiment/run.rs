//! Running the experiment: the shared plans, then per trial iteration 0 and, per iteration,
//! every method's fit -> plan -> drive -> ingest step (see the module docs of
//! [`super`]).
//!
//! Each step reads what it needs from the output folder (the previous plan, the previous
//! GP, the lap tables of its data) rather than from memory, so a resumed run does exactly
//! what an uninterrupted one does.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use super::data::{self, Dataset, LapRows};
use super::store::{
    self, GpFitInfo, IterationMetrics, Manifest, ModelError, OutputError, Seconds, Stat, Store,
    Tracking,
};
use super::{ExperimentConfig, ExperimentError, GpKind, Method};
use crate::artefact::Header;
use crate::gp::{GpModel, GpNames};
use crate::log::{self, table};
use crate::mpc::{self as mpcapi, DriveConfig, MpcConfig};
use crate::plan::compensation::GpCompensation;
use crate::plan::{self, Plan, PlanCompensation, Start, ZeroCompensation};
use crate::sim::{EffectsConfig, PlantConfig, RunConfig};
use crate::track::Track;
use crate::vehicle::VehicleParams;

/// What the run reports while it works (for a progress bar).
#[derive(Debug)]
pub enum Event<'a> {
    /// Work starts: `units` iterations in total (trials x (1 + iterations x methods)), of
    /// which `done` are already finished (resume).
    Start {
        /// All iterations.
        units: usize,
        /// Finished ones found in the folder.
        done: usize,
    },
    /// A precomputation (`curvature plan`, `nominal time-optimal plan`).
    Precompute(&'static str),
    /// An iteration starts.
    Unit {
        /// Trial.
        trial: usize,
        /// Method (`None`: iteration 0).
        method: Option<Method>,
        /// Iteration.
        iteration: usize,
        /// Stage now running (`gp fit`, `plan`, `drive`, `ingest`).
        stage: &'static str,
    },
    /// Driving: progress along the lap (m) and the lap length (m).
    Drive {
        /// Distance covered (m).
        done_m: f64,
        /// Distance of the run (m).
        total_m: f64,
    },
    /// An iteration finished (or was found finished).
    Done(&'a IterationMetrics),
}

/// The progress callback (`Send`: the run may move to a thread pool of its own).
pub type Observer<'o> = dyn FnMut(Event<'_>) + Send + 'o;

/// Wall time per stage summed over the iterations run now (not those found finished).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageSeconds {
    /// Curvature and nominal time-optimal plans.
    pub precompute_s: f64,
    /// Single-step plans.
    pub plan_s: f64,
    /// Driving (MPC + plant).
    pub drive_s: f64,
    /// GP fits.
    pub gp_fit_s: f64,
    /// Of which hyperparameter searches.
    pub gp_hyper_s: f64,
    /// Of which posteriors on all points.
    pub gp_posterior_s: f64,
    /// Ingest and residuals.
    pub data_s: f64,
    /// Whole run.
    pub total_s: f64,
}

/// The metrics of every iteration of the configured methods, trials and iterations.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Iteration 0 of each trial, then each method's iterations (trial-major).
    pub metrics: Vec<IterationMetrics>,
    /// Iterations run now.
    pub ran: usize,
    /// Iterations found finished (resume).
    pub resumed: usize,
    /// Wall time per stage of this run.
    pub seconds: StageSeconds,
}

/// An experiment: inputs, settings and the output folder.
pub struct Experiment<'a> {
    /// The track.
    pub track: &'a Track,
    /// The nominal model's vehicle file.
    pub vehicle: &'a VehicleParams,
    /// The plant's effects.
    pub effects: EffectsConfig,
    /// Settings.
    pub config: ExperimentConfig,
    /// Output folder.
    pub store: Store,
    /// Input files (for headers).
    pub inputs: Vec<PathBuf>,
}

/// splitmix64: decorrelated seeds from (base, trial, iteration, stream).
pub fn derive_seed(base: u64, parts: &[u64]) -> u64 {
    let mut z = base;
    for &p in parts {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15).wrapping_add(p);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// Indices of the two outputs of `kind` in the model.
fn output_index(model: &GpModel, kind: GpKind) -> [usize; 2] {
    let names = model.output_names();
    kind.outputs().map(|o| {
        names
            .iter()
            .position(|n| n == o)
            .unwrap_or_else(|| panic!("GP without output `{o}` (built by this module)"))
    })
}

fn stat(m: &mpcapi::MeanStd) -> Stat {
    Stat {
        mean: m.mean,
        std: m.std,
    }
}

/// What a drive + ingest produced.
struct Lap {
    completed: bool,
    stop: String,
    lap_time_s: Option<f64>,
    tracking: Option<Tracking>,
    mpc: serde_json::Value,
    laps_file: Option<String>,
    rows: LapRows,
    warnings: Vec<String>,
    drive_s: f64,
    data_s: f64,
}

impl Experiment<'_> {
    fn cfg_json(&self) -> serde_json::Value {
        serde_json::to_value(&self.config).unwrap_or(serde_json::Value::Null)
    }

    fn manifest(&self) -> Manifest {
        Manifest {
            track: self.track.name().to_string(),
            track_length_m: self.track.length_m(),
            vehicle: serde_json::to_value(self.vehicle).unwrap_or(serde_json::Value::Null),
            effects: self.effects.to_json(),
            settings: self.config.fingerprint(),
            methods: self.config.methods.clone(),
            iterations: self.config.iterations,
            trials: self.config.trials,
        }
    }

    /// Checks the folder (a new one, or with `resume` one of the same experiment) and
    /// writes the manifest.
    fn prepare_folder(&self, resume: bool) -> Result<(), ExperimentError> {
        let path = self.store.manifest();
        let want = self.manifest();
        if path.exists() {
            if !resume {
                return Err(ExperimentError::OutputFolder {
                    path,
                    message: "the folder already holds an experiment: pass --resume to continue \
                              it, or choose another --out"
                        .into(),
                });
            }
            let have = store::read_manifest(&path)?;
            for (what, a, b) in [
                (
                    "track",
                    serde_json::json!([have.track, have.track_length_m]),
                    serde_json::json!([want.track, want.track_length_m]),
                ),
                ("vehicle", have.vehicle.clone(), want.vehicle.clone()),
                ("effects", have.effects.clone(), want.effects.clone()),
                (
                    "settings",
                    ExperimentConfig::fingerprint_with_defaults(&have.settings),
                    want.settings.clone(),
                ),
            ] {
                if a != b {
                    let (key, va, vb) = first_difference(&a, &b, what);
                    return Err(ExperimentError::OutputFolder {
                        path,
                        message: format!(
                            "--resume: the folder's experiment has another {what}: `{key}` is \
                             {va} there and {vb} now; resume with the same inputs and settings, \
                             or choose another --out"
                        ),
                    });
                }
            }
        }
        if resume && !path.exists() {
            return Err(ExperimentError::OutputFolder {
                path,
                message: "--resume: the folder holds no experiment to continue (its manifest is \
                          missing): run without --resume to start one, or pass the folder of \
                          the run to continue"
                    .into(),
            });
        }
        store::write_manifest(&path, &want, &self.inputs)
    }

    /// Writes a plan and reads it back, so that this run continues from exactly what a
    /// resumed run would read.
    fn write_plan(&self, path: &Path, plan: &Plan, what: &str) -> Result<Plan, ExperimentError> {
        let mut p = plan.clone();
        // plan::io stores the summary as JSON, where NaN ("not evaluated", e.g. the KKT
        // residual of a curvature plan) becomes null and cannot be read back; f64::MAX keeps
        // "no finite value" and reads back.
        for v in [
            &mut p.summary.optimality_residual,
            &mut p.summary.max_constraint_violation,
        ] {
            if !v.is_finite() {
                *v = f64::MAX;
            }
        }
        plan::io::write(path, &p, &self.plan_header(what))?;
        Ok(Plan::load(path)?)
    }

    fn plan_header(&self, what: &str) -> Header {
        Header::new(plan::io::PLAN_SCHEMA, plan::io::PLAN_VERSION)
            .with_inputs(&self.inputs)
            .with_config(&serde_json::json!({ "experiment": what, "plan": self.config.plan }))
    }

    /// The curvature-optimal and nominal time-optimal plans (read when present on resume).
    fn shared_plans(
        &self,
        resume: bool,
        observer: &mut Observer<'_>,
    ) -> Result<f64, ExperimentError> {
        let t0 = Instant::now();
        let cp = self.store.curvature_plan();
        if !(resume && cp.exists()) {
            observer(Event::Precompute("curvature plan"));
            let p = plan::plan_curvature(self.track, self.vehicle, &self.config.plan)?;
            self.write_plan(&cp, &p, "curvature plan (iteration 0)")?;
        }
        let np = self.store.nominal_plan();
        if !(resume && np.exists()) {
            observer(Event::Precompute("nominal time-optimal plan"));
            let start = Plan::load(&cp)?;
            let p = plan::plan_time(
                self.track,
                self.vehicle,
                &self.config.plan,
                Start::Warm(&start),
                &ZeroCompensation,
                None,
                &mut |_| {},
            )?;
            self.write_plan(&np, &p, "nominal time-optimal plan")?;
        }
        Ok(t0.elapsed().as_secs_f64())
    }

    /// Runs (or resumes) the experiment (in a pool of `config.threads` threads when set).
    pub fn run(
        &self,
        resume: bool,
        observer: &mut Observer<'_>,
    ) -> Result<RunOutcome, ExperimentError> {
        self.config.validate()?;
        match self.config.threads {
            None => self.run_here(resume, observer),
            Some(n) => rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|e| ExperimentError::BadConfig {
                    field: "threads",
                    value: n.to_string(),
                    need: format!("a thread count the system allows ({e})"),
                })?
                .install(|| self.run_here(resume, observer)),
        }
    }

    fn run_here(
        &self,
        resume: bool,
        observer: &mut Observer<'_>,
    ) -> Result<RunOutcome, ExperimentError> {
        let t0 = Instant::now();
        self.prepare_folder(resume)?;
        let mut secs = StageSeconds {
            precompute_s: self.shared_plans(resume, observer)?,
            ..Default::default()
        };
        let c = &self.config;
        let units = c.trials * (1 + c.iterations * c.methods.len());
        let mut done = 0;
        for t in 0..c.trials {
            if self.store.metrics(t, Method::NonGpr, 0).exists() {
                done += 1;
            }
            for i in 1..=c.iterations {
                for &m in &c.methods {
                    if self.store.metrics(t, m, i).exists() {
                        done += 1;
                    }
                }
            }
        }
        if !resume {
            done = 0;
        }
        observer(Event::Start { units, done });
        let mut out = Vec::with_capacity(units);
        let (mut ran, mut resumed) = (0, 0);
        for t in 0..c.trials {
            let mut todo: Vec<(Option<Method>, usize)> = vec![(None, 0)];
            for i in 1..=c.iterations {
                todo.extend(c.methods.iter().map(|&m| (Some(m), i)));
            }
            for (method, i) in todo {
                let path = self.store.metrics(t, method.unwrap_or(Method::NonGpr), i);
                let m = if resume && path.exists() {
                    resumed += 1;
                    store::read_metrics(&path)?
                } else {
                    let m = match method {
                        None => self.iteration_zero(t, observer)?,
                        Some(me) => self.iteration(t, me, i, observer)?,
                    };
                    ran += 1;
                    secs.plan_s += m.seconds.plan_s;
                    secs.drive_s += m.seconds.drive_s;
                    secs.gp_fit_s += m.seconds.gp_fit_s;
                    for g in [&m.gp_plan, &m.gp_mpc].into_iter().flatten() {
                        secs.gp_hyper_s += g.hyper_seconds;
                        secs.gp_posterior_s += g.posterior_seconds;
                    }
                    secs.data_s += m.seconds.data_s;
                    m
                };
                observer(Event::Done(&m));
                out.push(m);
            }
        }
        secs.total_s = t0.elapsed().as_secs_f64();
        Ok(RunOutcome {
            metrics: out,
            ran,
            resumed,
            seconds: secs,
        })
    }

    fn plant_seed(&self, trial: usize, iteration: usize) -> u64 {
        derive_seed(self.config.seed, &[1, trial as u64, iteration as u64])
    }

    fn stage_err(
        &self,
        trial: usize,
        method: Option<Method>,
        iteration: usize,
        stage: &'static str,
        e: impl std::fmt::Display,
    ) -> ExperimentError {
        ExperimentError::Stage {
            trial,
            method: method.map_or("iteration 0", |m| m.paper_name()).to_string(),
            iteration,
            stage,
            message: e.to_string(),
        }
    }

    /// Drives one lap of `plan` and ingests it into `laps_path`.
    #[allow(clippy::too_many_arguments)]
    fn drive_and_ingest(
        &self,
        trial: usize,
        method: Option<Method>,
        iteration: usize,
        plan: &Plan,
        gp: Option<GpModel>,
        laps_path: &Path,
        observer: &mut Observer<'_>,
    ) -> Result<Lap, ExperimentError> {
        let seed = self.plant_seed(trial, iteration);
        let cfg = DriveConfig {
            laps: 1,
            seed,
            effects: self.effects.clone(),
            mpc: {
                let mut m = MpcConfig::default();
                m.qp.time_limit_s = self.config.mpc_qp_budget_s.unwrap_or(f64::INFINITY);
                m.friction_circle = self.config.mpc_friction_circle;
                m
            },
            // Truth recorded: the tracking errors are of the true state; the GP data are
            // the measurements (the truth channel is dropped before ingest).
            run: RunConfig {
                laps: 1,
                record_truth: true,
                ..Default::default()
            },
            plant: PlantConfig {
                rate_hz: self.config.plant_rate_hz,
                seed,
            },
        };
        observer(Event::Unit {
            trial,
            method,
            iteration,
            stage: "drive",
        });
        let td = Instant::now();
        let outcome = mpcapi::drive(self.track, self.vehicle, plan, gp, &cfg, &mut |d, t| {
            observer(Event::Drive {
                done_m: d,
                total_m: t,
            })
        });
        let drive_s = td.elapsed().as_secs_f64();
        let mut outcome = match outcome {
            Ok(o) => o,
            // The controller could not be built or failed outright: no lap, no data.
            Err(e) => {
                return Ok(Lap {
                    completed: false,
                    stop: format!("MPC failed: {e}"),
                    lap_time_s: None,
                    tracking: None,
                    mpc: serde_json::Value::Null,
                    laps_file: None,
                    rows: LapRows::default(),
                    warnings: vec![format!("MPC failed: {e}")],
                    drive_s,
                    data_s: 0.0,
                });
            }
        };
        observer(Event::Unit {
            trial,
            method,
            iteration,
            stage: "ingest",
        });
        let ti = Instant::now();
        let rel = self.store.relative(laps_path);
        let mut warnings = Vec::new();
        outcome.run.recording.truth.clear();
        let raw = crate::sim::io::to_raw_log(&outcome.run.recording);
        let (laps_file, rows) = if raw.state.len() < 2 || raw.control.is_empty() {
            warnings.push("the run recorded nothing to ingest".to_string());
            (None, LapRows::default())
        } else {
            match log::process::process_log(Path::new(&rel), raw, self.track, &self.config.process)
            {
                Ok(done) => {
                    warnings.extend(done.warnings);
                    let header = Header::new(table::LAPS_SCHEMA, table::TABLE_VERSION)
                        .with_inputs(&self.inputs)
                        .with_config(&serde_json::json!({
                            "process": self.config.process,
                            "plant_seed": seed,
                            "experiment": rel,
                        }));
                    done.table.write_parquet(laps_path, &header)?;
                    let rows = data::read_lap_rows(
                        laps_path,
                        self.vehicle,
                        &self.config.features,
                        &self.config.residual,
                    )
                    .map_err(|e| self.stage_err(trial, method, iteration, "residuals", e))?;
                    (Some(rel.clone()), rows)
                }
                // Too short a run to resample: the lap counts as failed and adds no data.
                Err(e) => {
                    warnings.push(format!("ingest: {e}"));
                    (None, LapRows::default())
                }
            }
        };
        let completed = !outcome.lap_times_s.is_empty();
        Ok(Lap {
            completed,
            stop: outcome.run.stop.message(),
            lap_time_s: outcome.lap_times_s.first().copied(),
            tracking: Some(Tracking {
                e_y_m: stat(&outcome.tracking.e_y_m),
                e_vx_m_s: stat(&outcome.tracking.e_vx_mps),
                e_psi_rad: stat(&outcome.tracking.e_psi_rad),
            }),
            mpc: serde_json::json!({
                "qp": outcome.qp,
                "control_step_ms": outcome.control_step_ms,
            }),
            laps_file,
            rows,
            warnings,
            drive_s,
            data_s: ti.elapsed().as_secs_f64(),
        })
    }

    fn iteration_zero(
        &self,
        trial: usize,
        observer: &mut Observer<'_>,
    ) -> Result<IterationMetrics, ExperimentError> {
        let plan = Plan::load(&self.store.curvature_plan())?;
        let laps_path = self.store.laps(trial, Method::NonGpr, 0);
        let lap = self.drive_and_ingest(trial, None, 0, &plan, None, &laps_path, observer)?;
        let m = IterationMetrics {
            trial,
            method: None,
            iteration: 0,
            plant_seed: self.plant_seed(trial, 0),
            plan_file: self.store.relative(&self.store.curvature_plan()),
            planned_lap_time_s: plan.lap_time_s(),
            plan_status: "curvature".into(),
            completed: lap.completed,
            stop: lap.stop,
            closed_loop_lap_time_s: lap.lap_time_s,
            lap_time_difference_s: lap.lap_time_s.map(|t| t - plan.lap_time_s()),
            tracking: lap.tracking,
            mpc: lap.mpc,
            laps_file: lap.laps_file,
            lap_rows: lap.rows.len(),
            gp_plan: None,
            gp_mpc: None,
            plan_model_error: model_error(&lap.rows, GpKind::Plan, None),
            mpc_model_error: model_error(&lap.rows, GpKind::Mpc, None),
            seconds: Seconds {
                plan_s: 0.0,
                drive_s: lap.drive_s,
                gp_fit_s: 0.0,
                data_s: lap.data_s,
            },
            warnings: lap.warnings,
        };
        store::write_metrics(
            &self.store.metrics(trial, Method::NonGpr, 0),
            &m,
            &self.cfg_json(),
        )?;
        Ok(m)
    }

    /// The data set of `method` for its iteration `iteration`: laps of iterations
    /// `0..iteration` (iteration 0 shared, the rest its own), read from the folder.
    pub fn dataset(
        &self,
        trial: usize,
        method: Method,
        iteration: usize,
    ) -> Result<Dataset, ExperimentError> {
        let mut d = Dataset::default();
        for j in 0..iteration {
            let mpath = self.store.metrics(trial, method, j);
            let m = store::read_metrics(&mpath).map_err(|e| ExperimentError::Corrupt {
                path: mpath.clone(),
                message: format!("iteration {j} must be finished before {iteration}: {e}"),
            })?;
            let Some(rel) = m.laps_file else { continue };
            let rows = data::read_lap_rows(
                &self.store.root.join(&rel),
                self.vehicle,
                &self.config.features,
                &self.config.residual,
            )?;
            d.push(j, &rel, &rows);
        }
        Ok(d)
    }

    /// The GP settings of a fit. The seed depends on the trial and the GP kind, not on the
    /// iteration: a method's data set only grows by appended laps, so with the same seed each
    /// refit's hyperparameter subset keeps most of the previous one's points (see the GP's
    /// seeded order) and the warm start is close to the new optimum.
    fn gp_config(&self, trial: usize, kind: GpKind) -> crate::gp::GpConfig {
        let mut g = self.config.gp.clone();
        g.seed = derive_seed(self.config.seed, &[2, trial as u64, kind as u64]);
        g
    }

    /// Fits (or for iteration 1 reuses the shared fit of) the GP of `kind`.
    fn fit_gp(
        &self,
        trial: usize,
        method: Method,
        iteration: usize,
        kind: GpKind,
        data: &Dataset,
    ) -> Result<(GpModel, GpFitInfo), ExperimentError> {
        let t0 = Instant::now();
        let cfg = self.gp_config(trial, kind);
        let y = data.rows.targets(kind).to_vec();
        let x = &data.rows.features;
        let err =
            |e: crate::gp::GpError| self.stage_err(trial, Some(method), iteration, "gp fit", e);
        let header = || {
            Header::new(crate::gp::io::SCHEMA, crate::gp::io::VERSION).with_config(
                &serde_json::json!({
                    "experiment": format!("trial {trial}, {}, iteration {iteration}", method.slug()),
                    "data": data.sources,
                    "gp": cfg,
                }),
            )
        };
        let (model, path, warm, shared, rep) = if iteration == 1 {
            let path = self.store.shared_gp(trial, kind);
            if path.exists() {
                let (m, _) = GpModel::load_with_header(&path)?;
                (m, path, false, true, None)
            } else {
                let feats: Vec<&str> = self.config.features.iter().map(String::as_str).collect();
                let names = GpNames::new(&feats, &kind.outputs());
                let (m, rep) = GpModel::fit(x, &y, &names, &cfg).map_err(err)?;
                m.save(&path, header())?;
                (m, path, false, true, Some(rep))
            }
        } else {
            let prev = self.previous_gp(trial, method, iteration, kind)?;
            let (m, rep) = prev.fit_warm(x, &y, &cfg).map_err(err)?;
            let path = self.store.gp(trial, method, iteration, kind);
            m.save(&path, header())?;
            (m, path, true, false, Some(rep))
        };
        let n_hyper = rep
            .as_ref()
            .map_or(model.n_train().min(cfg.max_hyper), |r| r.n_hyper);
        let hyper = (0..model.n_outputs())
            .map(|o| model.hyperparameters(o))
            .collect();
        let info = GpFitInfo {
            file: self.store.relative(&path),
            data_iterations: data.iterations.clone(),
            data_sources: data.sources.clone(),
            data_rows_per_lap: data.rows_per_lap.clone(),
            n_train: model.n_train(),
            n_hyper,
            warm_started: warm,
            shared,
            hyperparameters: hyper,
            fit_seconds: t0.elapsed().as_secs_f64(),
            hyper_seconds: rep.as_ref().map_or(0.0, |r| r.hyper_seconds),
            posterior_seconds: rep.as_ref().map_or(0.0, |r| r.posterior_seconds),
            hyper_evaluations: rep.as_ref().map_or(0, |r| {
                r.outputs
                    .iter()
                    .filter_map(|o| o.hyper.as_ref())
                    .map(|h| h.evaluations)
                    .sum()
            }),
            searches: rep.as_ref().map_or(Vec::new(), |r| {
                r.outputs.iter().filter_map(|o| o.hyper.clone()).collect()
            }),
            posteriors: rep.as_ref().map_or(Vec::new(), |r| {
                r.outputs.iter().map(|o| o.posterior.clone()).collect()
            }),
        };
        Ok((model, info))
    }

    /// The GP the method used in the previous iteration (its metrics name the file).
    fn previous_gp(
        &self,
        trial: usize,
        method: Method,
        iteration: usize,
        kind: GpKind,
    ) -> Result<GpModel, ExperimentError> {
        let mpath = self.store.metrics(trial, method, iteration - 1);
        let m = store::read_metrics(&mpath)?;
        let info = match kind {
            GpKind::Plan => m.gp_plan,
            GpKind::Mpc => m.gp_mpc,
        };
        let info = info.ok_or_else(|| ExperimentError::Corrupt {
            path: mpath.clone(),
            message: format!(
                "no {} GP recorded for iteration {}; delete the method's folder to redo it",
                kind.name(),
                iteration - 1
            ),
        })?;
        Ok(GpModel::load_with_header(&self.store.root.join(&info.file))?.0)
    }

    fn iteration(
        &self,
        trial: usize,
        method: Method,
        iteration: usize,
        observer: &mut Observer<'_>,
    ) -> Result<IterationMetrics, ExperimentError> {
        let mut seconds = Seconds::default();
        observer(Event::Unit {
            trial,
            method: Some(method),
            iteration,
            stage: "gp fit",
        });
        let t0 = Instant::now();
        let data = self.dataset(trial, method, iteration)?;
        seconds.data_s += t0.elapsed().as_secs_f64();
        let tg = Instant::now();
        let gp_plan = if method.plan_gp() {
            Some(self.fit_gp(trial, method, iteration, GpKind::Plan, &data)?)
        } else {
            None
        };
        let gp_mpc = if method.mpc_gp() {
            Some(self.fit_gp(trial, method, iteration, GpKind::Mpc, &data)?)
        } else {
            None
        };
        seconds.gp_fit_s = tg.elapsed().as_secs_f64();

        observer(Event::Unit {
            trial,
            method: Some(method),
            iteration,
            stage: "plan",
        });
        let tp = Instant::now();
        let prev_path = if iteration == 1 {
            self.store.nominal_plan()
        } else {
            self.store.plan(trial, method, iteration - 1)
        };
        let prev = Plan::load(&prev_path)?;
        let comp: Box<dyn PlanCompensation> = match &gp_plan {
            Some((model, info)) => Box::new(
                GpCompensation::new(model.clone(), info.file.clone())
                    .map_err(|e| self.stage_err(trial, Some(method), iteration, "plan", e))?,
            ),
            None => Box::new(ZeroCompensation),
        };
        let step = plan::plan_time(
            self.track,
            self.vehicle,
            &self.config.plan,
            Start::Warm(&prev),
            comp.as_ref(),
            Some(1),
            &mut |_| {},
        )
        .map_err(|e| self.stage_err(trial, Some(method), iteration, "plan", e))?;
        let plan_path = self.store.plan(trial, method, iteration);
        let plan = self.write_plan(
            &plan_path,
            &step,
            &format!(
                "trial {trial}, {}, iteration {iteration}: one step from {}",
                method.slug(),
                self.store.relative(&prev_path)
            ),
        )?;
        seconds.plan_s = tp.elapsed().as_secs_f64();

        let laps_path = self.store.laps(trial, method, iteration);
        let lap = self.drive_and_ingest(
            trial,
            Some(method),
            iteration,
            &plan,
            gp_mpc.as_ref().map(|(m, _)| m.clone()),
            &laps_path,
            observer,
        )?;
        seconds.drive_s = lap.drive_s;
        seconds.data_s += lap.data_s;
        let m = IterationMetrics {
            trial,
            method: Some(method),
            iteration,
            plant_seed: self.plant_seed(trial, iteration),
            plan_file: self.store.relative(&plan_path),
            planned_lap_time_s: plan.lap_time_s(),
            plan_status: serde_json::to_value(plan.summary.status)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default(),
            completed: lap.completed,
            stop: lap.stop,
            closed_loop_lap_time_s: lap.lap_time_s,
            lap_time_difference_s: lap.lap_time_s.map(|t| t - plan.lap_time_s()),
            tracking: lap.tracking,
            mpc: lap.mpc,
            laps_file: lap.laps_file,
            lap_rows: lap.rows.len(),
            plan_model_error: model_error(
                &lap.rows,
                GpKind::Plan,
                gp_plan.as_ref().map(|(m, _)| m),
            ),
            mpc_model_error: model_error(&lap.rows, GpKind::Mpc, gp_mpc.as_ref().map(|(m, _)| m)),
            gp_plan: gp_plan.map(|(_, i)| i),
            gp_mpc: gp_mpc.map(|(_, i)| i),
            seconds,
            warnings: lap.warnings,
        };
        store::write_metrics(
            &self.store.metrics(trial, method, iteration),
            &m,
            &self.cfg_json(),
        )?;
        Ok(m)
    }
}

/// Mean absolute error of the nominal model and, with `gp`, of the compensated model on
/// `rows` (`None` without rows).
fn model_error(rows: &LapRows, kind: GpKind, gp: Option<&GpModel>) -> Option<ModelError> {
    if rows.is_empty() {
        return None;
    }
    let y = rows.targets(kind);
    let with = gp.map(|g| {
        let idx = output_index(g, kind);
        let k = g.n_outputs();
        let mut mu = vec![0.0; rows.len() * k];
        g.predict_mean_into(&rows.feature_rows(), &mut mu);
        let err = |o: usize| {
            let r: Vec<f64> = (0..rows.len())
                .map(|i| y[o][i] - mu[i * k + idx[o]])
                .collect();
            data::mean_abs(&r)
        };
        [err(0), err(1)]
    });
    let out = |o: usize| OutputError {
        nominal: data::mean_abs(&y[o]),
        with_gp: with.map(|w| w[o]),
    };
    Some(ModelError {
        dvy: out(0),
        dyaw_rate: out(1),
    })
}

/// The first place (a dotted key path under `root`) where two JSON values differ, with the
/// two values there (`absent` where one side lacks the key).
fn first_difference(
    a: &serde_json::Value,
    b: &serde_json::Value,
    root: &str,
) -> (String, String, String) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let key = format!("{root}.{k}");
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) if p == q => {}
                    (Some(p), Some(q)) => return first_difference(p, q, &key),
                    (p, q) => {
                        let show = |v: Option<&Value>| v.map_or("absent".into(), |v| v.to_string());
                        return (key, show(p), show(q));
                    }
                }
            }
            (root.to_string(), a.to_string(), b.to_string())
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                if p != q {
                    return first_difference(p, q, &format!("{root}[{i}]"));
                }
            }
            (root.to_string(), a.to_string(), b.to_string())
        }
        _ => (root.to_string(), a.to_string(), b.to_string()),
    }
}
