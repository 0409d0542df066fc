//! The command line and config handling of the real binary.

use std::process::Command;

use phil_tests::service::{coproc_bin, unique_instance};

#[test]
fn missing_config_file_is_exit_2_and_named() {
    let out = Command::new(coproc_bin())
        .args(["run", "--config", "/nonexistent/phil.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/phil.toml"), "{err}");
}

#[test]
fn invalid_config_is_exit_2_and_names_the_key() {
    let path = std::env::temp_dir().join(format!("phil-bad-{}.toml", std::process::id()));
    std::fs::write(&path, "[drive]\ntrack_width_m = \"wide\"\n").unwrap();
    let out = Command::new(coproc_bin())
        .arg("--config")
        .arg(&path)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&path);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("drive.track_width_m"), "{err}");
    assert!(err.contains(path.to_str().unwrap()), "{err}");
}

#[test]
fn bad_override_is_exit_2() {
    let out = Command::new(coproc_bin())
        .args(["gateway", "--instance", "no/slashes"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = Command::new(coproc_bin())
        .args(["--bind", "nope"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

/// Camera files are checked with the rest of the config: a missing calibration or field layout
/// stops the service at start with exit 2 and names the camera and the file, instead of a camera
/// process that crash-loops with backoff.
#[test]
fn missing_camera_files_are_exit_2_at_start() {
    for (key, value, named) in [
        (
            "calibration",
            "/nonexistent/cal.yaml",
            "/nonexistent/cal.yaml",
        ),
        (
            "field",
            "/nonexistent/field.json",
            "/nonexistent/field.json",
        ),
    ] {
        let path = std::env::temp_dir().join(format!("phil-cam-{key}-{}.toml", std::process::id()));
        std::fs::write(
            &path,
            format!(
                "[nt]\nenabled = false\n\n[[camera]]\nsource = \"synthetic\"\n{key} = \"{value}\"\n"
            ),
        )
        .unwrap();
        let t0 = std::time::Instant::now();
        let out = Command::new(coproc_bin())
            .args([
                "run",
                "--instance",
                &unique_instance("camfiles"),
                "--config",
            ])
            .arg(&path)
            .output()
            .unwrap();
        let _ = std::fs::remove_file(&path);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{key}: {err}");
        assert!(
            err.contains("camera[0]") && err.contains(named),
            "{key}: {err}"
        );
        assert!(t0.elapsed().as_secs() < 5, "{key}: took {:?}", t0.elapsed());
    }
}
