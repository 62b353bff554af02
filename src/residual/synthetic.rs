//! Synthetic lap tables from the nominal model itself, with known parameters: the reference
//! data of the residual, feature and sysid tests (and a demo input without a simulator).
//!
//! A simple driver follows the track's centre line near a chosen fraction of the grip limit:
//! a speed profile from `v = sqrt(a_lat / |kappa|)` with forward (traction) and backward
//! (braking) passes, a proportional speed loop with drag feed-forward, and a steering law
//! `delta = (L + K_us vx^2) (kappa + a_y,cmd / vx^2)` with the lateral-offset loop
//! `a_y,cmd = -omega^2 e_y - 2 zeta omega e_y'`, plus a small multi-sine steering dither that
//! excites the lateral dynamics. The model is integrated with RK4, inputs held over each
//! control period; the lap table records the true states plus optional Gaussian noise, and
//! "measured" derivatives `f(x_true, u)` (plus an optional known disturbance and noise).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::LapData;
use crate::track::Track;
use crate::vehicle::{Model, Road, VehicleParams};

/// Settings of a synthetic recording.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticConfig {
    /// Laps to drive (the recording starts on the line).
    pub laps: usize,
    /// Sample rate of the lap table (Hz).
    pub rate_hz: f64,
    /// Control rate (Hz): inputs are held between control instants.
    pub control_hz: f64,
    /// RK4 steps per table sample.
    pub substeps: usize,
    /// Target lateral acceleration as a fraction of `mu g` (1).
    pub grip_fraction: f64,
    /// Top speed (m/s).
    pub v_max_m_s: f64,
    /// Steering dither amplitude, as the lateral acceleration it commands (m/s^2).
    pub dither_m_s2: f64,
    /// Standard deviation of the noise on `[vx, vy, yaw_rate, e_psi, e_y, s]`.
    pub state_noise: [f64; 6],
    /// Standard deviation of the noise on the derivative columns.
    pub derivative_noise: [f64; 6],
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            laps: 2,
            rate_hz: 20.0,
            control_hz: 20.0,
            substeps: 10,
            grip_fraction: 0.8,
            v_max_m_s: 55.0,
            dither_m_s2: 0.8,
            state_noise: [0.0; 6],
            derivative_noise: [0.0; 6],
            seed: 1,
        }
    }
}

/// An additive disturbance on the state derivative of the "plant" (the model plus this term).
pub type Disturbance<'a> = &'a dyn Fn(&[f64; 6], &[f64; 2]) -> [f64; 6];

fn speed_profile(track: &Track, a_lat: f64, a_acc: f64, a_brake: f64, v_max: f64) -> Vec<f64> {
    let n = track.length_m().ceil() as usize;
    let ds = track.length_m() / n as f64;
    let mut v: Vec<f64> = (0..n)
        .map(|i| {
            let k = track.curvature(i as f64 * ds).abs().max(1e-6);
            (a_lat / k).sqrt().min(v_max)
        })
        .collect();
    // Periodic passes: twice round so the wrap is consistent.
    for _ in 0..2 {
        for i in (0..n).rev() {
            let j = (i + 1) % n;
            v[i] = v[i].min((v[j] * v[j] + 2.0 * a_brake * ds).sqrt());
        }
        for i in 0..n {
            let j = (i + n - 1) % n;
            v[i] = v[i].min((v[j] * v[j] + 2.0 * a_acc * ds).sqrt());
        }
    }
    v
}

fn rk4<F: Fn(&[f64; 6]) -> [f64; 6]>(f: F, x: &[f64; 6], h: f64) -> [f64; 6] {
    let add = |a: &[f64; 6], b: &[f64; 6], s: f64| -> [f64; 6] {
        std::array::from_fn(|i| a[i] + s * b[i])
    };
    let k1 = f(x);
    let k2 = f(&add(x, &k1, h / 2.0));
    let k3 = f(&add(x, &k2, h / 2.0));
    let k4 = f(&add(x, &k3, h));
    std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// Drives `laps` laps of `track` with the nominal model of `vehicle` (plus `disturbance`).
pub fn generate(
    vehicle: &VehicleParams,
    track: &Track,
    config: &SyntheticConfig,
    disturbance: Option<Disturbance<'_>>,
) -> LapData {
    let model = Model::new(vehicle);
    let c = &vehicle.chassis;
    let l = c.lf_m + c.lr_m;
    let (fzf, fzr) = vehicle.static_axle_loads_n();
    let (tf, tr) = (&vehicle.tire.front, &vehicle.tire.rear);
    let cf = tf.b * tf.c * tf.mu * fzf;
    let cr = tr.b * tr.c * tr.mu * fzr;
    let k_us = c.mass_kg / l * (c.lr_m / cf - c.lf_m / cr);
    let mu = tf.mu.min(tr.mu);
    let a_lat = config.grip_fraction * mu * 9.81;
    let lim = &vehicle.limits;
    let profile = speed_profile(
        track,
        a_lat,
        0.8 * lim.ax_max_m_s2,
        0.7 * -lim.ax_min_m_s2,
        config.v_max_m_s,
    );
    let len = track.length_m();
    let v_ref =
        |s: f64| profile[(track.wrap_s(s) / len * profile.len() as f64) as usize % profile.len()];

    let plant = |x: &[f64; 6], u: &[f64; 2]| -> [f64; 6] {
        let mut f = model.f(track, x, u);
        if let Some(d) = disturbance {
            let e = d(x, u);
            for i in 0..6 {
                f[i] += e[i];
            }
        }
        f
    };
    let control = |t: f64, x: &[f64; 6]| -> [f64; 2] {
        let [vx, vy, _, epsi, ey, s] = *x;
        let vx_c = vx.max(1.0);
        let kappa = track.curvature(track.wrap_s(s + 0.3 * vx_c));
        // Lateral offset as a second-order loop on the commanded lateral acceleration
        // (omega = 0.8 rad/s, zeta = 1), turned into steer by the steady-state gain.
        let ey_dot = vx * epsi.sin() + vy * epsi.cos();
        let ay_cmd = (-0.64 * ey - 1.6 * ey_dot).clamp(-3.0, 3.0);
        let dither = config.dither_m_s2
            * ((2.0 * std::f64::consts::PI * 0.37 * t).sin()
                + 0.7 * (2.0 * std::f64::consts::PI * 1.13 * t + 1.0).sin()
                + 0.5 * (2.0 * std::f64::consts::PI * 2.71 * t + 2.0).sin());
        let gain = l + k_us * vx_c * vx_c;
        let steer = (gain * (kappa + (ay_cmd + dither) / (vx_c * vx_c)))
            .clamp(-lim.steer_max_rad, lim.steer_max_rad);
        let target = v_ref(s + 0.5 * vx_c);
        let resist = (model.params.cxw_kg_per_m * vx * vx + model.params.rx_n) / c.mass_kg;
        let ax = (1.5 * (target - vx) + resist).clamp(lim.ax_min_m_s2, lim.ax_max_m_s2);
        [steer, ax]
    };

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let normal = Normal::new(0.0, 1.0).expect("unit normal");
    let h = 1.0 / (config.rate_hz * config.substeps as f64);
    let control_dt = 1.0 / config.control_hz;
    let mut x = [v_ref(0.0), 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut u = control(0.0, &x);
    let mut next_control = control_dt;
    let mut out = LapData {
        path: "<synthetic>".into(),
        ..Default::default()
    };
    let laps_f = config.laps as f64;
    // A lap at 5 m/s average is far slower than any driven here: beyond that, the driver
    // has lost the car (spun or stopped), and the recording ends.
    let max_rows = (laps_f * len / 5.0 * config.rate_hz) as usize;
    let mut k = 0usize;
    loop {
        let t = k as f64 / config.rate_hz;
        let lap = (x[5] / len).floor();
        let lost = !x.iter().all(|v| v.is_finite()) || x[0] < 1.0 || x[4].abs() > 30.0;
        if lap >= laps_f || lost || k > max_rows {
            break;
        }
        // The recorded input is the one applied from this sample on.
        if t + 1e-9 >= next_control {
            u = control(t, &x);
            next_control += control_dt;
        }
        let f = plant(&x, &u);
        let noisy = |v: f64, sd: f64, rng: &mut ChaCha8Rng| {
            if sd > 0.0 {
                v + sd * normal.sample(rng)
            } else {
                v
            }
        };
        let mut xm = [0.0; 6];
        let mut fm = [0.0; 6];
        for i in 0..6 {
            xm[i] = noisy(x[i], config.state_noise[i], &mut rng);
            fm[i] = noisy(f[i], config.derivative_noise[i], &mut rng);
        }
        let s_w = track.wrap_s(x[5]);
        out.t_s.push(t);
        out.lap.push(lap as i32 + 1);
        out.lap_complete.push(true);
        out.s_m.push(s_w);
        out.x.push(xm);
        out.xdot.push(fm);
        out.steer_rad.push(u[0]);
        out.accel_cmd_m_s2.push(u[1]);
        out.kappa_1_m.push(track.curvature(s_w));
        out.grade_rad.push(Road::grade(track, &x[5]));
        out.source_file.push("synthetic".into());
        for j in 0..config.substeps {
            let tj = t + j as f64 * h;
            if j > 0 && tj + 1e-9 >= next_control {
                u = control(tj, &x);
                next_control += control_dt;
            }
            x = rk4(|z| plant(z, &u), &x, h);
        }
        k += 1;
    }
    out.assign_segments();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn driver_completes_laps_near_the_grip_target() {
        let mut v = VehicleParams::builtin_default();
        v.effects = Default::default();
        let track = Track::builtin_default();
        let cfg = SyntheticConfig {
            laps: 1,
            ..Default::default()
        };
        let d = generate(&v, &track, &cfg, None);
        let ey_max = d.x.iter().map(|x| x[4].abs()).fold(0.0, f64::max);
        // Lateral acceleration of the CoG: vy' + vx yaw_rate.
        let ay_max =
            d.x.iter()
                .zip(&d.xdot)
                .map(|(x, f)| (f[1] + x[0] * x[2]).abs())
                .fold(0.0, f64::max);
        let s_end = d.x.last().unwrap()[5];
        // The lap is driven: progress reaches the track length and the car stays on the road
        // (widths are 12-16 m, so |e_y| < 6 m).
        assert!(s_end > track.length_m() - 60.0, "s_end {s_end}");
        assert!(ey_max < 6.0, "e_y max {ey_max}");
        // The driver reaches most of the grip it aims at (0.8 mu g = 11.8 m/s^2)...
        assert!(ay_max > 0.7 * 1.5 * 9.81, "ay max {ay_max}");
        // ...and the axle forces never exceed mu F_z, so |a_y| <= mu g (round-off margin).
        assert!(ay_max <= 1.5 * 9.81 * (1.0 + 1e-9), "ay max {ay_max}");
    }
}
