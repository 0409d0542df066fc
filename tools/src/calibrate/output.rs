//! The calibration files: OpenCV's `cv::FileStorage` YAML and PhotonVision's calibration JSON,
//! both of which phil's own loader (`phil_camera_model::calib::load`) reads back.

use std::path::Path;

use anyhow::{Context, Result, bail};
use phil_coproc::camera::aprilgrid::AprilGrid;
use serde_json::json;

use super::fit::{Calibration, DistortionModel};

fn coefficients(cal: &Calibration) -> Vec<f64> {
    let d = &cal.model.distortion;
    let all = [d.k1, d.k2, d.p1, d.p2, d.k3, d.k4, d.k5, d.k6];
    match cal.distortion_model {
        DistortionModel::Five => all[..5].to_vec(),
        DistortionModel::Eight => all.to_vec(),
    }
}

fn list(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:e}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// OpenCV YAML, as `cv::calibrateCamera`'s sample writes it.
pub fn opencv_yaml(cal: &Calibration) -> String {
    let m = &cal.model;
    let d = coefficients(cal);
    format!(
        "%YAML:1.0\n---\n# phil-calibrate-camera: {views} views, reprojection RMS {rms:.3} px\n\
         image_width: {w}\nimage_height: {h}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   \
         data: [ {k} ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: {n}\n   dt: d\n   data: [ {dist} ]\n\
         avg_reprojection_error: {rms:e}\n",
        views = cal.views.iter().filter(|v| !v.rejected).count(),
        rms = cal.rms_px,
        w = m.width_px,
        h = m.height_px,
        k = list(&[m.fx_px, 0.0, m.cx_px, 0.0, m.fy_px, m.cy_px, 0.0, 0.0, 1.0]),
        n = d.len(),
        dist = list(&d),
    )
}

/// PhotonVision's calibration JSON (its `CameraCalibrationCoefficients` export; 8 coefficients
/// as PhotonVision stores them, the rational terms zero for the 5-coefficient model).
pub fn photonvision_json(cal: &Calibration, grid: &AprilGrid) -> String {
    let m = &cal.model;
    let mut d = coefficients(cal);
    d.resize(8, 0.0);
    let v = json!({
        "resolution": {"width": m.width_px as f64, "height": m.height_px as f64},
        "cameraIntrinsics": {"rows": 3, "cols": 3, "type": 6,
            "data": [m.fx_px, 0.0, m.cx_px, 0.0, m.fy_px, m.cy_px, 0.0, 0.0, 1.0]},
        "distCoeffs": {"rows": 1, "cols": 8, "type": 6, "data": d},
        "calobjectWarp": [],
        "observations": [],
        "calobjectSize": {"width": grid.cols as f64, "height": grid.rows as f64},
        "calobjectSpacing": grid.pitch_m(),
        "lensmodel": "LENSMODEL_OPENCV",
    });
    serde_json::to_string_pretty(&v).expect("JSON of numbers")
}

/// Writes `path` as OpenCV YAML (`.yaml`/`.yml`) or PhotonVision JSON (`.json`).
pub fn write(cal: &Calibration, grid: &AprilGrid, path: &Path) -> Result<()> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let text = match ext.as_deref() {
        Some("yaml") | Some("yml") => opencv_yaml(cal),
        Some("json") => photonvision_json(cal, grid),
        _ => bail!(
            "{}: output must end in .yaml/.yml (OpenCV) or .json (PhotonVision)",
            path.display()
        ),
    };
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}
