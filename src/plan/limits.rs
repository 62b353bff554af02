//! The vehicle as the planner sees it: the nominal model without its power clamp (the clamp
//! is a kink; the planner imposes the power limit as a smooth inequality instead) and the
//! input limits of the vehicle file, plus the optional friction ellipse.

use crate::vehicle::{G_M_S2, Model, VehicleParams};

/// Limits and model of one vehicle for planning.
#[derive(Debug, Clone)]
pub struct PlanVehicle {
    /// The nominal model with `p_max_w = None` (power is a constraint here, not a clamp).
    pub model: Model,
    /// Mass (kg).
    pub mass_kg: f64,
    /// Largest road-wheel angle (rad).
    pub steer_max_rad: f64,
    /// Throttle limit (m/s^2).
    pub ax_max_m_s2: f64,
    /// Braking limit (negative, m/s^2).
    pub ax_min_m_s2: f64,
    /// Lowest speed (m/s).
    pub vx_min_m_s: f64,
    /// Engine power at the wheels (W), when the vehicle file has `[effects.power_limit]`.
    pub p_max_w: Option<f64>,
    /// Radius of the combined-acceleration circle `a_x^2 + a_y^2 <= r^2` (m/s^2), if used.
    pub ellipse_m_s2: Option<f64>,
    /// Wind drag (kg/m).
    pub cxw_kg_per_m: f64,
    /// Rolling resistance (N).
    pub rx_n: f64,
    /// Slip angle of the peak lateral force, front and rear (rad).
    pub alpha_peak_rad: [f64; 2],
    /// Chassis width (m).
    pub chassis_width_m: f64,
}

impl PlanVehicle {
    /// The planning view of a vehicle file. `ellipse_scale` (1) scales the friction circle
    /// radius `min(mu_f, mu_r) g`; `None` turns the combined-acceleration limit off.
    pub fn new(v: &VehicleParams, ellipse_scale: Option<f64>) -> Self {
        let mut model = Model::new(v);
        let p_max_w = model.params.p_max_w.take();
        let mu = v.tire.front.mu.min(v.tire.rear.mu);
        let peak = |t: &crate::vehicle::Tire| alpha_peak(t.b, t.c, t.e);
        Self {
            model,
            mass_kg: v.chassis.mass_kg,
            steer_max_rad: v.limits.steer_max_rad,
            ax_max_m_s2: v.limits.ax_max_m_s2,
            ax_min_m_s2: v.limits.ax_min_m_s2,
            vx_min_m_s: v.limits.vx_min_m_s,
            p_max_w,
            ellipse_m_s2: ellipse_scale.map(|k| k * mu * G_M_S2),
            cxw_kg_per_m: v.cxw_kg_per_m(),
            rx_n: v.rx_n(),
            alpha_peak_rad: [peak(&v.tire.front), peak(&v.tire.rear)],
            chassis_width_m: v.chassis.chassis_width_m,
        }
    }

    /// Largest throttle acceleration at speed `v` (m/s^2): the box limit and the power limit.
    pub fn ax_drive_max(&self, v_m_s: f64) -> f64 {
        match self.p_max_w {
            Some(p) => self.ax_max_m_s2.min(p / (self.mass_kg * v_m_s.max(1.0))),
            None => self.ax_max_m_s2,
        }
    }

    /// Deceleration from drag and rolling resistance at speed `v` (m/s^2, positive).
    pub fn resistance_m_s2(&self, v_m_s: f64) -> f64 {
        (self.cxw_kg_per_m * v_m_s * v_m_s + self.rx_n) / self.mass_kg
    }

    /// Top speed on a flat straight (m/s): drive limit equals resistance.
    pub fn top_speed_m_s(&self) -> f64 {
        let net = |v: f64| self.ax_drive_max(v) - self.resistance_m_s2(v);
        let (mut lo, mut hi) = (1.0, 400.0);
        if net(hi) > 0.0 {
            return hi;
        }
        for _ in 0..80 {
            let mid = 0.5 * (lo + hi);
            if net(mid) > 0.0 { lo = mid } else { hi = mid }
        }
        lo
    }
}

/// Slip angle (rad) of the peak of `sin(C atan(B a - E (B a - atan(B a))))`: where the
/// argument of the outer `atan` reaches `tan(pi / (2 C))` (the inner map is increasing for
/// `E <= 1`, so bisection finds the unique crossing).
pub fn alpha_peak(b: f64, c: f64, e: f64) -> f64 {
    let target = (std::f64::consts::PI / (2.0 * c)).tan();
    let phi = |a: f64| {
        let ba = b * a;
        ba - e * (ba - ba.atan())
    };
    let (mut lo, mut hi) = (0.0, 1.5);
    if phi(hi) < target {
        return hi;
    }
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if phi(mid) < target {
            lo = mid
        } else {
            hi = mid
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_slip_of_the_pure_magic_formula() {
        // E = 0: C atan(B a) = pi/2 at a = tan(pi / (2 C)) / B exactly.
        let a = alpha_peak(10.0, 1.6, 0.0);
        let expect = (std::f64::consts::PI / 3.2).tan() / 10.0;
        // 1e-12: bisection to machine precision on an O(0.1) interval.
        assert!((a - expect).abs() < 1e-12, "{a} vs {expect}");
    }

    #[test]
    fn top_speed_balances_power_and_drag() {
        let pv = PlanVehicle::new(&VehicleParams::builtin_default(), Some(1.0));
        let v = pv.top_speed_m_s();
        let p = pv.p_max_w.unwrap();
        // At top speed the power equals the resistance power: P = (c v^2 + R) v.
        let resid = p - (pv.cxw_kg_per_m * v * v + pv.rx_n) * v;
        // 1e-6 relative: bisection tolerance on v ~ 1e-13.
        assert!(resid.abs() < 1e-6 * p, "top speed {v}: residual {resid} W");
        assert!(pv.model.params.p_max_w.is_none());
    }
}
