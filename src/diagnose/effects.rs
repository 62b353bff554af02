//! The candidate effects: how each one augments a vehicle file, which of its parameters are
//! fitted and how (names and parameters from `../shared/spec/EFFECTS.md`).
//!
//! Three kinds of parameterisation:
//! - **model parameters** (`aero_downforce`, `aero_drag`, `rolling_resistance`,
//!   `load_transfer_longitudinal`, `tire_load_sensitivity`, `combined_slip`,
//!   `steering_offset`, `power_limit`): entries of [`crate::vehicle::ModelParams`], fitted by
//!   sysid's Levenberg–Marquardt with num-dual Jacobians together with the nominal parameters;
//! - **signal filters** (`steering_lag`, `tire_relaxation`): one time constant acting on a
//!   recorded signal over time, which num-dual cannot reach through the filter; fitted by
//!   Brent's method (argmin) on the training simulation error with the nominal parameters at
//!   their identified values; the joint fit alternates it with the nominal identification;
//! - **both** (`load_transfer_longitudinal`: `h_cg` and the suspension's lag `tau_susp`, the
//!   plant's load transfer following the ground forces through a first-order lag): the model
//!   parameters by Levenberg–Marquardt, alternated with the time constant by Brent's method;
//! - **profiles** (`road_grade`, `road_bank`): `theta(s)`, `phi(s)` as periodic piecewise-linear
//!   functions of arc length; the one-step prediction error (no differentiated data) is linear
//!   in `sin theta` (`-g sin theta` in `vx'`) and `sin phi` (`g sin phi` across the road, seen
//!   at the heading error, and the bank's share of the load) to first order, so the knots are
//!   a Gauss–Newton least-squares solution (faer), with the nominal parameters as nuisance
//!   columns (identified without the profile they are biased by it). Knots every
//!   `knot_spacing_m` at least 3 standard errors from zero mark the graded or banked regions;
//!   only these get knots every eighth of the spacing, fitted as a penalised spline with a
//!   penalty per region chosen by AIC (a grade also closes: a circuit climbs as much as it
//!   descends, so a constant grade cannot stand in for a rolling resistance). The rest is
//!   flat road, and the score pays for the
//!   spline's effective number of parameters (a bank on a few corners is a few parameters,
//!   not one per knot of the lap). The nominal parameters are then refitted with the profile,
//!   and the profile once more on them.

use serde::{Deserialize, Serialize};

use super::DiagnoseError;
use crate::sysid::ParamId;
use crate::vehicle::{
    AeroDownforce, AeroDrag, CombinedSlip, LoadTransferLongitudinal, PowerLimit, RollingResistance,
    SteeringOffset, TireLoadSensitivity, VehicleParams,
};

/// A named effect of `../shared/spec/EFFECTS.md`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[allow(missing_docs)]
pub enum Effect {
    AeroDownforce,
    AeroDrag,
    RollingResistance,
    RoadGrade,
    RoadBank,
    LoadTransferLongitudinal,
    TireLoadSensitivity,
    CombinedSlip,
    SteeringLag,
    SteeringOffset,
    PowerLimit,
    TireRelaxation,
}

/// How an effect's parameters are fitted.
#[derive(Debug, Clone, PartialEq)]
pub enum Kind {
    /// Model parameters fitted with the nominal ones.
    Params(Vec<ParamId>),
    /// A time constant in `[lo, hi]` (log scale search).
    Signal {
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// A profile along the track: `0` grade (in `vx'`), `1` bank (in `vy'`).
    Profile(usize),
    /// Model parameters and a time constant in `[lo, hi]` on a signal they act through (the
    /// load transfer's height and its suspension lag); the lower bound stands for no
    /// measurable lag (quasi-static).
    ParamsAndSignal {
        /// The model parameters.
        ids: Vec<ParamId>,
        /// Lower bound of the time constant.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
}

impl Effect {
    /// Every effect, in the order of EFFECTS.md.
    pub const ALL: [Effect; 12] = [
        Self::AeroDownforce,
        Self::AeroDrag,
        Self::RollingResistance,
        Self::RoadGrade,
        Self::RoadBank,
        Self::LoadTransferLongitudinal,
        Self::TireLoadSensitivity,
        Self::CombinedSlip,
        Self::SteeringLag,
        Self::SteeringOffset,
        Self::PowerLimit,
        Self::TireRelaxation,
    ];

    /// Identifier.
    pub fn name(self) -> &'static str {
        match self {
            Self::AeroDownforce => "aero_downforce",
            Self::AeroDrag => "aero_drag",
            Self::RollingResistance => "rolling_resistance",
            Self::RoadGrade => "road_grade",
            Self::RoadBank => "road_bank",
            Self::LoadTransferLongitudinal => "load_transfer_longitudinal",
            Self::TireLoadSensitivity => "tire_load_sensitivity",
            Self::CombinedSlip => "combined_slip",
            Self::SteeringLag => "steering_lag",
            Self::SteeringOffset => "steering_offset",
            Self::PowerLimit => "power_limit",
            Self::TireRelaxation => "tire_relaxation",
        }
    }

    /// In words, for the verdict.
    pub fn words(self) -> &'static str {
        match self {
            Self::AeroDownforce => "aerodynamic downforce",
            Self::AeroDrag => "a different aerodynamic drag",
            Self::RollingResistance => "a different rolling resistance",
            Self::RoadGrade => "the road grade",
            Self::RoadBank => "the road banking",
            Self::LoadTransferLongitudinal => "longitudinal load transfer",
            Self::TireLoadSensitivity => "tyre load sensitivity",
            Self::CombinedSlip => "combined slip (the friction ellipse)",
            Self::SteeringLag => "a steering lag",
            Self::SteeringOffset => "a steering offset",
            Self::PowerLimit => "an engine power limit",
            Self::TireRelaxation => "tyre relaxation",
        }
    }

    /// Parses a name.
    pub fn parse(name: &str) -> Result<Self, DiagnoseError> {
        Self::ALL
            .iter()
            .copied()
            .find(|e| e.name() == name.trim())
            .ok_or_else(|| DiagnoseError::UnknownEffect {
                name: name.into(),
                known: Self::ALL.map(|e| e.name()).join(", "),
            })
    }

    /// Whether the vehicle already has it.
    pub fn present(self, v: &VehicleParams) -> bool {
        let e = &v.effects;
        match self {
            Self::AeroDownforce => e.aero_downforce.is_some(),
            Self::AeroDrag => e.aero_drag.is_some(),
            Self::RollingResistance => e.rolling_resistance.is_some(),
            Self::RoadGrade => e.road_grade.is_some(),
            Self::RoadBank => e.road_bank.is_some(),
            Self::LoadTransferLongitudinal => e.load_transfer_longitudinal.is_some(),
            Self::TireLoadSensitivity => e.tire_load_sensitivity.is_some(),
            Self::CombinedSlip => e.combined_slip.is_some(),
            Self::SteeringLag => e.steering_lag.is_some(),
            Self::SteeringOffset => e.steering_offset.is_some(),
            Self::PowerLimit => e.power_limit.is_some(),
            Self::TireRelaxation => e.tire_relaxation.is_some(),
        }
    }

    /// How the effect is fitted.
    pub fn kind(self) -> Kind {
        use ParamId::*;
        match self {
            Self::AeroDownforce => Kind::Params(vec![ClA, AeroBalanceFront]),
            Self::AeroDrag => Kind::Params(vec![Cxw]),
            Self::RollingResistance => Kind::Params(vec![Rx]),
            // Pitch response of a race car's suspension: 0 (stiff, quasi-static) to a few
            // hundred ms.
            Self::LoadTransferLongitudinal => Kind::ParamsAndSignal {
                ids: vec![HCg],
                lo: 0.005,
                hi: 0.5,
            },
            Self::TireLoadSensitivity => Kind::Params(vec![KLoad]),
            Self::CombinedSlip => Kind::Params(vec![EllipseExponent]),
            Self::SteeringOffset => Kind::Params(vec![SteerOffset]),
            Self::PowerLimit => Kind::Params(vec![PMax]),
            // A by-wire actuator and tyre twist: a few ms to a few hundred ms.
            Self::SteeringLag => Kind::Signal { lo: 0.002, hi: 0.3 },
            // Relaxation lengths of car tyres: centimetres to a few metres.
            Self::TireRelaxation => Kind::Signal { lo: 0.02, hi: 3.0 },
            Self::RoadGrade => Kind::Profile(0),
            Self::RoadBank => Kind::Profile(1),
        }
    }

    /// Nominal parameters freed with the effect's own even when it is screened (the others
    /// are held at their identified values until the joint fit).
    ///
    /// A lower friction at high load is what the nominal identification already fitted as a
    /// lower `mu` (and a steeper `B` for the same cornering stiffness), and the yaw moments of
    /// the uneven wheel loads as a different yaw inertia: with those held, `k_load` has nothing
    /// left to explain and fits 0. Freed, it takes the grip loss back from them (laps with it
    /// hidden: `k_load` 0 with them held, 0 with the tyres alone freed, 0.095 with the tyres
    /// and the inertia; truth 0.12).
    pub fn screened_with(self) -> &'static [ParamId] {
        use ParamId::*;
        match self {
            Self::TireLoadSensitivity => &[Izz, FrontB, FrontMu, RearB, RearMu],
            _ => &[],
        }
    }

    /// `v` with the effect's table added at a neutral starting point (model-parameter effects).
    ///
    /// Starts are generic, not the plant's values: `cl_a` 0.5 m^2 with the static front share
    /// (no balance change at first), drag and rolling resistance at the nominal values (the
    /// table then replaces them), `h_cg` 0.25 m, `k_load` 0.05, ellipse exponent 3, no offset,
    /// and `p_max` at `p_start_w` (from the data: a cap that binds on the fastest throttle
    /// samples, so that its gradient is not zero).
    pub fn augment(self, v: &VehicleParams, p_start_w: f64) -> VehicleParams {
        let mut out = v.clone();
        let e = &mut out.effects;
        let static_front = v.chassis.lr_m / v.wheelbase_m();
        match self {
            Self::AeroDownforce => {
                e.aero_downforce = Some(AeroDownforce {
                    cl_a: 0.5,
                    aero_balance_front: static_front,
                })
            }
            Self::AeroDrag => {
                e.aero_drag = Some(AeroDrag {
                    cxw: v.cxw_kg_per_m(),
                })
            }
            Self::RollingResistance => {
                e.rolling_resistance = Some(RollingResistance { rx: v.rx_n() })
            }
            Self::LoadTransferLongitudinal => {
                e.load_transfer_longitudinal = Some(LoadTransferLongitudinal {
                    h_cg: 0.25,
                    tau_susp: 0.0,
                })
            }
            Self::TireLoadSensitivity => {
                e.tire_load_sensitivity = Some(TireLoadSensitivity {
                    k_load: 0.05,
                    track_width: v.chassis.track_width_m,
                })
            }
            Self::CombinedSlip => {
                e.combined_slip = Some(CombinedSlip {
                    ellipse_exponent: 3.0,
                })
            }
            Self::SteeringOffset => e.steering_offset = Some(SteeringOffset { steer_offset: 0.0 }),
            Self::PowerLimit => e.power_limit = Some(PowerLimit { p_max: p_start_w }),
            Self::SteeringLag | Self::TireRelaxation | Self::RoadGrade | Self::RoadBank => {}
        }
        out
    }

    /// The fitted state most affected (index into `vx, vy, yaw_rate`), for the verdict.
    pub fn main_state(self) -> usize {
        match self {
            Self::AeroDrag | Self::RollingResistance | Self::RoadGrade | Self::PowerLimit => 0,
            Self::LoadTransferLongitudinal | Self::SteeringLag => 2,
            _ => 1,
        }
    }
}
