use super::*;
use crate::track::Track;
use crate::vehicle::VehicleParams;

#[test]
#[ignore]
fn debug_trace() {
    let track = match std::env::var("TRACK") {
        Ok(p) => Track::from_csv(std::path::Path::new(&p)).unwrap(),
        Err(_) => Track::builtin_default(),
    };
    let v = VehicleParams::builtin_default();
    let spec = std::env::var("FX").unwrap_or("none".into());
    let fx = EffectsConfig::from_spec(&spec, &v).unwrap();
    let mut cfg = BaselineConfig::default();
    if let Ok(a) = std::env::var("YAW") {
        cfg.driver.yaw_gain = a.parse().unwrap();
    }
    if let Ok(a) = std::env::var("PREV") {
        cfg.driver.preview_time_s = a.parse().unwrap();
    }
    let r = run_baseline(&track, &v, &fx, &cfg, &mut |_, _| {}).unwrap();
    println!("{:?} laps {:?}", r.stop, r.lap_times_s);
    let d = BaselineDriver::new(&track, &v, &cfg.driver).unwrap();
    let n = r.recording.truth.len();
    let every: usize = std::env::var("EVERY")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let from = n.saturating_sub(
        std::env::var("LAST")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(600),
    );
    for (i, t) in r
        .recording
        .truth
        .iter()
        .enumerate()
        .skip(from)
        .step_by(every)
    {
        let c = r.recording.control[(i / 5).min(r.recording.control.len() - 1)];
        println!(
            "t {:6.2} s {:6.0} vk {:+.3} vx {:5.1} vref {:5.1} vy {:+.2} r {:+.3} ey {:+5.2} epsi {:+.3} cmd {:+.3} {:+5.2} delta {:+.3} al {:+.3} {:+.3} ay {:+5.1} fy {:5.0} {:5.0}",
            t.t_s,
            t.frenet.s,
            t.state[3] * track.curvature(t.frenet.s),
            t.state[3],
            d.profile().speed(t.frenet.s),
            t.state[4],
            t.state[5],
            t.frenet.e_y,
            t.e_psi_rad,
            c.steer_rad,
            c.accel_m_s2,
            t.steer_rad,
            t.forces.alpha_rad[0],
            t.forces.alpha_rad[2],
            t.state_dot[4] + t.state[5] * t.state[3],
            t.forces.fy_n[0] + t.forces.fy_n[1],
            t.forces.fy_n[2] + t.forces.fy_n[3],
        );
    }
}

/// The shared tracks (`../shared/tracks` beside the repository, or beside its worktree
/// parent). A test that needs them fails loudly when they are missing.
fn shared_tracks() -> Vec<std::path::PathBuf> {
    let here = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = [
        here.join("../shared/tracks"),
        here.join("../../shared/tracks"),
    ]
    .into_iter()
    .find(|d| d.is_dir())
    .expect("../shared/tracks not found beside the repository");
    let mut v: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "csv"))
        .collect();
    v.sort();
    v
}

#[test]
#[ignore]
fn debug_all_tracks() {
    let v = VehicleParams::builtin_default();
    let spec = std::env::var("FX").unwrap_or("default".into());
    let fx = EffectsConfig::from_spec(&spec, &v).unwrap();
    let mut cfg = BaselineConfig::default();
    cfg.run.record_truth = false;
    if let Ok(a) = std::env::var("AGG") {
        cfg.driver.aggressiveness = a.parse().unwrap();
    }
    if let Ok(a) = std::env::var("YAW") {
        cfg.driver.yaw_gain = a.parse().unwrap();
    }
    if let Ok(a) = std::env::var("PREV") {
        cfg.driver.preview_time_s = a.parse().unwrap();
    }
    if let Ok(a) = std::env::var("SEED") {
        cfg.plant.seed = a.parse().unwrap();
    }
    if let Ok(a) = std::env::var("FF") {
        cfg.driver.feedforward_time_s = a.parse().unwrap();
    }
    let mut tracks: Vec<(String, Track)> = vec![("builtin".into(), Track::builtin_default())];
    for p in shared_tracks() {
        tracks.push((
            p.file_stem().unwrap().to_string_lossy().into(),
            Track::from_csv(&p).unwrap(),
        ));
    }
    for (name, track) in &tracks {
        let w = std::time::Instant::now();
        let r = run_baseline(track, &v, &fx, &cfg, &mut |_, _| {}).unwrap();
        println!(
            "{name:40} {:?} laps {:?} max|ey| {:.2} margin {:.2} wall {:.2}s",
            r.stop,
            r.lap_times_s,
            r.max_abs_e_y_m,
            r.min_edge_margin_m,
            w.elapsed().as_secs_f64()
        );
    }
}
