//! The diagnosis report: figures (track map coloured by residual, residual along the track,
//! residual against the candidate regressors, replays; PNG + SVG + sidecar JSON through
//! [`crate::report::plot`]), a Markdown file with the verdict in words, and `diagnosis.json`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::effects::Effect;
use super::eval::FIT_STATES;
use super::locate::Localization;
use super::search::Diagnosis;
use crate::artefact::Header;
use crate::report::ReportError;
use crate::report::plot::{self, Figure, Series};
use crate::residual::LapData;
use crate::track::Track;

/// Schema of the report artefacts.
pub const SCHEMA: &str = "pitwall.diagnose";
/// Version.
pub const VERSION: u32 = 1;

/// What was written.
#[derive(Debug, Clone)]
pub struct Written {
    /// The Markdown report.
    pub markdown: PathBuf,
    /// The verdict paragraph.
    pub verdict: String,
}

const STATE_WORDS: [&str; 3] = ["longitudinal", "lateral", "yaw"];

fn sig(v: f64) -> String {
    crate::report::table::format_sig(v, 3)
}

/// The one-paragraph verdict in words.
pub fn verdict(d: &Diagnosis) -> String {
    let mut s = String::new();
    if d.effects.is_empty() {
        let best = d.rounds.first().and_then(|r| r.candidates.first());
        let _ = write!(
            s,
            "No missing effect is significant: after identifying the nominal parameters the \
             held-out residual RMS is dvx {} m/s^2, dvy {} m/s^2, dyaw_rate {} rad/s^2, and no \
             candidate improves the held-out fit by more than its BIC penalty",
            sig(d.gap_before[0]),
            sig(d.gap_before[1]),
            sig(d.gap_before[2])
        );
        if let Some(b) = best {
            let _ = write!(s, " (best: {}, score {})", b.name, sig(b.score));
        }
        s.push_str(". The answer is `none`.");
        return s;
    }
    for (k, e) in d.effects.iter().enumerate() {
        let effect = Effect::parse(&e.name).ok();
        let words = effect.map_or(e.name.as_str(), |x| x.words());
        let j = effect.map_or(1, |x| x.main_state());
        let params = e
            .parameters
            .iter()
            .map(|(n, v)| {
                let se = e.std_err.get(n).copied().unwrap_or(f64::NAN);
                if se.is_finite() {
                    format!("{n} = {} ± {}", sig(*v), sig(se))
                } else {
                    format!("{n} = {}", sig(*v))
                }
            })
            .collect::<Vec<_>>()
            .join(", ");
        let lead = if k == 0 {
            "The model misses"
        } else {
            "It also misses"
        };
        let _ = write!(
            s,
            "{lead} {words} (`{}`), {params}; it explains {:.0} % of the held-out {} residual \
             ({}){}. ",
            e.name,
            100.0 * e.explained[j],
            STATE_WORDS[j],
            FIT_STATES[j],
            if e.ambiguous_with.is_empty() {
                String::new()
            } else {
                format!(
                    ", but the data explain it about as well with {} (ambiguous)",
                    e.ambiguous_with.join(", ")
                )
            }
        );
    }
    let stopped = d.rounds.last().is_some_and(|r| r.chosen.is_none());
    let _ = write!(
        s,
        "Held-out 1 s simulation-error RMS goes from vx {} m/s / vy {} m/s / yaw_rate {} rad/s \
         to {} / {} / {}; {}",
        sig(d.sim_gap_before[0]),
        sig(d.sim_gap_before[1]),
        sig(d.sim_gap_before[2]),
        sig(d.sim_gap_after[0]),
        sig(d.sim_gap_after[1]),
        sig(d.sim_gap_after[2]),
        if stopped {
            "no further candidate is significant, so what remains is at the level the \
             candidates cannot explain (noise and derivative error)."
        } else {
            "the search stopped at --max-effects; more may remain."
        }
    );
    s
}

fn md_row(cells: &[String]) -> String {
    format!("| {} |\n", cells.join(" | "))
}

/// Writes figures, `diagnose.md` and `diagnosis.json` into `dir`.
pub fn write(
    dir: &Path,
    d: &Diagnosis,
    loc: &Localization,
    data: &LapData,
    track: &Track,
    header: &Header,
) -> Result<Written, ReportError> {
    let _ = data;
    let mut figs: Vec<(String, String)> = Vec::new();
    // Track map coloured by the normalised residual before the effects.
    let scale: [f64; 3] = {
        let r = super::eval::rms(&loc.before);
        std::array::from_fn(|j| r[j].max(1e-12))
    };
    let norm = |r: &[f64; 3]| ((0..3).map(|j| (r[j] / scale[j]).powi(2)).sum::<f64>() / 3.0).sqrt();
    if loc.s_m.len() >= 2 {
        let xy: Vec<[f64; 2]> = loc.s_m.iter().map(|&s| track.point(s)).collect();
        for (stem, title, res) in [
            (
                "map_before",
                "Residual along the track, nominal identified model",
                &loc.before,
            ),
            (
                "map_after",
                "Residual along the track, with the effects",
                &loc.after,
            ),
        ] {
            let v: Vec<f64> = res.iter().map(norm).collect();
            plot::track_map(
                &dir.join(stem),
                &Figure::new(title, "x (m)", "y (m)").with_size(900, 900),
                &xy.iter().map(|p| p[0]).collect::<Vec<_>>(),
                &xy.iter().map(|p| p[1]).collect::<Vec<_>>(),
                &v,
                "residual / overall RMS (1)",
                header,
            )?;
            figs.push((title.into(), format!("{stem}.png")));
        }
    }
    // Residual along s.
    for (j, st) in FIT_STATES.iter().enumerate() {
        let stem = format!("along_s_{st}");
        let title = format!("{st} residual along the track");
        plot::scatter(
            &dir.join(&stem),
            &Figure::new(&title, "s (m)", &format!("{st} residual")),
            &[
                Series::points(
                    "nominal identified",
                    loc.s_m.clone(),
                    loc.before.iter().map(|r| r[j]).collect(),
                ),
                Series::points(
                    "with the effects",
                    loc.s_m.clone(),
                    loc.after.iter().map(|r| r[j]).collect(),
                ),
            ],
            header,
        )?;
        figs.push((title, format!("{stem}.png")));
    }
    // Residual against the regressors the candidates predict.
    for (reg, j) in [
        ("speed_m_s", 0),
        ("ax_m_s2", 0),
        ("abs_ay_m_s2", 1),
        ("speed_m_s", 1),
        ("abs_steer_rate_rad_s", 2),
        ("abs_slip_front_rad", 1),
    ] {
        let Some((_, x)) = loc.regressors.iter().find(|(n, _)| n == reg) else {
            continue;
        };
        let st = FIT_STATES[j];
        let stem = format!("{st}_vs_{reg}");
        let title = format!("{st} residual against {reg}");
        plot::scatter(
            &dir.join(&stem),
            &Figure::new(&title, reg, &format!("{st} residual")),
            &[
                Series::points(
                    "nominal identified",
                    x.clone(),
                    loc.before.iter().map(|r| r[j]).collect(),
                ),
                Series::points(
                    "with the effects",
                    x.clone(),
                    loc.after.iter().map(|r| r[j]).collect(),
                ),
            ],
            header,
        )?;
        figs.push((title, format!("{stem}.png")));
    }
    // Replays.
    if let (Some(b), Some(a)) = (&d.replay_before, &d.replay_after) {
        for (j, name) in [(0, "vx"), (2, "yaw_rate"), (4, "e_y")] {
            let stem = format!("replay_{name}");
            let title = format!("Open-loop replay of lap {:?}: {name}", d.laps_holdout);
            let col = |v: &[[f64; 6]]| v.iter().map(|x| x[j]).collect::<Vec<f64>>();
            let n = d.replay_measured.len().min(b.t_s.len().max(a.t_s.len()));
            let tm: Vec<f64> = if a.t_s.len() >= b.t_s.len() {
                a.t_s[..n].to_vec()
            } else {
                b.t_s[..n].to_vec()
            };
            plot::line_plot(
                &dir.join(&stem),
                &Figure::new(&title, "time (s)", name),
                &[
                    Series::line("measured", tm, col(&d.replay_measured[..n])),
                    Series::line("nominal identified", b.t_s.clone(), col(&b.x)),
                    Series::line("with the effects", a.t_s.clone(), col(&a.x)),
                ],
                header,
            )?;
            figs.push((title, format!("{stem}.png")));
        }
    }

    let verdict = verdict(d);
    let mut md = String::new();
    let _ = writeln!(md, "# Missing-effect diagnosis\n\n{verdict}\n");
    let _ = writeln!(md, "## Effects found\n");
    if d.effects.is_empty() {
        let _ = writeln!(md, "`none`\n");
    } else {
        md.push_str(&md_row(&[
            "effect".into(),
            "parameters".into(),
            "score (ΔBIC)".into(),
            "explained dvx / dvy / dyaw_rate".into(),
            "ambiguous with".into(),
        ]));
        md.push_str("|---|---|---|---|---|\n");
        for e in &d.effects {
            md.push_str(&md_row(&[
                e.name.clone(),
                e.parameters
                    .iter()
                    .map(|(n, v)| {
                        format!(
                            "{n} = {} ± {}",
                            sig(*v),
                            sig(e.std_err.get(n).copied().unwrap_or(f64::NAN))
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; "),
                sig(e.score),
                e.explained
                    .iter()
                    .map(|x| format!("{:.0} %", 100.0 * x))
                    .collect::<Vec<_>>()
                    .join(" / "),
                e.ambiguous_with.join(", "),
            ]));
        }
    }
    let _ = writeln!(
        md,
        "\n## Gap (held-out laps {:?}, {} samples; trained on laps {:?}, {} samples)\n",
        d.laps_holdout, d.samples.1, d.laps_train, d.samples.0
    );
    md.push_str("| model | dvx (m/s^2) | dvy (m/s^2) | dyaw_rate (rad/s^2) |\n|---|---|---|---|\n");
    for (name, g) in [
        ("equation error, vehicle as given", &d.gap_input),
        ("equation error, nominal identified (before)", &d.gap_before),
        ("equation error, with the effects (after)", &d.gap_after),
    ] {
        md.push_str(&md_row(&[name.into(), sig(g[0]), sig(g[1]), sig(g[2])]));
    }
    md.push_str(
        "\n| 1 s simulation error | vx (m/s) | vy (m/s) | yaw_rate (rad/s) |\n|---|---|---|---|\n",
    );
    for (name, g) in [
        ("nominal identified (before)", &d.sim_gap_before),
        ("with the effects (after)", &d.sim_gap_after),
    ] {
        md.push_str(&md_row(&[name.into(), sig(g[0]), sig(g[1]), sig(g[2])]));
    }
    if let (Some(b), Some(a)) = (&d.replay_before, &d.replay_after) {
        let _ = writeln!(
            md,
            "\nOpen-loop replay of the held-out lap: RMS over the first 5 s, vx {} -> {} m/s, \
             yaw_rate {} -> {} rad/s, e_y {} -> {} m; time until e_y is 1 m off {} -> {} s.",
            sig(b.rms_5s[0]),
            sig(a.rms_5s[0]),
            sig(b.rms_5s[2]),
            sig(a.rms_5s[2]),
            sig(b.rms_5s[4]),
            sig(a.rms_5s[4]),
            sig(b.time_to_1m_s),
            sig(a.time_to_1m_s)
        );
    }
    let _ = writeln!(md, "\n## Nominal identification\n");
    md.push_str("| parameter | start | identified | std err |\n|---|---|---|---|\n");
    for p in &d.nominal {
        md.push_str(&md_row(&[
            p.name.clone(),
            sig(p.initial),
            sig(p.value),
            sig(p.std_err),
        ]));
    }
    for r in &d.rounds {
        let _ = writeln!(
            md,
            "\n## Round {} (chosen: {})\n",
            r.round,
            r.chosen.as_deref().unwrap_or("none")
        );
        md.push_str(
            "| candidate | score (ΔBIC) | gain 2 ln LR | k | explained dvx / dvy / dyaw_rate | parameters | signature cos with chosen |\n|---|---|---|---|---|---|---|\n",
        );
        for c in &r.candidates {
            md.push_str(&md_row(&[
                c.name.clone(),
                sig(c.score),
                sig(c.gain),
                c.n_params.to_string(),
                c.explained
                    .iter()
                    .map(|x| format!("{:.0} %", 100.0 * x))
                    .collect::<Vec<_>>()
                    .join(" / "),
                c.error.clone().unwrap_or_else(|| {
                    let p = c
                        .parameters
                        .iter()
                        .map(|p| format!("{} = {}", p.name, sig(p.value)))
                        .collect::<Vec<_>>()
                        .join("; ");
                    match &c.at_bound {
                        Some(_) => format!("{p} (at a bound of its range: not significant)"),
                        None => p,
                    }
                }),
                r.signature_correlation
                    .get(&c.name)
                    .map_or(String::new(), |v| format!("{v:.2}")),
            ]));
        }
    }
    let _ = writeln!(
        md,
        "\n## Where: worst stretches of track (nominal identified)\n"
    );
    md.push_str("| s (m) | samples | excess | before dvx / dvy / dyaw | after dvx / dvy / dyaw |\n|---|---|---|---|---|\n");
    let tri = |r: &[f64; 3]| format!("{} / {} / {}", sig(r[0]), sig(r[1]), sig(r[2]));
    for s in &loc.segments {
        md.push_str(&md_row(&[
            format!("{:.0}-{:.0}", s.s_start_m, s.s_end_m),
            s.samples.to_string(),
            sig(s.excess),
            tri(&s.rms_before),
            tri(&s.rms_after),
        ]));
    }
    let _ = writeln!(md, "\n## Where: operating regime (quintile bins)\n");
    md.push_str("| variable | range | samples | before dvx / dvy / dyaw | after dvx / dvy / dyaw |\n|---|---|---|---|---|\n");
    for b in &loc.regimes {
        md.push_str(&md_row(&[
            b.variable.clone(),
            format!("{}-{}", sig(b.lo), sig(b.hi)),
            b.samples.to_string(),
            tri(&b.rms_before),
            tri(&b.rms_after),
        ]));
    }
    for w in &d.warnings {
        let _ = writeln!(md, "\n> warning: {w}");
    }
    let _ = writeln!(md, "\n## Figures\n");
    for (t, f) in &figs {
        let _ = writeln!(md, "![{t}]({f})\n");
    }
    let markdown = dir.join("diagnose.md");
    let io = |e: crate::artefact::ArtefactError| ReportError::BadInput {
        what: "diagnose report".into(),
        message: e.to_string(),
    };
    crate::artefact::write_bytes_atomic(
        &markdown,
        format!("{}\n{md}", header.to_comment_block()).as_bytes(),
    )
    .map_err(io)?;
    let json = serde_json::json!({
        "header": header,
        "diagnosis": d,
        "where": loc,
        "verdict": verdict,
    });
    crate::artefact::write_bytes_atomic(
        &dir.join("diagnosis.json"),
        serde_json::to_string_pretty(&json)
            .unwrap_or_default()
            .as_bytes(),
    )
    .map_err(io)?;
    Ok(Written { markdown, verdict })
}
