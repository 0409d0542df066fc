//! `phil-calibrate-camera` as a user runs it: the board file, then a folder of rendered board
//! images of a known camera → report, OpenCV YAML, PhotonVision JSON, residual plot, a check of
//! a wrong calibration; bad input → a clear error and exit status 2.

use std::path::PathBuf;
use std::process::Command;

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use phil_coproc::camera::aprilgrid::AprilGrid;
use phil_coproc::camera::geometry::tag_from_plane;
use phil_coproc::camera::model::{CameraModel, Distortion};
use phil_coproc::camera::render::rng::Rng;
use phil_coproc::camera::render::scenario::aim;
use phil_coproc::camera::render::{Imaging, Renderer, Scene};
use phil_coproc::camera::source::files::write_pgm;

const BIN: &str = env!("CARGO_BIN_EXE_phil-calibrate-camera");

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("phil-calib-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn calibrates_a_folder_of_board_images_and_checks_an_old_calibration() {
    let dir = scratch("run");
    let shots = dir.join("shots");
    std::fs::create_dir_all(&shots).unwrap();
    let out = Command::new(BIN)
        .args(["board", "--tag-size", "0.04"])
        .arg(dir.join("board.pdf"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        std::fs::read(dir.join("board.pdf"))
            .unwrap()
            .starts_with(b"%PDF")
    );

    let mut truth = CameraModel::ideal(640, 480, 70f64.to_radians());
    truth.cx_px += 3.0;
    truth.distortion = Distortion::from_opencv(&[-0.25, 0.07, 0.0, 0.0, -0.01]).unwrap();
    let grid = AprilGrid::kalibr(0.04);
    let fb = Isometry3::from_parts(Translation3::identity(), tag_from_plane());
    let scene = Scene::aprilgrid(&grid, &fb).unwrap();
    let ext = grid.extent_m();
    let centre = fb * Point3::new(0.5 * ext[0], 0.5 * ext[1], 0.0);
    let renderer = Renderer::new(truth, 3);
    let mut rng = Rng::new(5);
    for k in 0..24 {
        let at = [
            (0.12 + 0.76 * (k % 4) as f64 / 3.0) * 640.0,
            (0.15 + 0.7 * ((k / 4) % 3) as f64 / 2.0) * 480.0,
        ];
        let (yaw, pitch) = (rng.range(-0.6, 0.6), rng.range(-0.5, 0.5));
        let dir3 = Vector3::new(
            yaw.cos() * pitch.cos(),
            yaw.sin() * pitch.cos(),
            pitch.sin(),
        );
        let pos = centre.coords + rng.range(0.35, 0.6) * dir3;
        let cam = aim(&truth, &pos, &centre.coords, at, rng.range(-0.3, 0.3));
        let r = renderer.render(
            &scene,
            &cam,
            &Imaging {
                seed: k,
                ..Imaging::default()
            },
        );
        write_pgm(
            &shots.join(format!("shot_{k:02}.pgm")),
            r.width,
            r.height,
            &r.luma,
        )
        .unwrap();
    }
    // A blank image is reported and skipped, not fatal.
    write_pgm(&shots.join("zz_blank.pgm"), 640, 480, &vec![128; 640 * 480]).unwrap();
    let mut wrong = truth;
    wrong.fx_px *= 1.25;
    wrong.fy_px *= 1.25;
    std::fs::write(
        dir.join("old.json"),
        format!(
            r#"{{"resolution":{{"width":640,"height":480}},"cameraIntrinsics":{{"rows":3,"cols":3,"type":6,"data":[{f},0,{cx},0,{f},{cy},0,0,1]}},"distCoeffs":{{"rows":1,"cols":5,"type":6,"data":[0,0,0,0,0]}}}}"#,
            f = wrong.fx_px,
            cx = wrong.cx_px,
            cy = wrong.cy_px
        ),
    )
    .unwrap();
    let out = Command::new(BIN)
        .args(["images", "--tag-size", "0.04"])
        .arg(&shots)
        .arg("--out")
        .arg(dir.join("cam.yaml"))
        .arg("--out")
        .arg(dir.join("cam.json"))
        .arg("--plot")
        .arg(dir.join("residuals.png"))
        .arg("--check")
        .arg(dir.join("old.json"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}{stderr}");
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("zz_blank.pgm: board not found"), "{stderr}");
    assert!(
        stdout.contains("reprojection RMS") && stdout.contains("coverage"),
        "{stdout}"
    );
    assert!(stdout.contains("verdict: replace it"), "{stdout}");
    for f in ["cam.yaml", "cam.json"] {
        let m = phil_coproc::camera::calib::load(dir.join(f)).unwrap();
        assert!(
            (m.fx_px - truth.fx_px).abs() / truth.fx_px < 0.005,
            "{f}: {m:?}"
        );
        assert!(
            (m.cy_px - truth.cy_px).abs() / truth.cy_px < 0.005,
            "{f}: {m:?}"
        );
    }
    assert!(std::fs::metadata(dir.join("residuals.png")).unwrap().len() > 1000);

    // Bad input: clear errors, exit status 2.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    for args in [
        vec!["images", "--tag-size", "0.04", empty.to_str().unwrap()],
        vec!["images", "--tag-size", "-1", shots.to_str().unwrap()],
        vec![
            "images",
            "--tag-size",
            "0.04",
            "--coefficients",
            "7",
            shots.to_str().unwrap(),
        ],
        vec!["board", "--tag-size", "0.04", "board.txt"],
    ] {
        let out = Command::new(BIN).args(&args).output().unwrap();
        let e = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains("error:"), "{args:?}: {e}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
