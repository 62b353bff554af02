//! Augmentations that act on signals over time rather than on one state: the `steering_lag`
//! effect (the road-wheel angle follows the recorded command through a delay and a first-order
//! lag) and `tire_relaxation` (the slip angle follows its steady-state value with the time
//! constant `sigma / vx`). Both are exact discretisations of the first-order systems with the
//! input held between samples, so they work on any sampling.

/// Road-wheel angle from a recorded steering command: a pure delay, then a first-order lag.
///
/// `t_s` must increase. Before the first sample minus the delay, the first value is held.
pub fn lagged_steer(t_s: &[f64], steer_rad: &[f64], tau_s: f64, delay_s: f64) -> Vec<f64> {
    assert_eq!(t_s.len(), steer_rad.len(), "time and steer lengths");
    let n = t_s.len();
    if n == 0 {
        return Vec::new();
    }
    // Delayed command by linear interpolation in time.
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
    if tau_s <= 0.0 {
        return delayed;
    }
    let mut out = Vec::with_capacity(n);
    let mut y = delayed[0];
    out.push(y);
    for k in 1..n {
        let a = (-(t_s[k] - t_s[k - 1]) / tau_s).exp();
        y = a * y + (1.0 - a) * delayed[k - 1];
        out.push(y);
    }
    out
}

/// Relaxed slip angles: `d alpha / dt = (vx / sigma) (alpha_ss - alpha)` per axle.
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
        let v = vx_m_s[k - 1].max(1.0);
        let w = (-dt * v / sigma_m).exp();
        for i in 0..2 {
            a[i] = w * a[i] + (1.0 - w) * alpha_ss_rad[k - 1][i];
        }
        out.push(a);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lag_step_response_is_exponential_and_delay_shifts_it() {
        let t: Vec<f64> = (0..400).map(|k| k as f64 * 0.005).collect();
        let u: Vec<f64> = t
            .iter()
            .map(|&x| if x >= 0.5 { 0.1 } else { 0.0 })
            .collect();
        let y = lagged_steer(&t, &u, 0.1, 0.2);
        for (k, &tk) in t.iter().enumerate() {
            // The delayed step reaches the lag at 0.7 s, a sample instant, and the input is held
            // between samples, so the discretisation is exact at the samples.
            let te = tk - 0.7;
            let expect = if te <= 0.0 {
                0.0
            } else {
                0.1 * (1.0 - (-te / 0.1).exp())
            };
            assert!(
                (y[k] - expect).abs() < 1e-12,
                "t {tk}: {} vs {expect}",
                y[k]
            );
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
        // tau = 0.4 / 20 = 0.02 s: after 0.02 s, 1 - 1/e of the way (first sample holds 0).
        let k = 21;
        let expect = 0.05 * (1.0 - (-(t[k] - 0.001) / 0.02f64).exp());
        assert!(
            (out[k][0] - expect).abs() < 1e-3 * 0.05,
            "{} vs {expect}",
            out[k][0]
        );
    }
}
