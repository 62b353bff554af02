//! `pitwall experiment`: the paper's iterative Double-GPR comparison, with Table II and
//! Figs. 4-5.

use std::path::PathBuf;

use anyhow::Context;
use serde_json::json;

use pitwall::artefact::Header;
use pitwall::experiment::{
    Event, Experiment, ExperimentConfig, Method, Preset, report, store::Store, summary,
};

/// Run the paper's experiment: iteration 0 on the curvature-optimal plan, then per method
/// and iteration fit GPs on the method's laps, plan one warm-started time-optimal step, drive
/// one lap with the MPC, append the lap. Writes Table II, Fig. 4, Fig. 5 and a verdict.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Track CSV (TUM format) [default: the built-in circuit].
    #[arg(long)]
    pub track: Option<PathBuf>,
    /// Vehicle parameter file (the nominal model) [default: data/vehicles/audi-tt-cup.toml,
    /// built in].
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Effects of the plant: `default` (data/effects/default.toml), `none`, a list or a TOML
    /// file (as `pitwall sim --effects`).
    #[arg(long, default_value = "default", allow_hyphen_values = true)]
    pub effects: String,
    /// Preset of methods, iterations and trials: `paper` (4 methods x 10 iterations x 3
    /// trials) or `quick` (Non-GPR and Double-GPR, 3 iterations, 1 trial). Flags below
    /// override it.
    #[arg(long, value_enum, default_value = "paper")]
    pub preset: Preset,
    /// Methods, comma separated [default: the preset's].
    #[arg(long, value_enum, value_delimiter = ',')]
    pub methods: Option<Vec<Method>>,
    /// GP iterations after the shared iteration 0 [default: the preset's].
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Trials (plant seeds) [default: the preset's].
    #[arg(long)]
    pub trials: Option<usize>,
    /// Base seed of the plant draws and GP subsets.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Friction circle of every plan, as a fraction of the nominal mu g (all methods)
    /// [default: 0.6, the highest grip at which the nominal MPC drives the nominal plan on
    /// the real car; see `experiment::EXPERIMENT_PLAN_GRIP`].
    #[arg(long)]
    pub friction_circle: Option<f64>,
    /// Combined-acceleration bound of the MPC, as a fraction of mu g (all methods)
    /// [default: 0.8].
    #[arg(long)]
    pub mpc_friction_circle: Option<f64>,
    /// Largest subset the GP hyperparameters are tuned on (the paper's 4000).
    #[arg(long, default_value_t = 4000)]
    pub max_hyper: usize,
    /// Worker threads of the GP numerics [default: all cores]; 1 makes the run bitwise
    /// reproducible (parallel float sums differ in the last bits between runs).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output folder.
    #[arg(long, default_value = "reports/paper")]
    pub out: PathBuf,
    /// Continue the experiment in --out from its last finished iteration (with all
    /// iterations finished: only re-render the reports).
    #[arg(long)]
    pub resume: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pitwall experiment`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    let (track, vehicle, effects) = super::load_plant_setup(
        args.track.as_deref(),
        args.vehicle.as_deref(),
        &args.effects,
    )?;
    let (methods, iterations, trials) = args.preset.defaults();
    let mut config = ExperimentConfig {
        methods: args.methods.clone().unwrap_or(methods),
        iterations: args.iterations.unwrap_or(iterations),
        trials: args.trials.unwrap_or(trials),
        seed: args.seed,
        threads: args.threads,
        ..Default::default()
    };
    config.gp.max_hyper = args.max_hyper;
    if let Some(f) = args.friction_circle {
        config.plan.friction_circle = Some(f);
    }
    if let Some(f) = args.mpc_friction_circle {
        config.mpc_friction_circle = Some(f);
    }
    let mut inputs: Vec<PathBuf> = Vec::new();
    inputs.extend(args.track.iter().cloned());
    inputs.extend(args.vehicle.iter().cloned());
    let spec = PathBuf::from(args.effects.trim());
    if spec.is_file() {
        inputs.push(spec);
    }
    let ins: Vec<&std::path::Path> = inputs.iter().map(PathBuf::as_path).collect();
    super::check_outputs(&ins, &[super::Out::Dir(&args.out)])?;
    let exp = Experiment {
        track: &track,
        vehicle: &vehicle,
        effects,
        config: config.clone(),
        store: Store::new(&args.out),
        inputs: inputs.clone(),
    };

    const TICKS: u64 = 1000;
    let pb = super::progress_bar(0, "experiment");
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "{msg:58} [{bar:28}] {percent:>3}% elapsed {elapsed} eta {eta}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let mut finished: u64 = 0;
    let mut last_lap = String::from("-");
    let mut current = String::new();
    let outcome = exp.run(args.resume, &mut |e| match e {
        Event::Start { units, done } => {
            pb.set_length(units as u64 * TICKS);
            pb.set_position(done as u64 * TICKS);
            pb.reset_eta();
        }
        Event::Precompute(what) => pb.set_message(what.to_string()),
        Event::Unit {
            trial,
            method,
            iteration,
            stage,
        } => {
            current = format!(
                "trial {trial} {} it {iteration}",
                method.map_or("shared", |m| m.slug())
            );
            pb.set_message(format!("{current}: {stage:7} | last lap {last_lap}"));
        }
        Event::Drive { done_m, total_m } => {
            let f = (done_m / total_m.max(1.0)).clamp(0.0, 1.0);
            pb.set_position(finished * TICKS + (f * TICKS as f64) as u64);
        }
        Event::Done(m) => {
            finished += 1;
            last_lap = match m.closed_loop_lap_time_s {
                Some(t) => format!("{t:.2} s (plan {:.2} s)", m.planned_lap_time_s),
                None => "failed".into(),
            };
            pb.set_position(finished * TICKS);
        }
    })?;
    pb.finish_and_clear();

    let sum = summary::summarise(&outcome.metrics, &config.methods, config.iterations);
    let setup = format!(
        "Setup: track `{}` ({:.0} m), vehicle `{}`, plant effects `{}`; methods {}; {} iterations \
         after the shared iteration 0; {} trial(s); seed {}; GP features {} (the paper's), \
         hyperparameters on <= {} points. Command: `pitwall {}`.",
        track.name(),
        track.length_m(),
        args.vehicle
            .as_ref()
            .map_or("built-in audi-tt-cup".into(), |p| p.display().to_string()),
        args.effects,
        config
            .methods
            .iter()
            .map(|m| m.paper_name())
            .collect::<Vec<_>>()
            .join(", "),
        config.iterations,
        config.trials,
        config.seed,
        config.features.join(", "),
        config.gp.max_hyper,
        std::env::args().skip(1).collect::<Vec<_>>().join(" "),
    );
    let header = Header::new("pitwall.experiment.report", 1)
        .with_inputs(&inputs)
        .with_config(&json!({ "experiment": config, "effects_spec": args.effects }));
    let files = report::write_reports(&args.out, &sum, &outcome.seconds, &header, &setup)
        .context("writing the reports")?;

    let s = &outcome.seconds;
    if args.json {
        super::print_json(&json!({
            "out": args.out.display().to_string(),
            "iterations_run": outcome.ran,
            "iterations_resumed": outcome.resumed,
            "table2": sum.table,
            "winners": sum.winners,
            "findings": sum.findings,
            "seconds": s,
            "files": files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        }))?;
    } else {
        eprint!("{}", report::table2_markdown(&sum.table, true));
        for f in &sum.findings {
            let tag = match f.held {
                Some(true) => "held",
                Some(false) => "did NOT hold",
                None => "not tested",
            };
            eprintln!("- {tag}: {} ({})", f.claim, f.evidence);
        }
        eprintln!(
            "time per stage (s): precompute {:.1}, plan {:.1}, drive {:.1}, GP fit {:.1} \
             (hyperparameters {:.1}, posteriors {:.1}), ingest+residuals {:.1}; total {:.1} \
             ({} iterations run, {} resumed)",
            s.precompute_s,
            s.plan_s,
            s.drive_s,
            s.gp_fit_s,
            s.gp_hyper_s,
            s.gp_posterior_s,
            s.data_s,
            s.total_s,
            outcome.ran,
            outcome.resumed
        );
        eprintln!(
            "wrote {} files under {} (table2.md, verdict.md, fig4_*, fig5_*)",
            files.len(),
            args.out.display()
        );
    }
    Ok(super::Outcome::Ok)
}
