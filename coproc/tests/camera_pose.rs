//! Pose from rendered frames of known poses, through the whole pipeline (detect, refine,
//! undistort, solve): multi-tag accuracy at 3 m, an honest covariance, and single-tag ambiguity
//! settled by the gyro-constrained solve.

mod camera_common;

use camera_common::*;
use nalgebra::{Isometry3, Vector3};
use phil_coproc::camera::detect::DetectorConfig;
use phil_coproc::camera::frame::Frame;
use phil_coproc::camera::geometry::{Mount, isometry_from_pose2d};
use phil_coproc::camera::model::CameraModel;
use phil_coproc::camera::pipeline::{Pipeline, PoseConfig};
use phil_coproc::camera::render::rng::Rng;
use phil_coproc::camera::render::scenario::look_rotation;
use phil_coproc::camera::render::{Imaging, Renderer, Scene};
use phil_coproc::camera::yaw::{GyroHeading, ImuYawHistory};
use phil_fusion::angle::wrap as wrap_angle;
use phil_wire::{ImuSample, Pose2d, Stamp, imu_valid};

/// Forward-facing camera 0.25 m ahead of the robot centre, 0.45 m up, tilted up 12°.
fn mount() -> Mount {
    Mount::new([0.25, 0.05, 0.45], [0.0, (-12f64).to_radians(), 0.0])
}

fn pipeline(cfg: PoseConfig) -> Pipeline {
    pipeline_for(lens(), cfg)
}

fn pipeline_for(model: CameraModel, cfg: PoseConfig) -> Pipeline {
    Pipeline::new(
        0,
        &DetectorConfig::default(),
        model,
        field(),
        mount(),
        TAG_SIZE_M,
        cfg,
    )
    .unwrap()
}

/// A typical FRC global-shutter camera (OV9281-class): 1280×800, 70° horizontal field of view,
/// the same mild barrel distortion as the 640×480 test camera.
fn lens_hd() -> CameraModel {
    let mut m = CameraModel::ideal(1280, 800, 70f64.to_radians());
    m.cx_px += 5.1;
    m.cy_px -= 3.3;
    m.distortion = lens().distortion;
    m
}

fn frame(r: &phil_coproc::camera::render::Rendered, t_us: u64, seq: u64) -> Frame {
    Frame::new(r.width, r.height, r.luma.clone(), Stamp::coproc(t_us), seq).unwrap()
}

fn imaging(rng: &mut Rng) -> Imaging {
    Imaging {
        blur_sigma_px: rng.range(0.3, 0.9),
        read_noise_dn: rng.range(1.0, 3.0),
        exposure_gain: rng.range(0.8, 1.2),
        seed: rng.next_u64(),
        ..Imaging::default()
    }
}

/// A robot pose from which the camera, 3 m from the midpoint of tags `a` and `b`, looks at them.
fn robot_facing(
    field: &phil_coproc::camera::field::FieldLayout,
    a: u16,
    b: u16,
    dist_m: f64,
    offset_rad: f64,
) -> Pose2d {
    let ta = field.tag(a).unwrap().field_from_tag;
    let tb = field.tag(b).unwrap().field_from_tag;
    let mid = 0.5 * (ta.translation.vector + tb.translation.vector);
    let normal = ta.rotation * Vector3::x();
    let dir = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), offset_rad)
        * Vector3::new(normal.x, normal.y, 0.0).normalize();
    let cam = mid + dir * dist_m;
    let yaw = (-dir.y).atan2(-dir.x);
    // The camera sits 0.25 m ahead of the robot centre.
    Pose2d::new(cam.x - 0.25 * yaw.cos(), cam.y - 0.25 * yaw.sin(), yaw)
}

/// Errors of the camera pose over `views` views of coplanar tag pairs from 2.9–3.1 m.
struct Errors {
    rms_pos_m: f64,
    rms_rot_rad: f64,
    worst_pos_m: f64,
    worst_rot_rad: f64,
    /// Median NEES of the robot's (x, y, yaw) under the fix's covariance.
    median_nees: f64,
}

/// Tag pairs side by side on one face (2026): hubs, outposts, tower walls.
const PAIRS: [(u16, u16); 6] = [(9, 10), (15, 16), (25, 26), (31, 32), (3, 4), (19, 20)];

fn multi_tag_errors(model: CameraModel, views: usize, seed: u64, cfg: PoseConfig) -> Errors {
    multi_tag_errors_on(model, &PAIRS, views, seed, cfg)
}

fn multi_tag_errors_on(
    model: CameraModel,
    pairs: &[(u16, u16)],
    views: usize,
    seed: u64,
    cfg: PoseConfig,
) -> Errors {
    let field = field();
    let renderer = Renderer::new(model, seed);
    let scene = Scene::field(&field, TAG_SIZE_M).unwrap();
    let mut pipe = pipeline_for(model, cfg);
    let mut rng = Rng::new(seed);
    let (mut worst_pos, mut worst_rot, mut ss_pos, mut ss_rot) = (0.0f64, 0.0f64, 0.0, 0.0);
    let mut nees = Vec::new();
    for k in 0..views {
        let (a, b) = pairs[k % pairs.len()];
        let dist = rng.range(2.9, 3.1);
        let truth = robot_facing(&field, a, b, dist, rng.range(-0.35, 0.35));
        let truth = Pose2d::new(truth.x_m, truth.y_m, truth.yaw_rad + rng.range(-0.08, 0.08));
        let cam = mount().field_from_optical(&isometry_from_pose2d(&truth));
        let r = renderer.render(&scene, &cam, &imaging(&mut rng));
        let out = pipe.process(&frame(&r, 1000, k as u64), None).unwrap();
        let fix = out
            .fix
            .unwrap_or_else(|| panic!("view {k} of tags {a},{b}: no fix ({:?})", pipe.counters));
        assert!(
            fix.vision.tags_used >= 2,
            "view {k}: {} tags",
            fix.vision.tags_used
        );
        let pos_err = (fix.field_from_optical.translation.vector - cam.translation.vector).norm();
        let rot_err = fix.field_from_optical.rotation.angle_to(&cam.rotation);
        worst_pos = worst_pos.max(pos_err);
        worst_rot = worst_rot.max(rot_err);
        ss_pos += pos_err * pos_err;
        ss_rot += rot_err * rot_err;
        // Normalised estimation error squared of the robot's (x, y, yaw), for the covariance.
        let p = fix.vision.pose;
        let e = nalgebra::Vector3::new(
            p.x_m - truth.x_m,
            p.y_m - truth.y_m,
            wrap_angle(p.yaw_rad - truth.yaw_rad),
        );
        let c = nalgebra::Matrix3::from_row_slice(&fix.vision.covariance);
        nees.push((e.transpose() * c.try_inverse().unwrap() * e)[(0, 0)]);
    }
    nees.sort_by(f64::total_cmp);
    Errors {
        rms_pos_m: (ss_pos / views as f64).sqrt(),
        rms_rot_rad: (ss_rot / views as f64).sqrt(),
        worst_pos_m: worst_pos,
        worst_rot_rad: worst_rot,
        median_nees: nees[nees.len() / 2],
    }
}

fn describe(name: &str, e: &Errors) {
    println!(
        "{name}: camera position error RMS {:.1} mm (worst {:.1} mm), rotation error RMS {:.3} deg \
         (worst {:.3} deg); robot (x, y, yaw) NEES median {:.2} (chi2(3) median 2.37)",
        e.rms_pos_m * 1e3,
        e.worst_pos_m * 1e3,
        e.rms_rot_rad.to_degrees(),
        e.worst_rot_rad.to_degrees(),
        e.median_nees
    );
}

fn free_6dof() -> PoseConfig {
    PoseConfig {
        floor_constraint: false,
        ..PoseConfig::default()
    }
}

#[test]
fn multi_tag_pose_within_2_cm_and_half_a_degree_at_3_m() {
    // Two tags side by side are the hard multi-tag case (coplanar, ~11 deg across at 3 m): the
    // tilt of their plane trades against position, so single views scatter by what the
    // covariance predicts. The requirement is held on the RMS over views. The published fix
    // (the default config) holds the robot level on the floor through the mount.
    let e = multi_tag_errors(lens_hd(), 36, 99, PoseConfig::default());
    describe(
        "1280x800, two coplanar tags at 3 m, 36 views, floor-constrained",
        &e,
    );
    assert!(e.rms_pos_m < 0.02, "position error RMS {} m", e.rms_pos_m);
    assert!(
        e.rms_rot_rad < 0.5f64.to_radians(),
        "rotation error RMS {} deg",
        e.rms_rot_rad.to_degrees()
    );
    // The covariance comes from the solve: errors are of the size it claims (median NEES within
    // a factor ~3 of chi2(3)'s), neither overconfident nor uselessly loose.
    assert!(
        (0.5..7.0).contains(&e.median_nees),
        "median NEES {}",
        e.median_nees
    );

    // The free 6-DoF solve on the same views, for comparison; its covariance is honest too.
    let e = multi_tag_errors(lens_hd(), 36, 99, free_6dof());
    describe(
        "1280x800, two coplanar tags at 3 m, 36 views, free 6-DoF",
        &e,
    );
    assert!(
        (0.5..7.0).contains(&e.median_nees),
        "median NEES {}",
        e.median_nees
    );
}

#[test]
fn multi_tag_pose_at_640x480_within_2_cm_and_half_a_degree_on_the_floor() {
    // Half the focal length of the 1280x800 camera: the free 6-DoF solve trades the tags' tilt
    // against position too loosely for 2 cm. But the robot stands on the floor and the mount
    // gives the camera's height, roll and pitch (default σ 5 mm and 0.1 deg): the solve is
    // left with x, y and yaw, and the tags' elevation above the camera now measures distance.
    let free = multi_tag_errors(lens(), 36, 7, free_6dof());
    describe(
        "640x480, two coplanar tags at 3 m, 36 views, free 6-DoF",
        &free,
    );
    let all = multi_tag_errors(lens(), 36, 7, PoseConfig::default());
    describe(
        "640x480, two coplanar tags at 3 m, 36 views, floor-constrained",
        &all,
    );
    assert!(
        all.rms_pos_m < 0.7 * free.rms_pos_m && all.rms_rot_rad < 0.7 * free.rms_rot_rad,
        "the floor constraint did not help"
    );
    // The hub tags (1.12 m up, 0.67 m above the camera), over three sets of views.
    let hubs = [(9u16, 10u16), (25, 26), (3, 4), (19, 20)];
    for seed in [7u64, 1234, 99] {
        let e = multi_tag_errors_on(lens(), &hubs, 48, seed, PoseConfig::default());
        describe(
            &format!("640x480, hub tag pairs at 3 m, 48 views (seed {seed}), floor-constrained"),
            &e,
        );
        assert!(e.rms_pos_m < 0.02, "position error RMS {} m", e.rms_pos_m);
        assert!(
            e.rms_rot_rad < 0.5f64.to_radians(),
            "rotation error RMS {} deg",
            e.rms_rot_rad.to_degrees()
        );
        assert!(
            (0.3..7.0).contains(&e.median_nees),
            "median NEES {}",
            e.median_nees
        );
    }
    // Tower and outpost tags (0.55 m up) sit at the camera's own height: their elevation says
    // nothing about distance, the pair's ~8 deg baseline is all there is, and the requirement is
    // out of reach at 640x480. Reported, and the covariance must say so (honest NEES).
    let e = multi_tag_errors_on(lens(), &[(15, 16), (31, 32)], 48, 7, PoseConfig::default());
    describe(
        "640x480, tag pairs level with the camera at 3 m, 48 views, floor-constrained",
        &e,
    );
    assert!(
        (0.3..7.0).contains(&e.median_nees),
        "median NEES {}",
        e.median_nees
    );
}

#[test]
fn floor_constrained_solve_with_a_wrong_mount_is_rejected_not_trusted() {
    let field = field();
    let model = lens();
    let renderer = Renderer::new(model, 21);
    let scene = Scene::field(&field, TAG_SIZE_M).unwrap();
    let mut rng = Rng::new(77);
    // The camera really sits 8 cm lower and tilts 3 deg further up than the config says.
    let real = Mount::new([0.25, 0.05, 0.37], [0.0, (-15f64).to_radians(), 0.0]);
    let mut right = pipeline(PoseConfig::default());
    let mut wrong = pipeline_for(model, PoseConfig::default());
    let views = 12;
    for k in 0..views {
        let (a, b) = [(9u16, 10u16), (25, 26), (3, 4), (19, 20)][k % 4];
        let truth = robot_facing(&field, a, b, rng.range(2.9, 3.1), rng.range(-0.3, 0.3));
        // `wrong` believes `mount()`; the frames come from `real`.
        let r = renderer.render(
            &scene,
            &real.field_from_optical(&isometry_from_pose2d(&truth)),
            &imaging(&mut rng),
        );
        let out = wrong.process(&frame(&r, 1000, k as u64), None).unwrap();
        assert!(out.accepted.len() >= 2, "view {k}: tags not seen");
        if let Some(fix) = out.fix {
            let p = fix.vision.pose;
            let err = (p.x_m - truth.x_m).hypot(p.y_m - truth.y_m);
            panic!(
                "view {k}: a wrong mount gave a fix {err:.3} m off, rms {:.2} px",
                fix.reprojection_error_px
            );
        }
        // The same scene through the mount it was rendered with is fine.
        let ok = mount().field_from_optical(&isometry_from_pose2d(&truth));
        let r = renderer.render(&scene, &ok, &imaging(&mut rng));
        assert!(
            right
                .process(&frame(&r, 1000, k as u64), None)
                .unwrap()
                .fix
                .is_some(),
            "view {k}: no fix with the right mount ({:?})",
            right.counters.fixes_rejected
        );
    }
    let c = wrong.counters.fixes_rejected;
    println!("wrong mount, {views} views: fixes rejected {c:?}");
    assert_eq!(
        c.floor + c.reprojection + c.implausible,
        views as u64,
        "{c:?}"
    );
    assert!(c.floor > 0, "the floor gate never fired: {c:?}");
    // Without the constraint the same frames give fixes: what the gate protects fusion from.
    let mut free = pipeline_for(model, free_6dof());
    let mut rng = Rng::new(77);
    let mut free_fixes = 0;
    let mut worst_free_m = 0.0f64;
    for k in 0..views {
        let (a, b) = [(9u16, 10u16), (25, 26), (3, 4), (19, 20)][k % 4];
        let truth = robot_facing(&field, a, b, rng.range(2.9, 3.1), rng.range(-0.3, 0.3));
        let r = renderer.render(
            &scene,
            &real.field_from_optical(&isometry_from_pose2d(&truth)),
            &imaging(&mut rng),
        );
        let _ = imaging(&mut rng);
        if let Some(f) = free.process(&frame(&r, 1000, k as u64), None).unwrap().fix {
            free_fixes += 1;
            worst_free_m = worst_free_m
                .max((f.vision.pose.x_m - truth.x_m).hypot(f.vision.pose.y_m - truth.y_m));
        }
    }
    println!(
        "the same frames unconstrained: {free_fixes} fixes, worst robot position error {:.1} cm",
        worst_free_m * 100.0
    );
}

/// IMU readings whose yaw has its own zero (`offset`) and a little noise.
fn gyro_at(heading: &mut GyroHeading, t_us: u64, field_yaw: f64, offset: f64) {
    for dt in [-20_000i64, -10_000, 0, 10_000, 20_000] {
        heading.imu.push(&ImuSample {
            stamp: Stamp::coproc((t_us as i64 + dt) as u64),
            valid: imu_valid::YAW,
            yaw_rad: field_yaw - offset,
            ..Default::default()
        });
    }
}

#[test]
fn single_tag_ambiguity_is_settled_by_the_gyro() {
    let field = field();
    let model = lens();
    let renderer = Renderer::new(model, 5);
    let scene = Scene::field(&field, TAG_SIZE_M).unwrap();
    let mut rng = Rng::new(4242);
    // One tag, far and nearly head-on: where IPPE's two poses fit the corners almost equally.
    let lone = [1u16, 6, 7, 12, 17, 22, 23, 28];
    let gyro_offset = 1.234; // the IMU was zeroed somewhere else
    let (mut unconstrained_wrong, mut gyro_wrong, mut gyro_fixes, mut ambiguous_seen, mut trials) =
        (0, 0, 0, 0, 0);
    let mut worst_gyro_pos = 0.0f64;
    let mut t_us = 1_000_000u64;
    for k in 0..400 {
        if trials >= 40 {
            break;
        }
        let id = lone[k % lone.len()];
        let tag = field.tag(id).unwrap().field_from_tag;
        let normal = tag.rotation * Vector3::x();
        let d = rng.range(3.5, 5.5);
        let off = rng.range(-0.3, 0.3);
        let dir = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), off)
            * Vector3::new(normal.x, normal.y, 0.0).normalize();
        let cam_pos = tag.translation.vector + dir * d;
        let yaw = (-dir.y).atan2(-dir.x) + rng.range(-0.05, 0.05);
        let truth = Pose2d::new(
            cam_pos.x - 0.25 * yaw.cos(),
            cam_pos.y - 0.25 * yaw.sin(),
            yaw,
        );
        if !field.on_field(truth.x_m, truth.y_m, 0.0) {
            continue;
        }
        let cam = mount().field_from_optical(&isometry_from_pose2d(&truth));
        let r = renderer.render(&scene, &cam, &imaging(&mut rng));
        t_us += 100_000;
        let f = frame(&r, t_us, k as u64);
        // Without the gyro, and accepting any ambiguity, to see how often the best IPPE pose lies.
        let mut plain = pipeline(PoseConfig {
            max_ambiguity: 1.0,
            use_gyro: false,
            ..PoseConfig::default()
        });
        let out = plain.process(&f, None).unwrap();
        let Some(solve) = out.solve else {
            continue;
        };
        if out.accepted.len() != 1 || out.accepted[0].id != id {
            continue;
        }
        trials += 1;
        ambiguous_seen += (solve.ambiguity > 0.2) as u32;
        let robot = mount().field_from_robot(&solve.field_from_optical());
        let yaw_err = wrap_angle(
            phil_coproc::camera::geometry::pose2d_from_isometry(&robot).yaw_rad - truth.yaw_rad,
        );
        unconstrained_wrong += (yaw_err.abs() > 3f64.to_radians()) as u32;

        // With the gyro: heading known through an offset learned from an anchored fused pose.
        let mut heading =
            GyroHeading::new(ImuYawHistory::new(64, 50_000, 50_000), 30_000_000, 0.02);
        gyro_at(
            &mut heading,
            t_us,
            truth.yaw_rad + rng.range(-0.01, 0.01),
            gyro_offset,
        );
        heading.on_fused_pose(&phil_wire::PoseEstimate {
            stamp: Stamp::coproc(t_us - 20_000),
            pose: truth,
            covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4],
            flags: phil_wire::pose_flags::ABSOLUTE,
            ..Default::default()
        });
        let mut constrained = pipeline(PoseConfig::default());
        let out = constrained.process(&f, Some(&mut heading)).unwrap();
        let fix = out.fix.expect("gyro-constrained fix");
        assert!(fix.used_gyro);
        gyro_fixes += 1;
        let p = fix.vision.pose;
        let pos_err = ((p.x_m - truth.x_m).powi(2) + (p.y_m - truth.y_m).powi(2)).sqrt();
        let yaw_err = wrap_angle(p.yaw_rad - truth.yaw_rad);
        worst_gyro_pos = worst_gyro_pos.max(pos_err);
        gyro_wrong += (yaw_err.abs() > 3f64.to_radians() || pos_err > 0.25) as u32;
    }
    println!(
        "single tag, 3.5–5.5 m head-on, {trials} frames: ambiguity > 0.2 in {ambiguous_seen}; best IPPE pose \
         wrong (yaw > 3°) in {unconstrained_wrong}; gyro-constrained wrong in {gyro_wrong} of {gyro_fixes} \
         (worst position error {:.1} cm)",
        worst_gyro_pos * 100.0
    );
    assert!(trials >= 20, "only {trials} usable single-tag views");
    assert!(
        unconstrained_wrong > 0,
        "no ambiguous case among the views: the test proves nothing"
    );
    assert_eq!(gyro_wrong, 0);
}

#[test]
fn implausible_and_ambiguous_fixes_are_rejected_and_counted() {
    let field = field();
    let model = lens();
    let renderer = Renderer::new(model, 8);
    let scene = Scene::field(&field, TAG_SIZE_M).unwrap();
    // A camera 2 m above where the mount says it is: every fix puts the robot in the air.
    let truth = robot_facing(&field, 25, 26, 3.0, 0.0);
    let cam = mount().field_from_optical(&isometry_from_pose2d(&truth));
    let lifted = Isometry3::from_parts(
        nalgebra::Translation3::from(cam.translation.vector + Vector3::new(0.0, 0.0, 1.0)),
        look_rotation(
            &(field.tag(25).unwrap().field_from_tag.translation.vector
                - cam.translation.vector
                - Vector3::new(0.0, 0.0, 1.0)),
            0.0,
        ),
    );
    let r = renderer.render(&scene, &lifted, &Imaging::default());
    let mut pipe = pipeline(PoseConfig::default());
    let out = pipe.process(&frame(&r, 5, 0), None).unwrap();
    assert!(!out.accepted.is_empty());
    assert!(out.fix.is_none());
    assert_eq!(
        pipe.counters.fixes_rejected.implausible, 1,
        "{:?}",
        pipe.counters
    );
    // Garbage frames: no detections, no panic.
    let noise: Vec<u8> = (0..640 * 480).map(|i| ((i * 7919) % 251) as u8).collect();
    let f = Frame::new(640, 480, noise, Stamp::coproc(6), 1).unwrap();
    assert!(pipe.process(&f, None).unwrap().fix.is_none());
}

#[test]
fn without_a_map_every_tag_seen_is_listed_with_its_corners_and_no_fix_is_solved() {
    // Mapping a practice space: the camera knows no tag positions. It must still list each
    // tag it sees, corners exact, so a recording can build the map; it must not make up a fix.
    let field = field();
    let model = lens_hd();
    let renderer = Renderer::new(model, 7);
    let scene = Scene::field(&field, TAG_SIZE_M).unwrap();
    let mut mapping = Pipeline::without_map(
        0,
        &DetectorConfig::default(),
        model,
        mount(),
        TAG_SIZE_M,
        PoseConfig::default(),
    )
    .unwrap();
    assert!(mapping.field().is_none());
    let mut mapped = pipeline_for(model, PoseConfig::default());
    let mut rng = Rng::new(7);
    let mut listed = 0;
    for (k, &(a, b)) in PAIRS.iter().enumerate() {
        let truth = robot_facing(&field, a, b, 2.5, 0.0);
        let cam = mount().field_from_optical(&isometry_from_pose2d(&truth));
        let r = renderer.render(&scene, &cam, &imaging(&mut rng));
        let f = frame(&r, 1000 + k as u64, k as u64);
        let out = mapping.process(&f, None).unwrap();
        assert!(
            out.fix.is_none() && out.solve.is_none(),
            "view {k}: a fix without a map"
        );
        for id in [a, b] {
            let truth = r.truth.iter().find(|t| t.id == id && t.in_view).unwrap();
            let d = out
                .accepted
                .iter()
                .find(|d| d.id == id)
                .unwrap_or_else(|| panic!("view {k}: tag {id} not listed"));
            for (c, t) in d.corners_px.iter().zip(&truth.corners_px) {
                let e = ((c[0] - t[0]).powi(2) + (c[1] - t[1]).powi(2)).sqrt();
                assert!(e < 1.0, "view {k} tag {id}: corner {e:.2} px off");
            }
            listed += 1;
        }
        // The same frame against the map gives a fix: the mapping pipeline's silence is the
        // missing map, not a frame that could not be solved.
        assert!(mapped.process(&f, None).unwrap().fix.is_some(), "view {k}");
    }
    assert_eq!(listed, 2 * PAIRS.len());
    assert_eq!(mapping.counters.fixes, 0);
}
