//! One tyre of the plant: Magic Formula lateral force, load-sensitive friction and the friction
//! ellipse that couples longitudinal and lateral force.
//!
//! Pure lateral force at slip angle `alpha` and normal load `F_z` (same `B, C, E, mu` as the
//! vehicle file, so a single-track-equivalent plant reproduces the nominal axle curves):
//!
//! ```text
//! F_y0 = mu F_z sin(C atan(B alpha - E (B alpha - atan(B alpha))))
//! mu   = mu0 (1 - k_load (F_z - F_z0) / F_z0)          (tire_load_sensitivity; else mu0)
//! ```
//!
//! Combined slip (the friction ellipse with exponent `n`): the longitudinal force is limited to
//! [`FX_UTILISATION_MAX`] `mu F_z` and the lateral force scaled by
//! `(1 - |F_x / (mu F_z)|^n)^(1/n)`.

/// Share of the friction limit a wheel's longitudinal force may use (the nominal model's
/// combined-slip augmentation caps each axle the same way).
pub use crate::vehicle::model::FX_UTILISATION_MAX;

/// Magic Formula coefficients of one tyre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagicFormula {
    /// Stiffness factor B (1/rad).
    pub b: f64,
    /// Shape factor C (1).
    pub c: f64,
    /// Curvature factor E (1).
    pub e: f64,
    /// Peak friction coefficient at the nominal load (1).
    pub mu: f64,
}

impl MagicFormula {
    /// `sin(C atan(B a - E (B a - atan(B a))))`: the normalised lateral force `F_y / (mu F_z)`.
    #[inline]
    pub fn shape(&self, alpha_rad: f64) -> f64 {
        let ba = self.b * alpha_rad;
        (self.c * (ba - self.e * (ba - ba.atan())).atan()).sin()
    }

    /// Slip angle of the peak force (rad), where `C atan(...) = pi / 2` (for `E = 0`).
    pub fn peak_slip_rad(&self) -> f64 {
        (std::f64::consts::FRAC_PI_2 / self.c).tan() / self.b
    }

    /// Friction coefficient at load `fz_n` with load sensitivity `k` about `fz0_n` (never below
    /// a tenth of the nominal value, which only extreme loads would reach).
    #[inline]
    pub fn mu_at(&self, fz_n: f64, fz0_n: f64, k_load: f64) -> f64 {
        if k_load == 0.0 {
            return self.mu;
        }
        (self.mu * (1.0 - k_load * (fz_n - fz0_n) / fz0_n)).max(0.1 * self.mu)
    }
}

/// Forces of one wheel in its own frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelForce {
    /// Longitudinal force delivered (N).
    pub fx_n: f64,
    /// Lateral force (N).
    pub fy_n: f64,
}

/// Combines a longitudinal force demand with the pure lateral force of a wheel whose friction
/// limit is `cap_n = mu F_z`.
///
/// `ellipse_exponent = None` (no combined slip): the demand is delivered as asked and the
/// lateral force is the pure one (the nominal model's assumption).
#[inline]
pub fn combine(
    fx_demand_n: f64,
    fy0_n: f64,
    cap_n: f64,
    ellipse_exponent: Option<f64>,
) -> WheelForce {
    let Some(n) = ellipse_exponent else {
        return WheelForce {
            fx_n: fx_demand_n,
            fy_n: fy0_n,
        };
    };
    if cap_n <= 0.0 {
        return WheelForce::default();
    }
    let lim = FX_UTILISATION_MAX * cap_n;
    let fx = fx_demand_n.clamp(-lim, lim);
    let u = (fx / cap_n).abs();
    let factor = if u == 0.0 {
        1.0
    } else if n == 2.0 {
        (1.0 - u * u).sqrt()
    } else {
        (1.0 - u.powf(n)).powf(1.0 / n)
    };
    WheelForce {
        fx_n: fx,
        fy_n: fy0_n * factor,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn front() -> MagicFormula {
        MagicFormula {
            b: 10.0,
            c: 1.6,
            e: 0.0,
            mu: 1.5,
        }
    }

    #[test]
    fn peak_is_mu_fz_at_the_peak_slip() {
        let t = front();
        let a = t.peak_slip_rad();
        // atan(B a) = pi / (2 C): a = tan(0.9817) / 10 = 0.1496 rad for the front tyre.
        assert!((a - 0.149_66).abs() < 1e-4, "{a}");
        assert!((t.shape(a) - 1.0).abs() < 1e-12);
        // The peak is a maximum: finite differences either side are lower.
        assert!(t.shape(a + 1e-3) < 1.0 && t.shape(a - 1e-3) < 1.0);
        // Odd in the slip angle.
        assert_eq!(t.shape(-0.07), -t.shape(0.07));
    }

    #[test]
    fn load_sensitivity_lowers_friction_above_nominal_load() {
        let t = front();
        assert_eq!(t.mu_at(3000.0, 3000.0, 0.12), 1.5);
        // +50 % load, k = 0.12: mu falls by 6 %.
        assert!((t.mu_at(4500.0, 3000.0, 0.12) - 1.5 * 0.94).abs() < 1e-12);
        assert!((t.mu_at(1500.0, 3000.0, 0.12) - 1.5 * 1.06).abs() < 1e-12);
    }

    #[test]
    fn friction_ellipse() {
        // Half the friction used longitudinally leaves sqrt(1 - 0.25) laterally (n = 2).
        let w = combine(-2000.0, 3000.0, 4000.0, Some(2.0));
        assert_eq!(w.fx_n, -2000.0);
        assert!((w.fy_n - 3000.0 * 0.75_f64.sqrt()).abs() < 1e-9);
        // General exponent agrees with the n = 2 branch.
        let g = combine(-2000.0, 3000.0, 4000.0, Some(2.0 + 1e-12));
        assert!((g.fy_n - w.fy_n).abs() < 1e-6);
        // Demands beyond the limit are held at FX_UTILISATION_MAX.
        let s = combine(9000.0, 3000.0, 4000.0, Some(2.0));
        assert_eq!(s.fx_n, 0.95 * 4000.0);
        assert!((s.fy_n - 3000.0 * (1.0 - 0.95f64 * 0.95).sqrt()).abs() < 1e-9);
        // Without combined slip, nothing couples.
        let o = combine(9000.0, 3000.0, 4000.0, None);
        assert_eq!((o.fx_n, o.fy_n), (9000.0, 3000.0));
        // A lifted wheel makes no force.
        assert_eq!(combine(100.0, 50.0, 0.0, Some(2.0)), WheelForce::default());
    }
}
