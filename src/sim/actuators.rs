//! From a controller's command to what the car does: control latency, steering delay, lag,
//! rate limit, travel and offset.
//!
//! Each command issued at `t` reaches the car at `t_net = max(t + latency + jitter X, t_net_prev)`
//! (`control_latency`, `X ~ Exp(1)` from the seeded RNG; the max keeps commands in order, as a
//! TCP link does). The acceleration demand acts from `t_net`; the steering command enters the
//! steering system at `t_net + delay` (`steering_lag.delay`) and the rack follows it through a
//! first-order lag (`tau_steer`) limited to `rate_max` and to the lock `steer_max_rad`
//! (`steering_rate_limit`). The road wheels turn by the rack angle plus `steer_offset`.
//!
//! The actuator is discrete at the plant rate: an event acts from the first plant step at or
//! after its time, and over one step the road-wheel angle is the mean of the exact lag response
//! at the step's ends (exact for the ramp of a rate limit, second-order accurate for the lag).
//! Being discrete, it adds no stiffness to the RK4 chassis integration.

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::effects::EffectsConfig;
use crate::vehicle::VehicleParams;

/// A controller's output.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Command {
    /// Road-wheel steering angle asked for (rad).
    pub steer_rad: f64,
    /// Longitudinal acceleration demand `a_x` (m/s^2), the nominal model's input: net tyre force
    /// over mass, before drag, rolling resistance and grade.
    pub accel_m_s2: f64,
}

/// RNG stream of the latency draws (sensor noise uses another, so that switching one effect
/// off does not change the other's random numbers).
pub const LATENCY_STREAM: u64 = 2;

/// Latency, steering system and drivetrain demand between controller and chassis.
#[derive(Debug, Clone)]
pub struct Actuators {
    steer_events: VecDeque<(f64, f64)>,
    accel_events: VecDeque<(f64, f64)>,
    steer_input_rad: f64,
    rack_rad: f64,
    road_wheel_rad: f64,
    accel_m_s2: f64,
    last_net_s: f64,
    last_latency_s: f64,
    latency: Option<(f64, f64)>,
    delay_s: f64,
    tau_s: f64,
    rate_max_rad_s: Option<f64>,
    lock_rad: Option<f64>,
    offset_rad: f64,
    rng: ChaCha8Rng,
}

impl Actuators {
    /// Actuators for resolved `effects` of `vehicle`, latency draws from `seed`.
    pub fn new(effects: &EffectsConfig, vehicle: &VehicleParams, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(LATENCY_STREAM);
        let rate = effects
            .steering_rate_limit
            .map(|r| r.rate_max.unwrap_or(vehicle.limits.steer_rate_max_rad_s));
        Self {
            steer_events: VecDeque::new(),
            accel_events: VecDeque::new(),
            steer_input_rad: 0.0,
            rack_rad: 0.0,
            road_wheel_rad: 0.0,
            accel_m_s2: 0.0,
            last_net_s: f64::NEG_INFINITY,
            last_latency_s: 0.0,
            latency: effects.control_latency.map(|l| (l.latency, l.jitter)),
            delay_s: effects.steering_lag.map_or(0.0, |l| l.delay),
            tau_s: effects.steering_lag.map_or(0.0, |l| l.tau_steer),
            rate_max_rad_s: rate,
            lock_rad: rate.map(|_| vehicle.limits.steer_max_rad),
            offset_rad: effects.steering_offset.map_or(0.0, |o| o.steer_offset),
            rng,
        }
    }

    /// Sets the steady state: the command `cmd` has been acting for a long time.
    pub fn settle(&mut self, cmd: Command) {
        self.steer_events.clear();
        self.accel_events.clear();
        self.steer_input_rad = self.limit(cmd.steer_rad);
        self.rack_rad = self.steer_input_rad;
        self.road_wheel_rad = self.rack_rad + self.offset_rad;
        self.accel_m_s2 = cmd.accel_m_s2;
    }

    fn limit(&self, steer_rad: f64) -> f64 {
        match self.lock_rad {
            Some(l) => steer_rad.clamp(-l, l),
            None => steer_rad,
        }
    }

    /// Sends a command at time `t_s` (through the latency).
    pub fn issue(&mut self, t_s: f64, cmd: Command) {
        let lat = match self.latency {
            Some((fixed, jitter)) => {
                let x: f64 = self.rng.sample(rand_distr::Exp1);
                fixed + jitter * x
            }
            None => 0.0,
        };
        self.last_latency_s = lat;
        let t_net = (t_s + lat).max(self.last_net_s);
        self.last_net_s = t_net;
        self.accel_events.push_back((t_net, cmd.accel_m_s2));
        self.steer_events
            .push_back((t_net + self.delay_s, cmd.steer_rad));
    }

    /// Latency drawn for the last command issued (s).
    pub fn last_latency_s(&self) -> f64 {
        self.last_latency_s
    }

    /// Applies the events due by `t_s` and advances the steering over `[t_s, t_s + dt_s)`.
    pub fn update(&mut self, t_s: f64, dt_s: f64) {
        // Events due at the step start (1e-9 s absorbs rounding of t = k / rate).
        let due = t_s + 1e-9;
        while let Some(&(ta, a)) = self.accel_events.front() {
            if ta > due {
                break;
            }
            self.accel_m_s2 = a;
            self.accel_events.pop_front();
        }
        while let Some(&(ts, s)) = self.steer_events.front() {
            if ts > due {
                break;
            }
            self.steer_input_rad = self.limit(s);
            self.steer_events.pop_front();
        }
        let target = self.steer_input_rad;
        let start = self.rack_rad;
        let mut end = if self.tau_s > 0.0 {
            target + (start - target) * (-dt_s / self.tau_s).exp()
        } else {
            target
        };
        if let Some(r) = self.rate_max_rad_s {
            end = start + (end - start).clamp(-r * dt_s, r * dt_s);
        }
        self.rack_rad = end;
        let over_step = if self.tau_s > 0.0 || self.rate_max_rad_s.is_some() {
            0.5 * (start + end)
        } else {
            end
        };
        self.road_wheel_rad = over_step + self.offset_rad;
    }

    /// Road-wheel angle acting over the current step (rad).
    pub fn road_wheel_rad(&self) -> f64 {
        self.road_wheel_rad
    }

    /// Acceleration demand acting over the current step (m/s^2).
    pub fn accel_m_s2(&self) -> f64 {
        self.accel_m_s2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::effects::{ControlLatency, SteeringLag, SteeringRateLimit};

    fn run(a: &mut Actuators, steps: usize, dt: f64) -> Vec<f64> {
        (0..steps)
            .map(|k| {
                a.update(k as f64 * dt, dt);
                a.road_wheel_rad()
            })
            .collect()
    }

    #[test]
    fn without_effects_the_command_acts_at_once() {
        let v = VehicleParams::builtin_default();
        let mut a = Actuators::new(&EffectsConfig::off(), &v, 1);
        a.issue(
            0.0,
            Command {
                steer_rad: 0.1,
                accel_m_s2: 2.0,
            },
        );
        a.update(0.0, 0.002);
        assert_eq!(a.road_wheel_rad(), 0.1);
        assert_eq!(a.accel_m_s2(), 2.0);
    }

    #[test]
    fn lag_delay_and_rate_limit() {
        let v = VehicleParams::builtin_default();
        let dt = 0.002;
        let mut fx = EffectsConfig::off();
        fx.steering_lag = Some(SteeringLag {
            tau_steer: 0.05,
            delay: 0.02,
        });
        let mut a = Actuators::new(&fx, &v, 1);
        a.issue(
            0.0,
            Command {
                steer_rad: 0.1,
                accel_m_s2: 0.0,
            },
        );
        let d = run(&mut a, 200, dt);
        // Nothing before the delay (10 steps of 2 ms), then 1 - exp(-t/tau), averaged over
        // each step: step 34 runs from 24 to 25 steps after the command reached the rack.
        assert!(d[..10].iter().all(|&x| x == 0.0));
        let e = |n: f64| (-(n * dt) / 0.05f64).exp();
        let exact_mean = 0.1 * (1.0 - 0.5 * (e(24.0) + e(25.0)));
        // 1e-12: the same closed form, evaluated by a different sequence of operations.
        assert!(
            (d[34] - exact_mean).abs() < 1e-12,
            "{} vs {exact_mean}",
            d[34]
        );

        fx.steering_lag = None;
        fx.steering_rate_limit = Some(SteeringRateLimit {
            rate_max: Some(1.0),
        });
        let mut a = Actuators::new(&fx, &v, 1);
        a.issue(
            0.0,
            Command {
                steer_rad: 0.5,
                accel_m_s2: 0.0,
            },
        );
        let d = run(&mut a, 400, dt);
        // 1 rad/s: the rack ramps 2 mrad per step up to the 0.35 rad lock.
        assert!((d[0] - 0.001).abs() < 1e-12);
        assert!((d[99] - 0.199).abs() < 1e-12);
        assert!((d[399] - 0.35).abs() < 1e-12);
    }

    #[test]
    fn latency_is_fixed_plus_exponential_and_keeps_order() {
        let v = VehicleParams::builtin_default();
        let mut fx = EffectsConfig::off();
        fx.control_latency = Some(ControlLatency {
            latency: 0.03,
            jitter: 0.015,
        });
        let mut a = Actuators::new(&fx, &v, 7);
        let n = 20_000;
        let mut sum = 0.0;
        let mut min = f64::INFINITY;
        for k in 0..n {
            a.issue(k as f64 * 0.05, Command::default());
            sum += a.last_latency_s();
            min = min.min(a.last_latency_s());
        }
        let mean = sum / n as f64;
        // Mean 0.045 s; the sample mean's standard error is 0.015 / sqrt(20000) = 1.1e-4 s:
        // 5e-4 is 4.7 standard errors.
        assert!((mean - 0.045).abs() < 5e-4, "{mean}");
        assert!(min >= 0.03);
        let times: Vec<f64> = a.accel_events.iter().map(|e| e.0).collect();
        assert!(times.windows(2).all(|w| w[1] >= w[0]));
        // Same seed, same draws.
        let mut b = Actuators::new(&fx, &v, 7);
        b.issue(0.0, Command::default());
        let mut c = Actuators::new(&fx, &v, 7);
        c.issue(0.0, Command::default());
        assert_eq!(b.last_latency_s(), c.last_latency_s());
    }
}
