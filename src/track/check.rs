//! Validation of raw track points and the self-intersection check of the built centre line.

use std::path::Path;

use super::{Crossover, RawTrack, Track, TrackConfig, TrackError};

/// Checks raw points and returns a cleaned copy (consecutive duplicates dropped).
pub(super) fn validate_raw(
    raw: &RawTrack,
    path: &Path,
    config: &TrackConfig,
    warnings: &mut Vec<String>,
) -> Result<RawTrack, TrackError> {
    const MIN_POINTS: usize = 10;
    if raw.len() < MIN_POINTS {
        return Err(TrackError::TooShort {
            path: path.to_path_buf(),
            what: format!("{} points", raw.len()),
            need: format!("{MIN_POINTS} points"),
        });
    }
    // Drop points that repeat their predecessor (including a last point repeating the first).
    let mut keep = Vec::with_capacity(raw.len());
    for i in 0..raw.len() {
        let j = if keep.is_empty() {
            raw.len() - 1
        } else {
            *keep.last().unwrap()
        };
        let d = (raw.x_m[i] - raw.x_m[j]).hypot(raw.y_m[i] - raw.y_m[j]);
        if d < 1e-3 && !(keep.is_empty() && i == j) {
            continue;
        }
        keep.push(i);
    }
    // A last point equal to the first is caught above only if the first was kept: check again.
    if keep.len() > 1 {
        let (a, b) = (keep[0], *keep.last().unwrap());
        if (raw.x_m[a] - raw.x_m[b]).hypot(raw.y_m[a] - raw.y_m[b]) < 1e-3 {
            keep.pop();
        }
    }
    if keep.len() < raw.len() {
        warnings.push(format!(
            "{} repeated point(s) dropped (a TUM file does not repeat the first point at the end)",
            raw.len() - keep.len()
        ));
    }
    let pick = |v: &Vec<f64>| keep.iter().map(|&i| v[i]).collect::<Vec<f64>>();
    let clean = RawTrack {
        x_m: pick(&raw.x_m),
        y_m: pick(&raw.y_m),
        w_right_m: pick(&raw.w_right_m),
        w_left_m: pick(&raw.w_left_m),
        z_m: raw.z_m.as_ref().map(pick),
        bank_rad: raw.bank_rad.as_ref().map(pick),
        line: keep
            .iter()
            .map(|&i| raw.line.get(i).copied().unwrap_or(i + 1))
            .collect(),
    };
    let n = clean.len();
    if n < MIN_POINTS {
        return Err(TrackError::TooShort {
            path: path.to_path_buf(),
            what: format!("{n} distinct points"),
            need: format!("{MIN_POINTS} points"),
        });
    }
    let mut steps: Vec<f64> = (0..n - 1)
        .map(|i| (clean.x_m[i + 1] - clean.x_m[i]).hypot(clean.y_m[i + 1] - clean.y_m[i]))
        .collect();
    let length_open: f64 = steps.iter().sum();
    steps.sort_by(f64::total_cmp);
    let median = steps[steps.len() / 2];
    let gap = (clean.x_m[0] - clean.x_m[n - 1]).hypot(clean.y_m[0] - clean.y_m[n - 1]);
    if gap > (5.0 * median).max(10.0) {
        return Err(TrackError::Open {
            path: path.to_path_buf(),
            gap_m: gap,
            step_m: median,
        });
    }
    let length = length_open + gap;
    // A point far off its neighbours is a typo, not a corner: it made the smoothing and the
    // planners run for ever on a spike.
    let jump = (50.0 * median).max(500.0);
    if let Some(i) = (0..n - 1)
        .find(|&i| (clean.x_m[i + 1] - clean.x_m[i]).hypot(clean.y_m[i + 1] - clean.y_m[i]) > jump)
    {
        let d = (clean.x_m[i + 1] - clean.x_m[i]).hypot(clean.y_m[i + 1] - clean.y_m[i]);
        return Err(TrackError::Parse {
            path: path.to_path_buf(),
            line: clean.line[i + 1],
            message: format!(
                "this point is {d:.0} m from the one before (median spacing {median:.1} m): a \
                 stray point? fix or drop the row"
            ),
        });
    }
    // Banking in degrees or a height column in the wrong unit gives a car that cannot stay
    // on the road (and a planner that blames the tyres). The steepest banked ovals are about
    // 33 deg (0.58 rad) and the steepest circuit climbs about 18 %; these bounds leave room.
    const MAX_BANK_RAD: f64 = 0.7;
    const MAX_GRADE: f64 = 0.35;
    if let Some(b) = &clean.bank_rad
        && let Some(i) = (0..n).find(|&i| b[i].abs() > MAX_BANK_RAD)
    {
        return Err(TrackError::Parse {
            path: path.to_path_buf(),
            line: clean.line[i],
            message: format!(
                "bank_rad = {} is {:.0} deg, beyond {MAX_BANK_RAD} rad ({:.0} deg; the steepest \
                 banked ovals are about 0.58 rad): bank_rad is in radians (degrees x pi/180)",
                b[i],
                b[i].to_degrees(),
                MAX_BANK_RAD.to_degrees()
            ),
        });
    }
    if let Some(z) = &clean.z_m {
        // The climb over at least 50 m of track, so that survey noise (GPS altitude: a metre
        // or so) does not count as grade; the builder smooths z over 15 m anyway.
        let mut j = 0;
        let mut run = 0.0;
        for i in 0..n {
            if i > 0 {
                run -= (clean.x_m[i] - clean.x_m[i - 1]).hypot(clean.y_m[i] - clean.y_m[i - 1]);
            }
            while run < 50.0 && j + 1 < n {
                run += (clean.x_m[j + 1] - clean.x_m[j]).hypot(clean.y_m[j + 1] - clean.y_m[j]);
                j += 1;
            }
            if j <= i || run < 50.0 {
                break;
            }
            let grade = (z[j] - z[i]) / run;
            if grade.abs() > MAX_GRADE {
                return Err(TrackError::Parse {
                    path: path.to_path_buf(),
                    line: clean.line[j],
                    message: format!(
                        "z_m climbs {:.1} m over {run:.1} m of track (a {:.0} % grade, beyond \
                         {:.0} %; the steepest circuits climb about 18 %): z_m is in metres, \
                         like x_m and y_m (or a jump in the survey: smooth the heights)",
                        z[j] - z[i],
                        100.0 * grade.abs(),
                        100.0 * MAX_GRADE
                    ),
                });
            }
        }
    }
    // The Nordschleife with its GP loop is about 26 km: 100 km is no circuit, and the arc
    // length grid of a longer one (one sample per metre) would not fit in memory.
    const MAX_LENGTH_M: f64 = 100_000.0;
    if length > MAX_LENGTH_M {
        return Err(TrackError::TooLong {
            path: path.to_path_buf(),
            length_m: length,
            max_m: MAX_LENGTH_M,
        });
    }
    if length < config.min_length_m {
        return Err(TrackError::TooShort {
            path: path.to_path_buf(),
            what: format!("{length:.0} m long"),
            need: format!("{:.0} m", config.min_length_m),
        });
    }
    Ok(clean)
}

/// Lateral position noise of the points (m), from the robust spread of their third
/// differences projected on the local normal: for a smooth curve sampled every `h`, the third
/// difference is `h^3 kappa'`, negligible on most of a circuit, while white noise of standard
/// deviation `sigma` gives `sigma * sqrt(20)`. The median absolute value (times 1.4826 for a
/// Gaussian) ignores the few corners where the curve itself contributes.
pub(super) fn survey_noise_m(raw: &RawTrack) -> f64 {
    let n = raw.len();
    let p = |i: usize| [raw.x_m[i % n], raw.y_m[i % n]];
    let mut d: Vec<f64> = (0..n)
        .map(|i| {
            let (a, b, c, e) = (p(i), p(i + 1), p(i + 2), p(i + 3));
            let t = [c[0] - b[0], c[1] - b[1]];
            let tn = t[0].hypot(t[1]).max(1e-12);
            let nrm = [-t[1] / tn, t[0] / tn];
            let d3 = [
                e[0] - 3.0 * c[0] + 3.0 * b[0] - a[0],
                e[1] - 3.0 * c[1] + 3.0 * b[1] - a[1],
            ];
            (d3[0] * nrm[0] + d3[1] * nrm[1]).abs()
        })
        .collect();
    d.sort_by(f64::total_cmp);
    1.4826 * d[n / 2] / 20f64.sqrt()
}

/// Finds the places where the centre line crosses itself. A transversal crossing of branches
/// far apart along the track is a crossover (bridge); a crossing of nearby branches (points out
/// of order) or a near-tangential overlap is an error.
pub(super) fn find_crossovers(
    track: &Track,
    path: &Path,
    config: &TrackConfig,
) -> Result<Vec<Crossover>, TrackError> {
    let g = track.grid_points();
    let n = g.len();
    let ds = track.ds_m();
    let mut found: Vec<Crossover> = Vec::new();
    for i in 0..n {
        let a0 = g[i];
        let a1 = g[(i + 1) % n];
        let mid = [(a0[0] + a1[0]) * 0.5, (a0[1] + a1[1]) * 0.5];
        for j in track.hash.near(mid, 2.0 * ds) {
            let j = j as usize;
            // Each pair once, and not neighbouring segments (which share a point).
            if j <= i + 1 || (i == 0 && j == n - 1) {
                continue;
            }
            let b0 = g[j];
            let b1 = g[(j + 1) % n];
            if let Some((ta, tb)) = segment_intersection(a0, a1, b0, b1) {
                let s1 = (i as f64 + ta) * ds;
                let s2 = (j as f64 + tb) * ds;
                let sep = track.ds_between(s1, s2).abs();
                let da = [a1[0] - a0[0], a1[1] - a0[1]];
                let db = [b1[0] - b0[0], b1[1] - b0[1]];
                let cos =
                    (da[0] * db[0] + da[1] * db[1]) / (da[0].hypot(da[1]) * db[0].hypot(db[1]));
                let angle = cos.abs().min(1.0).acos();
                if sep < config.crossover_min_separation_m {
                    return Err(TrackError::SelfIntersecting {
                        path: path.to_path_buf(),
                        s1_m: s1,
                        s2_m: s2,
                        why: format!("the two branches are only {sep:.0} m apart along the track"),
                    });
                }
                if angle < config.crossover_min_angle_rad {
                    return Err(TrackError::SelfIntersecting {
                        path: path.to_path_buf(),
                        s1_m: s1,
                        s2_m: s2,
                        why: format!(
                            "they cross at {:.0} deg, too shallow for a bridge",
                            angle.to_degrees()
                        ),
                    });
                }
                // One crossing can touch two adjacent segment pairs: keep it once.
                if !found.iter().any(|c| {
                    track.ds_between(c.s1_m, s1).abs() < 5.0
                        && track.ds_between(c.s2_m, s2).abs() < 5.0
                }) {
                    found.push(Crossover {
                        s1_m: s1,
                        s2_m: s2,
                        angle_rad: angle,
                    });
                }
            }
        }
    }
    Ok(found)
}

/// Proper intersection of segments `a0-a1` and `b0-b1`: the fractions along each.
fn segment_intersection(
    a0: [f64; 2],
    a1: [f64; 2],
    b0: [f64; 2],
    b1: [f64; 2],
) -> Option<(f64, f64)> {
    let r = [a1[0] - a0[0], a1[1] - a0[1]];
    let s = [b1[0] - b0[0], b1[1] - b0[1]];
    let den = r[0] * s[1] - r[1] * s[0];
    if den.abs() < 1e-12 {
        return None;
    }
    let q = [b0[0] - a0[0], b0[1] - a0[1]];
    let t = (q[0] * s[1] - q[1] * s[0]) / den;
    let u = (q[0] * r[1] - q[1] * r[0]) / den;
    ((0.0..1.0).contains(&t) && (0.0..1.0).contains(&u)).then_some((t, u))
}
