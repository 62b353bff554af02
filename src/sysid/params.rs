//! The identifiable parameters: names, where they live in [`ModelParams`] and in the vehicle
//! file, and the scaling transforms that keep them in range.
//!
//! The optimiser works on dimensionless `p` with `p = 0` at the starting value and a unit of
//! `p` about a relative change of order one (a well-conditioned problem whatever the units):
//! positive parameters through a logistic map of `ln theta` between physically plausible
//! bounds ([`ParamId::transform`]); Pacejka `C` in (0.3, 2), `E` in (-10, 1), shares in
//! (0, 1) and the ellipse exponent in (1, 20) through a logistic map of `theta`; the steering
//! offset additively in units of 0.01 rad. Bounds hold by construction, so the solver is
//! unconstrained.

use serde::{Deserialize, Serialize};

use super::SysidError;
use crate::vehicle::{ModelParams, VehicleParams};

/// A parameter sysid can free.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[allow(missing_docs)]
pub enum ParamId {
    Mass,
    Lf,
    Lr,
    Izz,
    Cxw,
    Rx,
    FrontB,
    FrontC,
    FrontE,
    FrontMu,
    RearB,
    RearC,
    RearE,
    RearMu,
    ClA,
    AeroBalanceFront,
    HCg,
    KLoad,
    EllipseExponent,
    SteerOffset,
    PMax,
}

/// How a parameter maps from the optimiser's `p`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transform {
    /// `theta = theta0 exp(p)` (positive).
    Log,
    /// `theta = lo + (hi - lo) sigma(p + logit((theta0 - lo) / (hi - lo)))`.
    Logistic {
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// `theta = hi - (hi - theta0) exp(p)` (below `hi`).
    Below {
        /// Upper bound.
        hi: f64,
    },
    /// `theta = lo + (theta0 - lo) exp(p)` (above `lo`).
    Above {
        /// Lower bound.
        lo: f64,
    },
    /// `ln theta = ln lo + (ln hi - ln lo) sigma(p + p0)`: positive and within `[lo, hi]`,
    /// with unit steps in `p` about relative changes of `theta`.
    LogBounded {
        /// Lower bound (> 0).
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// `theta = theta0 + scale p`.
    Affine {
        /// Units of `p`.
        scale: f64,
    },
}

impl ParamId {
    /// Every parameter.
    pub const ALL: [ParamId; 21] = [
        Self::Mass,
        Self::Lf,
        Self::Lr,
        Self::Izz,
        Self::Cxw,
        Self::Rx,
        Self::FrontB,
        Self::FrontC,
        Self::FrontE,
        Self::FrontMu,
        Self::RearB,
        Self::RearC,
        Self::RearE,
        Self::RearMu,
        Self::ClA,
        Self::AeroBalanceFront,
        Self::HCg,
        Self::KLoad,
        Self::EllipseExponent,
        Self::SteerOffset,
        Self::PMax,
    ];

    /// Name in `--free`, JSON and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mass => "mass",
            Self::Lf => "lf",
            Self::Lr => "lr",
            Self::Izz => "izz",
            Self::Cxw => "cxw",
            Self::Rx => "rx",
            Self::FrontB => "front_b",
            Self::FrontC => "front_c",
            Self::FrontE => "front_e",
            Self::FrontMu => "front_mu",
            Self::RearB => "rear_b",
            Self::RearC => "rear_c",
            Self::RearE => "rear_e",
            Self::RearMu => "rear_mu",
            Self::ClA => "cl_a",
            Self::AeroBalanceFront => "aero_balance_front",
            Self::HCg => "h_cg",
            Self::KLoad => "k_load",
            Self::EllipseExponent => "ellipse_exponent",
            Self::SteerOffset => "steer_offset",
            Self::PMax => "p_max",
        }
    }

    /// Unit, for reports.
    pub fn unit(self) -> &'static str {
        match self {
            Self::Mass => "kg",
            Self::Lf | Self::Lr | Self::HCg => "m",
            Self::Izz => "kg m^2",
            Self::Cxw => "kg/m",
            Self::Rx => "N",
            Self::FrontB | Self::RearB => "1/rad",
            Self::ClA => "m^2",
            Self::SteerOffset => "rad",
            Self::PMax => "W",
            _ => "1",
        }
    }

    /// The transform from `p` for a start at `start`: physically plausible bounds, wide
    /// enough not to matter for a sensible car, that stop a fit on data the model cannot
    /// explain from running off to `1e14` (it then sits on a bound, and a warning says so).
    /// Relative bounds (x/5 .. x5) for inertia and power, (x/2 .. x2) for mass and geometry.
    pub fn transform(self, start: f64) -> Transform {
        let s = start.abs();
        let lb = |lo: f64, hi: f64| Transform::LogBounded {
            lo: lo.min(s / 2.0).max(1e-12),
            hi: hi.max(2.0 * s),
        };
        match self {
            Self::Mass | Self::Lf | Self::Lr => lb(s / 2.0, 2.0 * s),
            Self::Izz | Self::PMax => lb(s / 5.0, 5.0 * s),
            Self::Cxw => lb(1e-4, 5.0),
            Self::Rx => lb(1.0, 5000.0),
            Self::FrontB | Self::RearB => lb(0.5, 50.0),
            Self::FrontMu | Self::RearMu => lb(0.1, 4.0),
            Self::ClA => lb(1e-3, 20.0),
            Self::HCg => lb(0.01, 3.0),
            Self::FrontC | Self::RearC => Transform::Logistic {
                lo: 0.3f64.min(s / 2.0),
                hi: 2.0,
            },
            Self::FrontE | Self::RearE => Transform::Logistic {
                lo: (-10.0f64).min(start - 1.0),
                hi: 1.0,
            },
            Self::AeroBalanceFront | Self::KLoad => Transform::Logistic { lo: 0.0, hi: 1.0 },
            Self::EllipseExponent => Transform::Logistic {
                lo: 1.0,
                hi: 20.0f64.max(2.0 * s),
            },
            Self::SteerOffset => Transform::Affine { scale: 0.01 },
        }
    }

    /// A typical magnitude: the start when the vehicle's value sits on a bound (e.g. `rx = 0`).
    fn typical(self) -> f64 {
        match self {
            Self::Cxw => 0.1,
            Self::Rx => 100.0,
            Self::ClA => 0.5,
            Self::KLoad => 0.1,
            Self::AeroBalanceFront => 0.5,
            Self::EllipseExponent => 2.0,
            _ => 1.0,
        }
    }

    /// The effect table the parameter needs, if it is an augmentation parameter.
    pub fn effect(self) -> Option<&'static str> {
        match self {
            Self::ClA | Self::AeroBalanceFront => Some("aero_downforce"),
            Self::HCg => Some("load_transfer_longitudinal"),
            Self::KLoad => Some("tire_load_sensitivity"),
            Self::EllipseExponent => Some("combined_slip"),
            Self::SteerOffset => Some("steering_offset"),
            Self::PMax => Some("power_limit"),
            _ => None,
        }
    }

    /// The field of `p` this parameter is (None when its augmentation is absent).
    pub fn slot<T>(self, p: &mut ModelParams<T>) -> Option<&mut T> {
        Some(match self {
            Self::Mass => &mut p.mass_kg,
            Self::Lf => &mut p.lf_m,
            Self::Lr => &mut p.lr_m,
            Self::Izz => &mut p.izz_kg_m2,
            Self::Cxw => &mut p.cxw_kg_per_m,
            Self::Rx => &mut p.rx_n,
            Self::FrontB => &mut p.front.b,
            Self::FrontC => &mut p.front.c,
            Self::FrontE => &mut p.front.e,
            Self::FrontMu => &mut p.front.mu,
            Self::RearB => &mut p.rear.b,
            Self::RearC => &mut p.rear.c,
            Self::RearE => &mut p.rear.e,
            Self::RearMu => &mut p.rear.mu,
            Self::ClA => &mut p.downforce.as_mut()?.0,
            Self::AeroBalanceFront => &mut p.downforce.as_mut()?.1,
            Self::HCg => p.load_transfer_h_m.as_mut()?,
            Self::KLoad => &mut p.load_sensitivity.as_mut()?.0,
            Self::EllipseExponent => p.ellipse_exponent.as_mut()?,
            Self::SteerOffset => p.steer_offset_rad.as_mut()?,
            Self::PMax => p.p_max_w.as_mut()?,
        })
    }

    /// The value in `p`.
    pub fn get(self, p: &ModelParams<f64>) -> Option<f64> {
        let mut q = p.clone();
        self.slot(&mut q).map(|v| *v)
    }

    /// Dotted key of the value in the vehicle file.
    pub fn vehicle_key(self, v: &VehicleParams) -> &'static str {
        match self {
            Self::Mass => "chassis.mass_kg",
            Self::Lf => "chassis.lf_m",
            Self::Lr => "chassis.lr_m",
            Self::Izz => "chassis.izz_kg_m2",
            Self::Cxw if v.effects.aero_drag.is_some() => "effects.aero_drag.cxw",
            Self::Cxw => "aero.cxw_kg_per_m",
            Self::Rx if v.effects.rolling_resistance.is_some() => "effects.rolling_resistance.rx",
            Self::Rx => "resistance.rx_n",
            Self::FrontB => "tire.front.b",
            Self::FrontC => "tire.front.c",
            Self::FrontE => "tire.front.e",
            Self::FrontMu => "tire.front.mu",
            Self::RearB => "tire.rear.b",
            Self::RearC => "tire.rear.c",
            Self::RearE => "tire.rear.e",
            Self::RearMu => "tire.rear.mu",
            Self::ClA => "effects.aero_downforce.cl_a",
            Self::AeroBalanceFront => "effects.aero_downforce.aero_balance_front",
            Self::HCg => "effects.load_transfer_longitudinal.h_cg",
            Self::KLoad => "effects.tire_load_sensitivity.k_load",
            Self::EllipseExponent => "effects.combined_slip.ellipse_exponent",
            Self::SteerOffset => "effects.steering_offset.steer_offset",
            Self::PMax => "effects.power_limit.p_max",
        }
    }

    /// Writes `value` into the vehicle file where [`ModelParams::from_vehicle`] reads it.
    pub fn write(self, v: &mut VehicleParams, value: f64) {
        let e = &mut v.effects;
        match self {
            Self::Mass => v.chassis.mass_kg = value,
            Self::Lf => v.chassis.lf_m = value,
            Self::Lr => v.chassis.lr_m = value,
            Self::Izz => v.chassis.izz_kg_m2 = value,
            Self::Cxw => match &mut e.aero_drag {
                Some(a) => a.cxw = value,
                None => v.aero.cxw_kg_per_m = value,
            },
            Self::Rx => match &mut e.rolling_resistance {
                Some(a) => a.rx = value,
                None => v.resistance.rx_n = value,
            },
            Self::FrontB => v.tire.front.b = value,
            Self::FrontC => v.tire.front.c = value,
            Self::FrontE => v.tire.front.e = value,
            Self::FrontMu => v.tire.front.mu = value,
            Self::RearB => v.tire.rear.b = value,
            Self::RearC => v.tire.rear.c = value,
            Self::RearE => v.tire.rear.e = value,
            Self::RearMu => v.tire.rear.mu = value,
            Self::ClA => {
                if let Some(a) = &mut e.aero_downforce {
                    a.cl_a = value
                }
            }
            Self::AeroBalanceFront => {
                if let Some(a) = &mut e.aero_downforce {
                    a.aero_balance_front = value
                }
            }
            Self::HCg => {
                if let Some(a) = &mut e.load_transfer_longitudinal {
                    a.h_cg = value
                }
            }
            Self::KLoad => {
                if let Some(a) = &mut e.tire_load_sensitivity {
                    a.k_load = value
                }
            }
            Self::EllipseExponent => {
                if let Some(a) = &mut e.combined_slip {
                    a.ellipse_exponent = value
                }
            }
            Self::SteerOffset => {
                if let Some(a) = &mut e.steering_offset {
                    a.steer_offset = value
                }
            }
            Self::PMax => {
                if let Some(a) = &mut e.power_limit {
                    a.p_max = value
                }
            }
        }
    }
}

/// The default free set: yaw inertia, every tyre coefficient, drag and rolling resistance
/// (mass and geometry are measured on a real car and stay fixed).
pub const DEFAULT_FREE: &str = "izz,tire,cxw,rx";

/// Parses a comma-separated free list (names or the groups `tire`, `tire_front`, `tire_rear`,
/// `geometry`), without duplicates, in the order of [`ParamId::ALL`].
pub fn parse_free(list: &str) -> Result<Vec<ParamId>, SysidError> {
    use ParamId::*;
    let mut set: Vec<ParamId> = Vec::new();
    for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let group: Vec<ParamId> = match name {
            "tire" => vec![FrontB, FrontC, FrontE, FrontMu, RearB, RearC, RearE, RearMu],
            "tire_front" => vec![FrontB, FrontC, FrontE, FrontMu],
            "tire_rear" => vec![RearB, RearC, RearE, RearMu],
            "geometry" => vec![Lf, Lr],
            n => match ParamId::ALL.iter().find(|p| p.name() == n) {
                Some(p) => vec![*p],
                None => {
                    return Err(SysidError::UnknownParameter {
                        name: n.into(),
                        known: ParamId::ALL
                            .iter()
                            .map(|p| p.name())
                            .collect::<Vec<_>>()
                            .join(", "),
                    });
                }
            },
        };
        for p in group {
            if !set.contains(&p) {
                set.push(p);
            }
        }
    }
    set.sort_by_key(|p| ParamId::ALL.iter().position(|q| q == p));
    if set.is_empty() {
        return Err(SysidError::NothingFree);
    }
    Ok(set)
}

/// Largest `|p|` of the non-affine maps.
const P_MAX: f64 = 30.0;

/// A free parameter with its start and transform.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Scaled {
    /// The parameter.
    pub id: ParamId,
    /// Its value at `p = 0`.
    pub theta0: f64,
    /// The map from `p`.
    pub transform: Transform,
}

impl Scaled {
    /// Scaling for `id` starting at `value` (moved off a bound to a typical value if needed).
    pub fn new(id: ParamId, value: f64) -> Self {
        let value = if value.abs() > 0.0
            || matches!(id, ParamId::FrontE | ParamId::RearE | ParamId::SteerOffset)
        {
            value
        } else {
            id.typical()
        };
        let transform = id.transform(value);
        let theta0 = match transform {
            Transform::Log if value <= 0.0 => id.typical(),
            Transform::LogBounded { lo, hi } if value <= lo || value >= hi => (lo * hi).sqrt(),
            Transform::Logistic { lo, hi } if value <= lo || value >= hi => (lo + hi) / 2.0,
            Transform::Below { hi } if value >= hi => hi - 0.5,
            Transform::Above { lo } if value <= lo => id.typical().max(lo + 0.5),
            _ => value,
        };
        Self {
            id,
            theta0,
            transform,
        }
    }

    /// `theta(p)` and `d theta / d p`. `p` is held within +-30 for the bounded maps, where
    /// `theta` is within 1e-13 of its bound but still strictly inside it (so that the vehicle
    /// file validates), and the derivative is 0 beyond.
    pub fn eval(&self, p: f64) -> (f64, f64) {
        let t0 = self.theta0;
        if !matches!(self.transform, Transform::Affine { .. }) && p.abs() > P_MAX {
            let (v, _) = self.eval(p.clamp(-P_MAX, P_MAX));
            return (v, 0.0);
        }
        match self.transform {
            Transform::Log => {
                let v = t0 * p.exp();
                (v, v)
            }
            Transform::Logistic { lo, hi } => {
                let u0 = (t0 - lo) / (hi - lo);
                let z = p + (u0 / (1.0 - u0)).ln();
                let s = 1.0 / (1.0 + (-z).exp());
                (lo + (hi - lo) * s, (hi - lo) * s * (1.0 - s))
            }
            Transform::LogBounded { lo, hi } => {
                let (a, b) = (lo.ln(), hi.ln());
                let u0 = (t0.ln() - a) / (b - a);
                let z = p + (u0 / (1.0 - u0)).ln();
                let s = 1.0 / (1.0 + (-z).exp());
                let v = (a + (b - a) * s).exp();
                (v, v * (b - a) * s * (1.0 - s))
            }
            Transform::Below { hi } => {
                let d = (hi - t0) * p.exp();
                (hi - d, -d)
            }
            Transform::Above { lo } => {
                let d = (t0 - lo) * p.exp();
                (lo + d, d)
            }
            Transform::Affine { scale } => (t0 + scale * p, scale),
        }
    }

    /// Where `theta` sits between the bounds of a bounded map (0 at the lower, 1 at the upper
    /// bound, in the map's own scale), or `None` for an unbounded map.
    pub fn position(&self, theta: f64) -> Option<f64> {
        match self.transform {
            Transform::Logistic { lo, hi } => Some((theta - lo) / (hi - lo)),
            Transform::LogBounded { lo, hi } => Some((theta.ln() - lo.ln()) / (hi.ln() - lo.ln())),
            _ => None,
        }
    }

    /// The `p` of `theta` (inverse of [`Scaled::eval`]; `theta` inside the bounds).
    pub fn p_of(&self, theta: f64) -> f64 {
        let t0 = self.theta0;
        match self.transform {
            Transform::Log => (theta / t0).ln(),
            Transform::Logistic { lo, hi } => {
                let u = (theta - lo) / (hi - lo);
                let u0 = (t0 - lo) / (hi - lo);
                (u / (1.0 - u)).ln() - (u0 / (1.0 - u0)).ln()
            }
            Transform::LogBounded { lo, hi } => {
                let (a, b) = (lo.ln(), hi.ln());
                let u = (theta.ln() - a) / (b - a);
                let u0 = (t0.ln() - a) / (b - a);
                (u / (1.0 - u)).ln() - (u0 / (1.0 - u0)).ln()
            }
            Transform::Below { hi } => ((hi - theta) / (hi - t0)).ln(),
            Transform::Above { lo } => ((theta - lo) / (t0 - lo)).ln(),
            Transform::Affine { scale } => (theta - t0) / scale,
        }
    }
}

/// The free parameters of a vehicle, scaled; fails when one needs an absent augmentation.
pub fn scale_free(free: &[ParamId], base: &ModelParams<f64>) -> Result<Vec<Scaled>, SysidError> {
    free.iter()
        .map(|&id| match id.get(base) {
            Some(v) => Ok(Scaled::new(id, v)),
            None => Err(SysidError::MissingEffect {
                name: id.name().into(),
                effect: id.effect().unwrap_or("?").into(),
            }),
        })
        .collect()
}

/// `base` with the free parameters at `theta`.
pub fn with_values(base: &ModelParams<f64>, free: &[Scaled], theta: &[f64]) -> ModelParams<f64> {
    let mut p = base.clone();
    for (s, &v) in free.iter().zip(theta) {
        *s.id.slot(&mut p).expect("checked by scale_free") = v;
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transforms_round_trip_and_derivatives_match_differences() {
        for (id, v) in [
            (ParamId::Izz, 2100.0),
            (ParamId::FrontC, 1.6),
            (ParamId::RearE, -0.4),
            (ParamId::EllipseExponent, 2.0),
            (ParamId::SteerOffset, 0.003),
            (ParamId::KLoad, 0.1),
        ] {
            let s = Scaled::new(id, v);
            assert!((s.eval(0.0).0 - v).abs() < 1e-12 * v.abs().max(1.0));
            for p in [-0.7, 0.0, 0.4] {
                let (t, d) = s.eval(p);
                assert!((s.p_of(t) - p).abs() < 1e-9, "{id:?} {p}");
                let h = 1e-6;
                let fd = (s.eval(p + h).0 - s.eval(p - h).0) / (2.0 * h);
                // Central difference: O(h^2) truncation on O(1) curvature.
                assert!(
                    (fd - d).abs() < 1e-6 * d.abs().max(1.0),
                    "{id:?}: {fd} vs {d}"
                );
            }
        }
        // Bounds hold however far p goes.
        let c = Scaled::new(ParamId::FrontC, 1.6);
        assert!(c.eval(50.0).0 < 2.0 && c.eval(-50.0).0 > 0.0);
        let e = Scaled::new(ParamId::FrontE, 0.0);
        assert!(e.eval(-50.0).0 < 1.0);
    }

    #[test]
    fn free_lists_expand_groups_and_reject_unknown_names() {
        let f = parse_free(DEFAULT_FREE).unwrap();
        assert_eq!(f.len(), 11);
        assert_eq!(f[0], ParamId::Izz);
        let g = parse_free("geometry, lf ,rear_mu").unwrap();
        assert_eq!(g, vec![ParamId::Lf, ParamId::Lr, ParamId::RearMu]);
        let e = parse_free("izz,tyre").unwrap_err();
        assert!(e.to_string().contains("tyre"), "{e}");
        assert!(matches!(parse_free(" , "), Err(SysidError::NothingFree)));
    }

    #[test]
    fn effect_parameters_need_their_table() {
        let v = VehicleParams::builtin_default();
        let base = ModelParams::from_vehicle(&v);
        // The built-in vehicle has a power limit but no downforce.
        assert!(scale_free(&[ParamId::PMax], &base).is_ok());
        let e = scale_free(&[ParamId::ClA], &base).unwrap_err();
        assert!(e.to_string().contains("aero_downforce"), "{e}");
    }

    #[test]
    fn written_values_are_read_back_by_the_model_parameters() {
        let mut v = VehicleParams::builtin_default();
        for (k, id) in ParamId::ALL.iter().enumerate() {
            if id.effect().is_some() && *id != ParamId::PMax {
                continue;
            }
            let val = 0.5 + k as f64 * 0.01;
            id.write(&mut v, val);
            assert_eq!(id.get(&ModelParams::from_vehicle(&v)), Some(val), "{id:?}");
        }
    }
}
