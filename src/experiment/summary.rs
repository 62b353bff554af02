//! From per-iteration metrics to the paper's Table II, the series of Fig. 4 and 5, and the
//! verdict: a pure function of the metrics, so reports can be re-rendered from the folder.
//!
//! Table II statistics are over every (trial, iteration >= 1) of a method, as in the paper
//! ("averaged over the iterations"): planned and closed-loop lap time and their difference
//! as mean ± standard deviation, the best (smallest absolute) difference, and the tracking
//! errors as the mean ± standard deviation of the per-lap mean absolute errors. Standard
//! deviations are population ones (divide by n). Laps that did not complete count in
//! `laps_failed` and are left out of the closed-loop statistics (they have no lap time).
//! Iteration 0 is shared by every method and is not in the table (it is Fig. 4's first point).

use serde::Serialize;

use super::store::{IterationMetrics, ModelError};
use super::{Method, mean_std};

/// One row of Table II.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodRow {
    /// The paper's name.
    pub method: String,
    /// Planned lap time, mean (s).
    pub planning_lap_time_s: f64,
    /// ... std (s).
    pub planning_lap_time_std_s: f64,
    /// Closed-loop lap time, mean (s).
    pub closed_loop_lap_time_s: f64,
    /// ... std (s).
    pub closed_loop_lap_time_std_s: f64,
    /// Closed-loop minus planned, mean (s).
    pub lap_time_difference_s: f64,
    /// ... std (s).
    pub lap_time_difference_std_s: f64,
    /// Smallest |closed-loop minus planned| (s).
    pub best_lap_time_difference_s: f64,
    /// Lateral error, mean of lap means (m).
    pub e_y_m: f64,
    /// ... std (m).
    pub e_y_std_m: f64,
    /// Speed error, mean of lap means (m/s).
    pub e_vx_mps: f64,
    /// ... std (m/s).
    pub e_vx_std_mps: f64,
    /// Heading error, mean of lap means (rad).
    pub e_psi_rad: f64,
    /// ... std (rad).
    pub e_psi_std_rad: f64,
    /// Laps driven (trials x iterations).
    pub laps: usize,
    /// Laps that did not complete.
    pub laps_failed: usize,
}

/// Mean and std over trials per iteration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Band {
    /// Iterations.
    pub iteration: Vec<f64>,
    /// Mean over trials.
    pub mean: Vec<f64>,
    /// Std over trials.
    pub std: Vec<f64>,
}

/// Fig. 4 series of one method.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LapTimeSeries {
    /// The paper's name.
    pub method: String,
    /// Planned lap time (s).
    pub planned: Band,
    /// Closed-loop lap time (s).
    pub closed_loop: Band,
    /// Difference (s).
    pub difference: Band,
}

/// Fig. 5 series: one output of one model, without and with GP.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelErrorSeries {
    /// `plan` or `mpc`.
    pub model: String,
    /// `dvy` or `dyaw_rate`.
    pub output: String,
    /// Unit of the error.
    pub unit: String,
    /// Nominal model.
    pub nominal: Band,
    /// With the GP of that iteration.
    pub with_gp: Band,
}

/// One checked finding of the paper.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    /// The claim.
    pub claim: String,
    /// `Some(true)` held, `Some(false)` did not, `None` not testable with these methods.
    pub held: Option<bool>,
    /// The numbers.
    pub evidence: String,
}

/// Everything the reports show.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Table II rows in the paper's order.
    pub table: Vec<MethodRow>,
    /// Fig. 4.
    pub fig4: Vec<LapTimeSeries>,
    /// Fig. 5 (Double-GPR; empty when it was not run).
    pub fig5: Vec<ModelErrorSeries>,
    /// Winner (paper name) of each Table II column.
    pub winners: Vec<(String, String)>,
    /// The paper's findings, checked.
    pub findings: Vec<Finding>,
}

fn band(points: &[(usize, f64)], iterations: usize) -> Band {
    let mut b = Band {
        iteration: Vec::new(),
        mean: Vec::new(),
        std: Vec::new(),
    };
    for i in 0..=iterations {
        let v: Vec<f64> = points
            .iter()
            .filter(|(j, _)| *j == i)
            .map(|p| p.1)
            .collect();
        if v.is_empty() {
            continue;
        }
        let (m, s) = mean_std(&v);
        b.iteration.push(i as f64);
        b.mean.push(m);
        b.std.push(s);
    }
    b
}

/// The metrics of `method` (iteration 0 included: it is every method's first lap).
fn of_method(metrics: &[IterationMetrics], method: Method) -> Vec<&IterationMetrics> {
    metrics
        .iter()
        .filter(|m| m.method.is_none() || m.method == Some(method))
        .collect()
}

fn row(method: Method, ms: &[&IterationMetrics]) -> MethodRow {
    let ms: Vec<&&IterationMetrics> = ms.iter().filter(|m| m.iteration >= 1).collect();
    let planned: Vec<f64> = ms.iter().map(|m| m.planned_lap_time_s).collect();
    let closed: Vec<f64> = ms.iter().filter_map(|m| m.closed_loop_lap_time_s).collect();
    let diff: Vec<f64> = ms.iter().filter_map(|m| m.lap_time_difference_s).collect();
    let track = |f: &dyn Fn(&super::store::Tracking) -> f64| {
        let v: Vec<f64> = ms
            .iter()
            .filter_map(|m| m.tracking.as_ref().map(f))
            .collect();
        mean_std(&v)
    };
    let (p, ps) = mean_std(&planned);
    let (c, cs) = mean_std(&closed);
    let (d, ds) = mean_std(&diff);
    let (ey, eys) = track(&|t| t.e_y_m.mean);
    let (ev, evs) = track(&|t| t.e_vx_m_s.mean);
    let (ep, eps) = track(&|t| t.e_psi_rad.mean);
    MethodRow {
        method: method.paper_name().into(),
        planning_lap_time_s: p,
        planning_lap_time_std_s: ps,
        closed_loop_lap_time_s: c,
        closed_loop_lap_time_std_s: cs,
        lap_time_difference_s: d,
        lap_time_difference_std_s: ds,
        best_lap_time_difference_s: diff.iter().map(|x| x.abs()).fold(f64::NAN, f64::min),
        e_y_m: ey,
        e_y_std_m: eys,
        e_vx_mps: ev,
        e_vx_std_mps: evs,
        e_psi_rad: ep,
        e_psi_std_rad: eps,
        laps: ms.len(),
        laps_failed: ms.iter().filter(|m| !m.completed).count(),
    }
}

fn model_series(
    ms: &[&IterationMetrics],
    iterations: usize,
    model: &str,
    output: &str,
    unit: &str,
    pick: &dyn Fn(&IterationMetrics) -> Option<ModelError>,
) -> ModelErrorSeries {
    let get = |e: &ModelError| {
        if output == "dvy" { e.dvy } else { e.dyaw_rate }
    };
    let nominal: Vec<(usize, f64)> = ms
        .iter()
        .filter(|m| m.iteration >= 1)
        .filter_map(|m| pick(m).map(|e| (m.iteration, get(&e).nominal)))
        .collect();
    let with: Vec<(usize, f64)> = ms
        .iter()
        .filter_map(|m| pick(m).and_then(|e| get(&e).with_gp.map(|v| (m.iteration, v))))
        .collect();
    ModelErrorSeries {
        model: model.into(),
        output: output.into(),
        unit: unit.into(),
        nominal: band(&nominal, iterations),
        with_gp: band(&with, iterations),
    }
}

/// A number of a Table II row.
type RowValue = dyn Fn(&MethodRow) -> f64;

/// Which of `rows` has the smallest `f` (ties: the first); `None` when all are NaN.
fn argmin<'a>(rows: &'a [MethodRow], f: &dyn Fn(&MethodRow) -> f64) -> Option<&'a MethodRow> {
    rows.iter()
        .filter(|r| f(r).is_finite())
        .min_by(|a, b| f(a).total_cmp(&f(b)))
}

/// Builds the summary of `metrics` for `methods` and `iterations`.
pub fn summarise(metrics: &[IterationMetrics], methods: &[Method], iterations: usize) -> Summary {
    let order: Vec<Method> = Method::ALL
        .iter()
        .copied()
        .filter(|m| methods.contains(m))
        .collect();
    let table: Vec<MethodRow> = order
        .iter()
        .map(|&m| row(m, &of_method(metrics, m)))
        .collect();
    let fig4 = order
        .iter()
        .map(|&m| {
            let ms = of_method(metrics, m);
            let pts = |f: &dyn Fn(&IterationMetrics) -> Option<f64>| -> Vec<(usize, f64)> {
                ms.iter()
                    .filter_map(|x| f(x).map(|v| (x.iteration, v)))
                    .collect()
            };
            LapTimeSeries {
                method: m.paper_name().into(),
                planned: band(&pts(&|x| Some(x.planned_lap_time_s)), iterations),
                closed_loop: band(&pts(&|x| x.closed_loop_lap_time_s), iterations),
                difference: band(&pts(&|x| x.lap_time_difference_s), iterations),
            }
        })
        .collect();
    let fig5 = if methods.contains(&Method::DoubleGpr) {
        let ms = of_method(metrics, Method::DoubleGpr);
        vec![
            model_series(&ms, iterations, "plan", "dvy", "m/s^2", &|m| {
                m.plan_model_error
            }),
            model_series(&ms, iterations, "plan", "dyaw_rate", "rad/s^2", &|m| {
                m.plan_model_error
            }),
            model_series(&ms, iterations, "mpc", "dvy", "m/s per step", &|m| {
                m.mpc_model_error
            }),
            model_series(
                &ms,
                iterations,
                "mpc",
                "dyaw_rate",
                "rad/s per step",
                &|m| m.mpc_model_error,
            ),
        ]
    } else {
        Vec::new()
    };
    let columns: [(&str, &RowValue); 7] = [
        ("planning_lap_time_s", &|r| r.planning_lap_time_s),
        ("closed_loop_lap_time_s", &|r| r.closed_loop_lap_time_s),
        ("lap_time_difference_s", &|r| r.lap_time_difference_s.abs()),
        ("best_lap_time_difference_s", &|r| {
            r.best_lap_time_difference_s
        }),
        ("e_y_m", &|r| r.e_y_m),
        ("e_vx_mps", &|r| r.e_vx_mps),
        ("e_psi_rad", &|r| r.e_psi_rad),
    ];
    let winners = columns
        .iter()
        .map(|(c, f)| {
            (
                c.to_string(),
                argmin(&table, *f).map_or("-".to_string(), |r| r.method.clone()),
            )
        })
        .collect();
    let findings = findings(&table, &fig5);
    Summary {
        table,
        fig4,
        fig5,
        winners,
        findings,
    }
}

fn find(rows: &[MethodRow], m: Method) -> Option<&MethodRow> {
    rows.iter().find(|r| r.method == m.paper_name())
}

fn list(rows: &[MethodRow], f: &dyn Fn(&MethodRow) -> f64, unit: &str) -> String {
    rows.iter()
        .map(|r| format!("{} {:.3} {unit}", r.method, f(r)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Is `m` the smallest by `f` among `rows` (needs at least two methods)?
fn smallest(rows: &[MethodRow], m: Method, f: &dyn Fn(&MethodRow) -> f64) -> Option<bool> {
    if rows.len() < 2 {
        return None;
    }
    let me = find(rows, m)?;
    // No finite value at all (e.g. no lap completed): nothing to compare.
    let best = argmin(rows, f)?;
    Some(best.method == me.method)
}

#[allow(clippy::vec_init_then_push)] // one push per finding reads like the list it is
fn findings(rows: &[MethodRow], fig5: &[ModelErrorSeries]) -> Vec<Finding> {
    let mut out = Vec::new();
    out.push(Finding {
        claim:
            "Double-GPR has the smallest closed-loop lap time (paper: 78.945 s vs 79.107-79.779 s)"
                .into(),
        held: smallest(rows, Method::DoubleGpr, &|r| r.closed_loop_lap_time_s),
        evidence: list(rows, &|r| r.closed_loop_lap_time_s, "s"),
    });
    out.push(Finding {
        claim: "Double-GPR has the smallest best planned-vs-actual lap-time gap (paper: 0.066 s vs 0.205-0.755 s)".into(),
        held: smallest(rows, Method::DoubleGpr, &|r| r.best_lap_time_difference_s),
        evidence: list(rows, &|r| r.best_lap_time_difference_s, "s"),
    });
    out.push(Finding {
        claim: "Double-GPR has the smallest mean |planned-vs-actual gap| (in the paper it did not: GPR-MPC 0.282 s < Double-GPR 0.380 s)".into(),
        held: smallest(rows, Method::DoubleGpr, &|r| r.lap_time_difference_s.abs()),
        evidence: list(rows, &|r| r.lap_time_difference_s, "s"),
    });
    out.push(Finding {
        claim: "GP compensation in the MPC narrows the gap: GPR-MPC's mean gap is below Non-GPR's (paper: 0.282 s vs 0.954 s)".into(),
        held: match (find(rows, Method::GprMpc), find(rows, Method::NonGpr)) {
            (Some(a), Some(b))
                if a.lap_time_difference_s.is_finite() || b.lap_time_difference_s.is_finite() =>
            {
                // A method without a completed lap has no gap (NaN) and loses.
                Some(
                    a.lap_time_difference_s.abs() < b.lap_time_difference_s.abs()
                        || (b.lap_time_difference_s.is_nan() && a.lap_time_difference_s.is_finite()),
                )
            }
            _ => None,
        },
        evidence: list(rows, &|r| r.lap_time_difference_s, "s"),
    });
    // "Unstable": the largest spread of closed-loop lap time and gap over iterations and
    // trials, or failed laps (the paper: GPR-Plan std 0.336 s and 0.331 s, the largest).
    let gpr_plan_unstable = find(rows, Method::GprPlan).and_then(|gp| {
        if rows.len() < 2 {
            return None;
        }
        let others = rows.iter().filter(|r| r.method != gp.method);
        let mut largest = true;
        for o in others {
            if o.laps_failed > gp.laps_failed
                || (o.laps_failed == gp.laps_failed
                    && o.closed_loop_lap_time_std_s >= gp.closed_loop_lap_time_std_s)
            {
                largest = false;
            }
        }
        Some(largest)
    });
    out.push(Finding {
        claim: "GPR-Plan alone is the least stable: most failed laps, else the largest closed-loop lap-time spread (paper: std 0.336 s, the largest)".into(),
        held: gpr_plan_unstable,
        evidence: rows
            .iter()
            .map(|r| {
                format!(
                    "{} std {:.3} s, {} of {} laps failed",
                    r.method, r.closed_loop_lap_time_std_s, r.laps_failed, r.laps
                )
            })
            .collect::<Vec<_>>()
            .join(", "),
    });
    for s in fig5 {
        let (n, _) = mean_std(&s.nominal.mean);
        let (g, _) = mean_std(&s.with_gp.mean);
        out.push(Finding {
            claim: format!(
                "Fig. 5: the GP reduces the {} model's {} error on the next lap (Double-GPR)",
                s.model, s.output
            ),
            held: if n.is_finite() && g.is_finite() {
                Some(g < n)
            } else {
                None
            },
            evidence: format!(
                "mean |error| over iterations: nominal {n:.4} {u}, with GP {g:.4} {u}",
                u = s.unit
            ),
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::store::{OutputError, Seconds, Stat, Tracking};

    fn m(method: Option<Method>, it: usize, planned: f64, closed: Option<f64>) -> IterationMetrics {
        let st = |v| Stat { mean: v, std: 0.0 };
        IterationMetrics {
            trial: 0,
            method,
            iteration: it,
            plant_seed: 0,
            plan_file: String::new(),
            planned_lap_time_s: planned,
            plan_status: String::new(),
            completed: closed.is_some(),
            stop: String::new(),
            closed_loop_lap_time_s: closed,
            lap_time_difference_s: closed.map(|c| c - planned),
            tracking: Some(Tracking {
                e_y_m: st(0.1 * it as f64),
                e_vx_m_s: st(1.0),
                e_psi_rad: st(0.01),
            }),
            mpc: serde_json::Value::Null,
            laps_file: None,
            lap_rows: 0,
            gp_plan: None,
            gp_mpc: None,
            plan_model_error: Some(ModelError {
                dvy: OutputError {
                    nominal: 1.0,
                    with_gp: method.map(|_| 0.5),
                },
                dyaw_rate: OutputError {
                    nominal: 2.0,
                    with_gp: None,
                },
            }),
            mpc_model_error: None,
            seconds: Seconds::default(),
            warnings: Vec::new(),
        }
    }

    #[test]
    fn table_statistics_and_winners_follow_the_definitions() {
        let a = Method::NonGpr;
        let d = Method::DoubleGpr;
        let ms = vec![
            m(None, 0, 90.0, Some(95.0)),
            m(Some(a), 1, 80.0, Some(82.0)),
            m(Some(a), 2, 80.0, Some(84.0)),
            m(Some(d), 1, 79.0, Some(80.5)),
            m(Some(d), 2, 78.0, None),
        ];
        let s = summarise(&ms, &[d, a], 2);
        // Paper order: Non-GPR first.
        assert_eq!(s.table[0].method, "Non-GPR");
        let n = &s.table[0];
        assert_eq!(n.closed_loop_lap_time_s, 83.0);
        assert_eq!(n.closed_loop_lap_time_std_s, 1.0);
        assert_eq!(n.lap_time_difference_s, 3.0);
        assert_eq!(n.best_lap_time_difference_s, 2.0);
        assert_eq!(n.laps, 2);
        // e_y means 0.1 and 0.2: mean 0.15, std 0.05 (1e-12: two roundings of 0.1 steps).
        assert!((n.e_y_m - 0.15).abs() < 1e-12 && (n.e_y_std_m - 0.05).abs() < 1e-12);
        let dg = &s.table[1];
        assert_eq!(dg.laps_failed, 1);
        assert_eq!(dg.planning_lap_time_s, 78.5);
        assert_eq!(dg.closed_loop_lap_time_s, 80.5);
        assert!(
            s.winners
                .iter()
                .any(|(c, w)| c == "closed_loop_lap_time_s" && w == "Double-GPR")
        );
        assert_eq!(s.findings[0].held, Some(true));
        // Fig. 4 starts at the shared iteration 0.
        assert_eq!(s.fig4[1].planned.iteration, vec![0.0, 1.0, 2.0]);
        assert_eq!(s.fig4[1].planned.mean, vec![90.0, 79.0, 78.0]);
        // Fig. 5: Double-GPR's planning dvy, nominal 1.0, with GP 0.5.
        assert_eq!(s.fig5[0].nominal.mean, vec![1.0, 1.0]);
        assert_eq!(s.fig5[0].with_gp.mean, vec![0.5, 0.5]);
        let f = s
            .findings
            .iter()
            .find(|f| f.claim.contains("plan model's dvy"))
            .unwrap();
        assert_eq!(f.held, Some(true));
    }
}
