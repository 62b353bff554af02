//! Physics of the plant (known answers: analytic cases, conservation, the nominal model as a
//! second implementation), determinism, and the baseline driver on every track.

use std::path::{Path, PathBuf};

use super::plant::{N_STATE, sx};
use super::tire::FX_UTILISATION_MAX;
use super::*;
use crate::artefact::Header;
use crate::track::Track;
use crate::vehicle::{G_M_S2, Model, VehicleParams};

fn audi() -> VehicleParams {
    VehicleParams::builtin_default()
}

fn fx(spec: &str) -> EffectsConfig {
    EffectsConfig::from_spec(spec, &audi()).unwrap()
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x * x;
        n += 1;
    }
    (s / n as f64).sqrt()
}

/// Straight running at `vx` with the effects' chassis, load transfer settled.
fn straight_state(vx: f64) -> State {
    let mut x = [0.0; N_STATE];
    x[sx::VX] = vx;
    x
}

/// The acceleration demand that holds `vx` on a flat straight (drag and rolling resistance).
fn holding_accel(c: &TwoTrack, vx: f64) -> f64 {
    (c.cxw_kg_per_m() * vx * vx + c.rx_n()) / c.mass_kg()
}

/// Open loop without a track: actuators and chassis exactly as the plant composes them, on a
/// flat road. Settles for 2 s, then issues `cmd` at `t0 = 2 s`; returns `(t, state)` from `t0`.
fn open_loop(
    effects: &EffectsConfig,
    vx: f64,
    cmd: impl Fn(f64) -> Option<Command>,
    seconds: f64,
    seed: u64,
) -> (Vec<(f64, State)>, Actuators) {
    let v = audi();
    let effects = effects.resolved(&v);
    let chassis = TwoTrack::new(&v, &effects);
    let mut act = Actuators::new(&effects, &v, seed);
    let a0 = holding_accel(&chassis, vx);
    act.settle(Command {
        steer_rad: 0.0,
        accel_m_s2: a0,
    });
    let dt = 0.002;
    let road = RoadSample::default();
    let mut x = straight_state(vx);
    let n0 = 1000;
    let n = n0 + (seconds / dt).round() as usize;
    let mut out = Vec::new();
    for k in 0..n {
        let t = k as f64 * dt;
        if k >= n0
            && let Some(c) = cmd(t - n0 as f64 * dt)
        {
            act.issue(t, c);
        }
        act.update(t, dt);
        let inp = Inputs {
            steer_rad: act.road_wheel_rad(),
            accel_m_s2: act.accel_m_s2(),
        };
        if k >= n0 {
            out.push((t - n0 as f64 * dt, x));
        }
        x = chassis.rk4(&x, &inp, &road, dt);
    }
    (out, act)
}

/// Mean delay of a step response: `integral (1 - r(t) / r_end) dt` (for a linear system, the
/// sum of its time constants and delays: lags and delays in series add to it exactly).
fn mean_delay_s(resp: &[(f64, State)], i: usize) -> f64 {
    let end = resp.last().unwrap().1[i];
    let dt = resp[1].0 - resp[0].0;
    resp.iter().map(|(_, x)| (1.0 - x[i] / end) * dt).sum()
}

/// A yaw-rate step response: steer `steer` from `t0`, holding the speed.
fn yaw_step(effects: &EffectsConfig, vx: f64, steer: f64, seed: u64) -> Vec<(f64, State)> {
    let v = audi();
    let c = TwoTrack::new(&v, &effects.resolved(&v));
    let a0 = holding_accel(&c, vx);
    let (r, _) = open_loop(
        effects,
        vx,
        |t| {
            (t == 0.0).then_some(Command {
                steer_rad: steer,
                accel_m_s2: a0,
            })
        },
        6.0,
        seed,
    );
    r
}

/// The state with all four slip angles at `alpha_f` (front) and `alpha_r` (rear), `r = 0`:
/// `vy = -vx tan(alpha_r)`, `delta = alpha_f - alpha_r`. Returns (state, steer).
fn peak_slip_state(v: &VehicleParams, vx: f64) -> (State, f64) {
    let t = &v.tire;
    let peak = |b: f64, c: f64| (std::f64::consts::FRAC_PI_2 / c).tan() / b;
    let (af, ar) = (peak(t.front.b, t.front.c), peak(t.rear.b, t.rear.c));
    let mut x = straight_state(vx);
    x[sx::VY] = -vx * ar.tan();
    (x, af - ar)
}

// ---------------------------------------------------------------------------------------
// The single-track-equivalent plant against the nominal model.

#[test]
fn nominal_configuration_matches_the_nominal_model_over_a_lap() {
    let v = audi();
    let track = Track::builtin_default();
    let effects = EffectsConfig::nominal(&v);
    let cfg = BaselineConfig::default();
    let run = run_baseline(&track, &v, &effects, &cfg, &mut |_, _| {}).unwrap();
    assert_eq!(run.stop, StopReason::Completed);
    let model = Model::new(&v);
    let mut d = [Vec::new(), Vec::new(), Vec::new()];
    let mut p = [Vec::new(), Vec::new(), Vec::new()];
    for t in &run.recording.truth {
        let x = &t.state;
        let x6 = [
            x[sx::VX],
            x[sx::VY],
            x[sx::R],
            t.e_psi_rad,
            t.frenet.e_y,
            t.frenet.s,
        ];
        let f = model.f(&track, &x6, &[t.steer_rad, t.accel_cmd_m_s2]);
        for (k, i) in [sx::VX, sx::VY, sx::R].into_iter().enumerate() {
            d[k].push(t.state_dot[i] - f[k]);
            p[k].push(t.state_dot[i]);
        }
    }
    // Metric: RMS of (plant - model) over the lap divided by the RMS of the plant's own
    // derivative, per state, at every 100 Hz truth sample (same state, same inputs).
    for (k, name) in ["vx", "vy", "yaw_rate"].iter().enumerate() {
        let rel = rms(d[k].iter().copied()) / rms(p[k].iter().copied());
        eprintln!(
            "{name}': rms(plant - model) / rms(plant) = {rel:.2e} over {} samples",
            d[k].len()
        );
        // 2 %: the brief's bound. What remains is the two-track kinematics (left and right
        // wheels see slightly different slip angles), rolling resistance acting along the
        // steered front wheels, and the cos(grade) of the normal load.
        assert!(rel < 0.02, "{name}': {rel}");
    }
}

// ---------------------------------------------------------------------------------------
// Each effect: sign and size against a known answer.

#[test]
fn downforce_raises_the_peak_lateral_force_by_mu_times_the_downforce() {
    let v = audi();
    let vx = 50.0;
    let (x, steer) = peak_slip_state(&v, vx);
    let inp = Inputs {
        steer_rad: steer,
        accel_m_s2: 0.0,
    };
    let road = RoadSample::default();
    let base = TwoTrack::new(&v, &fx("none,-power_limit"));
    let aero_fx = fx("none,-power_limit,aero_downforce");
    let aero = TwoTrack::new(&v, &aero_fx);
    let a = aero_fx.aero_downforce.unwrap();
    let lift = 0.5 * v.aero.rho_kg_m3 * a.cl_a * vx * vx;
    let (d0, f0) = base.rhs(&x, &inp, &road);
    let (d1, f1) = aero.rhs(&x, &inp, &road);
    // At the peak slip each axle makes mu F_z: downforce adds mu * share * lift per axle.
    let front = |f: &Forces| f.fy_n[0] + f.fy_n[1];
    let rear = |f: &Forces| f.fy_n[2] + f.fy_n[3];
    let want_f = v.tire.front.mu * a.aero_balance_front * lift;
    let want_r = v.tire.rear.mu * (1.0 - a.aero_balance_front) * lift;
    // 1e-9 relative: the same products evaluated in another order.
    assert!((front(&f1) - front(&f0) - want_f).abs() < 1e-9 * want_f);
    assert!((rear(&f1) - rear(&f0) - want_r).abs() < 1e-9 * want_r);
    // Peak lateral acceleration (vy' + r vx with r = 0): up by about mu lift / m = 1.5 m/s^2
    // at 50 m/s; the front share is turned by cos(delta) = 0.9999.
    let ay0 = d0[sx::VY];
    let ay1 = d1[sx::VY];
    let gain = v.tire.front.mu * lift / v.chassis.mass_kg;
    eprintln!("peak a_y at {vx} m/s: {ay0:.2} -> {ay1:.2} m/s^2 (mu lift / m = {gain:.2})");
    assert!(ay1 > ay0);
    // 1 %: cos(delta) and the share of rolling resistance on the steered wheels.
    assert!((ay1 - ay0 - gain).abs() < 0.01 * gain);
    // At 10 m/s the gain is 25 times smaller (v^2).
    let (x10, s10) = peak_slip_state(&v, 10.0);
    let i10 = Inputs {
        steer_rad: s10,
        accel_m_s2: 0.0,
    };
    let g10 = aero.rhs(&x10, &i10, &road).0[sx::VY] - base.rhs(&x10, &i10, &road).0[sx::VY];
    assert!((g10 * 25.0 - gain).abs() < 0.01 * gain, "{g10}");
}

#[test]
fn power_limit_caps_acceleration_above_the_corner_speed() {
    let v = audi();
    let effects = fx("none,power_limit");
    let p = effects.power_limit.unwrap().p_max;
    let c = TwoTrack::new(&v, &effects);
    let m = v.chassis.mass_kg;
    let road = RoadSample::default();
    let a_cmd = 6.0;
    let corner = p / (m * a_cmd);
    assert!((corner - 28.7).abs() < 0.1, "{corner}");
    let inp = Inputs {
        steer_rad: 0.0,
        accel_m_s2: a_cmd,
    };
    let resist = |vx: f64| (c.cxw_kg_per_m() * vx * vx + c.rx_n()) / m;
    for vx in [15.0, 28.0] {
        let d = c.rhs(&straight_state(vx), &inp, &road).0[sx::VX];
        // 1e-12: identical formula.
        assert!(
            (d - (a_cmd - resist(vx))).abs() < 1e-12,
            "below the corner speed at {vx}"
        );
    }
    for vx in [30.0, 50.0, 70.0] {
        let d = c.rhs(&straight_state(vx), &inp, &road).0[sx::VX];
        let capped = p / (m * vx) - resist(vx);
        assert!(
            (d - capped).abs() < 1e-12,
            "capped at {vx}: {d} vs {capped}"
        );
        assert!(d < a_cmd - resist(vx));
    }
    // Braking is not limited.
    let brake = Inputs {
        steer_rad: 0.0,
        accel_m_s2: -9.0,
    };
    let d = c.rhs(&straight_state(50.0), &brake, &road).0[sx::VX];
    assert!((d - (-9.0 - resist(50.0))).abs() < 1e-12);
}

#[test]
fn steering_lag_delays_the_yaw_response_by_its_time_constant_plus_delay() {
    let base = fx("none,-power_limit");
    let lagged = fx("none,-power_limit,steering_lag:tau_steer=0.05,delay=0.02");
    let r0 = yaw_step(&base, 30.0, 0.005, 0);
    let r1 = yaw_step(&lagged, 30.0, 0.005, 0);
    let shift = mean_delay_s(&r1, sx::R) - mean_delay_s(&r0, sx::R);
    eprintln!(
        "yaw-rate mean delay: {:.4} s -> {:.4} s (shift {shift:.5} s)",
        mean_delay_s(&r0, sx::R),
        mean_delay_s(&r1, sx::R)
    );
    // For lags and delays in series the mean delays add: tau + delay = 0.07 s. 5e-4 s: the
    // chassis is slightly nonlinear at 1.2 m/s^2 and the lag is sampled at 2 ms.
    assert!((shift - 0.07).abs() < 5e-4, "{shift}");
    // The steady state is the same: 1e-4 relative, because the car slows slowly in the turn
    // (the drive only holds the straight-line speed) and the lagged run is 0.07 s behind.
    let (e0, e1) = (r0.last().unwrap().1[sx::R], r1.last().unwrap().1[sx::R]);
    assert!((e1 / e0 - 1.0).abs() < 1e-4, "{e0} vs {e1}");
}

#[test]
fn control_latency_delays_the_response_by_the_drawn_latency() {
    let base = fx("none,-power_limit");
    let late = fx("none,-power_limit,control_latency");
    let r0 = yaw_step(&base, 30.0, 0.005, 11);
    let r1 = yaw_step(&late, 30.0, 0.005, 11);
    // The latency this seed drew for the one command.
    let v = audi();
    let mut probe = Actuators::new(&late.resolved(&v), &v, 11);
    probe.issue(0.0, Command::default());
    let lat = probe.last_latency_s();
    let l = late.control_latency.unwrap();
    assert!(lat >= l.latency);
    // The command acts from the first 2 ms step at or after the latency: the response is
    // the one without latency, shifted by whole steps (the car was in steady state).
    let steps = ((lat - 1e-9) / 0.002).ceil() as usize;
    let mut worst: f64 = 0.0;
    for k in 0..r0.len() - steps {
        worst = worst.max((r1[k + steps].1[sx::R] - r0[k].1[sx::R]).abs());
    }
    let shift = mean_delay_s(&r1, sx::R) - mean_delay_s(&r0, sx::R);
    eprintln!(
        "drawn latency {lat:.5} s = {steps} steps; mean delay shift {shift:.5} s; worst mismatch {worst:.1e} rad/s"
    );
    // 1e-12 rad/s: the same arithmetic on the same states, round-off of the steady state only.
    assert!(worst < 1e-12, "{worst}");
    assert!(r1[steps - 1].1[sx::R].abs() < 1e-12 && r1[steps + 1].1[sx::R].abs() > 1e-6);
}

#[test]
fn steering_offset_biases_the_yaw_rate_like_a_steering_input() {
    let v = audi();
    let o = fx("none,-power_limit,steering_offset");
    let off = o.steering_offset.unwrap().steer_offset;
    let vx = 30.0;
    // Command zero steer: the car turns with the offset alone.
    let c = TwoTrack::new(&v, &o);
    let a0 = holding_accel(&c, vx);
    let (resp, _) = open_loop(
        &o,
        vx,
        |t| {
            (t == 0.0).then_some(Command {
                steer_rad: 0.0,
                accel_m_s2: a0,
            })
        },
        6.0,
        0,
    );
    let r_end = resp.last().unwrap().1[sx::R];
    // Linear single-track steady state r = vx delta / (L + K_us vx^2).
    let (fzf, fzr) = v.static_axle_loads_n();
    let t = &v.tire;
    let cf = t.front.b * t.front.c * t.front.mu * fzf;
    let cr = t.rear.b * t.rear.c * t.rear.mu * fzr;
    let (m, lf, lr) = (v.chassis.mass_kg, v.chassis.lf_m, v.chassis.lr_m);
    let l = lf + lr;
    let k_us = m / l * (lr / cf - lf / cr);
    let r_lin = vx * off / (l + k_us * vx * vx);
    eprintln!("offset {off} rad: yaw rate {r_end:.5} rad/s, linear bicycle {r_lin:.5}");
    assert!(r_end > 0.0 && off > 0.0);
    // 1 %: slip angles of 2e-3 rad leave the Pacejka curve 1e-4 off its tangent; the two-track
    // slip split and the slight speed change stay below 0.5 %.
    assert!((r_end / r_lin - 1.0).abs() < 0.01, "{r_end} vs {r_lin}");
}

#[test]
fn combined_slip_lowers_lateral_capacity_under_braking_on_the_friction_ellipse() {
    let v = audi();
    let vx = 30.0;
    let (x, steer) = peak_slip_state(&v, vx);
    let road = RoadSample::default();
    let brake = Inputs {
        steer_rad: steer,
        accel_m_s2: -6.0,
    };
    let free = TwoTrack::new(&v, &fx("none,-power_limit,brake_balance"));
    let cs_fx = fx("none,-power_limit,brake_balance,combined_slip");
    let cs = TwoTrack::new(&v, &cs_fx);
    let (_, f0) = free.rhs(&x, &brake, &road);
    let (d1, f1) = cs.rhs(&x, &brake, &road);
    let bf = cs_fx.brake_balance.unwrap().front.unwrap();
    let n = cs_fx.combined_slip.unwrap().ellipse_exponent;
    let m = v.chassis.mass_kg;
    for i in 0..4 {
        let share = if i < 2 { bf } else { 1.0 - bf };
        let fx_i = 0.5 * share * m * -6.0;
        let cap = f1.mu[i] * f1.fz_n[i];
        let factor = (1.0 - (fx_i / cap).abs().powf(n)).powf(1.0 / n);
        // 1e-9 relative: the ellipse factor, computed the same way.
        assert!(
            (f1.fy_n[i] - f0.fy_n[i] * factor).abs() < 1e-9 * f0.fy_n[i].abs(),
            "wheel {i}"
        );
        assert!(f1.fy_n[i].abs() < f0.fy_n[i].abs());
    }
    // Without combined slip braking costs no lateral force at all.
    let coast = Inputs {
        steer_rad: steer,
        accel_m_s2: 0.0,
    };
    let (_, fc) = free.rhs(&x, &coast, &road);
    for i in 0..4 {
        assert!((fc.fy_n[i] - f0.fy_n[i]).abs() < 1e-9 * fc.fy_n[i].abs());
    }
    let sum = |f: &Forces| f.fy_n.iter().sum::<f64>();
    eprintln!(
        "lateral capacity braking at 6 m/s^2: {:.0} N -> {:.0} N with the ellipse (a_y {:.2})",
        sum(&f0),
        sum(&f1),
        d1[sx::VY]
    );
}

#[test]
fn combined_slip_model_matches_the_plant_when_braking_beyond_the_rear_grip() {
    // Rear-only brakes (the plant without `brake_balance`) asking for more than the rear axle's
    // grip: the plant caps each wheel at FX_UTILISATION_MAX of its grip and keeps the lateral
    // force of the capped demand. The model with the same combined slip must give the same
    // accelerations: the demand it cannot deliver neither slows the car nor erases the rear
    // lateral force.
    let mut v = audi();
    v.effects = Default::default();
    v.chassis.brake_balance_front = 0.0;
    v.effects.combined_slip = Some(crate::vehicle::CombinedSlip {
        ellipse_exponent: 2.0,
    });
    let plant = TwoTrack::new(&v, &EffectsConfig::nominal(&v));
    let model = Model::new(&v);
    let vx = 30.0;
    let mut x = straight_state(vx);
    x[sx::VY] = -0.4;
    x[sx::R] = 0.3;
    let (lf, lr, m) = (v.chassis.lf_m, v.chassis.lr_m, v.chassis.mass_kg);
    let rear_grip = v.tire.rear.mu * m * G_M_S2 * lf / (lf + lr);
    for accel in [-2.0, -9.0] {
        let inp = Inputs {
            steer_rad: 0.02,
            accel_m_s2: accel,
        };
        let (d, f) = plant.rhs(&x, &inp, &RoadSample::default());
        let x6 = [x[sx::VX], x[sx::VY], x[sx::R], 0.0, 0.0, 0.0];
        let fm = model.f(
            &crate::vehicle::ConstantRoad::default(),
            &x6,
            &[0.02, accel],
        );
        let saturated = -accel * m > FX_UTILISATION_MAX * rear_grip;
        eprintln!(
            "a = {accel}: saturated {saturated}; plant {:.4} {:.4} {:.4}, model {:.4} {:.4} {:.4}",
            d[sx::VX],
            d[sx::VY],
            d[sx::R],
            fm[0],
            fm[1],
            fm[2]
        );
        if saturated {
            // What the plant delivers: 0.95 of the rear grip, not the demand (`fx_n` includes
            // the rolling resistance, added back here).
            let rear_load = (f.fz_n[2] + f.fz_n[3]) / f.fz_n.iter().sum::<f64>();
            let delivered = -(f.fx_n[2] + f.fx_n[3]) - v.resistance.rx_n * rear_load;
            assert!(
                (delivered - FX_UTILISATION_MAX * rear_grip).abs() < 1e-6 * rear_grip,
                "{delivered} vs {}",
                FX_UTILISATION_MAX * rear_grip
            );
        }
        // 0.5 %: the plant's rolling resistance acts per wheel and its front forces turn with
        // the steering; the rest is the same physics.
        for (k, i) in [sx::VX, sx::VY, sx::R].into_iter().enumerate() {
            let scale = d[i].abs().max(0.5);
            assert!(
                (d[i] - fm[k]).abs() < 5e-3 * scale,
                "a = {accel}, state {k}: plant {} model {}",
                d[i],
                fm[k]
            );
        }
    }
}

/// The effect-free plant (the bank comes with its road sample), the model without a bank and
/// the model with a constant `road_bank` of `phi` (rad).
fn bank_pair(phi: f64) -> (TwoTrack, Model, Model) {
    let mut v = audi();
    v.effects = Default::default();
    let plant = TwoTrack::new(&v, &EffectsConfig::nominal(&v));
    let flat = Model::new(&v);
    v.effects.road_bank = Some(crate::vehicle::RoadProfile {
        profile: crate::vehicle::Profile {
            length_m: 1000.0,
            s_m: vec![0.0, 500.0],
            value_rad: vec![phi; 2],
        },
    });
    let banked = Model::new(&v);
    (plant, flat, banked)
}

#[test]
fn bank_gravity_is_seen_at_the_heading_error_in_model_and_plant() {
    // Straight running (no slip, no yaw rate) on a road banked by 0.05 rad, the car turned
    // 0.2 rad off the centre line: the bank's gravity `g sin phi` lies across the road, so
    // the body sees `g sin phi sin e_psi` along it and `g sin phi cos e_psi` across it, in
    // the plant and in the model's `road_bank`. The change's magnitude does not depend on
    // the heading.
    let (phi, e_psi) = (0.05f64, 0.2f64);
    let (plant, flat, banked) = bank_pair(phi);
    let x = straight_state(30.0);
    let inp = Inputs {
        steer_rad: 0.0,
        accel_m_s2: 0.0,
    };
    let road = |bank_rad| RoadSample {
        bank_rad,
        e_psi_rad: e_psi,
        ..RoadSample::default()
    };
    let (p0, _) = plant.rhs(&x, &inp, &road(0.0));
    let (p1, _) = plant.rhs(&x, &inp, &road(phi));
    let x6 = [x[sx::VX], x[sx::VY], x[sx::R], e_psi, 0.0, 100.0];
    let u = [inp.steer_rad, inp.accel_m_s2];
    let r0 = crate::vehicle::ConstantRoad::default();
    let (m0, m1) = (flat.f(&r0, &x6, &u), banked.f(&r0, &x6, &u));
    let gb = G_M_S2 * phi.sin();
    let want = [gb * e_psi.sin(), gb * e_psi.cos()];
    let plant_d = [p1[sx::VX] - p0[sx::VX], p1[sx::VY] - p0[sx::VY]];
    let model_d = [m1[0] - m0[0], m1[1] - m0[1]];
    for j in 0..2 {
        assert!(
            (plant_d[j] - want[j]).abs() < 1e-3 * gb,
            "plant {j}: {} vs {}",
            plant_d[j],
            want[j]
        );
        assert!(
            (model_d[j] - want[j]).abs() < 1e-3 * gb,
            "model {j}: {} vs {}",
            model_d[j],
            want[j]
        );
    }
    assert!((model_d[0].hypot(model_d[1]) - gb).abs() < 1e-3 * gb);
}

/// A left-hand corner at `vx r` = 9 m/s^2 with the car sliding (`vy` = -0.3 m/s), steer
/// 0.03 rad, no drive: the tyres deliver less than `vx r`.
fn drifting_corner() -> (State, Inputs) {
    let mut x = straight_state(30.0);
    x[sx::VY] = -0.3;
    x[sx::R] = 0.3;
    let inp = Inputs {
        steer_rad: 0.03,
        accel_m_s2: 0.0,
    };
    (x, inp)
}

#[test]
fn bank_model_matches_the_plant_in_a_banked_corner() {
    // A corner at 9 m/s^2 on a road banked into it by 0.05 rad: the plant's lateral gravity
    // `g sin phi` and its load `m (g cos phi + vx r tan phi)`. The model's `road_bank` must
    // change vy' and r' as the plant does; lateral gravity alone gives about half the change.
    let phi = 0.05;
    let (plant, flat, banked) = bank_pair(phi);
    let (x, inp) = drifting_corner();
    let road = |bank_rad| RoadSample {
        bank_rad,
        ..RoadSample::default()
    };
    let (p0, _) = plant.rhs(&x, &inp, &road(0.0));
    let (p1, _) = plant.rhs(&x, &inp, &road(phi));
    let x6 = [x[sx::VX], x[sx::VY], x[sx::R], 0.0, 0.0, 100.0];
    let u = [inp.steer_rad, inp.accel_m_s2];
    let r0 = crate::vehicle::ConstantRoad::default();
    let (m0, m1) = (flat.f(&r0, &x6, &u), banked.f(&r0, &x6, &u));
    let plant_dvy = p1[sx::VY] - p0[sx::VY];
    let model_dvy = m1[1] - m0[1];
    eprintln!(
        "bank {phi}: plant dvy' {plant_dvy:.4} dr' {:.4}, model {model_dvy:.4} {:.4}, g sin phi {:.4}",
        p1[sx::R] - p0[sx::R],
        m1[2] - m0[2],
        G_M_S2 * phi.sin()
    );
    // The load term is a large share of the change: lateral gravity alone is far off.
    assert!((plant_dvy - G_M_S2 * phi.sin()).abs() > 0.3 * plant_dvy.abs());
    // 2 %: the plant's front forces turn with the steering and it splits loads per wheel.
    assert!(
        (model_dvy - plant_dvy).abs() < 0.02 * plant_dvy.abs(),
        "vy': model {model_dvy} plant {plant_dvy}"
    );
    let (pr, mr) = (p1[sx::R] - p0[sx::R], m1[2] - m0[2]);
    assert!(
        (mr - pr).abs() < 0.02 * pr.abs().max(0.05),
        "r': model {mr} plant {pr}"
    );
}

#[test]
fn two_track_slip_gives_inner_and_outer_wheels_their_own_slip_angles() {
    let v = audi();
    let on = TwoTrack::new(&v, &fx("none,two_track_slip"));
    let off = TwoTrack::new(&v, &fx("none"));
    // A hairpin: 13 m/s, turning left at 0.9 rad/s.
    let mut x = straight_state(13.0);
    x[sx::VY] = 0.6;
    x[sx::R] = 0.9;
    let steer = 0.19;
    let a_on = on.steady_slip_rad(&x, steer);
    let a_off = off.steady_slip_rad(&x, steer);
    let (lf, lr, h) = (
        v.chassis.lf_m,
        v.chassis.lr_m,
        0.5 * v.chassis.track_width_m,
    );
    let w_f = 0.6 + lf * 0.9;
    let w_r = 0.6 - lr * 0.9;
    let want = [
        steer - (w_f / (13.0 - 0.9 * h)).atan(),
        steer - (w_f / (13.0 + 0.9 * h)).atan(),
        -(w_r / (13.0 - 0.9 * h)).atan(),
        -(w_r / (13.0 + 0.9 * h)).atan(),
    ];
    for i in 0..4 {
        // 1e-15: the same expression.
        assert!((a_on[i] - want[i]).abs() < 1e-15, "wheel {i}");
    }
    // The inner (left) front wheel has the smaller slip angle here, by 0.013 rad.
    eprintln!(
        "front slip inner {:.4} outer {:.4} rad; axle centre {:.4}",
        a_on[0], a_on[1], a_off[0]
    );
    assert!(a_on[1] - a_on[0] > 0.01);
    assert_eq!(a_off[0], a_off[1]);
    assert!((a_off[0] - (steer - (w_f / 13.0).atan())).abs() < 1e-15);
}

/// Arc length on the built-in track where `f` is largest.
fn argmax_s(track: &Track, f: impl Fn(f64) -> f64) -> f64 {
    let n = track.length_m() as usize;
    (0..n)
        .map(|i| i as f64)
        .max_by(|a, b| f(*a).total_cmp(&f(*b)))
        .unwrap()
}

/// A plant placed at `s` on the centre line heading along the track, going straight at `vx`
/// (no yaw, no steer), and its truth for the first step.
fn truth_at(track: &Track, effects: &EffectsConfig, s: f64, vx: f64, accel: f64) -> Truth {
    let v = audi();
    let mut p = Plant::new(track, &v, effects, &PlantConfig::default()).unwrap();
    let cmd = Command {
        steer_rad: 0.0,
        accel_m_s2: accel,
    };
    p.place(s, 0.0, vx, cmd);
    let mut x = *p.state();
    x[sx::R] = 0.0;
    x[sx::ALPHA..sx::ALPHA + 4].fill(0.0);
    p.set_state(x);
    p.step(true).unwrap()
}

#[test]
fn grade_slows_the_car_uphill_by_g_sin_theta() {
    let track = Track::builtin_default();
    assert!(track.has_elevation());
    let s_up = argmax_s(&track, |s| track.grade_rad(s));
    let theta = track.grade_rad(s_up);
    assert!(theta > 0.03, "{theta}");
    let on = truth_at(&track, &fx("none,-power_limit"), s_up, 30.0, 1.0);
    let off = truth_at(
        &track,
        &fx("none,-power_limit,-road_grade"),
        s_up,
        30.0,
        1.0,
    );
    let dv = on.state_dot[sx::VX] - off.state_dot[sx::VX];
    let want = -G_M_S2 * track.grade_rad(on.frenet.s).sin() * on.e_psi_rad.cos();
    eprintln!("grade {theta:.4} rad at s = {s_up} m: vx' changes by {dv:.4} m/s^2");
    // 1e-9: the same expression; the car is on the centre line heading along it.
    assert!((dv - want).abs() < 1e-9, "{dv} vs {want}");
    assert!(on.e_psi_rad.abs() < 1e-6);
    // Downhill the sign turns.
    let s_down = argmax_s(&track, |s| -track.grade_rad(s));
    let on = truth_at(&track, &fx("none,-power_limit"), s_down, 30.0, 1.0);
    let off = truth_at(
        &track,
        &fx("none,-power_limit,-road_grade"),
        s_down,
        30.0,
        1.0,
    );
    assert!(on.state_dot[sx::VX] > off.state_dot[sx::VX]);
}

#[test]
fn bank_pushes_the_car_down_the_slope_and_loads_it_in_the_corner() {
    let track = Track::builtin_default();
    assert!(track.has_bank());
    // The built-in banks its right-hand corners: the right edge lower, bank < 0.
    let s_b = argmax_s(&track, |s| -track.bank_rad(s));
    let phi = track.bank_rad(s_b);
    assert!(phi < -0.05, "{phi}");
    let with = fx("none,-power_limit,-road_grade,road_bank");
    let without = fx("none,-power_limit,-road_grade");
    let on = truth_at(&track, &with, s_b, 30.0, 0.0);
    let off = truth_at(&track, &without, s_b, 30.0, 0.0);
    let phi_here = track.bank_rad(on.frenet.s);
    // No slip, no tyre force: the lateral gravity component alone, towards the low (right)
    // side: vy' = g sin(phi).
    let dvy = on.state_dot[sx::VY] - off.state_dot[sx::VY];
    eprintln!("bank {phi_here:.4} rad: vy' changes by {dvy:.4} m/s^2");
    assert!(dvy < 0.0);
    // 1e-9: same expression (cos(e_psi) = 1 to 1e-12 here).
    assert!((dvy - G_M_S2 * phi_here.sin()).abs() < 1e-9, "{dvy}");
    // The normal load falls to m g cos(phi) going straight, and rises by m vx r tan(phi) when
    // the car turns into the bank (to the right: r < 0).
    let v = audi();
    let c = TwoTrack::new(&v, &with);
    let road = RoadSample {
        grade_rad: 0.0,
        bank_rad: phi_here,
        e_psi_rad: 0.0,
    };
    let mut x = straight_state(30.0);
    let fz = |x: &State| {
        c.rhs(x, &Inputs::default(), &road)
            .1
            .fz_n
            .iter()
            .sum::<f64>()
    };
    let m = v.chassis.mass_kg;
    assert!((fz(&x) - m * G_M_S2 * phi_here.cos()).abs() < 1e-9 * m * G_M_S2);
    x[sx::R] = -0.3;
    let want = m * (G_M_S2 * phi_here.cos() + 30.0 * -0.3 * phi_here.tan());
    assert!((fz(&x) - want).abs() < 1e-9 * m * G_M_S2);
    assert!(fz(&x) > m * G_M_S2 * phi_here.cos());
}

#[test]
fn load_sensitivity_lowers_the_axle_peak_force_by_2_mu_k_dfz2_over_fz0() {
    let v = audi();
    let effects = fx("none,-power_limit,tire_load_sensitivity");
    let k = effects.tire_load_sensitivity.unwrap().k_load;
    let c = TwoTrack::new(&v, &effects);
    let c0 = TwoTrack::new(&v, &fx("none,-power_limit"));
    let (mut x, steer) = peak_slip_state(&v, 30.0);
    let (dff, dfr) = (1500.0, 1000.0);
    x[sx::DFZ_YF] = dff;
    x[sx::DFZ_YR] = dfr;
    let inp = Inputs {
        steer_rad: steer,
        accel_m_s2: 0.0,
    };
    let road = RoadSample::default();
    let (_, f) = c.rhs(&x, &inp, &road);
    let (fzf, fzr) = v.static_axle_loads_n();
    let (f0f, f0r) = (0.5 * fzf, 0.5 * fzr);
    // Two wheels at F0 +- dF: mu0 [(F0+dF)(1 - k dF/F0) + (F0-dF)(1 + k dF/F0)]
    //                      = mu0 (2 F0 - 2 k dF^2 / F0).
    let want_f = v.tire.front.mu * (2.0 * f0f - 2.0 * k * dff * dff / f0f);
    let want_r = v.tire.rear.mu * (2.0 * f0r - 2.0 * k * dfr * dfr / f0r);
    let got_f = f.fy_n[0] + f.fy_n[1];
    let got_r = f.fy_n[2] + f.fy_n[3];
    // 1e-9 relative: the closed form of the same sum.
    assert!(
        (got_f - want_f).abs() < 1e-9 * want_f,
        "{got_f} vs {want_f}"
    );
    assert!(
        (got_r - want_r).abs() < 1e-9 * want_r,
        "{got_r} vs {want_r}"
    );
    // Without sensitivity the transfer changes nothing at the peak (linear in load).
    let (_, g) = c0.rhs(&x, &inp, &road);
    assert!((g.fy_n[0] + g.fy_n[1] - v.tire.front.mu * fzf).abs() < 1e-9 * fzf);
    assert!(got_f < g.fy_n[0] + g.fy_n[1]);

    // The roll transfer state settles at share * h * sum F_y / t through the suspension lag.
    let lt = effects.tire_load_sensitivity.unwrap();
    let mut x = straight_state(30.0);
    let inp = Inputs {
        steer_rad: 0.02,
        accel_m_s2: holding_accel(&c, 30.0),
    };
    for _ in 0..3000 {
        x = c.rk4(&x, &inp, &road, 0.002);
    }
    let (_, f) = c.rhs(&x, &inp, &road);
    let total = v.chassis.h_cg_m * f.sum_f_n[1] / lt.track_width.unwrap_or(v.chassis.track_width_m);
    // 6 s = 75 suspension lags: settled; 1e-3 relative allows the residual slow drift of the
    // speed (the drive holds it only on a straight).
    assert!((x[sx::DFZ_YF] - lt.roll_share_front * total).abs() < 1e-3 * total.abs());
    assert!(x[sx::DFZ_YF] > 0.0, "left turn loads the right wheels");
}

#[test]
fn longitudinal_load_transfer_settles_at_h_sum_fx_over_l_with_the_suspension_lag() {
    let v = audi();
    let effects = fx("none,-power_limit,load_transfer_longitudinal");
    let lt = effects.load_transfer_longitudinal.unwrap();
    let c = TwoTrack::new(&v, &effects.resolved(&v));
    let road = RoadSample::default();
    let inp = Inputs {
        steer_rad: 0.0,
        accel_m_s2: -5.0,
    };
    let mut x = straight_state(40.0);
    let dt = 0.002;
    let tau = lt.tau_susp;
    let n = (tau / dt).round() as usize;
    for _ in 0..n {
        x = c.rk4(&x, &inp, &road, dt);
    }
    // Braking: the tyre forces sum to m a_x - R_x, constant, so the transfer is an exact
    // first-order response: 1 - 1/e of h (m a_x - R_x) / L after one time constant.
    let m = v.chassis.mass_kg;
    let ss = v.chassis.h_cg_m * (m * -5.0 - c.rx_n()) / v.wheelbase_m();
    let want = ss * (1.0 - (-1.0f64).exp());
    // 1e-6 relative: RK4 at dt/tau = 0.025 is accurate to (dt/tau)^4 / 120 per step.
    assert!(
        (x[sx::DFZ_X] - want).abs() < 1e-6 * ss.abs(),
        "{} vs {want}",
        x[sx::DFZ_X]
    );
    assert!(x[sx::DFZ_X] < 0.0, "braking moves load forward");
    let (_, f) = c.rhs(&x, &inp, &road);
    assert!(f.fz_n[0] > f.fz_n[2]);
}

#[test]
fn relaxation_builds_slip_over_sigma_over_vx() {
    let base = fx("none,-power_limit");
    let relax = fx("none,-power_limit,tire_relaxation");
    let sigma = relax.tire_relaxation.unwrap().sigma;
    let vx = 30.0;
    let steer = 0.005;
    let r1 = yaw_step(&relax, vx, steer, 0);
    let r0 = yaw_step(&base, vx, steer, 0);
    // One time constant after the step the front slip has built up to 1 - 1/e of its target.
    let tau = sigma / vx;
    let k = (tau / 0.002).round() as usize;
    let (t, x) = &r1[k];
    let ratio = x[sx::ALPHA] / steer;
    let want = 1.0 - (-t / tau).exp();
    eprintln!(
        "front slip at t = {t:.3} s (sigma/vx = {tau:.4} s): {ratio:.4} of the steer step, first-order lag {want:.4}"
    );
    // 3 %: within 14 ms the car's own yaw and sideslip response (front force ~250 N on
    // average, r' ~ 0.12 rad/s^2) moves the steady slip angle by about 1.5 %.
    assert!((ratio - want).abs() < 0.03, "{ratio} vs {want}");
    // Exactly: the slip angle is a first-order lag with time constant sigma/u of its steady
    // value. Check the ODE by central differences over the first 50 ms.
    let v = audi();
    let c = TwoTrack::new(&v, &relax);
    for k in 1..25 {
        let x = &r1[k].1;
        let ss = c.steady_slip_rad(x, steer)[0];
        let dadt = (r1[k + 1].1[sx::ALPHA] - r1[k - 1].1[sx::ALPHA]) / 0.004;
        let u = x[sx::VX] * steer.cos() + (x[sx::VY] + v.chassis.lf_m * x[sx::R]) * steer.sin();
        let want = (ss - x[sx::ALPHA]) * u / sigma;
        // 1 % of the initial slope steer/tau: central differences err by
        // (dt/tau)^2 / 6 * alpha / tau, 0.4 % of it.
        assert!(
            (dadt - want).abs() < 0.01 * steer / tau,
            "k {k}: {dadt} vs {want}"
        );
    }
    // The yaw rate builds up later: just after the step the front force rises as
    // 1 - exp(-t/tau) instead of at once, so r(t) shrinks by (t - tau (1 - e^(-t/tau))) / t,
    // e^-1 = 0.37 at t = tau.
    let ratio_r = r1[k].1[sx::R] / r0[k].1[sx::R];
    let want_r = (t - tau * (1.0 - (-t / tau).exp())) / t;
    eprintln!(
        "yaw rate at t = {t:.3} s: {ratio_r:.3} of the unrelaxed one (front-lag estimate {want_r:.3})"
    );
    // 0.05: the rear axle's own lag and the car's motion within 14 ms are ignored by the
    // estimate (a tenth of it).
    assert!((ratio_r - want_r).abs() < 0.05, "{ratio_r} vs {want_r}");
    // In the mean the lags of both axles nearly cancel in the yaw response.
    let shift = mean_delay_s(&r1, sx::R) - mean_delay_s(&r0, sx::R);
    eprintln!("yaw-rate mean delay shift: {shift:.4} s");
    assert!(shift > 0.0, "{shift}");
}

#[test]
fn coast_down_loses_exactly_the_drag_and_rolling_resistance_work() {
    let v = audi();
    // The real car's chassis (downforce and load transfers do no longitudinal work here).
    let effects = EffectsConfig::real_car().resolved(&v);
    let c = TwoTrack::new(&v, &effects);
    let road = RoadSample::default();
    let inp = Inputs::default();
    let dt = 0.002;
    let mut x = straight_state(60.0);
    let m = v.chassis.mass_kg;
    let power = |x: &State| (c.cxw_kg_per_m() * x[sx::VX].powi(2) + c.rx_n()) * x[sx::VX];
    let ke = |x: &State| 0.5 * m * x[sx::VX].powi(2);
    let e0 = ke(&x);
    let mut work = 0.0;
    for _ in 0..15_000 {
        let x1 = c.rk4(&x, &inp, &road, dt);
        work += 0.5 * (power(&x) + power(&x1)) * dt;
        x = x1;
    }
    let loss = e0 - ke(&x);
    eprintln!("30 s coast-down from 60 m/s: KE loss {loss:.1} J, drag + rolling work {work:.1} J");
    // 1e-6 relative: trapezoidal quadrature of the dissipated power at 2 ms, error
    // ~ dt^2 / 12 * |P''| / P ~ 1e-7.
    assert!((loss - work).abs() < 1e-6 * loss, "{loss} vs {work}");
    // Closed form: m v' = -(c v^2 + R) gives v(t) = sqrt(R/c) tan(atan(v0 sqrt(c/R)) - sqrt(c R) t / m).
    let (cc, rr) = (c.cxw_kg_per_m(), c.rx_n());
    let v30 =
        (rr / cc).sqrt() * ((60.0 * (cc / rr).sqrt()).atan() - (cc * rr).sqrt() * 30.0 / m).tan();
    // 1e-9 relative: RK4 global error at dt = 2 ms on a 30 s smooth decay.
    assert!(
        (x[sx::VX] - v30).abs() < 1e-9 * v30,
        "{} vs {v30}",
        x[sx::VX]
    );
    assert!(x[sx::VY].abs() < 1e-12 && x[sx::R].abs() < 1e-12);
}

#[test]
fn mirrored_inputs_on_a_flat_road_give_mirrored_motion() {
    // Everything that is left-right symmetric: the real car without the steering offset.
    let effects = fx("default,-steering_offset");
    let steer = |t: f64| 0.04 * (2.0 * t).sin() + if t > 3.0 { 0.03 } else { 0.0 };
    let accel = |t: f64| if (t as i64) % 2 == 0 { 3.0 } else { -7.0 };
    let cmds = |sign: f64| {
        move |t: f64| {
            let k = (t / 0.05).round();
            ((t - k * 0.05).abs() < 1e-9).then(|| Command {
                steer_rad: sign * steer(t),
                accel_m_s2: accel(t),
            })
        }
    };
    let (a, _) = open_loop(&effects, 35.0, cmds(1.0), 8.0, 5);
    let (b, _) = open_loop(&effects, 35.0, cmds(-1.0), 8.0, 5);
    let mirror = |x: &State| {
        let mut y = *x;
        for i in [sx::Y, sx::PSI, sx::VY, sx::R, sx::DFZ_YF, sx::DFZ_YR] {
            y[i] = -x[i];
        }
        // Left and right wheels swap and their slip angles change sign.
        for (i, j) in [(0, 1), (2, 3)] {
            y[sx::ALPHA + i] = -x[sx::ALPHA + j];
            y[sx::ALPHA + j] = -x[sx::ALPHA + i];
        }
        y
    };
    let mut worst: f64 = 0.0;
    for ((_, xa), (_, xb)) in a.iter().zip(&b) {
        let ma = mirror(xa);
        for i in 0..N_STATE {
            let scale = 1.0 + xa[i].abs();
            worst = worst.max((ma[i] - xb[i]).abs() / scale);
        }
    }
    eprintln!("largest mirror mismatch over 8 s: {worst:.1e} (relative)");
    // 1e-9: the mirrored run sums the same forces in another order (round-off only).
    assert!(worst < 1e-9, "{worst}");
    assert!(a.last().unwrap().1[sx::Y].abs() > 10.0, "the car did turn");
}

// ---------------------------------------------------------------------------------------
// Sensors, determinism.

/// Drives with a fixed schedule, ignoring the measurements.
struct Scripted;

impl Controller for Scripted {
    fn control(&mut self, t_s: f64, _m: &Measurement) -> Command {
        Command {
            steer_rad: 0.01 * (0.5 * t_s).sin(),
            accel_m_s2: 0.5,
        }
    }
}

fn scripted_run(effects: &EffectsConfig, seed: u64) -> SimRun {
    let v = audi();
    let track = Track::builtin_default();
    let cfg = PlantConfig {
        seed,
        ..PlantConfig::default()
    };
    let mut p = Plant::new(&track, &v, effects, &cfg).unwrap();
    p.place(0.0, 0.0, 25.0, Command::default());
    let run_cfg = RunConfig {
        max_time_s: Some(10.0),
        off_track_margin_m: Some(1e3),
        ..RunConfig::default()
    };
    run(&mut p, &mut Scripted, &run_cfg, &mut |_, _| {}).unwrap()
}

#[test]
fn recorded_state_carries_the_configured_noise_around_the_truth() {
    let effects = fx("none,sensor_noise");
    let n = effects.sensor_noise.unwrap();
    let r = scripted_run(&effects, 3);
    let rec = &r.recording;
    assert_eq!(rec.state.len(), rec.truth.len());
    let diffs: [(f64, Vec<f64>); 4] = [
        (
            n.pos,
            rec.state
                .iter()
                .zip(&rec.truth)
                .map(|(m, t)| m.x_m - t.state[sx::X])
                .collect(),
        ),
        (
            n.vel,
            rec.state
                .iter()
                .zip(&rec.truth)
                .map(|(m, t)| m.vy_m_s - t.state[sx::VY])
                .collect(),
        ),
        (
            n.yaw_rate,
            rec.state
                .iter()
                .zip(&rec.truth)
                .map(|(m, t)| m.yaw_rate_rad_s - t.state[sx::R])
                .collect(),
        ),
        (
            n.psi,
            rec.state
                .iter()
                .zip(&rec.truth)
                .map(|(m, t)| wrap_angle(m.psi_rad - t.state[sx::PSI]))
                .collect(),
        ),
    ];
    for (sd, d) in &diffs {
        let got = rms(d.iter().copied());
        // 1000 samples: the sample standard deviation has a 2.2 % standard error; 10 % is 4.5
        // of them.
        assert!((got / sd - 1.0).abs() < 0.1, "{got} vs {sd}");
    }
}

fn fixed_header() -> Header {
    let mut h = Header::new(io::LOG_SCHEMA, io::LOG_VERSION);
    h.created_utc = "2024-01-01T00:00:00Z".into();
    h
}

#[test]
fn same_seed_gives_a_byte_identical_log_and_seeds_differ_only_through_noise_and_latency() {
    let v = audi();
    let track = Track::builtin_default();
    let mut cfg = BaselineConfig::default();
    cfg.run.max_time_s = Some(20.0);
    let go = |effects: &EffectsConfig, seed: u64| {
        let mut c = cfg.clone();
        c.plant.seed = seed;
        run_baseline(&track, &v, effects, &c, &mut |_, _| {}).unwrap()
    };
    let real = EffectsConfig::real_car();
    let a = go(&real, 7);
    let b = go(&real, 7);
    assert_eq!(a.recording, b.recording);
    let dir = tempfile::tempdir().unwrap();
    let (pa, pb) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    io::write_recording(&pa, &a.recording, &fixed_header()).unwrap();
    io::write_recording(&pb, &b.recording, &fixed_header()).unwrap();
    let (ba, bb) = (std::fs::read(&pa).unwrap(), std::fs::read(&pb).unwrap());
    assert!(ba.len() > 100_000);
    assert_eq!(ba, bb, "same seed, different bytes");

    // Another seed changes the run through the noise and the latency...
    let c = go(&real, 8);
    assert_ne!(a.recording.truth, c.recording.truth);
    // ...and through nothing else: without them the seed has no effect.
    let quiet = fx("default,-sensor_noise,-control_latency");
    assert_eq!(go(&quiet, 1).recording, go(&quiet, 2).recording);
    // Noise alone, with a controller that ignores the measurements: the true motion is the
    // same, only the measured signals differ.
    let noisy = fx("none,sensor_noise");
    let (n1, n2) = (scripted_run(&noisy, 1), scripted_run(&noisy, 2));
    assert_eq!(n1.recording.truth, n2.recording.truth);
    assert_eq!(n1.recording.control, n2.recording.control);
    assert_ne!(n1.recording.state, n2.recording.state);
    // Latency alone changes the motion even with a fixed command schedule.
    let late = fx("none,control_latency");
    assert_ne!(
        scripted_run(&late, 1).recording.truth,
        scripted_run(&late, 2).recording.truth
    );
}

#[test]
fn the_log_reads_back_through_the_ingest_reader() {
    let r = scripted_run(&fx("default"), 4);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("run.mcap");
    io::write_recording(&p, &r.recording, &fixed_header()).unwrap();
    let back = crate::log::read_log(&p, &Default::default()).unwrap();
    assert_eq!(back.log.state.len(), r.recording.state.len());
    assert_eq!(back.log.control.len(), r.recording.control.len());
    let (s0, m0) = (&back.log.state[17], &r.recording.state[17]);
    // Shortest round-trip decimals: exact.
    assert_eq!(
        (s0.t, s0.x, s0.vy, s0.ay),
        (m0.t_s, m0.x_m, m0.vy_m_s, Some(m0.ay_m_s2))
    );
    let c0 = &back.log.control[9];
    assert_eq!(c0.steer, r.recording.control[9].steer_rad);
    assert!(back.pitwall_header.unwrap().contains("pitwall.log"));
    // CSV too (one time base, no truth channel).
    let pc = dir.path().join("run.csv");
    io::write_recording(&pc, &r.recording, &fixed_header()).unwrap();
    let csv = crate::log::read_log(&pc, &Default::default()).unwrap();
    assert_eq!(csv.log.state.len(), r.recording.state.len());
}

#[test]
fn leaving_the_track_ends_the_run_with_a_partial_recording() {
    let v = audi();
    let track = Track::builtin_default();
    let mut p = Plant::new(&track, &v, &fx("none"), &PlantConfig::default()).unwrap();
    p.place(0.0, 0.0, 30.0, Command::default());
    struct HardLeft;
    impl Controller for HardLeft {
        fn control(&mut self, _t: f64, _m: &Measurement) -> Command {
            Command {
                steer_rad: 0.02,
                accel_m_s2: 0.0,
            }
        }
    }
    let r = run(&mut p, &mut HardLeft, &RunConfig::default(), &mut |_, _| {}).unwrap();
    assert!(
        matches!(r.stop, StopReason::OffTrack { .. }),
        "{:?}",
        r.stop
    );
    assert!(r.stop.message().contains("left the track"));
    assert!(!r.recording.state.is_empty() && r.lap_times_s.is_empty());
    assert!(r.min_edge_margin_m < -v.chassis.track_width_m / 2.0);
    // A controller returning NaN stops the run instead of poisoning the state.
    struct Broken;
    impl Controller for Broken {
        fn control(&mut self, _t: f64, _m: &Measurement) -> Command {
            Command {
                steer_rad: f64::NAN,
                accel_m_s2: 0.0,
            }
        }
    }
    p.place(0.0, 0.0, 30.0, Command::default());
    let r = run(&mut p, &mut Broken, &RunConfig::default(), &mut |_, _| {}).unwrap();
    assert!(matches!(r.stop, StopReason::Diverged { .. }));
}

#[test]
fn bad_settings_are_refused_with_the_field_named() {
    let v = audi();
    let track = Track::builtin_default();
    let e = Plant::new(
        &track,
        &v,
        &fx("none"),
        &PlantConfig {
            rate_hz: 200.0,
            seed: 0,
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("--plant-rate-hz"), "{e}");
    let e = Plant::new(
        &track,
        &v,
        &fx("none,tire_relaxation:sigma=0.05"),
        &PlantConfig::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("tire_relaxation.sigma"), "{e}");
    let mut p = Plant::new(&track, &v, &fx("none"), &PlantConfig::default()).unwrap();
    let bad = RunConfig {
        control_rate_hz: 30.0,
        ..RunConfig::default()
    };
    let e = run(&mut p, &mut Scripted, &bad, &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("--control-rate-hz"), "{e}");
    let e = BaselineDriver::new(
        &track,
        &v,
        &DriverConfig {
            aggressiveness: 1.5,
            ..DriverConfig::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("--driver-aggressiveness"), "{e}");
}

// ---------------------------------------------------------------------------------------
// The baseline driver.

/// The shared tracks (`../shared/tracks` beside the repository, or beside its worktree
/// parent). Fails loudly when they are missing.
fn shared_tracks() -> Vec<PathBuf> {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = here
        .ancestors()
        .map(|p| p.join("shared/tracks"))
        .find(|d| d.is_dir())
        .expect("../shared/tracks not found beside the repository");
    let mut v: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "csv"))
        .collect();
    v.sort();
    assert!(v.len() >= 10, "{}: {} tracks", dir.display(), v.len());
    v
}

#[test]
fn speed_profile_respects_the_grip_limit_and_is_periodic() {
    let v = audi();
    let track = Track::builtin_default();
    let cfg = DriverConfig::default();
    let p = SpeedProfile::friction_limited(&track, &v, &cfg);
    let ay_max = cfg.aggressiveness * 1.5 * G_M_S2;
    let mut knots = 0;
    for (s, vs, a) in p.knots() {
        knots += 1;
        // 1e-12 relative: the limit is imposed at every knot; round-off only.
        assert!(
            vs * vs * track.curvature(s).abs() <= ay_max * (1.0 + 1e-12),
            "s = {s}: v {vs} kappa {}",
            track.curvature(s)
        );
        assert!(a <= cfg.aggressiveness * v.limits.ax_max_m_s2 + 1e-9);
        // Braking also has drag and rolling resistance on its side (1 % for the profile's
        // central differences across neighbouring speeds).
        let resist = (v.cxw_kg_per_m() * vs * vs + v.rx_n()) / v.chassis.mass_kg;
        assert!(a >= cfg.aggressiveness * v.limits.ax_min_m_s2 - 1.01 * resist - 1e-6);
    }
    assert!(knots as f64 >= track.length_m() - 1.0);
    assert!((p.speed(0.0) - p.speed(track.length_m())).abs() < 1e-9);
    // The slowest point is the tightest hairpin: R = 15 m -> sqrt(0.8 * 1.5 * 9.81 * 15).
    let (lo, hi) = p.speed_range();
    assert!(lo > 12.0 && lo < 14.0, "{lo}");
    assert!(hi > 60.0, "{hi}");
}

#[test]
fn baseline_driver_laps_every_track_at_80_percent_of_the_grip_limit() {
    let v = audi();
    let effects = EffectsConfig::real_car();
    let mut cfg = BaselineConfig::default();
    cfg.run.record_truth = false;
    assert_eq!(cfg.driver.aggressiveness, 0.8);
    let mut tracks = vec![(
        "pitwall-ring (built in)".to_string(),
        Track::builtin_default(),
    )];
    for p in shared_tracks() {
        let t = Track::from_csv(&p).unwrap();
        tracks.push((p.file_stem().unwrap().to_string_lossy().into_owned(), t));
    }
    let wall = std::time::Instant::now();
    for (name, track) in &tracks {
        let r = run_baseline(track, &v, &effects, &cfg, &mut |_, _| {}).unwrap();
        eprintln!(
            "{name:38} {:?}  lap {:8.3} s  max |e_y| {:.2} m  min edge margin {:.2} m",
            r.stop,
            r.lap_times_s.first().copied().unwrap_or(f64::NAN),
            r.max_abs_e_y_m,
            r.min_edge_margin_m
        );
        assert_eq!(
            r.stop,
            StopReason::Completed,
            "{name}: {}",
            r.stop.message()
        );
        assert_eq!(r.lap_times_s.len(), 1);
        // Not only not off: the CoG stays inside the track edges all lap.
        assert!(r.min_edge_margin_m > 0.0, "{name}: {}", r.min_edge_margin_m);
    }
    eprintln!(
        "{} laps in {:.1} s wall time",
        tracks.len(),
        wall.elapsed().as_secs_f64()
    );
}

#[test]
fn load_sensitivity_model_matches_the_plant_in_a_drifting_corner() {
    // A corner at vx r = 9 m/s^2 with the car sliding (vy = -0.3 m/s), so the tyres deliver
    // only about 6.4 m/s^2: the plant's roll transfer follows the tyres' force, and its uneven
    // wheel loads turn the rolling resistance and the steered front forces into yaw moments.
    // The model's `tire_load_sensitivity` must change vy' and r' as the plant does. The
    // plant's roll share is set to the static load share the model assumes, and its roll
    // states to their settled values (a fixed point of share * h * sum F_y / t).
    let mut v = audi();
    v.effects = Default::default();
    let share = v.chassis.lr_m / v.wheelbase_m();
    let spec = format!("none,-power_limit,tire_load_sensitivity:roll_share_front={share}");
    let effects = fx(&spec);
    let lt = effects.tire_load_sensitivity.unwrap();
    let plant0 = TwoTrack::new(&v, &fx("none,-power_limit"));
    let plant1 = TwoTrack::new(&v, &effects);
    let flat = Model::new(&v);
    let tw = v.chassis.track_width_m;
    v.effects.tire_load_sensitivity = Some(crate::vehicle::TireLoadSensitivity {
        k_load: lt.k_load,
        track_width: tw,
    });
    let model1 = Model::new(&v);
    let (mut x, inp) = drifting_corner();
    let road = RoadSample::default();
    for _ in 0..50 {
        let (_, f) = plant1.rhs(&x, &inp, &road);
        let total = v.chassis.h_cg_m * f.sum_f_n[1] / tw;
        x[sx::DFZ_YF] = share * total;
        x[sx::DFZ_YR] = (1.0 - share) * total;
    }
    // Without the effect the plant has no roll transfer.
    let mut x0 = x;
    x0[sx::DFZ_YF] = 0.0;
    x0[sx::DFZ_YR] = 0.0;
    let (p0, _) = plant0.rhs(&x0, &inp, &road);
    let (p1, f1) = plant1.rhs(&x, &inp, &road);
    let ay_tyres = f1.sum_f_n[1] / v.chassis.mass_kg;
    assert!(
        (ay_tyres - 9.0).abs() > 2.0,
        "the case must separate sum F_y / m from vx r: {ay_tyres}"
    );
    let x6 = [x[sx::VX], x[sx::VY], x[sx::R], 0.0, 0.0, 100.0];
    let u = [inp.steer_rad, inp.accel_m_s2];
    let r0 = crate::vehicle::ConstantRoad::default();
    let (m0, m1) = (flat.f(&r0, &x6, &u), model1.f(&r0, &x6, &u));
    let plant_d = [p1[sx::VY] - p0[sx::VY], p1[sx::R] - p0[sx::R]];
    let model_d = [m1[1] - m0[1], m1[2] - m0[2]];
    // 2 %: the plant's transfer also carries the front wheels' rolling resistance across the
    // road (`F_x sin delta`), which the model leaves out (0.1 % here). With the transfer taken
    // from `vx r` and without the two yaw moments, the model's changes were 2.1 and 0.15 times
    // the plant's.
    for j in 0..2 {
        assert!(
            (model_d[j] - plant_d[j]).abs() < 0.02 * plant_d[j].abs(),
            "state {j}: model {} vs plant {}",
            model_d[j],
            plant_d[j]
        );
    }
}
