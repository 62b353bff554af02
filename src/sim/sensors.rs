//! What the controller and the log see: the state plus seeded white noise (`sensor_noise`).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::effects::{EffectsConfig, SensorNoise};

/// RNG stream of the sensor noise (latency draws use [`super::actuators::LATENCY_STREAM`]).
pub const NOISE_STREAM: u64 = 1;

/// One measurement of the car, in the units of `../shared/spec/LOG_FORMAT.md`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Measurement {
    /// Time (s).
    pub t_s: f64,
    /// CoG position x (m).
    pub x_m: f64,
    /// CoG position y (m).
    pub y_m: f64,
    /// Heading (rad, wrapped to (-pi, pi]).
    pub psi_rad: f64,
    /// Longitudinal body velocity (m/s).
    pub vx_m_s: f64,
    /// Lateral body velocity (m/s, left positive).
    pub vy_m_s: f64,
    /// Yaw rate (rad/s).
    pub yaw_rate_rad_s: f64,
    /// Body-frame acceleration of the CoG along x, `vx' - yaw_rate vy` (m/s^2; gravity
    /// removed, as a gravity-compensated INS reports it).
    pub ax_m_s2: f64,
    /// Body-frame acceleration along y, `vy' + yaw_rate vx` (m/s^2).
    pub ay_m_s2: f64,
    /// Arc length of the measured position on the track (m, in `[0, L)`).
    pub s_m: f64,
    /// Lateral offset of the measured position (m, left positive).
    pub e_y_m: f64,
    /// Heading error of the measured heading (rad).
    pub e_psi_rad: f64,
}

/// Adds the configured noise to clean signals.
#[derive(Debug, Clone)]
pub struct Sensors {
    noise: Option<SensorNoise>,
    rng: ChaCha8Rng,
}

impl Sensors {
    /// Sensors for `effects`, noise drawn from `seed`.
    pub fn new(effects: &EffectsConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(NOISE_STREAM);
        Self {
            noise: effects.sensor_noise,
            rng,
        }
    }

    /// `[x, y, psi, vx, vy, yaw_rate, ax, ay]` plus noise (unchanged without `sensor_noise`).
    pub fn corrupt(&mut self, clean: [f64; 8]) -> [f64; 8] {
        let Some(n) = self.noise else {
            return clean;
        };
        let sd = [
            n.pos, n.pos, n.psi, n.vel, n.vel, n.yaw_rate, n.accel, n.accel,
        ];
        let mut out = clean;
        for (o, s) in out.iter_mut().zip(sd) {
            let z: f64 = self.rng.sample(StandardNormal);
            *o += s * z;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_configured_standard_deviation() {
        let mut fx = EffectsConfig::off();
        fx.sensor_noise = EffectsConfig::real_car().sensor_noise;
        let n = fx.sensor_noise.unwrap();
        let mut s = Sensors::new(&fx, 3);
        let k = 20_000;
        let mut sum = [0.0; 8];
        let mut sq = [0.0; 8];
        for _ in 0..k {
            let o = s.corrupt([0.0; 8]);
            for i in 0..8 {
                sum[i] += o[i];
                sq[i] += o[i] * o[i];
            }
        }
        let want = [
            n.pos, n.pos, n.psi, n.vel, n.vel, n.yaw_rate, n.accel, n.accel,
        ];
        for i in 0..8 {
            let sd = (sq[i] / k as f64).sqrt();
            // The sample standard deviation of 20 000 normals has a relative standard error of
            // 1/sqrt(2 * 20000) = 0.5 %; 2.5 % is 5 standard errors.
            assert!(
                (sd / want[i] - 1.0).abs() < 0.025,
                "signal {i}: {sd} vs {}",
                want[i]
            );
            // The mean's standard error is sd / sqrt(20000) = 0.7 % of sd; 5 of them.
            assert!(
                (sum[i] / k as f64).abs() < 0.035 * want[i],
                "signal {i} mean"
            );
        }
        let mut quiet = Sensors::new(&EffectsConfig::off(), 3);
        assert_eq!(quiet.corrupt([1.0; 8]), [1.0; 8]);
    }
}
