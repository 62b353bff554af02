//! `pitwall features`: residual table -> feature scores, collinearity, selection, report.

use std::path::PathBuf;

use anyhow::Context;
use serde_json::json;

use pitwall::artefact::Header;
use pitwall::features::{self, FeatureConfig, report, tables};
use pitwall::report::plot::{self, Figure, Series};
use pitwall::residual::io as rio;

/// Which residuals to analyse.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    /// Planning residuals (`plan_*`).
    Plan,
    /// MPC residuals (`mpc_*`).
    Mpc,
}

/// Score candidate GP features against the residuals (Pearson, Spearman, distance
/// correlation with lap-block bootstrap intervals), report their collinearity and select
/// features by held-out fit gain.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Residual table (Parquet, from `pitwall residuals`).
    pub residuals: PathBuf,
    /// Output directory of the report (Markdown, CSV, figures).
    #[arg(long, default_value = "reports/features")]
    pub out: PathBuf,
    /// Residual family.
    #[arg(long, value_enum, default_value_t = Target::Plan)]
    pub target: Target,
    /// Candidate features (comma separated residual-table columns) [default: the paper's
    /// vx, vy, yaw_rate, steer, pedal (or accel_cmd), steer_rate, pedal_rate (or
    /// accel_cmd_rate)].
    #[arg(long, value_delimiter = ',')]
    pub candidates: Option<Vec<String>>,
    /// Residuals the joint selection explains.
    #[arg(long, value_delimiter = ',', default_value = "dvy,dyaw_rate")]
    pub outputs: Vec<String>,
    /// Bootstrap replicates.
    #[arg(long, default_value_t = 200)]
    pub bootstrap: usize,
    /// Smallest held-out R^2 gain that adds a feature.
    #[arg(long, default_value_t = 0.01)]
    pub min_gain: f64,
    /// Largest number of selected features.
    #[arg(long, default_value_t = 5)]
    pub max_features: usize,
    /// Seed of resampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pitwall features`.
pub fn run(args: Args) -> anyhow::Result<super::Outcome> {
    super::check_outputs(&[&args.residuals], &[super::Out::Dir(&args.out)])?;
    let target = match args.target {
        Target::Plan => "plan",
        Target::Mpc => "mpc",
    };
    for o in &args.outputs {
        if !pitwall::residual::RESIDUAL_NAMES.contains(&o.as_str()) {
            anyhow::bail!(
                "--outputs: `{o}` is not a residual; use {}",
                pitwall::residual::RESIDUAL_NAMES.join(", ")
            );
        }
    }
    let config = FeatureConfig {
        bootstrap: args.bootstrap,
        min_gain: args.min_gain,
        max_features: args.max_features,
        selection_targets: args.outputs.clone(),
        seed: args.seed,
        ..Default::default()
    };
    config.validate()?;
    let (df, _) = rio::read_residual_table(&args.residuals)
        .with_context(|| format!("reading the residual table {}", args.residuals.display()))?;
    let candidates = args
        .candidates
        .clone()
        .unwrap_or_else(|| features::io::default_candidates(&df));
    if let Some(c) = candidates
        .iter()
        .find(|c| c.starts_with("plan_") || c.starts_with("mpc_"))
    {
        anyhow::bail!(
            "{}: --candidates `{c}` is a residual column (a target), not a feature: pass state \
             or input columns such as vx, vy, yaw_rate, steer",
            args.residuals.display()
        );
    }
    let (input, dropped) =
        features::io::input_from_dataframe(&df, &args.residuals, target, &candidates)?;
    let pb = super::progress_bar(3, "features");
    pb.set_message("scores and selection");
    let rep = features::compute(&input, &config).map_err(|e| match e {
        features::FeatureError::TooFewRows {
            have,
            blocks,
            need,
            why,
            ..
        } => anyhow::anyhow!(
            "{}: {have} usable rows in {blocks} blocks; need at least {need} rows ({why})",
            args.residuals.display()
        ),
        e => e.into(),
    })?;
    pb.inc(1);

    // SQL tables over the residual table for the jointly selected features.
    pb.set_message("tables");
    let mut ctx = report::ReportContext {
        input: args.residuals.display().to_string(),
        target: target.into(),
        rows_dropped: dropped,
        ..Default::default()
    };
    for t in &rep.joint.targets {
        for f in &rep.joint.selected {
            let col = format!("{target}_{t}");
            ctx.per_lap.push((
                col.clone(),
                f.clone(),
                tables::per_lap_correlation(&df, &col, f)?,
            ));
            ctx.profiles.push((
                col.clone(),
                f.clone(),
                tables::binned_profile(&df, &col, f, 10)?,
            ));
        }
    }
    pb.inc(1);

    pb.set_message("figures");
    let header = Header::new("pitwall.features", 1)
        .with_input(&args.residuals)
        .with_config(&config);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let tnames: Vec<String> = input
        .targets
        .iter()
        .map(|(n, _)| format!("{target}_{n}"))
        .collect();
    let grid = |f: &dyn Fn(&features::Score) -> f64| -> Vec<Vec<f64>> {
        input
            .targets
            .iter()
            .map(|(t, _)| {
                rep.candidates
                    .iter()
                    .map(|c| {
                        rep.scores
                            .iter()
                            .find(|s| &s.target == t && &s.feature == c)
                            .map_or(f64::NAN, f)
                    })
                    .collect()
            })
            .collect()
    };
    let mut figures = Vec::new();
    for (stem, title, label, values) in [
        (
            "heatmap_dcor",
            format!("Distance correlation of the {target} residuals with the candidates"),
            "distance correlation",
            grid(&|s| s.dcor.value),
        ),
        (
            "heatmap_pearson",
            format!("Pearson correlation of the {target} residuals with the candidates"),
            "Pearson r",
            grid(&|s| s.pearson.value),
        ),
    ] {
        plot::heat_map(
            &args.out.join(stem),
            &Figure::new(&title, "candidate feature", "residual"),
            &rep.candidates,
            &tnames,
            &values,
            true,
            label,
            &header,
        )?;
        figures.push((title, format!("{stem}.png")));
    }
    // Scatter of each jointly explained residual against its top features (selected first,
    // then by distance correlation), at most 4000 points.
    let step = (input.lap.len() / 4000).max(1);
    for (t, y) in input
        .targets
        .iter()
        .filter(|(t, _)| rep.joint.targets.contains(t))
    {
        let mut top: Vec<String> = rep.joint.selected.clone();
        let mut by_dcor: Vec<&features::Score> =
            rep.scores.iter().filter(|s| &s.target == t).collect();
        by_dcor.sort_by(|a, b| b.dcor.value.total_cmp(&a.dcor.value));
        for s in by_dcor {
            if top.len() >= 3 {
                break;
            }
            if !top.contains(&s.feature) {
                top.push(s.feature.clone());
            }
        }
        for f in top.iter().take(3) {
            let Some((_, x)) = input.candidates.iter().find(|(c, _)| c == f) else {
                continue;
            };
            let xs: Vec<f64> = x.iter().step_by(step).copied().collect();
            let ys: Vec<f64> = y.iter().step_by(step).copied().collect();
            let stem = format!("scatter_{target}_{t}_{f}");
            let title = format!("{target}_{t} against {f}");
            plot::scatter(
                &args.out.join(&stem),
                &Figure::new(&title, f, &format!("{target}_{t}")),
                &[Series::points("samples", xs, ys)],
                &header,
            )?;
            figures.push((title, format!("{stem}.png")));
        }
    }
    ctx.figures = figures;
    pb.inc(1);
    pb.finish_and_clear();

    let md = report::markdown(&rep, &config, &ctx);
    let md_path = args.out.join("features.md");
    let csv_path = args.out.join("scores.csv");
    pitwall::artefact::write_bytes_atomic(
        &md_path,
        format!("{}\n{md}", header.to_comment_block()).as_bytes(),
    )?;
    pitwall::artefact::write_bytes_atomic(
        &csv_path,
        format!("{}{}", header.to_comment_block(), report::scores_csv(&rep)).as_bytes(),
    )?;

    if args.json {
        super::print_json(&json!({
            "selected": rep.joint.selected,
            "selected_for": rep.joint.targets,
            "held_out_r2": rep.joint.score,
            "scores": rep.scores,
            "per_target": rep.per_target.iter().map(|s| json!({
                "target": s.targets[0],
                "selected": s.selected,
                "held_out_r2": s.score,
            })).collect::<Vec<_>>(),
            "collinearity": {
                "condition_number": rep.collinearity.condition_number,
                "vif": rep.candidates.iter().cloned().zip(rep.collinearity.vif.iter().copied()).collect::<std::collections::BTreeMap<_, _>>(),
                "strong_pairs": rep.collinearity.strong_pairs,
            },
            "paper": {
                "reference": rep.paper.reference,
                "reproduced": rep.paper.reproduced,
                "explanation": rep.paper.explanation,
            },
            "rows": rep.rows,
            "blocks": rep.blocks,
            "block_kind": rep.block_kind,
            "report": md_path.display().to_string(),
        }))?;
    } else {
        eprintln!(
            "selected for [{}]: [{}] (held-out R^2 {:.3})",
            rep.joint.targets.join(", "),
            rep.joint.selected.join(", "),
            rep.joint.score
        );
        eprintln!("{}", rep.paper.explanation);
        eprintln!("wrote {}", md_path.display());
    }
    Ok(super::Outcome::Ok)
}
