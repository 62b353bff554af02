//! Files of `pitwall sysid`: the identified vehicle (TOML with provenance), the Markdown report
//! body and the replay table.

use std::fmt::Write;
use std::path::Path;

use serde::Serialize;

use super::{SysidConfig, SysidResult};
use crate::artefact::{Header, InputRef};
use crate::residual::RESIDUAL_NAMES;
use crate::vehicle::{VEHICLE_SCHEMA, VEHICLE_VERSION, VehicleError, VehicleParams};

/// Schema of the provenance record sysid writes into the vehicle file.
pub const SYSID_SCHEMA: &str = "pitwall.sysid";
/// Its version.
pub const SYSID_VERSION: u32 = 1;

#[derive(Serialize)]
struct ParamRecord {
    value: f64,
    std_err: f64,
    initial: f64,
    unit: String,
    key: String,
}

#[derive(Serialize)]
struct Provenance<'a> {
    schema: &'static str,
    version: u32,
    method: &'static str,
    converged: bool,
    fitted_on: &'a [InputRef],
    laps_fit: &'a [i32],
    laps_holdout: &'a [i32],
    samples_fit: usize,
    samples_holdout: usize,
    free: Vec<String>,
    parameters: toml::Table,
    correlation: &'a [Vec<f64>],
    rms_before: toml::Table,
    rms_after: toml::Table,
    validation_on: &'a str,
    identifiable: bool,
    condition_number: f64,
    autocorrelation_samples: f64,
    warnings: &'a [String],
}

/// A table keyed by residual name (`dvx`, ...).
pub fn by_state(v: &[f64; 6]) -> toml::Table {
    RESIDUAL_NAMES
        .iter()
        .zip(v)
        .map(|(n, x)| (n.to_string(), toml::Value::Float(*x)))
        .collect()
}

/// The identified vehicle with header (inputs, config) and provenance filled in.
pub fn identified_vehicle(
    result: &SysidResult,
    inputs: &[&Path],
    config: &SysidConfig,
) -> VehicleParams {
    let header = Header::new(VEHICLE_SCHEMA, VEHICLE_VERSION)
        .with_inputs(inputs)
        .with_config(&serde_json::Value::String(
            serde_json::to_string(config).unwrap_or_default(),
        ));
    let parameters: toml::Table = result
        .parameters
        .iter()
        .map(|p| {
            let rec = ParamRecord {
                value: p.value,
                std_err: p.std_err,
                initial: p.initial,
                unit: p.unit.clone(),
                key: p.key.clone(),
            };
            (
                p.name.clone(),
                toml::Value::try_from(rec).expect("plain record serialises"),
            )
        })
        .collect();
    let prov = Provenance {
        schema: SYSID_SCHEMA,
        version: SYSID_VERSION,
        method: "equation-error Levenberg-Marquardt with 1/RMS reweighting, then short-horizon \
                 simulation error (multiple shooting pinned to the measurements); Gauss-Newton \
                 covariance",
        converged: result.converged,
        fitted_on: &header.inputs,
        laps_fit: &result.laps_fit,
        laps_holdout: &result.laps_holdout,
        samples_fit: result.samples_fit,
        samples_holdout: result.samples_holdout,
        free: result.parameters.iter().map(|p| p.name.clone()).collect(),
        parameters,
        correlation: &result.correlation,
        rms_before: by_state(&result.rms_before),
        rms_after: by_state(&result.rms_after),
        validation_on: &result.validation_on,
        identifiable: result.identifiability.identifiable,
        condition_number: result.identifiability.condition_number,
        autocorrelation_samples: result.autocorrelation_samples,
        warnings: &result.warnings,
    };
    let mut v = result.vehicle.clone();
    v.name = format!("{} (identified by pitwall sysid)", result.vehicle.name);
    v.provenance = match toml::Value::try_from(&prov) {
        Ok(toml::Value::Table(t)) => Some(t),
        _ => None,
    };
    v.header = header;
    v
}

/// Writes the identified vehicle atomically; reads it back to prove it loads.
pub fn write_vehicle(path: &Path, v: &VehicleParams) -> Result<(), VehicleError> {
    v.save(path)?;
    VehicleParams::load(path).map(|_| ())
}

/// The replay as CSV: time, then measured / initial / identified per state (empty after a
/// simulation ended).
pub fn replay_csv(result: &SysidResult) -> Option<String> {
    let r = result.replay.as_ref()?;
    let names = ["vx", "vy", "yaw_rate", "e_psi", "e_y", "s"];
    let mut s = String::from("t");
    for n in names {
        let _ = write!(s, ",{n}_measured,{n}_initial,{n}_identified");
    }
    s.push('\n');
    let cell = |v: Option<&[f64; 6]>, j: usize| v.map_or(String::new(), |x| format!("{:.6}", x[j]));
    for (k, t) in r.t_s.iter().enumerate() {
        let _ = write!(s, "{t:.3}");
        for j in 0..6 {
            let _ = write!(
                s,
                ",{},{},{}",
                cell(r.measured.get(k), j),
                cell(r.initial.get(k), j),
                cell(r.identified.get(k), j)
            );
        }
        s.push('\n');
    }
    Some(s)
}

/// The Markdown report body.
pub fn markdown(result: &SysidResult, input: &str, figures: &[(String, String)]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# System identification\n");
    let _ = writeln!(
        s,
        "Input: `{input}`; fitted on laps {:?} ({} samples), validated on {} ({} samples). \
         Converged: **{}**.\n",
        result.laps_fit,
        result.samples_fit,
        result.validation_on,
        result.samples_holdout,
        result.converged
    );
    if !result.warnings.is_empty() {
        let _ = writeln!(s, "## Warnings\n");
        for w in &result.warnings {
            let _ = writeln!(s, "- {w}");
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s, "## Parameters\n");
    let _ = writeln!(
        s,
        "| parameter | unit | initial | identified | std. error | relative |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for p in &result.parameters {
        let _ = writeln!(
            s,
            "| {} | {} | {:.6} | {:.6} | {:.3e} | {:.2} % |",
            p.name,
            p.unit,
            p.initial,
            p.value,
            p.std_err,
            100.0 * p.std_err / p.value.abs().max(1e-12)
        );
    }
    let _ = writeln!(
        s,
        "\nStandard errors are from the Gauss-Newton covariance and assume independent samples; \
         the residuals' integrated autocorrelation time is {:.1} samples, so they are optimistic \
         by about a factor {:.1}.\n",
        result.autocorrelation_samples,
        result.autocorrelation_samples.sqrt()
    );
    let _ = writeln!(s, "## Correlation of the estimates\n");
    let _ = write!(s, "| |");
    for p in &result.parameters {
        let _ = write!(s, " {} |", p.name);
    }
    let _ = writeln!(s);
    let _ = write!(s, "|---|");
    for _ in &result.parameters {
        let _ = write!(s, "---|");
    }
    let _ = writeln!(s);
    for (i, p) in result.parameters.iter().enumerate() {
        let _ = write!(s, "| {} |", p.name);
        for v in &result.correlation[i] {
            let _ = write!(s, " {v:+.2} |");
        }
        let _ = writeln!(s);
    }
    let id = &result.identifiability;
    let _ = writeln!(
        s,
        "\nIdentifiability: condition number of the scaled information matrix {:.3e}; weakest \
         combination {:?}; identifiable: {}.\n",
        id.condition_number, id.weakest, id.identifiable
    );
    let _ = writeln!(
        s,
        "## Residual RMS (equation error, units of the state derivative)\n"
    );
    let _ = writeln!(
        s,
        "| state | held-out before | held-out after | training before | training after |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for (j, n) in RESIDUAL_NAMES.iter().enumerate() {
        let _ = writeln!(
            s,
            "| {n} | {:.4e} | {:.4e} | {:.4e} | {:.4e} |",
            result.rms_before[j],
            result.rms_after[j],
            result.rms_train_before[j],
            result.rms_train_after[j]
        );
    }
    let _ = writeln!(s, "\n## Solver stages\n");
    let _ = writeln!(
        s,
        "| stage | iterations | cost start | cost best | termination | converged |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for st in &result.stages {
        let _ = writeln!(
            s,
            "| {} | {} | {:.6e} | {:.6e} | {} | {} |",
            st.stage, st.iterations, st.cost_start, st.cost_best, st.termination, st.converged
        );
    }
    if let Some(r) = &result.replay {
        let _ = writeln!(
            s,
            "\n## Open-loop replay of lap {} (recorded inputs, RK4)\n",
            r.lap
        );
        let _ = writeln!(
            s,
            "Simulated {:.1} s with the starting and {:.1} s with the identified parameters \
             (a simulation ends when it leaves the road or stops).\n",
            r.t_s
                .get(r.initial.len().saturating_sub(1))
                .map_or(0.0, |t| t - r.t_s[0]),
            r.t_s
                .get(r.identified.len().saturating_sub(1))
                .map_or(0.0, |t| t - r.t_s[0])
        );
        let _ = writeln!(
            s,
            "| state | RMS first 5 s, initial | identified | RMS whole replay, initial | identified |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|");
        for (j, n) in ["vx", "vy", "yaw_rate", "e_psi", "e_y", "s"]
            .iter()
            .enumerate()
        {
            let _ = writeln!(
                s,
                "| {n} | {:.4} | {:.4} | {:.4} | {:.4} |",
                r.rms_5s_initial[j], r.rms_5s_identified[j], r.rms_initial[j], r.rms_identified[j]
            );
        }
    }
    if !figures.is_empty() {
        let _ = writeln!(s, "\n## Figures\n");
        for (cap, path) in figures {
            let _ = writeln!(s, "![{cap}]({path})\n");
        }
    }
    s
}
