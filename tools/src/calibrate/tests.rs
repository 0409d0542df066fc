//! Calibration on renders of known cameras (the renderer's aprilgrid board through real lens
//! distortion, phil's detector, the fit), checked against the truth.

use std::path::PathBuf;

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use phil_coproc::camera::aprilgrid::AprilGrid;
use phil_coproc::camera::field::FieldLayout;
use phil_coproc::camera::geometry::tag_from_plane;
use phil_coproc::camera::model::{CameraModel, Distortion};
use phil_coproc::camera::pose::{self, TagObservation};
use phil_coproc::camera::render::rng::Rng;
use phil_coproc::camera::render::scenario::aim;
use phil_coproc::camera::render::{Imaging, Renderer, Scene};

use super::collect::BoardDetector;
use super::fit::{DistortionModel, View, calibrate};
use super::{output, report};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("phil-calib-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A webcam-like 640×480 lens (strong barrel distortion, off-centre principal point).
pub(crate) fn webcam() -> CameraModel {
    let mut m = CameraModel::ideal(640, 480, 68f64.to_radians());
    m.fy_px = m.fx_px * 1.003;
    m.cx_px += 4.1;
    m.cy_px -= 3.3;
    m.distortion = Distortion::from_opencv(&[-0.28, 0.09, 0.001, -0.0005, -0.012]).unwrap();
    m
}

/// A 1280×800 global-shutter module with a wider lens (OV9281-like).
fn global_shutter() -> CameraModel {
    let mut m = CameraModel::ideal(1280, 800, 80f64.to_radians());
    m.fy_px = m.fx_px * 0.998;
    m.cx_px -= 6.5;
    m.cy_px += 5.0;
    m.distortion = Distortion::from_opencv(&[-0.32, 0.12, -0.0008, 0.0006, -0.02]).unwrap();
    m
}

/// The board facing +x in the "field" (board x → field y, board y → field z), so that the
/// renderer's look-at keeps the image upright.
fn field_from_board() -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::identity(), tag_from_plane())
}

/// `n` rendered views of the board from 0.35–0.75 m, tilted up to ~40°, its centre put all over
/// the image (corners included, where the distortion is strongest).
pub(crate) fn board_views(model: &CameraModel, grid: &AprilGrid, n: usize, seed: u64) -> Vec<View> {
    let renderer = Renderer::new(*model, seed);
    let fb = field_from_board();
    let scene = Scene::aprilgrid(grid, &fb).unwrap();
    let ext = grid.extent_m();
    let centre = fb * Point3::new(0.5 * ext[0], 0.5 * ext[1], 0.0);
    let mut rng = Rng::new(seed);
    let mut det = BoardDetector::new(*grid).unwrap();
    let (w, h) = (model.width_px as f64, model.height_px as f64);
    let mut views = Vec::new();
    let mut k = 0;
    while views.len() < n && k < 3 * n {
        // Board centre over a 5 × 4 grid of image positions, jittered.
        let cell = k % 20;
        let at = [
            (0.1 + 0.8 * (cell % 5) as f64 / 4.0) * w + rng.range(-0.04, 0.04) * w,
            (0.12 + 0.76 * (cell / 5) as f64 / 3.0) * h + rng.range(-0.04, 0.04) * h,
        ];
        k += 1;
        let d = rng.range(0.35, 0.75) * model.fx_px / 460.0 * 0.6 / ext[0].max(0.2) * 0.5;
        let yaw = rng.range(-0.7, 0.7);
        let pitch = rng.range(-0.6, 0.6);
        let dir = Vector3::new(
            yaw.cos() * pitch.cos(),
            yaw.sin() * pitch.cos(),
            pitch.sin(),
        );
        let pos = centre.coords + d * dir;
        let cam = aim(model, &pos, &centre.coords, at, rng.range(-0.3, 0.3));
        let imaging = Imaging {
            blur_sigma_px: rng.range(0.4, 0.9),
            read_noise_dn: rng.range(1.0, 3.0),
            seed: rng.next_u64(),
            ..Imaging::default()
        };
        let r = renderer.render(&scene, &cam, &imaging);
        if let Some(v) = det
            .view(&format!("view{k:02}"), r.width, r.height, &r.luma)
            .unwrap()
        {
            views.push(v);
        }
    }
    views
}

/// Camera position (field frame) solved from two 2026 field tags 3 m away, with `model`'s
/// undistortion of the same detected corners.
fn pose_at_3m(truth: &CameraModel, fitted: &CameraModel) -> f64 {
    let field = FieldLayout::preset("2026-welded").unwrap();
    let t25 = field.tag(25).unwrap().field_from_tag;
    let target = t25.translation.vector + Vector3::new(0.0, -0.18, 0.0);
    let pos = target + Vector3::new(-2.9, 0.5, -0.6);
    let cam = aim(
        truth,
        &pos,
        &target,
        [0.5 * truth.width_px as f64, 0.5 * truth.height_px as f64],
        0.03,
    );
    let r = Renderer::new(*truth, 9).render(
        &Scene::field(&field, 0.1651).unwrap(),
        &cam,
        &Imaging::default(),
    );
    let mut det = phil_coproc::camera::detect::Detector::new(&Default::default()).unwrap();
    let dets = det.detect(r.width, r.height, &r.luma).unwrap();
    let solve = |m: &CameraModel| {
        let obs: Vec<TagObservation> = dets
            .iter()
            .filter(|d| field.tag(d.id).is_some())
            .map(|d| TagObservation {
                id: d.id,
                corners_norm: d.corners_px.map(|c| m.undistort(c).unwrap()),
                field_from_tag: field.tag(d.id).unwrap().field_from_tag,
            })
            .collect();
        assert!(obs.len() >= 2, "both tags seen");
        let s = pose::solve(&obs, 0.1651, [m.fx_px, m.fy_px], 0.2).unwrap();
        s.field_from_optical().translation.vector
    };
    let a = solve(truth);
    let b = solve(fitted);
    assert!(
        (a - pos).norm() < 0.15,
        "the true calibration's pose is {:.3} m off",
        (a - pos).norm()
    );
    (a - b).norm()
}

fn check(truth: &CameraModel, grid: &AprilGrid, n: usize, seed: u64, dm: DistortionModel) {
    let views = board_views(truth, grid, n, seed);
    assert!(
        views.len() >= 20,
        "only {} board views detected",
        views.len()
    );
    let cal = calibrate(&views, truth.width_px, truth.height_px, dm).unwrap();
    println!("{}", report::text(&cal));
    let m = &cal.model;
    for (name, got, want) in [
        ("fx", m.fx_px, truth.fx_px),
        ("fy", m.fy_px, truth.fy_px),
        ("cx", m.cx_px, truth.cx_px),
        ("cy", m.cy_px, truth.cy_px),
    ] {
        let rel = (got - want).abs() / want;
        println!(
            "{name}: fitted {got:.3}, truth {want:.3} ({:.3} %)",
            100.0 * rel
        );
        assert!(rel < 0.005, "{name} {got} vs {want}");
    }
    assert!(cal.rms_px <= 0.3, "RMS {}", cal.rms_px);
    // The uncertainties are honest: the truth is within 5 σ of the fit.
    for (k, want) in [truth.fx_px, truth.fy_px, truth.cx_px, truth.cy_px]
        .iter()
        .enumerate()
    {
        let got = cal.parameters()[k];
        assert!(
            cal.sigma[k] > 0.0 && (got - want).abs() < 5.0 * cal.sigma[k] + 0.05,
            "param {k}: {got} ± {} vs {want}",
            cal.sigma[k]
        );
    }
    let dp = pose_at_3m(truth, m);
    println!(
        "camera pose at 3 m: fitted vs true calibration differ by {:.1} mm",
        1e3 * dp
    );
    assert!(dp < 0.01, "{dp} m");
    // Both files read back through phil's loader to the same camera.
    let dir = scratch(&format!("out-{seed}"));
    for f in ["cam.yaml", "cam.json"] {
        let p = dir.join(f);
        output::write(&cal, grid, &p).unwrap();
        let back = phil_coproc::camera::calib::load(&p).unwrap();
        assert!(
            (back.fx_px - m.fx_px).abs() < 1e-9 && (back.cy_px - m.cy_px).abs() < 1e-9,
            "{f}"
        );
        assert_eq!(back.distortion, m.distortion, "{f}");
        assert_eq!((back.width_px, back.height_px), (m.width_px, m.height_px));
    }
    report::plot(&cal, &dir.join("residuals.png")).unwrap();
    assert!(std::fs::metadata(dir.join("residuals.png")).unwrap().len() > 1000);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn calibrates_a_640x480_webcam_from_30_rendered_board_views() {
    check(
        &webcam(),
        &AprilGrid::kalibr(0.04),
        30,
        11,
        DistortionModel::Five,
    );
}

#[test]
fn calibrates_a_1280x800_camera_from_24_rendered_board_views_with_8_coefficients() {
    check(
        &global_shutter(),
        &AprilGrid::kalibr(0.04),
        24,
        12,
        DistortionModel::Eight,
    );
}

#[test]
fn the_printed_board_is_read_by_the_detector() {
    let g = AprilGrid::kalibr(0.02);
    let dir = scratch("board");
    let png = dir.join("board.png");
    super::board::write(&g, &png, 0.01, 150.0).unwrap();
    super::board::write(&g, &dir.join("board.pdf"), 0.01, 150.0).unwrap();
    let pdf = std::fs::read(dir.join("board.pdf")).unwrap();
    assert!(pdf.starts_with(b"%PDF-1.4") && pdf.ends_with(b"%%EOF\n"));
    let (w, h, luma) = phil_coproc::camera::source::files::load_luma(&png).unwrap();
    let mut det = BoardDetector::new(g).unwrap();
    let v = det.view("board.png", w, h, &luma).unwrap().unwrap();
    let mut found: Vec<u16> = v
        .board_m
        .chunks(4)
        .map(|c| {
            (0..36u16)
                .find(|id| g.tag_corners_m(*id).unwrap()[0] == c[0])
                .unwrap()
        })
        .collect();
    found.sort();
    assert_eq!(v.image_px.len(), 4 * 36, "every tag found: {found:?}");
    // Board (x, y) m → PNG pixel (centres at integers): the printed geometry is the board's.
    let px_per_m = 150.0 / 0.0254;
    let off = 0.01 + 0.02 * 0.3;
    for (b, p) in v.board_m.iter().zip(&v.image_px) {
        let want = [
            (b.x + off) * px_per_m - 0.5,
            h as f64 - (b.y + off) * px_per_m - 0.5,
        ];
        // Edges snap to whole pixels: up to ½ px on each axis.
        assert!(
            (p[0] - want[0]).hypot(p[1] - want[1]) < 0.75,
            "{p:?} vs {want:?}"
        );
    }
    assert!(super::board::write(&g, &dir.join("board.txt"), 0.01, 150.0).is_err());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn coverage_names_the_empty_parts_of_the_image() {
    let pts = (0..100).map(|i| [320.0 + (i % 10) as f64, 240.0 + (i / 10) as f64]);
    let g = report::coverage(pts, 640, 480);
    let missing = report::missing_regions(&g);
    assert!(missing.contains(&"top-left") && missing.contains(&"bottom-right"));
    let all = (0..48).map(|i| [40.0 + 80.0 * (i % 8) as f64, 40.0 + 80.0 * (i / 8) as f64]);
    assert!(report::missing_regions(&report::coverage(all, 640, 480)).is_empty());
}

#[test]
fn check_tells_a_wrong_calibration_from_a_right_one() {
    let truth = webcam();
    let views = board_views(&truth, &AprilGrid::kalibr(0.04), 20, 21);
    let cal = calibrate(&views, 640, 480, DistortionModel::Five).unwrap();
    let (good, _) = super::fit::check(&views, &truth).unwrap();
    // A calibration like the turtlebot C920's: focal length 28 % long, distortion of another lens.
    let mut wrong = truth;
    wrong.fx_px *= 1.28;
    wrong.fy_px *= 1.28;
    wrong.distortion = Distortion::from_opencv(&[0.05, -0.31, 0.0009, 0.0011, 0.34]).unwrap();
    let (bad, per_view) = super::fit::check(&views, &wrong).unwrap();
    let text = report::check_text(&cal, &wrong, bad, &per_view, "wrong.yaml");
    println!("true calibration {good:.3} px, wrong one {bad:.3} px\n{text}");
    assert!(good < 0.3, "{good}");
    assert!(bad > 1.0, "{bad}");
    assert!(text.contains("replace it"), "{text}");
    assert!(report::check_text(&cal, &truth, good, &[good], "true.yaml").contains("consistent"));
}
