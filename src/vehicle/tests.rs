use std::path::Path;

use nalgebra::{SMatrix, SVector};

use super::*;

fn audi() -> (VehicleParams, Model) {
    let v = VehicleParams::builtin_default();
    let m = Model::new(&v);
    (v, m)
}

/// Newton on the lateral subsystem (vy, yaw_rate) at fixed vx and steer: vy' = yaw_rate' = 0.
fn steady_state(model: &Model, vx: f64, delta: f64) -> (f64, f64) {
    let road = ConstantRoad::default();
    let mut z = [0.0, vx * delta / 2.5];
    for _ in 0..50 {
        let x = [vx, z[0], z[1], 0.0, 0.0, 0.0];
        let (a, _) = model.jacobian_continuous(&road, &x, &[delta, 0.0]);
        let f = model.f(&road, &x, &[delta, 0.0]);
        let j = nalgebra::Matrix2::new(a[(1, 1)], a[(1, 2)], a[(2, 1)], a[(2, 2)]);
        let step = j.try_inverse().unwrap() * nalgebra::Vector2::new(f[1], f[2]);
        z[0] -= step[0];
        z[1] -= step[1];
        if step.norm() < 1e-15 {
            break;
        }
    }
    (z[0], z[1])
}

#[test]
fn steady_cornering_matches_the_linear_tyre_bicycle_at_small_slip() {
    let (v, model) = audi();
    let (fzf, fzr) = v.static_axle_loads_n();
    let t = &v.tire;
    // Cornering stiffness of the Pacejka curve at zero slip: B C D (N/rad).
    let cf = t.front.b * t.front.c * t.front.mu * fzf;
    let cr = t.rear.b * t.rear.c * t.rear.mu * fzr;
    let (m, lf, lr) = (v.chassis.mass_kg, v.chassis.lf_m, v.chassis.lr_m);
    let l = lf + lr;
    let k_us = m / l * (lr / cf - lf / cr);
    for (vx, delta) in [(10.0, 0.004), (25.0, 0.002), (45.0, 0.001)] {
        let (vy, r) = steady_state(&model, vx, delta);
        let r_lin = vx * delta / (l + k_us * vx * vx);
        let vy_lin = r_lin * (lr - m * lf * vx * vx / (l * cr));
        // Slip angles here are below 0.004 rad: B a < 0.04, so the Pacejka curve departs from
        // its tangent by (1 + C^2)/3 (B a)^2 < 2e-3 relative; cos(delta) adds < 1e-5.
        assert!(
            (r - r_lin).abs() < 2e-3 * r_lin.abs(),
            "vx {vx}: r {r} vs {r_lin}"
        );
        assert!(
            (vy - vy_lin).abs() < 2e-3 * vy_lin.abs() + 1e-6,
            "vx {vx}: vy {vy} vs {vy_lin}"
        );
        // Steady turning: lateral acceleration equals vx * yaw_rate (vy' = 0).
        let f = model.f(
            &ConstantRoad::default(),
            &[vx, vy, r, 0.0, 0.0, 0.0],
            &[delta, 0.0],
        );
        assert!(f[1].abs() < 1e-9 && f[2].abs() < 1e-9);
    }
}

#[test]
fn coast_down_follows_drag_and_rolling_resistance() {
    let (v, model) = audi();
    let road = ConstantRoad::default();
    let (m, c, rx) = (v.chassis.mass_kg, v.aero.cxw_kg_per_m, v.resistance.rx_n);
    let v0 = 50.0;
    let mut x = [v0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let dt = 0.01;
    let rk4 = |x: &[f64; 6]| {
        let f = |x: &[f64; 6]| model.f(&road, x, &[0.0, 0.0]);
        let add = |a: &[f64; 6], b: &[f64; 6], h: f64| -> [f64; 6] {
            std::array::from_fn(|i| a[i] + h * b[i])
        };
        let k1 = f(x);
        let k2 = f(&add(x, &k1, dt / 2.0));
        let k3 = f(&add(x, &k2, dt / 2.0));
        let k4 = f(&add(x, &k3, dt));
        std::array::from_fn(|i| x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
    };
    // m dv/dt = -R - C v^2  =>  v(t) = a tan(atan(v0 / a) - t R / (m a)), a = sqrt(R / C).
    let a = (rx / c).sqrt();
    for k in 1..=6000 {
        x = rk4(&x);
        let t = k as f64 * dt;
        let exact = a * ((v0 / a).atan() - t * rx / (m * a)).tan();
        // RK4 at 10 ms on a time constant of ~m/(2 C v) = 80 s: error ~1e-12; 1e-9 relative.
        assert!(
            (x[0] - exact).abs() < 1e-9 * exact,
            "t {t}: {} vs {exact}",
            x[0]
        );
        assert_eq!(x[1], 0.0);
        assert_eq!(x[2], 0.0);
    }
    // And the distance covered is the integral of speed (s' = vx on a straight centre line).
    assert!(x[5] > 0.0);
}

#[test]
fn jacobians_match_central_differences() {
    let (_, model) = audi();
    let track = crate::track::Track::builtin_default();
    let states = [
        ([35.0, 0.4, 0.3, 0.05, 1.2, 140.0], [0.03, 2.0]),
        ([18.0, -0.6, -0.8, -0.1, -2.5, 1333.0], [-0.08, -6.0]),
        ([60.0, 0.1, 0.02, 0.01, 0.3, 2500.0], [0.005, 3.5]),
    ];
    let dt = 0.05;
    for (x, u) in states {
        let lin = model.linearize_euler(&track, &x, &u, dt);
        let step = |x: &[f64; 6], u: &[f64; 2]| model.step_euler(&track, x, u, dt);
        let base = step(&x, &u);
        for i in 0..6 {
            assert!((lin.x_next[i] - base[i]).abs() < 1e-12 * (1.0 + base[i].abs()));
        }
        let mut fd_a = SMatrix::<f64, 6, 6>::zeros();
        let mut fd_b = SMatrix::<f64, 6, 2>::zeros();
        for j in 0..8 {
            let h = 1e-6 * (1.0 + if j < 6 { x[j].abs() } else { u[j - 6].abs() });
            let (mut xp, mut xm, mut up, mut um) = (x, x, u, u);
            if j < 6 {
                xp[j] += h;
                xm[j] -= h;
            } else {
                up[j - 6] += h;
                um[j - 6] -= h;
            }
            let (fp, fm) = (step(&xp, &up), step(&xm, &um));
            for i in 0..6 {
                let d = (fp[i] - fm[i]) / (2.0 * h);
                if j < 6 {
                    fd_a[(i, j)] = d;
                } else {
                    fd_b[(i, j - 6)] = d;
                }
            }
        }
        // Central differences: truncation ~h^2 f''' and round-off ~1e-16 |F| / h; with h ~ 1e-6
        // scaled by the variable, agreement to 1e-6 relative to the entry plus 1e-7 absolute.
        for i in 0..6 {
            for j in 0..6 {
                let (e, d) = (lin.a[(i, j)], fd_a[(i, j)]);
                assert!(
                    (e - d).abs() < 1e-6 * e.abs().max(1.0) + 1e-7,
                    "A[{i},{j}] {e} vs {d}"
                );
            }
            for j in 0..2 {
                let (e, d) = (lin.b[(i, j)], fd_b[(i, j)]);
                assert!(
                    (e - d).abs() < 1e-6 * e.abs().max(1.0) + 1e-7,
                    "B[{i},{j}] {e} vs {d}"
                );
            }
        }
        // D closes the affine model exactly at the nominal point.
        let xb = SVector::<f64, 6>::from_column_slice(&x);
        let ub = SVector::<f64, 2>::from_column_slice(&u);
        let back = lin.a * xb + lin.b * ub + lin.d;
        assert!((back - lin.x_next).norm() < 1e-9 * lin.x_next.norm());
    }
}

#[test]
fn mirror_symmetry_of_left_and_right_turns() {
    let (_, model) = audi();
    let x = [30.0, 0.3, 0.4, 0.05, 1.0, 0.0];
    let u = [0.04, 1.5];
    let xm = [30.0, -0.3, -0.4, -0.05, -1.0, 0.0];
    let um = [-0.04, 1.5];
    let f = model.f(
        &ConstantRoad {
            kappa: 0.01,
            grade: 0.0,
        },
        &x,
        &u,
    );
    let fm = model.f(
        &ConstantRoad {
            kappa: -0.01,
            grade: 0.0,
        },
        &xm,
        &um,
    );
    let sign = [1.0, -1.0, -1.0, -1.0, -1.0, 1.0];
    for i in 0..6 {
        // Exact mirror: only the rounding of sin/atan of negated arguments can differ.
        assert!(
            (f[i] - sign[i] * fm[i]).abs() < 1e-12 * (1.0 + f[i].abs()),
            "state {i}"
        );
    }
}

#[test]
fn augmentations_change_the_model_in_the_expected_direction() {
    let (v, base) = audi();
    let road = ConstantRoad::default();
    let x = [50.0, -0.5, 0.3, 0.0, 0.0, 0.0];
    let u = [0.04, 3.0];
    let f0 = base.f(&road, &x, &u);
    let with = |edit: &dyn Fn(&mut VehicleParams)| {
        let mut w = v.clone();
        edit(&mut w);
        Model::new(&w).f(&road, &x, &u)
    };
    // Downforce: more load, more lateral force for the same slip: larger vy'.
    let f = with(&|w| {
        w.effects.aero_downforce = Some(AeroDownforce {
            cl_a: 2.4,
            aero_balance_front: 0.45,
        })
    });
    assert!(f[1] > f0[1] + 0.5, "{} vs {}", f[1], f0[1]);
    // Power limit: at 50 m/s, 228 kW caps a_x at 3.93 m/s^2; with 200 kW at 3.44 m/s^2.
    let f = with(&|w| w.effects.power_limit = Some(PowerLimit { p_max: 200_000.0 }));
    let cap = 200_000.0 / (v.chassis.mass_kg * 50.0);
    assert!((f0[0] - f[0] - (3.0f64.min(3.93) - cap.min(3.0))).abs() < 1e-9);
    // Combined slip: driving force on the rear axle reduces its lateral force.
    let f = with(&|w| {
        w.effects.combined_slip = Some(CombinedSlip {
            ellipse_exponent: 2.0,
        })
    });
    let o0 = base.evaluate(
        &base.params,
        &road,
        &x,
        &u,
        crate::vehicle::RowSignals::NONE,
    );
    let mut w = v.clone();
    w.effects.combined_slip = Some(CombinedSlip {
        ellipse_exponent: 2.0,
    });
    let o = Model::new(&w).evaluate(
        &Model::new(&w).params,
        &road,
        &x,
        &u,
        crate::vehicle::RowSignals::NONE,
    );
    assert!(o.fy_n[1].abs() < o0.fy_n[1].abs() && o.fy_n[0] == o0.fy_n[0]);
    assert!(f[2] != f0[2]);
    // Steering offset is the same as steering more.
    let f = with(&|w| w.effects.steering_offset = Some(SteeringOffset { steer_offset: 0.01 }));
    let f2 = base.f(&road, &x, &[0.05, 3.0]);
    for i in 0..6 {
        assert!((f[i] - f2[i]).abs() < 1e-12);
    }
}

#[test]
fn vehicle_file_round_trip_and_validation() {
    let v = VehicleParams::builtin_default();
    assert_eq!(v.chassis.mass_kg, 1161.25);
    assert_eq!(v.aero.cxw_kg_per_m, 0.1412);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("v.toml");
    v.save(&p).unwrap();
    let back = VehicleParams::load(&p).unwrap();
    assert_eq!(back, v);

    let text = super::DEFAULT_VEHICLE_TOML.replace("mass_kg = 1161.25", "mass_kg = -3.0");
    let e = VehicleParams::from_toml_str(&text, Path::new("neg.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("chassis.mass_kg") && e.contains("positive"),
        "{e}"
    );

    // A mass in grams (or a typo) is refused by name, not left to overflow the integrators.
    let text = super::DEFAULT_VEHICLE_TOML.replace("mass_kg = 1161.25", "mass_kg = 1161250.0");
    let e = VehicleParams::from_toml_str(&text, Path::new("g.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("g.toml") && e.contains("chassis.mass_kg") && e.contains("at most 100000 kg"),
        "{e}"
    );

    let text = super::DEFAULT_VEHICLE_TOML.replace("izz_kg_m2 = 2106.9543", "");
    let e = VehicleParams::from_toml_str(&text, Path::new("miss.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("izz_kg_m2"), "{e}");

    let text = super::DEFAULT_VEHICLE_TOML.replace("steer_max_rad = 0.35", "steer_max_rad = 20.0");
    let e = VehicleParams::from_toml_str(&text, Path::new("deg.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("degrees"), "{e}");

    let text = super::DEFAULT_VEHICLE_TOML.replace("version = 1", "version = 7");
    let e = VehicleParams::from_toml_str(&text, Path::new("new.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("v7") && e.contains("<= v1"), "{e}");
}

#[test]
fn profile_interpolates_periodically() {
    let p = Profile {
        length_m: 100.0,
        s_m: vec![10.0, 50.0, 90.0],
        value_rad: vec![0.0, 0.04, 0.02],
    };
    assert!((p.eval(30.0) - 0.02).abs() < 1e-15);
    // Between the last knot (90 m) and the first (10 m + 100 m): 0.02 -> 0.0 over 20 m.
    assert!((p.eval(0.0) - 0.01).abs() < 1e-15);
    assert!((p.eval(95.0) - 0.015).abs() < 1e-15);
    assert!((p.eval(-5.0) - 0.015).abs() < 1e-15);
    let d = p.eval_dual(num_dual::Dual64::new(30.0, 1.0));
    assert!((d.eps - 0.001).abs() < 1e-15);
}
