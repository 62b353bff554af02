//! The baseline driver: collects laps before any MPC exists. A friction-limited speed profile
//! on the centre line plus a preview path follower; it knows only the nominal vehicle file.
//!
//! # Speed profile (quasi-steady-state)
//!
//! With `A` the aggressiveness (fraction of the grip limit), the lateral limit is
//! `a_y,max = A mu g` (`mu` the smaller axle friction), the longitudinal limits `A a_x,max` and
//! `A |a_x,min|` of the vehicle file, coupled by the friction ellipse
//! `e(v, kappa) = sqrt(1 - (v^2 kappa / a_y,max)^2)` for driving and by `e^2` for braking (braking
//! unloads the rear axle, which then saturates first: trail braking on the full ellipse makes
//! the car spin). Then `v_lim(s) = min(v_max, sqrt(a_y,max / |kappa|))`, a forward pass
//! `v_{i+1}^2 = v_i^2 + 2 ds (min(A a_x,max, P/(m v)) e - (c_xw v^2 + R_x)/m)`, and a backward
//! pass `v_i^2 = v_{i+1}^2 + 2 ds (A |a_x,min| e^2 + (c_xw v^2 + R_x)/m)`, each twice round the
//! closed track so the profile is periodic.
//!
//! # Path follower (preview on the Frenet error)
//!
//! Course error `chi = e_psi + beta_ss` with the nominal bicycle's steady-state sideslip on the
//! path ahead, `beta_ss = l_r kappa - m l_f vx^2 kappa / (L C_r)` (a feedforward: feeding back
//! the measured sideslip, or the one the yaw rate implies, returned the lightly damped yaw mode
//! into the loop and made it oscillate), preview distance `d = max(d_min, T_p vx)`, lateral
//! error at the preview point `e_p = e_y + d sin chi`, commanded path curvature
//! `kappa_c = kappa(s + vx T_ff) - 2 e_p / d^2` (the pure-pursuit arc through the preview point,
//! relative to the centre line, so the car does not cut corners). Linearised,
//! `e'' + (2/T_p) e' + (2/T_p^2) e = 0`: damping 0.71 at every speed. Steering: the nominal
//! bicycle's steady-state angle plus yaw-rate feedback,
//! `delta = atan(L kappa_c) + K_us vx^2 kappa_c + k_r (L + K_us vx^2) (kappa_c - r / vx)`, with
//! the understeer gradient `K_us = m/L (l_r/C_f - l_f/C_r)`, `C = B C mu F_z`. The yaw term damps
//! the yaw mode and holds the car when hard braking makes it oversteer (the nominal car is
//! nearly neutral, `K_us = 3.9e-4 rad s^2/m`, and unstable above about 30 m/s when braking at
//! 1 g with the real car's load transfer). `k_r = 2`: the loop delay (20 Hz hold, latency,
//! steering lag, about 0.1 s) leaves a window of roughly 1.5-3 in which every track is lapped.
//!
//! Speed: `a_x = a_ref(s') + (c_xw vx^2 + R_x)/m + k_v (v_ref(s') - vx)` at `s' = s + vx T_v`,
//! limited by the same friction ellipse as the profile.

use super::SimError;
use super::actuators::Command;
use super::run::Controller;
use super::sensors::Measurement;
use crate::track::Track;
use crate::vehicle::{G_M_S2, VehicleParams};

/// Settings of the baseline driver.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DriverConfig {
    /// Fraction of the grip limit the speed profile uses (1), in (0, 1.2].
    pub aggressiveness: f64,
    /// Preview time of the lateral error (s).
    pub preview_time_s: f64,
    /// Shortest preview distance (m).
    pub preview_min_m: f64,
    /// How far ahead the curvature feedforward looks, to cover the actuator lags (s).
    pub feedforward_time_s: f64,
    /// How far ahead the speed reference looks (s).
    pub speed_preview_s: f64,
    /// Speed feedback gain (1/s).
    pub speed_gain_1_s: f64,
    /// Yaw-rate feedback: steering per unit yaw-rate error, relative to the steady-state
    /// steering gain (1).
    pub yaw_gain: f64,
    /// Top speed of the profile (m/s).
    pub v_max_m_s: f64,
    /// Spacing of the speed profile (m).
    pub ds_m: f64,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            aggressiveness: 0.8,
            preview_time_s: 0.8,
            preview_min_m: 8.0,
            feedforward_time_s: 0.1,
            speed_preview_s: 0.2,
            speed_gain_1_s: 2.0,
            yaw_gain: 2.0,
            v_max_m_s: 90.0,
            ds_m: 1.0,
        }
    }
}

impl DriverConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, value: f64, need: &str| {
            Err(SimError::InvalidConfig {
                field: field.into(),
                value,
                need: need.into(),
            })
        };
        let a = self.aggressiveness;
        if !(a.is_finite() && a > 0.0 && a <= 1.2) {
            return bad(
                "driver aggressiveness (--driver-aggressiveness)",
                a,
                "a fraction of the grip limit in (0, 1.2] (0.8 = 80 %)",
            );
        }
        for (f, v) in [
            ("driver preview_time_s", self.preview_time_s),
            ("driver preview_min_m", self.preview_min_m),
            ("driver speed_gain_1_s", self.speed_gain_1_s),
            ("driver v_max_m_s", self.v_max_m_s),
            ("driver ds_m", self.ds_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, v, "a positive number");
            }
        }
        for (f, v) in [
            ("driver feedforward_time_s", self.feedforward_time_s),
            ("driver speed_preview_s", self.speed_preview_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, v, "a number >= 0");
            }
        }
        Ok(())
    }
}

/// What the driver knows of the car: the nominal vehicle file.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Car {
    m: f64,
    wheelbase: f64,
    lf: f64,
    lr: f64,
    c_r: f64,
    k_us: f64,
    cxw: f64,
    rx: f64,
    p_max: Option<f64>,
    ay_max: f64,
    ax_max: f64,
    ax_min: f64,
    steer_max: f64,
}

impl Car {
    fn new(v: &VehicleParams, aggressiveness: f64) -> Self {
        let c = &v.chassis;
        let l = v.wheelbase_m();
        let (fzf, fzr) = v.static_axle_loads_n();
        let t = &v.tire;
        let cf = t.front.b * t.front.c * t.front.mu * fzf;
        let cr = t.rear.b * t.rear.c * t.rear.mu * fzr;
        Self {
            m: c.mass_kg,
            wheelbase: l,
            lf: c.lf_m,
            lr: c.lr_m,
            c_r: cr,
            k_us: c.mass_kg / l * (c.lr_m / cf - c.lf_m / cr),
            cxw: v.cxw_kg_per_m(),
            rx: v.rx_n(),
            p_max: v.effects.power_limit.map(|p| p.p_max),
            ay_max: aggressiveness * t.front.mu.min(t.rear.mu) * G_M_S2,
            ax_max: aggressiveness * v.limits.ax_max_m_s2,
            ax_min: aggressiveness * v.limits.ax_min_m_s2,
            steer_max: v.limits.steer_max_rad,
        }
    }

    fn resistance(&self, v: f64) -> f64 {
        (self.cxw * v * v + self.rx) / self.m
    }

    fn ellipse(&self, v: f64, kappa: f64) -> f64 {
        let u = (v * v * kappa.abs() / self.ay_max).min(1.0);
        (1.0 - u * u).sqrt()
    }

    /// Braking share left at lateral usage `u`: `1 - u^2`, inside the ellipse, because braking
    /// unloads the rear axle, which then saturates first (trail braking makes the car loose).
    fn brake_share(&self, v: f64, kappa: f64) -> f64 {
        let e = self.ellipse(v, kappa);
        e * e
    }

    fn drive_limit(&self, v: f64) -> f64 {
        match self.p_max {
            Some(p) => self.ax_max.min(p / (self.m * v.max(1.0))),
            None => self.ax_max,
        }
    }
}

/// A periodic speed profile along the centre line.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedProfile {
    ds_m: f64,
    length_m: f64,
    v_m_s: Vec<f64>,
    a_m_s2: Vec<f64>,
}

impl SpeedProfile {
    /// The friction-limited profile of `vehicle` on `track` (see the module docs).
    pub fn friction_limited(track: &Track, vehicle: &VehicleParams, cfg: &DriverConfig) -> Self {
        let car = Car::new(vehicle, cfg.aggressiveness);
        let length = track.length_m();
        let n = (length / cfg.ds_m).ceil().max(16.0) as usize;
        let ds = length / n as f64;
        let kappa: Vec<f64> = (0..n).map(|i| track.curvature(i as f64 * ds)).collect();
        let vlim: Vec<f64> = kappa
            .iter()
            .map(|k| (car.ay_max / k.abs().max(1e-9)).sqrt().min(cfg.v_max_m_s))
            .collect();
        let mut v = vlim.clone();
        for _ in 0..2 {
            for j in 0..n {
                let (i, i1) = (j, (j + 1) % n);
                let a = car.drive_limit(v[i]) * car.ellipse(v[i], kappa[i]) - car.resistance(v[i]);
                let reach = (v[i] * v[i] + 2.0 * ds * a).max(0.0).sqrt();
                v[i1] = v[i1].min(reach).min(vlim[i1]);
            }
        }
        for _ in 0..2 {
            for j in (0..n).rev() {
                let (i, i1) = (j, (j + 1) % n);
                let a = -car.ax_min * car.brake_share(v[i1], kappa[i1]) + car.resistance(v[i1]);
                let reach = (v[i1] * v[i1] + 2.0 * ds * a).sqrt();
                v[i] = v[i].min(reach);
            }
        }
        // a = v dv/ds by central differences on the periodic grid.
        let a_m_s2 = (0..n)
            .map(|i| {
                let (p, q) = ((i + n - 1) % n, (i + 1) % n);
                (v[q] * v[q] - v[p] * v[p]) / (4.0 * ds)
            })
            .collect();
        Self {
            ds_m: ds,
            length_m: length,
            v_m_s: v,
            a_m_s2,
        }
    }

    fn interp(&self, data: &[f64], s: f64) -> f64 {
        let n = data.len();
        let u = s.rem_euclid(self.length_m) / self.ds_m;
        let i = (u.floor() as usize).min(n - 1);
        let w = u - i as f64;
        data[i] * (1.0 - w) + data[(i + 1) % n] * w
    }

    /// Reference speed at `s` (m/s).
    pub fn speed(&self, s_m: f64) -> f64 {
        self.interp(&self.v_m_s, s_m)
    }

    /// Reference acceleration `v dv/ds` at `s` (m/s^2).
    pub fn accel(&self, s_m: f64) -> f64 {
        self.interp(&self.a_m_s2, s_m)
    }

    /// The knots: `(s, v, a)` (m, m/s, m/s^2).
    pub fn knots(&self) -> impl Iterator<Item = (f64, f64, f64)> + '_ {
        (0..self.v_m_s.len()).map(|i| (i as f64 * self.ds_m, self.v_m_s[i], self.a_m_s2[i]))
    }

    /// Lap time of the profile, `integral ds / v` (s).
    pub fn lap_time_s(&self) -> f64 {
        let n = self.v_m_s.len();
        (0..n)
            .map(|i| 2.0 * self.ds_m / (self.v_m_s[i] + self.v_m_s[(i + 1) % n]))
            .sum()
    }

    /// Lowest and highest speed (m/s).
    pub fn speed_range(&self) -> (f64, f64) {
        let lo = self.v_m_s.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = self.v_m_s.iter().copied().fold(0.0, f64::max);
        (lo, hi)
    }
}

/// The baseline driver (a [`Controller`]).
#[derive(Debug, Clone)]
pub struct BaselineDriver<'a> {
    track: &'a Track,
    car: Car,
    cfg: DriverConfig,
    profile: SpeedProfile,
}

impl<'a> BaselineDriver<'a> {
    /// A driver of the nominal `vehicle` on `track`.
    pub fn new(
        track: &'a Track,
        vehicle: &VehicleParams,
        cfg: &DriverConfig,
    ) -> Result<Self, SimError> {
        cfg.validate()?;
        Ok(Self {
            track,
            car: Car::new(vehicle, cfg.aggressiveness),
            cfg: *cfg,
            profile: SpeedProfile::friction_limited(track, vehicle, cfg),
        })
    }

    /// The speed profile it follows.
    pub fn profile(&self) -> &SpeedProfile {
        &self.profile
    }

    /// The command it would give at a steady state on the line at `s` (for starting a run).
    pub fn initial_command(&self, s_m: f64) -> Command {
        let v = self.profile.speed(s_m);
        let k = self.track.curvature(s_m);
        Command {
            steer_rad: (self.car.wheelbase * k).atan() + self.car.k_us * v * v * k,
            accel_m_s2: self.car.resistance(v),
        }
    }
}

impl Controller for BaselineDriver<'_> {
    fn control(&mut self, _t_s: f64, m: &Measurement) -> Command {
        let cfg = &self.cfg;
        let car = &self.car;
        let vx = m.vx_m_s.max(1.0);

        // Lateral: preview on the Frenet error. Course error from the heading and the
        // sideslip the nominal bicycle has in steady state on the path ahead: a feedforward,
        // because feeding back the measured sideslip (or the one implied by the yaw rate)
        // would return the lightly damped yaw mode into the loop.
        let kappa_ff = self.track.curvature(m.s_m + vx * cfg.feedforward_time_s);
        let curv = m.yaw_rate_rad_s / vx;
        let beta_ss =
            car.lr * kappa_ff - car.m * car.lf * vx * vx * kappa_ff / (car.wheelbase * car.c_r);
        let chi = m.e_psi_rad + beta_ss;
        let d = cfg.preview_min_m.max(cfg.preview_time_s * vx);
        let e_p = m.e_y_m + d * chi.sin();
        let kappa_c = kappa_ff - 2.0 * e_p / (d * d);
        // Steady-state steering for kappa_c plus yaw-rate feedback: the yaw mode is lightly
        // damped at speed, and unstable under hard braking (the rear axle unloads).
        let l_eff = car.wheelbase + car.k_us * vx * vx;
        let steer = ((car.wheelbase * kappa_c).atan()
            + car.k_us * vx * vx * kappa_c
            + cfg.yaw_gain * l_eff * (kappa_c - curv))
            .clamp(-car.steer_max, car.steer_max);

        // Longitudinal: profile feedforward plus speed feedback, inside the friction ellipse.
        let s_v = m.s_m + vx * cfg.speed_preview_s;
        let v_ref = self.profile.speed(s_v);
        let a_ff = self.profile.accel(s_v);
        let mut a = a_ff + car.resistance(vx) + cfg.speed_gain_1_s * (v_ref - vx);
        let kappa_here = self.track.curvature(m.s_m);
        let a_hi = car.drive_limit(vx) * car.ellipse(vx, kappa_here) + car.resistance(vx);
        // Braking keeps at least 30 % of its limit even at the lateral limit: running wide is
        // worse than using some lateral grip to slow down.
        let a_lo = car.ax_min * car.brake_share(vx, kappa_here).max(0.3);
        a = a.clamp(a_lo, a_hi.max(0.0));
        Command {
            steer_rad: steer,
            accel_m_s2: a,
        }
    }
}
