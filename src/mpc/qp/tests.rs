//! Cross-checks of the structured solver: Clarabel on the sparse form, a dense KKT solve, the KKT
//! conditions of the returned point, failure statuses, and the N = 30 benchmark instance.

use std::path::Path;

use nalgebra::{DMatrix, DVector};

use super::io::{find_bench_dir, read_instance, read_reference};
use super::sparse::{SparseQp, max_abs_difference, mpc_from_osqp, solve_with_clarabel, to_dense};
use super::*;

/// A small racing-like instance: linear single-track model at 20 m/s (Euler, dt = 0.05 s) in a
/// 100 m left-hand corner, a reference 2 m/s faster and 1.5 m left of what the track allows,
/// so the accel limit, the track bound and (with `steer_box`) the steering box are active.
fn bicycle_qp(n: usize, steer_box_rad: f64) -> MpcQp {
    let (dt, vx) = (0.05, 20.0);
    let (m, lf, lr, iz, cf, cr) = (1161.0, 1.023, 1.483, 2107.0, 8.0e4, 1.0e5);
    let kappa = 0.01;
    let mut ac = StateMatrix::zeros();
    ac[(1, 1)] = -(cf + cr) / (m * vx);
    ac[(1, 2)] = (lr * cr - lf * cf) / (m * vx) - vx;
    ac[(2, 1)] = (lr * cr - lf * cf) / (iz * vx);
    ac[(2, 2)] = -(lf * lf * cf + lr * lr * cr) / (iz * vx);
    ac[(3, 2)] = 1.0;
    ac[(4, 1)] = 1.0;
    ac[(4, 3)] = vx;
    ac[(5, 0)] = 1.0;
    let mut bc = InputMatrix::zeros();
    bc[(0, 1)] = 1.0;
    bc[(1, 0)] = cf / m;
    bc[(2, 0)] = lf * cf / iz;
    let a = StateMatrix::identity() + ac * dt;
    let b = bc * dt;
    let mut d = StateVector::zeros();
    d[3] = -dt * kappa * vx;
    let mut qp = MpcQp::new(n);
    qp.set_initial(&StateVector::from([20.0, 0.1, 0.15, 0.02, 0.6, 0.0]), 0.01);
    for k in 0..n {
        qp.set_dynamics(k, &a, &b, &d);
        qp.set_input_bounds(
            k,
            &InputVector::new(-steer_box_rad, -3.0),
            &InputVector::new(steer_box_rad, 1.0),
        );
    }
    for k in 1..=n {
        let xr = StateVector::from([22.0, 0.0, kappa * vx, 0.0, 1.5, k as f64 * dt * vx]);
        qp.set_state_reference(k, &xr);
        qp.set_ey_bounds(k, -1.0, 1.0);
    }
    qp
}

fn solve(qp: &MpcQp) -> QpSolution {
    let mut solver = QpSolver::new(qp.horizon(), QpSettings::default()).unwrap();
    solver.solve(qp).unwrap().clone()
}

/// Largest difference of the input trajectories.
fn du_max(a: &[InputVector], b: &[InputVector]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).amax())
        .fold(0.0, f64::max)
}

fn dx_max(a: &[StateVector], b: &[StateVector]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).amax())
        .fold(0.0, f64::max)
}

#[test]
fn agrees_with_clarabel_with_active_bounds() {
    let mut qp = bicycle_qp(10, 0.06);
    for k in 1..=10 {
        qp.set_ey_bounds(k, -1.0, 0.7);
    }
    let sol = solve(&qp);
    assert_eq!(sol.status, QpStatus::Solved);
    assert!(sol.polished);
    let r = solve_with_clarabel(&qp, 1e-10).unwrap();
    assert_eq!(r.status, clarabel::solver::SolverStatus::Solved);
    // The instance must exercise the inequality handling: track bound and accel limit active.
    assert!(
        sol.x.iter().skip(1).any(|x| (x[IDX_EY] - 0.7).abs() < 1e-7),
        "track bound inactive"
    );
    assert!(
        sol.u.iter().any(|u| (u[IDX_ACCEL] - 1.0).abs() < 1e-7),
        "accel limit inactive"
    );
    // 1e-6: both solvers stop at relative gaps <= 1e-9..1e-10 on a problem whose weakest input
    // curvature is ~1e-2 (accel), which bounds the distance to the optimum by ~1e-7.
    let du = du_max(&sol.u, &r.u);
    let dx = dx_max(&sol.x, &r.x);
    assert!(du < 1e-6 && dx < 1e-6, "du {du:e} dx {dx:e}");
    assert!(
        (sol.cost - r.cost).abs() <= 1e-8 * r.cost.abs().max(1.0),
        "{} vs {}",
        sol.cost,
        r.cost
    );
}

#[test]
fn agrees_with_clarabel_with_steer_step_bound() {
    let mut qp = bicycle_qp(10, 0.2);
    qp.set_steer_step_max(0.004);
    let sol = solve(&qp);
    assert_eq!(sol.status, QpStatus::Solved);
    let mut prev = qp.steer_prev_rad();
    let mut active = false;
    for u in &sol.u {
        let step = u[IDX_STEER] - prev;
        // 1e-9: the solver's feasibility tolerance.
        assert!(step.abs() <= 0.004 + 1e-9, "steering step {step}");
        active |= (step.abs() - 0.004).abs() < 1e-7;
        prev = u[IDX_STEER];
    }
    assert!(
        active,
        "steering-step bound never active: the test would not exercise it"
    );
    let r = solve_with_clarabel(&qp, 1e-10).unwrap();
    // 1e-6: as in agrees_with_clarabel_with_active_bounds.
    let du = du_max(&sol.u, &r.u);
    assert!(du < 1e-6, "du {du:e}");
}

#[test]
fn agrees_with_dense_kkt_when_only_equalities() {
    let n = 8;
    let mut qp = bicycle_qp(n, 0.03);
    for k in 0..n {
        qp.set_input_bounds(
            k,
            &InputVector::repeat(f64::NEG_INFINITY),
            &InputVector::repeat(f64::INFINITY),
        );
        qp.set_ey_bounds(k + 1, f64::NEG_INFINITY, f64::INFINITY);
    }
    // Accel otherwise has only the weak curvature through the speed weight.
    qp.set_weights(CostWeights {
        w_u: [0.0, 0.1],
        ..CostWeights::default()
    });
    let sol = solve(&qp);
    assert_eq!(sol.status, QpStatus::Solved);
    // Dense KKT [[P, A'], [A, 0]] [z; y] = [-q; b] with all rows equalities.
    let sq = SparseQp::from_mpc(&qp);
    let nz = sq.n();
    // Keep the equality rows; the others are bounds at +-infinity.
    let eq: Vec<usize> = (0..sq.a.m).filter(|&r| sq.l[r] == sq.u[r]).collect();
    assert!(
        (0..sq.a.m).all(|r| sq.l[r] == sq.u[r] || (sq.l[r].is_infinite() && sq.u[r].is_infinite())),
        "only equality rows expected"
    );
    let m = eq.len();
    let p = to_dense(&sq.p_upper);
    let a_all = to_dense(&sq.a);
    let a: Vec<&Vec<f64>> = eq.iter().map(|&r| &a_all[r]).collect();
    let b: Vec<f64> = eq.iter().map(|&r| sq.l[r]).collect();
    let mut k = DMatrix::<f64>::zeros(nz + m, nz + m);
    for i in 0..nz {
        for j in 0..nz {
            k[(i, j)] = if i <= j { p[i][j] } else { p[j][i] };
        }
    }
    for i in 0..m {
        for j in 0..nz {
            k[(nz + i, j)] = a[i][j];
            k[(j, nz + i)] = a[i][j];
        }
    }
    let mut rhs = DVector::<f64>::zeros(nz + m);
    for i in 0..nz {
        rhs[i] = -sq.q[i];
    }
    for i in 0..m {
        rhs[nz + i] = b[i];
    }
    let z = k.lu().solve(&rhs).expect("KKT matrix is nonsingular");
    let nxv = NX * (n + 1);
    for kk in 0..n {
        for j in 0..NU {
            // 1e-8: no inequality, so the interior point is a Newton step on a quadratic; what
            // remains is round-off amplified by the KKT condition number (~1e6).
            let e = (sol.u[kk][j] - z[nxv + NU * kk + j]).abs();
            assert!(e < 1e-8, "u[{kk}][{j}] differs by {e:e}");
        }
    }
    for kk in 0..=n {
        for i in 0..NX {
            let e = (sol.x[kk][i] - z[NX * kk + i]).abs();
            assert!(e < 1e-8, "x[{kk}][{i}] differs by {e:e}");
        }
    }
}

/// KKT residuals of `sol` for `qp` in the sparse form (hard bounds): stationarity (x_0 columns
/// excluded, their multipliers are free), primal infeasibility, wrong-sign multipliers and
/// complementarity.
fn kkt_residuals(qp: &MpcQp, sol: &QpSolution) -> (f64, f64, f64, f64) {
    let n = qp.horizon();
    let sq = SparseQp::from_mpc(qp);
    let nxv = NX * (n + 1);
    let mut z = vec![0.0; sq.n()];
    for k in 0..=n {
        z[NX * k..NX * (k + 1)].copy_from_slice(sol.x[k].as_slice());
    }
    for k in 0..n {
        z[nxv + NU * k..nxv + NU * (k + 1)].copy_from_slice(sol.u[k].as_slice());
    }
    let mut y = vec![0.0; sq.a.m];
    for k in 0..n {
        y[NX * (k + 1)..NX * (k + 2)].copy_from_slice(sol.dual_dynamics[k].as_slice());
    }
    for k in 1..=n {
        y[nxv + k - 1] = sol.dual_ey[k];
    }
    for k in 0..n {
        y[nxv + n + NU * k] = sol.dual_u[k][0];
        y[nxv + n + NU * k + 1] = sol.dual_u[k][1];
    }
    if qp.steer_step_max_rad().is_finite() {
        for k in 0..n {
            y[nxv + 3 * n + k] = sol.dual_steer_step[k];
        }
    }
    let p = to_dense(&sq.p_upper);
    let a = to_dense(&sq.a);
    let mut grad = sq.q.clone();
    for i in 0..sq.n() {
        for j in 0..sq.n() {
            let pij = if i <= j { p[i][j] } else { p[j][i] };
            grad[i] += pij * z[j];
        }
    }
    let mut az = vec![0.0; sq.a.m];
    for r in 0..sq.a.m {
        for j in 0..sq.n() {
            grad[j] += a[r][j] * y[r];
            az[r] += a[r][j] * z[j];
        }
    }
    let stat = grad[NX..].iter().fold(0.0f64, |m, g| m.max(g.abs()));
    let (mut feas, mut sign, mut comp) = (0.0f64, 0.0f64, 0.0f64);
    for r in NX..sq.a.m {
        feas = feas.max(sq.l[r] - az[r]).max(az[r] - sq.u[r]);
        if sq.l[r] != sq.u[r] {
            // y > 0 needs the upper bound active, y < 0 the lower one.
            sign = sign
                .max(if sq.u[r].is_finite() { 0.0 } else { y[r] })
                .max(if sq.l[r].is_finite() { 0.0 } else { -y[r] });
            let c = if y[r] > 0.0 {
                y[r] * (sq.u[r] - az[r])
            } else {
                y[r] * (sq.l[r] - az[r])
            };
            comp = comp.max(c.abs());
        }
    }
    (stat, feas, sign, comp)
}

#[test]
fn kkt_conditions_hold_with_and_without_polish() {
    for (steer_step, polish) in [
        (f64::INFINITY, true),
        (0.004, true),
        (f64::INFINITY, false),
        (0.004, false),
    ] {
        let mut qp = bicycle_qp(12, 0.03);
        qp.set_steer_step_max(steer_step);
        let settings = QpSettings {
            polish,
            ..QpSettings::default()
        };
        let mut solver = QpSolver::new(12, settings).unwrap();
        let sol = solver.solve(&qp).unwrap().clone();
        assert_eq!(sol.status, QpStatus::Solved);
        assert_eq!(
            sol.polished, polish,
            "polish accepted iff enabled on this instance"
        );
        let (stat, feas, sign, comp) = kkt_residuals(&qp, &sol);
        // Stationarity 1e-6: the solver stops at 1e-9 x (1 + gradient scale ~ 50) per augmented
        // row; mapping back to (steer, accel) adds up to N such rows. Feasibility 1e-8: the
        // solver's 1e-9 plus round-off of the dynamics recursion. Complementarity 1e-8: the
        // stopping gap 1e-10 times the number of bounds (~50).
        assert!(stat < 1e-6, "stationarity {stat:e}");
        assert!(feas < 1e-8, "primal infeasibility {feas:e}");
        assert!(sign < 1e-8, "multiplier of the wrong sign {sign:e}");
        assert!(comp < 1e-8, "complementarity {comp:e}");
    }
}

#[test]
fn infeasible_hard_bounds_give_status_and_soft_form_reports_slack() {
    let n = 10;
    let mut qp = bicycle_qp(n, 0.03);
    // e_y,1 is fixed by x_0 (0.6 m plus ~0.05 m of drift in 0.05 s): demand e_y,1 >= 0.9.
    qp.set_ey_bounds(1, 0.9, 1.0);
    let mut solver = QpSolver::new(n, QpSettings::default()).unwrap();
    let status = solver.solve(&qp).unwrap().status;
    assert_eq!(status, QpStatus::Infeasible);
    qp.set_ey_softening(Some(SoftPenalty::default()));
    let sol = solver.solve(&qp).unwrap().clone();
    assert_eq!(sol.status, QpStatus::Solved);
    assert!(sol.slack_active, "slack {:e}", sol.max_ey_slack_m);
    let (below, _) = sol.ey_slack_m[1];
    // 1e-8: slack and e_y are both interior-point outputs at feasibility tolerance 1e-9.
    assert!(
        (below - (0.9 - sol.x[1][IDX_EY])).abs() < 1e-8,
        "slack {below} e_y {}",
        sol.x[1][IDX_EY]
    );
    // The soft form is itself a QP: Clarabel on its sparse form agrees.
    let r = solve_with_clarabel(&qp, 1e-10).unwrap();
    assert_eq!(r.status, clarabel::solver::SolverStatus::Solved);
    // 1e-6: as in agrees_with_clarabel_with_active_bounds.
    let du = du_max(&sol.u, &r.u);
    assert!(du < 1e-6, "du {du:e}");
    assert!(
        (sol.cost - r.cost).abs() <= 1e-8 * r.cost.abs().max(1.0),
        "{} vs {}",
        sol.cost,
        r.cost
    );
}

#[test]
fn soft_bounds_without_violation_match_hard_solution() {
    // With an exact penalty (l1 above the bound's multiplier) and a feasible problem the slack
    // stays zero and the solution is the hard one.
    let qp_hard = bicycle_qp(10, 0.03);
    let mut qp_soft = qp_hard.clone();
    qp_soft.set_ey_softening(Some(SoftPenalty { l1: 1e5, l2: 1e3 }));
    let (h, s) = (solve(&qp_hard), solve(&qp_soft));
    assert_eq!(s.status, QpStatus::Solved);
    assert!(!s.slack_active, "slack {:e}", s.max_ey_slack_m);
    // 1e-6: as in agrees_with_clarabel_with_active_bounds.
    assert!(du_max(&h.u, &s.u) < 1e-6);
}

#[test]
fn iteration_and_time_limits_return_actionable_status() {
    let qp = bicycle_qp(10, 0.03);
    let settings = QpSettings {
        max_iter: 2,
        ..QpSettings::default()
    };
    let mut solver = QpSolver::new(10, settings).unwrap();
    let sol = solver.solve(&qp).unwrap();
    assert_eq!(sol.status, QpStatus::MaxIterations);
    assert_eq!(sol.iterations, 2);
    let settings = QpSettings {
        time_limit_s: 0.0,
        ..QpSettings::default()
    };
    let mut solver = QpSolver::new(10, settings).unwrap();
    let sol = solver.solve(&qp).unwrap();
    assert_eq!(sol.status, QpStatus::TimeLimit);
    assert!(sol.iterations >= 1);
    // The fallback: the previous solution, kept without allocation, shifted by one step.
    let mut full = QpSolution::new(10);
    full.copy_from(&solve(&qp));
    assert_eq!(full.status, QpStatus::Solved);
    let u1 = full.u[1];
    let (u_last, x2) = (full.u[9], full.x[2]);
    full.shift_in_place();
    assert_eq!(full.u0(), u1);
    assert_eq!(full.u[8], u_last);
    assert_eq!(full.u[9], u_last);
    assert_eq!(full.x[1], x2);
}

#[test]
fn bad_data_is_an_error_naming_the_field() {
    let mut qp = bicycle_qp(5, 0.03);
    qp.dynamics_mut(3).a[(1, 2)] = f64::NAN;
    let mut solver = QpSolver::new(5, QpSettings::default()).unwrap();
    let e = solver.solve(&qp).unwrap_err();
    assert!(
        matches!(
            e,
            QpError::NonFinite {
                field: "A",
                stage: 3,
                ..
            }
        ),
        "{e}"
    );
    let mut qp = bicycle_qp(5, 0.03);
    qp.set_ey_bounds(2, 1.0, -1.0);
    let e = solver.solve(&qp).unwrap_err();
    assert!(
        matches!(
            e,
            QpError::BoundsCrossed {
                field: "ey",
                stage: 2,
                ..
            }
        ),
        "{e}"
    );
    assert!(
        QpSolver::new(
            5,
            QpSettings {
                step_fraction: 1.5,
                ..QpSettings::default()
            }
        )
        .is_err()
    );
}

#[test]
fn benchmark_n30_first_step_matches_exact_optimum() {
    let dir = find_bench_dir(Path::new(env!("CARGO_MANIFEST_DIR")))
        .expect("shared/bench/mpc not found beside the repository: set PITWALL_BENCH_MPC");
    let inst = read_instance(&dir.join("data/qp_N30.json")).unwrap();
    let reference = read_reference(&dir.join("data/ref_N30.json")).unwrap();
    let mut qp = mpc_from_osqp(&inst.qp, inst.horizon).unwrap();
    // The stage form reproduces the file's QP (1e-9: references recovered as -q / 2W and
    // multiplied back, values up to ~1e5 in the objective constant).
    let back = SparseQp::from_mpc(&qp);
    let diff = max_abs_difference(&back, &inst.qp).expect("same shapes");
    assert!(diff < 1e-9, "reconstruction differs by {diff:e}");
    // Sequence step 0 (mode fixed): x_init and steer_prev of the sequence.
    let x0 = StateVector::from_column_slice(&inst.x_init[0]);
    qp.set_initial(&x0, inst.steer_prev[0]);
    let sol = solve(&qp);
    assert_eq!(sol.status, QpStatus::Solved);
    let e_steer = (sol.steer0_rad() - reference.fixed_u0[0][0]).abs();
    // 1e-6 rad: the benchmark's accuracy target.
    assert!(e_steer <= 1e-6, "first steer off by {e_steer:e} rad");
    // 1e-6 relative: J ~ 1..100, the optimum's cost is insensitive to first-order errors.
    let e_cost = (sol.cost - reference.fixed_cost[0]).abs() / reference.fixed_cost[0];
    assert!(e_cost < 1e-6, "cost off by {e_cost:e} (relative)");
}

#[test]
fn sparse_form_round_trips_through_the_stage_form() {
    let qp = bicycle_qp(7, 0.03);
    let sq = SparseQp::from_mpc(&qp);
    let back = mpc_from_osqp(&sq, 7).unwrap();
    let diff = max_abs_difference(&SparseQp::from_mpc(&back), &sq).expect("same shapes");
    // 1e-12: references go through -q / (2 w) and back (a few ulps of values up to ~1e3).
    assert!(diff < 1e-12, "round trip differs by {diff:e}");
    assert_eq!(back.steer_prev_rad(), qp.steer_prev_rad());
    // The per-step update from raw values writes the same stage data.
    let map = sparse::OsqpLayoutMap::new(&sq.a, 7).unwrap();
    let mut blank = MpcQp::new(7);
    map.update(&sq.a.nzval, &sq.l[..NX * 8], &mut blank);
    for k in 0..7 {
        assert_eq!(blank.a(k), qp.a(k));
        assert_eq!(blank.b(k), qp.b(k));
        assert_eq!(blank.d(k), qp.d(k));
    }
    assert_eq!(blank.x_init(), qp.x_init());
}
