//! Diagnostics: where a trial map's error against field.json comes from.
//! `cargo run --release -p phil-map --example map_diag -- TRIAL [CAMERA ...]`
//!
//! Prints the map's errors against field.json, the rigid motion and scale that best take it
//! there, each camera's solved scales, the solved path's error against the truth and phil-eval's
//! RMSE with field.json and with the map. Knobs (environment): `FIXED` (calibration as given),
//! `REFINED_FRAME` (no frame from the given calibration), `CLOCK_SIGMA=S`, `TRAJ` (every frame).

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Vector3};
use phil_camera_model::field::FieldLayout;
use phil_map::{Gauge, MapOptions, build_map, dataset, output};

fn env_f(name: &str) -> Option<f64> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args
        .get(1)
        .cloned()
        .unwrap_or("turtlebot_3_17_trial0".into());
    let cams: Vec<u32> = args[2.min(args.len())..]
        .iter()
        .map(|a| a.parse().unwrap())
        .collect();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/datasets/phil")
        .join(&name);
    let tp = dataset::load(&dir).expect("trial");
    let (t_s, pose) = dataset::start_pose(&tp.trial).expect("start");
    let mut o = MapOptions::new(Gauge::Start { t_s, pose });
    if !cams.is_empty() {
        o.cameras = Some(cams.clone());
    }
    if std::env::var("FIXED").is_ok() {
        o.focal_scale_sigma = None;
    }
    if std::env::var("REFINED_FRAME").is_ok() {
        o.frame_from_given_calibration = false;
    }
    if let Some(v) = env_f("CLOCK_SIGMA") {
        o.clock_offset_sigma_s = v;
    }
    let r = build_map(&tp.problem, &o).expect("map");
    let field = FieldLayout::load(dir.join("field.json")).unwrap();
    let reference: BTreeMap<u32, Isometry3<f64>> = field
        .tags
        .iter()
        .map(|t| (t.id as u32, t.field_from_tag))
        .collect();
    let c = output::compare(&r.tags, &reference);
    let s = output::Comparison::summary(&c.per_tag);
    let a = output::Comparison::summary(&c.aligned);
    println!(
        "map vs field: pos median {:.1} p90 {:.1} cm, rot median {:.2} p90 {:.2}°; aligned {:.1} / {:.1} cm",
        s["median_m"].as_f64().unwrap() * 100.0,
        s["p90_m"].as_f64().unwrap() * 100.0,
        s["median_deg"].as_f64().unwrap(),
        s["p90_deg"].as_f64().unwrap(),
        a["median_m"].as_f64().unwrap() * 100.0,
        a["p90_m"].as_f64().unwrap() * 100.0
    );
    let pairs: Vec<(Vector3<f64>, Vector3<f64>)> = r
        .tags
        .iter()
        .filter_map(|t| {
            reference
                .get(&t.id)
                .map(|f| (t.field_from_tag.translation.vector, f.translation.vector))
        })
        .collect();
    let fit = output::rigid_fit(&pairs);
    let (roll, pitch, yaw) = fit.rotation.euler_angles();
    let sp = Vector3::new(pose[0], pose[1], 0.0);
    let moved = fit * nalgebra::Point3::from(sp) - nalgebra::Point3::from(sp);
    println!(
        "map→field rigid: roll {:.2}° pitch {:.2}° yaw {:.2}°, t ({:.1}, {:.1}, {:.1}) cm; start point moves ({:.1}, {:.1}, {:.1}) cm",
        roll.to_degrees(),
        pitch.to_degrees(),
        yaw.to_degrees(),
        fit.translation.x * 100.0,
        fit.translation.y * 100.0,
        fit.translation.z * 100.0,
        moved.x * 100.0,
        moved.y * 100.0,
        moved.z * 100.0
    );
    {
        // Similarity (Umeyama) about the start point: scale of the map relative to field.json.
        let n = pairs.len() as f64;
        let ca = pairs.iter().map(|p| p.0).sum::<Vector3<f64>>() / n;
        let cb = pairs.iter().map(|p| p.1).sum::<Vector3<f64>>() / n;
        let va: f64 = pairs.iter().map(|p| (p.0 - ca).norm_squared()).sum();
        let aligned: f64 = pairs
            .iter()
            .map(|p| (fit.rotation * (p.0 - ca)).dot(&(p.1 - cb)))
            .sum();
        let scale = aligned / va;
        let d_start: f64 = pairs.iter().map(|p| (p.1 - sp).xy().norm()).sum::<f64>() / n;
        println!(
            "map→field similarity scale {:.4} (mean tag distance from start {:.2} m)",
            scale, d_start
        );
    }
    for cs in &r.cameras {
        println!(
            "camera {}: scales {:?} clock {:+.1} ms pose σ {:?}",
            cs.id,
            cs.focal_scale,
            cs.clock_offset_s * 1000.0,
            cs.pose_sigma
        );
    }
    println!("wheel scale {:.4}", r.wheel_scale);
    let yaw_u = phil_eval::convert::unwrap(tp.trial.truth.iter().map(|r| r.yaw_rad));
    let mut n = 0;
    let mut sum2 = 0.0;
    for (t, p) in &r.trajectory {
        let Some(q) = phil_eval::convert::truth_at(&tp.trial.truth, &yaw_u, *t) else {
            continue;
        };
        let e = ((p[0] - q[0]) * 100.0, (p[1] - q[1]) * 100.0);
        let dyaw = phil_map::odometry::wrap(p[2] - q[2]).to_degrees();
        sum2 += e.0 * e.0 + e.1 * e.1;
        n += 1;
        if std::env::var("TRAJ").is_ok() || n <= 12 || n % 25 == 0 {
            println!(
                "  t {:7.3}  err ({:+5.1}, {:+5.1}) cm  yaw {:+.2}°",
                t, e.0, e.1, dyaw
            );
        }
    }
    println!("solved path RMS {:.2} cm", (sum2 / n as f64).sqrt());
    let out = std::env::temp_dir().join(format!("map_diag_{}.json", std::process::id()));
    let (l, w) = output::centred_field_size(&r.tags);
    std::fs::write(
        &out,
        output::layout_json(&r.tags, l, w).unwrap().to_string(),
    )
    .unwrap();
    let eval = |field: Option<std::path::PathBuf>| {
        let mut e = phil_eval::EvalOptions::new(&dir);
        e.field = field;
        phil_eval::run(&e).unwrap().filter.position_rmse_m
    };
    println!(
        "phil-eval RMSE: field.json {:.2} cm, built {:.2} cm",
        eval(None) * 100.0,
        eval(Some(out.clone())) * 100.0
    );
    let _ = std::fs::remove_file(out);
}
