//! Diagnostics: how a demo recording's detected corners differ from the truth, per camera and
//! tag size. The demo's recordings carry the simulator's truth (`sim/truth`) and its synthetic
//! frames are stamped with a truth sample's time, so every detection can be compared with the
//! exact projection of the true room through the configured lens and mount.
//! `cargo run --release -p phil-map --example corner_bias -- RECORDING.wpilog ROOM.json`
//!
//! Prints, per camera and size bin: mean corner offset (x, y px), the radial size bias (%, +
//! outward: a tag seen bigger is placed nearer) and the corner RMS; the SetPose against the
//! truth. Knobs (environment):
//! - `EXACT=σ`: build the map again with every corner replaced by its exact projection plus
//!   σ px of white noise (`EXACT=-1`: the detected corners), written to
//!   `$TMPDIR/corner_bias_exact.json`; with `TRUE_TRACK` (the truth as the odometry), `FIXED`
//!   (calibration as given), `CAMS=0,1`, `MIN_SIDE=px` (drop smaller tags), `FRAME=s`,
//!   `ODO_PER_M`, `ODO_FLOOR`, `GYRO_FLOOR`, `GYRO_PER_RAD` (MapOptions), `TRAJ` (the solved
//!   path's error);
//! - `TRACK`: the dead reckoning against the truth over the first seconds;
//! - `ODO`: the dead reckoning's forward, lateral and turn scale against the truth.

use std::collections::BTreeMap;

use nalgebra::Isometry3;
use phil_camera_model::field::FieldLayout;
use phil_camera_model::geometry::isometry_from_pose2d;
use phil_map::problem::Measurement;

const BINS: [f64; 6] = [0.0, 20.0, 30.0, 45.0, 70.0, 1e9];

#[derive(Default, Clone)]
struct Acc {
    n: usize,
    dx: f64,
    dy: f64,
    size: f64,
    sq: f64,
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let rec = phil_map::recording::load(std::path::Path::new(&args[1])).expect("recording");
    let room = FieldLayout::load(&args[2]).expect("room");
    let truth: BTreeMap<u64, [f64; 3]> = rec
        .truth
        .iter()
        .map(|(t, p)| ((t * 1e6).round() as u64, *p))
        .collect();
    let mut exact = rec.problem.clone();
    let p = &rec.problem;
    let mut acc: BTreeMap<(usize, usize), Acc> = BTreeMap::new();
    let mut missing = 0;
    let mut exact_corners = Vec::new();
    for (index, o) in p.observations.iter().enumerate() {
        let Measurement::Corners { corners_px, .. } = o.measurement else {
            continue;
        };
        let Some(pose) = truth.get(&((o.t_s * 1e6).round() as u64)) else {
            missing += 1;
            continue;
        };
        let Some(corners) = room.corners(o.tag_id as u16, p.tag_size_m) else {
            continue;
        };
        let cam = &p.cameras[o.camera];
        let robot = isometry_from_pose2d(&phil_wire::Pose2d::new(pose[0], pose[1], pose[2]));
        let field_from_optical: Isometry3<f64> = robot * cam.robot_from_optical;
        let proj: Option<Vec<[f64; 2]>> = corners
            .iter()
            .map(|c| {
                cam.model
                    .project(&(field_from_optical.inverse() * c).coords)
            })
            .collect();
        let Some(proj) = proj else { continue };
        let side_px = (0..4)
            .map(|k| (proj[k][0] - proj[(k + 1) % 4][0]).hypot(proj[k][1] - proj[(k + 1) % 4][1]))
            .fold(f64::INFINITY, f64::min);
        exact_corners.push((index, proj.clone(), side_px));
        let centre = proj
            .iter()
            .fold([0.0; 2], |a, q| [a[0] + q[0] / 4.0, a[1] + q[1] / 4.0]);
        let radius = |q: [f64; 2]| (q[0] - centre[0]).hypot(q[1] - centre[1]);
        let side = (0..4)
            .map(|k| {
                let (a, b) = (proj[k], proj[(k + 1) % 4]);
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .fold(f64::INFINITY, f64::min);
        let mut e = Acc::default();
        for k in 0..4 {
            let (dx, dy) = (corners_px[k][0] - proj[k][0], corners_px[k][1] - proj[k][1]);
            if dx.hypot(dy) > 3.0 {
                // misread or wrong order: not a bias
                e.n = 0;
                break;
            }
            e.n = 1;
            e.dx += dx / 4.0;
            e.dy += dy / 4.0;
            e.size += (radius(corners_px[k]) / radius(proj[k]) - 1.0) / 4.0;
            e.sq += (dx * dx + dy * dy) / 4.0;
        }
        if e.n == 0 {
            continue;
        }
        let bin = BINS
            .windows(2)
            .position(|w| side >= w[0] && side < w[1])
            .unwrap();
        for key in [(o.camera, bin), (o.camera, 99)] {
            let a = acc.entry(key).or_default();
            a.n += 1;
            a.dx += e.dx;
            a.dy += e.dy;
            a.size += e.size;
            a.sq += e.sq;
        }
    }
    if let Some(sigma) = std::env::var("EXACT")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
    {
        // The same problem with every corner replaced by its exact projection plus white noise:
        // what the map would be from unbiased detections.
        use rand::SeedableRng;
        use rand_distr::Distribution;
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let noise = rand_distr::Normal::new(0.0, sigma.max(1e-12)).unwrap();
        // EXACT < 0: keep the detected corners (the filters below still apply).
        let min_side = std::env::var("MIN_SIDE")
            .ok()
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0);
        let keep: std::collections::BTreeSet<usize> = exact_corners
            .iter()
            .filter(|e| e.2 >= min_side)
            .map(|e| e.0)
            .collect();
        for (i, proj, _) in exact_corners.iter().filter(|_| sigma >= 0.0) {
            if let Measurement::Corners { corners_px, .. } = &mut exact.observations[*i].measurement
            {
                for k in 0..4 {
                    corners_px[k] = [
                        proj[k][0] + noise.sample(&mut rng),
                        proj[k][1] + noise.sample(&mut rng),
                    ];
                }
            }
        }
        let mut i = 0;
        exact.observations.retain(|_| {
            i += 1;
            keep.contains(&(i - 1))
        });
        if std::env::var("TRUE_TRACK").is_ok() {
            // The truth as the odometry: every truth sample, heading unwrapped.
            let mut last = 0.0f64;
            let mut turns = 0.0;
            exact.track = rec
                .truth
                .iter()
                .map(|(t, q)| {
                    let d = q[2] - last;
                    turns -= (d / std::f64::consts::TAU).round() * std::f64::consts::TAU;
                    last = q[2];
                    phil_map::TrackSample {
                        t_s: *t,
                        pose: [q[0], q[1], q[2] + turns],
                    }
                })
                .collect();
        }
        let (t_s, pose) = rec.start.expect("the demo's recording has a SetPose");
        let mut o = phil_map::MapOptions::new(phil_map::Gauge::Start { t_s, pose });
        if std::env::var("FIXED").is_ok() {
            o.focal_scale_sigma = None;
        }
        let envf = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
        if let Some(v) = envf("FRAME") {
            o.frame_spacing_s = v;
        }
        if let Some(v) = envf("ODO_PER_M") {
            o.odometry_sigma_per_m = v;
        }
        if let Some(v) = envf("ODO_FLOOR") {
            o.odometry_sigma_floor_m = v;
        }
        if let Some(v) = envf("GYRO_FLOOR") {
            o.gyro_sigma_floor_rad = v;
        }
        if let Some(v) = envf("GYRO_PER_RAD") {
            o.gyro_sigma_per_rad = v;
        }
        if let Ok(c) = std::env::var("CAMS") {
            o.cameras = Some(c.split(',').map(|x| x.parse().unwrap()).collect());
        }
        let r = phil_map::build_map(&exact, &o).expect("map");
        if std::env::var("TRAJ").is_ok() {
            let (t0, _) = rec.start.unwrap();
            for (n, (t, q)) in r.trajectory.iter().enumerate() {
                let i = rec
                    .truth
                    .partition_point(|(s, _)| *s < *t)
                    .min(rec.truth.len() - 1);
                let tr = rec.truth[i].1;
                if n < 25 || n % 40 == 0 {
                    println!(
                        "  t {:7.3}  err ({:+.1}, {:+.1}) mm  yaw {:+.3} mrad  (truth dt {:+.1} ms)",
                        t - t0,
                        (q[0] - tr[0]) * 1e3,
                        (q[1] - tr[1]) * 1e3,
                        phil_map::odometry::wrap(q[2] - tr[2]) * 1e3,
                        (rec.truth[i].0 - t) * 1e3
                    );
                }
            }
        }
        let out = std::env::temp_dir().join("corner_bias_exact.json");
        let (l, w) = phil_map::output::centred_field_size(&r.tags);
        std::fs::write(
            &out,
            phil_map::output::layout_json(&r.tags, l, w)
                .unwrap()
                .to_string(),
        )
        .unwrap();
        println!(
            "exact-corner map (σ {sigma} px): {} tags, {}; wheel scale {:.5}, gyro bias {:.3} mrad/s",
            r.tags.len(),
            out.display(),
            r.wheel_scale,
            r.gyro_bias_rad_s * 1e3
        );
        for cs in &r.cameras {
            println!(
                "  camera {}: scales {:?} clock {:+.3} ms",
                cs.id,
                cs.focal_scale,
                cs.clock_offset_s * 1e3
            );
        }
    }
    if let Some((t, pose)) = rec.start {
        let i = rec.truth.partition_point(|(s, _)| *s < t);
        for j in i.saturating_sub(2)..(i + 2).min(rec.truth.len()) {
            let (s, q) = rec.truth[j];
            println!(
                "start {t:.4} s SetPose {pose:?}; truth at {s:.4} s: {q:?} (d {:.2} mm, {:.3} mrad)",
                (q[0] - pose[0]).hypot(q[1] - pose[1]) * 1e3,
                (q[2] - pose[2]) * 1e3
            );
        }
    }
    if std::env::var("TRACK").is_ok() {
        let (t0, _) = rec.start.unwrap();
        let tr0 = rec.truth[rec.truth.partition_point(|(s, _)| *s < t0)].1;
        let i0 = rec.problem.track.partition_point(|s| s.t_s < t0);
        let d0 = rec.problem.track[i0].pose;
        for s in rec.problem.track[i0..].iter().step_by(10).take(40) {
            let i = rec
                .truth
                .partition_point(|(u, _)| *u < s.t_s)
                .min(rec.truth.len() - 1);
            let tr = rec.truth[i].1;
            println!(
                "track t {:6.3}: DR yaw change {:+.3} mrad, truth {:+.3} mrad, DR moved {:.1} mm, truth {:.1} mm",
                s.t_s - t0,
                (s.pose[2] - d0[2]) * 1e3,
                phil_map::odometry::wrap(tr[2] - tr0[2]) * 1e3,
                (s.pose[0] - d0[0]).hypot(s.pose[1] - d0[1]) * 1e3,
                (tr[0] - tr0[0]).hypot(tr[1] - tr0[1]) * 1e3
            );
        }
    }
    if std::env::var("ODO").is_ok() {
        odometry_vs_truth(&rec);
    }
    println!("{missing} observations without a truth sample at their stamp");
    for ((cam, bin), a) in &acc {
        let n = a.n as f64;
        let label = if *bin == 99 {
            "all".to_string()
        } else {
            format!("{:.0}–{:.0} px", BINS[*bin], BINS[bin + 1].min(999.0))
        };
        println!(
            "camera {} {:>10}: n {:5}  offset ({:+.3}, {:+.3}) px  size {:+.3} %  rms {:.3} px",
            p.cameras[*cam].name,
            label,
            a.n,
            a.dx / n,
            a.dy / n,
            100.0 * a.size / n,
            (a.sq / n).sqrt()
        );
    }
}

/// The dead-reckoned track's motion over 0.1 s steps against the truth's, in the robot frame:
/// least-squares scale of forward, lateral and turn, and the residual spread.
fn odometry_vs_truth(rec: &phil_map::recording::RecordingProblem) {
    let at = |t: f64| -> Option<[f64; 3]> {
        let i = rec.truth.partition_point(|(s, _)| *s < t);
        let (a, b) = (rec.truth.get(i.checked_sub(1)?)?, rec.truth.get(i)?);
        let f = (t - a.0) / (b.0 - a.0);
        let dyaw = phil_map::odometry::wrap(b.1[2] - a.1[2]);
        Some([
            a.1[0] + f * (b.1[0] - a.1[0]),
            a.1[1] + f * (b.1[1] - a.1[1]),
            a.1[2] + f * dyaw,
        ])
    };
    let mut sums = [[0.0f64; 3]; 3]; // per axis: Σ dr·tr, Σ tr², Σ dr²
    let mut prev: Option<(&phil_map::TrackSample, [f64; 3])> = None;
    let mut lat_from_fwd = [0.0f64; 2];
    for s in rec.problem.track.iter().step_by(5) {
        let Some(tq) = at(s.t_s) else { continue };
        if let Some((p, pq)) = prev {
            let d_dr = phil_map::odometry::between(&p.pose, &s.pose);
            let d_tr = phil_map::odometry::between(&pq, &tq);
            for k in 0..3 {
                sums[k][0] += d_dr[k] * d_tr[k];
                sums[k][1] += d_tr[k] * d_tr[k];
                sums[k][2] += d_dr[k] * d_dr[k];
            }
            lat_from_fwd[0] += (d_dr[1] - d_tr[1]) * d_tr[0];
            lat_from_fwd[1] += d_tr[0] * d_tr[0];
        }
        prev = Some((s, tq));
    }
    for (k, name) in ["forward", "lateral", "turn"].iter().enumerate() {
        let scale = sums[k][0] / sums[k][1];
        let resid = (sums[k][2] - 2.0 * scale * sums[k][0] + scale * scale * sums[k][1]).max(0.0);
        println!(
            "odometry {name}: scale {scale:.5} (truth motion rms {:.4}), residual {:.5}",
            sums[k][1].sqrt(),
            resid.sqrt()
        );
    }
    println!(
        "lateral error per forward metre {:.5}",
        lat_from_fwd[0] / lat_from_fwd[1]
    );
}
