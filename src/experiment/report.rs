//! Writing the reports of a [`Summary`]: `summary.json`, `table2.csv`, `table2.md` (ours,
//! then the paper's Table II, labelled), `fig4_*` and `fig5_*` (PNG + SVG + sidecar JSON),
//! and `verdict.md`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::summary::{Band, MethodRow, Summary};
use super::{ExperimentError, StageSeconds};
use crate::artefact::{self, Header};
use crate::report::plot::{self, Figure, Series};
use crate::report::table::Table;

/// The paper's Table II (copied from `../shared/paper/table2_results.csv`: GT Sport, Tokyo
/// Expressway Central Outer Loop, Audi TT Cup; statistics over 10 iterations x 3 trials).
pub const PAPER_TABLE2_CSV: &str = "method,planning_lap_time_s,planning_lap_time_std_s,closed_loop_lap_time_s,closed_loop_lap_time_std_s,lap_time_difference_s,lap_time_difference_std_s,best_lap_time_difference_s,e_y_m,e_y_std_m,e_vx_mps,e_vx_std_mps,e_psi_rad,e_psi_std_rad
Non-GPR,78.825,0.0,79.779,0.134,0.954,0.134,0.755,0.253,0.011,1.211,0.079,0.644,0.027
GPR-MPC,78.825,0.0,79.107,0.054,0.282,0.054,0.205,0.229,0.015,0.808,0.024,0.695,0.021
GPR-Plan,78.264,0.439,79.228,0.336,0.964,0.331,0.262,0.278,0.044,1.300,0.259,0.755,0.112
Double-GPR,78.564,0.225,78.945,0.134,0.380,0.159,0.066,0.241,0.035,0.851,0.077,0.719,0.061
";

/// The paper's rows parsed from [`PAPER_TABLE2_CSV`].
pub fn paper_table2() -> Vec<MethodRow> {
    PAPER_TABLE2_CSV
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let v = |i: usize| f[i].parse::<f64>().expect("the embedded table parses");
            MethodRow {
                method: f[0].to_string(),
                planning_lap_time_s: v(1),
                planning_lap_time_std_s: v(2),
                closed_loop_lap_time_s: v(3),
                closed_loop_lap_time_std_s: v(4),
                lap_time_difference_s: v(5),
                lap_time_difference_std_s: v(6),
                best_lap_time_difference_s: v(7),
                e_y_m: v(8),
                e_y_std_m: v(9),
                e_vx_mps: v(10),
                e_vx_std_mps: v(11),
                e_psi_rad: v(12),
                e_psi_std_rad: v(13),
                laps: 30,
                laps_failed: 0,
            }
        })
        .collect()
}

fn pm(m: f64, s: f64, d: usize) -> String {
    if m.is_finite() {
        format!("{m:.d$} ± {s:.d$}")
    } else {
        "-".into()
    }
}

fn num(v: f64, d: usize) -> String {
    if v.is_finite() {
        format!("{v:.d$}")
    } else {
        "-".into()
    }
}

/// Markdown of Table II rows in the paper's layout (mean ± std cells).
pub fn table2_markdown(rows: &[MethodRow], with_failures: bool) -> String {
    let mut s = String::new();
    s.push_str("| method | planning lap time (s) | closed-loop lap time (s) | lap time difference (s) | best lap time difference (s) | e_y (m) | e_vx (m/s) | e_psi (rad) |");
    s.push_str(if with_failures {
        " failed laps |\n"
    } else {
        "\n"
    });
    s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|");
    s.push_str(if with_failures { "---:|\n" } else { "\n" });
    for r in rows {
        let _ = write!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            r.method,
            pm(r.planning_lap_time_s, r.planning_lap_time_std_s, 3),
            pm(r.closed_loop_lap_time_s, r.closed_loop_lap_time_std_s, 3),
            pm(r.lap_time_difference_s, r.lap_time_difference_std_s, 3),
            num(r.best_lap_time_difference_s, 3),
            pm(r.e_y_m, r.e_y_std_m, 3),
            pm(r.e_vx_mps, r.e_vx_std_mps, 3),
            pm(r.e_psi_rad, r.e_psi_std_rad, 3),
        );
        if with_failures {
            let _ = write!(s, " {} of {} |", r.laps_failed, r.laps);
        }
        s.push('\n');
    }
    s
}

fn table2_csv(rows: &[MethodRow]) -> Table {
    let mut t = Table::new();
    let col = |f: &dyn Fn(&MethodRow) -> f64| rows.iter().map(f).collect::<Vec<f64>>();
    t.push_str("method", rows.iter().map(|r| r.method.clone()).collect());
    t.push_f64("planning_lap_time_s", col(&|r| r.planning_lap_time_s));
    t.push_f64(
        "planning_lap_time_std_s",
        col(&|r| r.planning_lap_time_std_s),
    );
    t.push_f64("closed_loop_lap_time_s", col(&|r| r.closed_loop_lap_time_s));
    t.push_f64(
        "closed_loop_lap_time_std_s",
        col(&|r| r.closed_loop_lap_time_std_s),
    );
    t.push_f64("lap_time_difference_s", col(&|r| r.lap_time_difference_s));
    t.push_f64(
        "lap_time_difference_std_s",
        col(&|r| r.lap_time_difference_std_s),
    );
    t.push_f64(
        "best_lap_time_difference_s",
        col(&|r| r.best_lap_time_difference_s),
    );
    t.push_f64("e_y_m", col(&|r| r.e_y_m));
    t.push_f64("e_y_std_m", col(&|r| r.e_y_std_m));
    t.push_f64("e_vx_mps", col(&|r| r.e_vx_mps));
    t.push_f64("e_vx_std_mps", col(&|r| r.e_vx_std_mps));
    t.push_f64("e_psi_rad", col(&|r| r.e_psi_rad));
    t.push_f64("e_psi_std_rad", col(&|r| r.e_psi_std_rad));
    t.push_i64("laps", rows.iter().map(|r| r.laps as i64).collect());
    t.push_i64(
        "laps_failed",
        rows.iter().map(|r| r.laps_failed as i64).collect(),
    );
    t
}

/// The verdict text (Markdown).
pub fn verdict_markdown(summary: &Summary, setup: &str) -> String {
    let mut s = String::from("# Verdict: did the paper's findings hold on pitwall's plant?\n\n");
    let _ = writeln!(s, "{setup}\n");
    s.push_str(
        "## Winner of each Table II column (smallest value; for the mean gap, smallest |gap|)\n\n",
    );
    for (c, w) in &summary.winners {
        let _ = writeln!(s, "- `{c}`: {w}");
    }
    s.push_str("\n## The paper's findings\n\n");
    for f in &summary.findings {
        let tag = match f.held {
            Some(true) => "HELD",
            Some(false) => "DID NOT HOLD",
            None => "NOT TESTED (method not run, or no lap completed)",
        };
        let _ = writeln!(s, "- **{tag}**: {}. Here: {}.", f.claim, f.evidence);
    }
    s.push_str(
        "\nNothing was tuned per method: every method uses the same planner, MPC, GP and \
         plant settings and the same plant seeds; only which GPs are used differs.\n",
    );
    s
}

fn series_of(label: &str, b: &Band) -> Series {
    Series::line(label, b.iteration.clone(), b.mean.clone()).with_band(b.std.clone())
}

/// Writes every report into `dir`; returns the files written.
pub fn write_reports(
    dir: &Path,
    summary: &Summary,
    seconds: &StageSeconds,
    header: &Header,
    setup: &str,
) -> Result<Vec<PathBuf>, ExperimentError> {
    let mut files = Vec::new();
    let p = dir.join("summary.json");
    artefact::write_json(
        &p,
        header,
        &serde_json::json!({ "summary": summary, "seconds": seconds }),
    )?;
    files.push(p);

    let p = dir.join("table2.csv");
    table2_csv(&summary.table).write_csv(&p, header)?;
    files.push(p);

    let mut md = String::from("<!--\n");
    md.push_str(&header.to_comment_block());
    md.push_str("-->\n\n# Table II: lap time and tracking result\n\n");
    let _ = writeln!(md, "{setup}\n");
    md.push_str("## pitwall (this run)\n\n");
    md.push_str(&table2_markdown(&summary.table, true));
    md.push_str(
        "\nMean ± std over every (trial, iteration >= 1) of a method; tracking errors are the \
         mean ± std of per-lap mean absolute errors against the plan; best difference is the \
         smallest |closed-loop - planned|; failed laps have no lap time and are left out of \
         the lap-time statistics.\n\n",
    );
    md.push_str(
        "## The paper's Table II (for reference: NOT comparable numbers)\n\n\
         GT Sport (Gran Turismo Sport), Tokyo Expressway Central Outer Loop, Audi TT Cup (another \
         simulator, track and car model); 10 iterations x 3 trials. Copied from \
         `shared/paper/table2_results.csv`.\n\n",
    );
    md.push_str(&table2_markdown(&paper_table2(), false));
    let p = dir.join("table2.md");
    artefact::write_bytes_atomic(&p, md.as_bytes())?;
    files.push(p);

    for (stem, title, ylab, pick) in [
        (
            "fig4_planned_lap_time",
            "Fig. 4 (left): planned lap time",
            "planned lap time (s)",
            0,
        ),
        (
            "fig4_closed_loop_lap_time",
            "Fig. 4 (middle): closed-loop lap time",
            "closed-loop lap time (s)",
            1,
        ),
        (
            "fig4_lap_time_difference",
            "Fig. 4 (right): closed-loop minus planned lap time",
            "lap time difference (s)",
            2,
        ),
    ] {
        let series: Vec<Series> = summary
            .fig4
            .iter()
            .map(|m| {
                let b = match pick {
                    0 => &m.planned,
                    1 => &m.closed_loop,
                    _ => &m.difference,
                };
                series_of(&m.method, b)
            })
            .filter(|s| !s.x.is_empty())
            .collect();
        if series.is_empty() {
            continue;
        }
        let fig = Figure::new(
            &format!("{title} (mean ± std over trials)"),
            "iteration",
            ylab,
        );
        let w = plot::line_plot(&dir.join(stem), &fig, &series, header)?;
        files.extend(w.paths().iter().map(|p| p.to_path_buf()));
    }
    for s in &summary.fig5 {
        let series: Vec<Series> = [("nominal", &s.nominal), ("with GP", &s.with_gp)]
            .into_iter()
            .filter(|(_, b)| !b.iteration.is_empty())
            .map(|(l, b)| series_of(l, b))
            .collect();
        if series.is_empty() {
            continue;
        }
        let model = if s.model == "plan" { "planning" } else { "MPC" };
        let fig = Figure::new(
            &format!(
                "Fig. 5: {model} model error, {} (Double-GPR; GP fitted on earlier laps)",
                s.output
            ),
            "iteration",
            &format!("mean |error| ({})", s.unit),
        );
        let stem = dir.join(format!("fig5_{}_{}", s.model, s.output));
        let w = plot::line_plot(&stem, &fig, &series, header)?;
        files.extend(w.paths().iter().map(|p| p.to_path_buf()));
    }
    let p = dir.join("verdict.md");
    artefact::write_bytes_atomic(&p, verdict_markdown(summary, setup).as_bytes())?;
    files.push(p);
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_paper_table_has_the_four_methods_in_order() {
        let t = paper_table2();
        let names: Vec<&str> = t.iter().map(|r| r.method.as_str()).collect();
        assert_eq!(names, ["Non-GPR", "GPR-MPC", "GPR-Plan", "Double-GPR"]);
        assert_eq!(t[3].best_lap_time_difference_s, 0.066);
        assert_eq!(t[0].closed_loop_lap_time_s, 79.779);
        let md = table2_markdown(&t, false);
        assert!(md.contains("| Double-GPR | 78.564 ± 0.225 | 78.945 ± 0.134 |"));
    }

    /// The embedded copy equals the shared file when it is there (the lead's checkout).
    #[test]
    fn the_embedded_paper_table_matches_the_shared_file() {
        for p in [
            "../shared/paper/table2_results.csv",
            "../../shared/paper/table2_results.csv",
        ] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(p);
            if let Ok(text) = std::fs::read_to_string(&path) {
                assert_eq!(text.trim(), PAPER_TABLE2_CSV.trim(), "{}", path.display());
                return;
            }
        }
        eprintln!("shared/paper/table2_results.csv not found; embedded copy not re-checked");
    }
}
