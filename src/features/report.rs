//! The feature report as Markdown and the score table as CSV (bodies; the caller prepends the
//! artefact header block).

use std::fmt::Write;

use super::tables::{Bin, LapCorrelation};
use super::{FeatureConfig, FeatureReport};
use crate::features::bootstrap::BlockKind;

/// Extra material for the Markdown report.
#[derive(Debug, Clone, Default)]
pub struct ReportContext {
    /// The residual table analysed.
    pub input: String,
    /// `plan` or `mpc`.
    pub target: String,
    /// Rows dropped for non-finite values.
    pub rows_dropped: usize,
    /// Per-lap correlations of (residual, feature) pairs worth showing.
    pub per_lap: Vec<(String, String, Vec<LapCorrelation>)>,
    /// Binned profiles of (residual, feature) pairs.
    pub profiles: Vec<(String, String, Vec<Bin>)>,
    /// Figures: (caption, relative path).
    pub figures: Vec<(String, String)>,
}

fn ci(v: &super::Interval) -> String {
    format!("{:+.3} [{:+.3}, {:+.3}]", v.value, v.lo, v.hi)
}

/// The score table as CSV.
pub fn scores_csv(r: &FeatureReport) -> String {
    let mut s = String::from(
        "target,feature,pearson,pearson_lo,pearson_hi,spearman,spearman_lo,spearman_hi,dcor,dcor_lo,dcor_hi,partial\n",
    );
    for x in &r.scores {
        let _ = writeln!(
            s,
            "{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
            x.target,
            x.feature,
            x.pearson.value,
            x.pearson.lo,
            x.pearson.hi,
            x.spearman.value,
            x.spearman.lo,
            x.spearman.hi,
            x.dcor.value,
            x.dcor.lo,
            x.dcor.hi,
            x.partial
        );
    }
    s
}

/// The report as Markdown.
pub fn markdown(r: &FeatureReport, config: &FeatureConfig, ctx: &ReportContext) -> String {
    let mut s = String::new();
    let t = &ctx.target;
    let _ = writeln!(s, "# Feature selection for the {t} residuals\n");
    let _ = writeln!(
        s,
        "Input: `{}`; {} rows ({} dropped for non-finite values) in {} blocks ({}).\n",
        ctx.input,
        r.rows,
        ctx.rows_dropped,
        r.blocks,
        match r.block_kind {
            BlockKind::Lap => "one per lap",
            BlockKind::Time =>
                "contiguous time chunks: fewer laps than the minimum number of blocks",
        }
    );
    let _ = writeln!(s, "## Selected features\n");
    let _ = writeln!(
        s,
        "**Selected for [{}]: [{}]** (mean held-out R^2 {:.3}, from {:.3} with no feature).\n",
        r.joint.targets.join(", "),
        r.joint.selected.join(", "),
        r.joint.score,
        r.joint.baseline
    );
    let _ = writeln!(s, "Paper's choice (Section V-B): {}\n", r.paper.explanation);

    let _ = writeln!(s, "## Method\n");
    let _ = writeln!(
        s,
        "- Scores: Pearson and Spearman correlation, and distance correlation (zero only under \
         independence; sees non-monotone dependence such as `y = x^2`), each with a {:.0} % \
         percentile interval from {} block-bootstrap replicates (whole blocks are resampled, \
         because samples within a lap are not independent). Distance correlation uses random \
         subsamples of {} rows per replicate. Partial correlation: given all other candidates.",
        100.0 * config.level,
        config.bootstrap,
        config.dcor_max_samples
    );
    let _ = writeln!(
        s,
        "- Selection rule: greedy forward selection. Each step adds the candidate that most raises \
         the held-out R^2 of a ridge regression on all monomials of degree <= {} of the \
         standardised selected features, with {} folds made of whole blocks (laps), so the score \
         is the prediction of an unseen lap; the search stops when the best gain is below {}. \
         A candidate collinear with a selected one (|r| ~ 0.99) adds almost nothing held out and \
         is therefore not selected: this is how the rule accounts for collinearity.",
        config.fit.degree, config.fit.folds, config.min_gain
    );
    let _ = writeln!(
        s,
        "- Joint selection: the score is the mean held-out R^2 over [{}] (the residuals the GPs \
         compensate).\n",
        r.joint.targets.join(", ")
    );

    let _ = writeln!(s, "## Selection steps\n");
    let _ = writeln!(
        s,
        "| targets | step | feature | held-out R^2 | gain | accepted | runner-up |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for sel in std::iter::once(&r.joint).chain(&r.per_target) {
        let name = if std::ptr::eq(sel, &r.joint) {
            format!("joint: {}", sel.targets.join(", "))
        } else {
            sel.targets.join(", ")
        };
        if sel.steps.is_empty() {
            let _ = writeln!(s, "| {name} | - | - | {:.4} | - | - | - |", sel.baseline);
        }
        for (k, st) in sel.steps.iter().enumerate() {
            let ru = st
                .runner_up
                .as_ref()
                .map_or("-".to_string(), |(f, v)| format!("{f} ({v:.4})"));
            let _ = writeln!(
                s,
                "| {name} | {} | {} | {:.4} | {:+.4} | {} | {ru} |",
                k + 1,
                st.feature,
                st.score,
                st.gain,
                if st.accepted { "yes" } else { "no (stop)" }
            );
        }
    }
    let _ = writeln!(s);

    let _ = writeln!(
        s,
        "## Scores (value [{:.0} % interval])\n",
        100.0 * config.level
    );
    let _ = writeln!(
        s,
        "| residual | feature | Pearson | Spearman | distance corr. | partial |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for x in &r.scores {
        let _ = writeln!(
            s,
            "| {t}_{} | {} | {} | {} | {} | {:+.3} |",
            x.target,
            x.feature,
            ci(&x.pearson),
            ci(&x.spearman),
            ci(&x.dcor),
            x.partial
        );
    }
    let _ = writeln!(s);

    let c = &r.collinearity;
    let _ = writeln!(s, "## Collinearity of the candidates\n");
    let _ = writeln!(
        s,
        "Condition number of the standardised candidates: {:.1} (above 30: strong collinearity).\n",
        c.condition_number
    );
    let _ = write!(s, "| | VIF |");
    for f in &c.features {
        let _ = write!(s, " {f} |");
    }
    let _ = writeln!(s);
    let _ = write!(s, "|---|---|");
    for _ in &c.features {
        let _ = write!(s, "---|");
    }
    let _ = writeln!(s);
    for (i, f) in c.features.iter().enumerate() {
        let _ = write!(s, "| {f} | {:.1} |", c.vif[i]);
        for v in &c.correlation[i] {
            let _ = write!(s, " {v:+.3} |");
        }
        let _ = writeln!(s);
    }
    if let Some(v) = &c.vx_yaw_rate_correlation {
        let _ = write!(s, "| vx*yaw_rate | - |");
        for x in v {
            let _ = write!(s, " {x:+.3} |");
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s);
    if c.strong_pairs.is_empty() {
        let _ = writeln!(s, "No pair of candidates correlates above 0.9.\n");
    } else {
        let _ = writeln!(s, "Pairs above |r| = 0.9:");
        for (a, b, v) in &c.strong_pairs {
            let _ = writeln!(s, "- `{a}` and `{b}`: {v:+.4}");
        }
        let _ = writeln!(s);
    }

    if !ctx.per_lap.is_empty() {
        let _ = writeln!(
            s,
            "## Per-lap correlation (SQL: queries/features_per_lap.sql)\n"
        );
        for (target, feature, rows) in &ctx.per_lap {
            let _ = writeln!(s, "`{target}` vs `{feature}`:\n");
            let _ = writeln!(s, "| lap | n | Pearson |");
            let _ = writeln!(s, "|---|---|---|");
            for row in rows {
                let _ = writeln!(s, "| {} | {} | {:+.3} |", row.lap, row.n, row.pearson);
            }
            let _ = writeln!(s);
        }
    }
    if !ctx.profiles.is_empty() {
        let _ = writeln!(s, "## Binned profiles (SQL: queries/features_binned.sql)\n");
        for (target, feature, bins) in &ctx.profiles {
            let _ = writeln!(s, "`{target}` against `{feature}`:\n");
            let _ = writeln!(
                s,
                "| bin | n | {feature} mean | residual mean | residual sd |"
            );
            let _ = writeln!(s, "|---|---|---|---|---|");
            for b in bins {
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.4} | {:+.4} | {:.4} |",
                    b.bin, b.n, b.feature_mean, b.residual_mean, b.residual_std
                );
            }
            let _ = writeln!(s);
        }
    }
    if !ctx.figures.is_empty() {
        let _ = writeln!(s, "## Figures\n");
        for (cap, path) in &ctx.figures {
            let _ = writeln!(s, "![{cap}]({path})\n");
        }
    }
    s
}
