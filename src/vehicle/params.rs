//! The vehicle parameter file (TOML, schema `pitwall.vehicle`): typed, validated on load.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::VehicleError;
use crate::artefact::Header;

/// Schema name of vehicle files.
pub const VEHICLE_SCHEMA: &str = "pitwall.vehicle";
/// Newest schema version this build reads and writes.
pub const VEHICLE_VERSION: u32 = 1;

/// The built-in nominal vehicle (`data/vehicles/audi-tt-cup.toml`).
pub const DEFAULT_VEHICLE_TOML: &str = include_str!("../../data/vehicles/audi-tt-cup.toml");

/// Standard gravity (m/s^2).
pub const G_M_S2: f64 = 9.81;

/// Chassis geometry and inertia.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Chassis {
    /// Total mass (kg).
    pub mass_kg: f64,
    /// CoG to front axle (m).
    pub lf_m: f64,
    /// CoG to rear axle (m).
    pub lr_m: f64,
    /// Yaw moment of inertia (kg m^2).
    pub izz_kg_m2: f64,
    /// Height of the CoG (m).
    pub h_cg_m: f64,
    /// Body width (m).
    #[serde(default)]
    pub chassis_width_m: f64,
    /// Wheel-centre track width (m).
    pub track_width_m: f64,
    /// Share of braking force on the front axle (1).
    pub brake_balance_front: f64,
}

/// Aerodynamics of the nominal model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Aero {
    /// Wind drag coefficient: `F = cxw * vx^2` (kg/m).
    pub cxw_kg_per_m: f64,
    /// Air density (kg/m^3).
    pub rho_kg_m3: f64,
}

/// Rolling resistance of the nominal model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resistance {
    /// Speed-independent longitudinal resistance `R_x` (N).
    pub rx_n: f64,
}

/// Pacejka lateral-force coefficients of one axle:
/// `F_y = mu F_z sin(C atan(B a - E (B a - atan(B a))))`, slip angle `a` in rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tire {
    /// Stiffness factor B (1/rad).
    pub b: f64,
    /// Shape factor C (1).
    pub c: f64,
    /// Curvature factor E (1).
    pub e: f64,
    /// Peak friction coefficient (1); the peak factor is `D = mu * F_z`.
    pub mu: f64,
}

/// Front and rear tyres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tires {
    /// Front axle.
    pub front: Tire,
    /// Rear axle.
    pub rear: Tire,
}

/// Input limits for planning and control.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Largest road-wheel steering angle (rad).
    pub steer_max_rad: f64,
    /// Largest steering rate (rad/s).
    pub steer_rate_max_rad_s: f64,
    /// Largest longitudinal acceleration command (m/s^2).
    pub ax_max_m_s2: f64,
    /// Smallest (most negative) longitudinal acceleration command (m/s^2).
    pub ax_min_m_s2: f64,
    /// Lowest speed plans and controllers use (m/s).
    pub vx_min_m_s: f64,
}

/// A periodic profile along the track: values at arc lengths, linearly interpolated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Track length the profile is periodic in (m).
    pub length_m: f64,
    /// Arc lengths, increasing, in `[0, length_m)` (m).
    pub s_m: Vec<f64>,
    /// Values at `s_m` (rad).
    pub value_rad: Vec<f64>,
}

/// `aero_downforce`: normal load grows with speed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AeroDownforce {
    /// Lift coefficient times area (m^2).
    pub cl_a: f64,
    /// Share of downforce on the front axle (1).
    pub aero_balance_front: f64,
}

/// `aero_drag`: a drag coefficient that replaces the nominal one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AeroDrag {
    /// Drag coefficient (kg/m).
    pub cxw: f64,
}

/// `rolling_resistance`: a rolling resistance that replaces the nominal one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RollingResistance {
    /// Resistance (N).
    pub rx: f64,
}

/// `load_transfer_longitudinal`: axle loads shift with longitudinal acceleration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadTransferLongitudinal {
    /// CoG height (m).
    pub h_cg: f64,
    /// Time constant of the suspension's pitch response (s): the load transfer follows the
    /// ground forces through a first-order lag. 0 (the default) is the quasi-static transfer.
    #[serde(default)]
    pub tau_susp: f64,
}

/// `tire_load_sensitivity`: peak friction falls as tyre load rises.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TireLoadSensitivity {
    /// Load sensitivity `k` in `mu = mu0 (1 - k (F_z - F_z0) / F_z0)` (1).
    pub k_load: f64,
    /// Track width for lateral load transfer (m).
    pub track_width: f64,
}

/// `combined_slip`: lateral capacity shrinks while the tyre drives or brakes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CombinedSlip {
    /// Exponent `n` of the friction ellipse `(F_x/F_x,max)^n + (F_y/F_y,max)^n <= 1` (1).
    pub ellipse_exponent: f64,
}

/// `steering_lag`: applied angle follows the command through a first-order lag and a delay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SteeringLag {
    /// Lag time constant (s).
    pub tau_steer: f64,
    /// Pure delay (s).
    #[serde(default)]
    pub delay: f64,
}

/// `steering_offset`: constant bias between recorded and actual road-wheel angle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SteeringOffset {
    /// Actual minus recorded angle (rad).
    pub steer_offset: f64,
}

/// `power_limit`: engine power cap on throttle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PowerLimit {
    /// Power at the wheels (W).
    pub p_max: f64,
}

/// `tire_relaxation`: lateral slip builds up over a relaxation length.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TireRelaxation {
    /// Relaxation length (m).
    pub sigma: f64,
}

/// `road_grade` / `road_bank`: a profile along the track.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadProfile {
    /// The profile (rad).
    pub profile: Profile,
}

/// Optional augmentations of the nominal model (`../shared/spec/EFFECTS.md`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelEffects {
    /// Aerodynamic downforce.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aero_downforce: Option<AeroDownforce>,
    /// Drag coefficient override.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aero_drag: Option<AeroDrag>,
    /// Rolling resistance override.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rolling_resistance: Option<RollingResistance>,
    /// Road grade profile (overrides the track's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub road_grade: Option<RoadProfile>,
    /// Road bank profile (overrides the track's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub road_bank: Option<RoadProfile>,
    /// Longitudinal load transfer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_transfer_longitudinal: Option<LoadTransferLongitudinal>,
    /// Tyre load sensitivity with lateral load transfer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tire_load_sensitivity: Option<TireLoadSensitivity>,
    /// Friction ellipse.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub combined_slip: Option<CombinedSlip>,
    /// Steering lag and delay.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steering_lag: Option<SteeringLag>,
    /// Steering offset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steering_offset: Option<SteeringOffset>,
    /// Engine power cap.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub power_limit: Option<PowerLimit>,
    /// Tyre relaxation length.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tire_relaxation: Option<TireRelaxation>,
}

impl ModelEffects {
    /// Names (EFFECTS.md identifiers) of the augmentations present.
    pub fn names(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        let mut add = |b: bool, n: &'static str| {
            if b {
                v.push(n)
            }
        };
        add(self.aero_downforce.is_some(), "aero_downforce");
        add(self.aero_drag.is_some(), "aero_drag");
        add(self.rolling_resistance.is_some(), "rolling_resistance");
        add(self.road_grade.is_some(), "road_grade");
        add(self.road_bank.is_some(), "road_bank");
        add(
            self.load_transfer_longitudinal.is_some(),
            "load_transfer_longitudinal",
        );
        add(
            self.tire_load_sensitivity.is_some(),
            "tire_load_sensitivity",
        );
        add(self.combined_slip.is_some(), "combined_slip");
        add(self.steering_lag.is_some(), "steering_lag");
        add(self.steering_offset.is_some(), "steering_offset");
        add(self.power_limit.is_some(), "power_limit");
        add(self.tire_relaxation.is_some(), "tire_relaxation");
        v
    }
}

/// A vehicle parameter file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Human-readable name.
    pub name: String,
    /// Artefact header (schema `pitwall.vehicle`).
    pub header: Header,
    /// Geometry and inertia.
    pub chassis: Chassis,
    /// Aerodynamics.
    pub aero: Aero,
    /// Rolling resistance.
    pub resistance: Resistance,
    /// Tyres.
    pub tire: Tires,
    /// Input limits.
    pub limits: Limits,
    /// Model augmentations.
    #[serde(default)]
    pub effects: ModelEffects,
    /// Free-form record of where the numbers came from (sysid/diagnose write it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<toml::Table>,
}

impl VehicleParams {
    /// The built-in nominal vehicle.
    pub fn builtin_default() -> Self {
        Self::from_toml_str(
            DEFAULT_VEHICLE_TOML,
            Path::new("<builtin audi-tt-cup.toml>"),
        )
        .expect("built-in vehicle is valid")
    }

    /// Loads `path`, or the built-in default when `None`.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self, VehicleError> {
        match path {
            Some(p) => Self::load(p),
            None => Ok(Self::builtin_default()),
        }
    }

    /// Reads and validates a vehicle file.
    pub fn load(path: &Path) -> Result<Self, VehicleError> {
        let text = crate::artefact::read_text(path).map_err(|source| VehicleError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates TOML text (`path` names the source in messages).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, VehicleError> {
        let p: Self = toml::from_str(text).map_err(|e| VehicleError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        p.header
            .check(path, VEHICLE_SCHEMA, VEHICLE_VERSION)
            .map_err(|e| VehicleError::Parse {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        p.validate(path)?;
        Ok(p)
    }

    /// Writes the file atomically.
    pub fn save(&self, path: &Path) -> Result<(), VehicleError> {
        let text = toml::to_string_pretty(self).map_err(|e| VehicleError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        crate::artefact::write_bytes_atomic(path, text.as_bytes()).map_err(|e| {
            VehicleError::Write {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        })
    }

    /// Checks every value's sign and range; the error names the key and the fix.
    pub fn validate(&self, path: &Path) -> Result<(), VehicleError> {
        let bad = |key: &str, value: f64, need: &str| -> Result<(), VehicleError> {
            Err(VehicleError::Invalid {
                path: path.to_path_buf(),
                key: key.to_string(),
                value,
                need: need.to_string(),
            })
        };
        let pos = |key: &str, v: f64| -> Result<(), VehicleError> {
            if !(v.is_finite() && v > 0.0) {
                bad(key, v, "a positive number")
            } else {
                Ok(())
            }
        };
        let nonneg = |key: &str, v: f64| -> Result<(), VehicleError> {
            if !(v.is_finite() && v >= 0.0) {
                bad(key, v, "a number >= 0")
            } else {
                Ok(())
            }
        };
        let unit = |key: &str, v: f64| -> Result<(), VehicleError> {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                bad(key, v, "a number in [0, 1]")
            } else {
                Ok(())
            }
        };
        // Upper bounds far above any road or race car: a value past them is a unit slip (g
        // for kg, mm for m) or a typo, and it made the integrators hang or overflow.
        let at_most = |key: &str, v: f64, max: f64, unit: &str| -> Result<(), VehicleError> {
            if v > max {
                bad(key, v, &format!("at most {max} {unit}; is it in {unit}?"))
            } else {
                Ok(())
            }
        };
        let c = &self.chassis;
        at_most("chassis.mass_kg", c.mass_kg, 1e5, "kg")?;
        at_most("chassis.izz_kg_m2", c.izz_kg_m2, 1e7, "kg m^2")?;
        for (key, v) in [
            ("chassis.lf_m", c.lf_m),
            ("chassis.lr_m", c.lr_m),
            ("chassis.h_cg_m", c.h_cg_m),
            ("chassis.track_width_m", c.track_width_m),
            ("chassis.chassis_width_m", c.chassis_width_m),
        ] {
            at_most(key, v, 20.0, "m")?;
        }
        pos("chassis.mass_kg", c.mass_kg)?;
        pos("chassis.lf_m", c.lf_m)?;
        pos("chassis.lr_m", c.lr_m)?;
        pos("chassis.izz_kg_m2", c.izz_kg_m2)?;
        pos("chassis.h_cg_m", c.h_cg_m)?;
        pos("chassis.track_width_m", c.track_width_m)?;
        nonneg("chassis.chassis_width_m", c.chassis_width_m)?;
        unit("chassis.brake_balance_front", c.brake_balance_front)?;
        nonneg("aero.cxw_kg_per_m", self.aero.cxw_kg_per_m)?;
        pos("aero.rho_kg_m3", self.aero.rho_kg_m3)?;
        nonneg("resistance.rx_n", self.resistance.rx_n)?;
        for (axle, t) in [("front", self.tire.front), ("rear", self.tire.rear)] {
            pos(&format!("tire.{axle}.b"), t.b)?;
            pos(&format!("tire.{axle}.c"), t.c)?;
            pos(&format!("tire.{axle}.mu"), t.mu)?;
            if !(t.e.is_finite() && t.e <= 1.0) {
                bad(
                    &format!("tire.{axle}.e"),
                    t.e,
                    "a number <= 1 (Pacejka's E)",
                )?;
            }
            if t.c >= 2.0 {
                bad(
                    &format!("tire.{axle}.c"),
                    t.c,
                    "a shape factor below 2 (lateral C is 1.2-1.9)",
                )?;
            }
        }
        let l = &self.limits;
        pos("limits.steer_max_rad", l.steer_max_rad)?;
        if l.steer_max_rad > 1.2 {
            bad(
                "limits.steer_max_rad",
                l.steer_max_rad,
                "a road-wheel angle in radians (<= 1.2); is it in degrees?",
            )?;
        }
        pos("limits.steer_rate_max_rad_s", l.steer_rate_max_rad_s)?;
        pos("limits.ax_max_m_s2", l.ax_max_m_s2)?;
        if !(l.ax_min_m_s2.is_finite() && l.ax_min_m_s2 < 0.0) {
            bad(
                "limits.ax_min_m_s2",
                l.ax_min_m_s2,
                "a negative braking limit",
            )?;
        }
        pos("limits.vx_min_m_s", l.vx_min_m_s)?;
        let e = &self.effects;
        if let Some(a) = e.aero_downforce {
            nonneg("effects.aero_downforce.cl_a", a.cl_a)?;
            unit(
                "effects.aero_downforce.aero_balance_front",
                a.aero_balance_front,
            )?;
        }
        if let Some(a) = e.aero_drag {
            nonneg("effects.aero_drag.cxw", a.cxw)?;
        }
        if let Some(a) = e.rolling_resistance {
            nonneg("effects.rolling_resistance.rx", a.rx)?;
        }
        if let Some(a) = e.load_transfer_longitudinal {
            pos("effects.load_transfer_longitudinal.h_cg", a.h_cg)?;
            if !(a.tau_susp.is_finite() && (0.0..=2.0).contains(&a.tau_susp)) {
                bad(
                    "effects.load_transfer_longitudinal.tau_susp",
                    a.tau_susp,
                    "a time constant in [0, 2] s (0: quasi-static)",
                )?;
            }
        }
        if let Some(a) = e.tire_load_sensitivity {
            if !(a.k_load.is_finite() && (0.0..1.0).contains(&a.k_load)) {
                bad(
                    "effects.tire_load_sensitivity.k_load",
                    a.k_load,
                    "a number in [0, 1)",
                )?;
            }
            pos("effects.tire_load_sensitivity.track_width", a.track_width)?;
        }
        if let Some(a) = e.combined_slip
            && !(a.ellipse_exponent.is_finite() && a.ellipse_exponent >= 1.0)
        {
            bad(
                "effects.combined_slip.ellipse_exponent",
                a.ellipse_exponent,
                "a number >= 1 (2 = ellipse)",
            )?;
        }
        if let Some(a) = e.steering_lag {
            nonneg("effects.steering_lag.tau_steer", a.tau_steer)?;
            nonneg("effects.steering_lag.delay", a.delay)?;
        }
        if let Some(a) = e.steering_offset
            && !(a.steer_offset.is_finite() && a.steer_offset.abs() < 0.2)
        {
            bad(
                "effects.steering_offset.steer_offset",
                a.steer_offset,
                "an offset in radians, |offset| < 0.2",
            )?;
        }
        if let Some(a) = e.power_limit {
            pos("effects.power_limit.p_max", a.p_max)?;
        }
        if let Some(a) = e.tire_relaxation {
            pos("effects.tire_relaxation.sigma", a.sigma)?;
        }
        for (name, prof) in [("road_grade", &e.road_grade), ("road_bank", &e.road_bank)] {
            if let Some(p) = prof {
                let p = &p.profile;
                let key = format!("effects.{name}.profile");
                if p.s_m.len() != p.value_rad.len() || p.s_m.len() < 2 {
                    bad(
                        &format!("{key}.s_m"),
                        p.s_m.len() as f64,
                        "as many points as value_rad, at least 2",
                    )?;
                }
                pos(&format!("{key}.length_m"), p.length_m)?;
                if p.s_m.windows(2).any(|w| w[1] <= w[0]) {
                    bad(
                        &format!("{key}.s_m"),
                        f64::NAN,
                        "strictly increasing arc lengths",
                    )?;
                }
                if p.value_rad.iter().any(|v| !v.is_finite() || v.abs() > 0.5) {
                    bad(
                        &format!("{key}.value_rad"),
                        f64::NAN,
                        "finite angles in radians, |angle| < 0.5",
                    )?;
                }
            }
        }
        Ok(())
    }

    /// Wheelbase `lf + lr` (m).
    pub fn wheelbase_m(&self) -> f64 {
        self.chassis.lf_m + self.chassis.lr_m
    }

    /// Drag coefficient in effect (the `aero_drag` override or the nominal one) (kg/m).
    pub fn cxw_kg_per_m(&self) -> f64 {
        self.effects
            .aero_drag
            .map_or(self.aero.cxw_kg_per_m, |a| a.cxw)
    }

    /// Rolling resistance in effect (N).
    pub fn rx_n(&self) -> f64 {
        self.effects
            .rolling_resistance
            .map_or(self.resistance.rx_n, |a| a.rx)
    }

    /// Static normal loads on the front and rear axle (N).
    pub fn static_axle_loads_n(&self) -> (f64, f64) {
        let c = &self.chassis;
        let l = self.wheelbase_m();
        (
            c.mass_kg * G_M_S2 * c.lr_m / l,
            c.mass_kg * G_M_S2 * c.lf_m / l,
        )
    }
}

impl Profile {
    /// Periodic linear interpolation at `s` on a dual number.
    pub fn eval_dual<T: num_dual::DualNum<f64>>(&self, s: T) -> T {
        let n = self.s_m.len();
        let sw = s.re().rem_euclid(self.length_m);
        // Index of the last knot at or before sw (wrapping before the first knot).
        let i = match self.s_m.partition_point(|&k| k <= sw) {
            0 => n - 1,
            k => k - 1,
        };
        let j = (i + 1) % n;
        let (s0, mut s1) = (self.s_m[i], self.s_m[j]);
        let mut base = s0;
        if j == 0 {
            s1 += self.length_m;
        }
        if sw < s0 {
            base -= self.length_m;
        }
        let (v0, v1) = (self.value_rad[i], self.value_rad[j]);
        let slope = (v1 - v0) / (s1 - s0);
        // s - (s.re - local offset): a dual number with the local offset as real part.
        let local = s.clone() - (s.re() - (sw - base));
        local * slope + v0
    }

    /// Value at `s`.
    pub fn eval(&self, s: f64) -> f64 {
        self.eval_dual(s)
    }
}
