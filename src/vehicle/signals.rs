//! Augmentations that act on signals over time rather than on one state: the `steering_lag`
//! effect (the road-wheel angle follows the recorded command through a delay and a first-order
//! lag), `tire_relaxation` (the slip angle follows its steady-state value with the time
//! constant `sigma / vx`) and the suspension lag of `load_transfer_longitudinal` (the load
//! transfer follows the acceleration through a first-order lag `tau_susp`). All are exact
//! discretisations of the first-order systems (the command held between samples, the
//! steady-state slip linear between them), so they work on any sampling.
//! [`segment_signals`] applies a model's augmentations to one contiguous recorded segment.

use super::model::{Model, RowSignals};

/// A held input through a pure delay, then a first-order lag: the road-wheel angle from a
/// recorded steering command (`steering_lag`), or the acceleration the load transfer follows.
///
/// The input is held from each sample to the next (zero-order hold, as ingest aligns it),
/// and the value returned at sample `k` is the mean lagged value over `[t_k, t_{k+1})`
/// (the last sample uses the previous step), the interval over which the sample's input acts
/// in an RK4 replay and the one over which the unlagged model applies `u[k]`. So the lag
/// tends continuously to the unlagged model as `tau, delay -> 0`; the lag state's value at the
/// sample instant would instead tend to `u[k-1]`, a whole sample of extra delay.
///
/// `t_s` must increase. Before the first sample minus the delay, the first value is held.
pub fn lagged_input(t_s: &[f64], steer_rad: &[f64], tau_s: f64, delay_s: f64) -> Vec<f64> {
    assert_eq!(t_s.len(), steer_rad.len(), "time and steer lengths");
    let n = t_s.len();
    if n == 0 {
        return Vec::new();
    }
    // The delayed held command's mean over each interval, which for a delay within any number
    // of samples is the linear interpolation of the samples at `t_k - delay`.
    let mut j = 0usize;
    let delayed: Vec<f64> = t_s
        .iter()
        .map(|&t| {
            let td = t - delay_s;
            if td <= t_s[0] {
                return steer_rad[0];
            }
            while j + 1 < n && t_s[j + 1] < td {
                j += 1;
            }
            if j + 1 >= n {
                return steer_rad[n - 1];
            }
            let w = (td - t_s[j]) / (t_s[j + 1] - t_s[j]);
            steer_rad[j] * (1.0 - w) + steer_rad[j + 1] * w
        })
        .collect();
    if tau_s <= 0.0 || n == 1 {
        return delayed;
    }
    // Lag state `y_k` at the sample instants, the interval's input taken as its mean; over the
    // interval the state moves from `y_k` towards `d_k`, with mean
    // `d_k + (y_k - d_k) (tau / h) (1 - exp(-h / tau))`.
    let mut out = Vec::with_capacity(n);
    let mut y = delayed[0];
    for k in 0..n {
        let h = if k + 1 < n {
            t_s[k + 1] - t_s[k]
        } else {
            t_s[k] - t_s[k - 1]
        };
        let a = (-h / tau_s).exp();
        let share = if h > 0.0 { tau_s / h * (1.0 - a) } else { 1.0 };
        out.push(delayed[k] + (y - delayed[k]) * share);
        y = a * y + (1.0 - a) * delayed[k];
    }
    out
}

/// Relaxed slip angles: `d alpha / dt = (vx / sigma) (alpha_ss - alpha)` per axle.
///
/// The steady-state slip angle is a continuous signal (it follows the states), so it is taken
/// as linear between samples (first-order hold), and each step is the exact response to that
/// ramp with the speed of the step's midpoint. Holding it constant over a step instead would
/// delay the response by a whole sample as `sigma / vx` falls below the sample interval (at
/// 20 Hz and race speeds the relaxation time constant is 10-20 ms against 50 ms samples), and a
/// fitted `sigma` would shrink to make up for that delay.
pub fn relaxed_slip(
    t_s: &[f64],
    alpha_ss_rad: &[[f64; 2]],
    vx_m_s: &[f64],
    sigma_m: f64,
) -> Vec<[f64; 2]> {
    assert_eq!(t_s.len(), alpha_ss_rad.len(), "time and slip lengths");
    assert_eq!(t_s.len(), vx_m_s.len(), "time and speed lengths");
    let n = t_s.len();
    let mut out = Vec::with_capacity(n);
    if n == 0 {
        return out;
    }
    let mut a = alpha_ss_rad[0];
    out.push(a);
    for k in 1..n {
        let dt = t_s[k] - t_s[k - 1];
        let v = (0.5 * (vx_m_s[k - 1] + vx_m_s[k])).max(1.0);
        let tau = sigma_m / v;
        let w = (-dt / tau).exp();
        // Ramp share of the step: 1 - (tau / dt)(1 - w), from 0 (slow lag) to 1 (no lag).
        let ramp = if dt > 0.0 {
            1.0 - tau / dt * (1.0 - w)
        } else {
            0.0
        };
        for i in 0..2 {
            let (u0, u1) = (alpha_ss_rad[k - 1][i], alpha_ss_rad[k][i]);
            a[i] = w * a[i] + (1.0 - w) * u0 + ramp * (u1 - u0);
        }
        out.push(a);
    }
    out
}

/// A model's signals over one contiguous segment of recorded samples.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentSignals {
    /// Steer the model sees (rad): the recorded one, or lagged by `steering_lag`.
    pub steer_rad: Vec<f64>,
    /// Relaxed slip angles (rad), with `tire_relaxation`.
    pub slip_rad: Option<Vec<[f64; 2]>>,
    /// Effective `a_x` through the suspension's lag (m/s^2), with a positive
    /// `load_transfer_longitudinal.tau_susp`.
    pub ax_load_m_s2: Option<Vec<f64>>,
}

impl SegmentSignals {
    /// Sample `j`'s model input `[steer, a_x]` for the recorded `a_x`.
    pub fn input(&self, j: usize, ax_m_s2: f64) -> [f64; 2] {
        [self.steer_rad[j], ax_m_s2]
    }

    /// Sample `j`'s signals for one evaluation.
    pub fn row(&self, j: usize) -> RowSignals<f64> {
        RowSignals {
            slip_rad: self.slip_rad.as_ref().map(|s| s[j]),
            ax_load_m_s2: self.ax_load_m_s2.as_ref().map(|a| a[j]),
        }
    }
}

/// The signals of `model`'s augmentations that act over time, over one contiguous segment:
/// times `t_s`, measured states `x`, recorded steer and `a_x` command. The history of each
/// filter starts at the segment's first sample.
pub fn segment_signals(
    model: &Model,
    t_s: &[f64],
    x: &[[f64; 6]],
    steer_rad: &[f64],
    ax_m_s2: &[f64],
) -> SegmentSignals {
    assert_eq!(t_s.len(), x.len(), "time and state lengths");
    assert_eq!(t_s.len(), ax_m_s2.len(), "time and a_x lengths");
    let steer = match model.steering_lag {
        Some((tau, delay)) => lagged_input(t_s, steer_rad, tau, delay),
        None => steer_rad.to_vec(),
    };
    let needs_effective =
        model.relaxation_length_m.is_some() || model.load_transfer_tau_s.is_some();
    let effective: Vec<[f64; 2]> = if needs_effective {
        x.iter()
            .zip(steer.iter().zip(ax_m_s2))
            .map(|(xi, (&d, &a))| Model::effective_inputs(&model.params, xi, &[d, a]))
            .collect()
    } else {
        Vec::new()
    };
    let slip = model.relaxation_length_m.map(|sigma| {
        let ss: Vec<[f64; 2]> = x
            .iter()
            .zip(&effective)
            .map(|(xi, ue)| Model::slip_angles(&model.params, xi, &ue[0]))
            .collect();
        let vx: Vec<f64> = x.iter().map(|v| v[0]).collect();
        relaxed_slip(t_s, &ss, &vx, sigma)
    });
    // The plant's suspension follows the ground forces, which the effective command sets.
    let ax_load = model.load_transfer_tau_s.map(|tau| {
        let a: Vec<f64> = effective.iter().map(|ue| ue[1]).collect();
        lagged_input(t_s, &a, tau, 0.0)
    });
    SegmentSignals {
        steer_rad: steer,
        slip_rad: slip,
        ax_load_m_s2: ax_load,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lag_step_response_is_exponential_and_delay_shifts_it() {
        let h = 0.005;
        let t: Vec<f64> = (0..400).map(|k| k as f64 * h).collect();
        let u: Vec<f64> = t
            .iter()
            .map(|&x| if x >= 0.5 { 0.1 } else { 0.0 })
            .collect();
        let (tau, c) = (0.1f64, 0.1);
        let y = lagged_input(&t, &u, tau, 0.2);
        for (k, &tk) in t.iter().enumerate() {
            // The delayed step reaches the lag at 0.7 s, a sample instant, and the input is held
            // between samples, so the interval means are exact: the response
            // `c (1 - exp(-te / tau))` averaged over `[te, te + h)`.
            let te = tk - 0.7;
            let expect = if te < -1e-12 {
                0.0
            } else {
                c * (1.0 - tau / h * (1.0 - (-h / tau).exp()) * (-te / tau).exp())
            };
            assert!(
                (y[k] - expect).abs() < 1e-12,
                "t {tk}: {} vs {expect}",
                y[k]
            );
        }
    }

    #[test]
    fn lag_tends_to_the_held_command_as_its_time_constant_vanishes() {
        // 20 Hz samples of a fast steering sequence: with tau -> 0 and no delay the road-wheel
        // angle over each interval is the command itself, not the previous sample's.
        let t: Vec<f64> = (0..60).map(|k| k as f64 * 0.05).collect();
        let u: Vec<f64> = t.iter().map(|&x| (7.0 * x).sin() * 0.1).collect();
        // The interval mean departs from the command by (tau / h) (u_{k-1} - u_k).
        let tau = 1e-7;
        let y = lagged_input(&t, &u, tau, 0.0);
        assert_eq!(y[0], u[0]);
        for k in 1..t.len() {
            let expect = u[k] + (u[k - 1] - u[k]) * tau / 0.05;
            assert!((y[k] - expect).abs() < 1e-14, "k {k}: {} vs {expect}", y[k]);
        }
        // A delay of a whole sample and no lag is the previous sample.
        let d = lagged_input(&t, &u, 0.0, 0.05);
        for k in 1..t.len() {
            assert!((d[k] - u[k - 1]).abs() < 1e-12);
        }
    }

    #[test]
    fn relaxation_time_constant_is_sigma_over_speed() {
        let t: Vec<f64> = (0..200).map(|k| k as f64 * 0.001).collect();
        let a = vec![[0.05, 0.02]; 200];
        let mut a0 = a.clone();
        a0[0] = [0.0, 0.0];
        let v = vec![20.0; 200];
        let out = relaxed_slip(&t, &a0, &v, 0.4);
        // tau = 0.4 / 20 = 0.02 s. The input ramps from 0 to c over the first step T and then
        // holds: y(t) = c (1 - (tau / T)(1 - e^(-T / tau)) e^(-(t - T) / tau)) for t >= T,
        // which the first-order-hold steps reproduce to rounding.
        let (c, tau, big_t) = (0.05, 0.02f64, 0.001);
        for k in [1, 21, 60, 199] {
            let expect = c
                * (1.0
                    - tau / big_t * (1.0 - (-big_t / tau).exp()) * (-(t[k] - big_t) / tau).exp());
            assert!(
                (out[k][0] - expect).abs() < 1e-12,
                "k {k}: {} vs {expect}",
                out[k][0]
            );
        }
        // After 0.02 s past the ramp, close to 1 - 1/e of the way.
        assert!((out[21][0] / c - (1.0 - (-1.0f64).exp())).abs() < 0.02);
    }

    #[test]
    fn relaxation_faster_than_the_samples_lags_by_its_time_constant_not_a_sample() {
        // 20 Hz samples, tau = 0.3 / 25 = 12 ms: a slip angle rising at 1 rad/s is followed
        // with a lag of tau (the ramp response settles to u(t - tau)), not of 50 ms.
        let t: Vec<f64> = (0..40).map(|k| k as f64 * 0.05).collect();
        let a: Vec<[f64; 2]> = t.iter().map(|&x| [x, 0.5 * x]).collect();
        let v = vec![25.0; 40];
        let out = relaxed_slip(&t, &a, &v, 0.3);
        let tau = 0.3 / 25.0;
        for k in 5..40 {
            // Settled: the transient e^(-t / tau) is below 1e-9 after 5 samples.
            assert!(
                (out[k][0] - (t[k] - tau)).abs() < 1e-9,
                "k {k}: {}",
                out[k][0]
            );
            assert!((out[k][1] - 0.5 * (t[k] - tau)).abs() < 1e-9);
        }
    }
    fn with_load_transfer(h_cg: f64, tau_susp: f64) -> crate::vehicle::VehicleParams {
        let mut v = crate::vehicle::VehicleParams::builtin_default();
        v.effects.load_transfer_longitudinal =
            Some(crate::vehicle::LoadTransferLongitudinal { h_cg, tau_susp });
        v
    }

    #[test]
    fn lagged_load_transfer_follows_a_braking_step_with_the_suspension_time_constant() {
        // Braking at -8 m/s^2 from t = 0.5 s, 100 Hz samples, a straight at 40 m/s.
        let (h, tau, h_cg) = (0.01, 0.08, 0.5);
        let v = with_load_transfer(h_cg, tau);
        let model = Model::new(&v);
        let t: Vec<f64> = (0..200).map(|k| k as f64 * h).collect();
        let x = vec![[40.0, 0.0, 0.0, 0.0, 0.0, 0.0]; t.len()];
        let steer = vec![0.0; t.len()];
        let ax: Vec<f64> = t
            .iter()
            .map(|&s| if s >= 0.5 { -8.0 } else { 0.0 })
            .collect();
        let sig = segment_signals(&model, &t, &x, &steer, &ax);
        let road = crate::vehicle::ConstantRoad::default();
        let quasi = Model::new(&with_load_transfer(h_cg, 0.0));
        assert_eq!(quasi.load_transfer_tau_s, None);
        let (m, l) = (v.chassis.mass_kg, v.wheelbase_m());
        let rx = model.params.rx_n;
        let fz_static = v.static_axle_loads_n().0;
        for k in [49, 50, 58, 70, 120, 199] {
            let u = sig.input(k, ax[k]);
            let fz = model
                .evaluate(&model.params, &road, &x[k], &u, sig.row(k))
                .fz_n[0];
            // Mean over [t_k, t_k + h) of the lagged acceleration after the step at 0.5 s.
            let te = t[k] - 0.5;
            let a_mean = if te < -1e-12 {
                0.0
            } else {
                -8.0 * (1.0 - tau / h * (1.0 - (-h / tau).exp()) * (-te / tau).exp())
            };
            let expect = fz_static - m * (a_mean - rx / m) * h_cg / l;
            assert!(
                (fz - expect).abs() < 1e-9 * fz_static,
                "k {k}: {fz} vs {expect}"
            );
        }
        // Settled (1.5 s = 19 tau after the step), the lagged transfer is the quasi-static one.
        let k = 199;
        let settled = model.evaluate(&model.params, &road, &x[k], &[0.0, ax[k]], sig.row(k));
        let q = quasi.evaluate(&quasi.params, &road, &x[k], &[0.0, ax[k]], RowSignals::NONE);
        assert!((settled.fz_n[0] - q.fz_n[0]).abs() < 1e-6 * q.fz_n[0]);
        assert!((settled.fz_n[1] - q.fz_n[1]).abs() < 1e-6 * q.fz_n[1]);
        // Load is moved, not made: the axle loads sum to the weight at every sample.
        for k in 0..t.len() {
            let o = model.evaluate(&model.params, &road, &x[k], &[0.0, ax[k]], sig.row(k));
            let w = m * crate::vehicle::G_M_S2;
            assert!((o.fz_n[0] + o.fz_n[1] - w).abs() < 1e-9 * w);
        }
    }

    #[test]
    fn signals_are_absent_without_the_augmentations() {
        let model = Model::new(&crate::vehicle::VehicleParams::builtin_default());
        let t = [0.0, 0.05, 0.1];
        let x = [[30.0, 0.1, 0.2, 0.0, 0.0, 0.0]; 3];
        let sig = segment_signals(&model, &t, &x, &[0.01, 0.02, 0.03], &[1.0, 2.0, 3.0]);
        assert_eq!(sig.steer_rad, vec![0.01, 0.02, 0.03]);
        assert_eq!(sig.row(1), RowSignals::NONE);
        assert_eq!(sig.input(2, 3.0), [0.03, 3.0]);
    }
}
