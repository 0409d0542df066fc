//! phil-detect: the camera pipeline on image files — AprilTag 36h11 detections and the camera's
//! field pose, one JSON object per image on stdout.
//!
//! ```sh
//! phil-detect --calibration front.yaml --field 2026-welded frames/
//! phil-detect --calibration photon.json --field my-practice-field.json --tag-size 0.1524 a.png
//! ```

#[path = "../detect/mod.rs"]
mod detect;

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use phil_coproc::camera::detect::DetectorConfig;

#[derive(Parser, Debug)]
#[command(
    name = "phil-detect",
    about = "Detect AprilTag 36h11 tags in images and solve the camera's field pose",
    after_help = "Output, one JSON object per image:\n  \
        {\"file\", \"detections\": [{\"id\", \"corners\": [[x, y] x 4], \"hamming\", \"margin\"}],\n   \
        \"camera_pose\": {\"x\", \"y\", \"z\", \"qw\", \"qx\", \"qy\", \"qz\", \"reprojection_error_px\",\n   \
        \"tags_used\", \"ambiguity\"} or null, \"rejected\"}\n\
        Corners are raw-image pixels with pixel centres at integer coordinates (OpenCV's convention;\n\
        the AprilTag C library's own are +0.5 px from it), in the order bottom-left, bottom-right,\n\
        top-right, top-left of the tag seen from its front. camera_pose is the camera's pose in the\n\
        WPILib field frame (m), axes as WPILib's camera frame: x along the optical axis, y left, z up.\n\
        Detections are filtered like the camera process does (hamming, decision margin, the field's\n\
        IDs); `rejected` counts the rest. An image that cannot be read gets an \"error\" field and\n\
        makes the exit status 1."
)]
struct Args {
    /// Camera calibration: OpenCV YAML (or ROS camera_info) or PhotonVision JSON. Scaled when the
    /// images have another resolution of the same aspect ratio.
    #[arg(long, value_name = "FILE")]
    calibration: PathBuf,
    /// Field layout: a WPILib AprilTagFieldLayout JSON file or a built-in name (2026-welded,
    /// 2026-andymark, 2025-welded, 2025-andymark, 2024).
    #[arg(long, value_name = "FILE|NAME")]
    field: String,
    /// Tag size (black square), metres.
    #[arg(long, default_value_t = 0.1651, value_name = "M")]
    tag_size: f64,
    /// Quad-search decimation (1 = full resolution).
    #[arg(long, default_value_t = 1.0, value_name = "N")]
    decimate: f32,
    /// PNG or PGM/PNM images, or directories of them.
    #[arg(required = true, value_name = "IMAGE_OR_DIR")]
    inputs: Vec<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let detector = DetectorConfig {
        decimate: args.decimate,
        ..DetectorConfig::default()
    };
    let mut run =
        match detect::Detect::new(&args.calibration, &args.field, args.tag_size, &detector) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("phil-detect: error: {e:#}");
                return ExitCode::from(2);
            }
        };
    let files = match detect::Detect::files(&args.inputs) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("phil-detect: error: {e:#}");
            return ExitCode::from(2);
        }
    };
    let mut failed = false;
    let mut out = std::io::stdout().lock();
    for f in files {
        let v = run.run(&f);
        failed |= v.get("error").is_some();
        if writeln!(out, "{v}").is_err() {
            // stdout closed (e.g. piped into `head`): nothing more to say.
            return ExitCode::SUCCESS;
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
