mod camera_common;
use camera_common::*;
use nalgebra::Vector3;
use phil_coproc::camera::detect::DetectorConfig;
use phil_coproc::camera::frame::Frame;
use phil_coproc::camera::geometry::{Mount, isometry_from_pose2d, wrap_angle};
use phil_coproc::camera::pipeline::{Pipeline, PoseConfig};
use phil_coproc::camera::pose::{self, planar};
use phil_coproc::camera::render::rng::Rng;
use phil_coproc::camera::render::{Imaging, Renderer, Scene};
use phil_wire::{Pose2d, Stamp};
fn mount() -> Mount { Mount::new([0.25, 0.05, 0.45], [0.0, (-12f64).to_radians(), 0.0]) }
#[test]
fn scratch() {
    let field = field();
    let model = lens();
    let renderer = Renderer::new(model, 3);
    let scene = Scene::field(&field, TAG_SIZE_M).unwrap();
    let mut pipe = Pipeline::new(0, &DetectorConfig::default(), model, field.clone(), mount(), TAG_SIZE_M, PoseConfig::default()).unwrap();
    let mut rng = Rng::new(99);
    let pairs = [(9u16, 10u16), (15, 16), (25, 26), (31, 32), (3, 4), (19, 20)];
    for k in 0..30 {
        let (a, b) = pairs[k % pairs.len()];
        let ta = field.tag(a).unwrap().field_from_tag; let tb = field.tag(b).unwrap().field_from_tag;
        let mid = 0.5 * (ta.translation.vector + tb.translation.vector);
        let normal = ta.rotation * Vector3::x();
        let dir = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), rng.range(-0.35, 0.35)) * Vector3::new(normal.x, normal.y, 0.0).normalize();
        let cam = mid + dir * rng.range(2.9, 3.1);
        let yaw = (-dir.y).atan2(-dir.x) + rng.range(-0.08, 0.08);
        let truth = Pose2d::new(cam.x - 0.25 * yaw.cos(), cam.y - 0.25 * yaw.sin(), yaw);
        let camiso = mount().field_from_optical(&isometry_from_pose2d(&truth));
        let im = Imaging { blur_sigma_px: rng.range(0.3, 0.9), read_noise_dn: rng.range(1.0, 3.0), seed: rng.next_u64(), ..Imaging::default() };
        let r = renderer.render(&scene, &camiso, &im);
        let f = Frame::new(r.width, r.height, r.luma.clone(), Stamp::coproc(1), 0).unwrap();
        let out = pipe.process(&f, None).unwrap();
        let Some(fix) = out.fix else { continue };
        let p = fix.vision.pose;
        let e6 = ((p.x_m - truth.x_m).hypot(p.y_m - truth.y_m), wrap_angle(p.yaw_rad - truth.yaw_rad).to_degrees());
        // planar, no prior
        let obs: Vec<_> = out.accepted.iter().map(|d| { let t = field.tag(d.id).unwrap(); pose::TagObservation { id: d.id, corners_norm: d.corners_px.map(|c| model.undistort(c).unwrap()), field_from_tag: t.field_from_tag } }).collect();
        let (pts, norm) = pose::flatten(&obs, TAG_SIZE_M);
        let ps = planar::solve(&pts, &norm, [model.fx_px, model.fy_px], &mount(), planar::YawPrior { yaw_rad: p.yaw_rad, sigma_rad: 100.0 }, &[p], 0.2).unwrap();
        let q = ps.pose;
        let ep = ((q.x_m - truth.x_m).hypot(q.y_m - truth.y_m), wrap_angle(q.yaw_rad - truth.yaw_rad).to_degrees());
        // truth-corner check: reprojection of truth corners vs detections
        let mut cerr = 0.0; let mut nc = 0;
        for d in &out.accepted { let t = r.truth.iter().find(|t| t.id == d.id).unwrap(); for i in 0..4 { cerr += (d.corners_px[i][0]-t.corners_px[i][0]).powi(2) + (d.corners_px[i][1]-t.corners_px[i][1]).powi(2); nc += 1; } }
        println!("{k} {a},{b}: 6dof xy {:.1} mm yaw {:.2}° | planar xy {:.1} mm yaw {:.2}° | corner rms {:.3} σx {:.1} mm", e6.0*1e3, e6.1, ep.0*1e3, ep.1, (cerr/nc as f64).sqrt(), fix.vision.covariance[0].sqrt()*1e3);
    }
}
