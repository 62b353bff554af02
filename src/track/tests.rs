use std::path::{Path, PathBuf};

use super::*;

fn shared(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/tracks")
        .join(name)
}

fn circle(radius: f64, n: usize, ccw: bool) -> RawTrack {
    let mut r = RawTrack::default();
    for i in 0..n {
        let a = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
        let a = if ccw { a } else { -a };
        r.x_m.push(radius * a.cos());
        r.y_m.push(radius * a.sin());
        r.w_left_m.push(5.0);
        r.w_right_m.push(5.0);
        r.line.push(i + 2);
    }
    r
}

fn build(raw: &RawTrack) -> Result<Track, TrackError> {
    Track::from_raw(raw, "test", Path::new("test.csv"), &TrackConfig::default())
}

#[test]
fn circle_has_curvature_one_over_r() {
    let radius = 200.0;
    for ccw in [true, false] {
        let t = build(&circle(radius, 251, ccw)).unwrap();
        let sign = if ccw { 1.0 } else { -1.0 };
        // Length: the inscribed 251-gon is 2.6e-5 relative shorter than the circle, but the
        // spline through its points recovers the circle; 1e-5 relative allows the P-spline's
        // shrinkage (l_s / R)^4 = 1.6e-7 and the spline error.
        let l = 2.0 * std::f64::consts::PI * radius;
        assert!(
            (t.length_m() - l).abs() / l < 1e-5,
            "length {} vs {l}",
            t.length_m()
        );
        for k in 0..2000 {
            let s = k as f64 * t.length_m() / 2000.0;
            let kap = t.curvature(s);
            // 1e-4 relative: cubic-spline curvature error (h/R)^2 ~ 1e-5 at h = 5 m.
            assert!(
                (kap - sign / radius).abs() < 1e-4 / radius,
                "kappa({s}) = {kap}"
            );
            // The heading is tangent to the circle.
            let p = t.point(s);
            let radial = p[1].atan2(p[0]);
            let expect = super::frenet::wrap_angle(radial + sign * std::f64::consts::FRAC_PI_2);
            assert!(super::frenet::wrap_angle(t.heading(s) - expect).abs() < 1e-5);
        }
    }
}

#[test]
fn frenet_round_trip_including_the_seam() {
    let t = Track::builtin_default();
    let l = t.length_m();
    let mut samples: Vec<f64> = (0..500).map(|k| k as f64 * l / 500.0 + 0.37).collect();
    samples.extend([0.0, 1e-9, 0.3, l - 0.3, l - 1e-9, l - 2.0]);
    for &s in &samples {
        let s = t.wrap_s(s);
        for frac in [-0.9, -0.5, 0.0, 0.4, 0.9] {
            let e = if frac < 0.0 {
                frac * t.width_right(s)
            } else {
                frac * t.width_left(s)
            };
            let [x, y] = t.frenet_to_xy(s, e);
            for f in [t.project(x, y), t.project_near(x, y, s + 10.0, 50.0)] {
                // 1e-6 m: Newton converges to round-off (~1e-12 of L) on the C2 spline.
                assert!(
                    t.ds_between(s, f.s).abs() < 1e-6,
                    "s {s} e {e}: got s {}",
                    f.s
                );
                assert!((f.e_y - e).abs() < 1e-6, "s {s} e {e}: got e_y {}", f.e_y);
            }
        }
    }
}

#[test]
fn builtin_track_matches_its_description() {
    let t = Track::builtin_default();
    assert!((4000.0..5000.0).contains(&t.length_m()), "{}", t.length_m());
    assert!(t.has_elevation() && t.has_bank());
    assert!(t.crossovers().is_empty());
    let (mut kmax, mut gmax, mut bmax) = (0.0f64, 0.0f64, 0.0f64);
    let mut straight = 0.0f64;
    let mut run = 0.0;
    for k in 0..(t.length_m() as usize) {
        let s = k as f64;
        kmax = kmax.max(t.curvature(s).abs());
        gmax = gmax.max(t.grade_rad(s).abs());
        bmax = bmax.max(t.bank_rad(s).abs());
        if t.curvature(s).abs() < 1e-4 {
            run += 1.0;
            straight = straight.max(run);
        } else {
            run = 0.0;
        }
    }
    // Hairpins of R = 15-17 m; a straight over 1 km; grade ~5 %; bank up to 0.09 rad.
    assert!(kmax > 1.0 / 20.0 && kmax < 1.0 / 12.0, "kmax {kmax}");
    assert!(straight > 1000.0, "longest straight {straight}");
    assert!((0.03..0.07).contains(&gmax), "grade {gmax}");
    assert!((0.06..0.1).contains(&bmax), "bank {bmax}");
}

#[test]
fn every_shared_track_builds_with_smooth_curvature() {
    for name in [
        "Budapest.csv",
        "Monza.csv",
        "Norisring.csv",
        "Nuerburgring.csv",
        "Oschersleben.csv",
        "Silverstone.csv",
        "Spa.csv",
        "Suzuka.csv",
        "Zandvoort.csv",
        "Tokyo_Expressway_Central_Outer_Loop.csv",
    ] {
        let t = Track::from_csv(&shared(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        let n = t.length_m() as usize;
        let mut max_k: f64 = 0.0;
        let mut tv = 0.0;
        for k in 0..n {
            let s = k as f64;
            max_k = max_k.max(t.curvature(s).abs());
            tv += (t.curvature(s + 1.0) - t.curvature(s)).abs();
        }
        // The TUM centre lines are already smoothed upstream, so their discrete (Menger)
        // curvature is a fair reference: the spline must not add oscillation (total variation
        // within 5 % of the raw one) and no radius may fall below 8 m (Monza's first chicane,
        // the tightest corner in the set, is about 10 m).
        let raw = io::read_csv(&shared(name)).unwrap();
        let m = raw.len();
        let menger: Vec<f64> = (0..m)
            .map(|j| {
                let (a, b, c) = ((j + m - 1) % m, j, (j + 1) % m);
                let p = |i: usize| [raw.x_m[i], raw.y_m[i]];
                let (pa, pb, pc) = (p(a), p(b), p(c));
                let d = |u: [f64; 2], v: [f64; 2]| (u[0] - v[0]).hypot(u[1] - v[1]);
                let cross = (pb[0] - pa[0]) * (pc[1] - pa[1]) - (pb[1] - pa[1]) * (pc[0] - pa[0]);
                2.0 * cross / (d(pa, pb) * d(pb, pc) * d(pc, pa))
            })
            .collect();
        let tv_raw: f64 = (0..m)
            .map(|j| (menger[(j + 1) % m] - menger[j]).abs())
            .sum();
        assert!(max_k < 1.0 / 8.0, "{name}: max |kappa| {max_k}");
        assert!(
            tv < 1.05 * tv_raw,
            "{name}: total variation {tv} vs raw {tv_raw}"
        );
    }
}

#[test]
fn noisy_survey_gives_smooth_curvature() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    // A circle surveyed every 5 m with 0.3 m of position noise: the raw discrete curvature
    // has noise of about 6 * 0.3 / 5^2 = 0.07 1/m, fourteen times the true 1/R.
    let radius = 200.0;
    let mut raw = circle(radius, 251, true);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let noise = Normal::new(0.0, 0.3).unwrap();
    for i in 0..raw.len() {
        raw.x_m[i] += noise.sample(&mut rng);
        raw.y_m[i] += noise.sample(&mut rng);
    }
    let t = build(&raw).unwrap();
    let mut worst: f64 = 0.0;
    for k in 0..(t.length_m() as usize) {
        worst = worst.max((t.curvature(k as f64) - 1.0 / radius).abs());
    }
    // The estimated noise is the true one within 25 % (median of 251 samples), and the
    // automatic smoothing aims at 5e-4 1/m standard deviation, so the worst of ~1300 samples
    // stays below 4 sigma = 2e-3 1/m: 40 % of 1/R, where raw points give 1400 %.
    let sv = t.survey();
    assert!(
        (sv.noise_m - 0.3).abs() < 0.075,
        "noise estimate {}",
        sv.noise_m
    );
    assert!(
        worst < 2e-3,
        "worst curvature error {worst}, smoothing {:?}",
        sv
    );
}

#[test]
fn suzuka_crossover_is_followed_by_progress() {
    let t = Track::from_csv(&shared("Suzuka.csv")).unwrap();
    assert_eq!(t.crossovers().len(), 1, "{:?}", t.crossovers());
    let c = t.crossovers()[0];
    // Drive along both branches through the bridge with a lateral offset: the projector
    // keeps each branch's own s; a global search at the crossing point may pick either.
    for s_mid in [c.s1_m, c.s2_m] {
        let mut p = t.projector();
        p.seed(s_mid - 80.0);
        for k in 0..160 {
            let s = t.wrap_s(s_mid - 80.0 + k as f64);
            let [x, y] = t.frenet_to_xy(s, 1.5);
            let f = p.project(x, y);
            assert!(t.ds_between(s, f.s).abs() < 1e-6, "at s {s}: got {}", f.s);
            assert!((f.e_y - 1.5).abs() < 1e-6);
        }
        assert_eq!(p.jumps, 0);
    }
}

#[test]
fn nearby_straights_do_not_capture_the_projector() {
    // A long thin loop: two straights 14 m apart joined by hairpins of R = 7 m.
    let mut raw = RawTrack::default();
    let (len, r) = (400.0, 7.0);
    let mut push = |x: f64, y: f64| {
        raw.x_m.push(x);
        raw.y_m.push(y);
        raw.w_left_m.push(3.0);
        raw.w_right_m.push(3.0);
        raw.line.push(raw.line.len() + 2);
    };
    for i in 0..200 {
        push(i as f64 * len / 200.0, -r);
    }
    for i in 0..22 {
        let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / 22.0;
        push(len + r * a.cos(), r * a.sin());
    }
    for i in 0..200 {
        push(len - i as f64 * len / 200.0, r);
    }
    for i in 0..22 {
        let a = std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / 22.0;
        push(r * a.cos(), r * a.sin());
    }
    let t = build(&raw).unwrap();
    // A car at e_y = +8 m on the lower straight (beyond its bound, nearer the other straight).
    let s0 = 100.0;
    let mut p = t.projector();
    p.seed(s0 - 5.0);
    for k in 0..20 {
        let s = s0 + k as f64;
        let [x, y] = t.frenet_to_xy(s, 8.0);
        let f = p.project(x, y);
        assert!(
            (f.s - s).abs() < 1e-6 && (f.e_y - 8.0).abs() < 1e-6,
            "{f:?}"
        );
        // The global nearest point is on the other straight.
        assert!(t.ds_between(t.project(x, y).s, s).abs() > 100.0);
    }
}

#[test]
fn projector_crosses_the_seam() {
    let t = Track::builtin_default();
    let l = t.length_m();
    let mut p = t.projector();
    let mut last = None;
    for k in 0..400 {
        let s = t.wrap_s(l - 200.0 + k as f64);
        let [x, y] = t.frenet_to_xy(s, -1.0);
        let f = p.project(x, y);
        assert!(t.ds_between(s, f.s).abs() < 1e-6);
        if let Some(prev) = last {
            let d = t.ds_between(prev, f.s);
            assert!((d - 1.0).abs() < 1e-6, "progress {d}");
        }
        last = Some(f.s);
    }
}

#[test]
fn bad_tracks_are_refused_with_clear_errors() {
    // Open: a half circle.
    let mut open = circle(200.0, 200, true);
    for v in [
        &mut open.x_m,
        &mut open.y_m,
        &mut open.w_left_m,
        &mut open.w_right_m,
    ] {
        v.truncate(100);
    }
    open.line.truncate(100);
    let e = build(&open).unwrap_err();
    assert!(matches!(e, TrackError::Open { .. }), "{e}");
    assert!(e.to_string().contains("open"));

    // Too short: a 20 m circle.
    let e = build(&circle(3.0, 40, true)).unwrap_err();
    assert!(matches!(e, TrackError::TooShort { .. }), "{e}");

    // Too few points.
    let mut few = circle(200.0, 6, true);
    few.line = vec![1; 6];
    assert!(matches!(
        build(&few).unwrap_err(),
        TrackError::TooShort { .. }
    ));

    // Points out of order: a local knot.
    let mut knot = circle(200.0, 250, true);
    knot.x_m.swap(50, 53);
    knot.y_m.swap(50, 53);
    let e = build(&knot).unwrap_err();
    assert!(matches!(e, TrackError::SelfIntersecting { .. }), "{e}");

    // A stray point 1000 km out (a typo) is named by its line; it made the build hang.
    let mut spike = circle(200.0, 250, true);
    spike.x_m[100] = 1e6;
    let e = build(&spike).unwrap_err();
    assert!(matches!(e, TrackError::Parse { line: 102, .. }), "{e}");
    assert!(e.to_string().contains("stray point"), "{e}");

    // A circle of radius 10 000 km: coordinates not in metres.
    let e = build(&circle(1e7, 300, true)).unwrap_err();
    assert!(matches!(e, TrackError::TooLong { .. }), "{e}");
    assert!(e.to_string().contains("in metres"), "{e}");

    // Banking in degrees, and a climb no circuit has, are named by line; real values build.
    let mut banked = circle(200.0, 250, true);
    banked.bank_rad = Some(vec![0.1; 250]);
    assert!(build(&banked).is_ok());
    banked.bank_rad.as_mut().unwrap()[40] = 15.0;
    let e = build(&banked).unwrap_err();
    assert!(matches!(e, TrackError::Parse { line: 42, .. }), "{e}");
    assert!(e.to_string().contains("radians"), "{e}");
    let mut hilly = circle(200.0, 250, true);
    // 10 m up and down over the lap (a 4 % grade at most): fine.
    hilly.z_m = Some(
        (0..250)
            .map(|i| 10.0 * (std::f64::consts::TAU * i as f64 / 250.0).sin())
            .collect(),
    );
    assert!(build(&hilly).is_ok());
    // Heights with a metre of survey noise on every point pass.
    hilly.z_m = Some(
        (0..250)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect(),
    );
    assert!(build(&hilly).is_ok());
    // A 45 deg ramp.
    hilly.z_m = Some(
        (0..250)
            .map(|i| {
                if i < 100 {
                    0.0
                } else {
                    5.03 * (i - 100).min(20) as f64
                }
            })
            .collect(),
    );
    let e = build(&hilly).unwrap_err();
    assert!(
        e.to_string().contains("grade") && e.to_string().contains("z_m is in metres"),
        "{e}"
    );

    // NaN in a file.
    let text = "# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,5,5\nnan,1,5,5\n";
    let e = io::parse_csv(text, Path::new("bad.csv")).unwrap_err();
    assert!(matches!(e, TrackError::NotFinite { line: 3, .. }), "{e}");
}

#[test]
fn a_repeated_first_point_is_dropped_with_a_warning() {
    let mut raw = circle(200.0, 200, true);
    raw.x_m.push(raw.x_m[0]);
    raw.y_m.push(raw.y_m[0]);
    raw.w_left_m.push(5.0);
    raw.w_right_m.push(5.0);
    raw.line.push(999);
    let t = build(&raw).unwrap();
    assert_eq!(t.raw_points(), 200);
    assert!(t.warnings().iter().any(|w| w.contains("repeated")));
}

#[test]
fn curvature_dual_is_the_derivative_of_curvature() {
    let t = Track::builtin_default();
    for s in [10.0, 1234.5, 3000.25] {
        let d = t.curvature_dual(num_dual::Dual64::new(s, 1.0));
        let h = 1e-4;
        let fd = (t.curvature(s + h) - t.curvature(s - h)) / (2.0 * h);
        // Central difference error ~h^2 |kappa'''| plus round-off 1e-16/h: below 1e-7.
        assert!((d.eps - fd).abs() < 1e-7, "{} vs {fd}", d.eps);
    }
}
