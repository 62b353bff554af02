//! The diagnosis itself: nominal identification, candidate fits, held-out scores, greedy
//! selection, the gap before and after.

use std::collections::BTreeMap;

use argmin::core::{CostFunction, Executor};
use argmin::solver::brent::BrentOpt;
use serde::{Deserialize, Serialize};

use super::DiagnoseError;
use super::effects::{Effect, Kind};
use super::eval::{self, ReplayRun};
use crate::residual::LapData;
use crate::sysid::{self, Holdout, ParamId, ShootingConfig, SysidConfig};
use crate::vehicle::{
    LoadTransferLongitudinal, Model, Profile, RoadProfile, SteeringLag, TireRelaxation,
    VehicleParams,
};

/// Iterations of the simulation-error refinement in each identification.
const SHOOTING_ITERS: u64 = 20;

/// Iterations and window stride of the simulation-error refinement in a screening that frees
/// nominal parameters (`Effect::screened_with`).
const SCREENING_SHOOTING: (u64, usize) = (1, 2);

/// Settings of the diagnosis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnoseConfig {
    /// Most effects added (greedy rounds); default 3.
    pub max_effects: usize,
    /// Samples slower than this are not used (m/s); default 5.
    pub min_speed_m_s: f64,
    /// Nominal parameters identified first and refitted with every candidate; default yaw
    /// inertia and the Pacejka `B, mu` of both axles (`C` and `E` stay: below the peak they
    /// trade off against `B` and `mu`, and a hidden effect pushed `C` to its bound; drag and
    /// rolling resistance are candidates of their own, `aero_drag` and
    /// `rolling_resistance`, so they are not nominal here).
    pub nominal_free: Vec<ParamId>,
    /// Candidates; default every effect of EFFECTS.md.
    pub candidates: Vec<Effect>,
    /// Knot spacing of the grade and bank profiles (m); default 50.
    pub knot_spacing_m: f64,
    /// Track length the profiles are periodic in (m).
    pub track_length_m: f64,
    /// Candidates whose held-out score (`2 ln LR` less the parameters' BIC penalty) is within
    /// this margin of the best's are ambiguous with it; default 10 (a BIC difference above 10
    /// is "very strong" evidence, Kass and Raftery 1995). A fraction of the score would call
    /// a 30-knot profile ambiguous with a one-parameter effect whenever both explain nearly
    /// all of a large residual.
    pub ambiguity_margin: f64,
    /// Effect signatures correlated at least this much (absolute) with the best's are
    /// collinear with it: the data cannot tell them apart; default 0.95.
    pub collinearity_threshold: f64,
    /// Iterations of each candidate's joint fit; default 40.
    pub max_iters: u64,
}

impl DiagnoseConfig {
    /// Defaults for a track of `track_length_m`.
    pub fn new(track_length_m: f64) -> Self {
        use ParamId::*;
        Self {
            max_effects: 3,
            min_speed_m_s: 5.0,
            nominal_free: vec![Izz, FrontB, FrontMu, RearB, RearMu],
            candidates: Effect::ALL.to_vec(),
            knot_spacing_m: 50.0,
            track_length_m,
            ambiguity_margin: 10.0,
            collinearity_threshold: 0.95,
            max_iters: 40,
        }
    }

    /// Checks every setting.
    pub fn validate(&self) -> Result<(), DiagnoseError> {
        let bad = |name: &str, value: String, need: &str| {
            Err(DiagnoseError::InvalidConfig {
                name: name.into(),
                value,
                need: need.into(),
            })
        };
        if !(self.min_speed_m_s.is_finite() && self.min_speed_m_s > 0.0) {
            return bad("min-speed", self.min_speed_m_s.to_string(), "> 0 m/s");
        }
        if !(self.knot_spacing_m.is_finite() && self.knot_spacing_m >= 5.0) {
            return bad(
                "knot-spacing",
                self.knot_spacing_m.to_string(),
                ">= 5 m (the track's point spacing)",
            );
        }
        if !(self.track_length_m.is_finite() && self.track_length_m > 0.0) {
            return bad(
                "track length",
                self.track_length_m.to_string(),
                "a closed track of positive length",
            );
        }
        if self.track_length_m <= 2.0 * self.knot_spacing_m {
            return bad(
                "knot-spacing",
                self.knot_spacing_m.to_string(),
                &format!(
                    "less than half the track's length ({:.1} m)",
                    self.track_length_m
                ),
            );
        }
        if self.max_effects == 0 {
            return bad("max-effects", "0".into(), ">= 1 (0 would test nothing)");
        }
        if self.candidates.is_empty() {
            return bad(
                "candidates",
                "an empty list".into(),
                "at least one effect of EFFECTS.md (or leave --candidates out for all)",
            );
        }
        if !(self.ambiguity_margin.is_finite() && self.ambiguity_margin >= 0.0) {
            return bad(
                "ambiguity-margin",
                self.ambiguity_margin.to_string(),
                "a finite score difference >= 0",
            );
        }
        if self.max_iters == 0 {
            return bad("max-iters", "0".into(), ">= 1");
        }
        Ok(())
    }
}

/// One fitted parameter of an effect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EffectParam {
    /// Name (EFFECTS.md).
    pub name: String,
    /// Value (SI).
    pub value: f64,
    /// Standard error (Gauss–Newton, optimistic on correlated samples; NaN when fixed).
    pub std_err: f64,
    /// Unit.
    pub unit: String,
    /// Whether it was held at a measured value (e.g. the track width) rather than fitted.
    pub fixed: bool,
}

/// One candidate in one round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateScore {
    /// Effect name.
    pub name: String,
    /// Fitted parameters (for profiles: their RMS and extreme, plus the knots in the vehicle).
    pub parameters: Vec<EffectParam>,
    /// Parameters added (the BIC penalty counts these).
    pub n_params: usize,
    /// Held-out RMS per fitted state with the candidate.
    pub held_rms: [f64; 3],
    /// Fraction of the held-out residual sum of squares explained, per state.
    pub explained: [f64; 3],
    /// Effective held-out samples (samples over the autocorrelation time of what remains).
    pub n_eff: f64,
    /// Held-out log-likelihood gain `N_eff sum_j ln(SSE_base,j / SSE_cand,j)` (twice the
    /// log-likelihood ratio of Gaussian residuals with per-state variance).
    pub gain: f64,
    /// `gain - n_params ln(N_eff)` (the BIC difference; positive: the effect is worth it).
    pub score: f64,
    /// Whether `score > 0` with every fitted magnitude inside its range.
    pub significant: bool,
    /// A fitted magnitude at a bound of its range (the data push it out of the physical
    /// range, so the fit measures nothing; such a candidate is not significant).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_bound: Option<String>,
    /// Why the fit failed, if it did.
    pub error: Option<String>,
    /// The augmented, refitted vehicle.
    #[serde(skip)]
    pub vehicle: Option<VehicleParams>,
}

/// One greedy round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Round {
    /// Round number (1-based).
    pub round: usize,
    /// Held-out RMS per state before this round.
    pub base_rms: [f64; 3],
    /// Every candidate, best score first.
    pub candidates: Vec<CandidateScore>,
    /// The effect chosen (none when nothing is significant).
    pub chosen: Option<String>,
    /// Correlation of each other candidate's signature with the chosen one's.
    pub signature_correlation: BTreeMap<String, f64>,
}

/// An effect the diagnosis found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoundEffect {
    /// Identifier.
    pub name: String,
    /// Parameter values.
    pub parameters: BTreeMap<String, f64>,
    /// Standard errors.
    pub std_err: BTreeMap<String, f64>,
    /// BIC score when it was chosen.
    pub score: f64,
    /// Candidates that explain the residual as well, or whose signature is collinear.
    pub ambiguous_with: Vec<String>,
    /// Fraction of the held-out residual explained per state when it was added.
    pub explained: [f64; 3],
}

/// Everything a diagnosis produces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Diagnosis {
    /// The effects found, in order.
    pub effects: Vec<FoundEffect>,
    /// The greedy rounds.
    pub rounds: Vec<Round>,
    /// Nominal identification: parameter estimates.
    pub nominal: Vec<sysid::ParamEstimate>,
    /// Held-out RMS per state of the vehicle as given.
    pub gap_input: [f64; 3],
    /// Held-out RMS per state after nominal identification (before any effect).
    pub gap_before: [f64; 3],
    /// Held-out RMS per state with the effects found.
    pub gap_after: [f64; 3],
    /// Held-out 1 s simulation-error RMS per state (`vx, vy, yaw_rate`, units of the state)
    /// before the effects: what the scores compare.
    pub sim_gap_before: [f64; 3],
    /// The same with the effects.
    pub sim_gap_after: [f64; 3],
    /// Open-loop replay of the held-out lap, nominal identified vehicle.
    pub replay_before: Option<ReplayRun>,
    /// The same with the effects.
    pub replay_after: Option<ReplayRun>,
    /// Measured states of the replayed rows.
    pub replay_measured: Vec<[f64; 6]>,
    /// Laps fitted on.
    pub laps_train: Vec<i32>,
    /// Laps held out.
    pub laps_holdout: Vec<i32>,
    /// Samples fitted on / held out.
    pub samples: (usize, usize),
    /// Warnings.
    pub warnings: Vec<String>,
    /// The nominal identified vehicle.
    pub nominal_vehicle: VehicleParams,
    /// The augmented vehicle.
    pub vehicle: VehicleParams,
}

struct Ctx<'a> {
    data: &'a LapData,
    config: &'a DiagnoseConfig,
    train: Vec<bool>,
    hold: Vec<bool>,
    holdout: Vec<i32>,
    p_start_w: f64,
    /// Simulation-error window (samples, 1 s).
    horizon: usize,
    /// The nominal parameters the data identify (`config.nominal_free` less those dropped
    /// after the first identification), refitted with every candidate.
    nominal_free: Vec<ParamId>,
}

impl Ctx<'_> {
    /// Held-out simulation-error residuals of `v`.
    fn held(&self, v: &VehicleParams) -> Vec<[f64; 3]> {
        eval::sim_residuals(self.data, &Model::new(v), &self.hold, self.horizon)
    }

    /// Sysid settings, with the simulation-error refinement's iterations and window stride
    /// (`None`: none).
    fn sysid_config(&self, shooting: Option<(u64, usize)>) -> SysidConfig {
        SysidConfig {
            min_speed_m_s: self.config.min_speed_m_s,
            holdout: Holdout::Laps(self.holdout.clone()),
            max_iters: self.config.max_iters,
            reweight_passes: 1,
            shooting: shooting.map(|(max_iters, window_stride)| ShootingConfig {
                horizon_s: 1.0,
                max_iters,
                window_stride,
            }),
            ..Default::default()
        }
    }

    fn identify(
        &self,
        v: &VehicleParams,
        free: &[ParamId],
        shooting: bool,
        stage: &str,
    ) -> Result<sysid::SysidResult, DiagnoseError> {
        self.identify_with(v, free, shooting.then_some((SHOOTING_ITERS, 1)), stage)
    }

    fn identify_with(
        &self,
        v: &VehicleParams,
        free: &[ParamId],
        shooting: Option<(u64, usize)>,
        stage: &str,
    ) -> Result<sysid::SysidResult, DiagnoseError> {
        sysid::identify(self.data, v, free, &self.sysid_config(shooting)).map_err(|source| {
            DiagnoseError::Sysid {
                stage: stage.into(),
                source,
            }
        })
    }
}

/// Parameters of an identification that are not measured: at a bound (no standard error) or,
/// when the information matrix is near-singular, the dominant members of its weakest
/// combination (components of at least 0.5 in magnitude).
fn unidentified(r: &sysid::SysidResult) -> Vec<ParamId> {
    let mut out = Vec::new();
    for (id, p) in ParamId::ALL.iter().filter_map(|id| {
        r.parameters
            .iter()
            .find(|p| p.name == id.name())
            .map(|p| (*id, p))
    }) {
        let weak = !r.identifiability.identifiable
            && r.identifiability
                .weakest
                .iter()
                .any(|(n, c)| n == &p.name && c.abs() >= 0.5);
        if !p.std_err.is_finite() || weak {
            out.push(id);
        }
    }
    out
}

/// Laps with fast samples; the held-out lap is the last complete one.
fn split(data: &LapData, min_speed: f64) -> Result<(Vec<i32>, Vec<i32>), DiagnoseError> {
    let laps: Vec<i32> = data
        .laps()
        .into_iter()
        .filter(|l| (0..data.len()).any(|i| data.lap[i] == *l && data.x[i][0] >= min_speed))
        .collect();
    if laps.len() < 2 {
        return Err(DiagnoseError::TooFewLaps {
            path: data.path.display().to_string(),
            laps: laps.len(),
            min_speed_m_s: min_speed,
        });
    }
    let complete: Vec<i32> = laps
        .iter()
        .copied()
        .filter(|l| (0..data.len()).any(|i| data.lap[i] == *l && data.lap_complete[i]))
        .collect();
    let hold = if complete.len() >= 2 {
        *complete.last().expect("two complete laps")
    } else {
        *laps.last().expect("two laps")
    };
    Ok((
        laps.iter().copied().filter(|&l| l != hold).collect(),
        vec![hold],
    ))
}

/// A starting power cap from the data: the 90th percentile of the commanded power
/// `m a_x vx` on throttle above 20 m/s (so that the cap binds on the fastest samples).
fn power_start(data: &LapData, mask: &[bool], mass_kg: f64) -> f64 {
    let mut p: Vec<f64> = (0..data.len())
        .filter(|&i| mask[i] && data.accel_cmd_m_s2[i] > 0.0 && data.x[i][0] > 20.0)
        .map(|i| mass_kg * data.accel_cmd_m_s2[i] * data.x[i][0])
        .collect();
    if p.len() < 10 {
        return 200_000.0;
    }
    p.sort_by(f64::total_cmp);
    p[(p.len() * 9) / 10].max(1000.0)
}

/// Held-out comparison of `cand` against the base residuals.
pub(super) fn score_of(
    base_sse: &[f64; 3],
    cand: &[[f64; 3]],
    n_params: usize,
) -> (f64, f64, f64, [f64; 3]) {
    let s = eval::sse(cand);
    let tau = eval::autocorrelation_time(cand)
        .into_iter()
        .fold(1.0, f64::max);
    let n_eff = cand.len() as f64 / tau;
    let ratio: f64 = (0..3)
        .map(|j| (base_sse[j].max(1e-300) / s[j].max(1e-300)).ln())
        .sum();
    let gain = n_eff * ratio;
    let explained = std::array::from_fn(|j| 1.0 - s[j] / base_sse[j].max(1e-300));
    (
        gain,
        gain - n_params as f64 * n_eff.max(2.0).ln(),
        n_eff,
        explained,
    )
}

/// Weighted training simulation-error cost of a vehicle (weights 1/RMS of the base per state).
fn weighted_cost(ctx: &Ctx, v: &VehicleParams, w: &[f64; 3]) -> f64 {
    let r = eval::sim_residuals(ctx.data, &Model::new(v), &ctx.train, ctx.horizon);
    let s = eval::sse(&r);
    (0..3).map(|j| s[j] * w[j] * w[j]).sum()
}

struct Scalar<'a, 'b> {
    ctx: &'a Ctx<'b>,
    base: &'a VehicleParams,
    effect: Effect,
    w: [f64; 3],
}

fn with_signal(base: &VehicleParams, effect: Effect, value: f64) -> VehicleParams {
    let mut v = base.clone();
    match effect {
        Effect::SteeringLag => {
            v.effects.steering_lag = Some(SteeringLag {
                tau_steer: value,
                delay: 0.0,
            })
        }
        Effect::LoadTransferLongitudinal => {
            let h_cg = v
                .effects
                .load_transfer_longitudinal
                .map_or(v.chassis.h_cg_m, |l| l.h_cg);
            v.effects.load_transfer_longitudinal = Some(LoadTransferLongitudinal {
                h_cg,
                tau_susp: value,
            })
        }
        _ => v.effects.tire_relaxation = Some(TireRelaxation { sigma: value }),
    }
    v
}

/// Name and unit of a signal effect's time constant (or length).
fn signal_name(effect: Effect) -> (&'static str, &'static str) {
    match effect {
        Effect::SteeringLag => ("tau_steer", "s"),
        Effect::LoadTransferLongitudinal => ("tau_susp", "s"),
        _ => ("sigma", "m"),
    }
}

impl CostFunction for Scalar<'_, '_> {
    type Param = f64;
    type Output = f64;
    fn cost(&self, log_value: &f64) -> Result<f64, argmin::core::Error> {
        let v = with_signal(self.base, self.effect, log_value.exp());
        Ok(weighted_cost(self.ctx, &v, &self.w))
    }
}

/// Most Steffensen steps (two rounds of nominal identification and signal fit each) of a
/// signal effect's joint fit.
const SIGNAL_STEFFENSEN_STEPS: usize = 3;

/// Change of `ln theta` below which a signal's joint fit has settled.
const SIGNAL_SETTLED: f64 = 0.005;

/// Least number of standard errors from zero for a knot of a fitted profile to be kept.
const PROFILE_KNOT_T: f64 = 3.0;

/// Fits a signal time constant by Brent's method in `ln theta`; returns it with a
/// Gauss–Newton-type standard error from the curvature of the cost.
fn fit_signal(
    ctx: &Ctx,
    base: &VehicleParams,
    effect: Effect,
    lo: f64,
    hi: f64,
) -> Result<(f64, f64), DiagnoseError> {
    let r0 = eval::rms(&eval::sim_residuals(
        ctx.data,
        &Model::new(base),
        &ctx.train,
        ctx.horizon,
    ));
    let w = std::array::from_fn(|j| 1.0 / r0[j].max(1e-9));
    let problem = Scalar {
        ctx,
        base,
        effect,
        w,
    };
    // Start of the bracket search at the geometric middle.
    // To 1e-3 in `ln theta` (0.1 %, far below the standard errors): argmin's default absolute
    // tolerance of 1e-5 takes several more simulations of the training laps.
    let brent = BrentOpt::new(lo.ln(), hi.ln()).set_tolerance(f64::EPSILON.sqrt(), 1e-3);
    let res = Executor::new(problem, brent)
        .configure(|s| s.param((lo * hi).sqrt().ln()).max_iters(60))
        .run()
        .map_err(|e| DiagnoseError::Sysid {
            stage: effect.name().into(),
            source: sysid::SysidError::Solver(e.to_string()),
        })?;
    let st = res.state();
    let best = st.best_param.unwrap_or((lo * hi).sqrt().ln());
    let theta = best.exp();
    // Curvature in theta by central differences (h = 2 % of theta); the weighted cost has
    // unit residual variance per state at the start, so var(theta) ~ 2 s^2 / C''.
    let problem = Scalar {
        ctx,
        base,
        effect,
        w,
    };
    let h = 0.02 * theta;
    let c = |t: f64| problem.cost(&t.max(1e-9).ln()).unwrap_or(f64::NAN);
    let (cm, c0, cp) = (c(theta - h), c(theta), c(theta + h));
    let curv = (cp - 2.0 * c0 + cm) / (h * h);
    let n = ctx.train.iter().filter(|&&b| b).count() as f64;
    let s2 = c0 / (3.0 * n - 1.0).max(1.0);
    let se = if curv > 0.0 {
        (2.0 * s2 / curv).sqrt()
    } else {
        f64::INFINITY
    };
    Ok((theta, se))
}

/// Least-squares profile (grade: `which = 0`, bank: `1`) from the training one-step
/// prediction errors of `base`, fitted jointly with the nominal parameters.
///
/// The profile's effect is linear to first order: a constant `sin theta = e` (`sin phi = e`)
/// over one step changes the one-step prediction by `e g_i`, where the sensitivity `g_i` is
/// taken from one prediction with a small constant profile (for the
/// bank it is less than `g h` in `vy`, as the tyres respond within the step). So the knots are
/// the Gauss–Newton solution of `err_i = g_i sin(profile(s_i))` in the state the profile acts
/// on, `s_i` the step's midpoint. (Through the step's speed change the grade also moves the
/// yaw rate in a slow hairpin, where the yaw error has structure of its own that would then
/// set a knot; so the profile explains its own state only.)
///
/// The nominal parameters (`ctx.nominal_free`) enter the same Gauss–Newton step as nuisance
/// columns, linearised by finite differences, in all three states: identified without the
/// profile they are biased by it (the tyres took up the bank), and a profile fitted on them
/// alone takes up their errors in the other corners as small banks on a flat road. Their step
/// is not applied here; the joint identification that follows refits them with the profile.
///
/// Knots start every `knot_spacing_m`; those at least [`PROFILE_KNOT_T`] standard errors from
/// zero mark the regions where the road is graded or banked. A real bank is often one corner
/// a few tens of metres long, which the coarse grid smears over two hat functions, while a
/// fine grid everywhere fits the one training lap's transient errors on the flat road. So
/// only the regions get knots every eighth of the spacing, fitted as a penalised spline: a
/// penalty on their second differences per region, chosen by AIC on the effective number of
/// parameters (the usual choice of a smoothing parameter; BIC's `ln n` per parameter smooths
/// a short bank away). A grade closes over the lap (see [`sparse_profile_fit`]). Returns the
/// profile, the mean standard error of its free knots, their number and the effective number
/// of parameters.
fn fit_profile(ctx: &Ctx, base: &VehicleParams, which: usize) -> (Profile, f64, usize, f64) {
    let length = ctx.config.track_length_m;
    let n = ((length / ctx.config.knot_spacing_m).round() as usize).max(3);
    let dk = length / n as f64;
    let errors = |v: &VehicleParams| eval::one_step_errors(ctx.data, &Model::new(v), &ctx.train);
    let e0 = errors(base);
    const EPS: f64 = 1e-3;
    let constant = Some(RoadProfile {
        profile: Profile {
            length_m: length,
            s_m: vec![0.0, 0.5 * length],
            value_rad: vec![EPS.asin(); 2],
        },
    });
    let mut vp = base.clone();
    if which == 0 {
        vp.effects.road_grade = constant;
    } else {
        vp.effects.road_bank = constant;
    }
    let ep = errors(&vp);
    // Nuisance columns: the change of the prediction per unit of each nominal parameter.
    let mp = crate::vehicle::ModelParams::from_vehicle(base);
    let nuisance: Vec<(OneStepErrors, f64)> = ctx
        .nominal_free
        .iter()
        .filter_map(|&id| {
            let p0 = id.get(&mp)?;
            let h = 1e-3 * p0.abs().max(1e-3);
            let mut v = base.clone();
            id.write(&mut v, p0 + h);
            Some((errors(&v), h))
        })
        .collect();
    let m = nuisance.len();
    let rows: Vec<ProfileRow> = (0..e0.len())
        .filter_map(|r| {
            let (i, e) = e0[r];
            let e1 = ep[r].1;
            let cols: Vec<[f64; 3]> = nuisance
                .iter()
                .map(|(ek, h)| std::array::from_fn(|jj| (e[jj] - ek[r].1[jj]) / h))
                .collect();
            let finite = e.iter().chain(&e1).all(|x| x.is_finite())
                && cols.iter().flatten().all(|x| x.is_finite());
            if !finite {
                return None;
            }
            let d = ctx.data;
            let s = d.s_m[i] + 0.5 * (d.x[i + 1][5] - d.x[i][5]);
            Some(ProfileRow {
                s: s.rem_euclid(length),
                g: (e[which] - e1[which]) / EPS,
                cols,
                e,
            })
        })
        .collect();
    let pd = ProfileData {
        rows: &rows,
        which,
        m,
        length,
    };
    let zero = |knots: Vec<f64>| Profile {
        length_m: length,
        value_rad: vec![0.0; knots.len()],
        s_m: knots,
    };
    let uniform: Vec<f64> = (0..n).map(|i| i as f64 * dk).collect();
    // Weights: each state's inverse error variance over its autocorrelation time (the one-step
    // errors of neighbouring samples are not independent), first of the base's errors, then
    // of the residuals of a dense fit; fixed for every round, so that the criteria compare
    // the same likelihood.
    let weights_of = |res: &[[f64; 3]]| -> [f64; 3] {
        let tau = eval::autocorrelation_time(res);
        let ms = eval::sse(res);
        std::array::from_fn(|jj| {
            let var = ms[jj] / res.len().max(1) as f64;
            if var > 0.0 {
                1.0 / (var * tau[jj])
            } else {
                0.0
            }
        })
    };
    let base_res: Vec<[f64; 3]> = rows.iter().map(|r| r.e).collect();
    let Some(first) = sparse_profile_fit(&pd, &uniform, weights_of(&base_res), None, &[]) else {
        return (zero(uniform), f64::NAN, 0, 0.0);
    };
    let w = weights_of(&first.dense_residuals);
    let Some(coarse) = sparse_profile_fit(&pd, &uniform, w, None, &[]) else {
        return (zero(uniform), f64::NAN, 0, 0.0);
    };
    // Regions: runs of the coarse fit's kept knots, from the zero knot before a run to the
    // zero knot after it (arc lengths, the end past `length` when the run wraps).
    let kept_c: Vec<bool> = (0..n).map(|i| coarse.values[i] != 0.0).collect();
    let mut regions: Vec<(f64, f64)> = Vec::new();
    if kept_c.iter().any(|&k| !k) {
        for i in 0..n {
            let j = (i + 1) % n;
            if !kept_c[i] && kept_c[j] {
                let mut e = j;
                while kept_c[e] {
                    e = (e + 1) % n;
                }
                let (a, mut b) = (i as f64 * dk, e as f64 * dk);
                if b <= a {
                    b += length;
                }
                regions.push((a, b));
            }
        }
    }
    // Within the regions, knots every eighth of the spacing, all free; elsewhere the coarse
    // grid's zeros.
    let inside = |s: f64, (a, b): (f64, f64)| {
        let u = if s < a { s + length } else { s };
        u > a + 1e-9 && u < b - 1e-9
    };
    const SUBDIVIDE: usize = 8;
    // Knots, whether each is free, and the region whose penalty it carries.
    let (mut knots, mut free, mut region_of) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let a = uniform[i];
        let mid = regions.iter().position(|&r| inside(a + 0.5 * dk, r));
        knots.push(a);
        let at = regions.iter().position(|&r| inside(a, r));
        free.push(at.is_some());
        region_of.push(at);
        if let Some(r) = mid {
            for q in 1..SUBDIVIDE {
                knots.push(a + q as f64 * dk / SUBDIVIDE as f64);
                free.push(true);
                region_of.push(Some(r));
            }
        }
    }
    let aic = |f: &SparseFit| f.chi2 + 2.0 * f.dof;
    let mut best = coarse;
    if !regions.is_empty() {
        // The penalty's scale: the data's weight of one fine knot.
        let scale = {
            let f = sparse_profile_fit(&pd, &knots, w, Some(&free), &[]);
            f.map_or(1.0, |f| {
                let v: Vec<f64> = f.kept.iter().map(|&i| f.se_sparse[i]).collect();
                let mean_var = v.iter().map(|s| s * s).sum::<f64>() / v.len().max(1) as f64;
                if mean_var > 0.0 { 1.0 / mean_var } else { 1.0 }
            })
        };
        // Each region its own penalty (a narrow bank needs less smoothing than a long one):
        // one common exponent on a grid of whole decades first, then one sweep over the
        // regions, each region's exponent moved by half decades with the others fixed; the
        // lowest AIC wins.
        let fit_with = |expo: &[i32]| {
            let smooth: Vec<f64> = region_of
                .iter()
                .map(|r| r.map_or(0.0, |r: usize| scale * 10f64.powf(0.5 * expo[r] as f64)))
                .collect();
            sparse_profile_fit(&pd, &knots, w, Some(&free), &smooth)
        };
        let mut best_expo: Option<Vec<i32>> = None;
        for e in (-6..=8).step_by(2) {
            let ex = vec![e; regions.len()];
            if let Some(f) = fit_with(&ex)
                && aic(&f) < aic(&best)
            {
                best = f;
                best_expo = Some(ex);
            }
        }
        if let Some(mut expo) = best_expo {
            for r in 0..regions.len() {
                let centre = expo[r];
                for d in [-3, -2, -1, 1, 2, 3] {
                    let mut ex = expo.clone();
                    ex[r] = centre + d;
                    if let Some(f) = fit_with(&ex)
                        && aic(&f) < aic(&best)
                    {
                        best = f;
                        expo = ex;
                    }
                }
            }
        }
    }
    let k = best.kept.len();
    let se_kept = if k > 0 {
        best.kept.iter().map(|&i| best.se_sparse[i]).sum::<f64>() / k as f64
    } else {
        f64::NAN
    };
    let fit = Profile {
        length_m: length,
        value_rad: best
            .values
            .iter()
            .map(|v| v.clamp(-0.99, 0.99).asin())
            .collect(),
        s_m: best.knots,
    };
    (fit, se_kept, k, best.dof)
}

/// One step of the training laps in the profile's fit (see [`fit_profile`]).
struct ProfileRow {
    /// Arc length of the step's midpoint (m).
    s: f64,
    /// Change of the prediction of the profile's own state per unit `sin` of the profile.
    g: f64,
    /// Change of the prediction per unit of each nominal parameter, per state.
    cols: Vec<[f64; 3]>,
    /// One-step error of the base, per state.
    e: [f64; 3],
}

/// One-step errors per row index, as [`eval::one_step_errors`] returns them.
type OneStepErrors = Vec<(usize, [f64; 3])>;

/// The rows of a profile's fit and what they are (see [`fit_profile`]).
struct ProfileData<'a> {
    rows: &'a [ProfileRow],
    /// 0: grade (acts on `vx`), 1: bank (`vy`).
    which: usize,
    /// Number of nuisance columns per row.
    m: usize,
    /// Track length the profile is periodic in (m).
    length: f64,
}

/// One sparse least-squares profile on given knots (see [`fit_profile`]).
struct SparseFit {
    knots: Vec<f64>,
    /// `sin` of the profile at the knots; zero where a knot was not kept.
    values: Vec<f64>,
    /// Standard errors of the sparse fit's kept knots (NaN elsewhere).
    se_sparse: Vec<f64>,
    kept: Vec<usize>,
    /// Effective number of the profile's parameters (the kept knots when not smoothed).
    dof: f64,
    /// Weighted sum of squared errors of the sparse fit.
    chi2: f64,
    /// Residuals of the dense fit (empty when the free knots were given).
    dense_residuals: Vec<[f64; 3]>,
}

/// Fits `err = g sin(profile(s)) + J dp` on the periodic hat basis of `knots` and the `m`
/// nuisance columns, each state weighted by `w`; keeps the knots in `free` (or, without it,
/// those at least [`PROFILE_KNOT_T`] standard errors from zero) and fits those again (with
/// the nuisance columns) on the data alone, with `smooth[i]` times the squared second
/// difference centred on knot `i` added when `smooth` is not empty. A grade (`which = 0`) is
/// held to `int sin(theta) ds = 0` over the lap. `None` when the normal equations are
/// singular.
fn sparse_profile_fit(
    pd: &ProfileData,
    knots: &[f64],
    w: [f64; 3],
    free: Option<&[bool]>,
    smooth: &[f64],
) -> Option<SparseFit> {
    let &ProfileData {
        rows,
        which,
        m,
        length,
    } = pd;
    let n = knots.len();
    let nz = n + m;
    // Hat weights of a sample: the knot at or before `s` and the next one (wrapping).
    let hat = |s: f64| {
        let i0 = knots.partition_point(|&k| k <= s).max(1) - 1;
        let i1 = (i0 + 1) % n;
        let end = if i1 == 0 { length } else { knots[i1] };
        let w1 = ((s - knots[i0]) / (end - knots[i0])).clamp(0.0, 1.0);
        (i0, i1, 1.0 - w1, w1)
    };
    // The nonzero entries of one row's design in state `jj`.
    let entries = |r: &ProfileRow, jj: usize| {
        let mut v: Vec<(usize, f64)> = Vec::with_capacity(2 + m);
        if jj == which {
            let (i0, i1, w0, w1) = hat(r.s);
            v.push((i0, w0 * r.g));
            v.push((i1, w1 * r.g));
        }
        v.extend(r.cols.iter().enumerate().map(|(k, c)| (n + k, c[jj])));
        v
    };
    // Normal equations (hat basis: tridiagonal + wrap, plus the nuisance block) with a
    // second-difference penalty on the knots that only fills knots the laps do not cover
    // (weight 1e-3 of a typical sample's).
    let mut a = faer::Mat::<f64>::zeros(nz, nz);
    let mut b = faer::Mat::<f64>::zeros(nz, 1);
    let mut gg_sum = 0.0;
    for r in rows {
        gg_sum += w[which] * r.g * r.g;
        for (jj, &wj) in w.iter().enumerate() {
            let ent = entries(r, jj);
            for &(p, vp) in &ent {
                b[(p, 0)] += wj * vp * r.e[jj];
                for &(q, vq) in &ent {
                    a[(p, q)] += wj * vp * vq;
                }
            }
        }
    }
    let a_data = a.clone();
    let lambda = 1e-3 * gg_sum / rows.len().max(1) as f64;
    for i in 0..n {
        let (im, ip) = ((i + n - 1) % n, (i + 1) % n);
        // (x_{i-1} - 2 x_i + x_{i+1})^2 summed: D^T D.
        for (p, cp) in [(im, 1.0), (i, -2.0), (ip, 1.0)] {
            for (q, cq) in [(im, 1.0), (i, -2.0), (ip, 1.0)] {
                a[(p, q)] += lambda * cp * cq;
            }
        }
    }
    use faer::linalg::solvers::Solve;
    let residuals = |z: &dyn Fn(usize) -> f64| -> Vec<[f64; 3]> {
        rows.iter()
            .map(|r| {
                std::array::from_fn(|jj| {
                    r.e[jj] - entries(r, jj).iter().map(|&(p, v)| v * z(p)).sum::<f64>()
                })
            })
            .collect()
    };
    // Sparse profile: a road is flat but where it is graded or banked (a bank is often a few
    // corners of a lap), and each knot is a parameter the score pays for. Only the knots
    // whose dense value is at least PROFILE_KNOT_T standard errors from zero are kept; the
    // rest are zero and the kept ones are fitted again on the data alone. (With `free` given
    // the dense fit is skipped: its inverse is the costly part of the smoothing search.)
    let (kept, dense_residuals): (Vec<usize>, Vec<[f64; 3]>) = match free {
        Some(f) => ((0..n).filter(|&i| f[i]).collect(), Vec::new()),
        None => {
            let llt = a.as_ref().llt(faer::Side::Lower).ok()?;
            let x = llt.solve(b.as_ref());
            let inv = llt.solve(faer::Mat::<f64>::identity(nz, nz).as_ref());
            let kept = (0..n)
                .filter(|&i| x[(i, 0)].abs() >= PROFILE_KNOT_T * inv[(i, i)].max(0.0).sqrt())
                .collect();
            (kept, residuals(&|p| x[(p, 0)]))
        }
    };
    let cols: Vec<usize> = kept.iter().copied().chain(n..nz).collect();
    let k = cols.len();
    let mut z = vec![0.0; nz];
    let mut se_sparse = vec![f64::NAN; n];
    let mut dof = kept.len() as f64;
    if k > 0 {
        let mut ak = faer::Mat::<f64>::zeros(k, k);
        let mut bk = faer::Mat::<f64>::zeros(k, 1);
        for (p, &i) in cols.iter().enumerate() {
            bk[(p, 0)] = b[(i, 0)];
            for (q, &j) in cols.iter().enumerate() {
                ak[(p, q)] = a_data[(i, j)];
            }
            // A trace of ridge for a knot the laps hardly cover.
            ak[(p, p)] += 1e-9 * lambda;
        }
        let ak_data = ak.clone();
        if which == 0 && !kept.is_empty() {
            // A closed circuit climbs as much as it descends: `int sin(theta) ds = 0` over the
            // lap, as a stiff penalty on the kept knots' hat integrals. (Without it a constant
            // grade is a rolling resistance by another name.)
            let c: Vec<f64> = kept
                .iter()
                .map(|&i| {
                    let prev = if i == 0 {
                        knots[n - 1] - length
                    } else {
                        knots[i - 1]
                    };
                    let next = if i + 1 == n { length } else { knots[i + 1] };
                    0.5 * (next - prev)
                })
                .collect();
            let diag = (0..kept.len()).fold(0.0f64, |d, p| d.max(ak[(p, p)]));
            let cc: f64 = c.iter().map(|x| x * x).sum();
            let kappa = 1e6 * diag / cc.max(1e-300);
            for (p, cp) in c.iter().enumerate() {
                for (q, cq) in c.iter().enumerate() {
                    ak[(p, q)] += kappa * cp * cq;
                }
            }
        }
        if !smooth.is_empty() {
            // Second differences centred on the kept knots; a knot not kept is zero.
            let pos = |i: usize| cols[..kept.len()].iter().position(|&c| c == i);
            for &i in &kept {
                let d: Vec<(usize, f64)> = [((i + n - 1) % n, 1.0), (i, -2.0), ((i + 1) % n, 1.0)]
                    .into_iter()
                    .filter_map(|(j, c)| pos(j).map(|p| (p, c)))
                    .collect();
                for &(p, cp) in &d {
                    for &(q, cq) in &d {
                        ak[(p, q)] += smooth[i] * cp * cq;
                    }
                }
            }
        }
        if let Ok(l) = ak.as_ref().llt(faer::Side::Lower) {
            let xk = l.solve(bk.as_ref());
            let inv_k = l.solve(faer::Mat::<f64>::identity(k, k).as_ref());
            for (p, &i) in cols.iter().enumerate() {
                z[i] = xk[(p, 0)];
                if i < n {
                    se_sparse[i] = inv_k[(p, p)].max(0.0).sqrt();
                }
            }
            // Effective number of parameters: the trace of the smoother.
            let h = &inv_k * &ak_data;
            dof = (0..k).map(|p| h[(p, p)]).sum::<f64>() - m as f64;
        }
    }
    let chi2 = residuals(&|p| z[p])
        .iter()
        .map(|r| (0..3).map(|jj| w[jj] * r[jj] * r[jj]).sum::<f64>())
        .sum();
    Some(SparseFit {
        knots: knots.to_vec(),
        values: z[..n].to_vec(),
        se_sparse,
        kept,
        dof,
        chi2,
        dense_residuals,
    })
}

/// The effect's own parameters of an identification (`ids`), with a note in `at_bound` when
/// one is at a bound of its range.
fn effect_params(
    r: &sysid::SysidResult,
    effect: Effect,
    ids: &[ParamId],
    at_bound: &mut Option<String>,
) -> Vec<EffectParam> {
    let mut params: Vec<EffectParam> = r
        .parameters
        .iter()
        .filter(|p| ids.iter().any(|id| id.name() == p.name))
        .map(|p| EffectParam {
            name: p.name.clone(),
            value: p.value,
            std_err: p.std_err,
            unit: p.unit.clone(),
            fixed: false,
        })
        .collect();
    if let (Effect::TireLoadSensitivity, Some(t)) =
        (effect, r.vehicle.effects.tire_load_sensitivity)
    {
        params.push(EffectParam {
            name: "track_width".into(),
            value: t.track_width,
            std_err: f64::NAN,
            unit: "m".into(),
            fixed: true,
        });
    }
    if let Some(c) = params.iter_mut().find(|p| p.name == "cxw") {
        c.unit = "kg/m".into();
    }
    // sysid gives no standard error for a parameter at its bound.
    if let Some(p) = params.iter().find(|p| !p.fixed && !p.std_err.is_finite()) {
        *at_bound = Some(format!(
            "{} = {:.4} is at a bound of its range",
            p.name, p.value
        ));
    }
    params
}

/// A candidate with a time constant on a signal (`steering_lag`, `tire_relaxation`) and the
/// model parameters `ids` acting through it (`load_transfer_longitudinal`).
///
/// The time constant is fitted by Brent's method with the parameters held; the joint fit is a
/// fixed point: the parameters identified again with the time constant at its value, then the
/// value fitted again on them (a lag held out of the nominal identification is partly absorbed
/// by it, as a larger yaw inertia, and the value fitted on that base is too small). Plain alternation converges linearly (the error falls by
/// about half per round for a lag), so each pair of rounds is extrapolated by Steffensen's
/// method in `ln theta`.
#[allow(clippy::too_many_arguments)]
fn signal_candidate(
    ctx: &Ctx,
    base: &VehicleParams,
    effect: Effect,
    ids: &[ParamId],
    lo: f64,
    hi: f64,
    joint: bool,
    at_bound: &mut Option<String>,
) -> Result<(VehicleParams, Vec<EffectParam>, usize), DiagnoseError> {
    let mut free = if joint {
        ctx.nominal_free.clone()
    } else {
        Vec::new()
    };
    free.extend(ids);
    // With model parameters, they are identified first without the lag (quasi-static).
    let mut last = None;
    let mut b = base.clone();
    if !ids.is_empty() {
        let r = ctx.identify(
            &effect.augment(base, ctx.p_start_w),
            &free,
            true,
            effect.name(),
        )?;
        b = r.vehicle.clone();
        last = Some(r);
    }
    let (mut theta, mut se) = fit_signal(ctx, &b, effect, lo, hi)?;
    // Screening stops here, with the parameters fitted without the lag (every round screens
    // every candidate, and each identification costs seconds); the joint fit finds the fixed
    // point (with nothing to identify, there is none to find).
    if joint && !free.is_empty() {
        let round = |theta: f64, b: &VehicleParams| {
            let r = ctx.identify(&with_signal(b, effect, theta), &free, true, effect.name())?;
            let (t, se) = fit_signal(ctx, &r.vehicle, effect, lo, hi)?;
            Ok::<_, DiagnoseError>((t, se, r))
        };
        let mut start = theta;
        for _ in 0..SIGNAL_STEFFENSEN_STEPS {
            let (t1, s1, r1) = round(start, &b)?;
            (theta, se, b) = (t1, s1, r1.vehicle.clone());
            last = Some(r1);
            let (l0, l1) = (start.ln(), t1.ln());
            if (l1 - l0).abs() < SIGNAL_SETTLED {
                break;
            }
            let (t2, s2, r2) = round(t1, &b)?;
            (theta, se, b) = (t2, s2, r2.vehicle.clone());
            last = Some(r2);
            let l2 = t2.ln();
            if (l2 - l1).abs() < SIGNAL_SETTLED {
                break;
            }
            let den = l2 - 2.0 * l1 + l0;
            let next = if den.abs() > 1e-12 {
                l0 - (l1 - l0).powi(2) / den
            } else {
                l2
            };
            start = next.clamp(lo.ln(), hi.ln()).exp();
        }
    }
    let mut params = match &last {
        Some(r) if !ids.is_empty() => effect_params(r, effect, ids, at_bound),
        _ => Vec::new(),
    };
    let (name, unit) = signal_name(effect);
    // Within 1 % of either end of the range: the optimum is the range's edge, not a measured
    // value, except that a lag on the model parameters' signal below the lower end is no
    // measurable lag: the quasi-static model.
    let quasi_static = !ids.is_empty() && theta < lo * 1.01;
    if quasi_static {
        (theta, se) = (0.0, f64::NAN);
    } else if theta < lo * 1.01 || theta > hi / 1.01 {
        *at_bound = Some(format!(
            "{name} = {theta:.4} is at a bound of its range [{lo}, {hi}]"
        ));
    }
    let v = with_signal(&b, effect, theta);
    params.push(EffectParam {
        name: name.into(),
        value: theta,
        std_err: se,
        unit: unit.into(),
        fixed: false,
    });
    if effect == Effect::SteeringLag {
        // A 20 Hz log cannot separate a pure delay from a lag of the same mean delay: the
        // delay is held at 0 and `tau_steer` carries the whole mean delay.
        params.push(EffectParam {
            name: "delay".into(),
            value: 0.0,
            std_err: f64::NAN,
            unit: "s".into(),
            fixed: true,
        });
    }
    Ok((v, params, ids.len() + 1))
}

/// Fits one candidate on the training laps and scores it on the held-out lap.
fn fit_candidate(
    ctx: &Ctx,
    base: &VehicleParams,
    base_sse: &[f64; 3],
    effect: Effect,
    joint: bool,
) -> Result<CandidateScore, DiagnoseError> {
    let nominal = &ctx.nominal_free;
    let mut at_bound = None;
    let (vehicle, parameters, n_params) = match effect.kind() {
        Kind::Params(ids) => {
            let start = effect.augment(base, ctx.p_start_w);
            // Screening: the effect's own parameters on the identified base; the joint fit
            // frees the nominal parameters with them.
            let mut free = if joint {
                nominal.clone()
            } else {
                effect
                    .screened_with()
                    .iter()
                    .copied()
                    .filter(|p| nominal.contains(p))
                    .collect()
            };
            free.extend(&ids);
            // A screening that frees nominal parameters takes one iteration of the
            // simulation-error refinement on every other window; the joint fit refines it. The
            // full refinement of six parameters costs more than all the other candidates'
            // screenings together (the diagnosis bench: 120 s with it, 55 s with this one
            // iteration, 51 s with the equation error alone). The equation error alone misses
            // the effect on laps at 0.7 of the grip limit (it sends the yaw inertia a third
            // off); this iteration names it.
            let iters = if joint || effect.screened_with().is_empty() {
                Some((SHOOTING_ITERS, 1))
            } else {
                Some(SCREENING_SHOOTING)
            };
            let r = ctx.identify_with(&start, &free, iters, effect.name())?;
            let params = effect_params(&r, effect, &ids, &mut at_bound);
            (r.vehicle, params, ids.len())
        }
        Kind::Signal { lo, hi } => {
            signal_candidate(ctx, base, effect, &[], lo, hi, joint, &mut at_bound)?
        }
        Kind::ParamsAndSignal { ids, lo, hi } => {
            signal_candidate(ctx, base, effect, &ids, lo, hi, joint, &mut at_bound)?
        }
        Kind::Profile(which) => {
            let with_profile = |v: &VehicleParams, p: Option<&Profile>| {
                let mut v = v.clone();
                let rp = p.map(|p| RoadProfile { profile: p.clone() });
                if which == 0 {
                    v.effects.road_grade = rp;
                } else {
                    v.effects.road_bank = rp;
                }
                v
            };
            let (mut profile, mut se, mut knots, mut dof) = fit_profile(ctx, base, which);
            let mut v = with_profile(base, Some(&profile));
            if joint {
                // One round of block coordinate descent: the nominal parameters with the
                // profile, then the profile again on them. The nominal parameters identified
                // without the profile are biased by it, and the first profile takes up their
                // errors in the other corners as small banks or grades on a flat road.
                let r = ctx.identify(&v, nominal, true, effect.name())?.vehicle;
                (profile, se, knots, dof) = fit_profile(ctx, &with_profile(&r, None), which);
                v = with_profile(&r, Some(&profile));
            }
            // RMS along the track (the knots are not evenly spaced), on a 1 m grid.
            let grid = (profile.length_m.ceil() as usize).max(1);
            let ds = profile.length_m / grid as f64;
            let rms = ((0..grid)
                .map(|i| profile.eval(i as f64 * ds).powi(2))
                .sum::<f64>()
                / grid as f64)
                .sqrt();
            let vals = &profile.value_rad;
            let max = vals.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let nm = if which == 0 { "theta" } else { "phi" };
            let params = vec![
                EffectParam {
                    name: format!("{nm}_rms"),
                    value: rms,
                    std_err: se,
                    unit: "rad".into(),
                    fixed: false,
                },
                EffectParam {
                    name: format!("{nm}_max_abs"),
                    value: max,
                    std_err: se,
                    unit: "rad".into(),
                    fixed: false,
                },
                EffectParam {
                    name: format!("{nm}_knots"),
                    value: knots as f64,
                    std_err: f64::NAN,
                    unit: "1".into(),
                    fixed: true,
                },
                EffectParam {
                    name: format!("{nm}_dof"),
                    value: dof,
                    std_err: f64::NAN,
                    unit: "1".into(),
                    fixed: true,
                },
            ];
            // The score pays for the effective number of parameters of the smoothed knots.
            (v, params, dof.ceil() as usize)
        }
    };
    let cand = ctx.held(&vehicle);
    let (gain, score, n_eff, explained) = score_of(base_sse, &cand, n_params);
    Ok(CandidateScore {
        name: effect.name().into(),
        parameters,
        n_params,
        held_rms: eval::rms(&cand),
        explained,
        n_eff,
        gain,
        score,
        significant: score > 0.0 && gain.is_finite() && at_bound.is_none(),
        at_bound,
        error: None,
        vehicle: Some(vehicle),
    })
}

/// Correlation of two effects' signatures (change of `f` against the base, each state scaled
/// by the base residual RMS, stacked) on the training rows.
fn signature_correlation(
    ctx: &Ctx,
    base: &VehicleParams,
    a: &VehicleParams,
    b: &VehicleParams,
) -> f64 {
    let f0 = eval::model_derivatives(ctx.data, &Model::new(base), &ctx.train);
    let fa = eval::model_derivatives(ctx.data, &Model::new(a), &ctx.train);
    let fb = eval::model_derivatives(ctx.data, &Model::new(b), &ctx.train);
    let r0 = eval::rms(&eval::residuals(ctx.data, &Model::new(base), &ctx.train));
    let mut xa = Vec::with_capacity(3 * f0.len());
    let mut xb = Vec::with_capacity(3 * f0.len());
    for j in 0..3 {
        let w = 1.0 / r0[j].max(1e-9);
        for i in 0..f0.len() {
            xa.push((fa[i][j] - f0[i][j]) * w);
            xb.push((fb[i][j] - f0[i][j]) * w);
        }
    }
    // Uncentred: a signature is a change of the model, its mean matters.
    let dot: f64 = xa.iter().zip(&xb).map(|(p, q)| p * q).sum();
    let na = xa.iter().map(|p| p * p).sum::<f64>().sqrt();
    let nb = xb.iter().map(|p| p * p).sum::<f64>().sqrt();
    if na > 0.0 && nb > 0.0 {
        dot / (na * nb)
    } else {
        0.0
    }
}

/// Runs the diagnosis of `vehicle` on `data` (see the module docs). `progress` is called
/// with a short message before each fit.
pub fn diagnose(
    data: &LapData,
    vehicle: &VehicleParams,
    config: &DiagnoseConfig,
    progress: &dyn Fn(&str),
) -> Result<Diagnosis, DiagnoseError> {
    config.validate()?;
    let (laps_train, laps_holdout) = split(data, config.min_speed_m_s)?;
    let fast = |i: usize| data.x[i][0] >= config.min_speed_m_s;
    let train: Vec<bool> = (0..data.len())
        .map(|i| fast(i) && laps_train.contains(&data.lap[i]))
        .collect();
    let hold: Vec<bool> = (0..data.len())
        .map(|i| fast(i) && laps_holdout.contains(&data.lap[i]))
        .collect();
    let step = data.sample_step_s().unwrap_or(0.05);
    let mut ctx = Ctx {
        nominal_free: config.nominal_free.clone(),
        horizon: ((1.0 / step).round() as usize).max(2),
        data,
        config,
        p_start_w: power_start(data, &train, vehicle.chassis.mass_kg),
        train,
        hold,
        holdout: laps_holdout.clone(),
    };
    let mut warnings = Vec::new();
    let gap_input = eval::rms(&eval::residuals(data, &Model::new(vehicle), &ctx.hold));

    // 1. Nominal parameters, with the simulation-error refinement (a parameter error must
    //    not look like an effect).
    progress("nominal sysid");
    let mut nom = ctx.identify(
        vehicle,
        &config.nominal_free,
        true,
        "the nominal parameters",
    )?;
    for w in &nom.warnings {
        warnings.push(format!("nominal identification: {w}"));
    }
    // A parameter the data do not determine, or one pushed to its bound, is not a measurement
    // but a sink for whatever the model lacks (a hidden effect drove the rear `mu` of laps
    // below the grip limit to its bound and took the effect's signature with it). Such
    // parameters keep the vehicle file's values and the rest is identified again.
    let dropped = unidentified(&nom);
    if !dropped.is_empty() && dropped.len() < ctx.nominal_free.len() {
        ctx.nominal_free.retain(|p| !dropped.contains(p));
        let names = |ps: &[ParamId]| ps.iter().map(|p| p.name()).collect::<Vec<_>>().join(", ");
        warnings.push(format!(
            "nominal identification: {} kept at the vehicle file's value (not determined by \
             these laps); identified again with {}",
            names(&dropped),
            names(&ctx.nominal_free)
        ));
        progress("nominal sysid (reduced)");
        nom = ctx.identify(vehicle, &ctx.nominal_free, true, "the nominal parameters")?;
        for w in &nom.warnings {
            warnings.push(format!("nominal identification (reduced): {w}"));
        }
    }
    let nominal_vehicle = nom.vehicle.clone();
    let mut base = nominal_vehicle.clone();
    let mut base_res = ctx.held(&base);
    let gap_before = eval::rms(&eval::residuals(data, &Model::new(&base), &ctx.hold));
    let sim_before = eval::rms(&base_res);

    // 2. Greedy search.
    let mut effects = Vec::new();
    let mut rounds = Vec::new();
    let mut chosen_effects: Vec<Effect> = Vec::new();
    for round in 1..=config.max_effects {
        let base_sse = eval::sse(&base_res);
        let mut cands: Vec<CandidateScore> = Vec::new();
        for &e in &config.candidates {
            if chosen_effects.contains(&e) || e.present(&base) {
                continue;
            }
            progress(&format!("round {round}: {}", e.name()));
            match fit_candidate(&ctx, &base, &base_sse, e, false) {
                Ok(c) => cands.push(c),
                Err(err) => cands.push(CandidateScore {
                    name: e.name().into(),
                    parameters: Vec::new(),
                    n_params: 0,
                    held_rms: [f64::NAN; 3],
                    explained: [f64::NAN; 3],
                    n_eff: 0.0,
                    gain: f64::NAN,
                    score: f64::NEG_INFINITY,
                    significant: false,
                    at_bound: None,
                    error: Some(err.to_string()),
                    vehicle: None,
                }),
            }
        }
        // Significant candidates first (a higher score at a bound is not a measurement), then
        // by score.
        cands.sort_by(|a, b| {
            b.significant
                .cmp(&a.significant)
                .then(b.score.total_cmp(&a.score))
        });
        // The best screened candidate, refitted jointly with the nominal parameters, and with
        // it every significant candidate whose signature is collinear with its (the same
        // residual explained another way: a grade profile follows a drag error on laps
        // that repeat the same speed along s). The best joint score is chosen if significant.
        let mut best: Option<CandidateScore> = None;
        if let Some(first) = cands.first().filter(|c| c.significant) {
            let mut contenders = vec![0];
            if let Some(fv) = &first.vehicle {
                for (k, c) in cands.iter().enumerate().skip(1) {
                    let Some(cv) = c.vehicle.as_ref().filter(|_| c.significant) else {
                        continue;
                    };
                    let rho = signature_correlation(&ctx, &base, fv, cv);
                    if rho.abs() >= config.collinearity_threshold {
                        contenders.push(k);
                    }
                }
            }
            let first_score = first.score;
            let mut chosen = None;
            for &k in &contenders {
                let e = Effect::parse(&cands[k].name)?;
                progress(&format!("round {round}: joint fit of {}", e.name()));
                let j = fit_candidate(&ctx, &base, &base_sse, e, true)?;
                if j.significant && best.as_ref().is_none_or(|b| j.score > b.score) {
                    best = Some(j.clone());
                    chosen = Some(k);
                } else if k == 0 && !j.significant {
                    warnings.push(format!(
                        "round {round}: {} was significant with the nominal parameters held \
                         (score {first_score:.1}) but not once they were refitted with it \
                         (score {:.1})",
                        e.name(),
                        j.score
                    ));
                }
                cands[k] = j;
            }
            // The chosen candidate first, the others in their order.
            if let Some(k) = chosen {
                let c = cands.remove(k);
                cands.insert(0, c);
            }
        }
        let mut corr = BTreeMap::new();
        let mut round_rec = Round {
            round,
            base_rms: eval::rms(&base_res),
            candidates: Vec::new(),
            chosen: None,
            signature_correlation: BTreeMap::new(),
        };
        let Some(best) = best else {
            round_rec.candidates = cands;
            rounds.push(round_rec);
            break;
        };
        let bv = best
            .vehicle
            .clone()
            .expect("a significant candidate has a vehicle");
        let mut ambiguous = Vec::new();
        for c in cands.iter().skip(1) {
            let Some(cv) = &c.vehicle else { continue };
            let rho = signature_correlation(&ctx, &base, &bv, cv);
            corr.insert(c.name.clone(), rho);
            if c.significant
                && (c.score >= best.score - config.ambiguity_margin
                    || rho.abs() >= config.collinearity_threshold)
            {
                ambiguous.push(c.name.clone());
            }
        }
        let effect = Effect::parse(&best.name)?;
        effects.push(FoundEffect {
            name: best.name.clone(),
            parameters: best
                .parameters
                .iter()
                .map(|p| (p.name.clone(), p.value))
                .collect(),
            std_err: best
                .parameters
                .iter()
                .map(|p| (p.name.clone(), p.std_err))
                .collect(),
            score: best.score,
            ambiguous_with: ambiguous,
            explained: best.explained,
        });
        chosen_effects.push(effect);
        base = bv;
        base_res = ctx.held(&base);
        round_rec.chosen = Some(best.name.clone());
        round_rec.signature_correlation = corr;
        round_rec.candidates = cands;
        rounds.push(round_rec);
    }
    let gap_after = eval::rms(&eval::residuals(data, &Model::new(&base), &ctx.hold));
    let sim_after = eval::rms(&base_res);
    let rows = eval::longest_run(data, laps_holdout[0], config.min_speed_m_s);
    let replay_before = eval::replay(data, &Model::new(&nominal_vehicle), &rows);
    let replay_after = eval::replay(data, &Model::new(&base), &rows);
    Ok(Diagnosis {
        effects,
        rounds,
        nominal: nom.parameters,
        gap_input,
        gap_before,
        gap_after,
        sim_gap_before: sim_before,
        sim_gap_after: sim_after,
        replay_before,
        replay_after,
        replay_measured: rows.iter().map(|&i| data.x[i]).collect(),
        laps_train,
        laps_holdout,
        samples: (
            ctx.train.iter().filter(|&&b| b).count(),
            ctx.hold.iter().filter(|&&b| b).count(),
        ),
        warnings,
        nominal_vehicle,
        vehicle: base,
    })
}

#[cfg(test)]
mod profile_tests {
    use super::*;

    /// Rows every metre of a `length` m lap with sensitivity `g` and the error a profile
    /// `truth(s)` (its `sin`) makes; no nuisance columns.
    fn rows_of(length: f64, g: f64, truth: impl Fn(f64) -> f64) -> Vec<ProfileRow> {
        (0..length as usize)
            .map(|i| {
                let s = i as f64 + 0.5;
                let mut e = [0.0; 3];
                e[0] = g * truth(s);
                e[1] = g * truth(s);
                ProfileRow {
                    s,
                    g,
                    cols: Vec::new(),
                    e,
                }
            })
            .collect()
    }

    fn uniform(length: f64, n: usize) -> Vec<f64> {
        (0..n).map(|i| i as f64 * length / n as f64).collect()
    }

    #[test]
    fn a_constant_grade_cannot_stand_for_a_resistance_but_a_constant_bank_is_fitted() {
        let length = 1000.0;
        let rows = rows_of(length, 0.5, |_| 0.01);
        let knots = uniform(length, 20);
        let free = vec![true; 20];
        let w = [1e4, 1e4, 1e4];
        let fit = |which| {
            let pd = ProfileData {
                rows: &rows,
                which,
                m: 0,
                length,
            };
            sparse_profile_fit(&pd, &knots, w, Some(&free), &[]).unwrap()
        };
        // A closed lap climbs as much as it descends: the grade's mean is zero.
        let grade = fit(0);
        let mean = grade.values.iter().sum::<f64>() / 20.0;
        assert!(mean.abs() < 1e-6, "grade mean {mean}");
        // A bank has no such constraint: 0.01 everywhere.
        let bank = fit(1);
        for v in &bank.values {
            assert!((v - 0.01).abs() < 1e-6, "bank knot {v}");
        }
    }

    #[test]
    fn the_penalised_spline_resolves_a_short_bank_the_coarse_grid_smears() {
        // A 20 m raised-cosine bank of 0.08 rad at s = 500 m.
        let length = 1000.0;
        let bump = |s: f64| {
            let u = (s - 490.0) / 20.0;
            if (0.0..=1.0).contains(&u) {
                0.08 * 0.5 * (1.0 - (2.0 * std::f64::consts::PI * u).cos())
            } else {
                0.0
            }
        };
        let rows = rows_of(length, 0.5, bump);
        let pd = ProfileData {
            rows: &rows,
            which: 1,
            m: 0,
            length,
        };
        let w = [1e4, 1e4, 1e4];
        let coarse = uniform(length, 20);
        let c = sparse_profile_fit(&pd, &coarse, w, Some(&[true; 20]), &[]).unwrap();
        // RMS difference from the bank along the lap, relative to the bank's RMS.
        let error = |knots: &[f64], values: &[f64]| {
            let p = Profile {
                length_m: length,
                s_m: knots.to_vec(),
                value_rad: values.to_vec(),
            };
            let (mut e2, mut t2) = (0.0, 0.0);
            for i in 0..length as usize {
                let s = i as f64;
                e2 += (p.eval(s) - bump(s)).powi(2);
                t2 += bump(s).powi(2);
            }
            (e2 / t2).sqrt()
        };
        let coarse_error = error(&coarse, &c.values);
        // 50 m hats smear the 20 m bank.
        assert!(coarse_error > 0.5, "coarse error {coarse_error}");
        // Knots every 6.25 m over 450-550 m, a light penalty there: within 15 % (lines
        // between knots h = 6.25 m apart miss a curvature f'' = 0.0039 /m^2 by up to
        // h^2 f'' / 8 = 0.019 rad, a quarter of the peak; 12 % in RMS), the flat road outside
        // the region zero.
        let mut knots = Vec::new();
        let mut free = Vec::new();
        for &k in &coarse {
            knots.push(k);
            free.push(k > 450.0 && k < 550.0);
            if (450.0..550.0).contains(&k) {
                for q in 1..8 {
                    knots.push(k + q as f64 * 6.25);
                    free.push(true);
                }
            }
        }
        let smooth: Vec<f64> = free.iter().map(|&f| if f { 1.0 } else { 0.0 }).collect();
        let f = sparse_profile_fit(&pd, &knots, w, Some(&free), &smooth).unwrap();
        let fine_error = error(&knots, &f.values);
        assert!(fine_error < 0.15, "fine error {fine_error}");
        for (k, v) in knots.iter().zip(&f.values) {
            if !(450.0..=550.0).contains(k) {
                assert_eq!(*v, 0.0, "knot at {k}");
            }
        }
        // The penalty makes the spline cost fewer parameters than its free knots.
        assert!(
            f.dof < f.kept.len() as f64,
            "dof {} of {}",
            f.dof,
            f.kept.len()
        );
    }
}
