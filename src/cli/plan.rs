//! `pitwall plan`: curvature-optimal or time-optimal plan of a track, written as a plan table.

use std::path::PathBuf;

use anyhow::{Context, bail};
use pitwall::artefact::Header;
use pitwall::plan::{
    self, PlanCompensation, PlanConfig, PlanMode, SolveStatus, Start, ZeroCompensation,
};
use pitwall::track::Track;
use pitwall::vehicle::VehicleParams;

/// Plan a lap: the minimum-curvature line with its speed profile, or the minimum-time
/// trajectory of the nominal (optionally GP-compensated) model.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Track CSV (TUM layout `x_m,y_m,w_tr_right_m,w_tr_left_m`); the built-in circuit when
    /// omitted.
    #[arg(long)]
    pub track: Option<PathBuf>,
    /// Vehicle parameter file (TOML); the built-in Audi TT Cup when omitted.
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Which plan: `curvature` (path QP + speed profile) or `time` (minimum lap time).
    #[arg(long, value_enum, default_value = "time")]
    pub mode: PlanMode,
    /// GP model compensating the planning model (`pitwall gp fit --target plan --outputs
    /// dvy,dyaw_rate`: outputs `plan_dvy`, `plan_dyaw_rate`); evaluated once on the start
    /// trajectory and held constant in the solve. Time mode only.
    #[arg(long)]
    pub gp: Option<PathBuf>,
    /// Previous plan to start from (instead of the curvature-optimal line). Time mode only.
    #[arg(long)]
    pub warm: Option<PathBuf>,
    /// Take this many accepted SQP steps, then stop (the paper's single update step is
    /// `--steps 1`); trial steps the trust region rejects do not count. The plan is then
    /// flagged `step_limit` with its constraint violation.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Stage spacing along the track (m).
    #[arg(long, default_value_t = 5.0)]
    pub ds: f64,
    /// Safety margin to the track edge beyond half the chassis width, each side (m).
    #[arg(long, default_value_t = 0.2)]
    pub margin_m: f64,
    /// Radius of the combined-acceleration circle as a fraction of mu g.
    #[arg(long, default_value_t = 1.0)]
    pub friction_circle: f64,
    /// Drop the combined-acceleration circle (the nominal model alone limits the plan).
    #[arg(long, conflicts_with = "friction_circle")]
    pub no_friction_circle: bool,
    /// Curvature mode: re-time the line under the planning model's dynamics (the time-optimal
    /// NLP with the line held to +-1 cm), so that the lap time is one the model can drive;
    /// the quasi-steady profile's lap time is then `start_lap_time_s`.
    #[arg(long)]
    pub drivable: bool,
    /// Most SQP iterations.
    #[arg(long, default_value_t = 150)]
    pub max_iter: usize,
    /// Output plan table (Parquet).
    #[arg(long)]
    pub out: PathBuf,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Loads the GP compensation of the planning model.
fn load_compensation(path: &std::path::Path) -> anyhow::Result<Box<dyn PlanCompensation>> {
    Ok(Box::new(plan::compensation::GpCompensation::load(path)?))
}

/// Runs `pitwall plan`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    let ins: Vec<&std::path::Path> = [&args.track, &args.vehicle, &args.gp, &args.warm]
        .into_iter()
        .flatten()
        .map(|p| p.as_path())
        .collect();
    super::check_outputs(&ins, &[super::Out::Parquet(&args.out)])?;
    if args.mode == PlanMode::Curvature {
        if args.gp.is_some() {
            bail!("--gp compensates the time-optimal planner's model: use it with --mode time");
        }
        if args.warm.is_some() || args.steps.is_some() {
            bail!("--warm and --steps apply to the time-optimal solve: use them with --mode time");
        }
    }
    if args.drivable && args.mode != PlanMode::Curvature {
        bail!("--drivable re-times the curvature-optimal line: use it with --mode curvature");
    }
    if args.steps == Some(0) {
        bail!("--steps 0 would take no step: pass at least 1, or omit it to solve to convergence");
    }
    let track = Track::load_or_default(args.track.as_deref())
        .with_context(|| format!("reading track {}", display(&args.track, "<builtin>")))?;
    let vehicle = VehicleParams::load_or_default(args.vehicle.as_deref())
        .with_context(|| format!("reading vehicle {}", display(&args.vehicle, "<builtin>")))?;
    let mut config = PlanConfig {
        ds_m: args.ds,
        margin_m: args.margin_m,
        friction_circle: (!args.no_friction_circle).then_some(args.friction_circle),
        ..PlanConfig::default()
    };
    config.sqp.max_iterations = args.max_iter;
    config.validate()?;

    let comp: Box<dyn PlanCompensation> = match &args.gp {
        Some(p) => load_compensation(p)?,
        None => Box::new(ZeroCompensation),
    };
    let warm = match &args.warm {
        Some(p) => Some(
            plan::Plan::load(p)
                .with_context(|| format!("reading warm-start plan {}", p.display()))?,
        ),
        None => None,
    };

    let result = match args.mode {
        PlanMode::Curvature if args.drivable => {
            let bar = super::progress_bar(args.max_iter as u64, "sqp");
            let mut observe = |l: &plan::IterationLog| {
                bar.set_position(l.iteration as u64);
                bar.set_message(format!("T {:.3} s viol {:.1e}", l.objective, l.violation));
            };
            let r = plan::plan_curvature_drivable(&track, &vehicle, &config, &mut observe);
            bar.finish_and_clear();
            r?
        }
        PlanMode::Curvature => plan::plan_curvature(&track, &vehicle, &config)?,
        PlanMode::Time => {
            // With --steps the bar counts accepted steps (rejected trials do not count).
            let bar = super::progress_bar(args.steps.unwrap_or(args.max_iter) as u64, "sqp");
            let mut taken = 0u64;
            let start = match &warm {
                Some(p) => Start::Warm(p),
                None => Start::Curvature,
            };
            let mut observe = |l: &plan::IterationLog| {
                taken += u64::from(l.accepted);
                bar.set_position(if args.steps.is_some() {
                    taken
                } else {
                    l.iteration as u64
                });
                bar.set_message(format!("T {:.3} s viol {:.1e}", l.objective, l.violation));
            };
            let r = plan::plan_time(
                &track,
                &vehicle,
                &config,
                start,
                comp.as_ref(),
                args.steps,
                &mut observe,
            );
            bar.finish_and_clear();
            r.map_err(|e| match (&e, &args.warm) {
                (
                    plan::PlanError::WarmTrackMismatch { .. }
                    | plan::PlanError::WarmOtherLayout { .. },
                    Some(p),
                ) => {
                    anyhow::anyhow!("{}: {e}", p.display())
                }
                _ => anyhow::Error::from(e),
            })?
        }
    };

    let mut inputs: Vec<PathBuf> = Vec::new();
    inputs.extend(args.track.clone());
    inputs.extend(args.vehicle.clone());
    inputs.extend(args.gp.clone());
    inputs.extend(args.warm.clone());
    let header = Header::new(plan::io::PLAN_SCHEMA, plan::io::PLAN_VERSION)
        .with_inputs(&inputs)
        .with_config(&serde_json::json!({
            "mode": args.mode,
            "drivable": args.drivable,
            "steps": args.steps,
            "plan": config,
        }));
    plan::io::write(&args.out, &result, &header)
        .with_context(|| format!("writing plan {}", args.out.display()))?;

    let s = &result.summary;
    let feasible = s.max_constraint_violation <= config.sqp.tol_feasibility;
    if args.json {
        super::print_json(&serde_json::json!({
            "mode": s.mode,
            "track": s.track,
            "stages": s.stages,
            "lap_time_s": s.lap_time_s,
            "start_lap_time_s": s.start_lap_time_s,
            "start_violation": s.start_violation,
            "pinned_path_m": s.pinned_path_m,
            "solve_seconds": s.solve_seconds,
            "converged": s.converged,
            "status": s.status,
            "iterations": s.iterations,
            "max_constraint_violation": s.max_constraint_violation,
            "optimality_residual": finite_or_null(s.optimality_residual),
            "feasible": feasible,
            "compensation": s.compensation,
            "out": args.out.display().to_string(),
        }))?;
    } else {
        // A plain curvature plan solves no NLP (status `NotSolved`); what converges or not
        // is its Gauss-Newton sequence of QPs. (A drivable curvature plan is re-timed by the
        // NLP and has an SQP status.)
        let how = match s.status {
            SolveStatus::NotSolved => format!(
                "Gauss-Newton {} after {} QPs",
                if s.converged {
                    "converged"
                } else {
                    "not converged"
                },
                s.iterations
            ),
            status => format!("{status:?} after {} iterations", s.iterations),
        };
        eprintln!(
            "{} plan of {} ({} stages): lap {:.3} s, {how}, violation {:.1e}, {:.1} s -> {}",
            match s.mode {
                PlanMode::Curvature => "curvature-optimal",
                PlanMode::Time => "time-optimal",
            },
            s.track,
            s.stages,
            s.lap_time_s,
            s.max_constraint_violation,
            s.solve_seconds,
            args.out.display()
        );
    }
    Ok(match s.status {
        SolveStatus::Converged | SolveStatus::NotSolved => super::Outcome::Ok,
        SolveStatus::StepLimit => {
            if !feasible {
                eprintln!(
                    "warning: after {} step(s) the plan violates its dynamics by {:.1e} (> {:.0e}): \
                     take more steps before driving it",
                    s.iterations, s.max_constraint_violation, config.sqp.tol_feasibility
                );
            }
            super::Outcome::Ok
        }
        other => {
            eprintln!(
                "error: the time-optimal solve did not converge ({other:?}); the best point found \
                 was written, flagged (violation {:.1e}, KKT residual {:.1e}): raise --max-iter or \
                 start from a better plan with --warm",
                s.max_constraint_violation, s.optimality_residual
            );
            super::Outcome::CheckFailed
        }
    })
}

fn display(p: &Option<PathBuf>, default: &str) -> String {
    p.as_ref()
        .map_or_else(|| default.to_string(), |p| p.display().to_string())
}

fn finite_or_null(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}
